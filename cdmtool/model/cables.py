"""The cable model: joint ↔ cable ↔ motor, both ways (Section 2, Eq. 35).

Cable c (1..12) belongs to module m = ⌈c/3⌉, runs through universal joints 1..m and is
anchored on the disc after joint m. Across each joint it crosses it runs straight from its
hole on the disc before the joint to the same-angle hole on the disc after it, so its length is

    l_c(q) = routing + (m − 1)·(L − 2e) + Σ_{u ≤ m} |D_{u,c}(q) − P_{u,c}(q)|

(exact in both angles of each joint; l_c(0) = routing + (m − 1)(L − 2e) + 2·m·e).

The slider position X_c (mm) is positive when the slider pulls the cable in, and the tension is
T_c = max(0, T_pre + k_c·(l_c(q) − l_c(0) + X_c)), k_c = EA/l_c(0). The sliders that keep the
pretension at pose q are therefore X(q) = l(0) − l(q) (the kinematic map; the sliders that make
q the arm's *equilibrium* under gravity are :func:`cdmtool.model.poses.holding_slider_positions`).
A motor turns X = s_c·θ_M/(2π)·l_s (Eq. 35, θ_M the gearbox output angle, s_c the cable's
direction sign).

Lengths, Jacobians, slider positions and displacements accept one pose (8,) or a batch (n, 8)
and answer in kind; the motor maps accept (12,) or (n, 12).
"""

from __future__ import annotations

import numpy as np

from cdmtool.errors import InputError, ModelError
from cdmtool.model import engine
from cdmtool.model.ik import damped_least_squares
from cdmtool.model.kinematics import as_joints
from cdmtool.model.parameters import (
    CABLES_PER_MODULE,
    N_CABLES,
    N_JOINTS,
    ArmParameters,
)
from cdmtool.params import check_finite


def as_cable_values(x: object, what: str) -> np.ndarray:
    """Per-cable values as a finite float array of shape (12,) or (n, 12), or InputError."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 0 or a.ndim > 2 or a.shape[-1] != N_CABLES:
        raise InputError(f"give {N_CABLES} {what} values, one per cable (got shape {a.shape})")
    check_finite(a.reshape(-1, N_CABLES), lambda i: f"{what} of cable {i[1] + 1:02d}")
    return a


def cable_lengths_and_jacobian(q: object, arm: ArmParameters) -> tuple[np.ndarray, np.ndarray]:
    """Cable lengths l(q) (mm) and their exact Jacobian ∂l/∂q (mm/rad).

    Shapes (12,), (12, 8) for one pose, (n, 12), (n, 12, 8) for a batch. Any finite angles are
    accepted (equilibria may lie outside the joint limits).
    """
    qs = as_joints(q, batch=True)
    rows = np.ascontiguousarray(qs.reshape(-1, N_JOINTS))
    lengths = np.empty((rows.shape[0], N_CABLES))
    jac = np.empty((rows.shape[0], N_CABLES, N_JOINTS))
    engine.kernels().cables_batch(rows, arm.kernel_arrays, lengths, jac)
    engine.check_finite_result("cable length or Jacobian", lengths, jac)
    if qs.ndim == 1:
        return lengths[0], jac[0]
    return lengths, jac


def cable_lengths(q: object, arm: ArmParameters) -> np.ndarray:
    """Cable lengths l(q) in mm, from slider to anchor: (12,) or (n, 12)."""
    return cable_lengths_and_jacobian(q, arm)[0]


def cable_jacobian(q: object, arm: ArmParameters) -> np.ndarray:
    """∂l/∂q in mm/rad (analytic): (12, 8) or (n, 12, 8). Joint torques of tensions T are −Jᵀ·T."""
    return cable_lengths_and_jacobian(q, arm)[1]


def straight_cable_lengths(arm: ArmParameters) -> np.ndarray:
    """l(0): cable lengths of the straight arm (mm), (12,)."""
    return arm.arrays.cable_straight.copy()


def cable_stiffness(arm: ArmParameters) -> np.ndarray:
    """Axial stiffness k_c = EA / l_c(0) of each cable (N/mm), (12,)."""
    return arm.arrays.cable_stiffness.copy()


def cable_tensions(q: object, slider_mm: object, arm: ArmParameters) -> np.ndarray:
    """Tensions (N), (12,), at pose q with the sliders at X:
    T_c = max(0, T_pre + k_c·(l_c(q) − l_c(0) + X_c))."""
    joints = as_joints(q)
    x = as_cable_values(slider_mm, "slider position")
    if x.ndim != 1:
        raise InputError("give one set of 12 slider positions")
    tension, grad = np.empty(N_CABLES), np.empty(N_JOINTS)
    engine.kernels().potential(joints, x, arm.kernel_arrays, np.zeros(len(arm.link_masses)),
                               np.zeros(3), tension, grad)
    engine.check_finite_result("cable tension", tension)
    return tension


def cable_joint_torques(q: object, slider_mm: object, arm: ArmParameters) -> np.ndarray:
    """Joint torques (N·mm) the cable tensions exert at pose q: τ = −Jᵀ·T (virtual work), (8,)."""
    return -cable_jacobian(q, arm).T @ cable_tensions(q, slider_mm, arm)


def slider_positions(q: object, arm: ArmParameters) -> np.ndarray:
    """Slider positions X(q) = l(0) − l(q) (mm) that keep every cable at the pretension at pose
    q: the kinematic map, as for rigid links on rigid cables.

    q is a commanded pose: it must be within the joint limits (InputError otherwise).
    """
    as_joints(q, arm, batch=True)
    return arm.arrays.cable_straight - cable_lengths(q, arm)


def cable_displacements(q: object, arm: ArmParameters, q_from: object = None) -> np.ndarray:
    """Slider travel X(q) − X(q_from) (mm) that takes the arm from q_from (default straight) to q
    keeping the cables' tension; positive pulls a cable in."""
    x = slider_positions(q, arm)
    return x if q_from is None else x - slider_positions(q_from, arm)


