"""Issue 15 §1: the reference of the velocity error. Per cable and phase the tracking error
v − v_c (what the drive did with what it was told) and the deviation from the plan v − v_d
(with the compensation ė and e impedance added); the bands judge the tracking error by
default, and every output says which number is which."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from test_analyze_logs import (
    N_CABLES,
    PRE,
    cable_errors,
    error_line,
    invoke,
    known_profile,
    write_known_log,
)

from cdmtool.analysis.tracking import (
    DEVIATION,
    MOVING_PHASES,
    TRACKING_ERROR,
    band_violations,
    error_bands,
    largest_errors,
    motion_phases,
)
from cdmtool.planning.limits import MoveLimits

LIMITS = MoveLimits()
#: the compensation rate ė of the known log with impedance: 0.05 mm/s while cable c moves,
#: signed by c's parity (far outside the paper's bands, as the issue's runs were)
RATE = 0.05


def _rate(profile) -> np.ndarray:
    n = PRE + profile.n_samples + 400
    rate = np.zeros((n, N_CABLES))
    moving = np.abs(profile.velocity) > 0
    signs = np.where(np.arange(N_CABLES) % 2 == 0, 1.0, -1.0)
    rate[PRE:PRE + profile.n_samples] = RATE * moving * signs
    return rate


@pytest.fixture(scope="module")
def impedance_log(tmp_path_factory):
    return write_known_log(tmp_path_factory.mktemp("imp") / "run.mcap",
                           rate=_rate(known_profile()))


def _json(result) -> dict:
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
       st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3),
       st.floats(-2.0, 2.0))
def test_the_tracking_error_is_against_v_c_the_deviation_against_v_d(rate, error, e):
    profile = known_profile(np.array([4.0, -1.0, 0.7]))
    v_d = profile.velocity
    moving = np.abs(v_d) > 0
    v_c = v_d + np.asarray(rate) * moving
    v = v_c + np.asarray(error) * moving
    compensation = np.full(v_d.shape, e)
    phases = motion_phases(v_d, profile.acceleration, LIMITS)
    bands = error_bands(profile.time, v_d, v_c, v, phases, compensation)
    assert bands["judged_error"] == TRACKING_ERROR
    for c, cable in enumerate(bands["cables"]):
        for p in MOVING_PHASES:
            if not cable[p]["samples"]:
                continue
            assert cable[p] == cable[TRACKING_ERROR][p]    # the phase keys: the judged one
            assert cable[TRACKING_ERROR][p]["max_mm_s"] == pytest.approx(error[c], abs=1e-12)
            assert cable[DEVIATION][p]["max_mm_s"] == pytest.approx(error[c] + rate[c],
                                                                   abs=1e-12)
            assert cable["compensation"][p]["rate_max_abs_mm_s"] == pytest.approx(
                abs(rate[c]), abs=1e-12)
            assert cable["compensation"][p]["max_abs_mm"] == pytest.approx(abs(e))
    # judged by the deviation, the same numbers at the phase keys are v − v_d's
    dev = error_bands(profile.time, v_d, v_c, v, phases, compensation, DEVIATION)
    assert all(c[p] == c[DEVIATION][p] for c in dev["cables"] for p in MOVING_PHASES)
    largest = largest_errors(v_d, v_c, v, phases != 0)
    assert largest["max_tracking_error_mm_s"] == pytest.approx(max(map(abs, error)), abs=1e-12)
    assert largest["max_deviation_mm_s"] == pytest.approx(
        max(abs(a + b) for a, b in zip(error, rate)), abs=1e-12)


def test_with_impedance_off_the_two_errors_are_the_same():
    profile = known_profile(np.array([4.0, -1.0, 0.7]))
    v = profile.velocity + 0.004
    phases = motion_phases(profile.velocity, profile.acceleration, LIMITS)
    bands = error_bands(profile.time, profile.velocity, profile.velocity, v, phases)
    for cable in bands["cables"]:
        assert cable[TRACKING_ERROR] == cable[DEVIATION]
        assert all(s["rate_max_abs_mm_s"] in (0.0, None) for s in cable["compensation"].values())


def test_without_v_c_only_the_deviation_is_reported_and_judged():
    profile = known_profile(np.array([4.0, -1.0, 0.7]))
    phases = motion_phases(profile.velocity, profile.acceleration, LIMITS)
    bands = error_bands(profile.time, profile.velocity, None, profile.velocity + 0.02, phases)
    assert bands["judged_error"] == DEVIATION and set(bands["errors"]) == {DEVIATION}
    assert all(c[TRACKING_ERROR] is None for c in bands["cables"])
    assert band_violations(bands)[0].startswith("cable 01 constant: deviation from the "
                                                "plan v − v_d 0.02 mm/s outside")


def test_a_run_log_with_impedance_is_judged_by_its_tracking_error(impedance_log):
    """The known log's tracking error is within ±0.013 mm/s, its deviation ±0.063: the
    bands and --max-error-* judge the tracking error, unless --judge deviation."""
    out = _json(invoke("analyze", "velocity", impedance_log, "--json"))
    assert out["judged_error"] == TRACKING_ERROR and set(out["errors"]) == {TRACKING_ERROR,
                                                                           DEVIATION}
    assert "v − v_c" in out["errors"][TRACKING_ERROR]
    error = cable_errors()
    for c, cable in enumerate(out["cables"]):
        sign = 1.0 if c % 2 == 0 else -1.0
        for p in MOVING_PHASES:
            if cable[p]["samples"]:
                assert cable[p]["max_mm_s"] == pytest.approx(error[c], abs=1e-9)
                assert cable[DEVIATION][p]["max_mm_s"] == pytest.approx(error[c] + sign * RATE,
                                                                       abs=1e-9)
                assert cable["compensation"][p]["rate_max_abs_mm_s"] == pytest.approx(RATE)
    gate = ("--max-error-accel", 0.03, "--max-error-constant", 0.014)
    assert invoke("analyze", "velocity", impedance_log, *gate).exit_code == 0
    judged = invoke("analyze", "velocity", impedance_log, *gate, "--judge", "deviation",
                    "--json")
    assert judged.exit_code == 1
    lines = json.loads(judged.stdout)["exceeded"]
    assert lines and all("deviation from the plan v − v_d" in line for line in lines)


def test_the_json_says_the_phases_outside_the_paper_s_bands_as_the_text_does(impedance_log):
    """Issue 15 §5: `--json` lacked the "outside the paper's bands" note the text printed."""
    out = _json(invoke("analyze", "velocity", impedance_log, "--json"))
    outside = band_violations(out)
    assert outside       # the known log's ±0.013 mm/s leaves the paper's ±0.01
    said = [n for n in out["notes"] if "outside the paper's bands" in n]
    assert len(said) == 1 and said[0].startswith(f"{len(outside)} cable phase")
    assert said[0].endswith(f"outside the paper's bands, e.g. {outside[0]}")
    text = invoke("analyze", "velocity", impedance_log)
    assert f"note: {said[0]}" in text.stderr.splitlines()
    gated = _json(invoke("analyze", "velocity", impedance_log, "--max-error-accel", 1,
                         "--max-error-constant", 1, "--json"))
    assert not any("paper's bands" in n for n in gated["notes"])   # judged by the given ones


def test_the_text_csvs_and_figure_say_which_error_is_which(impedance_log, tmp_path):
    result = invoke("analyze", "velocity", impedance_log, "-o", tmp_path / "out")
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0].startswith("tracking error v − v_c [mm/s] per phase, judged")
    assert any(line.startswith("deviation from the plan v − v_d [mm/s]") and "ė" in line
               for line in lines)
    rows = list(csv.DictReader((tmp_path / "out" / "velocity_cables.csv").open()))
    assert rows[0]["judged_error"] == TRACKING_ERROR
    assert float(rows[0]["tracking_acceleration_max_mm_s"]) == pytest.approx(cable_errors()[0])
    assert float(rows[0]["deviation_acceleration_max_mm_s"]) == pytest.approx(
        cable_errors()[0] + RATE)
    assert float(rows[0]["compensation_rate_acceleration_max_abs_mm_s"]) == pytest.approx(RATE)
    modules = list(csv.DictReader((tmp_path / "out" / "velocity_modules.csv").open()))
    assert modules[0]["judged_error"] == TRACKING_ERROR and modules[0][
        "deviation_constant_max_mm_s"]


def test_the_report_names_both_errors(impedance_log, tmp_path):
    result = invoke("analyze", "report", impedance_log, "-o", tmp_path / "r", "-j", "1")
    assert result.exit_code == 0, result.output
    html = (tmp_path / "r" / "report.html").read_text()
    assert "tracking error v − v_c [mm/s] per cable (shaded" in html
    assert "deviation from the plan v − v_d [mm/s] per cable (not judged)" in html
    log = json.loads((tmp_path / "r" / "report.json").read_text())["logs"][0]
    assert log["velocity"]["judged_error"] == TRACKING_ERROR


def test_a_log_without_v_c_is_not_judged_by_a_tracking_error(tmp_path):
    """A raw log holds currents, not v_c: --judge tracking is refused, one line, exit 3."""
    from test_analyze_logs import profile_csv
    from test_analyze_raw import raw_frames, write_python_can

    profile = known_profile()
    path = tmp_path / "can.log"
    write_python_can(path, raw_frames(profile))
    csv_path = tmp_path / "p.csv"
    csv_path.write_bytes(profile_csv(profile))
    out = _json(invoke("analyze", "velocity", path, "--profile", csv_path, "--json"))
    assert out["judged_error"] == DEVIATION and list(out["errors"]) == [DEVIATION]
    assert any("holds currents, not the commanded velocity v_c" in n and
               "run log (MCAP) of the same run gives the tracking error" in n
               for n in out["notes"])
    refused = invoke("analyze", "velocity", path, "--profile", csv_path, "--judge",
                     "tracking")
    assert refused.exit_code == 3
    assert "holds no commanded velocity v_c" in error_line(refused)


def test_sim_run_prints_and_reports_both_numbers(tmp_path):
    """With impedance and 100 g the deviation from the plan is far larger than the tracking
    error (the issue: 0.26 against 0.0012 mm/s at constant velocity)."""
    profile = tmp_path / "move.csv"
    assert invoke("plan", "move", "-d", "2,-1,-1,2,-1,-1", "-o", profile).exit_code == 0
    ran = invoke("sim", "run", profile, "--load-g", 100, "--impedance", "-o",
                 tmp_path / "run.mcap", "--json")
    out = _json(ran)
    assert out["judged_error"] == TRACKING_ERROR
    assert out["max_tracking_error_mm_s"] < out["max_deviation_mm_s"]
    worst = max(c[TRACKING_ERROR][p]["rms_mm_s"] or 0 for c in out["cables"]
                for p in MOVING_PHASES)
    worst_dev = max(c[DEVIATION][p]["rms_mm_s"] or 0 for c in out["cables"]
                    for p in MOVING_PHASES)
    assert worst < worst_dev
    # the run log's analysis gives the same two numbers per cable and phase
    again = _json(invoke("analyze", "velocity", tmp_path / "run.mcap", "--json"))
    for ours, theirs in zip(again["cables"], out["cables"]):
        for key in (TRACKING_ERROR, DEVIATION):
            assert ours[key] == theirs[key]
    text = invoke("sim", "run", profile, "--load-g", 100, "--impedance", "-o",
                  tmp_path / "run2.mcap")
    assert text.exit_code == 0, text.output
    assert "while moving: max tracking error |v − v_c|" in text.stdout
    assert text.stdout.startswith("tracking error v − v_c [mm/s] per phase")
