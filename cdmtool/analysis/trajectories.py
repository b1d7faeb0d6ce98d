"""End-point trajectories recorded apart (run logs, a camera, a motion tracker) brought onto
common samples, and the stiffness of Eq. 38 between them (Section 5.3, Fig. 11); on arrays.

A loaded trajectory is compared with the reference (unloaded) one where both were recorded:
on the reference's samples within the time both cover, the loaded one interpolated linearly
onto them (the same samples when both come from the same tick clock, as the logs of
`sim stiffness` do). ΔD is the mean vertical error over the final stationary state, detected
(:func:`cdmtool.analysis.stiffness.settled_from` on both trajectories) or from a given time.
"""

from __future__ import annotations

from typing import Any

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


def stiffness_results(reference: tuple[Any, Any], loaded: list[tuple[str, Any, Any]],
                      force_n: float, at: float | None) -> list[tuple[str, Any, Any]]:
    """(name, time, StiffnessResult) of each loaded trajectory (name, time, points) against
    ``reference`` (time, points)."""
    out = []
    for name, time, points in loaded:
        t, ref, moved = common_samples(*reference, time, points, f"loaded trajectory {name}")
        try:
            out.append((name, t, stiffness_between(t, ref, moved, force_n, at)))
        except InputError as e:
            raise InputError(f"loaded trajectory {name}: {e}") from None
    return out


STATIONARY_RULE = ("the final stationary state starts at the first sample after which both "
                   "end points stay within 0.1 mm of their mean over the last 0.2 s")


def stiffness_summary(reference: str, results, force_n: float, at: float | None
                      ) -> dict[str, Any]:
    return {
        "reference": reference,
        "force_n": force_n,
        "stationary": (f"from --at {at:g} s" if at is not None else STATIONARY_RULE),
        "loaded": [{"loaded": name, "delta_d_mm": r.final_error_mm, "force_n": r.force_n,
                    "stiffness_n_m": r.stiffness_n_m, "stationary_from_s": r.stationary_from_s}
                   for name, _, r in results],
    }
