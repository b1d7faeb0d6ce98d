"""Arm model benchmarks, measured in one run.

    .venv/bin/python bench/bench_model.py [--quick]

1. lengths + Jacobian of the 12 cables, one pose per call (goal: ≤ 50 µs per call);
2. one static equilibrium solve from the straight arm, 100 g at the end, sliders holding a
   random pose (goal: ≤ 20 ms);
3. the dynamics at a 1 kHz control rate, one ``step(currents)`` call per period as a Python
   controller would make them (goal: real-time factor ≥ 50×, i.e. ≤ 20 µs per step); the
   batched ``run`` is shown too.

Each figure is the median over repetitions of many calls (the machine is shared and noisy).
The compiled kernels are loaded (or compiled, on a first run) before timing; that time is
printed first.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from cdmtool.model.cables import cable_lengths_and_jacobian
from cdmtool.model.dynamics import ArmDynamics
from cdmtool.model.parameters import ArmParameters
from cdmtool.model.poses import holding_slider_positions
from cdmtool.model.statics import static_equilibrium

ARM = ArmParameters()


def per_call(fn, args: list, repeat: int) -> float:
    """Median over ``repeat`` passes of the time per call of fn(*a) for a in args (s)."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        for a in args:
            fn(*a)
        times.append((time.perf_counter() - t) / len(args))
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    quick = parser.parse_args().quick
    repeat = 5 if quick else 15
    rng = np.random.default_rng(0)
    poses = [rng.uniform(-0.5, 0.5, 8) * ARM.joint_limits for _ in range(200)]

    t = time.perf_counter()
    cable_lengths_and_jacobian(poses[0], ARM)
    static_equilibrium(ARM, holding_slider_positions(ARM, poses[0]), load_g=100.0)
    sim = ArmDynamics(ARM, dt=0.001)
    sim.step(np.zeros(12))
    print(f"kernels loaded or compiled in {time.perf_counter() - t:.2f} s")

    lj = per_call(lambda q: cable_lengths_and_jacobian(q, ARM), [(q,) for q in poses] * 10,
                  repeat)
    print(f"lengths + Jacobian of 12 cables: {lj * 1e6:7.1f} µs per call   "
          f"(goal ≤ 50 µs: {50e-6 / lj:5.1f}× margin)")

    holding = [(holding_slider_positions(ARM, q),) for q in poses[: 20 if quick else 60]]
    iterations = [static_equilibrium(ARM, x, load_g=100.0).iterations for (x,) in holding]
    solve = per_call(lambda x: static_equilibrium(ARM, x, load_g=100.0), holding,
                     max(3, repeat // 3))
    print(f"static equilibrium, 100 g load:  {solve * 1e3:7.2f} ms per solve  "
          f"(goal ≤ 20 ms: {20e-3 / solve:5.1f}× margin; median {statistics.median(iterations):g} "
          f"Newton iterations)")

    currents = np.zeros(12)
    step = per_call(sim.step, [(currents,)] * 2000, repeat)
    print(f"dynamics step at 1 kHz:          {step * 1e6:7.1f} µs per step  "
          f"real-time factor {sim.dt / step:5.0f}× (goal ≥ 50×; {sim.substeps} sub-step(s))")
    batch = np.zeros((10000, 12))
    run = per_call(sim.run, [(batch,)], repeat) / batch.shape[0]
    print(f"dynamics run (batched):          {run * 1e6:7.1f} µs per step  "
          f"real-time factor {sim.dt / run:5.0f}×")


if __name__ == "__main__":
    main()