def joints_from_cable_lengths(lengths_mm: object, arm: ArmParameters, q_start: object = None,
                              tolerance_mm: float = 1e-3) -> np.ndarray:
    """The pose within the joint limits whose cable lengths are closest (least squares) to the
    given ones, (8,) rad.

    Module by module, universal joint m's two angles are fitted to module m's three cables
    (their lengths depend on no joint beyond m), then all 8 joints to all 12 lengths; each fit
    is Levenberg–Marquardt on the exact lengths (:func:`~cdmtool.model.ik.damped_least_squares`),
    from q_start (default straight). 12 lengths over-determine 8 joints: lengths that no pose
    has (RMS misfit above ``tolerance_mm``) raise :class:`ModelError` naming the worst cable.
    """
    target = as_cable_values(lengths_mm, "cable length")
    if target.ndim != 1:
        raise InputError("give one set of 12 cable lengths")
    limit = arm.joint_limits
    q = np.zeros(N_JOINTS) if q_start is None else as_joints(q_start, arm).copy()
    tolerance = 1e-9 * N_CABLES ** 0.5
    for m in range(N_CABLES // CABLES_PER_MODULE):
        rows, cols = slice(3 * m, 3 * m + 3), slice(2 * m, 2 * m + 2)

        def module_residual(pair: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            q[cols] = pair
            lengths, jac = cable_lengths_and_jacobian(q, arm)
            return lengths[rows] - target[rows], jac[rows, cols]

        q[cols] = damped_least_squares(module_residual, q[cols].copy(), -limit[cols],
                                       limit[cols], tolerance=tolerance).joints

    def residual(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lengths, jac = cable_lengths_and_jacobian(joints, arm)
        return lengths - target, jac

    fit = damped_least_squares(residual, q, -limit, limit, tolerance=tolerance)
    rms = float(np.sqrt(np.mean(fit.residual ** 2)))
    if not rms <= tolerance_mm:
        worst = int(np.argmax(np.abs(fit.residual)))
        raise ModelError(f"no pose within the joint limits has these cable lengths: the best fit "
                         f"is off by {rms:.3g} mm RMS (cable {worst + 1:02d} by "
                         f"{fit.residual[worst]:+.3g} mm)")
    return fit.joints


def joints_from_slider_positions(slider_mm: object, arm: ArmParameters, q_start: object = None,
                                 tolerance_mm: float = 1e-3) -> np.ndarray:
    """The pose that slider positions X hold with rigid cables at the pretension (the inverse of
    :func:`slider_positions`): l(q) = l(0) − X; see :func:`joints_from_cable_lengths`."""
    x = as_cable_values(slider_mm, "slider position")
    return joints_from_cable_lengths(arm.arrays.cable_straight - x, arm, q_start, tolerance_mm)
