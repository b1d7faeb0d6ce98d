"""`cdmtool stream` at the command line: options that do not apply, bad buses, a --sim run's
summary, and SIGTERM half way (zero current, the log closed, exit 130, no child left)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from cdmtool.cli.main import cli
from cdmtool.runlog.reader import read_run_log

ROOT = Path(__file__).parent.parent
EMULATED = str(ROOT / "configs" / "emulated-arm.toml")
CDM = [sys.executable, "-c", "from cdmtool.cli.main import main; main()"]


@pytest.fixture(scope="module")
def profile(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("stream") / "move.csv"
    result = CliRunner().invoke(cli, ["plan", "move", "-d", "0.4,-0.2,-0.2", "-o", str(path)])
    assert result.exit_code == 0, result.output
    return path


@pytest.mark.parametrize("args,code,message", [
    (["--load-g", "100"], 3, "--load-g applies only with --sim"),
    (["--seed", "3"], 3, "--seed applies only with --sim"),
    (["--sim", "--interface", "virtual"], 3, "--interface does not apply with --sim"),
    (["--sim", "--channel", "can0"], 3, "--channel does not apply with --sim"),
    (["--host", "127.0.0.1"], 3, "--host and --port apply to a socketcand interface only"),
    (["--interface", "virtual", "--channel", "can0, ,can2"], 3, "an empty channel name"),
    (["--interface", "virtual", "--channel", "a,a,b"], 3, "'a' is listed twice"),
    (["--interface", "nope"], 7, "unknown CAN interface 'nope' (from --interface)"),
    (["--interface", "socketcand", "--host", "127.0.0.1", "--port", "1"], 7,
     "no socketcand server at 127.0.0.1:1"),
    (["--sim", "--load-g", "-5"], 3, "--load-g must be a finite mass ≥ 0 g"),
    (["--sim", "-o", "/"], 3, "needs a file name ending in .mcap"),
])
def test_bad_options_are_one_line_and_their_exit_code(profile, args, code, message):
    result = CliRunner().invoke(cli, ["stream", str(profile), *args])
    assert result.exit_code == code, result.output
    assert message in result.output
    assert "Traceback" not in result.output


def test_a_bus_map_over_its_load_is_refused_before_a_bus_opens(profile, tmp_path):
    config = tmp_path / "two.toml"
    config.write_text('[bus]\nchannels = ["can0", "can1"]\n'
                      "cable_bus = [0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1]\n"
                      "cable_esc_id = [1, 2, 3, 4, 5, 6, 1, 2, 3, 4, 5, 6]\n")
    result = CliRunner().invoke(cli, ["--config", str(config), "stream", str(profile),
                                      "--interface", "nope"])
    assert result.exit_code == 4, result.output
    assert "over 100 %: use three buses of four motors" in result.output


def test_a_sim_run_prints_its_summary_as_json(profile, tmp_path):
    log = tmp_path / "run.mcap"
    result = subprocess.run(CDM + ["--config", EMULATED, "stream", str(profile), "--sim",
                                   "--load-g", "50", "-o", str(log), "--json"],
                            capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["stop_reason"] == "done" and summary["sim"] and summary["load_g"] == 50
    assert summary["ticks"] > 500 and summary["frames_in"] > 12 * summary["ticks"]
    assert {c["cable"] for c in summary["cables"]} == set(range(1, 13))
    assert summary["log"] == str(log) and read_run_log(log).complete
    assert f"wrote {log}" in result.stderr
    # the pre-flight shows the impedance's margin, and the log records it
    assert "impedance: K_d = k·β/(β − 1), β = 8.58; margin K_d/k − 1 = 13.2 %" in result.stderr
    meta = read_run_log(log).metadata
    assert meta["stiffening"] == "8.58" and json.loads(meta["margin"]) == pytest.approx(
        [1 / 7.58] * 12)


def test_a_margin_below_the_minimum_is_refused_before_a_bus_opens(profile, tmp_path):
    config = tmp_path / "stiff.toml"
    config.write_text("[control]\nstiffening = 40.0\n", encoding="utf-8")
    log = tmp_path / "run.mcap"
    result = CliRunner().invoke(cli, ["--config", str(config), "stream", str(profile), "--sim",
                                      "-o", str(log)])
    assert result.exit_code == 3, result.output
    assert result.stderr.startswith("error: cable ") and "control.min_margin = 5 %" in \
        result.stderr and "lower control.stiffening to at most 21" in result.stderr
    assert not log.exists()


def test_sim_runs_with_the_emulated_arm_limits_under_what_the_config_sets(profile, tmp_path):
    """With --sim the feedback timeout and the watchdog are the emulated arm's (0.2 s) unless
    the config sets them: the log's config says what the run used."""
    import tomllib

    config = tmp_path / "lab.toml"
    config.write_text("[stream]\nwatchdog_s = 0.15\n")
    log = tmp_path / "dry.mcap"
    result = subprocess.run(CDM + ["--config", str(config), "stream", str(profile), "--sim",
                                   "--dry-run", "-o", str(log)],
                            capture_output=True, text=True, timeout=120, check=False)
    used = tomllib.loads(read_run_log(log).metadata["config"])["stream"]
    assert (used["feedback_timeout_s"], used["watchdog_s"]) == (0.2, 0.15), result.stderr
    assert result.returncode in (0, 8), result.stderr   # 8: a stop of a busy machine's


