"""A long run log: reading it, and `analyze velocity` of it (goal for one hour of 12 cables at
1 kHz, 3.6 M ticks: ≤ 60 s, ≤ 2 GB, as the raw log's).

Writes a run log of ``--minutes`` of 12-cable ticks at 1 kHz (random values, through
RunLogWriter.ticks, no profile attached), twice: with no CAN frames, as a `sim run` log,
and with a stream's 12 feedback and 3 command frames a tick (47 M frames an hour). Then, each
in an interpreter of its own, it measures the wall time and peak resident memory of
``read_run_log`` of every field (the first log), of what `analyze velocity` reads
(``read_velocity_run_log``), and of the whole `cdmtool analyze velocity LOG --json`
process. A log shorter than an hour gets its one-hour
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
from cdmtool.config import load_config
from cdmtool.runlog.reader import read_run_log
path = Path(sys.argv[1])
run = read_run_log(path) if sys.argv[2] == "all" else \
    read_velocity_run_log(path, load_config(None))
print(len(run.ticks), time.perf_counter() - t0)
"""


def stream_frames(time_s: np.ndarray, rng) -> np.ndarray:
    """A stream's CAN frames at ticks ``time_s``, as the link hands them to the log: each
    tick 12 C610 feedback frames (0x201…0x204 on 3 buses, their angle and rpm changing) and
    3 command frames (0x200 a bus)."""
    from cdmtool.formats.frames import FRAME_ROW, RX, TX

    k = time_s.size
    rows = np.zeros((k, 15), dtype=FRAME_ROW)
    rows["time_s"] = time_s[:, None] + 1e-5 * np.arange(15)
    rows["dlc"] = 8
    rows["bus"][:, :12] = np.arange(12) // 4
    rows["id"][:, :12] = 0x201 + np.arange(12) % 4
    rows["direction"][:, :12] = RX
    rows["data"][:, :12] = rng.integers(0, 256, size=(k, 12, 8), dtype=np.uint8)
    rows["bus"][:, 12:] = np.arange(3)
    rows["id"][:, 12:] = 0x200
    rows["direction"][:, 12:] = TX
    return rows.reshape(-1)


def write_log(path: Path, ticks: int, frames: bool = False) -> None:
    rng = np.random.default_rng(11)
    with RunLogWriter(path) as log:
        log.event(0.0, "start", "bench")
        for start in range(0, ticks, _BLOCK):
            k = min(_BLOCK, ticks - start)
            cables = rng.normal(size=(k, len(TICK_CABLE_FIELDS), 12))
            time_s = (start + np.arange(k)) * 1e-3
            log.ticks(time_s, cables)
            if frames:
                log.frame_rows(stream_frames(time_s, rng))
        log.event(ticks * 1e-3, "stop", "done")


def _hour(minutes: float, seconds: float) -> str:
    return "" if minutes >= 60 else f" (one hour, extrapolated: {seconds * 60 / minutes:.0f} s)"


def _measure(path: Path, ticks: int, minutes: float, which: str, label: str) -> bool:
    """``read_run_log`` of ``which`` fields in an interpreter of its own, printed; False if it
    read the wrong number of ticks."""
    # started from MEASURE's small interpreter: a child's peak RSS starts at its parent's at
    # the fork, and this process has just written the log
    done = subprocess.run([sys.executable, "-c", MEASURE, sys.executable, "-c", _READ,
                           str(path), which], capture_output=True, text=True, check=True)
    result = json.loads(done.stdout.splitlines()[-1])
    n, seconds = result["stdout"].split()
    n, seconds, peak = int(n), float(seconds), result["peak_rss_bytes"]
    if n != ticks:
        print(f"MISMATCH: read {n:,} of {ticks:,} ticks", file=sys.stderr)
        return False
    print(f"  read_run_log, {label}: {seconds:.1f} s ({n / seconds:,.0f} ticks/s), peak "
          f"{peak / 1e9:.2f} GB (the whole process){_hour(minutes, seconds)}")
    return True


def _analyze(path: Path, minutes: float) -> bool:
    command = [str(Path(sys.executable).parent / "cdmtool"), "analyze", "velocity",
               str(path), "--json"]
    done = subprocess.run([sys.executable, "-c", MEASURE, *command], capture_output=True,
                          text=True, check=False)
    if done.returncode != 0:
        print(done.stderr.strip(), file=sys.stderr)
        return False
    result = json.loads(done.stdout.splitlines()[-1])
    wall, peak = result["wall_s"], result["peak_rss_bytes"]
    print(f"  analyze velocity --json, the whole process: {wall:.1f} s, peak RSS "
          f"{peak / 1e9:.2f} GB{_hour(minutes, wall)} (goal for an hour ≤ 60 s, ≤ 2 GB)")
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="log length (default 60)")
    ap.add_argument("--keep", type=Path, help="write the sim run's log here and keep it")
    args = ap.parse_args(argv)
    ticks = int(args.minutes * 60_000)
    for frames in (False, True):
        with tempfile.TemporaryDirectory() as tmp:
            path = args.keep if args.keep and not frames else Path(tmp) / "bench.mcap"
            t0 = time.perf_counter()
            write_log(path, ticks, frames)
            print(("a stream's log (15 CAN frames a tick)" if frames else
                   "a sim run's log (no CAN frames)") +
                  f": {args.minutes:g} min, {ticks:,} ticks, "
                  f"{os.path.getsize(path) / 1e6:,.0f} MB, written in "
                  f"{time.perf_counter() - t0:.1f} s")
            reads = ((("velocity", "what analyze velocity reads"),) if frames else
                     (("all", "every field"), ("velocity", "what analyze velocity reads")))
            for which, label in reads:
                if not _measure(path, ticks, args.minutes, which, label):
                    return 1
            if not _analyze(path, args.minutes):
                return 1
    return 0


if __name__ == "__main__":
    from timing import record_results

    sys.exit(record_results(main))
