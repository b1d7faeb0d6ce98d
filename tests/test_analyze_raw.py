"""`cdmtool analyze velocity` of raw CAN logs built from known signals, in every format
python-can reads and MCAP of can_msgs/msg/Frame: C610 feedback at 1 kHz per motor whose rpm
is the desired velocity plus a known error, command frames whose first non-zero current starts
the profile; frames lost, a motor silent, bad profiles and offsets."""

from __future__ import annotations

import json
import warnings

import can
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from test_analyze_logs import error_line, invoke

from cdmtool.analysis.tracking import PHASES, motion_phases
from cdmtool.analysis.velocity import unwrap_counts
from cdmtool.drives.unwrap import RotorUnwrapper
from cdmtool.formats.frames import RX, CanFrames
from cdmtool.io.can_writers import write_candump, write_frames_mcap
from cdmtool.io.profiles import profile_table, write_csv
from cdmtool.planning.convolution import convolution_profile
from cdmtool.planning.limits import MoveLimits

T = 1e-3
EPOCH = 1765700000.0
PRE, POST = 200, 150
#: one rotor rpm in mm/s of cable (lead 1 mm, gear 36)
RPM_MM_S = 1.0 / (60.0 * 36.0)
COUNTS_PER_MM = 8192 * 36
DISPLACEMENTS = [0.8, -0.5, 0.3, 0.6, -0.7, 0.4, 0.0, 0.5, -0.3, 0.9, -0.2, 0.45]
PHASE_NAMES = ("acceleration", "constant", "deceleration")


def rpm_errors() -> np.ndarray:
    """The known error of cable c in whole rpm: c − 6 (so the velocity error is a multiple of
    the rpm's resolution, 1/2160 mm/s)."""
    return np.arange(1, 13) - 6.0


@pytest.fixture(scope="module")
def profile():
    return convolution_profile(DISPLACEMENTS, MoveLimits(), 1000.0, "none")


@pytest.fixture(scope="module")
def profile_path(profile, tmp_path_factory):
    path = tmp_path_factory.mktemp("profile") / "move.csv"
    write_csv(profile_table(profile), str(path), threads=1)
    return path