def test_sigterm_half_way_stops_safely_with_exit_130(profile, tmp_path):
    """SIGTERM once the move runs — seen on its live line at a terminal (stderr on a pty):
    the partial summary, exit 130, the stop event naming the signal, zero current last, and
    no child left. (Not the log's growth: on a busy machine its writer process can start only
    after the run.)"""
    import pty
    import threading

    log = tmp_path / "cut.mcap"
    master, slave = pty.openpty()
    proc = subprocess.Popen(CDM + ["--config", EMULATED, "stream", str(profile), "--sim",
                                   "-o", str(log)], stderr=slave, stdout=subprocess.PIPE,
                            text=True)
    os.close(slave)
    seen: list[bytes] = []
    moving = threading.Event()

    def read() -> None:
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:   # the other end closed
                break
            if not chunk:
                break
            seen.append(chunk)
            if b" s left" in b"".join(seen[-2:]):
                moving.set()
        moving.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    assert moving.wait(120)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=60)
    reader.join(10)
    os.close(master)
    err = b"".join(seen).decode(errors="replace").replace("\r\n", "\n")
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "error: interrupted by SIGTERM"
    assert "stream: interrupted by SIGTERM after" in err and "ticks on" in out
    run = read_run_log(log)
    assert run.complete
    stop = run.events.iloc[-1]
    assert stop["kind"] == "stop" and stop["reason"] == "interrupted by SIGTERM"
    # mid-move it is a soft stop, and the line says so (in a hold: a stop at once)
    soft = "stopping" in set(run.events["kind"])
    assert ("; every cable brought to rest first, in " in err) == soft, err
    frames = run.frames
    tx = frames.direction == "tx"
    assert not frames.data[tx][-3:].any()             # the last commands: zero current
    # the emulated arm it started is gone too
    left = subprocess.run(["pgrep", "-f", "sim serve --port 0 --until-stdin-closes"],
                          capture_output=True, text=True, check=False)
    assert left.stdout.strip() == ""


def test_an_emulated_arm_that_cannot_start_says_why_at_once(profile, tmp_path):
    """1e9 g is a load the arm cannot hold: sim serve's own error, exit 7, no log —
    not a wait for the start-up timeout (its stdin watcher once kept it from exiting; that
    wait ends in "did not start within 30 s", which the message below is not: no timeout of
    this test's own, which a busy machine's slow start-up would hit, needs to tell them
    apart)."""
    log = tmp_path / "never.mcap"
    result = subprocess.run(CDM + ["stream", str(profile), "--sim", "--load-g", "1e9", "-o",
                                   str(log)], capture_output=True, text=True, timeout=300,
                            check=False)
    assert result.returncode == 7, result.stderr
    assert "the emulated arm (sim serve) could not start: --load-g 1e+09 g is more than the " \
        "arm can hold in the model" in result.stderr.strip().splitlines()[-1]
    assert not log.exists()


