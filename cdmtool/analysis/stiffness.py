"""The stiffness experiment of Section 5.3 on recorded end-point trajectories (Eq. 38).

Trajectory 1 is the arm's move unloaded, trajectory 2 (or 3) the same move with a load at the
end; both are sampled at the same times. The error is trajectory 1 minus the loaded one, in its
vertical component (the load hangs along −z, so a sagging end gives a positive error), over
time and at the final stationary state, where the stiffness is K = F/ΔD (Eq. 38).

The final stationary state of a trajectory begins at the first sample from which the end point
stays within ``tolerance_mm`` (default 0.1 mm) of where it finally rests, its mean over the
last ``window_s`` (default 0.2 s), until the end: the settling time of a step response. A band
rather than a speed threshold, so that a small lightly damped ringing around the final pose
(the loaded arm's link modes, a few hundredths of a mm at a few Hz) counts as at rest. The error there is the mean over the samples
where both trajectories are stationary.

Pure: arrays in, numbers out; no I/O.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cdmtool.errors import InputError
from cdmtool.params import check_finite, check_number

#: default band around the final rest position (mm)
SETTLED_TOLERANCE_MM = 0.1
#: default window at the end over which the rest position is averaged, and the shortest
#: stationary state (s)
SETTLED_WINDOW_S = 0.2
#: the vertical axis of the base frame (+z up)
VERTICAL = 2


def _trajectory(time: np.ndarray, points: object, what: str) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] != time.size:
        raise InputError(f"{what}: give {time.size} end points of 3 coordinates (got an array "
                         f"of shape {p.shape})")
    check_finite(p, lambda i: f"{what} at sample {i[0]}")
    return p


def _times(time: object) -> np.ndarray:
    t = np.asarray(time, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise InputError("give at least 2 sample times")
    check_finite(t, lambda i: f"time of sample {i[0]}")
    if np.any(np.diff(t) <= 0.0):
        raise InputError("the sample times must increase")
    return t


def settled_from(time: object, points: object, tolerance_mm: float = SETTLED_TOLERANCE_MM,
                 window_s: float = SETTLED_WINDOW_S, what: str = "end point") -> int:
    """Index of the first sample of the final stationary state: from it to the end the end
    point stays within ``tolerance_mm`` of its mean over the last ``window_s``.
    :class:`InputError` if it does not stay there for ``window_s`` (it had not come to rest)."""
    tol = check_number("settling tolerance", tolerance_mm, "mm", minimum=0.0, exclusive=True)
    window = check_number("settling window", window_s, "s", minimum=0.0)
    t = _times(time)
    p = _trajectory(t, points, what)
    rest = p[t >= t[-1] - window].mean(axis=0)
    outside = np.flatnonzero(np.linalg.norm(p - rest, axis=1) > tol)
    start = int(outside[-1]) + 1 if outside.size else 0
    if start >= t.size or t[-1] - t[start] < window:
        held = 0.0 if start >= t.size else t[-1] - t[start]
        raise InputError(f"the {what} is not at rest at the end: it stays within {tol:g} mm "
                         f"of its final position only for the last {held:.3g} s, less than "
                         f"{window:g} s")
    return start


def deflection(reference: object, loaded: object) -> np.ndarray:
    """ΔD = reference − loaded end point (mm), sample by sample, (n, 3)."""
    a, b = np.asarray(reference, dtype=float), np.asarray(loaded, dtype=float)
    if a.shape != b.shape:
        raise InputError(f"the trajectories differ in shape: {a.shape} and {b.shape} (give the "
                         "same samples of both)")
    return a - b


def stiffness_n_per_m(force_n: float, deflection_mm: float) -> float:
    """K = F/ΔD (Eq. 38) in N/m, F in N and ΔD in mm; ΔD must be > 0 (the end gave way)."""
    force = check_number("force", force_n, "N", minimum=0.0, exclusive=True)
    moved = check_number("deflection", deflection_mm, "mm")
    if moved <= 0.0:
        raise InputError(f"the end did not give way under the load (ΔD = {moved:.3g} mm): "
                         "K = F/ΔD is undefined")
    return 1000.0 * force / moved


@dataclasses.dataclass(frozen=True)
class StiffnessResult:
    """Error of a loaded trajectory against the unloaded one, and K = F/ΔD (Eq. 38)."""

    #: vertical error reference − loaded over time (mm), (n,)
    error_mm: np.ndarray
    #: full error reference − loaded over time (mm), (n, 3)
    error_xyz_mm: np.ndarray
    #: index and time of the first sample where both trajectories are stationary
    stationary_index: int
    stationary_from_s: float
    #: mean vertical error over the final stationary state (mm): ΔD of Eq. 38
    final_error_mm: float
    #: the force of the load (N)
    force_n: float
    #: K = F/ΔD (N/m)
    stiffness_n_m: float


def stiffness_experiment(time: object, reference: object, loaded: object, force_n: float,
                         tolerance_mm: float = SETTLED_TOLERANCE_MM,
                         window_s: float = SETTLED_WINDOW_S) -> StiffnessResult:
    """Error and stiffness of a loaded trajectory against the unloaded ``reference``
    (end points in mm, (n, 3), at the same ``time``), the load's force ``force_n`` (N)."""
    t = _times(time)
    ref = _trajectory(t, reference, "reference trajectory")
    load = _trajectory(t, loaded, "loaded trajectory")
    start = max(settled_from(t, ref, tolerance_mm, window_s, "reference trajectory"),
                settled_from(t, load, tolerance_mm, window_s, "loaded trajectory"))
    error = deflection(ref, load)
    final = float(np.mean(error[start:, VERTICAL]))
    return StiffnessResult(error[:, VERTICAL].copy(), error, start, float(t[start]), final,
                           float(force_n), stiffness_n_per_m(force_n, final))
