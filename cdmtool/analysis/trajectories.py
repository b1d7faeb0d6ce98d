"""End-point trajectories recorded apart (run logs, a camera, a motion tracker) brought onto
common samples, and the stiffness of Eq. 38 between them (Section 5.3, Fig. 11); on arrays.

A loaded trajectory is compared with the reference (unloaded) one where both were recorded:
on the reference's samples within the time both cover, the loaded one interpolated linearly
onto them (the same samples when both come from the same tick clock, as the logs of
`sim stiffness` do). ΔD is the mean vertical error over the final stationary state, detected
(:func:`cdmtool.analysis.stiffness.settled_from` on both trajectories) or from a given time.
"""

from __future__ import annotations

import numpy as np

from cdmtool.analysis.stiffness import (
    VERTICAL,
    StiffnessResult,
    deflection,
    stiffness_experiment,
    stiffness_n_per_m,
)
from cdmtool.errors import InputError
from cdmtool.params import check_number


def common_samples(ref_time: object, reference: object, time: object, loaded: object,
                   what: str = "the loaded trajectory"
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time, reference, loaded) on the reference's samples within the time both trajectories
    cover, ``loaded`` interpolated onto them; InputError if they share fewer than 2 samples
    (they do not overlap in time)."""
    rt, rp = np.asarray(ref_time, dtype=float), np.asarray(reference, dtype=float)
    lt, lp = np.asarray(time, dtype=float), np.asarray(loaded, dtype=float)
    lo, hi = max(rt[0], lt[0]), min(rt[-1], lt[-1])
    keep = (rt >= lo) & (rt <= hi)
    if np.count_nonzero(keep) < 2:
        raise InputError(f"the reference ({rt[0]:g}…{rt[-1]:g} s) and {what} ({lt[0]:g}…"
                         f"{lt[-1]:g} s) do not overlap in time: no samples to compare")
    t = rt[keep]
    moved = np.column_stack([np.interp(t, lt, lp[:, k]) for k in range(lp.shape[1])])
    return t, rp[keep], moved


def stiffness_between(time: object, reference: object, loaded: object, force_n: float,
                      from_s: float | None = None) -> StiffnessResult:
    """Error and K = F/ΔD (Eq. 38) of ``loaded`` against ``reference`` (same samples):
    over the final stationary state detected on both, or from ``from_s`` (s) to the end."""
    if from_s is None:
        return stiffness_experiment(time, reference, loaded, force_n)
    t = np.asarray(time, dtype=float)
    at = check_number("--at", from_s, "s")
    if not t[0] <= at <= t[-1]:
        raise InputError(f"--at {at:g} s is outside the time both trajectories cover "
                         f"({t[0]:g}…{t[-1]:g} s)")
    start = int(np.searchsorted(t, at - 1e-9 * max(1.0, abs(at))))
    error = deflection(reference, loaded)
    final = float(np.mean(error[start:, VERTICAL]))
    return StiffnessResult(error[:, VERTICAL].copy(), error, start, float(t[start]), final,
                           float(force_n), stiffness_n_per_m(force_n, final))
