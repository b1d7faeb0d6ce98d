"""Issue 15 §2: a raw CAN log is aligned to its profile by the data (the offset that best fits
the measured velocities to the profile), and a run log and the raw log of the same run give
the same bands. Synthesized runs with known injected errors, captures that begin before the
move or in the middle of it (a negative offset), skipped ticks, lost frames, duplicated and
reordered frames."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from test_analyze_logs import error_line, invoke, profile_csv
from test_analyze_raw import COUNTS_PER_MM, RPM_MM_S

from cdmtool.analysis.alignment import POOR_FIT, best_offset
from cdmtool.analysis.tracking import MOVING_PHASES
from cdmtool.config import Config, to_toml
from cdmtool.io.can_writers import write_candump
from cdmtool.io.canlogs import CanFrames
from cdmtool.planning.convolution import convolution_profile
from cdmtool.planning.limits import MoveLimits
from cdmtool.runlog.schema import TICK_CABLE_FIELDS
from cdmtool.runlog.writer import RunLogWriter

T = 1e-3
EPOCH = 1765700000.0
PRE, POST = 300, 200
PROFILE = convolution_profile([0.8, -0.5, 0.3, 0.6, -0.7, 0.4, 0.0, 0.5, -0.3, 0.9, -0.2, 0.45],
                              MoveLimits(), 1000.0, "none")
#: each motor's feedback arrives this long before the tick that reads it (s)
AHEAD = 5e-5 + 2e-5 * np.arange(12)


def _run(error_rpm, first_tick, skipped=(), lost=(), duplicated=(), swapped=(), tare=0,
         lag=0):
    """One synthesized stream on the clock: tick k (at k·T from the run's start) plays sample
    k of hold–profile–hold; each motor's feedback for tick k arrives AHEAD[c] before it with
    rpm = the played sample's + ``error_rpm[c]``, and a command frame follows the tick. The
    capture (raw log) and the run log's ticks begin at ``first_tick``. A ``skipped`` tick
    runs no tick and sends no command (the motors' frames still come, on the clock); a
    ``lost`` (cable, tick) frame is not in the raw log; ``duplicated`` ticks' frames are in it
    twice and ``swapped`` ticks' frames out of time order. ``tare`` ticks of zero current
    come before tick 0 (a stream's tare), and the motors follow ``lag`` ticks late.
    Returns (run log ticks, frames)."""
    n = PRE + PROFILE.n_samples + POST
    v_d = np.zeros((n, 12))
    v_d[PRE:PRE + PROFILE.n_samples] = PROFILE.velocity
    followed = np.vstack([np.zeros((lag, 12)), v_d[:n - lag]])
    rpm = np.rint(followed / RPM_MM_S) + np.asarray(error_rpm)
    v = rpm * RPM_MM_S
    x = np.cumsum(v, axis=0) * T + 2.0
    angle = np.rint(x * COUNTS_PER_MM).astype(np.int64) % 8192
    skipped, lost = set(skipped), set(lost)
    rows = []
    for k in range(-tare, 0):
        for c in range(12):
            data = np.zeros(8, np.uint8)
            data[:2] = np.frombuffer(np.array([angle[0, c]], ">u2").tobytes(), np.uint8)
            rows.append((k * T - AHEAD[c], c // 4, 0x200 + c % 4 + 1, data, 0))
        for bus in range(3):
            rows.append((k * T + 1e-4 + bus * 1e-5, bus, 0x200, np.zeros(8, np.uint8), 1))
    for k in range(first_tick, n):
        t = k * T
        block = []
        for c in range(12):
            if (c, k) in lost:
                continue
            data = np.zeros(8, np.uint8)
            data[:2] = np.frombuffer(np.array([angle[k, c]], ">u2").tobytes(), np.uint8)
            data[2:4] = np.frombuffer(np.array([rpm[k, c]], ">i2").tobytes(), np.uint8)
            block.append((t - AHEAD[c], c // 4, 0x200 + c % 4 + 1, data, 0))
        if k in swapped:
            block.reverse()
        if k in duplicated:
            block = block + block
        rows += block
        if k not in skipped:
            for bus in range(3):
                current = np.frombuffer(np.full(4, 300, ">i2").tobytes(), np.uint8)
                rows.append((t + 1e-4 + bus * 1e-5, bus, 0x200, current.copy(), 1))
    m = len(rows)
    frames = CanFrames(time_s=EPOCH + np.array([r[0] for r in rows]),
                       bus=np.array([r[1] for r in rows], np.int16),
                       arbitration_id=np.array([r[2] for r in rows], np.uint32),
                       is_extended=np.zeros(m, bool), is_remote=np.zeros(m, bool),
                       dlc=np.full(m, 8, np.uint8), data=np.stack([r[3] for r in rows]),
                       direction=np.array([r[4] for r in rows], np.int8))
    ticks = [k for k in range(first_tick, n) if k not in skipped]
    return (np.array(ticks), v_d, v, x), frames


def _write_run_log(path, ticks):
    k, v_d, v, x = ticks
    metadata = {"config": to_toml(Config()), "tick_period_s": repr(T),
                "move_start_s": repr(PRE * T), "impedance": "false"}
    with RunLogWriter(path, 12, metadata=metadata,
                      attachments=(("profile.csv", "text/csv", profile_csv(PROFILE)),)) as log:
        for i in k:
            row = {name: np.zeros(12) for name in TICK_CABLE_FIELDS}
            row["v_desired_mm_s"] = v_d[i]
            row["v_command_mm_s"] = v_d[i]
            row["v_mm_s"] = v[i]
            row["x_mm"] = x[i]
            log.tick(i * T, row)
    return path


def _out(*args) -> dict:
    result = invoke("analyze", "velocity", *args, "--json")
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def _bands_agree(raw, run, tolerance=0.002):
    compared = 0
    for ours, theirs in zip(raw["cables"], run["cables"]):
        for p in MOVING_PHASES:
            a, b = ours["deviation_from_plan"][p], theirs["deviation_from_plan"][p]
            assert bool(a["samples"]) == bool(b["samples"]), (ours["cable"], p)
            if a["samples"]:
                for stat in ("min_mm_s", "max_mm_s", "rms_mm_s"):
                    assert abs(a[stat] - b[stat]) <= tolerance, (ours["cable"], p, stat, a, b)
                compared += 1
    return compared


def _known_bands(out, error_rpm):
    for c, cable in enumerate(out["cables"]):
        for p in MOVING_PHASES:
            s = cable[p]
            if s["samples"]:   # the desired velocity quantized to the rpm: ±half a step
                assert s["min_mm_s"] == pytest.approx(error_rpm[c] * RPM_MM_S,
                                                      abs=0.51 * RPM_MM_S), (c, p)
                assert s["max_mm_s"] == pytest.approx(error_rpm[c] * RPM_MM_S,
                                                      abs=0.51 * RPM_MM_S), (c, p)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(error_rpm=st.lists(st.integers(-8, 8), min_size=12, max_size=12),
       first_tick=st.integers(0, PRE + 150),
       skips=st.lists(st.tuples(st.integers(PRE - 50, PRE + 500), st.integers(1, 5)),
                      max_size=3),
       duplicated=st.lists(st.integers(0, PRE + 600), max_size=4),
       swapped=st.lists(st.integers(0, PRE + 600), max_size=4))
def test_the_raw_log_and_the_run_log_of_a_run_give_the_same_bands(
        tmp_path, error_rpm, first_tick, skips, duplicated, swapped):
    skipped = {k + i for k, length in skips for i in range(length)}
    ticks, frames = _run(error_rpm, first_tick, skipped, (), duplicated, swapped)
    folder = Path(tempfile.mkdtemp(dir=tmp_path))
    run_log = _write_run_log(folder / "run.mcap", ticks)
    raw = write_candump(folder / "run.log", frames)
    (folder / "p.csv").write_bytes(profile_csv(PROFILE))
    run = _out(run_log)
    _known_bands(run, error_rpm)
    found = _out(raw, "--profile", folder / "p.csv")
    _known_bands(found, error_rpm)
    # the capture's first frame is cable 12's of tick first_tick (the most AHEAD): every
    # frame is paired with the sample of the tick that reads it for an offset of the
    # profile's time 0 from it in (high − T + the spread of AHEAD, high]
    high = (PRE - first_tick) * T
    low = high - T + (AHEAD.max() - AHEAD.min())
    alignment = found["alignment"]
    assert alignment["method"] == "best fit" and not alignment["poor"]
    assert low < alignment["offset_s"] <= high + 1e-9, (alignment, low, high)
    assert _bands_agree(found, run) > 0
    # and the offset given: the same numbers, negative if the capture began mid-move
    offset = 0.5 * (low + high)
    assert _bands_agree(_out(raw, "--profile", folder / "p.csv", "--offset", offset), run) > 0


def test_lost_frames_are_counted_and_the_bands_stay_known(tmp_path):
    error = [3, -2, 0, 1, -5, 2, 0, 4, -1, 6, -3, 2]
    lost = {(1, k) for k in range(PRE + 40, PRE + 45)} | {(7, PRE + 200)}
    _, frames = _run(error, 100, lost=lost)
    raw = write_candump(tmp_path / "gaps.log", frames)
    (tmp_path / "p.csv").write_bytes(profile_csv(PROFILE))
    out = _out(raw, "--profile", tmp_path / "p.csv")
    _known_bands(out, error)
    assert out["cables"][1]["lost_frames"] == 5 and out["cables"][7]["lost_frames"] == 1


def test_a_capture_that_begins_mid_move_is_aligned_with_a_negative_offset(tmp_path):
    error = [1] * 12
    _, frames = _run(error, PRE + 120)
    raw = write_candump(tmp_path / "mid.log", frames)
    (tmp_path / "p.csv").write_bytes(profile_csv(PROFILE))
    out = _out(raw, "--profile", tmp_path / "p.csv")
    assert out["alignment"]["offset_s"] == pytest.approx(-0.120, abs=T)
    _known_bands(out, error)
    text = invoke("analyze", "velocity", raw, "--profile", tmp_path / "p.csv")
    assert "profile's time 0 at -0.12" in text.stdout and "best fit" in text.stdout


def test_a_log_of_another_move_is_refused_unless_the_offset_is_given(tmp_path):
    _, frames = _run([0] * 12, 0)
    raw = write_candump(tmp_path / "run.log", frames)
    other = convolution_profile([-0.8, 0.9, -0.6, -0.4, 0.7, -0.9, 0.5, -0.5, 0.8, -0.9, 0.6,
                                 -0.45], MoveLimits(), 1000.0, "none")
    (tmp_path / "other.csv").write_bytes(profile_csv(other))
    refused = invoke("analyze", "velocity", raw, "--profile", tmp_path / "other.csv")
    assert refused.exit_code == 3
    line = error_line(refused)
    assert "fits the log poorly" in line and "--offset" in line
    forced = _out(raw, "--profile", tmp_path / "other.csv", "--offset", PRE * T)
    assert forced["alignment"]["poor"] and forced["alignment"]["fit"] >= POOR_FIT
    assert any("fits the log poorly" in n for n in forced["notes"])


def test_a_log_at_rest_holds_no_part_of_the_move(tmp_path):
    ticks, frames = _run([0] * 12, PRE + PROFILE.n_samples + 10)
    raw = write_candump(tmp_path / "rest.log", frames)
    (tmp_path / "p.csv").write_bytes(profile_csv(PROFILE))
    refused = invoke("analyze", "velocity", raw, "--profile", tmp_path / "p.csv")
    line = error_line(refused)
    assert refused.exit_code == 3 and "no part of its move is in the log" in line, line


def test_best_offset_finds_a_shift_of_whole_and_part_samples():
    rng = np.random.default_rng(3)
    profile = PROFILE.velocity
    for shift in (0.0, 0.0123, 0.25, 0.3337):
        times = []
        speeds = []
        for c in range(12):
            t = np.sort(rng.uniform(0, 1.5, 3000))
            k = np.floor((t - shift) / T).astype(int)
            speeds.append(profile[np.clip(k, 0, len(profile) - 1), c])
            times.append(t)
        found = best_offset(times, speeds, profile, T)
        assert found.rms_mm_s == 0.0 and found.fit == 0.0
        assert abs(found.offset_s - shift) < T


def test_the_search_for_the_offset_stops_at_its_checkpoints():
    """best_offset calls its checkpoint between cables and offsets tried (`analyze` passes
    the stop signal's safe point): a stop there ends the search."""
    times = [np.arange(0.0, 1.5, T)] * 12
    speeds = [np.zeros(times[0].size)] * 12
    calls = []

    def checkpoint():
        calls.append(1)
        if len(calls) == 20:       # after the 12 cables, among the offsets tried
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        best_offset(times, speeds, PROFILE.velocity, T, checkpoint)
    assert len(calls) == 20


def test_a_streams_capture_is_aligned_on_its_clock_by_its_commands(tmp_path):
    """The motors follow their command some ms late: the velocities' best fit puts the
    profile that much later, but a capture of a stream holds its clock in its commands (the
    tare's zero currents, the hold, the move): aligned by them, the raw log gives the run
    log's bands exactly (the drives' lag in them, as the run log has it)."""
    error = [2, -1, 0, 3, -2, 1, 0, 2, -3, 1, 0, -1]
    ticks, frames = _run(error, 0, tare=200, lag=4)
    raw = write_candump(tmp_path / "run.log", frames)
    run_log = _write_run_log(tmp_path / "run.mcap", ticks)
    (tmp_path / "p.csv").write_bytes(profile_csv(PROFILE))
    config = tmp_path / "stream.toml"
    config.write_text(f"[stream]\ntare_s = {200 * T}\nsettle_s = {PRE * T}\n")
    result = invoke("--config", config, "analyze", "velocity", raw, "--profile",
                    tmp_path / "p.csv", "--json")
    assert result.exit_code == 0, result.output
    found = json.loads(result.stdout)
    assert found["alignment"]["method"] == "stream timeline"
    # the first frame is cable 12's of the tare's first tick; time 0 a period before the
    # deadline of the move's first tick, as the commands tell it (0.1 ms after it)
    assert found["alignment"]["offset_s"] == pytest.approx(
        (200 + PRE - 1) * T + AHEAD.max() + 1e-4, abs=1e-6)
    run = _out(run_log)
    assert _bands_agree(found, run, tolerance=1e-12) > 0
    # a config whose tare is longer than the run's: the tare is the log's leading zero ticks
    config.write_text(f"[stream]\ntare_s = 0.5\nsettle_s = {PRE * T}\n")
    again = json.loads(invoke("--config", config, "analyze", "velocity", raw, "--profile",
                              tmp_path / "p.csv", "--json").stdout)
    assert again["alignment"] == found["alignment"]
    # with another config's holds the commands do not tell the clock: the velocities' fit
    other = _out(raw, "--profile", tmp_path / "p.csv")
    assert other["alignment"]["method"] == "best fit"


def test_a_clock_that_cannot_be_counted_is_not_believed(tmp_path):
    """The commands' clock is counted from the tare and the config's hold: a capture begun
    after the tare (no leading zero ticks), or analysed with a settle that was not the
    run's, would put the profile tens of ms off, where the bands are wrong by up to 0.8 mm/s
    with exit 0. Then the velocities' best fit places it."""
    error = [2, -1, 0, 3, -2, 1, 0, 2, -3, 1, 0, -1]
    (tmp_path / "p.csv").write_bytes(profile_csv(PROFILE))
    config = tmp_path / "stream.toml"
    # begun after the tare, 20 ticks into the hold
    _, frames = _run(error, 20)
    late = write_candump(tmp_path / "late.log", frames)
    config.write_text(f"[stream]\ntare_s = {200 * T}\nsettle_s = {PRE * T}\n")
    found = json.loads(invoke("--config", config, "analyze", "velocity", late, "--profile",
                              tmp_path / "p.csv", "--json").stdout)
    assert found["alignment"]["method"] == "best fit"
    # a tare, but the analysis's settle 30 ms longer than the run's
    _, frames = _run(error, 0, tare=200, lag=2)
    raw = write_candump(tmp_path / "run.log", frames)
    config.write_text(f"[stream]\ntare_s = {200 * T}\nsettle_s = {PRE * T + 0.03}\n")
    found = json.loads(invoke("--config", config, "analyze", "velocity", raw, "--profile",
                              tmp_path / "p.csv", "--json").stdout)
    assert found["alignment"]["method"] == "best fit"


def test_the_shipped_example_logs_give_the_same_numbers_by_both_routes():
    """logs/'s example (a stream to the emulated arm, `make examples`): its run log and the
    candump log of its frames give the same deviation bands within 0.002 mm/s (issue 15 §2)
    and the same frame counts (§4), the raw log placed on the stream's own timeline."""
    logs = Path(__file__).parent.parent / "logs"
    config = Path(__file__).parent.parent / "configs" / "emulated-arm.toml"
    run = json.loads(invoke("--config", config, "analyze", "velocity",
                            logs / "example-stream.mcap", "--judge", "deviation",
                            "--json").stdout)
    raw = json.loads(invoke("--config", config, "analyze", "velocity",
                            logs / "example-stream.log", "--profile",
                            logs / "example-profile.csv", "--json").stdout)
    assert raw["alignment"]["method"] == "stream timeline" and not raw["alignment"]["poor"]
    compared = 0
    for ours, theirs in zip(raw["cables"], run["cables"]):
        assert (ours["lost_frames"], ours["late_frames"]) == \
            (theirs["lost_frames"], theirs["late_frames"])
        for phase in MOVING_PHASES:
            assert (ours[phase]["samples"] > 0) == (theirs[phase]["samples"] > 0)
            if not theirs[phase]["samples"]:
                continue   # no such phase (a short move has no constant velocity)
            for key in ("min_mm_s", "max_mm_s", "rms_mm_s"):
                assert ours[phase][key] == pytest.approx(theirs[phase][key], abs=0.002)
                compared += 1
    assert compared >= 12 * 2 * 3   # a short move: accelerating and decelerating only
