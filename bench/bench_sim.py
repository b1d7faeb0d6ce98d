"""Closed-loop simulation speed: ``simulate_run`` of a long 12-cable profile, real-time factor.

    .venv/bin/python bench/bench_sim.py [--quick] [--repeat N]

One 12-cable move lasting ~60 s at 1 kHz (--quick: ~10 s), simulated with the impedance
controller against the simulated arm (dynamics step, the hardware's readings, the tick), without
and with a run log (written by a thread of the same process while the compiled ticks run
without the interpreter lock), the ticks running a second at a time in compiled code, each the
median of ``--repeat`` runs; beside it, for scale, the same loop one tick at a time through the
per-tick objects (ClosedLoop.tick and SimulatedArm, what `stream` calls each 1 ms; its first
10 s). Prints the time per tick and the real-time factor, simulated seconds per wall second
(goals: ≥ 50×, and ≥ 100× with the log of a profile file), side by side; and, for scale, the
dynamics step and the controller tick alone.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from timing import median_time

from cdmtool.config import Config
from cdmtool.control.controller import ImpedanceController
from cdmtool.model.dynamics import ArmDynamics
from cdmtool.planning.convolution import convolution_profile
from cdmtool.planning.limits import MoveLimits
from cdmtool.runtime.loop import ClosedLoop
from cdmtool.runtime.plant import SimulatedArm
from cdmtool.runtime.simulate import simulate_run


def long_profile(seconds: float):
    """12 cables of one module pattern at a slow speed, so that the move lasts ``seconds``."""
    d = np.array([2.0, -1.0, -1.0] * 4)
    v = 2.0 / seconds  # D/v seconds, plus the ramps
    limits = MoveLimits(v_max=v, a_max=20.0, j_max=200.0)
    return convolution_profile(d, limits, 1000.0, "phase", None)


def per_tick(profile, config, ticks: int) -> float:
    """Wall time of ``ticks`` ticks of the loop through the per-tick objects (s)."""
    arm = config.arm
    loop = ClosedLoop(ImpedanceController(config.control, arm), arm, ticks)
    plant = SimulatedArm(arm, config.sim)
    r = plant.measure()
    loop.start(r.rotor_angle, r.rotor_rpm, 0.0, np.zeros(12))
    x, v, a = (np.zeros((ticks, 12)) for _ in range(3))
    m = min(ticks, profile.n_samples)
    x[:m, :profile.n_cables] = profile.position[:m]
    v[:m, :profile.n_cables] = profile.velocity[:m]
    a[:m, :profile.n_cables] = profile.acceleration[:m]
    f = np.full(12, 20.0)
    start = time.perf_counter()
    for k in range(ticks):
        if k:
            r = plant.measure()
        plant.step(loop.tick(k * 1e-3, r.rotor_angle, r.rotor_rpm, r.tension, x[k], v[k], f,
                             a[k]))
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeat", type=int, default=5, help="runs of each, their median")
    args = parser.parse_args()
    seconds = 10.0 if args.quick else 60.0
    config = Config()
    profile = long_profile(seconds)
    simulate_run(long_profile(1.0), config)  # numba and the caches, once
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        # `sim run PROFILE.csv`: the profile is a file, attached as it is; `sim run --to-joints`
        # plans it in memory, and its CSV attachment is made for the log
        from cdmtool.io.profiles import profile_table, write_csv

        csv = Path(tmp) / "profile.csv"
        write_csv(profile_table(profile), str(csv))
        for label, log, path in (("without a log", None, None),
                                 ("log, a file", "a", csv),
                                 ("log, in memory", "b", None)):
            walls = []
            for i in range(args.repeat):
                start = time.perf_counter()
                run = simulate_run(profile, config, log_path=log and Path(tmp) / f"{log}{i}.mcap",
                                   profile_path=path)
                walls.append(time.perf_counter() - start)
            rows.append((label, len(run.time), statistics.median(walls)))
    n = 10_000
    rows.append(("per-tick objects", n, per_tick(profile, config, n)))
    print(f"simulate_run, 12 cables, {profile.n_samples / 1000:.1f} s profile + 2 × 0.5 s at rest"
          f" (in-process wall time, median of {args.repeat} runs)")
    print(f"   {'':16s} {'ticks':>7s} {'wall':>8s} {'per tick':>10s} {'real time':>10s}")
    for label, n, wall in rows:
        # `sim run PROFILE.csv -o LOG`, the lab's run: issue 18's goal; `sim run` otherwise:
        # >= 50x; the per-tick objects (what `stream` calls once a tick) are there for scale
        goal = {"log, a file": "   (goal >= 100x)", "per-tick objects": "   (no goal: for scale)"
                }.get(label, "   (goal >= 50x)")
        print(f"   {label:16s} {n:7d} {wall:7.2f}s {wall / n * 1e6:8.1f}us {n * 1e-3 / wall:9.1f}x"
              + goal)
    dyn = ArmDynamics(config.arm)
    zeros = np.zeros(12)
    step = median_time(lambda: [dyn.step(zeros) for _ in range(1000)], 5) / 1000
    ctl = ImpedanceController(config.control, config.arm)
    x = np.zeros(12)
    tick = median_time(lambda: [ctl.tick(x, x, x, x, x, x) for _ in range(1000)], 5) / 1000
    print(f"   for scale: dynamics step {step * 1e6:.1f} us, controller tick {tick * 1e6:.1f} us")


if __name__ == "__main__":
    from timing import record_results

    record_results(main)
