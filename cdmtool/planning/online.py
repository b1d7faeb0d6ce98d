"""The planner's online part: the fastest jerk-limited stop from whatever state the cables
are in (Eq. 10 from a moving state), which the stream plays when a stop signal comes during a
move (its soft stop, :mod:`cdmtool.runtime.stream`).

The stream plays precomputed samples; only the stop depends on the moment, so only it is
computed in the loop: once, in the tick the signal is seen (:func:`stop_samples`), into room
the stream allocated before its first tick (:func:`stop_duration` of every sample).
"""

from __future__ import annotations

import math

import numpy as np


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
