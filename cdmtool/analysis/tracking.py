"""Velocity tracking per motion phase (the paper's Section 5.2, Fig. 9), on arrays.

The phases of each cable come from its *desired* profile (issue 9's definition, word for
word):

- ``acceleration``: from the first sample where the desired velocity leaves zero until the
  desired acceleration is zero after having been non-zero (the cruise starts), or, when the
  profile has no cruise, until the peak velocity (the speed starts to fall);
- ``constant``: while the desired acceleration is zero and the velocity is not (the cruise);
- ``deceleration``: from there until the velocity is zero again;
- ``rest``: otherwise.

So each move (from the velocity leaving zero until it is zero again, or changes sign) has
one acceleration, at its start: a move that speeds up again after a cruise or after slowing
down counts that as ``deceleration`` (it is after the acceleration and not at constant
velocity), and a profile with several moves gets phases per move. A cruise lasts at least
two samples: the lone sample with a = 0 at the top of a move without one (the discrete
peak of the paper's medium and short cases, v(n) = v(n−1)) is its peak velocity and the
last sample of the acceleration (later in a move, a lone a = 0 is deceleration). "Zero" is
within :data:`ZERO_TOLERANCE` of the limits: |v| ≤ 1e-6·v_max and |a| ≤ 1e-6·a_max (a
sampled cruise of the planners has a below 1e-9 mm/s²; the first sample of a jerk-limited
start already has a ≈ j_max·T, far above).

Two velocity errors, never one number for both (:func:`error_bands`): the **tracking error**
v − v_c, how the drive followed the velocity it was told (v_c = v_d + ė, Eq. 37; the paper's
Section 5.2 bands, measured without impedance), and the **deviation from the plan** v − v_d =
(v − v_c) + ė, with the compensation ė and e that impedance added. With impedance off they
are the same. Errors are in mm/s. A module m holds cables 3m−2 … 3m.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cdmtool.errors import InputError
from cdmtool.model.parameters import CABLES_PER_MODULE

REST, ACCELERATION, CONSTANT, DECELERATION = 0, 1, 2, 3
#: phase code → name
PHASES = ("rest", "acceleration", "constant", "deceleration")
#: the phases with a velocity-error band, as reported
MOVING_PHASES = ("acceleration", "constant", "deceleration")
#: the paper's velocity-error bands (Section 5.2): ±0.03 mm/s while accelerating and
#: decelerating, ±0.01 mm/s at constant velocity
PAPER_BANDS_MM_S = {"acceleration": 0.03, "constant": 0.01, "deceleration": 0.03}
#: "zero" velocity and acceleration, as a fraction of v_max and a_max
ZERO_TOLERANCE = 1e-6


#: the two velocity errors (module doc): their keys in a summary and what each one is
TRACKING_ERROR, DEVIATION = "tracking_error", "deviation_from_plan"
ERROR_MEANINGS = {
    TRACKING_ERROR: "tracking error v − v_c: how the drive followed the velocity it was told "
                    "(v_c = v_d + ė, Eq. 37); the paper's bands (Section 5.2) judge this one",
    DEVIATION: "deviation from the plan v − v_d = (v − v_c) + ė: the tracking error plus the "
               "compensation ė that impedance added",
}
#: short names of the errors, for headings and options
ERROR_NAMES = {TRACKING_ERROR: "tracking error v − v_c", DEVIATION: "deviation from the plan v − v_d"}


def _as_samples(name: str, values: Any, shape: tuple[int, ...] | None = None,
                dtype: Any = float) -> np.ndarray:
    """``values`` as a (samples, cables) array (of ``dtype``; None: as they are, e.g. the
    int8 phase codes, not copied to floats), InputError naming ``name`` if not."""
    a = np.asarray(values, dtype=dtype)
    if a.ndim != 2 or (shape is not None and a.shape != shape):
        want = "(samples, cables)" if shape is None else f"{shape}"
        raise InputError(f"{name} must have shape {want} (got {a.shape})")
    return a


def motion_phases(v_desired: Any, a_desired: Any, limits: Any) -> np.ndarray:
    """The motion phase of every sample of every cable, shape (n, cables), codes
    :data:`REST`, :data:`ACCELERATION`, :data:`CONSTANT`, :data:`DECELERATION` (names in
    :data:`PHASES`; the rule in the module doc); ``limits`` gives v_max and a_max (mm/s,
    mm/s²) for the tolerances. ``a_desired``: (n, cables), or a function of the cable's
    index giving its (n,) column (a one-hour log need not hold every cable's at once). A
    cable at a time: a one-hour log's temporaries stay those of one cable."""
    v = _as_samples("the desired velocity", v_desired)
    if callable(a_desired):
        column = a_desired
    else:
        a = _as_samples("the desired acceleration", a_desired, v.shape)

        def column(c: int) -> np.ndarray:
            return a[:, c]
    phases = np.empty(v.shape, dtype=np.int8)
    for c in range(v.shape[1]):
        a_c = np.asarray(column(c), dtype=float)
        if a_c.shape != (v.shape[0],):
            raise InputError(f"the desired acceleration of cable {c + 1} must have shape "
                             f"({v.shape[0]},) (got {a_c.shape})")
        phases[:, c] = _cable_phases(v[:, c], a_c, limits)
    return phases


def _cable_phases(v: np.ndarray, a: np.ndarray, limits: Any) -> np.ndarray:
    """:func:`motion_phases` of one cable's (n,) desired velocity and acceleration."""
    moving = np.abs(v) > ZERO_TOLERANCE * limits.v_max
    flat = moving & (np.abs(a) <= ZERO_TOLERANCE * limits.a_max)
    before = np.zeros_like(flat)
    before[1:] = flat[:-1]
    after = np.zeros_like(flat)
    after[:-1] = flat[1:]
    cruise = flat & (before | after)
    # a move starts where the velocity leaves zero or changes sign (int8 and int32 below:
    # a one-hour log's cable is 3.6 M samples, and its temporaries add up)
    sign = (v > 0).view(np.int8) - (v < 0).view(np.int8)
    sign[~moving] = 0
    previous = np.zeros_like(sign)
    previous[1:] = sign[:-1]
    starts = moving & (sign != previous)
    # its acceleration ends at the first cruise sample or where the speed falls (a·v < 0,
    # after the peak), never on its first sample
    ends = moving & ~starts & (cruise | (~flat & (a * v < 0)))
    count = np.cumsum(ends, dtype=np.int32)
    # the count of ends before each move's start, carried along the move (count never falls)
    at_start = np.maximum.accumulate(np.where(starts, count - ends, np.int32(-1)))
    accelerating = moving & (count - np.maximum(at_start, 0) == 0)
    phases = np.full(v.shape, REST, dtype=np.int8)
    phases[moving] = DECELERATION
    phases[moving & cruise] = CONSTANT
    phases[accelerating] = ACCELERATION
    return phases


def _stats(error: np.ndarray, time: np.ndarray, where: np.ndarray) -> dict[str, Any]:
    """min, max, RMS (mm/s), count, first and last time (s) of ``error`` where ``where``;
    None for an empty phase. ``where`` is (n, k) for ``error`` (n, k); the phase's times are
    those of the samples where any of the k is in it. No temporaries beyond the selection (a
    one-hour log's module has 10.8 M samples)."""
    e = error[where]   # a copy: squared in place below
    if e.size == 0:
        return {"min_mm_s": None, "max_mm_s": None, "rms_mm_s": None, "samples": 0,
                "start_s": None, "end_s": None}
    low, high = float(e.min()), float(e.max())
    np.multiply(e, e, out=e)
    t = time[where.any(axis=1)]
    return {"min_mm_s": low, "max_mm_s": high, "rms_mm_s": float(np.sqrt(np.mean(e))),
            "samples": int(e.size), "start_s": float(t.min()), "end_s": float(t.max())}


def velocity_error_bands(time: Any, v_desired: Any, v_measured: Any, phases: Any
                         ) -> dict[str, list[dict[str, Any]]]:
    """The velocity error v_measured − v_desired per phase (acceleration, constant,
    deceleration): its min, max and RMS (mm/s), sample count and first and last time, per
    cable (``cables``: [{cable, acceleration: {...}, constant: {...}, deceleration: {...}}])
    and per module over its three cables (``modules``: [{module, cables, ...}]; a last module
    of fewer cables holds those there are)."""
    t = np.asarray(time, dtype=float)
    v_d = _as_samples("the desired velocity", v_desired)
    if t.shape != (v_d.shape[0],):
        raise InputError(f"the time must have {v_d.shape[0]} samples (got shape {t.shape})")
    v_m = _as_samples("the measured velocity", v_measured, v_d.shape)
    codes = _as_samples("the phases", phases, v_d.shape, dtype=None)
    n_cables = v_d.shape[1]
    cables, modules = [], []
    # a module at a time: a one-hour log's temporaries stay those of three cables
    for first in range(0, n_cables, CABLES_PER_MODULE):
        block = slice(first, min(first + CABLES_PER_MODULE, n_cables))
        error = v_m[:, block] - v_d[:, block]
        by_phase = {name: codes[:, block] == PHASES.index(name) for name in MOVING_PHASES}
        cables += [{"cable": c + 1,
                    **{name: _stats(error[:, i:i + 1], t, mask[:, i:i + 1])
                       for name, mask in by_phase.items()}}
                   for i, c in enumerate(range(block.start, block.stop))]
        modules.append({"module": first // CABLES_PER_MODULE + 1,
                        "cables": list(range(block.start + 1, block.stop + 1)),
                        **{name: _stats(error, t, mask) for name, mask in by_phase.items()}})
    return {"cables": cables, "modules": modules}


def _compensation_stats(rate: np.ndarray, compensation: np.ndarray | None, where: np.ndarray
                        ) -> dict[str, Any]:
    """The largest |ė| (mm/s) and |e| (mm) of a phase; None for an empty phase or no e."""
    if not where.any():
        return {"rate_max_abs_mm_s": None, "max_abs_mm": None}
    return {"rate_max_abs_mm_s": float(np.abs(rate[where]).max()),
            "max_abs_mm": None if compensation is None else
            float(np.abs(compensation[where]).max())}


def _cable_compensation(rate: np.ndarray, compensation: np.ndarray | None,
                        codes: np.ndarray) -> dict[str, Any]:
    """One cable's :func:`_compensation_stats` per moving phase (ė = v_c − v_d as ``rate``)."""
    return {p: _compensation_stats(rate, compensation, codes == PHASES.index(p))
            for p in MOVING_PHASES}


def error_bands(time: Any, v_desired: Any, v_command: Any, v_measured: Any, phases: Any,
                compensation: Any = None, judged: str = TRACKING_ERROR) -> dict[str, Any]:
    """Both velocity errors of a run per phase (the module doc), per cable and per module:
    under :data:`TRACKING_ERROR` the bands of v − v_c, under :data:`DEVIATION` those of
    v − v_d (each as :func:`velocity_error_bands`), per cable under ``compensation`` the
    largest |ė| = |v_c − v_d| (mm/s) and |e| (``compensation``, mm; None if not given) of
    each phase. The phase keys themselves hold the ``judged`` error (what
    :func:`band_violations` checks). ``v_command`` None (a raw CAN log holds currents, not
    v_c): only the deviation, which is then judged; ``judged_error`` names it."""
    if judged not in ERROR_MEANINGS:
        raise InputError(f"the judged error is one of {', '.join(ERROR_MEANINGS)} "
                         f"(got {judged!r})")
    deviation = velocity_error_bands(time, v_desired, v_measured, phases)
    if v_command is None:
        tracking, judged = None, DEVIATION
    else:
        tracking = velocity_error_bands(time, v_command, v_measured, phases)
        v_d = _as_samples("the desired velocity", v_desired)
        v_c = _as_samples("the commanded velocity", v_command, v_d.shape)
        e = None if compensation is None else \
            _as_samples("the compensation", compensation, v_d.shape)
        codes = np.asarray(phases)
    both = {TRACKING_ERROR: tracking, DEVIATION: deviation}
    out: dict[str, Any] = {"judged_error": judged,
                           "errors": {k: ERROR_MEANINGS[k] for k, v in both.items()
                                      if v is not None}}
    for kind in ("cables", "modules"):
        entries = []
        for i, entry in enumerate(deviation[kind]):
            row = dict(both[judged][kind][i])
            row[TRACKING_ERROR] = None if tracking is None else \
                {p: tracking[kind][i][p] for p in MOVING_PHASES}
            row[DEVIATION] = {p: entry[p] for p in MOVING_PHASES}
            if kind == "cables":
                row["compensation"] = None if tracking is None else _cable_compensation(
                    v_c[:, i] - v_d[:, i], None if e is None else e[:, i], codes[:, i])
            entries.append(row)
        out[kind] = entries
    return out


def largest_errors(v_desired: Any, v_command: Any, v_measured: Any, moving: Any
                   ) -> dict[str, float]:
    """The largest |v − v_c| (``max_tracking_error_mm_s``) and |v − v_d|
    (``max_deviation_mm_s``) where ``moving`` ((n, cables) booleans), 0 where nothing moves:
    the two numbers a run prints beside its bands."""
    v_d = _as_samples("the desired velocity", v_desired)
    v = _as_samples("the measured velocity", v_measured, v_d.shape)
    v_c = _as_samples("the commanded velocity", v_command, v_d.shape)
    where = np.broadcast_to(np.asarray(moving, dtype=bool), v_d.shape)
    # a cable at a time (a one-hour log's temporaries); a NaN anywhere stays NaN
    largest = [(np.abs(v[m, c] - v_c[m, c]).max(), np.abs(v[m, c] - v_d[m, c]).max())
               for c in range(v_d.shape[1]) if (m := where[:, c]).any()]
    if not largest:
        return {"max_tracking_error_mm_s": 0.0, "max_deviation_mm_s": 0.0}
    tracking, deviation = np.max(largest, axis=0)
    return {"max_tracking_error_mm_s": float(tracking), "max_deviation_mm_s": float(deviation)}


def paper_bands_note(bands: dict[str, list[dict[str, Any]]]) -> str | None:
    """The note of a run whose errors leave the paper's bands (:func:`band_violations`), e.g.
    ``2 cable phases outside the paper's bands, e.g. cable 04 constant: …``; None inside them."""
    outside = band_violations(bands)
    return (f"{len(outside)} cable phase{'s' if len(outside) > 1 else ''} outside the paper's "
            f"bands, e.g. {outside[0]}") if outside else None


def band_violations(bands: dict[str, list[dict[str, Any]]],
                    limits_mm_s: dict[str, float] = PAPER_BANDS_MM_S) -> list[str]:
    """Where the errors of :func:`velocity_error_bands` leave the bands (default the paper's):
    one line per cable and phase, e.g. ``cable 04 constant: 0.012 mm/s outside ±0.01 mm/s``
    (``cable 04 constant: tracking error v − v_c 0.012 mm/s …`` when the bands name their
    ``judged_error``, as those of :func:`error_bands` do)."""
    out = []
    name = ERROR_NAMES.get(bands.get("judged_error", ""), "")
    name = f"{name} " if name else ""
    for cable in bands["cables"]:
        for phase, band in limits_mm_s.items():
            s = cable[phase]
            if s["samples"] and max(-s["min_mm_s"], s["max_mm_s"]) > band:
                worst = s["max_mm_s"] if s["max_mm_s"] >= -s["min_mm_s"] else s["min_mm_s"]
                out.append(f"cable {cable['cable']:02d} {phase}: {name}{worst:.3g} mm/s outside "
                           f"±{band:g} mm/s")
    return out
