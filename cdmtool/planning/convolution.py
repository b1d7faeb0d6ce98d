"""Planning a move of many cables: synchronization, vibration suppression, sampling.

``plan_profile`` is the convolution planner behind ``cdmtool plan``: continuous plans
(:mod:`cdmtool.planning.continuous`), synchronized across cables, optionally shaped to cancel a
vibration frequency, then sampled (:mod:`cdmtool.planning.discrete`).
"""

from __future__ import annotations

import dataclasses

from cdmtool.planning.continuous import ContinuousPlan
from cdmtool.planning.discrete import (
    BoxCounts,
    SampledPlan,
    offline_samples,
    sampling_period,
)
from cdmtool.planning.limits import MoveLimits, as_displacements
from cdmtool.planning.profile import Profile
from cdmtool.planning.shaping import suppress_vibration
from cdmtool.planning.sync import sample_plans, synchronized_plans


@dataclasses.dataclass(frozen=True)
class PlannedMove:
    """A planned move: the continuous plan, its sampled realization and what was chosen."""

    continuous: ContinuousPlan
    sampled: SampledPlan
    details: dict


def plan_convolution(displacement: object, limits: MoveLimits, rate_hz: float = 1000.0,
              sync: str = "phase", suppress_hz: float | None = None) -> PlannedMove:
    """Plan a move of n cables (Section 3): synchronized, optionally suppressing a vibration
    frequency, sampled at ``rate_hz`` with integer box counts (Eq. 19)."""
    d = as_displacements(displacement)
    sampling_period(rate_hz, limits)
    plan = synchronized_plans(d, limits, sync)
    sampled = sample_plans(plan, BoxCounts.from_boxes(plan.boxes, rate_hz), limits, rate_hz,
                           sync)
    details: dict = {"sync": sync}
    if suppress_hz is not None:
        plan, sampled, details["suppression"] = suppress_vibration(
            plan, sampled, limits, rate_hz, sync, suppress_hz)
    return PlannedMove(plan, sampled, details)


def convolution_profile(displacement: object, limits: MoveLimits, rate_hz: float = 1000.0,
                 sync: str = "phase", suppress_hz: float | None = None) -> Profile:
    """The sampled convolution profile of a move (offline generator)."""
    move = plan_convolution(displacement, limits, rate_hz, sync, suppress_hz)
    period = move.sampled.period
    position, velocity, acceleration, jerk = offline_samples(move.sampled)
    return Profile(
        method="convolution",
        period=period,
        position=position,
        velocity=velocity,
        acceleration=acceleration,
        jerk=jerk,
        displacement=move.sampled.displacement,
        cases=move.continuous.case_names,
        continuous_duration=float(move.continuous.duration.max()),
        details=move.details,
        cable_details=phase_times(move),
        sample_rate_hz=move.sampled.rate_hz,
    )


def phase_times(move: PlannedMove) -> tuple[dict, ...]:
    """Per cable: the continuous phase times (s) and the sampled box lengths (samples, Eq. 19).

    t_aI, t_jI: the acceleration side's boxes (Eqs. 6, 9, 11–12); t_aII, t_jII: the
    deceleration side's (Eqs. 13–14); t0: the rectangle; cruise: t0 − t_aI − t_jI; extra: the
    vibration-suppression box, if any.
    """
    c, s = move.continuous, move.sampled
    b, m = c.boxes, s.counts
    cruise = c.cruise
    out = []
    for i in range(c.displacement.size):
        if c.displacement[i] == 0:
            out.append({"phase_times_s": None, "box_samples": None})
            continue
        out.append({
            "phase_times_s": {"t_aI": float(b.accel_I[i]), "t_jI": float(b.jerk_I[i]),
                              "t_aII": float(b.accel_II[i]), "t_jII": float(b.jerk_II[i]),
                              "t0": float(c.rectangle[i]), "cruise": float(cruise[i]),
                              "extra": float(b.extra[i])},
            "box_samples": {"m_aI": int(m.accel_I[i]), "m_jI": int(m.jerk_I[i]),
                            "m_aII": int(m.accel_II[i]), "m_jII": int(m.jerk_II[i]),
                            "m0": int(s.rectangle[i]), "m_extra": int(m.extra[i])},
        })
    return tuple(out)
