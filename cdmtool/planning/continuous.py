"""Continuous-time convolutional dynamic-jerk planning (Section 3, Eqs. 3–27).

A rest-to-rest move of displacement D is a rectangular velocity pulse convolved with two
unit-area boxes (Eqs. 3–9). With asymmetric limits (Eqs. 11–14) the rising edge is smoothed by
the acceleration-side boxes (t_aI, t_jI) and the falling edge by the deceleration-side boxes
(t_aII, t_jII): the velocity is ``v·(F_I(t) − F_II(t − t0))``, where F is the cumulative of the
two-box kernel. This is exactly the paper's joining of y_I and y_II at their midpoints (Eq. 18).

The limits hold only when the rectangle is at least as long as the acceleration side's boxes
together (``t0 ≥ t_aI + t_jI``, otherwise two jerk pulses overlap and the jerk doubles), so the
shorter cases lower the velocity and then the acceleration until that holds. The result is
time-optimal: for K_a = K_j = 1 (and for K_j = 1 with the deceleration limit given to ruckig) the
duration equals ruckig's.

Everything here works on many moves at once: arrays of shape (n,) in, arrays of shape (n,) out.
The time-optimal plans are made in one pass over the moves (:mod:`cdmtool.planning.kernels`),
compiled for a large batch; the other plans by numpy over the whole batch.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cdmtool import jit
from cdmtool.errors import InputError
from cdmtool.planning import kernels
from cdmtool.planning.kernels import case_index, ramp_boxes
from cdmtool.planning.limits import (
    MoveLimits,
    as_displacements,
    check_displacements,
    displacement_array,
)

#: The paper's four displacement cases (Section 3.2), plus "rest" for D = 0.
CASES = ("ultra-long", "long", "medium", "short", "rest")


ULTRA_LONG, LONG, MEDIUM, SHORT, REST = range(5)


@dataclasses.dataclass(frozen=True)
class Boxes:
    """Box lengths of a move in seconds, per move (arrays of shape (n,)); see BoxCounts for
    the same in samples.

    ``accel_*`` is the first convolution (t_a, Eq. 6), ``jerk_*`` the second (t_j, Eq. 9);
    ``I`` smooths the start (acceleration side), ``II`` the end (deceleration side).
    ``extra`` is an optional third box applied to the whole profile (0 = none), used to cancel
    a vibration frequency.
    """

    accel_I: np.ndarray
    jerk_I: np.ndarray
    accel_II: np.ndarray
    jerk_II: np.ndarray
    extra: np.ndarray

    @property
    def rise(self) -> np.ndarray:
        """Length of the acceleration phase, T_I = t_aI + t_jI."""
        return self.accel_I + self.jerk_I

    @property
    def fall(self) -> np.ndarray:
        """Length of the deceleration phase, T_II = t_aII + t_jII."""
        return self.accel_II + self.jerk_II

    def select(self, index: np.ndarray) -> Boxes:
        return type(self)(*(getattr(self, f.name)[index] for f in dataclasses.fields(self)))

    def replace(self, **kw: np.ndarray) -> Boxes:
        return dataclasses.replace(self, **kw)


@dataclasses.dataclass(frozen=True)
class ContinuousPlan:
    """A continuous-time plan per move (arrays of shape (n,)).

    The velocity is ``sign(D)·v·(F_I(t) − F_II(t − t0))`` smoothed by ``boxes.extra``;
    the move lasts ``t0 + T_II + extra``.
    """

    displacement: np.ndarray
    velocity: np.ndarray
    rectangle: np.ndarray
    boxes: Boxes
    case: np.ndarray

    @property
    def duration(self) -> np.ndarray:
        moving = self.displacement != 0
        return np.where(moving, self.rectangle + self.boxes.fall + self.boxes.extra, 0.0)

    @property
    def cruise(self) -> np.ndarray:
        """Time at constant velocity."""
        return np.maximum(self.rectangle - self.boxes.rise, 0.0)

    @property
    def case_names(self) -> tuple[str, ...]:
        return tuple(CASES[c] for c in self.case)

    def _over(self, time: np.ndarray) -> np.ndarray:
        """v / time, 0 for a resting cable (whose boxes may be empty)."""
        return np.divide(self.velocity, time, out=np.zeros(self.velocity.shape),
                         where=self.velocity != 0)

    def peak_acceleration(self) -> tuple[np.ndarray, np.ndarray]:
        """Peak |acceleration| of the acceleration and deceleration sides, v/max(t_a, t_j)."""
        b = self.boxes
        return (self._over(np.maximum(b.accel_I, b.jerk_I)),
                self._over(np.maximum(b.accel_II, b.jerk_II)))

    def peak_jerk(self) -> tuple[np.ndarray, np.ndarray]:
        """Peak |jerk| of the acceleration and deceleration sides, v/(t_a·t_j)."""
        b = self.boxes
        return self._over(b.accel_I * b.jerk_I), self._over(b.accel_II * b.jerk_II)


def _ramp_time(v: np.ndarray, a: float, j: float) -> tuple[np.ndarray, np.ndarray]:
    """Ramp length T(v) = t_a + t_j and its derivative dT/dv = 1/min(a, √(v·j)).

    The slope is 1/a while the ramp reaches a and 1/√(v·j) below, continuous at v = a²/j.
    """
    t_a, t_j = ramp_boxes(v, a, j)
    slope = 1.0 / np.minimum(a, np.sqrt(np.maximum(v, 1e-300) * j))
    return t_a + t_j, slope


def _ramps(v: np.ndarray, limits: MoveLimits) -> tuple[np.ndarray, np.ndarray]:
    """T_I(v) + T_II(v) and its derivative."""
    t1, s1 = _ramp_time(v, limits.a_max, limits.j_max)
    t2, s2 = _ramp_time(v, limits.a_dec, limits.j_dec)
    return t1 + t2, s1 + s2


def ramp_displacement(v: np.ndarray, limits: MoveLimits) -> np.ndarray:
    """Displacement of accelerating to v and decelerating back with no cruise, v·(T_I+T_II)/2.

    At v = v_max this is D_I + D_II (Eqs. 15–16); at v = a_max²/j_max it is D_a (Eq. 21).
    """
    return 0.5 * v * _ramps(v, limits)[0]


def _newton(fun, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, iterations: int = 60) -> np.ndarray:
    """Vectorized safeguarded Newton iteration for a monotone ``fun(x) -> (f, f')`` in [lo, hi].

    Falls back to bisection when a step leaves the bracket; stops when every step is below
    1e-15 relative.
    """
    x, lo, hi = (np.array(z, dtype=float) for z in (x, lo, hi))
    for _ in range(iterations):
        f, df = fun(x)
        increasing = df > 0
        too_high = np.where(increasing, f > 0, f < 0)
        hi = np.where(too_high, x, hi)
        lo = np.where(too_high, lo, x)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(df != 0, f / df, 0.0)
        nxt = x - step
        outside = ~((nxt > lo) & (nxt < hi)) | ~np.isfinite(nxt)
        nxt = np.where(outside, 0.5 * (lo + hi), nxt)
        done = np.abs(nxt - x) <= 1e-15 * np.maximum(np.abs(x), 1e-300)
        x = nxt
        if done.all():
            break
    return x


def classify(displacement: np.ndarray, limits: MoveLimits) -> np.ndarray:
    """The paper's case of each move (Section 3.2) as indices into :data:`CASES`.

    ultra-long: D > 2·max(D_I, D_II); long: D_I + D_II < D ≤ 2·max(D_I, D_II);
    medium: D_a < D ≤ D_I + D_II; short: 0 < D ≤ D_a, where D_I and D_II are the ramp
    displacements to and from v_max and D_a the displacement at which the acceleration side's
    constant-acceleration phase vanishes (v_a = a_max²/j_max, Eqs. 21–22).
    """
    return case_index(np.abs(displacement), *case_thresholds(limits)).astype(np.int8)


def case_thresholds(limits: MoveLimits) -> tuple[float, float, float]:
    """The displacements that part the cases (:func:`classify`): 2·max(D_I, D_II),
    D_I + D_II and D_a."""
    v_m = limits.v_max
    d_I = 0.5 * v_m * float(_ramp_time(np.array(v_m), limits.a_max, limits.j_max)[0])
    d_II = 0.5 * v_m * float(_ramp_time(np.array(v_m), limits.a_dec, limits.j_dec)[0])
    v_a = min(limits.a_max ** 2 / limits.j_max, v_m)
    return 2.0 * max(d_I, d_II), d_I + d_II, float(ramp_displacement(np.array(v_a), limits))


def case_names(displacement: np.ndarray, limits: MoveLimits) -> tuple[str, ...]:
    """The paper's case of each move by name (see :func:`classify`)."""
    return tuple(CASES[c] for c in classify(displacement, limits))


def _boxes_for_velocity(v: np.ndarray, limits: MoveLimits) -> Boxes:
    ta1, tj1 = ramp_boxes(v, limits.a_max, limits.j_max)
    if limits.symmetric:
        return Boxes(ta1, tj1, ta1, tj1, np.zeros(v.shape))
    ta2, tj2 = ramp_boxes(v, limits.a_dec, limits.j_dec)
    return Boxes(ta1, tj1, ta2, tj2, np.zeros(v.shape))


def _plan(d: np.ndarray, v: np.ndarray, boxes: Boxes, limits: MoveLimits,
          dist: np.ndarray | None = None) -> ContinuousPlan:
    # D = v·(t0 + (T_II − T_I)/2): the kernel means are half the ramp lengths
    dist = np.abs(d) if dist is None else dist
    rect = np.maximum(v, 1e-300)  # D = 0 plans v = 0 and no rectangle
    np.divide(dist, rect, out=rect)
    if not (boxes.accel_II is boxes.accel_I and boxes.jerk_II is boxes.jerk_I):
        rect -= 0.5 * (boxes.fall - boxes.rise)
    # rect = max(rect, t_aI + t_jI), in place: only rounding can push it below
    rect -= boxes.accel_I
    np.maximum(rect, boxes.jerk_I, out=rect)
    rect += boxes.accel_I
    return ContinuousPlan(d, v, rect, boxes, classify(dist, limits))


#: a batch of at least this many moves is planned by the compiled kernel: loading numba and
#: its cached kernel (~0.5 s) costs about what the interpreter takes for this many moves
#: (~20 µs each: the passes compute every closed form of every move)
COMPILED_FROM_MOVES = 25_000


def pass_constants(limits: MoveLimits) -> kernels.PassConstants:
    """The constants of the limits that the planner's pass takes
    (:func:`cdmtool.planning.kernels.time_optimal_moves`)."""
    a1, j1, a2, j2 = limits.a_max, limits.j_max, limits.a_dec, limits.j_dec
    v_lo, v_hi = sorted((a1 * a1 / j1, a2 * a2 / j2))
    # the closed forms: both ramps triangular, v^(3/2)·(1/√j1 + 1/√j2) = D (Eq. 26's form),
    # and both reaching their acceleration, c2·v² + c1·v = D
    c_tri = float((1.0 / np.sqrt(j1) + 1.0 / np.sqrt(j2)) ** (-2.0 / 3.0))
    c2 = 0.5 * (1.0 / a1 + 1.0 / a2)
    c1 = 0.5 * (a1 / j1 + a2 / j2)
    d_lo, d_hi, d_vmax = (float(ramp_displacement(np.array(v), limits))
                          for v in (v_lo, v_hi, limits.v_max))
    return kernels.PassConstants(float(limits.v_max), float(a1), float(j1), float(a2),
                                 float(j2), d_lo, d_hi, d_vmax, c_tri, float(c1), float(c2),
                                 *case_thresholds(limits))


def time_optimal_plans(displacement: object, limits: MoveLimits,
                       compiled: bool | None = None) -> ContinuousPlan:
    """Time-optimal convolution plans of rest-to-rest moves (Eqs. 11–27), one pass over the
    moves (:func:`cdmtool.planning.kernels.time_optimal_moves`).

    ``compiled``: run the pass compiled by numba, or interpreted; by default compiled for
    batches of :data:`COMPILED_FROM_MOVES` moves or more. Both give the same plans.
    """
    # contiguous and writeable: the one signature compiled into numba's cache
    d = np.require(displacement_array(displacement), requirements=("C", "W"))
    n = d.size
    if compiled is None:
        compiled = n >= COMPILED_FROM_MOVES
    # every closed form of every move is computed (the passes have no branch): a huge move's
    # overflow in a form it does not use is no warning (jit.interpreted_module)
    kernel = (jit.compiled_module(kernels) if compiled
              else jit.interpreted_module(kernels)).time_optimal_moves
    v, rect, ta1, tj1 = (np.empty(n) for _ in range(4))
    ta2, tj2 = (ta1, tj1) if limits.symmetric else (np.empty(n), np.empty(n))
    case = np.empty(n, np.int8)
    bad = kernel(d, pass_constants(limits), kernels.PlanArrays(v, rect, ta1, tj1, ta2, tj2, case))
    if bad >= 0:
        check_displacements(d)
    return ContinuousPlan(d, v, rect, Boxes(ta1, tj1, ta2, tj2, np.zeros(n)), case)


def plans_lasting(displacement: object, duration: float, limits: MoveLimits,
                      fastest: ContinuousPlan | None = None) -> ContinuousPlan:
    """Plans that last exactly ``duration`` (≥ each move's optimum), each with its own shape.

    Lowers each move's velocity v until D/v + (T_I(v) + T_II(v))/2 = duration; this is the
    ``time`` synchronization of many cables. ``fastest``: the moves' time-optimal plans, if
    already made.
    """
    d = as_displacements(displacement)
    fastest = time_optimal_plans(d, limits) if fastest is None else fastest
    if np.any(fastest.duration > duration * (1 + 1e-12) + 1e-15):
        raise InputError(f"a duration of {duration:g} s is shorter than the fastest move "
                         f"({fastest.duration.max():g} s)")
    dist = np.abs(d)
    moving = dist > 0

    def lateness(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        total, slope = _ramps(x, limits)
        dm = dist[moving]
        return dm / x + 0.5 * total - duration, -dm / (x * x) + 0.5 * slope

    v = fastest.velocity.copy()
    if moving.any():
        vm = v[moving]
        v[moving] = _newton(lateness, vm, np.zeros_like(vm), vm)
    v[~moving] = 0.0
    return _plan(d, v, _boxes_for_velocity(v, limits), limits)


def plans_with_boxes(displacement: object, boxes: Boxes, limits: MoveLimits) -> ContinuousPlan:
    """The fastest plan with the given box lengths: v as high as the limits allow.

    With fixed boxes the peak acceleration is v/max(t_a, t_j) and the peak jerk v/(t_a·t_j),
    so v ≤ min(v_max, a·max(t_a, t_j), j·t_a·t_j) on each side, and v ≤ 2D/(T_I + T_II) so
    that the rectangle is at least T_I long. A third box only averages, so it needs no check.
    """
    d = as_displacements(displacement)
    b = boxes
    v_cap = np.minimum.reduce([
        np.full(d.shape, limits.v_max),
        limits.a_max * np.maximum(b.accel_I, b.jerk_I),
        limits.j_max * b.accel_I * b.jerk_I,
        limits.a_dec * np.maximum(b.accel_II, b.jerk_II),
        limits.j_dec * b.accel_II * b.jerk_II,
    ])
    # a resting cable plans v = 0 (its boxes may be empty: 0/0)
    ramps = np.where(d != 0, b.rise + b.fall, 1.0)
    v = np.minimum(v_cap, np.where(d != 0, 2.0 * np.abs(d) / ramps, 0.0))
    return _plan(d, v, b, limits)


def stretched(plan: ContinuousPlan, duration: float) -> ContinuousPlan:
    """The same boxes, each moving cable's rectangle stretched so that it lasts ``duration``
    (≥ its own): t0 = duration − T_II − extra, and v = D/(t0 + (T_II − T_I)/2) (Eq. 10's area).

    A lower v with the same boxes lowers every peak (v/max(t_a, t_j), v/(t_a·t_j)), so the
    limits still hold; used to time-synchronize plans whose boxes are fixed.
    """
    d, b = plan.displacement, plan.boxes
    moving = d != 0
    rect = np.where(moving, np.maximum(duration - b.fall - b.extra, plan.rectangle),
                    plan.rectangle)
    area = np.where(moving, rect + 0.5 * (b.fall - b.rise), 1.0)
    v = np.where(moving, np.abs(d) / area, 0.0)
    return ContinuousPlan(d, v, rect, b, plan.case)


if __name__ == "__main__":
    # compile the batch pass into numba's on-disk cache (make runs this after installing)
    time_optimal_plans(np.zeros(1), MoveLimits(), compiled=True)
