"""The desired tension F_d of the impedance loop (ΔF = F_e − F_d, Eq. 29), from its sources.

F_d must be the tension of the *unloaded* arm: the compensation e = ΔF/K_d then answers the
load. In the paper's experiment the load hangs before the move, so a tare taken with the load on
would measure the loaded tensions, see ΔF ≈ 0 and hide the load. The sources:

* ``model`` — the static map's unloaded equilibrium tensions along the planned move
  (:func:`model_tensions`);
* ``tare`` — the mean of the measured tensions at rest before the move (taken by the runtime);
* a constant in N for every cable (:func:`constant_tensions`);
* ``log`` — the tensions measured in an unloaded run (:func:`log_tensions`).

Each gives an (n_ticks, 12) array; pure, no I/O (the run log is read by the caller).
"""

from __future__ import annotations

import numpy as np

from cdmtool.errors import InputError
from cdmtool.model.parameters import GRAVITY_M_S2, ArmParameters
from cdmtool.model.statics import static_equilibrium
from cdmtool.params import check_finite, check_integer, check_number

SOURCES = ("model", "tare", "constant", "log")
#: slider positions along the move at which the model's tensions are solved (then interpolated)
MODEL_POINTS = 11


def constant_tensions(value: float, n_ticks: int, n_cables: int) -> np.ndarray:
    """F_d = ``value`` N for every cable and tick."""
    f = check_number("desired tension", value, "N", minimum=0.0)
    return np.full((n_ticks, n_cables), f)


def model_tensions(arm: ArmParameters, slider_positions: np.ndarray, gravity: float = GRAVITY_M_S2,
                   points: int = MODEL_POINTS) -> np.ndarray:
    """The unloaded arm's equilibrium tensions (N) along slider positions X (mm, (n, 12)).

    The tensions of the static equilibrium (weights only, no load) are solved at ``points``
    positions equally spaced in the move's progress s ∈ [0, 1] — s the fraction of the way
    from the first row's positions to the last row's, measured on the cable that moves
    farthest — and interpolated linearly in s for every row. Moves planned with phase or time
    synchronization keep all cables at one progress, so the tensions between the points are
    those of the same path.
    """
    x = check_finite(slider_positions, lambda i: f"slider position of row {i[0]}")
    points = check_integer("points", points, minimum=2)
    start, end = x[0], x[-1]
    travel = end - start
    lead = int(np.argmax(np.abs(travel)))
    if abs(travel[lead]) > 0:
        progress = np.clip((x[:, lead] - start[lead]) / travel[lead], 0.0, 1.0)
    else:
        progress = np.zeros(x.shape[0])
    knots = np.linspace(0.0, 1.0, points if abs(travel[lead]) > 0 else 1)
    tensions = np.empty((knots.size, x.shape[1]))
    q = None
    for i, s in enumerate(knots):
        eq = static_equilibrium(arm, start + s * travel, 0.0, gravity, q_start=q)
        tensions[i] = eq.tensions
        q = eq.joints
    if knots.size == 1:
        return np.broadcast_to(tensions[0], x.shape).copy()
    return np.stack([np.interp(progress, knots, tensions[:, c]) for c in range(x.shape[1])],
                    axis=1)


def log_tensions(log_time: np.ndarray, log_tension: np.ndarray, log_move_start_s: float,
                 time: np.ndarray, move_start_s: float, n_cables: int) -> np.ndarray:
    """F_d from an unloaded run's measured tensions (N, (m, cables)) at its tick times (s),
    aligned on the start of the move (``log_move_start_s`` in that run, ``move_start_s`` in
    this one) and interpolated at this run's ``time``. Refuses a log of another cable count or
    one that does not cover this run."""
    tension = np.asarray(log_tension, dtype=float)
    if tension.ndim != 2 or tension.shape[1] != n_cables:
        got = tension.shape[1] if tension.ndim == 2 else 0
        raise InputError(f"the desired-tension log has {got} cables, the arm {n_cables}")
    shifted = np.asarray(log_time, dtype=float) - log_move_start_s
    wanted = np.asarray(time, dtype=float) - move_start_s
    if shifted.size < 2 or shifted[0] > wanted[0] + 1e-9 or shifted[-1] < wanted[-1] - 1e-9:
        have = shifted[-1] - shifted[0] if shifted.size else 0.0
        raise InputError(
            f"the desired-tension log covers {have:.3f} s ({shifted[0] if shifted.size else 0:.3f}"
            f"…{shifted[-1] if shifted.size else 0:.3f} s from its move's start), this run needs "
            f"{wanted[0]:.3f}…{wanted[-1]:.3f} s: record an unloaded run of the same profile "
            "and settle time")
    check_finite(tension, lambda i: f"tension of cable {i[1] + 1:02d} in the log")
    return np.stack([np.interp(wanted, shifted, tension[:, c]) for c in range(n_cables)], axis=1)
