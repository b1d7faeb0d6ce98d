"""Arm model benchmarks, measured in one run.

    .venv/bin/python bench/bench_model.py [--quick]

1. lengths + Jacobian of the 12 cables, one pose per call (goal: ≤ 50 µs per call);
2. one static equilibrium solve from the straight arm, 100 g at the end, sliders holding a
   random pose (goal: ≤ 20 ms);
3. the dynamics at a 1 kHz control rate, one ``step(currents)`` call per period as a Python
   controller would make them (goal: real-time factor ≥ 50×, i.e. ≤ 20 µs per step); the
   batched ``run`` is shown too.

Each figure is the median over repetitions of many calls (the machine is shared and noisy).
1 and 2 are timed twice, side by side: with the kernels interpreted (what single-shot commands
run) and compiled by numba (loaded, or compiled on a first run, before timing; that time is
printed).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from cdmtool import jit
from cdmtool.model import engine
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

    holding = [(holding_slider_positions(ARM, q),) for q in poses[: 20 if quick else 60]]
    iterations = [static_equilibrium(ARM, x, load_g=100.0).iterations for (x,) in holding]
    figures = {}
    for backend in ("interpreted", "compiled"):
        if backend == "compiled":
            t = time.perf_counter()
            engine.compiled()
            sim = ArmDynamics(ARM, dt=0.001)
            sim.step(np.zeros(12))
            print(f"numba kernels loaded or compiled in {time.perf_counter() - t:.2f} s")
        few = 1 if backend == "interpreted" else 10
        # the process's mode says which kernels the model's single-shot functions run
        with jit.using(backend):
            lj = per_call(lambda q: cable_lengths_and_jacobian(q, ARM),
                          [(q,) for q in poses] * few, repeat if backend == "compiled" else 3)
            solve = per_call(lambda x: static_equilibrium(ARM, x, load_g=100.0),
                             holding[: 5 if backend == "interpreted" else None],
                             max(3, repeat // 3))
        figures[backend] = lj, solve
    (lj_py, solve_py), (lj, solve) = figures["interpreted"], figures["compiled"]
    print(f"lengths + Jacobian of 12 cables: {lj * 1e6:7.1f} µs per call compiled, "
          f"{lj_py * 1e6:7.1f} µs interpreted   (goal ≤ 50 µs compiled: {50e-6 / lj:5.1f}× margin)")
    print(f"static equilibrium, 100 g load:  {solve * 1e3:7.2f} ms per solve compiled, "
          f"{solve_py * 1e3:7.1f} ms interpreted   (goal ≤ 20 ms compiled: "
          f"{20e-3 / solve:5.1f}× margin; median {statistics.median(iterations):g} Newton "
          f"iterations)")

    currents = np.zeros(12)
    step = per_call(sim.step, [(currents,)] * 2000, repeat)
    print(f"dynamics step at 1 kHz:          {step * 1e6:7.1f} µs per step  "
          f"real-time factor {sim.dt / step:5.0f}× (goal ≥ 50×; {sim.substeps} sub-step(s))")
    batch = np.zeros((10000, 12))
    run = per_call(sim.run, [(batch,)], repeat) / batch.shape[0]
    print(f"dynamics run (batched):          {run * 1e6:7.1f} µs per step  "
          f"real-time factor {sim.dt / run:5.0f}×")


if __name__ == "__main__":
    from timing import record_results

    record_results(main)
