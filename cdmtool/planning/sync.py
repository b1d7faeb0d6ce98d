"""Synchronization of the cables of one move: phase, time or none.
"""

from __future__ import annotations

import numpy as np

from cdmtool.errors import InputError
from cdmtool.planning.continuous import (
    ContinuousPlan,
    plans_lasting,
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


def synchronized_plans(displacement: np.ndarray, limits: MoveLimits, sync: str) -> ContinuousPlan:
    """Continuous plans of all cables under a synchronization mode."""
    check_sync(sync)
    fastest = time_optimal_plans(displacement, limits)
    if sync == "none" or displacement.size == 1 or not displacement.any():
        return fastest
    if sync == "time":
        return plans_lasting(displacement, float(fastest.duration.max()), limits, fastest)
    # phase: every cable takes the phase times of the longest move; heights scale with D
    ref = int(np.argmax(np.abs(displacement)))
    shared = fastest.boxes.select(np.full(displacement.size, ref))
    scale = np.abs(displacement) / abs(displacement[ref])
    rect = np.full(displacement.size, fastest.rectangle[ref])
    return ContinuousPlan(displacement, fastest.velocity[ref] * scale, rect, shared, fastest.case)


def sample_plans(plan: ContinuousPlan, counts: BoxCounts, limits: MoveLimits, period: float,
            sync: str) -> SampledPlan:
    d = plan.displacement
    if sync == "phase" or d.size == 1:
        m0 = min_rectangle(d, counts, limits, period).max()
        return realize(d, counts, limits, period, rectangle=np.full(d.size, m0))
    if sync == "time":
        first = realize(d, counts, limits, period)
        return realize(d, counts, limits, period, n_samples=first.n_samples)
    return realize(d, counts, limits, period)
