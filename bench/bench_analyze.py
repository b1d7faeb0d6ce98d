"""`cdmtool analyze velocity` of a long raw CAN log: wall time and peak memory (issue 9's goal
for a one-hour log of 12 motors at 1 kHz, about 43 million feedback frames: ≤ 60 s, ≤ 2 GB).

Builds a candump log of the default bus map (12 C610s on can0–can2) — per millisecond a 0x200
command frame on each bus and the 12 feedback frames — whose motors follow a 12-cable move
(convolution planner) at the start of the log, then rest, with a known velocity error; runs
`cdmtool analyze velocity LOG --profile P.csv --json` in a process of its own and prints its
wall time, its peak resident memory and the frames per second.

    .venv/bin/python bench/bench_analyze.py [--minutes 60] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cdmtool.formats.frames import empty_frames
from cdmtool.io.can_writers import write_candump
from cdmtool.io.profiles import profile_table, write_csv
from cdmtool.planning.convolution import convolution_profile
from cdmtool.planning.limits import MoveLimits

EPOCH = 1765700000.0
T = 1e-3
#: the move at the start of the log (mm per cable) and the rest before it (ticks)
DISPLACEMENTS = [10.0, -4.0, 2.0, 6.0, -8.0, 6.0, 1.0, 3.0, -1.0, 12.0, -0.5, 5.0]
PRE = 500
#: rotor rpm per mm/s of cable (lead 1 mm, gear 36)
RPM_PER_MM_S = 60.0 * 36.0
CHUNK_TICKS = 600_000
#: runs the command given as arguments; prints its wall time, peak RSS and output as JSON
MEASURE = """
import json, resource, subprocess, sys, time
started = time.perf_counter()
done = subprocess.run(sys.argv[1:], capture_output=True, text=True)
wall = time.perf_counter() - started
sys.stderr.write(done.stderr)
print(json.dumps({"wall_s": wall, "stdout": done.stdout,
                  "peak_rss_bytes": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024}))
sys.exit(done.returncode)
"""


def build_log(path: Path, minutes: float, profile) -> int:
    """Write the candump log in chunks of ticks; returns the number of feedback frames."""
    ticks = round(minutes * 60_000)
    v_profile = profile.velocity
    rng = np.random.default_rng(1)
    counts = np.full(12, 2.0 * 8192 * 36)  # the sliders start 2 mm out
    per_tick = 15
    written = 0
    with open(path, "wb") as out:
        for start in range(0, ticks, CHUNK_TICKS):
            k = np.arange(start, min(start + CHUNK_TICKS, ticks))
            n = k.size
            index = k - PRE
            inside = (index >= 0) & (index < v_profile.shape[0])
            v = np.zeros((n, 12))
            v[inside] = v_profile[index[inside]]
            rpm = np.rint(v * RPM_PER_MM_S + rng.normal(0.0, 3.0, (n, 12)))
            position = counts + np.cumsum(rpm / 60.0 * 8192 * T, axis=0)
            counts = position[-1]
            angle = np.rint(position).astype(np.int64) % 8192
            frames = empty_frames(n * per_tick)
            t = EPOCH + k * T
            frames.time_s[:] = (t[:, None] + np.arange(per_tick) * 6e-5).ravel()
            esc = np.arange(12) % 4 + 1
            # the tick's command frames first, then the feedback of the sample they start
            ids = np.concatenate([[0x200] * 3, 0x200 + esc])
            buses = np.concatenate([[0, 1, 2], np.arange(12) // 4])
            frames.arbitration_id[:] = np.tile(ids, n)
            frames.bus[:] = np.tile(buses, n)
            frames.dlc[:] = 8
            data = frames.data.reshape(n, per_tick, 8)
            data[:, 3:, 0:2] = angle.astype(">u2").view(np.uint8).reshape(n, 12, 2)
            data[:, 3:, 2:4] = rpm.astype(">i2").view(np.uint8).reshape(n, 12, 2)
            current = np.where(index >= 0, 300, 0).astype(">i2")
            data[:, :3, 0:2] = current.view(np.uint8).reshape(n, 1, 2)
            part = path.with_suffix(".part.log")
            write_candump(part, frames)
            out.write(part.read_bytes())
            part.unlink()
            written += 12 * n
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="log length (default 60)")
    ap.add_argument("--keep", type=Path, help="build the log and profile here and keep them")
    args = ap.parse_args(argv)
    profile = convolution_profile(DISPLACEMENTS, MoveLimits(), 1000.0, "none")
    with tempfile.TemporaryDirectory(prefix="cdmtool-bench-") as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        log, profile_path = folder / "hour.log", folder / "move.csv"
        write_csv(profile_table(profile), str(profile_path), threads=1)
        started = time.perf_counter()
        feedback = build_log(log, args.minutes, profile)
        built = time.perf_counter() - started
        size = log.stat().st_size
        print(f"built {log.name}: {args.minutes:g} min, {feedback:,} feedback frames, "
              f"{size / 1e9:.2f} GB in {built:.1f} s")
        command = [str(Path(sys.executable).parent / "cdmtool"), "analyze", "velocity", str(log),
                   "--profile", str(profile_path), "--json"]
        # measured from a small interpreter of its own: a child forked from this process
        # (which holds the frames it built) would count this process's pages as its own
        done = subprocess.run([sys.executable, "-c", MEASURE, *command], capture_output=True,
                              text=True, check=False)
        if done.returncode != 0:
            print(done.stderr.strip(), file=sys.stderr)
            return 1
        result = json.loads(done.stdout.splitlines()[-1])
        wall, peak = result["wall_s"], result["peak_rss_bytes"]
        summary = json.loads(result["stdout"])
        print(f"analyze velocity: {wall:.1f} s (goal ≤ 60 s for an hour), peak RSS "
              f"{peak / 1e9:.2f} GB (goal ≤ 2 GB), {feedback / wall / 1e6:.2f} M feedback "
              "frames/s")
        print(f"  lost {summary['lost_frames']}, late {summary['late_frames']}, cable 01 "
              f"acceleration RMS {summary['cables'][0]['acceleration']['rms_mm_s']:.4f} mm/s")
    return 0


if __name__ == "__main__":
    from timing import record_results

    sys.exit(record_results(main))