def test_the_live_line_runs_on_a_thread_started_before_the_loop(monkeypatch, capsys):
    """At a terminal the status line's thread exists as soon as the line does (a thread
    started in the loop's first tick would take the loop's core for a while): the loop only
    hands it numbers, and it shows the latest within a tenth of a second. Not at a terminal:
    no thread, nothing shown."""
    from cdmtool.cli import stream as stream_cli

    monkeypatch.setattr(stream_cli, "stderr_is_terminal", lambda: True)
    line = stream_cli._StatusLine()
    try:
        assert line._thread is not None and line._thread.is_alive()
        line({"time_left_s": 1.5, "max_velocity_error_mm_s": 0.0123, "max_tension_n": 33.2})
        end = time.monotonic() + 30
        while not line.used and time.monotonic() < end:   # its thread has shown it
            time.sleep(0.01)
    finally:
        line.close()
    err = capsys.readouterr().err
    assert "1.50 s left" in err and "0.0123 mm/s" in err and "33.20 N" in err
    monkeypatch.setattr(stream_cli, "stderr_is_terminal", lambda: False)
    quiet = stream_cli._StatusLine()
    quiet({"time_left_s": 1.0, "max_velocity_error_mm_s": 0.0, "max_tension_n": 1.0})
    quiet.close()
    assert quiet._thread is None and capsys.readouterr().err == ""


@pytest.mark.parametrize("misses,held,unplayed,says", [
    (5, 2, 0, "5 deadline misses of 10 (5 late, 0 skipped: 50.00 %; 2 of them woken late while "
              "waiting on time: the OS or the machine held the loop); tick compute median 80 µs"),
    (0, 0, 0, "0 deadline misses of 10 (0 late, 0 skipped: 0.00 %); tick compute median 80 µs"),
    (0, 0, 7, "0 deadline misses of 10 (0 late, 0 skipped: 0.00 %; and the run's last 7 held "
              "past, unplayed); tick compute median 80 µs"),
])
def test_the_summary_tells_the_misses_the_machine_held_apart(capsys, misses, held, unplayed,
                                                              says):
    """(No ticks ran: no band tables; the share is of the deadlines, here 10 skipped.)"""
    from cdmtool.cli.stream import print_summary

    summary = {"ticks": 0, "buses": "3 virtual buses", "deadline_misses": misses,
               "deadlines": 10, "deadline_miss_rate": misses / 10, "late_ticks": misses,
               "skipped_ticks": 0, "unplayed_end_ticks": unplayed,
               "held_misses": held, "compute_us_median": 80.0, "compute_us_p99": 120.0,
               "compute_us_worst": 900.0, "late_us_p99": 10.0,
               "max_velocity_error_mm_s": 0.1, "max_tracking_error_mm_s": 0.1,
               "max_deviation_mm_s": 0.2, "max_tension_n": 30.0, "lost_frames": 0,
               "unknown_frames": 0, "error_frames": 0, "impedance": True,
               "desired_tension_source": "model", "dry_run": False, "log": "run.mcap"}
    print_summary(summary)
    out = capsys.readouterr().out
    assert says in out
    assert ("while moving: max tracking error |v − v_c| 0.1000 mm/s, max deviation from the "
            "plan |v − v_d| 0.2000 mm/s") in out
    # crowded frames are said only when there are some (a summary without the field too)
    assert "feedback frames lost in the loop 0, unknown frames 0" in out
    print_summary({**summary, "crowded_frames": 3})
    assert ("feedback frames lost in the loop 0, crowded 3 (see the note), unknown frames 0"
            in capsys.readouterr().out)
    # so are the loop's motor-ticks on a frame it had already (its velocity loop held)
    print_summary({**summary, "stale_feedback": 37})
    assert ("feedback frames lost in the loop 0, motor-ticks without a new frame 37, unknown "
            "frames 0" in capsys.readouterr().out)


