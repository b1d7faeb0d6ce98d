"""Planning a move of many cables: synchronization, vibration suppression, sampling.

``plan_profile`` is the convolution planner behind ``cdmtool plan``: continuous plans
(:mod:`cdmtool.core.planning`), synchronized across cables, optionally shaped to cancel a
vibration frequency, then sampled (:mod:`cdmtool.core.sampling`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cdmtool.core.planning import Boxes, ContinuousPlan, MoveLimits, as_displacements, \
    plan_for_duration, plan_moves, plan_with_boxes
from cdmtool.core.profile import Profile
from cdmtool.core.sampling import BoxCounts, SampledPlan, check_rate, min_rectangle, \
    offline_samples, realize
from cdmtool.errors import InputError

#: phase: same phase times, scaled heights (a straight line in cable space);
#: time: same end time, each cable its own shape; none: each cable time-optimal on its own.
SYNC_MODES = ("phase", "time", "none")


def check_rate_hz(rate_hz: float) -> float:
    """The sampling period of a rate, or :class:`InputError`."""
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) \
            or not math.isfinite(rate_hz) or rate_hz <= 0:
        raise InputError(f"rate must be a finite number > 0 Hz (got {rate_hz})")
    return 1.0 / float(rate_hz)


def check_sync(sync: str) -> None:
    if sync not in SYNC_MODES:
        raise InputError(f"sync must be one of {', '.join(SYNC_MODES)} (got {sync!r})")


def check_suppress_hz(frequency: float, rate_hz: float) -> None:
    """A vibration frequency must be finite, > 0 and below half the sample rate."""
    if isinstance(frequency, bool) or not isinstance(frequency, (int, float)) \
            or not (math.isfinite(frequency) and frequency > 0):
        raise InputError(f"suppress_hz must be a finite frequency > 0 Hz (got {frequency})")
    if frequency >= 0.5 * rate_hz:
        raise InputError(f"suppress_hz {frequency:g} must be below half the rate "
                         f"({0.5 * rate_hz:g} Hz)")


def synchronized_plan(displacement: np.ndarray, limits: MoveLimits, sync: str) -> ContinuousPlan:
    """Continuous plans of all cables under a synchronization mode."""
    check_sync(sync)
    fastest = plan_moves(displacement, limits)
    if sync == "none" or displacement.size == 1 or not displacement.any():
        return fastest
    if sync == "time":
        return plan_for_duration(displacement, float(fastest.duration.max()), limits, fastest)
    # phase: every cable takes the phase times of the longest move; heights scale with D
    ref = int(np.argmax(np.abs(displacement)))
    shared = fastest.boxes.select(np.full(displacement.size, ref))
    scale = np.abs(displacement) / abs(displacement[ref])
    rect = np.full(displacement.size, fastest.rectangle[ref])
    return ContinuousPlan(displacement, fastest.velocity[ref] * scale, rect, shared, fastest.case)


def _sample(plan: ContinuousPlan, counts: BoxCounts, limits: MoveLimits, period: float,
            sync: str) -> SampledPlan:
    d = plan.displacement
    if sync == "phase" or d.size == 1:
        m0 = min_rectangle(d, counts, limits, period).max()
        return realize(d, counts, limits, period, rectangle=np.full(d.size, m0))
    if sync == "time":
        first = realize(d, counts, limits, period)
        return realize(d, counts, limits, period, n_samples=first.n_samples)
    return realize(d, counts, limits, period)


@dataclasses.dataclass(frozen=True)
class _Candidate:
    box: str
    boxes: Boxes
    #: the boxes that cancel the frequency (rounded to the nearest sample)
    nearest: tuple[str, ...]


def _suppression_candidates(boxes: Boxes, frequency: float) -> list[_Candidate]:
    """Box choices whose spectrum has a zero at ``frequency`` (a box of length T cancels k/T).

    Both edges must cancel it (the two edges differ when the limits are asymmetric), so each
    edge lengthens its jerk or its acceleration box to the next multiple of 1/f; or one box of
    1/f is added to the whole profile.
    """
    def up(t: np.ndarray) -> np.ndarray:
        return np.maximum(np.ceil(t * frequency - 1e-9), 1.0) / frequency

    out = []
    for rise in ("jerk", "accel"):
        for fall in ("jerk", "accel"):
            name = rise if rise == fall else f"{rise}+{fall}"
            kw = {f"{rise}_I": up(getattr(boxes, f"{rise}_I")),
                  f"{fall}_II": up(getattr(boxes, f"{fall}_II"))}
            out.append(_Candidate(name, boxes.replace(**kw), tuple(kw)))
    out.append(_Candidate("extra", boxes.replace(extra=np.full(boxes.extra.shape, 1 / frequency)),
                          ("extra",)))
    return out


def _response_at(acceleration: np.ndarray, frequency: float, period: float) -> np.ndarray:
    """|DFT| of each cable's acceleration at ``frequency`` (mm/s)."""
    k = np.arange(acceleration.shape[0])
    phasor = np.exp(-2j * np.pi * frequency * period * k)
    return np.abs(phasor @ acceleration) * period


