"""Run logs built from known signals for the `cdmtool analyze` tests (imported by the other
test_analyze* files), and what `analyze` does with broken or unsuitable inputs: one line
``error: …`` and the documented exit code, never a traceback or a silently wrong number."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cdmtool.cli.main import cli
from cdmtool.config import Config, to_toml
from cdmtool.planning.convolution import convolution_profile
from cdmtool.planning.limits import MoveLimits
from cdmtool.runlog.schema import TICK_CABLE_FIELDS
from cdmtool.runlog.writer import RunLogWriter

PERIOD = 1e-3
N_CABLES = 12
#: the moves of the known logs: cable c moves DISPLACEMENTS[c − 1] mm (long and short cases)
DISPLACEMENTS = [10.0, -4.0, 2.0, 0.5, -8.0, 6.0, 0.0, 3.0, -1.0, 12.0, -0.2, 5.0]
PRE, POST = 300, 400


def cable_errors() -> np.ndarray:
    """The known velocity error of each cable (mm/s): cable c is off by 0.002·c − 0.011."""
    return 0.002 * np.arange(1, N_CABLES + 1) - 0.011


def profile_csv(profile) -> bytes:
    from cdmtool.io.profiles import profile_table, write_csv

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "profile.csv"
        write_csv(profile_table(profile), str(path), threads=1)
        return path.read_bytes()


def known_profile(displacements=DISPLACEMENTS):
    return convolution_profile(displacements, MoveLimits(), 1000.0, "none")


def write_known_log(path: Path, *, error: np.ndarray | None = None, drop=(), late=(),
                    load_g: float = 0.0, sag_mm: float = 0.0, attach: bool = True,
                    ticks: bool = True, profile=None, end_point=None,
                    end_points: bool = True, rate: np.ndarray | None = None) -> Path:
    """A run log of the known profile played from tick PRE, commanded velocity v_c = desired
    + ``rate`` (ė, (ticks, cables), default 0; the compensation e its running sum), measured
    velocity = v_c + ``error`` (per cable, default :func:`cable_errors`); ticks ``drop`` left
    out, ticks
    ``late`` 0.6 ms late (late: over half a period); end points every 10 ticks rising 30 mm during the move and sagging
    ``sag_mm`` (the load's), or ``end_point(t) -> (n, 3)``; none with ``end_points`` False
    (a run on the arm, where nothing measures the end point)."""
    profile = known_profile() if profile is None else profile
    csv = profile_csv(profile)
    n = PRE + profile.n_samples + POST
    v_desired = np.zeros((n, N_CABLES))
    v_desired[PRE:PRE + profile.n_samples, :profile.n_cables] = profile.velocity
    x_desired = np.cumsum(v_desired, axis=0) * PERIOD
    rate = np.zeros((n, N_CABLES)) if rate is None else rate
    v_command = v_desired + rate
    compensation = np.cumsum(rate, axis=0) * PERIOD
    v = v_command + (cable_errors() if error is None else error)
    x = np.cumsum(v, axis=0) * PERIOD  # measured positions that agree with v
    time = np.arange(n) * PERIOD
    metadata = {"config": to_toml(Config()), "tick_period_s": repr(PERIOD),
                "move_start_s": repr(PRE * PERIOD), "load_g": repr(load_g), "gravity": "9.81",
                "impedance": "false", "profile_sha256": hashlib.sha256(csv).hexdigest(),
                "simulated": "true"}
    attachments = (("profile.csv", "text/csv", csv),) if attach else ()
    if end_point is None:
        def end_point(t):
            lift = 30.0 * np.clip((t - PRE * PERIOD) / (profile.n_samples * PERIOD), 0, 1)
            return np.column_stack([400.0 + 0 * t, 0 * t, lift - sag_mm])
    points = end_point(time)
    skip, slow = set(drop), set(late)
    with RunLogWriter(path, N_CABLES, metadata=metadata, attachments=attachments) as log:
        for k in range(n):
            if ticks and k not in skip:
                row = {name: np.zeros(N_CABLES) for name in TICK_CABLE_FIELDS}
                row["v_desired_mm_s"] = v_desired[k]
                row["x_desired_mm"] = x_desired[k]
                row["v_mm_s"] = v[k]
                row["v_command_mm_s"] = v_command[k]
                row["x_command_mm"] = x_desired[k] + compensation[k]
                row["compensation_mm"] = compensation[k]
                row["x_mm"] = x[k]
                log.tick(time[k], row, late_us=600.0 if k in slow else 0.0)
            if end_points and k % 10 == 0:
                log.end_point(time[k], points[k])
    return path


@pytest.fixture(scope="session")
def known_log(tmp_path_factory) -> Path:
    return write_known_log(tmp_path_factory.mktemp("known") / "run.mcap")


def invoke(*args: str):
    result = CliRunner().invoke(cli, [str(a) for a in args])
    assert "Traceback" not in result.output, result.output
    return result


def error_line(result) -> str:
    lines = [line for line in result.output.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1, result.output
    return lines[0]


def test_the_known_log_reads_back_as_written(known_log):
    from cdmtool.runlog.reader import read_run_log

    log = read_run_log(known_log)
    assert log.complete and log.n_cables == N_CABLES
    profile = known_profile()
    assert len(log.ticks) == PRE + profile.n_samples + POST
    assert "profile.csv" in log.attachments


# --- bad input ------------------------------------------------------------------------------

def test_an_empty_log_is_refused(tmp_path):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    result = invoke("analyze", "velocity", empty)
    assert result.exit_code == 3 and "is empty" in error_line(result)


def test_a_file_that_is_not_mcap_is_refused(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(os.urandom(300))
    result = invoke("analyze", "velocity", junk)
    assert result.exit_code == 3 and "not an MCAP file" in error_line(result)


def test_a_log_cut_inside_its_header_is_refused(known_log, tmp_path):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(known_log.read_bytes()[:12])
    result = invoke("analyze", "velocity", cut)
    assert result.exit_code == 3 and "truncated inside its header" in error_line(result)


def test_a_log_cut_before_its_ticks_says_it_has_none(known_log, tmp_path):
    cut = tmp_path / "cut.mcap"
    data = known_log.read_bytes()
    cut.write_bytes(data[:4000])
    result = invoke("analyze", "velocity", cut)
    assert result.exit_code == 3
    assert "no ticks" in error_line(result) and "cut" in error_line(result)


def test_a_log_cut_in_the_middle_is_analysed_up_to_its_cut_and_says_so(tmp_path):
    whole = write_known_log(tmp_path / "whole.mcap")
    data = whole.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) * 2 // 3])
    result = invoke("analyze", "velocity", cut, "--json")
    if result.exit_code == 3:  # the cut fell before the first complete chunk of ticks
        assert "no ticks" in error_line(result)
        return
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert any("cut" in n for n in summary["notes"])


def test_corrupt_bytes_inside_a_log_end_its_reading_there(tmp_path):
    whole = write_known_log(tmp_path / "whole.mcap")
    data = bytearray(whole.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = os.urandom(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    result = invoke("analyze", "velocity", bad, "--json")
    assert result.exit_code in (0, 3), result.output
    if result.exit_code == 0:
        assert json.loads(result.stdout)["notes"]  # read up to the damage, and said so


def test_a_log_without_ticks_is_refused(tmp_path):
    path = write_known_log(tmp_path / "noticks.mcap", ticks=False)
    result = invoke("analyze", "velocity", path)
    assert result.exit_code == 3 and "no ticks" in error_line(result)


def test_a_profile_of_more_cables_than_the_log_is_refused(tmp_path):
    from cdmtool.errors import InputError
    from cdmtool.io.analysis_inputs import run_log_velocity
    from cdmtool.runlog.reader import read_run_log

    path = write_known_log(tmp_path / "run.mcap")
    log = read_run_log(path)
    wide = known_profile(DISPLACEMENTS + [1.0])
    log.attachments["profile.csv"] = profile_csv(wide)
    with pytest.raises(InputError, match="profile.csv: has columns of cable 13"):
        run_log_velocity(log, Config())


def test_ticks_that_do_not_follow_their_attached_profile_are_refused(tmp_path):
    other = known_profile([d * 0.5 for d in DISPLACEMENTS])
    path = write_known_log(tmp_path / "run.mcap")
    from cdmtool.errors import InputError
    from cdmtool.io.analysis_inputs import run_log_velocity
    from cdmtool.runlog.reader import read_run_log

    log = read_run_log(path)
    log.attachments["profile.csv"] = profile_csv(other)
    with pytest.raises(InputError, match="do not follow its attached profile"):
        run_log_velocity(log, Config())


def test_options_of_raw_logs_do_not_apply_to_a_run_log(known_log):
    for option in (("--offset", "1"), ("--profile", "p.csv"), ("--bus-channel", "can0")):
        result = invoke("analyze", "velocity", known_log, *option)
        assert result.exit_code == 3 and "does not apply to run log" in error_line(result)


def test_a_missing_log_or_a_folder_is_a_file_error(tmp_path):
    for path in (tmp_path / "missing.mcap", tmp_path):
        result = invoke("analyze", "velocity", path)
        assert result.exit_code == 5, result.output
        error_line(result)


def test_an_output_folder_that_is_a_file_or_cannot_be_written_is_refused_first(known_log,
                                                                               tmp_path):
    file = tmp_path / "file"
    file.write_text("x")
    for target in (file, "/proc/cdmtool-analyze"):
        result = invoke("analyze", "velocity", known_log, "-o", target)
        assert result.exit_code == 5, result.output
        error_line(result)
        result = invoke("analyze", "report", known_log, "-o", target)
        assert result.exit_code == 5, result.output


def test_negative_thresholds_are_refused(known_log):
    result = invoke("analyze", "velocity", known_log, "--max-error-accel", "-1")
    assert result.exit_code == 3 and "--max-error-accel" in error_line(result)
    result = invoke("analyze", "velocity", known_log, "--max-error-constant", "nan")
    assert result.exit_code == 3 and "--max-error-constant" in error_line(result)
