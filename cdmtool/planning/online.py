"""The planner's online part: the fastest jerk-limited stop from whatever state the cables
are in (Eq. 10 from a moving state), which the stream plays when a stop signal comes during a
move (its soft stop, :mod:`cdmtool.runtime.stream`).

The stream plays precomputed samples; only the stop depends on the moment, so only it is
computed in the loop: once, in the tick the signal is seen (:func:`stop_samples`), into room
the stream allocated before its first tick (:func:`stop_ticks` of every sample). The
formulas are :func:`cdmtool.planning.kernels.stop_phases`', run compiled in the compiled
mode (:mod:`cdmtool.jit`: the stream's), else interpreted.
"""

from __future__ import annotations

import math

import numpy as np

from cdmtool import jit
from cdmtool.planning import kernels


def stop_duration(v0: np.ndarray, a0: np.ndarray, a_stop: float, j_stop: float) -> float:
    """Time of the longest of the stops from each (v0, a0), arrays of any shape
    (:func:`cdmtool.planning.kernels.stop_phases`)."""
    v0 = np.ascontiguousarray(v0, dtype=float).reshape(-1)
    a0 = np.ascontiguousarray(a0, dtype=float).reshape(-1)
    return float(jit.of_mode(kernels).longest_stop(v0, a0, float(a_stop), float(j_stop)))


def stop_ticks(v0: np.ndarray, a0: np.ndarray, a_stop: float, j_stop: float,
               period: float) -> int:
    """The ticks of the longest of the stops from each (v0, a0) as :func:`stop_samples`
    samples it: its duration, then three ticks at rest."""
    return math.ceil(stop_duration(v0, a0, a_stop, j_stop) / period) + 3


def stop_limits(limits) -> tuple[float, float]:
    """The acceleration and jerk of a stop within a move's limits (a
    :class:`~cdmtool.planning.limits.MoveLimits`): min(a_max, a_max/K_a), min(j_max, j_max/K_j),
    the gentler of acceleration's and deceleration's (Eqs. 3–10)."""
    return min(limits.a_max, limits.a_dec), min(limits.j_max, limits.j_dec)


def stop_samples(position: np.ndarray, v0: np.ndarray, a0: np.ndarray, a_stop: float,
                 j_stop: float, period: float) -> np.ndarray | None:
    """The fastest jerk-limited stop from (position, v0, a0) per cable, sampled every
    ``period``: (4, ticks, n) of position, velocity, acceleration, jerk at 1…ticks periods
    after it starts, the last three ticks at rest
    (:func:`cdmtool.planning.kernels.stop_samples_into`); None when the cables are at rest
    already."""
    position, v0, a0 = (np.ascontiguousarray(x, dtype=float) for x in (position, v0, a0))
    if not (v0.any() or a0.any()):
        return None
    out = np.empty((4, stop_ticks(v0, a0, a_stop, j_stop, period), v0.size))
    jit.of_mode(kernels).stop_samples_into(position, v0, a0, float(a_stop), float(j_stop),
                                           float(period), out)
    return out


def load_stop_kernels() -> None:
    """Load the stop's compiled kernels now (in the compiled mode), not in the tick a stop
    signal is seen: a stop from one moving cable, thrown away."""
    stop_samples(np.zeros(1), np.ones(1), np.zeros(1), 1.0, 1.0, 1.0)
