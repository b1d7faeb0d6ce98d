"""CAN: the C610 codec against cantools, and `cdmtool stream` against the emulated arm.

    .venv/bin/python bench/bench_stream.py [--seconds 60] [--repeats 5]
        [--codec-only | --phases-only | --tracking-only]

1. Codec: the same 100,000 feedback frames decoded and 100,000 command frames encoded by
   cdmtool and by cantools on the shipped DBC, each the median of 3–5 passes; frames/s and
   the ratio (goal ≥ 10×). Decoding three ways: the loop's own path (``ArmLink.receive_rows``:
   a tick's frames as rows, decoded and filed in one compiled pass), one frame at a time in
   Python (``c610.unpack_feedback``, struct), and a log's frames at once (numpy).
2. A run of ``--seconds`` at 1 kHz (default 60) against ``cdmtool sim serve`` in another
   process, with python-can's socketcand interface and with cdmtool_socketcand, then with
   ``--sim``: the tick compute time (median, p99; goal p99 ≤ 250 µs), deadline misses (goal
   ≤ 0.1 %) and lost frames (goal 0), as the stream's JSON summary reports them.
2b. Where a tick's compute goes: ``stream`` in this process against its own ``sim serve``, each
   phase of the tick timed (``--phases-only`` for this alone).
2a. This machine's floor: a loop that only reads the clock for ``--seconds`` on the core the
   stream's loop takes, at its priority: how often the machine alone holds it up more than a
   deadline miss.
3. Tracking: the demo's pose move with 100 g and impedance on, as the end-to-end test streams
   it, to the emulated arm ``--repeats`` times against ``sim run`` of it: the largest
   difference of a module's RMS velocity error, per phase (the paper's bands: 0.03 and
   0.01 mm/s); with the ticks put just after the feedback (the default) and at whatever phase
   a run starts at (``stream.phase_probe_s = 0``).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can
import cantools
import numpy as np
from timing import median_time

from cdmtool.drives import c610
from cdmtool.drives.busmap import BusMap
from cdmtool.formats.frames import RX, frame_rows
from cdmtool.drives.link import ArmLink
from cdmtool.errors import SafetyStop
from cdmtool.config import Config
from cdmtool import jit

ROOT = Path(__file__).resolve().parent.parent
CDM = [sys.executable, "-c", "from cdmtool.cli.main import main; main()"]
#: feedback frames of a tick on the default map: one from each of the 12 motors
TICK_FRAMES = 12
#: the emulated arm's config: its feedback timeout allows for the VM's timer jitter
EMULATED = ["--config", str(ROOT / "configs" / "emulated-arm.toml")]


def codec() -> None:
    db = cantools.database.load_file(str(c610.C610_DBC))
    rng = np.random.default_rng(0)
    n = 100_000
    angles = rng.integers(0, 8192, n)
    rpms = rng.integers(-18000, 18000, n)
    currents = rng.integers(-10000, 10000, n)
    frames = [c610.encode_feedback(a, r, i) for a, r, i in zip(angles, rpms, currents)]
    esc = [int(e) for e in rng.integers(1, 9, n)]
    feedback = {e: db.get_message_by_frame_id(0x200 + e) for e in range(1, 9)}
    command = db.get_message_by_frame_id(0x200)
    counts = rng.integers(-10000, 10000, (n, 4)).tolist()
    amps = [{f"ESC{k + 1}_Current": c[k] / 1000 for k in range(4)} for c in counts]

    unpack = c610.unpack_feedback   # bound once
    ours_dec = median_time(lambda: [unpack(f) for f in frames], 3)
    block = np.frombuffer(b"".join(frames), dtype=np.uint8).reshape(n, 8)
    ours_batch = median_time(lambda: c610.decode_feedback_array(block), 5)
    # the loop's own path: ArmLink files a tick's frames (rows) in one compiled pass, which
    # decodes each and stores its cable's angle, rpm, current and times
    link = ArmLink([can.Bus(interface="virtual", channel=f"bench-{b}") for b in range(3)],
                   BusMap(Config().bus))
    rows = frame_rows(n)
    rows["id"], rows["dlc"], rows["direction"] = 0x200 + np.array(esc), 8, RX
    rows["bus"] = rng.integers(0, 3, n)
    rows["data"] = block
    receive = link.receive_rows
    ticks = [rows[k:k + TICK_FRAMES] for k in range(0, n, TICK_FRAMES)]
    receive(ticks[0], TICK_FRAMES)            # compiled before it is timed
    ours_loop = median_time(lambda: [receive(t, len(t)) for t in ticks], 5)
    for bus in link.buses:
        bus.shutdown()
    theirs_dec = median_time(lambda: [feedback[e].decode(f) for e, f in zip(esc, frames)], 3)
    ours_enc = median_time(lambda: [c610.encode_command(c) for c in counts], 3)
    theirs_enc = median_time(lambda: [command.encode(a) for a in amps], 3)
    # the loop's own path: a tick's 3 command frames' payloads (12 currents) in one compiled
    # pass into the rows it sends and logs
    payloads = jit.compiled_module(c610).command_payloads
    slots = np.arange(12, dtype=np.int64).reshape(3, 4)
    sent = frame_rows(3)
    tick_counts = [np.array(counts[k:k + 3], dtype=np.int16).ravel()
                   for k in range(0, n, 3)]
    payloads(tick_counts[0], slots, sent, 0.0)    # compiled before it is timed
    ours_enc_loop = median_time(lambda: [payloads(c, slots, sent, 0.0) for c in tick_counts],
                                5)
    print(f"C610 codec, {n:,} frames each (goal >= 10x)")
    print(f"   {'':42s} {'cdmtool':>14s} {'cantools':>14s} {'ratio':>7s}")
    for label, ours, theirs in (
            (f"decode feedback, the loop's pass ({TICK_FRAMES}/call)", ours_loop, theirs_dec),
            ("decode feedback, per frame (struct)", ours_dec, theirs_dec),
            ("decode feedback, a log's (numpy)", ours_batch, theirs_dec),
            ("encode commands, the loop's pass (3/call)", ours_enc_loop, theirs_enc),
            ("encode command, per frame (struct)", ours_enc, theirs_enc)):
        print(f"   {label:42s} {n / ours / 1e6:10.2f} M/s {n / theirs / 1e6:10.3f} M/s "
              f"{theirs / ours:6.1f}x")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cdm(args: list[str]) -> dict:
    """Run cdmtool; its JSON. A stream stopped by a safety check (exit 8) still printed its
    summary: it is reported with its stop reason."""
    out = subprocess.run(CDM + args, capture_output=True, text=True, cwd=ROOT, check=False)
    if out.returncode == 8 and out.stdout.strip():
        return json.loads(out.stdout)
    if out.returncode != 0:
        raise SystemExit(f"{' '.join(args[:3])} failed ({out.returncode}): "
                         f"{out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout) if "--json" in args else {}


def runs(seconds: float, repeats: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        # the demo's pose move, slowed down to last ``seconds`` (its largest cable moves 5.4 mm)
        profile = Path(tmp) / "move.csv"
        _cdm(["plan", "move", "--to-joints", "0", "12", "0", "0", "0", "10", "8", "0",
              "--vmax", f"{5.4 / seconds:g}", "-o", str(profile)])
        port = _free_port()
        server = subprocess.Popen(CDM + EMULATED + ["sim", "serve", "--port", str(port)], cwd=ROOT,
                                  stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
        results = []
        try:
            time.sleep(3.0)
            for label, interface in (("python-can socketcand", "socketcand"),
                                     ("cdmtool_socketcand", "cdmtool_socketcand")):
                log = Path(tmp) / f"{interface}.mcap"
                results.append((label, _cdm(EMULATED + [
                    "stream", str(profile), "--interface", interface,
                                             "--host", "127.0.0.1", "--port", str(port),
                                             "-o", str(log), "--json"])))
        finally:
            server.send_signal(signal.SIGTERM)
            server.wait(10)
        results.append(("--sim (its own sim serve)",
                        _cdm(EMULATED + ["stream", str(profile), "--sim", "-o",
                              str(Path(tmp) / "sim.mcap"), "--json"])))
    print(f"stream, 12 motors at 1 kHz, a {seconds:g} s move (+ tare and holds) against sim "
          f"serve in another process, {os.cpu_count()} cores")
    print(f"   {'client':28s} {'ticks':>7s} {'median':>8s} {'p99':>8s} {'worst':>8s} "
          f"{'misses':>8s} {'held':>7s} {'lost':>7s}")
    for label, s in results:
        misses = 100.0 * s["deadline_misses"] / max(s["ticks"], 1)
        held = 100.0 * s["held_misses"] / max(s["ticks"], 1)
        lost = 100.0 * s["lost_frames"] / max(12 * s["ticks"], 1)
        print(f"   {label:28s} {s['ticks']:7d} {s['compute_us_median']:6.0f}us "
              f"{s['compute_us_p99']:6.0f}us {s['compute_us_worst']:6.0f}us {misses:7.2f}% "
              f"{held:6.2f}% {lost:6.2f}%" + ("" if s["stop_reason"] == "done" else
                                 f"   STOPPED: {s['stop_reason']}"))
    print("   goals: p99 <= 250 us, deadline misses <= 0.1 %, lost frames 0; held: the misses "
          "whose wait began on time (the OS or the machine held the loop)")


def tracking(repeats: int) -> None:
    """The demo's pose move with 100 g and impedance on, as tests/test_stream_e2e.py runs it
    (configs/emulated-arm.toml, the emulated tension sensors at 1 kHz), streamed to the
    emulated arm ``repeats`` times against `sim run` of it: the largest difference of a
    module's RMS velocity error per phase; with the ticks just after the feedback (the
    default) and at whatever phase a run starts at (``stream.phase_probe_s = 0``)."""
    with tempfile.TemporaryDirectory() as tmp:
        emulated = (ROOT / "configs" / "emulated-arm.toml").read_text()
        config = Path(tmp) / "lab.toml"
        config.write_text(emulated + "[bus]\ntension_rate_hz = 1000.0\n")
        any_phase = Path(tmp) / "any-phase.toml"
        if "\n[stream]\n" not in emulated or "phase_probe_s" in emulated:
            raise SystemExit("configs/emulated-arm.toml's [stream] changed: update the bench")
        any_phase.write_text(emulated.replace("\n[stream]\n", "\n[stream]\nphase_probe_s = 0.0\n")
                             + "[bus]\ntension_rate_hz = 1000.0\n")
        bend = Path(tmp) / "bend.csv"
        _cdm(["plan", "move", "--to-joints", "0", "12", "0", "0", "0", "10", "8", "0", "-o",
              str(bend)])
        sim = _cdm(["--config", str(config), "sim", "run", str(bend), "--load-g", "100", "-o",
                    str(Path(tmp) / "bend-sim.mcap"), "--json"])
        diffs: dict[str, list[dict[str, float]]] = {"after": [], "any": []}
        skipped: dict[str, list[int]] = {"after": [], "any": []}
        for k in range(repeats):
            for way, path in (("after", config), ("any", any_phase)):
                ours = _cdm(["--config", str(path), "stream", str(bend), "--sim", "--load-g",
                             "100", "--impedance", "-o", str(Path(tmp) / f"bend-{way}-{k}.mcap"),
                             "--json"])
                if ours["stop_reason"] != "done":
                    print(f"   (pose-move run {k + 1} stopped: {ours['stop_reason']})")
                    continue
                skipped[way].append(ours["skipped_ticks"])
                diffs[way].append({p: max(abs(a[p]["rms_mm_s"] - b[p]["rms_mm_s"])
                                          for a, b in zip(ours["modules"], sim["modules"]))
                                   for p in ("acceleration", "constant", "deceleration")})
    print(f"tracking of the demo's pose move with 100 g, impedance on: stream --sim vs sim run, "
          f"the largest difference of a module's RMS velocity error per phase, {repeats} runs "
          "each way")
    for way, label in (("after", "ticks just after the feedback (default)"),
                       ("any", "ticks at any phase (stream.phase_probe_s = 0)")):
        clean = [d for d, s in zip(diffs[way], skipped[way]) if s == 0]
        print(f"   {label}; skipped ticks per run: {skipped[way]}; worst of all runs, and of "
              f"the {len(clean)} with none skipped (the runs the e2e test judges: a skipped "
              "tick holds every drive's command a period)")
        for p in ("acceleration", "constant", "deceleration"):
            values = sorted(d[p] for d in diffs[way]) or [float("nan")]
            unheld = max((d[p] for d in clean), default=float("nan"))
            print(f"      {p:14s} median {values[len(values) // 2]:.4f} mm/s, worst "
                  f"{values[-1]:.4f} mm/s, worst with none skipped {unheld:.4f} mm/s   (the "
                  f"paper's band: {0.01 if p == 'constant' else 0.03} mm/s)")


def machine_floor(seconds: float) -> None:
    """What this machine alone does to a loop on a core of its own: a loop that only reads the
    clock, pinned and prioritized as the stream's loop is (nothing else running), counting
    the times it is held up more than a deadline miss (0.5 ms)."""
    from cdmtool.runtime.realtime import realtime_scheduling
    from cdmtool.runtime.stream import DEADLINE_MISS_S

    held = 0
    worst = 0.0
    with realtime_scheduling(True, pacing="spin") as notes:
        start = last = time.perf_counter()
        while last - start < seconds:
            now = time.perf_counter()
            gap = now - last
            last = now
            if gap > DEADLINE_MISS_S:
                held += 1
                worst = max(worst, gap)
    print(f"this machine's floor: a loop that only reads the clock on the stream loop's core, "
          f"{seconds:g} s" + (f" ({'; '.join(notes)})" if notes else ""))
    share = 100 * held / (seconds * 1e3)
    print(f"   held up > {DEADLINE_MISS_S * 1e3:g} ms {held} times: {share:.3f} % of its "
          f"milliseconds; the longest {worst * 1e3:.2f} ms")


def phases(seconds: float) -> None:
    """Where a tick's compute goes: ``stream`` run in this process against its own ``sim
    serve`` child (as ``--sim``), each phase of the tick timed by a wrapper (its own call in
    each phase's figure)."""
    import collections

    from cdmtool.drives.buses import buses_open
    from cdmtool.config import load_config
    from cdmtool.io.profiles import read_profile
    from cdmtool.runlog.writer import RunLogWriter
    from cdmtool.runtime import loop as loop_module, stream
    from cdmtool.runtime.emulated import served_arm

    timings: dict[str, list[int]] = collections.defaultdict(list)

    def timed(owner, name: str, label: str) -> None:
        f = getattr(owner, name)

        def call(*args, **kwargs):
            start = time.perf_counter_ns()
            result = f(*args, **kwargs)
            timings[label].append(time.perf_counter_ns() - start)
            return result
        setattr(owner, name, call)

    for owner, name, label in (
            (ArmLink, "poll", "poll (read, parse, decode, file, log the frames)"),
            (loop_module.ClosedLoop, "tick", "the tick's objects (controller, unwrapping)"),
            (stream, "_limit_fault", "limit checks"),
            (ArmLink, "send_currents", "send the 3 command frames (and log them)"),
            (RunLogWriter, "tick", "log the tick"),
            (RunLogWriter, "frame_rows", "log frames (a call; 2 a tick)")):
        timed(owner, name, label)
    config_path = ROOT / "configs" / "emulated-arm.toml"
    config = load_config(config_path)
    with tempfile.TemporaryDirectory() as tmp:
        move = Path(tmp) / "move.csv"    # the demo's pose move, lasting ``seconds``
        _cdm(["plan", "move", "--to-joints", "0", "12", "0", "0", "0", "10", "8", "0",
              "--vmax", f"{5.4 / seconds:g}", "-o", str(move)])
        profile, _ = read_profile(move, config.arm)
        with served_arm(config_path=str(config_path)) as served, \
                buses_open(config.bus, interface="cdmtool_socketcand", host=served.host,
                           port=served.port) as buses:
            try:
                result = stream.stream_run(profile, config,
                                           ArmLink(buses, BusMap(config.bus)),
                                           log_path=Path(tmp) / "run.mcap",
                                           settings=config.stream)
            except SafetyStop as e:   # the ticks up to the stop still tell where time went
                if getattr(e, "result", None) is None:
                    raise
                result = e.result
    ticks = len(result.compute_us)
    print(f"a tick's phases, stream --sim in one process, a {seconds:g} s move: compute median "
          f"{np.median(result.compute_us):.0f} us, p99 {np.percentile(result.compute_us, 99):.0f} "
          f"us ({ticks} ticks)" + ("" if result.stop_reason == "done" else
                                   f"   STOPPED: {result.stop_reason}"))
    for label, values in timings.items():
        v = np.array(values[-ticks:]) / 1e3
        print(f"   {label:52s} median {np.median(v):6.1f} us   p99 {np.percentile(v, 99):6.1f} us")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--codec-only", action="store_true")
    parser.add_argument("--phases-only", action="store_true")
    parser.add_argument("--tracking-only", action="store_true")
    args = parser.parse_args()
    if args.phases_only:
        phases(args.seconds)
        return
    if args.tracking_only:
        tracking(args.repeats)
        return
    codec()
    if not args.codec_only:
        phases(args.seconds)
        machine_floor(args.seconds)
        runs(args.seconds, args.repeats)
        tracking(args.repeats)


if __name__ == "__main__":
    from timing import record_results

    record_results(main)
