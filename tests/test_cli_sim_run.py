"""`cdmtool sim run` end to end through click's CliRunner: the report and its JSON, the run
log (read back by `cdmtool log info`), Fig. 9, and every bad input refused before the run
with one line and its exit code, no log left behind."""

import json
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings, strategies as st

from cdmtool.cli import sim_run
from cdmtool.cli.main import cli

PROFILES = Path(__file__).parent / "files" / "profiles"
SMALL = PROFILES / "small.csv"  # 3 cables, 0.2 s, planned by `plan move -d 0.05,-0.03,0.02`
TINY = PROFILES / "tiny.csv"    # 1 cable, 6 samples, no sidecar
POSE = ("--to-joints", 0, 1, 0, 0, 0, 0, 0, 0)


def run(*args, **kw):
    return CliRunner().invoke(cli, [str(a) for a in args], **kw)


def run_json(*args):
    r = run("sim", "run", *args, "--json")
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def test_a_profile_runs_and_reports_every_cable_phase_and_the_log(tmp_path):
    log = tmp_path / "run.mcap"
    r = run("sim", "run", SMALL, "-o", log)
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert lines[0].startswith("tracking error v − v_c [mm/s] per phase")
    assert [line.split()[0] for line in lines[2:14]] == [f"{c:02d}" for c in range(1, 13)]
    assert "end-point error" in r.stdout and f"log: {log}" in r.stdout
    assert "peak tension" in r.stdout
    assert f"wrote {log}" in r.stderr
    info = run("log", "info", log, "--json")
    assert info.exit_code == 0, info.output
    out = json.loads(info.stdout)
    assert out["complete"] and out["channels"]["/cdmtool/tick"] > 200
    assert out["metadata"]["desired_tension"] == "tare"
    assert out["metadata"]["profile_path"] == str(SMALL)


def test_the_json_has_the_documented_fields(tmp_path):
    out = run_json(SMALL, "-o", tmp_path / "r.mcap")
    assert {"cables", "modules", "end_point_error_mm", "log", "desired_tension_source",
            "impedance", "load_g"} <= set(out)
    assert [c["cable"] for c in out["cables"]] == list(range(1, 13))
    for cable in out["cables"]:
        assert {"acceleration", "constant", "deceleration", "peak_tension_n",
                "peak_current_a"} <= set(cable)
        for phase in ("acceleration", "constant", "deceleration"):
            assert {"min_mm_s", "max_mm_s", "rms_mm_s", "samples"} <= set(cable[phase])
        assert cable["peak_tension_n"] > 0
    moving = out["cables"][0]
    assert moving["acceleration"]["samples"] > 50 and moving["deceleration"]["samples"] > 50
    assert moving["constant"]["samples"] == 0  # a short move has no cruise
    assert out["cables"][5]["acceleration"]["samples"] == 0  # cable 06 is not in the profile
    assert [m["cables"] for m in out["modules"]] == [[1, 2, 3], [4, 5, 6], [7, 8, 9],
                                                     [10, 11, 12]]
    assert out["modules"][0]["acceleration"]["samples"] == sum(
        c["acceleration"]["samples"] for c in out["cables"][:3])
    assert out["log"] == str(tmp_path / "r.mcap")
    assert (out["desired_tension_source"], out["impedance"], out["load_g"]) == ("tare", True, 0.0)
    assert out["stop_reason"] == "done"
    assert 0 <= out["end_point_error_mm"] < 1.0


def test_a_pose_is_planned_here_and_takes_the_models_tensions(tmp_path):
    out = run_json(*POSE, "--from-joints", 0, 0.5, 0, 0, 0, 0, 0, 0, "-o", tmp_path / "p.mcap")
    assert out["desired_tension_source"] == "model"
    assert sum(c["acceleration"]["samples"] for c in out["cables"]) > 0
    assert out["end_point_error_mm"] < 1.0
    point = run_json("--to-point", 399.9, 0, 5, "-o", tmp_path / "q.mcap")
    assert point["desired_tension_source"] == "model"


