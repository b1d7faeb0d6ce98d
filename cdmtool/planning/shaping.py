"""Vibration suppression: box lengths whose spectrum is zero at a mode of the arm.

A box of length T is a sinc in frequency with zeros at k/T (Section 3). A box of m samples at
rate r has its zeros at j·r/m: a frequency F is cancelled where F·m/r is a whole number j ≥ 1
and j·r/m lies below the Nyquist frequency r/2.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cdmtool.errors import InputError
from cdmtool.params import check_positive
from cdmtool.planning.continuous import Boxes, ContinuousPlan, plans_with_boxes
from cdmtool.planning.discrete import BoxCounts, SampledPlan, offline_samples
from cdmtool.planning.limits import MoveLimits
from cdmtool.planning.sync import sample_plans, synchronized_with_boxes

#: A sampled notch is placed when F·m/r is within this of a whole number (1% of the zero
#: spacing r/m): the box's response at F is then ≥ 30 dB below its neighbouring lobes.
NOTCH_TOLERANCE = 0.01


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


def _multiple_of_period(t: np.ndarray, frequency: np.ndarray | float) -> np.ndarray:
    """t lengthened to the next whole number (≥ 1) of periods 1/F."""
    return np.maximum(np.ceil(t * frequency - 1e-9), 1.0) / frequency


def _suppression_candidates(boxes: Boxes, frequency: float) -> list[_Candidate]:
    """Box choices whose spectrum has a zero at ``frequency`` (a box of length T cancels k/T).

    Both edges must cancel it (the two edges differ when the limits are asymmetric), so each
    edge lengthens its jerk or its acceleration box to the next multiple of 1/f; or one box of
    1/f is added to the whole profile.
    """
    out = []
    for rise in ("jerk", "accel"):
        for fall in ("jerk", "accel"):
            name = rise if rise == fall else f"{rise}+{fall}"
            kw = {f"{rise}_I": _multiple_of_period(getattr(boxes, f"{rise}_I"), frequency),
                  f"{fall}_II": _multiple_of_period(getattr(boxes, f"{fall}_II"), frequency)}
            out.append(_Candidate(name, boxes.replace(**kw), tuple(kw)))
    out.append(_Candidate("extra", boxes.replace(extra=np.full(boxes.extra.shape, 1 / frequency)),
                          ("extra",)))
    return out


def _sampled_notch(m: np.ndarray, frequency: np.ndarray | float, rate: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The zero of a box of m samples nearest to ``frequency`` (j·rate/m, j ≥ 1) and whether it
    cancels the frequency: within :data:`NOTCH_TOLERANCE` of it and below rate/2."""
    zero = frequency * m / rate
    j = np.maximum(np.rint(zero), 1.0)
    notch = j * rate / m
    return notch, (np.abs(zero - j) <= NOTCH_TOLERANCE) & (notch < 0.5 * rate)


def _notch(counts: BoxCounts, names: tuple[str, ...], moving: np.ndarray, frequency: float,
           rate: float) -> tuple[float, bool]:
    """The sampled notch farthest from ``frequency`` over the cancelling boxes of the moving
    cables, and whether every one of them cancels it."""
    worst, placed = frequency, True
    for name in names:
        notch, ok = _sampled_notch(getattr(counts, name)[moving].astype(float), frequency, rate)
        placed &= bool(ok.all())
        i = int(np.argmax(np.abs(notch - frequency)))
        if abs(notch[i] - frequency) >= abs(worst - frequency):
            worst = float(notch[i])
    return worst, placed


def _placeable(boxes: Boxes, moving: np.ndarray, frequencies: np.ndarray, rate: float
               ) -> np.ndarray:
    """For each frequency, whether some candidate's boxes cancel it on every moving cable
    (the same rounding as :func:`_suppression_candidates` and :meth:`BoxCounts.from_boxes`)."""
    f = frequencies[:, None]

    def cancels(t: np.ndarray) -> np.ndarray:
        m = np.maximum(np.rint(_multiple_of_period(t[None, moving], f) * rate), 1.0)
        return _sampled_notch(m, f, rate)[1].all(axis=1)

    extra = cancels(np.zeros(boxes.extra.shape))  # one period: 1/F
    ok = {name: cancels(getattr(boxes, name)) for name in ("accel_I", "jerk_I", "accel_II",
                                                           "jerk_II")}
    sides = [ok["accel_I"] | ok["jerk_I"], ok["accel_II"] | ok["jerk_II"]]
    return extra | (sides[0] & sides[1])