def _notches(counts: BoxCounts, names: tuple[str, ...], frequency: float, rate: float) -> float:
    """The sampled notch (k·rate/m) closest to ``frequency``, worst cable."""
    worst = frequency
    for name in names:
        m = getattr(counts, name).astype(float)
        k = np.maximum(np.rint(frequency * m / rate), 1.0)
        notch = k * rate / m
        i = int(np.argmax(np.abs(notch - frequency)))
        if abs(notch[i] - frequency) >= abs(worst - frequency):
            worst = float(notch[i])
    return worst


@dataclasses.dataclass(frozen=True)
class PlannedMove:
    """A planned move: the continuous plan, its sampled realization and what was chosen."""

    continuous: ContinuousPlan
    sampled: SampledPlan
    details: dict


def _suppress(plan: ContinuousPlan, base: SampledPlan, limits: MoveLimits, period: float,
              sync: str, frequency: float) -> tuple[ContinuousPlan, SampledPlan, dict]:
    """The candidate with the fewest samples whose spectrum is zero at ``frequency``."""
    rate = 1.0 / period
    check_suppress_hz(frequency, rate)
    tried = []
    for cand in _suppression_candidates(plan.boxes, frequency):
        cplan = plan_with_boxes(plan.displacement, cand.boxes, limits)
        counts = BoxCounts.from_boxes(cand.boxes, period, cand.nearest)
        sampled = _sample(cplan, counts, limits, period, sync)
        tried.append((sampled.n_samples, float(cplan.duration.max()), cand.box, cand, cplan,
                      sampled))
    _, continuous_duration, _, cand, cplan, sampled = min(tried, key=lambda t: t[:3])
    before = _response_at(offline_samples(base)[2], frequency, period)
    after = _response_at(offline_samples(sampled)[2], frequency, period)
    info = {
        "frequency_hz": frequency,
        "box": cand.box,
        "notch_hz": _notches(sampled.counts, cand.nearest, frequency, rate),
        "duration_cost_s": sampled.duration - base.duration,
        "continuous_duration_cost_s": continuous_duration - float(plan.duration.max()),
        "attenuation_db": float(20 * np.log10(max(after.max(), 1e-300)
                                              / max(before.max(), 1e-300))),
    }
    return cplan, sampled, info


def plan_move(displacement: object, limits: MoveLimits, rate_hz: float = 1000.0,
              sync: str = "phase", suppress_hz: float | None = None) -> PlannedMove:
    """Plan a move of n cables (Section 3): synchronized, optionally suppressing a vibration
    frequency, sampled at ``rate_hz`` with integer box counts (Eq. 19)."""
    d = as_displacements(displacement)
    period = check_rate_hz(rate_hz)
    check_rate(limits, period)
    plan = synchronized_plan(d, limits, sync)
    sampled = _sample(plan, BoxCounts.from_boxes(plan.boxes, period), limits, period, sync)
    details: dict = {"sync": sync}
    if suppress_hz is not None:
        plan, sampled, details["suppression"] = _suppress(plan, sampled, limits, period, sync,
                                                          suppress_hz)
    return PlannedMove(plan, sampled, details)


def plan_profile(displacement: object, limits: MoveLimits, rate_hz: float = 1000.0,
                 sync: str = "phase", suppress_hz: float | None = None) -> Profile:
    """The sampled convolution profile of a move (offline generator)."""
    move = plan_move(displacement, limits, rate_hz, sync, suppress_hz)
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
