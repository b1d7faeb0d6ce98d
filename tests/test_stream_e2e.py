"""End to end, as a lab runs it: `cdmtool sim serve` in one process, `cdmtool stream` in another
over python-can's socketcand interface, impedance on, 100 g at the end point. The run log reads
back, its raw frames decode with cantools and the shipped DBC to the positions and currents it
logged, and the tracking matches `sim run` of the same profile (within the paper's bands on a
quiet machine: bench/bench_stream.py)."""

from __future__ import annotations

import json
import re
import subprocess
import warnings
from pathlib import Path

import cantools
import numpy as np
import pytest

from cdmtool.drives.c610 import C610_DBC
from cdmtool.formats.frames import RX, TX
from cdmtool.runlog.reader import read_run_log, tick_column

from served import CDM, held_evidence, served
#: counts of the rotor per mm of cable: 8192 a rotor turn × 36:1, 1 mm lead (Eq. 35)
COUNTS_PER_MM = 8192 * 36
#: a module's cables (its bands count the samples of all three)
CABLES_PER_MODULE = 3
#: configs/emulated-arm.toml (the emulated arm on a shared VM misses its deadlines by several ms
#: now and then: a 0.2 s feedback timeout; the 0.5 s holds before and after the move that `sim
#: run` has), with what `sim run` does: the emulated tension sensors at 1 kHz (the default
#: 500 Hz halves the noise the tension filter sees, and the constant-velocity error with it)
EMULATED = Path(__file__).parent.parent / "configs" / "emulated-arm.toml"
assert not re.search(r"^settle_s\s*=", EMULATED.read_text(), flags=re.M), \
    "configs/emulated-arm.toml's holds changed"
CONFIG_TOML = EMULATED.read_text() + "[bus]\ntension_rate_hz = 1000.0\n"
#: the paper's velocity-error bands per phase (mm/s)
BANDS = {"acceleration": 0.03, "constant": 0.01, "deceleration": 0.03}
#: bench/bench_stream.py's worst difference of a module's RMS velocity error between `stream
#: --sim` and `sim run` of this run, over its phases and the runs with no tick skipped (the
#: ones judged here; `--tracking-only --repeats 8`, bench/RESULTS.md: 0.0011, 0.0002 and
#: 0.0002 mm/s accelerating, at constant velocity and decelerating; 0.0063 at constant
#: velocity with the ticks at any phase; an earlier run's worst of all its runs, skipped
#: ticks and all: 0.0068, 0.0042 and 0.0089)
BENCH_WORST_MM_S = 0.009
#: how far the stream's tracking may be from `sim run`'s, per phase: about twice the bench's
#: worst, or the paper's band where that is tighter (constant velocity)
TOLERANCE = {phase: min(band, 2 * BENCH_WORST_MM_S) for phase, band in BANDS.items()}


def _cdm(*args: str, cwd: Path) -> dict:
    out = subprocess.run(CDM + list(args), capture_output=True, text=True, cwd=cwd, timeout=120,
                         check=False)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout) if "--json" in args else {}


ATTEMPTS = 3


