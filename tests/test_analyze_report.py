"""`cdmtool analyze report`: one self-contained HTML page and its JSON summary of several run
logs built from known signals (velocity bands and stiffness known in advance), analysed in
worker processes."""

from __future__ import annotations

import json
import re

import pytest
from test_analyze_logs import (
    DISPLACEMENTS,
    cable_errors,
    error_line,
    invoke,
    known_profile,
    write_known_log,
)

from fresh import run_fresh
from cdmtool.io.report import REPORT_HTML, REPORT_JSON


@pytest.fixture(scope="module")
def trio(tmp_path_factory):
    """An unloaded run and two loaded ones of the same profile, 3 mm and 0.5 mm lower."""
    folder = tmp_path_factory.mktemp("trio")
    return (write_known_log(folder / "1-unloaded.mcap"),
            write_known_log(folder / "2-loaded.mcap", load_g=100.0, sag_mm=3.0),
            write_known_log(folder / "3-impedance.mcap", load_g=100.0, sag_mm=0.5))


def test_a_report_of_three_logs_in_two_processes(trio, tmp_path):
    folder = tmp_path / "report"
    result = invoke("analyze", "report", *trio, "-o", folder, "-j", 2, "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert json.loads((folder / REPORT_JSON).read_text()) == summary
    assert [entry["path"] for entry in summary["logs"]] == [str(p) for p in trio]
    for entry in summary["logs"]:
        assert entry["error"] is None
        assert entry["velocity"]["cables"][0]["acceleration"]["max_mm_s"] == \
            pytest.approx(cable_errors()[0])
        assert "config" not in entry["metadata"] and entry["metadata"]["simulated"] == "true"
    stiffness, = summary["stiffness"]
    assert stiffness["reference"] == str(trio[0]) and summary["stiffness_unmatched"] == []
    force = 0.1 * 9.81
    for entry, sag in zip(stiffness["loaded"], (3.0, 0.5)):
        assert entry["delta_d_mm"] == pytest.approx(sag, abs=1e-9)
        assert entry["force_n"] == pytest.approx(force)
        assert entry["stiffness_n_m"] == pytest.approx(1000 * force / sag)
    page = (folder / REPORT_HTML).read_text()
    assert page.startswith("<!DOCTYPE html>") and "<title>cdmtool report</title>" in page
    # self-contained: every image is a data URI, nothing is fetched
    sources = re.findall(r'\b(?:src|href)="([^"]*)"', page)
    assert sources and all(s.startswith("data:image/png;base64,") for s in sources)
    assert not re.search(r"url\(|@import|<link|<script", page)
    assert page.count("<img") == 3 + 1  # Fig. 9 of each log, and Fig. 11
    assert "Stiffness (Fig. 11, Eq. 38)" in page and "3.000" in page


def test_a_log_that_cannot_be_analysed_is_named_in_the_report(trio, tmp_path):
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"not an mcap file at all")
    folder = tmp_path / "report"
    result = invoke("analyze", "report", trio[0], broken, "-o", folder, "-j", 1)
    assert result.exit_code == 0, result.output
    assert f"warning: {broken} not analysed" in result.stderr
    summary = json.loads((folder / REPORT_JSON).read_text())
    assert summary["logs"][1]["error"].endswith("is not an MCAP file")
    assert summary["stiffness"] == []  # no loaded run
    assert "not analysed" in (folder / REPORT_HTML).read_text()


def test_a_report_with_no_log_it_can_analyse_is_an_error(tmp_path):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    result = invoke("analyze", "report", empty, "-o", tmp_path / "r")
    assert result.exit_code == 3 and "is empty" in error_line(result)
    assert not (tmp_path / "r").exists()


def test_a_log_given_twice_and_bad_jobs_are_refused(trio, tmp_path):
    result = invoke("analyze", "report", trio[0], trio[0], "-o", tmp_path / "r")
    assert result.exit_code == 3 and "given twice" in error_line(result)
    result = invoke("analyze", "report", trio[0], "-o", tmp_path / "r", "-j", 0)
    assert result.exit_code == 3 and "--jobs" in error_line(result)
    result = invoke("analyze", "report", trio[0])
    assert result.exit_code == 2


