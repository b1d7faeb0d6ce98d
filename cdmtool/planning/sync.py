"""Synchronization of the cables of one move: phase, time or none.

The same rules apply to the continuous plans and to their samples, and with or without
vibration suppression (whose boxes are fixed, :mod:`cdmtool.planning.shaping`), so that the
phase times reported for a cable are those of its samples.
"""

from __future__ import annotations

import numpy as np

from cdmtool.errors import InputError
from cdmtool.planning.continuous import (
    ContinuousPlan,
    plans_lasting,
    stretched,
    time_optimal_plans,
)
from cdmtool.planning.discrete import BoxCounts, SampledPlan, min_rectangle, realize
from cdmtool.planning.limits import MoveLimits

#: phase: same phase times, scaled heights (a straight line in cable space);
#: time: same end time, each cable its own shape; none: each cable time-optimal on its own.
SYNC_MODES = ("phase", "time", "none")


def check_sync(sync: str) -> None:
    if sync not in SYNC_MODES:
        raise InputError(f"sync must be one of {', '.join(SYNC_MODES)} (got {sync!r})")


def _trivial(plan: ContinuousPlan, sync: str) -> bool:
    return sync == "none" or plan.displacement.size == 1 or not plan.displacement.any()


def phase_synchronized(plan: ContinuousPlan) -> ContinuousPlan:
    """Every cable takes the phase times of the longest move; heights scale with D.

    With equal boxes the longest move is also the slowest, so it sets the shared timing.
    """
    d = plan.displacement
    ref = int(np.argmax(np.abs(d)))
    shared = plan.boxes.select(np.full(d.size, ref))
    scale = np.abs(d) / abs(d[ref])
    rect = np.full(d.size, plan.rectangle[ref])
    return ContinuousPlan(d, plan.velocity[ref] * scale, rect, shared, plan.case)


def synchronized_plans(displacement: np.ndarray, limits: MoveLimits, sync: str) -> ContinuousPlan:
    """Continuous plans of all cables under a synchronization mode; ``time`` gives each cable
    the slowest shape that ends with the longest move (:func:`plans_lasting`)."""
    check_sync(sync)
    fastest = time_optimal_plans(displacement, limits)
    if _trivial(fastest, sync):
        return fastest
    if sync == "time":
        return plans_lasting(displacement, float(fastest.duration.max()), limits, fastest)
    return phase_synchronized(fastest)


def synchronized_with_boxes(fastest: ContinuousPlan, sync: str) -> ContinuousPlan:
    """Synchronize plans whose boxes are fixed (each cable as fast as its boxes allow):
    ``phase`` as :func:`phase_synchronized`, ``time`` by stretching each rectangle until every
    cable ends with the longest move (:func:`stretched`)."""
    check_sync(sync)
    if _trivial(fastest, sync):
        return fastest
    if sync == "time":
        return stretched(fastest, float(fastest.duration.max()))
    return phase_synchronized(fastest)


def sample_plans(plan: ContinuousPlan, counts: BoxCounts, limits: MoveLimits, rate_hz: float,
                 sync: str) -> SampledPlan:
    """The sampled plan of synchronized continuous plans, with these counts (Eq. 19):
    ``phase`` shares the longest rectangle, ``time`` the longest profile."""
    d = plan.displacement
    if sync == "phase" or d.size == 1:
        m0 = min_rectangle(d, counts, limits, rate_hz).max()
        return realize(d, counts, limits, rate_hz, rectangle=np.full(d.size, m0))
    if sync == "time":
        first = realize(d, counts, limits, rate_hz)
        return realize(d, counts, limits, rate_hz, n_samples=first.n_samples)
    return realize(d, counts, limits, rate_hz)
