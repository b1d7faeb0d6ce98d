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

Errors are measured − desired velocity (mm/s). A module m holds cables 3m−2 … 3m.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cdmtool.errors import InputError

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

CABLES_PER_MODULE = 3


def _as_samples(name: str, values: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if a.ndim != 2 or (shape is not None and a.shape != shape):
        want = "(samples, cables)" if shape is None else f"{shape}"
        raise InputError(f"{name} must have shape {want} (got {a.shape})")
    return a


def motion_phases(v_desired: Any, a_desired: Any, limits: Any) -> np.ndarray:
    """The motion phase of every sample of every cable, shape (n, cables), codes
    :data:`REST`, :data:`ACCELERATION`, :data:`CONSTANT`, :data:`DECELERATION` (names in
    :data:`PHASES`; the rule in the module doc); ``limits`` gives v_max and a_max (mm/s,
    mm/s²) for the tolerances."""
    v = _as_samples("the desired velocity", v_desired)
    a = _as_samples("the desired acceleration", a_desired, v.shape)
    moving = np.abs(v) > ZERO_TOLERANCE * limits.v_max
    flat = moving & (np.abs(a) <= ZERO_TOLERANCE * limits.a_max)
    before = np.zeros_like(flat)
    before[1:] = flat[:-1]
    after = np.zeros_like(flat)
    after[:-1] = flat[1:]
    cruise = flat & (before | after)
    # a move starts where the velocity leaves zero or changes sign
    sign = np.sign(v) * moving
    previous = np.vstack([np.zeros((1, v.shape[1])), sign[:-1]])
    starts = moving & (sign != previous)
    # its acceleration ends at the first cruise sample or where the speed falls (a·v < 0,
    # after the peak), never on its first sample
    ends = moving & ~starts & (cruise | (~flat & (a * v < 0)))
    count = np.cumsum(ends, axis=0)
    # the count of ends before each move's start, carried along the move (count never falls)
    at_start = np.maximum.accumulate(np.where(starts, count - ends, -1), axis=0)
    accelerating = moving & (count - np.maximum(at_start, 0) == 0)
    phases = np.full(v.shape, REST, dtype=np.int8)
    phases[moving] = DECELERATION
    phases[moving & cruise] = CONSTANT
    phases[accelerating] = ACCELERATION
    return phases


def _stats(error: np.ndarray, time: np.ndarray, where: np.ndarray) -> dict[str, Any]:
    """min, max, RMS (mm/s), count, first and last time (s) of ``error`` where ``where``;
    None for an empty phase."""
    e = error[where]
    if e.size == 0:
        return {"min_mm_s": None, "max_mm_s": None, "rms_mm_s": None, "samples": 0,
                "start_s": None, "end_s": None}
    t = np.broadcast_to(time[:, None], where.shape)[where]
    return {"min_mm_s": float(e.min()), "max_mm_s": float(e.max()),
            "rms_mm_s": float(np.sqrt(np.mean(e * e))), "samples": int(e.size),
            "start_s": float(t.min()), "end_s": float(t.max())}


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
    codes = _as_samples("the phases", phases, v_d.shape).astype(int)
    error = v_m - v_d
    by_phase = {name: codes == PHASES.index(name) for name in MOVING_PHASES}
    n_cables = v_d.shape[1]
    cables = [{"cable": c + 1,
               **{name: _stats(error[:, c:c + 1], t, mask[:, c:c + 1])
                  for name, mask in by_phase.items()}}
              for c in range(n_cables)]
    modules = []
    for first in range(0, n_cables, CABLES_PER_MODULE):
        block = slice(first, min(first + CABLES_PER_MODULE, n_cables))
        modules.append({"module": first // CABLES_PER_MODULE + 1,
                        "cables": list(range(block.start + 1, block.stop + 1)),
                        **{name: _stats(error[:, block], t, mask[:, block])
                           for name, mask in by_phase.items()}})
    return {"cables": cables, "modules": modules}


def band_violations(bands: dict[str, list[dict[str, Any]]],
                    limits_mm_s: dict[str, float] = PAPER_BANDS_MM_S) -> list[str]:
    """Where the errors of :func:`velocity_error_bands` leave the bands (default the paper's):
    one line per cable and phase, e.g. ``cable 04 constant: 0.012 mm/s outside ±0.01 mm/s``."""
    out = []
    for cable in bands["cables"]:
        for phase, band in limits_mm_s.items():
            s = cable[phase]
            if s["samples"] and max(-s["min_mm_s"], s["max_mm_s"]) > band:
                worst = s["max_mm_s"] if s["max_mm_s"] >= -s["min_mm_s"] else s["min_mm_s"]
                out.append(f"cable {cable['cable']:02d} {phase}: {worst:.3g} mm/s outside "
                           f"±{band:g} mm/s")
    return out
