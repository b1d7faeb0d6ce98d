"""Decoding a candump log: python-can's reader + cantools vs read_can_log + motor_feedback.

Builds a candump log of 12 motors on three buses (the default bus map) at 1 kHz feedback,
with a command frame on each bus and the three tension frames each millisecond, then decodes
every feedback frame both ways in one run (medians of ``--repeat`` runs each) and prints
frames/s and the ratio (goal ≥ 10×).

    .venv/bin/python bench/bench_canlog.py [--seconds 10] [--repeat 3] [--keep FILE.log]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cdmtool.formats.frames import empty_frames
from cdmtool.io.can_decode import motor_feedback
from cdmtool.io.can_writers import write_candump
from cdmtool.io.canlogs import DEFAULT_CHANNELS, read_can_log

CABLE_BUS = tuple((c - 1) // 4 for c in range(1, 13))
CABLE_ESC = tuple((c - 1) % 4 + 1 for c in range(1, 13))


def build_frames(seconds: float, start: float = 1765700000.0):
    """Per millisecond: 12 feedback frames, a 0x200 command on each bus, 3 tension frames."""
    ticks = round(seconds * 1000)
    per_tick = 12 + 3 + 3
    frames = empty_frames(ticks * per_tick)
    rng = np.random.default_rng(7)
    t = start + np.arange(ticks) * 1e-3
    k = np.arange(per_tick)
    frames.time_s[:] = (t[:, None] + k * 5e-6).ravel()
    ids = [0x200 + e for e in CABLE_ESC] + [0x200] * 3 + [0x301, 0x302, 0x303]
    buses = list(CABLE_BUS) + [0, 1, 2] + [0, 1, 2]
    frames.arbitration_id[:] = np.tile(ids, ticks)
    frames.bus[:] = np.tile(buses, ticks)
    frames.dlc[:] = 8
    frames.direction[:] = -1
    frames.data[:] = rng.integers(0, 256, size=frames.data.shape, dtype=np.uint8)
    frames.data[:, 0] &= 0x1F  # angle 0…8191
    return frames


def python_can_cantools(path: Path) -> int:
    import can
    import cantools

    from cdmtool.drives.c610 import C610_DBC

    db = cantools.database.load_file(str(C610_DBC))
    feedback_ids = {m.frame_id for m in db.messages if m.name.startswith("C610_Feedback")}
    decoded = 0
    with can.LogReader(path) as reader:
        for msg in reader:
            if msg.arbitration_id in feedback_ids:
                db.decode_message(msg.arbitration_id, msg.data, scaling=False)
                decoded += 1
    return decoded


def ours(path: Path) -> int:
    frames = read_can_log(path, DEFAULT_CHANNELS)
    return sum(len(f) for f in motor_feedback(frames, CABLE_BUS, CABLE_ESC))


def median_time(run, repeat: int) -> tuple[float, int]:
    """The median wall time of ``repeat`` calls of ``run``, and what it returned."""
    times = []
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        result = run()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="log length (default 10 s)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each decoder (median)")
    ap.add_argument("--keep", type=Path, help="write the log here and keep it")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        path = args.keep or Path(tmp) / "bench.log"
        frames = build_frames(args.seconds)
        t0 = time.perf_counter()
        write_candump(path, frames)
        t_write = time.perf_counter() - t0
        size = os.path.getsize(path)
        print(f"log: {args.seconds:g} s, {len(frames):,} frames "
              f"({len(frames) - 6 * int(args.seconds * 1000):,} feedback), {size / 1e6:.1f} MB; "
              f"written in {t_write:.2f} s ({len(frames) / t_write:,.0f} frames/s)")
        t_ours, n_ours = median_time(lambda: ours(path), args.repeat)
        t_ref, n_ref = median_time(lambda: python_can_cantools(path), args.repeat)
        if n_ours != n_ref:
            print(f"MISMATCH: {n_ours} vs {n_ref} feedback frames", file=sys.stderr)
            return 1
        total = len(frames)
        print(f"{'decoder (median of ' + str(args.repeat) + ')':<34} {'time s':>8} "
              f"{'frames/s':>12}")
        print(f"{'python-can LogReader + cantools':<34} {t_ref:8.2f} {total / t_ref:12,.0f}")
        print(f"{'read_can_log + motor_feedback':<34} {t_ours:8.2f} {total / t_ours:12,.0f}")
        print(f"ratio: {t_ref / t_ours:.1f}x (goal >= 10x)")
    return 0


if __name__ == "__main__":
    from timing import record_results

    sys.exit(record_results(main))