def raw_frames(profile, silent=(), drop=()) -> CanFrames:
    """The frames of the run: per tick k a command frame 0x200 on each bus (current 300 from
    the profile's first sample on, PRE ticks after the first frame), then each motor's
    feedback 60 µs × cable later; feedback of the cables ``silent`` left out, and of cable 2
    at the ticks ``drop``."""
    n = PRE + profile.n_samples + POST
    v = np.zeros((n, 12))
    v[PRE:PRE + profile.n_samples] = profile.velocity
    rpm = np.rint(v / RPM_MM_S) + rpm_errors()
    x = np.cumsum(rpm * RPM_MM_S, axis=0) * T + 2.0  # start 2 mm out
    angle = np.rint(x * COUNTS_PER_MM).astype(np.int64) % 8192
    rows = []
    for k in range(n):
        t = EPOCH + k * T
        for bus in range(3):
            data = np.zeros(8, np.uint8)
            if k >= PRE:
                data[:] = np.frombuffer(np.full(4, 300, ">i2").tobytes(), np.uint8)
            rows.append((t + bus * 1e-5, bus, 0x200, data, 1))
        for c in range(12):
            if c + 1 in silent or (c == 1 and k in drop):
                continue
            data = np.zeros(8, np.uint8)
            data[:2] = np.frombuffer(np.array([angle[k, c]], ">u2").tobytes(), np.uint8)
            data[2:4] = np.frombuffer(np.array([rpm[k, c]], ">i2").tobytes(), np.uint8)
            rows.append((t + 6e-5 * (c + 1), c // 4, 0x200 + c % 4 + 1, data, 0))
    m = len(rows)
    return CanFrames(time_s=np.array([r[0] for r in rows]),
                     bus=np.array([r[1] for r in rows], np.int16),
                     arbitration_id=np.array([r[2] for r in rows], np.uint32),
                     is_extended=np.zeros(m, bool), is_remote=np.zeros(m, bool),
                     dlc=np.full(m, 8, np.uint8), data=np.stack([r[3] for r in rows]),
                     direction=np.array([r[4] for r in rows], np.int8))


def write_python_can(path, frames: CanFrames) -> None:
    with can.Logger(str(path)) as writer:
        for i in range(len(frames)):
            writer.on_message_received(can.Message(
                timestamp=float(frames.time_s[i]), arbitration_id=int(frames.arbitration_id[i]),
                is_extended_id=False, channel=f"can{frames.bus[i]}",
                is_rx=bool(frames.direction[i] == RX), data=bytes(frames.data[i])))


@pytest.fixture(scope="module")
def candump(profile, tmp_path_factory):
    path = tmp_path_factory.mktemp("raw") / "run.log"
    write_candump(path, raw_frames(profile))
    return path


def _json(result) -> dict:
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def _check_known_bands(out, profile):
    phases = motion_phases(profile.velocity, profile.acceleration, MoveLimits())
    error = rpm_errors() * RPM_MM_S
    for c, entry in enumerate(out["cables"]):
        for p in PHASE_NAMES:
            s = entry[p]
            assert s["samples"] == np.count_nonzero(phases[:, c] == PHASES.index(p)), (c, p)
            if s["samples"]:  # the desired velocity is quantized to the rpm: ±half a step
                assert s["min_mm_s"] == pytest.approx(error[c], abs=0.51 * RPM_MM_S)
                assert s["max_mm_s"] == pytest.approx(error[c], abs=0.51 * RPM_MM_S)
        assert entry["lost_frames"] == 0 and entry["late_frames"] == 0
        assert entry["angle_check_rms_mm_s"] < 0.02  # the angle's differences agree
    assert out["missing_cables"] == []


def test_a_candump_log_gives_the_known_bands(candump, profile, profile_path):
    out = _json(invoke("analyze", "velocity", candump, "--profile", profile_path, "--json"))
    _check_known_bands(out, profile)
    assert out["source"] == f"candump log: {candump}"
    assert out["cables"][0]["acceleration"]["start_s"] == pytest.approx(PRE * T + 6e-5, abs=2e-3)


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".trc", ".mcap"])
def test_every_format_gives_the_same_bands(suffix, candump, profile, profile_path, tmp_path):
    frames = raw_frames(profile)
    path = tmp_path / f"run{suffix}"
    if suffix == ".mcap":
        write_frames_mcap(path, frames)
    else:
        write_python_can(path, frames)
    out = _json(invoke("analyze", "velocity", path, "--profile", profile_path, "--json"))
    _check_known_bands(out, profile)
    reference = _json(invoke("analyze", "velocity", candump, "--profile", profile_path, "--json"))
    for ours, theirs in zip(out["cables"], reference["cables"]):
        for p in PHASE_NAMES:
            assert ours[p]["samples"] == theirs[p]["samples"]
            assert ours[p]["rms_mm_s"] == pytest.approx(theirs[p]["rms_mm_s"], abs=1e-9)


def test_the_offset_places_the_profile(candump, profile, profile_path):
    out = _json(invoke("analyze", "velocity", candump, "--profile", profile_path, "--offset",
                       PRE * T, "--json"))
    _check_known_bands(out, profile)
    late = _json(invoke("analyze", "velocity", candump, "--profile", profile_path, "--offset",
                        PRE * T + 0.05, "--json"))
    # shifted 50 ms, the errors are far outside the known ones
    assert max(abs(c["acceleration"]["max_mm_s"] or 0) for c in late["cables"]) > 0.05
    assert late["alignment"]["method"] == "--offset" and late["alignment"]["fit"] > \
        out["alignment"]["fit"]
    beyond = invoke("analyze", "velocity", candump, "--profile", profile_path, "--offset", 99)
    assert beyond.exit_code == 3 and "beyond the log" in error_line(beyond)
    before = invoke("analyze", "velocity", candump, "--profile", profile_path, "--offset", -99)
    assert before.exit_code == 3 and "before the log's first frame" in error_line(before)


