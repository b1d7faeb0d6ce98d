"""Planner benchmarks, ours and ruckig's measured side by side in one run.

    .venv/bin/python bench/bench_planner.py [--quick] [--only N]

1. planning 100,000 single-cable moves, the input checks included: one batch (one compiled pass
   over the moves) vs ruckig's calculate per move (goal: ≥ 100× faster per move); the
   process's one-time load of the compiled pass is shown apart;
2. a 12-cable, 60 s profile at 1 kHz: the offline generator vs stepping ruckig's update and
   keeping its samples, the same output (goal: ≥ 10× faster); the bare stepping loop, which
   keeps nothing, is shown too;
3. the soft stop's cost, computed from a sample of a 12-cable move in the one tick the stop
   signal is seen (within the tick's 1 ms with the loop's own work);
4. the baselines on a 12-cable, 167 s profile (167 k samples): ruckig sampled from its phases
   all at once vs its at_time per sample and its own update stepping, and the Jacobian
   method in closed form vs its sample-by-sample recursion, beside the convolution planner.

Each figure is the median of several repetitions (the machine is shared and noisy). The
figures are taken as the CLI runs, with freed memory kept in the process
(cdmtool.runtime.memory); the batch is also timed first with the default allocator, whose
page faults dominate on a virtual machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import ruckig
from timing import median_time

from cdmtool import jit
from cdmtool.planning.baselines import (
    JacobianSettings,
    jacobian_profile,
    ruckig_profile,
    ruckig_trajectory,
)
from cdmtool.planning.continuous import time_optimal_plans
from cdmtool.planning.convolution import convolution_profile, plan_convolution
from cdmtool.planning.discrete import offline_samples
from cdmtool.planning.limits import MoveLimits
from cdmtool.planning.online import load_stop_kernels, stop_limits, stop_samples
from cdmtool.runtime.memory import keep_freed_memory

LIMITS = MoveLimits()  # the prototype's: 6 mm/s, 20 mm/s², 200 mm/s³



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


def ruckig_at_time_each(displacements: np.ndarray, period: float) -> np.ndarray:
    """Before: ruckig's position, velocity and acceleration by ``at_time``, one call per
    sample, as ruckig_profile did."""
    trajectory = ruckig_trajectory(displacements, LIMITS, "phase", period)
    n = int(np.ceil(trajectory.duration / period - 1e-9)) + 4
    position = np.tile(displacements, (n, 1))
    velocity = np.zeros((n, displacements.size))
    acceleration = np.zeros((n, displacements.size))
    for i in range(n):
        if i * period >= trajectory.duration:
            break
        position[i], velocity[i], acceleration[i] = trajectory.at_time(i * period)
    return position


def jacobian_recursion(displacements: np.ndarray, period: float) -> np.ndarray:
    """Before: the Jacobian method one sample at a time, x += clip(g·(D − x), ±v)·t_s."""
    settings = JacobianSettings()
    x = np.zeros(displacements.size)
    velocity = [x]
    while True:
        error = displacements - x
        active = np.abs(error) >= settings.tolerance
        if not active.any():
            return np.array(velocity)
        v = np.where(active, np.clip(settings.gain * error, -LIMITS.v_max, LIMITS.v_max), 0.0)
        x = x + v * period
        velocity.append(v)


def bench_batch(repeat: int) -> None:
    """1. batch planning"""
    rng = np.random.default_rng(2022)
    n = 100_000
    d = 10 ** rng.uniform(-2, 2, n) * rng.choice([-1.0, 1.0], n)
    start = time.perf_counter()
    time_optimal_plans(d[:1], LIMITS, compiled=True)
    load = time.perf_counter() - start
    default = median_time(lambda: time_optimal_plans(d, LIMITS), 10 * repeat)
    kept = keep_freed_memory()
    ours = median_time(lambda: time_optimal_plans(d, LIMITS), 10 * repeat)
    theirs = median_time(lambda: ruckig_calculate_each(d), max(1, repeat // 2))
    agree = np.abs(time_optimal_plans(d, LIMITS).duration - ruckig_calculate_each(d)).max()
    print(f"1. plan {n:,} single-cable moves (durations agree to {agree:.1e} s)")
    print(f"   convolution batch      {ours * 1e3:9.2f} ms  {ours / n * 1e9:8.1f} ns/move"
          + ("" if kept else "  (allocator settings not available)"))
    print(f"   ruckig calculate each  {theirs * 1e3:9.2f} ms  {theirs / n * 1e9:8.1f} ns/move")
    print(f"   ratio                  {theirs / ours:9.1f}x   (goal >= 100x)")
    print(f"   default allocator      {default * 1e3:9.2f} ms  ratio {theirs / default:.1f}x")
    print(f"   loading the compiled pass, once a process  {load * 1e3:.0f} ms")


def twelve_cables(reach: float) -> np.ndarray:
    d = np.linspace(-reach, reach, 12)
    d[5] = 0.0
    return d


def bench_profile(repeat: int) -> None:
    """2. a 12-cable, 60 s profile at 1 kHz"""
    d12 = twelve_cables(357.0)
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


def bench_soft_stop(repeat: int) -> None:
    """3. the soft stop, computed in the tick a stop signal is seen"""
    d12 = twelve_cables(357.0)
    move = plan_convolution(d12, LIMITS, 1000.0, "none")
    p, v, a, _ = offline_samples(move.sampled)
    a_stop, j_stop = stop_limits(LIMITS)
    print("3. the soft stop from a sample of a 12-cable move (each its own boxes), computed "
          "once in the tick the signal is seen, compiled as in the stream")
    with jit.using("compiled"):
        load_stop_kernels()
        for label, k in (("accelerating", 100), ("at constant velocity", len(v) // 2),
                         ("decelerating", len(v) - 150)):
            took = median_time(lambda: stop_samples(p[k], v[k], a[k], a_stop, j_stop, 1e-3),
                               100 * repeat)
            ticks = stop_samples(p[k], v[k], a[k], a_stop, j_stop, 1e-3).shape[1]
            print(f"   {label:22} {took * 1e6:7.1f} us   ({ticks} ticks of stop; the tick's "
                  "budget 1000 us)")


def bench_baselines(repeat: int) -> None:
    """4. the baselines on 12 cables × 167 k samples"""
    d_long = twelve_cables(1000.0)
    few = max(1, repeat // 2)
    ours = median_time(lambda: convolution_profile(d_long, LIMITS, 1000.0), repeat)
    ruckig_after = median_time(lambda: ruckig_profile(d_long, LIMITS, 1000.0), repeat)
    ruckig_before = median_time(lambda: ruckig_at_time_each(d_long, 1e-3), few)
    ruckig_update = median_time(lambda: ruckig_step_update(d_long, 1e-3, keep=True), few)
    jacobian_after = median_time(lambda: jacobian_profile(d_long, LIMITS, 1000.0), repeat)
    jacobian_before = median_time(lambda: jacobian_recursion(d_long, 1e-3), few)
    samples = {name: f(d_long, LIMITS, 1000.0).n_samples for name, f in (
        ("convolution", convolution_profile), ("ruckig", ruckig_profile),
        ("jacobian", jacobian_profile))}
    print("4. baselines, 12 cables up to 1000 mm at 1 kHz ("
          + ", ".join(f"{name} {n:,}" for name, n in samples.items()) + " samples)")
    print(f"   convolution (ours)     {ours * 1e3:9.1f} ms")
    print(f"   ruckig, from phases    {ruckig_after * 1e3:9.1f} ms   before (at_time per sample) "
          f"{ruckig_before * 1e3:7.1f} ms  {ruckig_before / ruckig_after:5.1f}x faster")
    print(f"   ruckig update, kept    {ruckig_update * 1e3:9.1f} ms   (its own stepping)")
    print(f"   jacobian, closed form  {jacobian_after * 1e3:9.1f} ms   before (recursion)        "
          f"{jacobian_before * 1e3:7.1f} ms  {jacobian_before / jacobian_after:5.1f}x faster")


SECTIONS = (bench_batch, bench_profile, bench_soft_stop, bench_baselines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--only", type=int, choices=range(1, len(SECTIONS) + 1),
                        action="append", metavar="N", help="run only section N (repeatable)")
    args = parser.parse_args()
    repeat = 3 if args.quick else 7
    if args.only and 1 not in args.only:
        keep_freed_memory()  # as the CLI runs (section 1 times it both ways)
    for number, section in enumerate(SECTIONS, 1):
        if not args.only or number in args.only:
            section(repeat)


if __name__ == "__main__":
    from timing import record_results

    record_results(main)
