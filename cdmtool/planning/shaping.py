"""Vibration suppression: box lengths whose spectrum is zero at a mode of the arm.

A box of length T is a sinc in frequency with zeros at k/T (Section 3).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cdmtool.errors import InputError
from cdmtool.params import check_positive
from cdmtool.planning.continuous import Boxes, ContinuousPlan, plans_with_boxes
from cdmtool.planning.discrete import BoxCounts, SampledPlan, offline_samples
from cdmtool.planning.limits import MoveLimits
from cdmtool.planning.sync import sample_plans


def check_suppress_hz(frequency: float, rate_hz: float) -> None:
    """A vibration frequency must be finite, > 0 and below half the sample rate."""
    check_positive("suppress_hz", frequency, "Hz")
    if frequency >= 0.5 * rate_hz:
        raise InputError(f"suppress_hz {frequency:g} must be below half the rate "
                         f"({0.5 * rate_hz:g} Hz)")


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


def suppress_vibration(plan: ContinuousPlan, base: SampledPlan, limits: MoveLimits, period: float,
              sync: str, frequency: float) -> tuple[ContinuousPlan, SampledPlan, dict]:
    """The candidate with the fewest samples whose spectrum is zero at ``frequency``."""
    rate = 1.0 / period
    check_suppress_hz(frequency, rate)
    tried = []
    for cand in _suppression_candidates(plan.boxes, frequency):
        cplan = plans_with_boxes(plan.displacement, cand.boxes, limits)
        counts = BoxCounts.from_boxes(cand.boxes, period, cand.nearest)
        sampled = sample_plans(cplan, counts, limits, period, sync)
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