def test_lost_frames_and_a_silent_motor_are_reported(profile, profile_path, tmp_path):
    path = tmp_path / "gaps.log"
    write_candump(path, raw_frames(profile, silent=(12,), drop=(300, 301, 302, 500)))
    out = _json(invoke("analyze", "velocity", path, "--profile", profile_path, "--json"))
    assert out["cables"][1]["lost_frames"] == 4 and out["lost_frames"] == 4
    assert out["missing_cables"] == [12]
    assert out["cables"][11]["acceleration"]["samples"] == 0
    assert any("no feedback from cable 12" in n for n in out["notes"])
    gated = invoke("analyze", "velocity", path, "--profile", profile_path,
                   "--max-error-accel", 1, "--json")
    assert gated.exit_code == 1
    assert "cable 12: no feedback" in json.loads(gated.stdout)["exceeded"]


def test_frames_stamped_when_read_are_said_with_what_they_cost(profile, profile_path, tmp_path):
    """Cable 02's frames of 30 ms restamped as one read at the end of them (an interface that
    stamps frames when the host reads them, after a hold): the gap before them counts 30
    lost, and the analysis says that the 30 came crowded, that those lost came late and that
    the positions may be turns off."""
    frames = raw_frames(profile)
    cable_2 = np.flatnonzero((frames.arbitration_id == 0x202) & (frames.bus == 0))
    held = cable_2[300:330]
    frames.time_s[held] = frames.time_s[cable_2[330]] - 1e-6 * np.arange(30)[::-1] - 1e-5
    path = tmp_path / "read-stamped.log"
    write_candump(path, frames)
    out = _json(invoke("analyze", "velocity", path, "--profile", profile_path, "--json"))
    assert out["cables"][1]["lost_frames"] == 30
    note = next(n for n in out["notes"] if "less than a quarter period" in n)
    assert note.startswith("30 feedback frames came less than a quarter period after their "
                           "motor's previous one, with other values (cable 02: 30)")
    assert "frames counted lost before them came late" in note and "Frame timestamps" in note
    clean = tmp_path / "clean.log"
    write_candump(clean, raw_frames(profile))
    out = _json(invoke("analyze", "velocity", clean, "--profile", profile_path, "--json"))
    assert not any("quarter period" in n for n in out["notes"])


def _with_repeated(frames: CanFrames, rows, shift_s=0.0) -> CanFrames:
    """``frames`` with the frames at ``rows`` in the log a second time, ``shift_s`` later."""
    rows = np.asarray(rows)
    again = lambda a: np.concatenate([a, a[rows]])  # noqa: E731
    return CanFrames(time_s=np.concatenate([frames.time_s, frames.time_s[rows] + shift_s]),
                     bus=again(frames.bus), arbitration_id=again(frames.arbitration_id),
                     is_extended=again(frames.is_extended), is_remote=again(frames.is_remote),
                     dlc=again(frames.dlc), data=again(frames.data),
                     direction=again(frames.direction))


def test_a_frame_logged_twice_is_counted_once_and_said(profile, profile_path, candump,
                                                       tmp_path):
    """Issue 15 §5: a duplicated frame gave a RuntimeWarning, angle_check_rms_mm_s null and
    one extra sample."""
    frames = raw_frames(profile)
    cable_2 = np.flatnonzero((frames.arbitration_id == 0x202) & (frames.bus == 0))
    path = tmp_path / "twice.log"
    write_candump(path, _with_repeated(frames, cable_2[[400, 800]], 1e-6))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = _json(invoke("analyze", "velocity", path, "--profile", profile_path, "--json"))
    _check_known_bands(out, profile)      # the same samples and bands as without them
    assert [c["duplicate_frames"] for c in out["cables"]] == [0, 2] + [0] * 10
    assert any("2 feedback frames logged twice (cable 02): each counted once" in n
               for n in out["notes"])
    clean = _json(invoke("analyze", "velocity", candump, "--profile", profile_path, "--json"))
    assert clean["cables"][1]["angle_check_rms_mm_s"] == out["cables"][1]["angle_check_rms_mm_s"]


def test_two_different_frames_of_a_motor_at_one_instant_are_refused(profile, profile_path,
                                                                     tmp_path):
    frames = raw_frames(profile)
    cable_5 = np.flatnonzero((frames.arbitration_id == 0x201) & (frames.bus == 1))
    later = _with_repeated(frames, cable_5[[700]])
    later.data[-1, 3] ^= 0x01                     # its rpm differs by one
    path = tmp_path / "clash.log"
    write_candump(path, later)
    result = invoke("analyze", "velocity", path, "--profile", profile_path)
    assert result.exit_code == 3
    assert "two different frames of cable 05's motor at the same instant" in error_line(result)