def test_a_planned_profile_with_a_pose_starts_from_it(tmp_path):
    """A profile written by `plan move --to-joints` carries its start pose in the sidecar:
    F_d comes from the model, and --from-joints is accepted only where it agrees."""
    profile = tmp_path / "bend.csv"
    start = (0, 0.5, 0, 0, 0, 0, 0, 0)
    r = run("plan", "move", *POSE, "--from-joints", *start, "-o", profile)
    assert r.exit_code == 0, r.output
    out = run_json(profile, "--from-joints", *start, "-o", tmp_path / "a.mcap")
    assert out["desired_tension_source"] == "model"
    r = run("sim", "run", profile, "--from-joints", *POSE[1:], "-o", tmp_path / "b.mcap")
    assert r.exit_code == 3 and "differs from the start pose" in r.stderr
    assert not (tmp_path / "b.mcap").exists()


def test_impedance_desired_tension_seed_and_load_reach_the_run(tmp_path):
    base = run_json(TINY, "-o", tmp_path / "a.mcap")
    off = run_json(TINY, "--no-impedance", "-o", tmp_path / "b.mcap")
    assert base["impedance"] is True and off["impedance"] is False
    on = run_json(TINY, "--impedance", "-o", tmp_path / "b2.mcap")
    assert on == {**base, "log": on["log"]}
    assert json.loads(run("log", "info", tmp_path / "b.mcap", "--json").stdout)[
        "metadata"]["impedance"] == "false"
    constant = run_json(TINY, "--desired-tension", 20, "-o", tmp_path / "c.mcap")
    assert constant["desired_tension_source"] == "constant"
    logged = run_json(TINY, "--desired-tension", tmp_path / "a.mcap", "-o", tmp_path / "d.mcap")
    assert logged["desired_tension_source"] == "log"
    again = run_json(TINY, "-o", tmp_path / "e.mcap")
    other = run_json(TINY, "--seed", 7, "-o", tmp_path / "f.mcap")
    assert again["cables"] == base["cables"] and other["cables"] != base["cables"]
    loaded = run_json(TINY, "--load-g", 100, "--desired-tension", "model",
                      "-o", tmp_path / "g.mcap")
    assert loaded["load_g"] == 100.0
    assert loaded["cables"][0]["peak_tension_n"] != base["cables"][0]["peak_tension_n"]
    tenth = run_json(TINY, "--gravity", 10, "-o", tmp_path / "h.mcap")
    assert tenth["cables"] != base["cables"]


def test_plot_draws_fig_9(tmp_path):
    r = run("sim", "run", SMALL, "-o", tmp_path / "r.mcap", "--plot", tmp_path / "fig9.png")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "fig9.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"wrote {tmp_path / 'fig9.png'}" in r.stderr