@pytest.fixture(scope="module")
def posed_profile(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("posed") / "posed.csv"
    result = CliRunner().invoke(cli, ["plan", "move", "--to-joints", "0", "3", *["0"] * 6,
                                      "--from-joints", "0", "1", "0", "0", "0", "2", "0", "0",
                                      "-o", str(path)])
    assert result.exit_code == 0, result.output
    return path


@pytest.mark.parametrize("move, child_pose", [
    ("profile", None),
    ("posed", [0, 1, 0, 0, 0, 2, 0, 0]),
    (["--to-joints", "0", "3", *["0"] * 6], [0] * 8),
    (["--to-joints", "0", "3", *["0"] * 6, "--from-joints", "0", "0", "4", *["0"] * 5],
     [0, 0, 4, 0, 0, 0, 0, 0]),
])
def test_the_emulated_arm_starts_before_the_move_is_read_in_the_pose_the_run_starts_from(
        monkeypatch, profile, posed_profile, move, child_pose):
    """With --sim the child starts first (its start-up overlaps reading or planning the move),
    given the start pose from the profile's sidecar or the options: the pose the run then
    starts from (the pre-flight's expected tensions, the static map)."""
    import contextlib

    import numpy as np

    from cdmtool.cli import sim_run, stream as stream_cli
    from cdmtool.runtime import emulated

    said: list[tuple[str, object]] = []

    @contextlib.contextmanager
    def starting_arm(**kwargs):
        said.append(("child", kwargs["from_joints_deg"]))
        yield None

    def recorded(name, f):
        def call(*args, **kwargs):
            out = f(*args, **kwargs)
            said.append((name, out[1]))
            return out
        return call

    monkeypatch.setattr(emulated, "starting_arm", starting_arm)
    monkeypatch.setattr(sim_run, "_profile_move", recorded("move", sim_run._profile_move))
    monkeypatch.setattr(sim_run, "_pose_profile", recorded("move", sim_run._pose_profile))
    monkeypatch.setattr(stream_cli, "_stream", lambda app, profile, path, start, *rest:
                        said.append(("run", start)))
    paths = {"profile": [str(profile)], "posed": [str(posed_profile)]}
    args = paths[move] if isinstance(move, str) else move
    result = CliRunner().invoke(cli, ["stream", *args, "--sim"])
    assert result.exit_code == 0, result.output
    assert [name for name, _ in said] == ["child", "move", "run"]
    (_, child), (_, moved), (_, run) = said
    if child_pose is None:
        assert child is None and moved is None and run is None
    else:
        np.testing.assert_allclose(child, child_pose, atol=1e-12)
        np.testing.assert_allclose(np.degrees(run), child, atol=1e-12)


def test_a_bad_move_kills_the_emulated_arm_that_is_starting_at_once(tmp_path):
    """A failure before the child listens (a bad profile, read after it started) kills it: it
    has nothing of its own to end, and the user does not wait out its start-up."""
    from cdmtool.runtime.emulated import starting_arm

    with pytest.raises(RuntimeError, match="a bad move"), starting_arm() as starting:
        process = starting.process
        raise RuntimeError("a bad move")
    assert process.returncode == -signal.SIGKILL


def test_a_bad_profile_with_sim_is_its_one_line_error_and_no_log(tmp_path):
    """Read after the emulated arm started: its error all the same, exit 3, nothing written."""
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s\n0\n", encoding="utf-8")
    done = subprocess.run(CDM + ["stream", str(bad), "--sim", "-o", str(tmp_path / "r.mcap")],
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 3, done.stderr
    assert done.stderr.strip().splitlines()[-1] == \
        f"error: {bad}: no cable columns (cable01_position_mm, …)"
    assert not (tmp_path / "r.mcap").exists()