def test_the_text_output_names_the_page(trio, tmp_path):
    result = invoke("analyze", "report", trio[1], "-o", tmp_path / "r")
    assert result.exit_code == 0, result.output
    assert result.stdout.strip() == f"report of 1 log: {tmp_path / 'r' / REPORT_HTML}"


def test_a_loaded_log_without_an_unloaded_one_of_its_profile_is_named(trio, tmp_path):
    other = write_known_log(tmp_path / "other.mcap", load_g=50.0, sag_mm=1.0,
                            profile=known_profile([d * 0.5 for d in DISPLACEMENTS]))
    folder = tmp_path / "report"
    result = invoke("analyze", "report", trio[0], trio[1], other, "-o", folder, "-j", 1)
    assert result.exit_code == 0, result.output
    summary = json.loads((folder / REPORT_JSON).read_text())
    assert [s["reference"] for s in summary["stiffness"]] == [str(trio[0])]
    assert [e["loaded"] for e in summary["stiffness"][0]["loaded"]] == [str(trio[1])]
    assert summary["stiffness_unmatched"] == [str(other)]
    assert f"no stiffness for {other}" in (folder / REPORT_HTML).read_text()


def test_a_loaded_log_without_an_end_point_is_named_too(trio, tmp_path):
    """A loaded run on the arm (stream) measures no end point: it has no stiffness, and the
    report says so, as it does of a loaded simulated run with no unloaded one."""
    arm_run = write_known_log(tmp_path / "stream.mcap", load_g=100.0, end_points=False)
    folder = tmp_path / "report"
    result = invoke("analyze", "report", trio[0], trio[1], arm_run, "-o", folder, "-j", 1)
    assert result.exit_code == 0, result.output
    summary = json.loads((folder / REPORT_JSON).read_text())
    assert summary["stiffness_unmatched"] == [str(arm_run)]
    page = (folder / REPORT_HTML).read_text()
    assert f"no stiffness for {arm_run}: it holds no end-point trajectory" in page


@pytest.mark.parametrize("option", [("--profile", "p.csv"), ("--offset", "0.1"),
                                    ("--bus-channel", "can0")])
def test_raw_log_options_with_only_run_logs_are_refused(trio, tmp_path, option):
    """--profile, --offset and --bus-channel apply to raw CAN logs: with run logs alone they
    would be silently unused."""
    result = invoke("analyze", "report", *trio, "-o", tmp_path / "r", *option)
    assert result.exit_code == 3
    assert error_line(result) == (f"error: {option[0]} applies to raw CAN logs, and LOG… are all run "
                                  "logs (each holds its own profile and timing)")
    assert not (tmp_path / "r").exists()


def test_each_run_log_is_read_once_for_its_velocities_and_its_end_point(trio, monkeypatch):
    """A report's part of a run log reads the file once (a one-hour log takes ~30 s to read),
    with the velocity fields only, and still has the end-point trajectory for the stiffness."""
    import numpy as np

    import cdmtool.runlog.reader as reader
    from cdmtool.config import load_config
    from cdmtool.io.analysis_inputs import RUN_LOG_VELOCITY_FIELDS
    from cdmtool.io.report_assembly import analyse_for_report

    calls = []
    real = reader.read_run_log

    def counted(path, fields=None, reductions=(), frames=True):
        calls.append((str(path), fields))
        return real(path, fields, reductions, frames)

    monkeypatch.setattr(reader, "read_run_log", counted)
    part = analyse_for_report(str(trio[1]), load_config(None))
    assert part["error"] is None and calls == [(str(trio[1]), RUN_LOG_VELOCITY_FIELDS)]
    time, points = part["trajectory"]
    assert time.size >= 2 and points.shape == (time.size, 3) and np.isfinite(points).all()


def test_the_report_workers_do_not_import_the_cli(trio):
    """The workers of `analyze report` run io.report_assembly, not the CLI module."""

    code = ("import sys; from cdmtool.config import load_config; "
            "from cdmtool.io.report_assembly import analyse_for_report; "
            f"part = analyse_for_report({str(trio[0])!r}, load_config(None)); "
            "assert part['error'] is None, part['error']; "
            "print(sorted(m for m in sys.modules if m.startswith('cdmtool.cli')))")
    out = run_fresh(code)
    assert out.strip() == "[]"