def _served_stream(tmp: Path, config: Path, profile: Path, log: Path) -> tuple[dict, float]:
    """`cdmtool stream` of ``profile`` against a `sim serve --load-g 100` of its own: the
    stream's JSON summary (a stopped run's too: exit 8) and the emulated arm's worst tick (ms
    late, from its closing lines)."""
    # the emulated arm holds the pose the move was planned from (straight), as the lab's does
    with served(config, "--load-g", "100", "--from-joints", *["0"] * 8, cwd=tmp,
                stop_timeout=20) as server:
        out = subprocess.run(
            CDM + ["--config", str(config), "stream", str(profile), "--interface",
                   "cdmtool_socketcand", "--host", "127.0.0.1", "--port", str(server.port),
                   "--impedance", "-o", str(log), "--json"],
            capture_output=True, text=True, cwd=tmp, timeout=120, check=False)
    assert out.returncode in (0, 8) and out.stdout.strip(), out.stderr
    return json.loads(out.stdout), server.worst_tick_late_ms()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The demo's pose move streamed to `sim serve --load-g 100` (again if the machine held
    the run up), and `sim run` of it."""
    tmp = tmp_path_factory.mktemp("e2e")
    config = tmp / "lab.toml"
    config.write_text(CONFIG_TOML)
    profile = tmp / "bend.csv"
    _cdm("plan", "move", "--to-joints", "0", "12", "0", "0", "0", "10", "8", "0", "-o",
         str(profile), cwd=tmp)
    for attempt in range(1, ATTEMPTS + 1):
        log = tmp / f"run-{attempt}.mcap"
        stream, emulator_late_ms = _served_stream(tmp, config, profile, log)
        skipped = _skipped_in_move(read_run_log(log, ()))
        evidence = held_evidence(stream, emulator_late_ms) + (
            [f"{skipped} deadlines skipped during the move"] if skipped else [])
        if not evidence or attempt == ATTEMPTS:
            break
        warnings.warn(f"stream end to end, run {attempt} of at most {ATTEMPTS} run again: the "
                      f"machine held it up ({'; '.join(evidence)}; its stop: "
                      f"{stream['stop_reason']})", stacklevel=1)
    sim = _cdm("--config", str(config), "sim", "run", str(profile), "--load-g", "100", "-o",
               str(tmp / "sim.mcap"), "--json", cwd=tmp)
    return stream, sim, read_run_log(log), evidence


def _skipped_in_move(log) -> int:
    """The deadlines the stream skipped between the move's start and end (the gaps of its
    ticks' times): a skipped tick holds every drive's command for a period, a disturbance
    that `sim run` never has (measured: ~0.1 mm/s for several samples at constant velocity,
    which alone takes a module's RMS error past the paper's 0.01)."""
    t = log.ticks["time_s"].to_numpy()
    start, end = float(log.metadata["move_start_s"]), float(log.metadata["move_end_s"])
    gaps = np.rint(np.diff(t) / 1e-3).astype(int) - 1
    return int(gaps[(t[1:] > start) & (t[:-1] < end)].clip(0).sum())


def test_the_run_log_reads_back_with_its_ticks_events_and_raw_frames(run):
    stream, _, log, _ = run
    assert stream["stop_reason"] == "done" and stream["impedance"]
    assert log.complete and len(log.ticks) == stream["ticks"]
    assert log.metadata["simulated"] == "false" and log.metadata["desired_tension"] == "model"
    assert list(log.events["kind"])[-1] == "stop"
    assert {"/can/tx", "/can/rx"} <= set(log.counts)
    assert log.counts["/can/tx"] == stream["frames_out"]
    # every frame received is logged, the pre-flight's too (issue 15 §4)
    assert log.counts["/can/rx"] == stream["frames_in"]


def test_the_counts_of_the_stream_and_of_both_routes_of_its_log_agree(run, tmp_path):
    """One definition of a skipped and a late tick, a lost and a late frame (docs/
    analysis.md): the stream's ticks are its run log's, and its run log and the candump log
    exported from it count the same frames."""
    stream, _, log, _ = run
    config = Path(log.path).parent / "lab.toml"
    profile = Path(log.path).parent / "bend.csv"
    mcap = _cdm("--config", str(config), "analyze", "velocity", str(log.path), "--json",
                cwd=tmp_path)
    assert (mcap["ticks"], mcap["skipped_ticks"], mcap["late_ticks"]) == \
        (stream["ticks"], stream["skipped_ticks"], stream["late_ticks"])
    assert stream["deadline_misses"] == stream["late_ticks"] + stream["skipped_ticks"]
    candump = tmp_path / "run.log"
    _cdm("--config", str(config), "log", "export", str(log.path), "--candump", str(candump),
         cwd=tmp_path)
    raw = _cdm("--config", str(config), "analyze", "velocity", str(candump), "--profile",
               str(profile), "--json", cwd=tmp_path)
    assert raw["ticks"] is None and raw["skipped_ticks"] is None
    assert [(c["lost_frames"], c["late_frames"]) for c in raw["cables"]] == \
        [(c["lost_frames"], c["late_frames"]) for c in mcap["cables"]]
    # the loop's lost frames are among the log's (which has the pre-flight's too)
    assert stream["lost_frames"] <= mcap["lost_frames"]
    assert stream["crowded_frames"] == 0   # sim serve's frames stamped when due


def test_the_commands_sent_decode_with_cantools_to_the_logged_currents(run):
    _, _, log, _ = run
    db = cantools.database.load_file(str(C610_DBC))
    frames = log.frames
    tx = np.flatnonzero(frames.direction == TX)
    n_ticks = len(log.ticks)
    n_tare = len(tx) // 3 - n_ticks - 3          # zero frames before, 3 zero stops after
    first = 3 * n_tare
    decoded = np.zeros((n_ticks, 12))
    for i, row in enumerate(tx[first:first + 3 * n_ticks]):
        assert frames.id[row] == 0x200
        values = db.decode_message(0x200, bytes(frames.data[row]))
        k, bus = divmod(i, 3)
        assert frames.bus[row] == bus
        decoded[k, 4 * bus:4 * bus + 4] = [values[f"ESC{e}_Current"] for e in range(1, 5)]
    logged = np.stack([log.ticks[tick_column(c, "current_a")].to_numpy()
                       for c in range(1, 13)], axis=1)
    np.testing.assert_allclose(decoded, np.round(logged * 1000) / 1000, atol=1e-9)
    # and the safe stop: the last frames to every bus carry zero current
    assert not frames.data[tx[-3:]].any()


def test_the_feedback_received_decodes_with_cantools_to_the_logged_positions(run):
    _, _, log, _ = run
    db = cantools.database.load_file(str(C610_DBC))
    frames = log.frames
    for c in (1, 6, 12):
        bus, esc = (c - 1) // 4, (c - 1) % 4 + 1
        mine = np.flatnonzero((frames.direction == RX) & (frames.bus == bus)
                              & (frames.id == 0x200 + esc))
        angles = {db.decode_message(0x200 + esc, bytes(frames.data[i]))["Rotor_Angle"]
                  for i in mine}
        x = log.ticks[tick_column(c, "x_mm")].to_numpy()
        logged = set(np.mod(np.rint(x * COUNTS_PER_MM).astype(np.int64), 8192).tolist())
        assert logged <= angles, f"cable {c}: {len(logged - angles)} logged angles not received"


def _timing(stream: dict) -> dict:
    """The run's timing, for a failure to show (what held_evidence judged)."""
    return {k: stream[k] for k in ("held_misses", "deadline_misses", "skipped_ticks",
                                   "late_us_worst", "compute_us_worst")}


