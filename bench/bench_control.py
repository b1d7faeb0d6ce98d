"""The closed loop's building blocks: the controller tick and the run-log writer.

    .venv/bin/python bench/bench_control.py [--quick]

1. one impedance-controller tick for the 12 cables (filter, admittance Eqs. 31–33, velocity
   loop, C610 quantization; goal ≤ 50 µs);
2. sustained run-log writing: ticks handed to the writer per second while its thread serializes
   and writes them, and the slowest hand-over (goal ≥ 5,000 ticks/s).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from timing import median_time

from cdmtool.control.controller import ImpedanceController
from cdmtool.control.settings import ControlSettings
from cdmtool.model.parameters import ArmParameters
from cdmtool.runlog.schema import TICK_CABLE_FIELDS
from cdmtool.runlog.writer import RunLogWriter


def bench_controller(ticks: int, repeat: int) -> None:
    ctl = ImpedanceController(ControlSettings(), ArmParameters())
    rng = np.random.default_rng(1)
    x, v = rng.normal(size=12), rng.normal(size=12)
    tension, desired = 20.0 + rng.normal(size=12), np.full(12, 20.0)

    def run() -> None:
        for _ in range(ticks):
            ctl.tick(x, v, x, v, tension, desired)

    per_tick = median_time(run, repeat) / ticks
    print("1. impedance controller, 12 cables")
    print(f"   per tick            {per_tick * 1e6:8.1f} us   (goal <= 50 us)")


def bench_log(ticks: int) -> None:
    values = {name: np.random.default_rng(2).normal(size=12) for name in TICK_CABLE_FIELDS}
    with tempfile.TemporaryDirectory() as tmp:
        worst = 0.0
        start = time.perf_counter()
        with RunLogWriter(Path(tmp) / "run.mcap") as log:
            for k in range(ticks):
                t = time.perf_counter()
                log.tick(k * 1e-3, values)
                worst = max(worst, time.perf_counter() - t)
            handed = time.perf_counter() - start
        total = time.perf_counter() - start
        size = (Path(tmp) / "run.mcap").stat().st_size
    print(f"2. run log, {ticks:,} ticks of 12 cables ({size / 1e6:.1f} MB)")
    print(f"   written             {ticks / total:8.0f} ticks/s (goal >= 5,000)")
    print(f"   handed over         {ticks / handed:8.0f} ticks/s, slowest hand-over "
          f"{worst * 1e3:.2f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer ticks and repeats")
    args = parser.parse_args()
    bench_controller(2_000 if args.quick else 20_000, 3 if args.quick else 7)
    bench_log(6_000 if args.quick else 60_000)


if __name__ == "__main__":
    main()