def _nearest_placeable(boxes: Boxes, moving: np.ndarray, frequency: float, rate: float) -> str:
    """The placeable frequencies nearest to ``frequency`` below and above, as text."""
    grid = np.linspace(0.5 * frequency, min(2.0 * frequency, 0.5 * rate), 20001)
    grid = grid[grid < 0.5 * rate]
    ok = grid[_placeable(boxes, moving, grid, rate)]
    below, above = ok[ok < frequency], ok[ok > frequency]
    found = [f"{x:.5g} Hz" for x in (below[-1:].tolist() + above[:1].tolist())]
    return " or ".join(found) if found else "none within a factor of 2"


def _response_at(acceleration: np.ndarray, frequency: float, period: float) -> np.ndarray:
    """|DFT| of each cable's acceleration at ``frequency`` (mm/s)."""
    k = np.arange(acceleration.shape[0])
    phasor = np.exp(-2j * np.pi * frequency * period * k)
    return np.abs(phasor @ acceleration) * period


def suppress_vibration(plan: ContinuousPlan, base: SampledPlan, limits: MoveLimits,
                       rate_hz: float, sync: str, frequency: float
                       ) -> tuple[ContinuousPlan, SampledPlan, dict]:
    """The candidate with the fewest samples whose sampled spectrum is zero at ``frequency``,
    synchronized as ``sync`` like the plan itself (:func:`synchronized_with_boxes`).

    :class:`InputError` if no candidate can place a notch at the frequency (the boxes' zeros
    j·rate/m miss it, or lie at the Nyquist frequency); the message names the nearest
    frequencies that can be placed.
    """
    check_suppress_hz(frequency, rate_hz)
    moving = plan.displacement != 0
    if not moving.any():  # nothing moves, nothing vibrates
        return plan, base, {"frequency_hz": frequency, "box": "none", "notch_hz": frequency,
                            "duration_cost_s": 0.0, "continuous_duration_cost_s": 0.0,
                            "attenuation_db": 0.0}
    tried = []
    for cand in _suppression_candidates(plan.boxes, frequency):
        counts = BoxCounts.from_boxes(cand.boxes, rate_hz, cand.nearest)
        notch, placed = _notch(counts, cand.nearest, moving, frequency, rate_hz)
        if not placed:
            continue
        cplan = synchronized_with_boxes(plans_with_boxes(plan.displacement, cand.boxes, limits),
                                        sync)
        sampled = sample_plans(cplan, counts, limits, rate_hz, sync)
        tried.append((sampled.n_samples, float(cplan.duration.max()), cand.box, notch, cplan,
                      sampled))
    if not tried:
        raise InputError(
            f"a notch at {frequency:g} Hz cannot be placed at {rate_hz:g} Hz: the boxes' zeros "
            f"(multiples of {rate_hz:g} Hz over their lengths in samples) miss it; nearest that "
            f"can: {_nearest_placeable(plan.boxes, moving, frequency, rate_hz)}")
    _, continuous_duration, box, notch, cplan, sampled = min(tried, key=lambda t: t[:3])
    period = sampled.period
    before = _response_at(offline_samples(base)[2], frequency, period)
    after = _response_at(offline_samples(sampled)[2], frequency, period)
    info = {
        "frequency_hz": frequency,
        "box": box,
        "notch_hz": notch,
        "duration_cost_s": (sampled.n_samples - base.n_samples) / rate_hz,
        "continuous_duration_cost_s": continuous_duration - float(plan.duration.max()),
        "attenuation_db": float(20 * np.log10(max(after.max(), 1e-300)
                                              / max(before.max(), 1e-300))),
    }
    return cplan, sampled, info
