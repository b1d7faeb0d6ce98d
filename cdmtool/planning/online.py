"""The online profile generator of the 1 kHz loop: one sample per call (Eqs. 10, 19).

It follows a sampled plan from any start position, holds once at rest, and on ``abort()``
switches to a jerk-limited stop from whatever state the cables are in. Every tick fills the
same preallocated arrays in place: nothing is allocated per tick.
"""

from __future__ import annotations

import math

import numpy as np

from cdmtool.errors import InputError
from cdmtool.params import check_finite
from cdmtool import jit
from cdmtool.planning import kernels
from cdmtool.planning.discrete import SampledPlan, edge_cdf, edge_groups

#: what the generator is doing
FOLLOWING, STOPPING, HOLDING = "following", "stopping", "holding"


def _stop_phases(v0: np.ndarray, a0: np.ndarray, a_stop: float, j_stop: float):
    """Direction, normalized state, peak deceleration and phase ends of each cable's stop."""
    flip = np.where(v0 + a0 * np.abs(a0) / (2 * j_stop) < 0, -1.0, 1.0)
    v, a = v0 * flip, a0 * flip
    peak = np.sqrt(np.maximum(j_stop * v + 0.5 * a * a, 0.0))
    peak = np.minimum(peak, np.maximum(a_stop, -a))
    t1 = (a + peak) / j_stop
    v1 = v + (a * a - peak * peak) / (2 * j_stop)
    t3 = peak / j_stop
    safe = np.where(peak > 0, peak, 1.0)
    t2 = np.where(peak > 0, np.maximum(v1 - 0.5 * peak * t3, 0.0) / safe, 0.0)
    return flip, v, a, peak, t1, t1 + t2, t1 + t2 + t3, v1


def stop_velocity(v0: np.ndarray, a0: np.ndarray, a_stop: float, j_stop: float,
                  times: np.ndarray) -> np.ndarray:
    """Velocity of the fastest jerk-limited stop from (v0, a0) to rest, at ``times`` after it
    starts; arrays (n,) in, (len(times), n) out.

    With the jerk at ±j and the acceleration brought to a peak p against the motion: a ramp
    from a0 to −p, a hold at −p, a ramp back to 0 (a third-order profile, as Eqs. 3–9 but from a
    moving state). Without a hold, v0 + (a0² − p²)/(2j) − p²/(2j) = 0 gives p = √(j·v0 + a0²/2);
    p is capped at a_stop, or at |a0| if the cable already decelerates harder. The direction is
    that of the velocity left once the acceleration is ramped to zero, v0 + a0·|a0|/(2j): a cable
    decelerating too hard to stop in time reverses, and comes back to rest.
    """
    flip, v, a, peak, t1, t2, end, v1 = _stop_phases(v0, a0, a_stop, j_stop)
    t = times[:, None]
    left = np.maximum(end - t, 0.0)
    out = np.where(t < t1, v + a * t - 0.5 * j_stop * t * t,
                   np.where(t < t2, v1 - peak * (t - t1), 0.5 * j_stop * left * left))
    out[t >= end] = 0.0
    return out * flip


def stop_duration(v0: np.ndarray, a0: np.ndarray, a_stop: float, j_stop: float) -> float:
    """Time of the longest cable's stop (see :func:`stop_velocity`)."""
    return float(np.max(_stop_phases(v0, a0, a_stop, j_stop)[6], initial=0.0))



def stop_limits(limits) -> tuple[float, float]:
    """The acceleration and jerk of a stop within a move's limits (a
    :class:`~cdmtool.planning.limits.MoveLimits`): min(a_max, a_max/K_a), min(j_max, j_max/K_j),
    the gentler of acceleration's and deceleration's (Eqs. 3–10)."""
    return min(limits.a_max, limits.a_dec), min(limits.j_max, limits.j_dec)


def stop_samples(position: np.ndarray, v0: np.ndarray, a0: np.ndarray, a_stop: float,
                 j_stop: float, period: float) -> np.ndarray | None:
    """The fastest jerk-limited stop from (position, v0, a0) per cable, sampled every
    ``period``: (4, ticks, n) of position, velocity, acceleration, jerk at 1…ticks periods
    after it starts, the last three ticks at rest (:func:`stop_velocity`); None when the
    cables are at rest already. The velocity is the stop's own at each tick, so that its
    differences respect a_stop and j_stop; the position is its running sum."""
    v0 = np.asarray(v0, dtype=float)
    a0 = np.asarray(a0, dtype=float)
    if not (v0.any() or a0.any()):
        return None
    ticks = math.ceil(stop_duration(v0, a0, a_stop, j_stop) / period) + 3
    times = np.arange(1, ticks + 1) * period
    v = stop_velocity(v0, a0, a_stop, j_stop, times)
    a = np.diff(v, axis=0, prepend=v0[None, :]) / period
    j = np.diff(a, axis=0, prepend=a0[None, :]) / period
    p = np.asarray(position, dtype=float) + np.cumsum(v, axis=0) * period
    return np.stack([p, v, a, j])