def test_a_raw_log_needs_its_profile_of_the_same_cables(candump, profile_path, tmp_path):
    result = invoke("analyze", "velocity", candump)
    assert result.exit_code == 3 and "--profile" in error_line(result)
    three = tmp_path / "three.csv"
    write_csv(profile_table(convolution_profile([1.0, 2.0, 3.0], MoveLimits())), str(three))
    result = invoke("analyze", "velocity", candump, "--profile", three)
    assert result.exit_code == 3 and "has 3 cables" in error_line(result)


def test_a_log_without_commands_is_aligned_by_its_feedback_one_without_feedback_refused(
        profile, profile_path, tmp_path):
    frames = raw_frames(profile)
    feedback_only = frames.take(frames.arbitration_id != 0x200)
    path = tmp_path / "nocommand.log"
    write_candump(path, feedback_only)
    out = _json(invoke("analyze", "velocity", path, "--profile", profile_path, "--json"))
    _check_known_bands(out, profile)
    assert out["alignment"]["method"] == "best fit"
    commands_only = frames.take(frames.arbitration_id == 0x200)
    path = tmp_path / "nofeedback.log"
    write_candump(path, commands_only)
    result = invoke("analyze", "velocity", path, "--profile", profile_path)
    assert result.exit_code == 3 and "no C610 feedback" in error_line(result)


def test_bad_raw_logs_and_channels_are_one_line(candump, profile_path, tmp_path):
    empty = tmp_path / "empty.log"
    empty.write_text("")
    result = invoke("analyze", "velocity", empty, "--profile", profile_path)
    assert result.exit_code == 3 and "empty" in error_line(result)
    bad = tmp_path / "bad.log"
    bad.write_text("(1765700000.000000) can0 201#00\nnot a line\n")
    result = invoke("analyze", "velocity", bad, "--profile", profile_path)
    assert result.exit_code == 3 and "not a candump line" in error_line(result)
    result = invoke("analyze", "velocity", candump, "--profile", profile_path,
                    "--bus-channel", "vcan0,vcan1,vcan2")
    assert result.exit_code == 3 and "does not name" in error_line(result)
    result = invoke("analyze", "velocity", candump, "--profile", profile_path,
                    "--bus-channel", "can0")
    assert result.exit_code == 3 and "3 buses" in error_line(result)
    result = invoke("analyze", "velocity", candump, "--profile", profile_path,
                    "--bus-channel", "can0,,can2")
    assert result.exit_code == 3


def test_unwrap_counts_is_the_rotor_unwrapper_at_once():
    rng = np.random.default_rng(3)
    rpm = np.cumsum(rng.normal(0, 400, 3000)).clip(-18000, 18000)
    t = np.cumsum(np.where(rng.random(3000) < 0.05, 2e-3, 1e-3))  # some frames lost
    counts = np.cumsum(rpm / 60 * 8192 * np.diff(t, prepend=0.0)).astype(np.int64) + 5000
    angle = counts % 8192
    unwrapper = RotorUnwrapper(1)
    unwrapper.reset(np.array([angle[0]]), t[0], np.array([rpm[0]]))
    expected = [angle[0]] + [unwrapper.update(0, int(a), int(r), float(s))
                             for a, r, s in zip(angle[1:], rpm[1:], t[1:])]
    assert unwrap_counts(t, angle, rpm).tolist() == expected


def test_a_report_of_a_raw_log_and_a_run_log(candump, profile, profile_path, tmp_path):
    from test_analyze_logs import write_known_log

    run = write_known_log(tmp_path / "run.mcap")
    folder = tmp_path / "report"
    result = invoke("analyze", "report", candump, run, "--profile", profile_path, "-o", folder,
                    "-j", 1)
    assert result.exit_code == 0, result.output
    summary = json.loads((folder / "report.json").read_text())
    raw, logged = summary["logs"]
    assert raw["error"] is None and logged["error"] is None
    _check_known_bands(raw["velocity"], profile)
    assert raw["metadata"]["profile"] == str(profile_path)
    assert (folder / "report.html").read_text().count("<img") == 2