def test_the_default_log_goes_to_logs_with_a_name_that_sorts_by_time(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    before = time.strftime("%Y%m%d-%H%M%S")
    out = run_json(TINY)
    after = time.strftime("%Y%m%d-%H%M%S")
    path = Path(out["log"])
    assert path.parent == Path("logs") and path.exists()
    assert before <= path.name[:15] <= after and path.name.endswith("-sim.mcap")


def test_a_name_taken_in_the_same_second_gets_the_next_one_and_still_sorts(tmp_path):
    now = time.mktime((2026, 12, 14, 10, 15, 0, 0, 0, -1))
    first = sim_run.default_log_path(now, tmp_path)
    assert first.name == "20261214-101500-sim.mcap"
    first.touch()
    second = sim_run.default_log_path(now, tmp_path)
    second.touch()
    third = sim_run.default_log_path(now, tmp_path)
    later = sim_run.default_log_path(now + 1, tmp_path)
    names = [p.name for p in (first, second, third, later)]
    assert names[1:3] == ["20261214-101500-sim_2.mcap", "20261214-101500-sim_3.mcap"]
    assert sorted(names) == names


def test_a_long_run_shows_a_progress_bar_at_a_terminal(tmp_path, monkeypatch):
    import cdmtool.cli.common as common

    monkeypatch.setattr(sim_run, "PROGRESS_AFTER_S", 0.0)
    monkeypatch.setattr(common, "stderr_is_terminal", lambda: True)
    r = run("sim", "run", SMALL, "-o", tmp_path / "r.mcap", "--json")
    assert r.exit_code == 0, r.output
    assert "simulating" in r.stderr
    json.loads(r.stdout)  # the bar stays off stdout


def test_no_bar_when_stderr_is_not_a_terminal(tmp_path, monkeypatch):
    """In a script the bar would be a stray line before the output, or before an error's one
    line."""
    monkeypatch.setattr(sim_run, "PROGRESS_AFTER_S", 0.0)
    r = run("sim", "run", SMALL, "-o", tmp_path / "r.mcap", "--json")
    assert r.exit_code == 0, r.output
    assert "simulating" not in r.stderr


def test_a_short_run_shows_none(tmp_path):
    r = run("sim", "run", TINY, "-o", tmp_path / "r.mcap")
    assert r.exit_code == 0 and "simulating" not in r.stderr


def test_the_help_says_a_tare_with_the_load_on_hides_the_load():
    r = run("sim", "run", "--help")
    assert r.exit_code == 0
    text = " ".join(r.stdout.split())
    assert "a tare hides the load" in text and "hangs from the start" in text


BAD = [
    ((), 3, "give the move: a PROFILE file"),
    ((SMALL, *POSE), 3, "give one of PROFILE, --to-joints, --to-point (got PROFILE and"),
    ((*POSE, "--to-point", 380, 0, 60), 3, "(got --to-joints and --to-point)"),
    ((SMALL, "--from-joints", 0, 1, 0, 0, 0, 0, 0, 0), 3,
     "--from-joints does not apply to"),
    ((TINY, "--load-g", -1), 3, "--load-g must be ≥ 0 g (got -1)"),
    ((TINY, "--load-g", "nan"), 3, "--load-g must be finite"),
    ((TINY, "--gravity", -9.81), 3, "--gravity must be ≥ 0"),
    ((TINY, "--seed", -1), 3, "--seed must be ≥ 0 (got -1)"),
    ((TINY, "--desired-tension", "lots"), 2, "'lots' is not model, tare, a tension in N"),
    ((TINY, "--desired-tension", -2), 3, "--desired-tension must be ≥ 0 N (got -2)"),
    ((TINY, "--desired-tension", "inf"), 3, "--desired-tension must be finite"),
    ((TINY, "--desired-tension", "none.mcap"), 5, "none.mcap"),
    ((PROFILES / "nothing.csv",), 5, "cannot read"),
    ((PROFILES / "rate_500hz.csv",), 3, "sampled at 500 Hz"),
    ((PROFILES / "too_fast.csv",), 3, "the motor reaches 8.285 mm/s"),
    ((PROFILES / "thirteen_cables.csv",), 3, "the arm has 12 cables"),
    ((TINY, "-o", "run.txt"), 3, "the run log must end in .mcap"),
    ((TINY, "--plot", "fig.xyz"), 3, "the figure must end in"),
    (("", ), 2, "the path is empty"),
    ((*POSE[:-1],), 2, "--to-joints"),
    ((TINY, "--seed", 1, "--seed", 2), 2, "--seed is given more than once"),
]


@pytest.mark.parametrize("args, code, words", BAD, ids=[b[2][:40] for b in BAD])
def test_bad_input_is_one_line_and_its_exit_code_before_any_run(tmp_path, monkeypatch, args,
                                                               code, words):
    monkeypatch.chdir(tmp_path)
    r = run("sim", "run", *args)
    assert r.exit_code == code, r.output
    assert words in r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in r.stderr
    assert not Path("logs").exists() and not list(Path().glob("*.mcap"))


@pytest.mark.parametrize("pose, words", [
    ({"from_joints_deg": [1, 2]}, "pose.from_joints_deg must be 8 numbers (degrees)"),
    ("straight", "pose.from_joints_deg must be 8 numbers"),
    ({"from_joints_deg": [0] * 8, "to_joints_deg": [0] * 7 + [None]},
     "pose.to_joints_deg must be 8 numbers"),
])
def test_a_sidecar_pose_that_is_not_a_pose_is_refused(tmp_path, pose, words):
    profile = tmp_path / "p.csv"
    profile.write_bytes(TINY.read_bytes())
    (tmp_path / "p.json").write_text(json.dumps({"pose": pose}))
    r = run("sim", "run", profile, "-o", tmp_path / "r.mcap")
    assert r.exit_code == 3 and words in r.stderr and str(tmp_path / "p.json") in r.stderr
    assert not (tmp_path / "r.mcap").exists()


def test_an_existing_log_is_never_overwritten(tmp_path):
    log = tmp_path / "run.mcap"
    log.write_bytes(b"an earlier run")
    r = run("sim", "run", TINY, "-o", log)
    assert r.exit_code == 5 and f"run log {log} already exists" in r.stderr
    assert log.read_bytes() == b"an earlier run"


def test_the_desired_tension_log_may_not_be_the_log_this_run_writes(tmp_path):
    log = tmp_path / "a.mcap"
    assert run("sim", "run", TINY, "-o", log).exit_code == 0
    r = run("sim", "run", TINY, "-o", tmp_path / "b.mcap", "--desired-tension", tmp_path / "b.mcap")
    assert r.exit_code == 3 and "is the run log this run writes" in r.stderr
    assert not (tmp_path / "b.mcap").exists()
    # the same file, named another way
    r = run("sim", "run", TINY, "-o", tmp_path / "b.mcap", "--desired-tension",
            f"{tmp_path}/./x/../b.mcap")
    assert r.exit_code == 3 and "is the run log this run writes" in r.stderr


def test_a_figure_that_cannot_be_written_is_refused_before_the_run(tmp_path):
    (tmp_path / "fig.png").mkdir()
    r = run("sim", "run", TINY, "-o", tmp_path / "r.mcap", "--plot", tmp_path / "fig.png")
    assert r.exit_code == 5 and "it is a folder" in r.stderr
    assert not (tmp_path / "r.mcap").exists()


def test_the_figure_bands_follow_the_phases():
    from cdmtool.analysis.tracking import ACCELERATION, CONSTANT, DECELERATION, REST
    from cdmtool.io.loop_figures import phase_band

    phases = np.array([[REST, REST, REST], [ACCELERATION, REST, REST],
                       [CONSTANT, ACCELERATION, REST], [DECELERATION, DECELERATION, REST]])
    band = phase_band(phases)
    assert np.isnan(band[0]) and band[1:].tolist() == [0.03, 0.01, 0.03]


def test_the_figure_draws_synthetic_runs_of_any_cable_count(tmp_path):
    from cdmtool.analysis.tracking import motion_phases
    from cdmtool.io.loop_figures import plot_tracking
    from cdmtool.planning.convolution import convolution_profile
    from cdmtool.planning.limits import MoveLimits

    for n in (1, 12):
        profile = convolution_profile(np.linspace(-2, 3, n), MoveLimits())
        phases = motion_phases(profile.velocity, profile.acceleration, MoveLimits())
        measured = profile.velocity + 0.004 * np.sin(np.arange(profile.n_samples))[:, None]
        path = plot_tracking(tmp_path / f"f{n}.png", profile.time, measured, profile.velocity,
                             phases)
        assert path.stat().st_size > 10_000
    assert not list(tmp_path.glob("*.part")) and not list(tmp_path.glob(".*"))


@pytest.mark.parametrize("args, reason", [
    (("--desired-tension", "490"), "slack: tension"),
    (("--load-g", "5000"), "slack: tension"),
], ids=["desired-490", "load-5000"])
def test_sim_run_fails_as_the_arm_would_with_streams_reason_and_exit_8(tmp_path, args, reason):
    """`sim run --desired-tension 490` ended "done", exit 0, every tension near 0, and
    `--load-g 5000` with a 544 mm end-point error: now the checks `stream` makes
    (cdmtool.runtime.faults: a slack cable here) stop them, with zero current, the fault in
    the log and the summary, and exit 8 as `stream` exits."""
    from cdmtool.runlog.reader import read_run_log

    log = tmp_path / "r.mcap"
    r = run("sim", "run", "--to-joints", "0", "12", "0", "0", "0", "10", "8", "0", *args,
            "-o", log, "--json")
    assert r.exit_code == 8, r.output
    out = json.loads(r.stdout)
    assert out["stop_reason"].startswith("fault: cable ") and reason in out["stop_reason"]
    assert "below stream.slack_tension 2 N" in out["stop_reason"]
    assert [e["kind"] for e in out["events"]][-2:] == ["fault", "stop"]  # as the log holds them
    assert r.stderr.splitlines()[-1] == (f"error: the run stopped: {out['stop_reason']} (zero "
                                         f"current sent to every motor; its log: {log})")
    logged = read_run_log(log)
    assert logged.complete and logged.events.iloc[-1]["kind"] == "stop"
    assert logged.events.iloc[-1]["reason"] == out["stop_reason"]
    assert "Traceback" not in r.output


def test_sim_runs_fault_is_the_stream_s_own_check():
    """The message of a simulated fault comes from the function `stream` names its faults
    with, on the same limits: the same reason for the same readings."""
    from cdmtool.config import Config
    from cdmtool.runtime.faults import RunLimits, limit_fault

    limits = RunLimits.of(Config())
    tension, x, v, current = np.full(12, 20.0), np.zeros(12), np.zeros(12), np.zeros(12)
    assert limit_fault(limits, tension, x, v, current) == ""
    tension[4] = 1.5
    assert limit_fault(limits, tension, x, v, current) == (
        "cable 05 slack: tension 1.50 N below stream.slack_tension 2 N")
    tension[4] = 20.0
    joints = np.zeros(8)
    joints[1] = np.radians(-95.0)
    assert limit_fault(limits, tension, x, v, current, joints=joints).startswith(
        "joint 2 at -95.0°, beyond arm.joint_limits_deg")
    v[2] = 11.0
    assert "cable 03 slider at +11.00 mm/s" in limit_fault(limits, tension, x, v, current)
    # a reading that is not a number passes no comparison: a fault that names it, never ""
    v[2] = 0.0
    for values, index, words in ((v, 3, "cable 04: its slider speed is not a number"),
                                 (x, 2, "cable 03: its slider position is not a number"),
                                 (current, 7, "cable 08: its reported current is not a number")):
        values[index] = np.nan
        assert limit_fault(limits, tension, x, v, current).startswith(words)
        values[index] = 0.0


def test_ctrl_c_ends_the_run_safely_and_keeps_its_log(tmp_path, monkeypatch):
    """Interrupted mid-run: exit 130, and the log closed with a stop event that says why."""
    def interrupting():
        def progress(k, n):
            if k >= 1000:
                raise KeyboardInterrupt
        return progress, lambda: None

    monkeypatch.setattr(sim_run, "_progress_bar", interrupting)
    log = tmp_path / "r.mcap"
    r = run("sim", "run", "--to-joints", 0, 3, 0, 0, 0, 0, 0, 0, "-o", log)
    assert r.exit_code == 130 and r.stderr.splitlines()[-1] == "error: interrupted"
    info = json.loads(run("log", "info", log, "--json").stdout)
    assert info["complete"]
    stop = [e for e in info["events"] if e["kind"] == "stop"]
    assert len(stop) == 1 and "KeyboardInterrupt" in stop[0]["reason"]


def test_sigterm_ends_a_real_run_as_ctrl_c_does(tmp_path):
    """SIGTERM mid-run (once its log exists, through numba's cache loading and the chunks):
    noted, acted on between chunks — exit 130 naming it, the summary so far, the log closed."""
    import os
    import signal
    import subprocess
    import sys

    # a slow move (~100 s of profile, seconds of simulation): the signal lands mid-run
    profile = tmp_path / "slow.csv"
    planned = run("plan", "move", "--to-joints", 0, 20, 0, 0, 0, 20, 0, 0, "--vmax", 0.05,
                  "-o", profile)
    assert planned.exit_code == 0, planned.output
    log = tmp_path / "r.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "cdmtool", "sim", "run", str(profile),
                             "-o", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    deadline = time.monotonic() + 60
    while not log.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.splitlines()[-1] == "error: interrupted by SIGTERM"
    assert "Traceback" not in err and "Exception ignored" not in err
    info = json.loads(run("log", "info", log, "--json").stdout)
    assert info["complete"] and info["events"][-1]["kind"] == "stop"
    assert info["events"][-1]["reason"] == "interrupted by SIGTERM"
    assert out.strip() or "before its first tick" in err   # the summary so far


@settings(max_examples=40)
@given(st.integers(1, 3000), st.integers(4, 400), st.integers(1, 3), st.integers(0, 2**32 - 1))
def test_the_figure_envelope_keeps_every_extreme_of_every_span(n, max_points, k, seed):
    """Long runs are drawn thinned (bench/bench_loop_figure.py measures the gain): each
    span's min and max are kept, so an excursion out of a band is still drawn."""
    from cdmtool.io.loop_figures import envelope

    time_s = np.arange(n) / 1000.0
    values = np.random.default_rng(seed).normal(size=(n, k))
    t, drawn = envelope(time_s, values, max_points)
    if n <= max_points:
        assert t is time_s and drawn is values
        return
    assert drawn.shape == (t.size, k) and t.size <= max_points + 2
    assert np.all(np.diff(t) >= 0) and t[0] == time_s[0] and t[-1] == time_s[-1]
    assert np.array_equal(drawn[0], values[0]) and np.array_equal(drawn[-1], values[-1])
    assert np.array_equal(drawn.max(axis=0), values.max(axis=0))
    assert np.array_equal(drawn.min(axis=0), values.min(axis=0))
    spans = np.linspace(0, n, max_points // 2 + 1).astype(int)
    middle = drawn[1:-1]
    for i in (0, len(spans) // 2, len(spans) - 2):
        block = values[spans[i]:spans[i + 1]]
        assert np.array_equal(middle[2 * i], block.min(axis=0))
        assert np.array_equal(middle[2 * i + 1], block.max(axis=0))


def test_a_profile_beyond_the_slider_travel_is_refused_before_the_run(tmp_path):
    """A file can hold what `plan move` refuses: 26 mm on cable 01 from the straight arm
    leaves the ±25 mm travel (the run would stop on it as a fault, after seconds)."""
    from cdmtool.io.profiles import write_profile
    from cdmtool.planning.convolution import convolution_profile
    from cdmtool.planning.limits import MoveLimits

    path = tmp_path / "far.csv"
    write_profile(convolution_profile([26.0], MoveLimits()), path, {})
    r = run("sim", "run", path, "-o", tmp_path / "r.mcap")
    assert r.exit_code == 3, r.output
    assert f"{path}: desired slider position of cable 01" in r.stderr
    assert "±25 mm" in r.stderr and not (tmp_path / "r.mcap").exists()



def test_no_end_point_error_is_made_up_where_the_target_has_no_equilibrium(tmp_path,
                                                                           monkeypatch):
    import dataclasses

    from cdmtool.model import statics

    real = statics.static_equilibrium

    def unsolved(*args, **kw):
        return dataclasses.replace(real(*args, **kw), converged=False)

    monkeypatch.setattr(statics, "static_equilibrium", unsolved)
    out = run_json(TINY, "-o", tmp_path / "a.mcap")
    assert out["end_point_error_mm"] is None and out["target_end_point_mm"] is None
    r = run("sim", "run", TINY, "-o", tmp_path / "b.mcap")
    assert r.exit_code == 0 and "no end-point error: the unloaded arm has no equilibrium" \
        in r.stdout


def test_the_json_events_are_the_logs_events(tmp_path):
    """`sim run --json` lists every event its log holds, start and stop too (issue 15 §4)."""
    log = tmp_path / "r.mcap"
    r = run("sim", "run", TINY, "-o", log, "--json")
    assert r.exit_code == 0, r.output
    events = json.loads(r.stdout)["events"]
    info = json.loads(run("log", "info", log, "--json").stdout)
    assert [e["kind"] for e in events][0] == "start" and events[-1]["kind"] == "stop"
    assert [(e["kind"], e["reason"]) for e in events] == [
        (e["kind"], e["reason"]) for e in info["events"]]
    assert np.allclose([e["time_s"] for e in events], [e["time_s"] for e in info["events"]])
