"""Reading a long run log: read_run_log's time and peak memory (goal for one hour: ≤ 60 s,
≤ 2 GB, as the raw log's).

Writes a run log of ``--minutes`` of 12-cable ticks at 1 kHz (random values, through
RunLogWriter.ticks, no frames), then reads it in a process of its own and prints the wall time,
the peak resident memory and the ticks per second, with the one-hour figure extrapolated
linearly when the log is shorter.

    .venv/bin/python bench/bench_runlog.py [--minutes 60] [--keep FILE.mcap]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cdmtool.runlog.schema import TICK_CABLE_FIELDS
from cdmtool.runlog.writer import RunLogWriter

#: ticks written per RunLogWriter.ticks call
_BLOCK = 10_000

_READ = """
import resource, sys, time
t0 = time.perf_counter()
from cdmtool.runlog.reader import read_run_log
run = read_run_log(sys.argv[1])
t = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(len(run.ticks), t, peak)
"""


def write_log(path: Path, ticks: int) -> None:
    rng = np.random.default_rng(11)
    with RunLogWriter(path) as log:
        log.event(0.0, "start", "bench")
        for start in range(0, ticks, _BLOCK):
            k = min(_BLOCK, ticks - start)
            cables = rng.normal(size=(k, len(TICK_CABLE_FIELDS), 12))
            log.ticks((start + np.arange(k)) * 1e-3, cables)
        log.event(ticks * 1e-3, "stop", "done")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="log length (default 60)")
    ap.add_argument("--keep", type=Path, help="write the log here and keep it")
    args = ap.parse_args(argv)
    ticks = int(args.minutes * 60_000)
    with tempfile.TemporaryDirectory() as tmp:
        path = args.keep or Path(tmp) / "bench.mcap"
        t0 = time.perf_counter()
        write_log(path, ticks)
        print(f"log: {args.minutes:g} min, {ticks:,} ticks, "
              f"{os.path.getsize(path) / 1e6:,.0f} MB, written in "
              f"{time.perf_counter() - t0:.1f} s")
        done = subprocess.run([sys.executable, "-c", _READ, str(path)], capture_output=True,
                              text=True, check=True)
        n, seconds, peak = done.stdout.split()
        n, seconds, peak = int(n), float(seconds), int(peak)
        if n != ticks:
            print(f"MISMATCH: read {n:,} of {ticks:,} ticks", file=sys.stderr)
            return 1
        print(f"read_run_log: {seconds:.1f} s ({n / seconds:,.0f} ticks/s), peak "
              f"{peak / 1e9:.2f} GB (the whole process)")
        if args.minutes < 60:
            scale = 60 / args.minutes
            print(f"one hour, extrapolated: {seconds * scale:.0f} s, ticks table "
                  f"{n * scale * (3 + 12 * len(TICK_CABLE_FIELDS)) * 8 / 1e9:.1f} GB "
                  "(goal ≤ 60 s, ≤ 2 GB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