def test_a_modules_pooled_bands_are_those_of_its_cables_samples_together():
    from cdmtool.analysis.tracking import velocity_error_bands
    from cdmtool.analysis.velocity import cable_bands, pooled_bands

    rng = np.random.default_rng(5)
    parts = []
    for size in (400, 650, 0):
        t = np.sort(rng.uniform(0, 1, size))
        parts.append((t, rng.normal(0, 1, size), rng.normal(0, 1, size),
                      rng.integers(0, 4, size).astype(np.int8)))
    pooled = pooled_bands([cable_bands(*p) for p in parts])
    together = velocity_error_bands(*(np.concatenate([p[i] for p in parts])[:, None]
                                      if i else np.concatenate([p[0] for p in parts])
                                      for i in range(4)))["cables"][0]
    for name in PHASE_NAMES:
        for key in ("min_mm_s", "max_mm_s", "samples", "start_s", "end_s"):
            assert pooled[name][key] == together[name][key]
        assert pooled[name]["rms_mm_s"] == pytest.approx(together[name]["rms_mm_s"], rel=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.lists(st.integers(1, 599), max_size=5))
def test_feedback_counts_batch_by_batch_are_those_of_all_the_frames(seed, cuts):
    """The lost, late, duplicated and crowded feedback frames a run log's reading counts a
    batch at a time (its frames not kept) are those of all of them at once, wherever the
    batches split; a frame older than the batch before's last is counted as out of order."""
    from cdmtool.config import Config
    from cdmtool.io.analysis_inputs import FeedbackFrameCounts
    from cdmtool.io.canlogs import CanFrames

    rng = np.random.default_rng(seed)
    ticks = 600
    # 12 motors a tick, some frames lost, some late, some logged twice
    keep = rng.random((ticks, 12)) > 0.03
    jitter = np.where(rng.random((ticks, 12)) < 0.02, 0.35e-3, 0.0)
    time = (np.arange(ticks)[:, None] * 1e-3 + jitter + 1e-5 * np.arange(12))[keep]
    motor = np.broadcast_to(np.arange(12), (ticks, 12))[keep]
    data = rng.integers(0, 256, size=(time.size, 8), dtype=np.uint8)
    twice = rng.random(time.size) < 0.01
    # and some crowded: other values 0.1 ms after a frame (stamped when read)
    near = rng.random(time.size) < 0.01
    time = np.concatenate([time, time[twice] + 1e-6, time[near] + 1e-4])
    motor = np.concatenate([motor, motor[twice], motor[near]])
    data = np.concatenate([data, data[twice], data[near] ^ 1])
    order = np.argsort(time, kind="stable")
    time, motor, data = time[order], motor[order], data[order]
    frames = CanFrames(time_s=time, bus=(motor // 4).astype(np.int16),
                       arbitration_id=(0x201 + motor % 4).astype(np.uint32),
                       dlc=np.full(time.size, 8, dtype=np.uint8), data=data,
                       is_extended=np.zeros(time.size, bool), is_remote=np.zeros(time.size, bool),
                       direction=np.full(time.size, 1, dtype=np.int8))
    whole = FeedbackFrameCounts(Config())
    whole.add_frames(frames)
    lost, late, duplicates, out_of_order = whole.counts()
    assert duplicates.sum() == twice.sum() and lost.sum() > 0 and out_of_order == 0
    assert whole.crowded.sum() == near.sum()
    edges = [0, *sorted(c * time.size // 600 for c in cuts), time.size]
    for gathered in (1, FeedbackFrameCounts.BATCH_FRAMES):   # counted batch by batch, or not
        batched = FeedbackFrameCounts(Config())
        batched.BATCH_FRAMES = gathered
        for lo, hi in zip(edges[:-1], edges[1:]):
            batched.add_frames(frames.take(np.arange(lo, hi)))
        for name, ours, theirs in zip(("lost", "late", "duplicates", "out of order"),
                                      batched.counts(), whole.counts()):
            np.testing.assert_array_equal(ours, theirs, name)
        np.testing.assert_array_equal(batched.crowded, whole.crowded, "crowded")
    late_first = FeedbackFrameCounts(Config())
    late_first.BATCH_FRAMES = 1
    late_first.add_frames(frames.take(np.arange(time.size // 2, time.size)))
    late_first.add_frames(frames.take(np.arange(0, time.size // 2)))
    assert late_first.counts()[3] > 0
