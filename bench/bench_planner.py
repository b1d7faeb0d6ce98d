"""Planner benchmarks, ours and ruckig's measured side by side in one run.

    .venv/bin/python bench/bench_planner.py [--quick]

1. planning 100,000 single-cable moves: one vectorized batch vs ruckig's calculate per move
   (goal: ≥ 20× faster per move);
2. a 12-cable, 60 s profile at 1 kHz: the offline generator vs stepping ruckig's update and
   keeping its samples, the same output (goal: ≥ 10× faster); the bare stepping loop, which
   keeps nothing, is shown too;
3. the online generator's cost per tick for 12 cables (goal: ≤ 20 µs).

Each figure is the median of several repetitions (the machine is shared and noisy). The
figures are taken as the CLI runs, with freed memory kept in the process
(cdmtool.runtime.memory); the batch is also timed first with the default allocator, whose
page faults dominate on a virtual machine.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import ruckig

from cdmtool.planning.continuous import time_optimal_plans
from cdmtool.planning.convolution import convolution_profile, plan_convolution
from cdmtool.planning.limits import MoveLimits
from cdmtool.planning.online import OnlineProfileGenerator
from cdmtool.runtime.memory import keep_freed_memory

LIMITS = MoveLimits()  # the prototype's: 6 mm/s, 20 mm/s², 200 mm/s³


def median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def ruckig_calculate_each(displacements: np.ndarray) -> np.ndarray:
    otg = ruckig.Ruckig(1)
    inp = ruckig.InputParameter(1)
    traj = ruckig.Trajectory(1)
    inp.current_position = [0.0]
    inp.max_velocity = [LIMITS.v_max]
    inp.max_acceleration = [LIMITS.a_max]
    inp.max_jerk = [LIMITS.j_max]
    out = np.empty(displacements.size)
    for i, d in enumerate(displacements):
        inp.target_position = [d]
        otg.calculate(inp, traj)
        out[i] = traj.duration
    return out


def ruckig_step_update(displacements: np.ndarray, period: float, keep: bool) -> int:
    """Step ruckig's update until the move is finished; with ``keep``, record every sample
    (position, velocity, acceleration, jerk) as our generator does."""
    n = displacements.size
    otg = ruckig.Ruckig(n, period)
    inp = ruckig.InputParameter(n)
    out = ruckig.OutputParameter(n)
    inp.current_position = [0.0] * n
    inp.target_position = displacements.tolist()
    inp.max_velocity = [LIMITS.v_max] * n
    inp.max_acceleration = [LIMITS.a_max] * n
    inp.max_jerk = [LIMITS.j_max] * n
    inp.synchronization = ruckig.Synchronization.Phase
    rows: list = []
    while otg.update(inp, out) == ruckig.Result.Working:
        if keep:
            rows.append((out.new_position, out.new_velocity, out.new_acceleration, out.new_jerk))
        out.pass_to_input(inp)
    if keep:
        samples = np.array(rows)  # (steps, 4, n)
        return samples.shape[0]
    return len(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = parser.parse_args()
    repeat = 3 if args.quick else 7
    rng = np.random.default_rng(2022)

    # 1. batch planning
    n = 100_000
    d = 10 ** rng.uniform(-2, 2, n) * rng.choice([-1.0, 1.0], n)
    default = median_time(lambda: time_optimal_plans(d, LIMITS), 10 * repeat)
    kept = keep_freed_memory()
    ours = median_time(lambda: time_optimal_plans(d, LIMITS), 10 * repeat)
    theirs = median_time(lambda: ruckig_calculate_each(d), max(1, repeat // 2))
    agree = np.abs(time_optimal_plans(d, LIMITS).duration - ruckig_calculate_each(d)).max()
    print(f"1. plan {n:,} single-cable moves (durations agree to {agree:.1e} s)")
    print(f"   convolution batch      {ours * 1e3:9.2f} ms  {ours / n * 1e9:8.1f} ns/move"
          + ("" if kept else "  (allocator settings not available)"))
    print(f"   ruckig calculate each  {theirs * 1e3:9.2f} ms  {theirs / n * 1e9:8.1f} ns/move")
    print(f"   ratio                  {theirs / ours:9.1f}x   (goal >= 20x)")
    print(f"   default allocator      {default * 1e3:9.2f} ms  ratio {theirs / default:.1f}x")

    # 2. a 12-cable, 60 s profile at 1 kHz
    d12 = np.linspace(-357.0, 357.0, 12)
    d12[5] = 0.0
    profile = convolution_profile(d12, LIMITS, 1000.0)
    ours = median_time(lambda: convolution_profile(d12, LIMITS, 1000.0), repeat)
    kept = median_time(lambda: ruckig_step_update(d12, 1e-3, keep=True), max(1, repeat // 2))
    bare = median_time(lambda: ruckig_step_update(d12, 1e-3, keep=False), max(1, repeat // 2))
    print(f"2. 12-cable profile of {profile.duration:.1f} s at 1 kHz ({profile.n_samples:,} "
          "samples of position, velocity, acceleration, jerk)")
    print(f"   offline generator      {ours * 1e3:9.2f} ms")
    print(f"   ruckig update, kept    {kept * 1e3:9.2f} ms   ratio {kept / ours:6.1f}x (goal >= 10x)")
    print(f"   ruckig update, bare    {bare * 1e3:9.2f} ms   ratio {bare / ours:6.1f}x "
          "(stepping only, samples thrown away)")

    # 3. online generator per tick
    move = plan_convolution(d12, LIMITS, 1000.0, "none")
    gen = OnlineProfileGenerator(move.sampled)
    ticks = min(20_000, move.sampled.n_samples - 1)

    def run_ticks() -> None:
        gen.reset()
        for _ in range(ticks):
            gen.step()

    per_tick = median_time(run_ticks, repeat) / ticks
    print(f"3. online generator, 12 cables (each its own boxes), {ticks:,} ticks")
    print(f"   per tick               {per_tick * 1e6:9.2f} us   (goal <= 20 us)")


if __name__ == "__main__":
    main()
