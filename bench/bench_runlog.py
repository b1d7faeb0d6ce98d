"""A long run log: reading it, and `analyze velocity` of it (goal for one hour of 12 cables at
1 kHz, 3.6 M ticks: ≤ 60 s, ≤ 2 GB, as the raw log's).

Writes a run log of ``--minutes`` of 12-cable ticks at 1 kHz (random values, through
RunLogWriter.ticks, no frames, no profile attached), then, each in an interpreter of its own,
measures the wall time and peak resident memory of: ``read_run_log`` of every field,
what `analyze velocity` reads of it (``read_velocity_run_log``), and the whole
`cdmtool analyze velocity LOG --json` process. A log shorter than an hour gets its one-hour
figures extrapolated linearly, and says so.

    .venv/bin/python bench/bench_runlog.py [--minutes 60] [--keep FILE.mcap]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench_analyze import MEASURE
from cdmtool.runlog.schema import TICK_CABLE_FIELDS
from cdmtool.runlog.writer import RunLogWriter

#: ticks written per RunLogWriter.ticks call
_BLOCK = 10_000

_READ = """
import sys, time
t0 = time.perf_counter()
from pathlib import Path
from cdmtool.io.analysis_inputs import read_velocity_run_log
from cdmtool.runlog.reader import read_run_log
path = Path(sys.argv[1])
run = read_run_log(path) if sys.argv[2] == "all" else read_velocity_run_log(path)
print(len(run.ticks), time.perf_counter() - t0)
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


def _hour(minutes: float, seconds: float) -> str:
    return "" if minutes >= 60 else f" (one hour, extrapolated: {seconds * 60 / minutes:.0f} s)"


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
        for which, label in (("all", "every field"),
                             ("velocity", "what analyze velocity reads")):
            # started from MEASURE's small interpreter: a child's peak RSS starts at its
            # parent's at the fork, and this process has just written the log
            done = subprocess.run([sys.executable, "-c", MEASURE, sys.executable, "-c", _READ,
                                   str(path), which], capture_output=True, text=True,
                                  check=True)
            result = json.loads(done.stdout.splitlines()[-1])
            n, seconds = result["stdout"].split()
            n, seconds, peak = int(n), float(seconds), result["peak_rss_bytes"]
            if n != ticks:
                print(f"MISMATCH: read {n:,} of {ticks:,} ticks", file=sys.stderr)
                return 1
            print(f"read_run_log, {label}: {seconds:.1f} s ({n / seconds:,.0f} ticks/s), peak "
                  f"{peak / 1e9:.2f} GB (the whole process){_hour(args.minutes, seconds)}")
        command = [str(Path(sys.executable).parent / "cdmtool"), "analyze", "velocity",
                   str(path), "--json"]
        done = subprocess.run([sys.executable, "-c", MEASURE, *command], capture_output=True,
                              text=True, check=False)
        if done.returncode != 0:
            print(done.stderr.strip(), file=sys.stderr)
            return 1
        result = json.loads(done.stdout.splitlines()[-1])
        wall, peak = result["wall_s"], result["peak_rss_bytes"]
        print(f"analyze velocity --json, the whole process: {wall:.1f} s, peak RSS "
              f"{peak / 1e9:.2f} GB{_hour(args.minutes, wall)} (goal for an hour ≤ 60 s, "
              "≤ 2 GB)")
    return 0


if __name__ == "__main__":
    from timing import record_results

    sys.exit(record_results(main))
