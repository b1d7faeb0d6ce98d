"""The planner's compiled code: the time-optimal plan of each move in a few passes over the
moves (Eqs. 15–27), and the fastest jerk-limited stop from a moving state (the stream's soft
stop, :mod:`cdmtool.planning.online`).

Written once as plain Python over scalars, like the arm model's kernels: run by the
interpreter for a few moves (no start-up cost) and compiled by numba for a large batch
(:func:`cdmtool.jit.compiled_module`;
:func:`cdmtool.planning.continuous.time_optimal_plans` chooses by the batch's size). A few
passes without a branch (:func:`time_optimal_moves`), where a vectorized numpy version made
some 30: each computes every closed form of every move (a short move's cube root, Eq. 26; a
medium move's quadratic root; v_max) and keeps the move's own, which the compiler turns into
vector code; the few moves of neither form are done one by one after.

The cube root is not libm's ``cbrt`` (~30 ns a call on this machine, and not vectorized by
numpy without AVX-512): x^(-1/3) from the exponent bits to ~3 %, four Newton steps without
division (y ← y·(4 − x·y³)/3, the error squared each step), then x^(1/3) = x·y².
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

#: the kernels of this module (compiled by :func:`cdmtool.jit.compiled_module`)
KERNELS = ("ramp_boxes", "case_index", "cube_root", "mixed_peak_velocity", "time_optimal_moves",
           "stop_phases", "stop_velocity_at", "longest_stop", "stop_samples_into")
#: compiled with numpy's error model (:func:`cdmtool.jit.compiled_module`): no kernel here
#: divides by a value that can be zero, and Python's check of every divisor would keep the
#: passes of :func:`time_optimal_moves` from becoming vector code (3–4× slower)
ERROR_MODEL = "numpy"

_ABS_BITS = np.uint64(0x7FFFFFFFFFFFFFFF)
#: bits of x^(-1/3) ≈ this − bits(x)/3 (the exponent divided by 3, the mantissa to ~3 %)
_INVERSE_CUBE_ROOT_BITS = np.uint64(0x553EF0FF289DD796)
_THREE = np.uint64(3)
_SMALLEST_NORMAL = 2.2250738585072014e-308
_LARGEST = 1.7976931348623157e308


def ramp_boxes(v, a, j):
    """Time-optimal box lengths (t_a, t_j) of a ramp from rest to velocity v (Eqs. 6, 9, 25),
    for a scalar or an array v.

    If v ≥ a²/j the ramp reaches a: t_a = v/a, t_j = a/j. Otherwise the acceleration is lowered
    to √(v·j) and both boxes are √(v/j) long (no constant-acceleration phase); v/a < √(v/j)
    exactly when v < a²/j, so max and min pick the right branch.
    """
    t_tri = np.sqrt(v * (1.0 / j))
    return np.maximum(v * (1.0 / a), t_tri), np.minimum(t_tri, a / j)


def case_index(dist, ultra_long, long, short):
    """The paper's case (Section 3.2) of a move of |D| = ``dist`` as an index into
    ``continuous.CASES`` (0 ultra-long … 4 rest): the number of thresholds at or above D, the
    thresholds being 2·max(D_I, D_II), D_I + D_II, D_a and 0."""
    return (dist <= ultra_long) * 1 + (dist <= long) * 1 + (dist <= short) * 1 + (dist == 0) * 1


def cube_root(x, y):
    """x^(1/3) of a normal x > 0 from y ≈ x^(-1/3) to a few per cent: four Newton steps on
    y^(-3) = x, which square the relative error and need no division, then x·y²."""
    for _ in range(4):
        y = y * (4.0 - x * y * y * y) * (1.0 / 3.0)
    return x * y * y


def mixed_peak_velocity(dist, lo, hi, a1, j1, a2, j2):
    """v in [lo, hi] with v·(T_I(v) + T_II(v))/2 = dist, where one ramp reaches its
    acceleration and the other does not (asymmetric limits only): safeguarded Newton steps on
    the increasing left side (bisection when a step leaves the bracket)."""
    x = hi
    for _ in range(60):
        ta1, tj1 = ramp_boxes(x, a1, j1)
        ta2, tj2 = ramp_boxes(x, a2, j2)
        total = ta1 + tj1 + ta2 + tj2
        root = np.sqrt(max(x, 1e-300))
        slope = 1.0 / min(a1, root * np.sqrt(j1)) + 1.0 / min(a2, root * np.sqrt(j2))
        excess = 0.5 * x * total - dist
        if excess > 0:
            hi = x
        else:
            lo = x
        nxt = x - excess / (0.5 * (total + x * slope))
        if not (lo < nxt < hi):
            nxt = 0.5 * (lo + hi)
        if abs(nxt - x) <= 1e-15 * max(abs(x), 1e-300):
            return nxt
        x = nxt
    return x


class PassConstants(NamedTuple):
    """What :func:`time_optimal_moves` needs of the limits (mm, s;
    :func:`cdmtool.planning.continuous.pass_constants` computes them)."""

    v_max: float
    a1: float            # a_max, j_max: the acceleration side's limits
    j1: float
    a2: float            # a_max/K_a, j_max/K_j: the deceleration side's
    j2: float
    d_lo: float          # below: neither ramp reaches its acceleration
    d_hi: float          # above: both do
    d_vmax: float        # from here up: v = v_max
    c_tri: float         # v = c_tri·|D|^(2/3) where neither ramp does (Eq. 26's form)
    c1: float            # c2·v² + c1·v = |D| where both do
    c2: float
    ultra_long: float    # the cases' thresholds (continuous.case_thresholds)
    long: float
    short: float


class PlanArrays(NamedTuple):
    """The out arrays of :func:`time_optimal_moves`, one element per move (``case``: int8)."""

    velocity: np.ndarray
    rectangle: np.ndarray
    accel_I: np.ndarray
    jerk_I: np.ndarray
    accel_II: np.ndarray   # may be accel_I (and jerk_II jerk_I) for symmetric limits
    jerk_II: np.ndarray
    case: np.ndarray


def time_optimal_moves(d, k, out):
    """Time-optimal plans of the rest-to-rest moves ``d`` (Eqs. 11–27), into ``out`` (a
    :class:`PlanArrays`), with the limits' constants ``k`` (a :class:`PassConstants`).

    The peak velocity v solves v·(T_I(v) + T_II(v))/2 = |D|: v_max from ``d_vmax`` up; above
    ``d_hi`` both ramps reach their accelerations (c2·v² + c1·v = |D|); below ``d_lo`` neither
    does (v = c_tri·|D|^(2/3), Eq. 26's form); between, one ramp does (asymmetric limits,
    :func:`mixed_peak_velocity`). The boxes are each side's :func:`ramp_boxes` and the rectangle
    t0 = |D|/v + (T_I − T_II)/2, at least T_I. Returns the index of the first non-finite
    displacement, or −1.

    In passes without a branch, which the compiler turns into vector code: |D| (and a count
    of the moves no closed form covers); the cube root's first guess from |D|'s bits; every
    closed form of every move, the move's own kept; the few others (mixed, subnormal) one by
    one; then the boxes and the rectangle, in a loop of its own for symmetric limits (a store
    through ``out.accel_II``, the same array as ``out.accel_I``, would keep it scalar). The
    operations on each move are the one-pass version's, in its order: the same plans, bit for
    bit.
    """
    n = d.size
    v_max, a1, j1, a2, j2 = k.v_max, k.a1, k.j1, k.a2, k.j2
    d_lo, d_hi, d_vmax, c_tri, c1, c2 = k.d_lo, k.d_hi, k.d_vmax, k.c_tri, k.c1, k.c2
    ultra_long, long, short = k.ultra_long, k.long, k.short
    velocity, rectangle, case = out.velocity, out.rectangle, out.case
    accel_I, jerk_I, accel_II, jerk_II = out.accel_I, out.jerk_I, out.accel_II, out.jerk_II
    n_bad = 0
    n_apart = 0   # the moves of neither closed form: mixed, or |D| subnormal
    for i in range(n):
        dist = abs(d[i])
        finite = dist <= _LARGEST   # not NaN or ±inf
        n_bad += not finite
        dist = dist if finite else 0.0
        rectangle[i] = dist
        n_apart += (dist > 0.0) * (dist < _SMALLEST_NORMAL) + (dist > d_lo) * (dist <= d_hi)
    # the guess of |D|^(-1/3), in velocity's bits (cube_root's y)
    dist_bits, guess = rectangle.view(np.uint64), velocity.view(np.uint64)
    for i in range(n):
        guess[i] = _INVERSE_CUBE_ROOT_BITS - (dist_bits[i] & _ABS_BITS) // _THREE
    for i in range(n):
        dist = rectangle[i]
        root = cube_root(dist, velocity[i])
        v_trap = 2.0 * dist / (c1 + np.sqrt(c1 * c1 + 4.0 * c2 * dist))
        velocity[i] = v_max if dist >= d_vmax else (
            v_trap if dist > d_hi else c_tri * root * root)
    if n_apart:
        for i in range(n):
            dist = rectangle[i]
            if dist >= d_vmax or dist > d_hi or dist == 0.0:
                continue
            if dist < _SMALLEST_NORMAL:   # no cube root's guess from the bits
                velocity[i] = c_tri * dist ** (2.0 / 3.0)
            elif dist > d_lo:  # mixed: the closed forms bracket v
                v_trap = 2.0 * dist / (c1 + np.sqrt(c1 * c1 + 4.0 * c2 * dist))
                velocity[i] = mixed_peak_velocity(dist, v_trap, velocity[i], a1, j1, a2, j2)
    if a1 == a2 and j1 == j2:
        for i in range(n):
            dist = rectangle[i]
            v = min(velocity[i], v_max)
            ta1, tj1 = ramp_boxes(v, a1, j1)
            rect = dist / max(v, 1e-300)  # D = 0 plans v = 0 and no rectangle
            # only rounding can push the rectangle below t_aI + t_jI
            rectangle[i] = max(rect - ta1, tj1) + ta1
            velocity[i] = v
            accel_I[i] = ta1
            jerk_I[i] = tj1
            case[i] = case_index(dist, ultra_long, long, short)
    else:
        for i in range(n):
            dist = rectangle[i]
            v = min(velocity[i], v_max)
            ta1, tj1 = ramp_boxes(v, a1, j1)
            ta2, tj2 = ramp_boxes(v, a2, j2)
            rect = dist / max(v, 1e-300) - 0.5 * ((ta2 + tj2) - (ta1 + tj1))
            rectangle[i] = max(rect - ta1, tj1) + ta1
            velocity[i] = v
            accel_I[i] = ta1
            jerk_I[i] = tj1
            accel_II[i] = ta2
            jerk_II[i] = tj2
            case[i] = case_index(dist, ultra_long, long, short)
    if n_bad:
        for i in range(n):
            if not abs(d[i]) <= _LARGEST:
                return i
    return -1


def stop_phases(v0, a0, a_stop, j_stop):
    """One cable's fastest jerk-limited stop from velocity v0 and acceleration a0 to rest:
    (direction, v0 and a0 in that direction, the peak deceleration p, the ends of its three
    phases, the velocity at the first's end).

    With the jerk at ±j and the acceleration brought to a peak p against the motion: a ramp
    from a0 to −p, a hold at −p, a ramp back to 0 (a third-order profile, as Eqs. 3–9 but from a
    moving state). Without a hold, v0 + (a0² − p²)/(2j) − p²/(2j) = 0 gives p = √(j·v0 + a0²/2);
    p is capped at a_stop, or at |a0| if the cable already decelerates harder. The direction is
    that of the velocity left once the acceleration is ramped to zero, v0 + a0·|a0|/(2j): a cable
    decelerating too hard to stop in time reverses, and comes back to rest.
    """
    flip = -1.0 if v0 + a0 * abs(a0) / (2.0 * j_stop) < 0.0 else 1.0
    v, a = v0 * flip, a0 * flip
    peak = min(math.sqrt(max(j_stop * v + 0.5 * a * a, 0.0)), max(a_stop, -a))
    t1 = (a + peak) / j_stop
    v1 = v + (a * a - peak * peak) / (2.0 * j_stop)
    t3 = peak / j_stop
    t2 = max(v1 - 0.5 * peak * t3, 0.0) / peak if peak > 0.0 else 0.0
    return flip, v, a, peak, t1, t1 + t2, t1 + t2 + t3, v1


def stop_velocity_at(t, flip, v, a, peak, t1, t2, end, v1, j_stop):
    """The velocity of a stop (:func:`stop_phases`' values) at time t after it starts."""
    if t >= end:
        return 0.0
    if t < t1:
        return flip * (v + a * t - 0.5 * j_stop * t * t)
    if t < t2:
        return flip * (v1 - peak * (t - t1))
    left = end - t
    return flip * (0.5 * j_stop * left * left)


def longest_stop(v0, a0, a_stop, j_stop):
    """The time of the longest of the stops from each (v0[i], a0[i]) (:func:`stop_phases`)."""
    longest = 0.0
    for i in range(v0.size):
        longest = max(longest, stop_phases(v0[i], a0[i], a_stop, j_stop)[6])
    return longest


def stop_samples_into(position, v0, a0, a_stop, j_stop, period, out):
    """Each cable's stop from (position, v0, a0) sampled every ``period`` into ``out`` (4,
    ticks, cables): position, velocity, acceleration, jerk at 1…ticks periods after it starts.
    The velocity is the stop's own at each tick, so that its differences (the acceleration,
    the jerk) respect a_stop and j_stop; the position is its running sum."""
    ticks = out.shape[1]
    for c in range(v0.size):
        flip, v, a, peak, t1, t2, end, v1 = stop_phases(v0[c], a0[c], a_stop, j_stop)
        x, v_last, a_last = position[c], v0[c], a0[c]
        for k in range(ticks):
            vk = stop_velocity_at((k + 1) * period, flip, v, a, peak, t1, t2, end, v1, j_stop)
            ak = (vk - v_last) / period
            x += vk * period
            out[0, k, c] = x
            out[1, k, c] = vk
            out[2, k, c] = ak
            out[3, k, c] = (ak - a_last) / period
            v_last, a_last = vk, ak