class OnlineProfileGenerator:
    """Online generator: one sample per call, O(1) work per cable (Eqs. 10 and 19).

    Each cable's velocity is its height times its unit shape C_I[k] − C_II[k − m0]: each edge's
    cumulative kernel (:func:`~cdmtool.planning.discrete.edge_cdf`, exact integer running sums
    of Eq. 10) is built once per distinct edge, and a tick reads one element of each. Position,
    acceleration and jerk are derived from the unit shape and scaled by the height in the same
    operations, in the same order, as the offline generator: the four columns are the offline
    samples bit for bit (plus ``start``).

    ``step()`` returns the same four arrays every tick, filled in place, by one compiled call
    (``compiled=False``: the same code interpreted, with no numba to load).
    """

    def __init__(self, plan: SampledPlan, start: object = None, compiled: bool = True):
        n = plan.n_cables
        self.plan = plan
        self.period = plan.period
        self._n = n
        self._height = np.where(plan.displacement != 0, plan.height, 0.0)
        self._a_stop, self._j_stop = stop_limits(plan.limits)
        # one table per distinct edge, all in one flat array; per cable: offset and last index
        tables, offsets, first = [], {}, 0
        rise_at, rise_last = np.zeros(n, np.int64), np.zeros(n, np.int64)
        fall_at, fall_last = np.zeros(n, np.int64), np.zeros(n, np.int64)
        m0 = np.zeros(n, np.int64)
        for (rising, falling, rect), cables in edge_groups(plan).items():
            for edge, at, last in ((rising, rise_at, rise_last), (falling, fall_at, fall_last)):
                if edge not in offsets:
                    cdf = edge_cdf(edge)
                    offsets[edge] = (first, cdf.size - 1)
                    tables.append(cdf)
                    first += cdf.size
                at[cables], last[cables] = offsets[edge]
            m0[cables] = rect
        self._table = np.concatenate(tables)
        # per cable: rising edge's offset and last index, falling edge's, rectangle
        self._edges = np.stack([rise_at, rise_last, fall_at, fall_last, m0])
        # preallocated state (unit velocity, unit acceleration, unit travel) and outputs
        self._unit = np.zeros((3, n))
        self._start = np.zeros(n)
        self._out = np.zeros((4, n))
        self.position, self.velocity, self.acceleration, self.jerk = self._out
        self._sample = (jit.compiled_module(kernels) if compiled else kernels).online_sample
        self._stop: np.ndarray | None = None
        self.reset(start)

    def reset(self, start: object = None) -> None:
        """Back to sample 0 (at rest) at ``start`` (mm per cable, default 0; finite, one per
        cable or one for all, else :class:`InputError`)."""
        if start is not None:
            start = check_finite(start, lambda i: f"start position of cable {i[0] + 1:02d}"
                                 if i else "start position")
            if start.shape not in ((), (self._n,)):
                raise InputError(f"give one start position per cable ({self._n}), "
                                 f"not {start.size}")
        self.index = 0
        self.mode = FOLLOWING
        self._start[:] = 0.0 if start is None else start
        self._unit[:] = 0.0
        self._out[1:] = 0.0
        self.position[:] = self._start
        self._stop = None

    @property
    def done(self) -> bool:
        """At rest for good: the plan's last sample, or a finished stop, or holding."""
        if self.mode == FOLLOWING:
            return self.index >= self.plan.n_samples - 1
        if self.mode == STOPPING:
            return self._stop_index >= self._stop.shape[1] - 1
        return True

    @property
    def at_rest(self) -> bool:
        return not (self.velocity.any() or self.acceleration.any() or self.jerk.any())

    def hold(self) -> None:
        """Keep the current position with zero velocity from now on; the cables must be at
        rest (``abort()`` stops them first)."""
        if not self.at_rest:
            raise ValueError("hold() needs the cables at rest; abort() stops them")
        self.mode = HOLDING

    def abort(self) -> None:
        """Switch to a jerk-limited stop from the current state, then hold.

        The stop's acceleration stays within min(a_max, a_max/K_a) (or the current |a|, if
        higher) and its jerk within min(j_max, j_max/K_j) (:func:`stop_velocity`); the samples
        are its velocity at each tick, so their differences respect the same limits. Allocates
        the stop's samples once, here.
        """
        if self.mode == HOLDING:
            return
        stop = stop_samples(self.position, self.velocity, self.acceleration, self._a_stop,
                            self._j_stop, self.period)
        if stop is None:
            self._hold_after_rest()
            return
        # (4, ticks, n): the state at each tick after the abort
        self._stop = stop
        self._stop_index = -1
        self.mode = STOPPING

    def _hold_after_rest(self) -> None:
        self.jerk[:] = 0.0
        self.mode = HOLDING

    def step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Advance one sample; returns (position, velocity, acceleration, jerk) per cable, the
        same arrays every tick."""
        if self.mode == FOLLOWING:
            self.index += 1
            self._follow(self.index)
        elif self.mode == STOPPING:
            self._stop_index = min(self._stop_index + 1, self._stop.shape[1] - 1)
            row = self._stop[:, self._stop_index]
            for out, value in zip((self.position, self.velocity, self.acceleration, self.jerk),
                                  row):
                np.copyto(out, value)
            if self.done:
                self.mode = HOLDING
        else:  # holding: the position stays, the rest is zero
            self.velocity[:] = 0.0
            self.acceleration[:] = 0.0
            self.jerk[:] = 0.0
        return self.position, self.velocity, self.acceleration, self.jerk

    def _follow(self, k: int) -> None:
        """Sample k of the plan, in place (:func:`cdmtool.planning.kernels.online_sample`)."""
        self._sample(k, self._table, self._edges, self._height, self._start, self.period,
                     self._unit, self._out)