def test_its_tracking_matches_sim_run(run):
    """Per module and phase, the RMS velocity error of the run on the emulated arm over
    socketcand matches that of `sim run` of the same profile within about twice the worst
    difference bench/bench_stream.py measures (0.018 mm/s accelerating and decelerating; the
    paper's 0.01 at constant velocity, which is tighter). Not on a run the machine held up
    in all its attempts (skipped deadlines during the move, measured): it is another run."""
    stream, sim, _, evidence = run
    if evidence:
        pytest.skip(f"every attempt was held up by the machine ({'; '.join(evidence)})")
    compared = 0
    for ours, theirs in zip(stream["modules"], sim["modules"]):
        for phase, tolerance in TOLERANCE.items():
            if theirs[phase]["samples"]:
                # on the clock a skipped tick's sample is not seen: at most one a cable each
                skipped = CABLES_PER_MODULE * stream["skipped_ticks"]
                assert theirs[phase]["samples"] - skipped <= ours[phase]["samples"] \
                    <= theirs[phase]["samples"], (ours["module"], phase, stream["skipped_ticks"])
                assert abs(ours[phase]["rms_mm_s"] - theirs[phase]["rms_mm_s"]) <= tolerance, \
                    (ours["module"], phase, ours[phase], theirs[phase], _timing(stream))
                compared += 1
    assert compared == 12
