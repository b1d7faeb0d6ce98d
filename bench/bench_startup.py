"""Whole-process start-up: how long a user waits for single-shot commands, medians of many runs.

    .venv/bin/python bench/bench_startup.py [--runs N]

Each command is started as its own process (the installed ``cdmtool`` next to this Python),
from process start to exit, output discarded; one warm-up run first (it fills the OS file
cache). The goals are the issue's: ``sim fk --json`` ≤ 0.5 s, ``sim statics --json`` ≤ 0.8 s,
``plan move -d 10 --json`` ≤ 0.3 s. The last line times what the 1 kHz dynamics pay once per
process: importing numba and loading the compiled kernels from the on-disk cache.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

BIN = Path(sys.executable).parent
CDMTOOL = str(BIN / "cdmtool") if (BIN / "cdmtool").exists() else None

COMMANDS = [
    ("sim fk --joints 0 … 0 --json", ["sim", "fk", "--joints", *["0"] * 8, "--json"], 0.5),
    ("sim statics --json", ["sim", "statics", "--json"], 0.8),
    ("sim ik --target 380 0 60 --json", ["sim", "ik", "--target", "380", "0", "60", "--json"],
     None),
    ("plan move -d 10 --json", ["plan", "move", "-d", "10", "--json"], 0.3),
    ("plan move --to-joints 0 12 0 0 0 10 8 0 --json",
     ["plan", "move", "--to-joints", "0", "12", "0", "0", "0", "10", "8", "0", "--json"], None),
]

DYNAMICS = [sys.executable, "-c",
            "from cdmtool.model.dynamics import ArmDynamics\n"
            "from cdmtool.model.parameters import ArmParameters\n"
            "ArmDynamics(ArmParameters()).step([0.0] * 12)"]


def wall_times(argv: list[str], runs: int) -> list[float]:
    """Wall-clock seconds of ``runs`` runs of argv (after one warm-up run)."""
    times = []
    for i in range(runs + 1):
        t = time.perf_counter()
        done = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              env=dict(os.environ, PYTHONDONTWRITEBYTECODE="0"))
        elapsed = time.perf_counter() - t
        if done.returncode != 0:
            raise SystemExit(f"{' '.join(argv)} failed: {done.stderr.decode().strip()}")
        if i:
            times.append(elapsed)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=15, help="runs per command (default 15)")
    runs = parser.parse_args().runs
    prefix = [CDMTOOL] if CDMTOOL else [sys.executable, "-m", "cdmtool"]
    print(f"{'command':50s} {'median':>8s} {'min':>7s} {'max':>7s}   goal")
    for label, args, goal in COMMANDS:
        t = wall_times(prefix + args, runs)
        verdict = "" if goal is None else f"≤ {goal:.1f} s  " + (
            "met" if statistics.median(t) <= goal else "NOT met")
        print(f"cdmtool {label:42s} {statistics.median(t):7.3f}s {min(t):6.3f}s {max(t):6.3f}s"
              f"   {verdict}")
    t = wall_times(DYNAMICS, runs)
    print(f"{'ArmDynamics(...).step (numba + cached kernels)':50s} {statistics.median(t):7.3f}s "
          f"{min(t):6.3f}s {max(t):6.3f}s")


if __name__ == "__main__":
    main()
