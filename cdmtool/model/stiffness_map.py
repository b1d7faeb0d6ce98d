"""The arm's variable stiffness (the paper's title, Section 5): the end point's Cartesian
stiffness over poses, internal tension and impedance, and the internal tension that sets it.

At a pose q the arm rests under its cables' tensions T (N, (12,)). The joint stiffness is the
Hessian of the potential energy (:mod:`cdmtool.model.statics`),

    K_q = Σ_c k_c·∇l_c·∇l_cᵀ + Σ_c T_c·∂²l_c/∂q² + (the links' weight),

a cables' part, which impedance control scales by β at rest (each cable k → β·k,
:mod:`cdmtool.model.experiments`), and a geometric part linear in the tensions. The end point
moves by C·F under a small extra force F, C = J_p·K_q⁻¹·J_pᵀ (mm/N); K_x = C⁻¹ is the
Cartesian stiffness, and the stiffness along a unit direction d is K_d = 1/(dᵀ·C·d): the force
along d per mm the end gives way along d, Eq. 38's K = F/ΔD for a small F.

**Internal tension.** 12 cables over 8 joints: the cable Jacobian ∂l/∂q (12×8) has a
4-dimensional left null space N (Jᵀ·N = 0). Tensions T + N·z change no joint torque, so the arm
stays at q, while K_q's geometric part changes: sliders moved by ΔX = N·z/k at rest (each cable
stretched by its own k) change the stiffness without moving the arm. K_q is affine in z, and
the compliance dᵀ·J_p·K_q(z)⁻¹·J_pᵀ·d convex in z where K_q(z) is positive definite
(a matrix inverse is operator-convex): the stiffest setting is a convex problem, and the set
of z within the tension limits, the slider travel and a stable arm is convex, so every
stiffness between the softest and the stiffest is reached on the straight segment from z = 0
to either (:func:`internal_tension_for_stiffness`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from cdmtool.errors import InputError, ModelError
from cdmtool.model.cables import cable_lengths_and_jacobian
from cdmtool.model.experiments import arm_with_tensions
from cdmtool.model.parameters import GRAVITY_M_S2, N_CABLES, N_JOINTS, ArmParameters
from cdmtool.model.poses import holding_slider_positions
from cdmtool.model.statics import Potential, end_jacobian
from cdmtool.params import check_finite, check_number

#: the softest setting keeps K_q's smallest eigenvalue at this fraction of its value with the
#: pose's own tensions: an arm on the verge of buckling is no stiffness setting
STABILITY_FLOOR = 0.1
#: the straight segment's search tolerance, relative to the requested stiffness
_RTOL = 1e-9


def unit_direction(direction: object) -> np.ndarray:
    """``direction`` (3 numbers, base frame) scaled to length 1; :class:`InputError` if zero."""
    d = check_finite(direction, lambda i: f"direction component {i[0] + 1}")
    if d.shape != (3,):
        raise InputError(f"a direction is 3 numbers (got {d.size})")
    norm = float(np.linalg.norm(d))
    if not norm > 0.0:
        raise InputError("the direction must not be zero")
    return d / norm


def cable_stiffness_under_impedance(arm: ArmParameters, stiffening: float) -> np.ndarray:
    """Each cable's stiffness at rest (N/mm): k = EA/ℓ without impedance (β = 1), β·k with it
    (K_d = k·β/(β − 1))."""
    beta = check_number("stiffening", stiffening, "", minimum=1.0)
    return beta * arm.arrays.cable_stiffness


def joint_stiffness(arm: ArmParameters, q: np.ndarray, tensions: np.ndarray,
                    cable_stiffness: np.ndarray, gravity: float) -> np.ndarray:
    """K_q = ∂²V/∂q² (N·mm/rad², (8, 8)) at pose q with ``tensions`` on cables of stiffness
    ``cable_stiffness``, unloaded (the statics' own Hessian)."""
    stiff_arm, sliders = arm_with_tensions(arm, q, tensions, cable_stiffness)
    potential = Potential(stiff_arm, sliders, np.zeros(3), float(gravity))
    return potential.with_hessian(np.ascontiguousarray(q, dtype=float))[2]


@dataclasses.dataclass(frozen=True)
class StiffnessPoint:
    """The end point's stiffness at one pose, internal tension and stiffening (N, mm, rad)."""

    joints: np.ndarray
    #: the arm's pretension (N) the pose is held from (its sliders: the static map)
    pretension: float
    #: β: each cable β times stiffer at rest (1: impedance off)
    stiffening: float
    tensions: np.ndarray
    slider_positions: np.ndarray
    joint_stiffness: np.ndarray
    #: C = J_p·K_q⁻¹·J_pᵀ (mm/N), (3, 3)
    compliance: np.ndarray
    #: the unit direction the stiffness along is given for
    direction: np.ndarray

    @property
    def stable(self) -> bool:
        """Whether the pose is a stable equilibrium (K_q positive definite)."""
        return bool(np.linalg.eigvalsh(self.joint_stiffness)[0] > 0.0)

    @property
    def along_direction_n_per_mm(self) -> float:
        """1/(dᵀ·C·d) (N/mm): the force along d per mm the end gives way along d."""
        c = float(self.direction @ self.compliance @ self.direction)
        return math.inf if c <= 0.0 else 1.0 / c

    @property
    def principal_stiffness(self) -> tuple[np.ndarray, np.ndarray]:
        """The eigenvalues of K_x (N/mm, (3,), ascending; inf along a direction the end cannot
        move in to first order) and its eigenvectors (columns)."""
        lam, vec = np.linalg.eigh(0.5 * (self.compliance + self.compliance.T))
        order = np.argsort(-lam)
        lam, vec = lam[order], vec[:, order]
        tiny = 1e-12 * max(float(lam[0]), 1e-300)
        with np.errstate(divide="ignore"):
            return np.where(lam > tiny, 1.0 / np.maximum(lam, tiny), np.inf), vec

    @property
    def cartesian_stiffness(self) -> np.ndarray | None:
        """K_x = C⁻¹ (N/mm, (3, 3)), None where C is singular (infinitely stiff along some
        direction)."""
        if np.linalg.cond(self.compliance) > 1e12:
            return None
        return np.linalg.inv(self.compliance)


def stiffness_at(arm: ArmParameters, q: object, tensions: object, stiffening: float = 1.0,
                 direction: object = (0.0, 0.0, -1.0), gravity: float = GRAVITY_M_S2
                 ) -> StiffnessPoint:
    """The end point's stiffness at pose q (rad) with ``tensions`` (N, every cable > 0) on
    its cables, impedance stiffening β (1: off)."""
    joints = np.ascontiguousarray(np.asarray(q, dtype=float))
    t = np.asarray(tensions, dtype=float)
    if t.min() <= 0.0:
        raise ModelError(f"cable {int(np.argmin(t)) + 1:02d} is slack: the stiffness with a "
                         "slack cable depends on which way the end is pushed")
    k = cable_stiffness_under_impedance(arm, stiffening)
    k_q = joint_stiffness(arm, joints, t, k, gravity)
    jac = end_jacobian(joints, arm)
    try:
        compliance = jac @ np.linalg.solve(k_q, jac.T)
    except np.linalg.LinAlgError:
        raise ModelError("the joint stiffness is singular at this pose: the arm is free to "
                         "move along some direction") from None
    sliders = arm_with_tensions(arm, joints, t)[1]
    return StiffnessPoint(joints, float(arm.pretension), float(stiffening), t, sliders, k_q,
                          compliance, unit_direction(direction))


def held_tensions(arm: ArmParameters, q: np.ndarray, gravity: float) -> tuple[np.ndarray,
                                                                                np.ndarray]:
    """The sliders (mm) that hold pose q unloaded (the static map) and the tensions (N) they
    put on the cables there."""
    sliders = holding_slider_positions(arm, q, gravity=gravity)
    lengths = cable_lengths_and_jacobian(q, arm)[0]
    a = arm.arrays
    return sliders, a.pretension + a.cable_stiffness * (lengths - a.cable_straight + sliders)


def stiffness_map(arm: ArmParameters, poses: object, pretensions: object, stiffenings: object,
                  direction: object = (0.0, 0.0, -1.0), gravity: float = GRAVITY_M_S2,
                  checkpoint: Callable[[], None] = lambda: None
                  ) -> list[StiffnessPoint | str]:
    """The end point's stiffness over poses (rad, (n, 8)) × pretensions (N: ``arm.pretension``,
    each pose then held by the static map) × stiffenings β, in that nesting order; a point
    the arm cannot hold (no tensions within the limits, or buckled) is the reason why.
    ``checkpoint()`` is called before each pose and pretension (the caller's safe point)."""
    out: list[StiffnessPoint | str] = []
    for q in np.atleast_2d(np.asarray(poses, dtype=float)):
        for pre in np.atleast_1d(np.asarray(pretensions, dtype=float)):
            checkpoint()
            check_number("pretension", float(pre), "N", minimum=0.0)
            try:
                tensioned = dataclasses.replace(arm, pretension=float(pre))
            except InputError as e:
                out.extend([str(e)] * len(np.atleast_1d(stiffenings)))
                continue
            try:
                _, tensions = held_tensions(tensioned, q, gravity)
            except ModelError as e:
                out.extend([str(e)] * len(np.atleast_1d(stiffenings)))
                continue
            for beta in np.atleast_1d(np.asarray(stiffenings, dtype=float)):
                try:
                    point = stiffness_at(tensioned, q, tensions, float(beta), direction, gravity)
                except ModelError as e:
                    out.append(str(e))
                    continue
                out.append(point if point.stable else
                           "the pose is no stable equilibrium at this pretension: the arm "
                           "buckles (the joint stiffness has a negative eigenvalue)")
    return out


def tension_null_space(arm: ArmParameters, q: object) -> np.ndarray:
    """An orthonormal basis N (12×4) of the tensions that exert no joint torque at pose q:
    Jᵀ·N = 0, J = ∂l/∂q the cable Jacobian (12×8)."""
    jac = cable_lengths_and_jacobian(q, arm)[1]
    u, s, _ = np.linalg.svd(jac)
    if s[-1] < 1e-9 * s[0]:
        raise ModelError("the cable Jacobian loses rank at this pose: the cables do not "
                         "control every joint")
    return u[:, N_JOINTS:]


@dataclasses.dataclass(frozen=True)
class InternalTension:
    """The internal tension that sets the end point's stiffness along a direction at a pose."""

    joints: np.ndarray
    direction: np.ndarray
    stiffening: float
    #: the tensions that hold the pose (the static map) and the tensions that set the stiffness
    base_tensions: np.ndarray
    tensions: np.ndarray
    #: the null space N (12×4) and the internal tension's coordinates z in it (N)
    null_space: np.ndarray
    internal: np.ndarray
    #: the stiffness along the direction (N/mm): with the base tensions, requested, reached
    base_stiffness: float
    target_stiffness: float
    stiffness: float
    #: the softest and stiffest reachable (N/mm)
    reachable: tuple[float, float]
    #: the sliders that hold the pose and the slider moves at rest that add the tension (mm)
    base_sliders: np.ndarray
    slider_moves: np.ndarray


class _TensionProblem:
    """K_q(z) = K₀ + Σ z_i·G_i at a pose, the stiffness along d, and the feasible set of z."""

    def __init__(self, arm: ArmParameters, q: np.ndarray, direction: np.ndarray,
                 stiffening: float, gravity: float, min_tension: float):
        self.arm = arm
        self.sliders, self.base = held_tensions(arm, q, gravity)
        self.null = tension_null_space(arm, q)
        k = cable_stiffness_under_impedance(arm, stiffening)
        self.k0 = joint_stiffness(arm, q, self.base, k, gravity)
        # K_q is affine in the tensions: its change per newton along each null-space direction
        # (a step that leaves every cable taut: |N| ≤ 1)
        step = 0.5 * float(self.base.min())
        self.g = np.stack([(joint_stiffness(arm, q, self.base + step * n, k, gravity)
                            - self.k0) / step for n in self.null.T])
        self.jac_v = end_jacobian(q, arm).T @ direction
        real_k = arm.arrays.cable_stiffness
        travel = arm.slider_travel
        # A z ≤ b: min_tension ≤ T + N z ≤ max_tension, |X + N z / k| ≤ travel
        per_mm = self.null / real_k[:, None]
        self.a = np.concatenate([-self.null, self.null, per_mm, -per_mm])
        self.b = np.concatenate([self.base - min_tension, arm.max_tension - self.base,
                                 travel - self.sliders, travel + self.sliders])
        if (self.b < 0).any():
            raise ModelError("the tensions that hold this pose are already outside the limits "
                             f"({min_tension:g}–{arm.max_tension:g} N, ±{travel:g} mm of "
                             "slider travel)")
        self.floor = STABILITY_FLOOR * float(np.linalg.eigvalsh(self.k0)[0])
        if self.floor <= 0.0:
            raise ModelError("the pose is no stable equilibrium with the tensions that hold it: "
                             "the arm buckles")

    def k_q(self, z: np.ndarray) -> np.ndarray:
        return self.k0 + np.tensordot(z, self.g, axes=1)

    def compliance(self, z: np.ndarray) -> tuple[float, np.ndarray]:
        """dᵀ J_p K_q(z)⁻¹ J_pᵀ d (mm/N) and its gradient in z."""
        w = np.linalg.solve(self.k_q(z), self.jac_v)
        return float(self.jac_v @ w), -np.einsum("i,kij,j->k", w, self.g, w)

    def stiffness(self, z: np.ndarray) -> float:
        return 1.0 / self.compliance(z)[0]

    def extreme(self, stiffest: bool) -> np.ndarray:
        """z of the stiffest (min compliance, convex) or softest (max compliance) setting."""
        from scipy.optimize import minimize  # slow to import: only the inverse needs it

        sign = 1.0 if stiffest else -1.0
        constraints = [
            {"type": "ineq", "fun": lambda z: self.b - self.a @ z, "jac": lambda z: -self.a},
            {"type": "ineq", "fun": lambda z: np.linalg.eigvalsh(self.k_q(z))[0] - self.floor},
        ]

        def objective(z):
            c, grad = self.compliance(z)
            return sign * c, sign * grad

        scale = float(np.min(self.b[: 2 * N_CABLES])) or 1.0
        starts = [np.zeros(self.null.shape[1])]
        if not stiffest:  # a concave maximum sits on the boundary: start from several sides
            starts += [s * scale * e for e in np.eye(self.null.shape[1]) for s in (0.5, -0.5)]
        best = None
        for z0 in starts:
            if (self.a @ z0 > self.b).any():
                continue
            fit = minimize(objective, z0, jac=True, method="SLSQP", constraints=constraints,
                           options={"maxiter": 300, "ftol": 1e-12})
            z = fit.x
            if (self.a @ z > self.b + 1e-6).any() or \
                    np.linalg.eigvalsh(self.k_q(z))[0] < self.floor * (1 - 1e-6):
                continue
            if best is None or sign * self.compliance(z)[0] < sign * self.compliance(best)[0]:
                best = z
        return np.zeros(self.null.shape[1]) if best is None else best


def internal_tension_for_stiffness(arm: ArmParameters, q: object, target_n_per_mm: float,
                                   direction: object = (0.0, 0.0, -1.0),
                                   stiffening: float = 1.0, gravity: float = GRAVITY_M_S2,
                                   min_tension: float = 2.0) -> InternalTension:
    """The internal tension (in the null space of the cable Jacobian's transpose) that makes
    the end point's stiffness along ``direction`` equal ``target_n_per_mm`` at pose q (rad),
    every cable between ``min_tension`` and ``arm.max_tension``, every slider within its
    travel, the arm stable; and the slider moves at rest that add it (ΔX = N·z/k).

    Raises :class:`InputError` with the reachable range when the target is out of reach.
    """
    from scipy.optimize import brentq

    joints = np.ascontiguousarray(np.asarray(q, dtype=float))
    target = check_number("stiffness", target_n_per_mm, "N/mm", minimum=0.0, exclusive=True)
    floor = check_number("min_tension", min_tension, "N", minimum=0.0, exclusive=True)
    d = unit_direction(direction)
    problem = _TensionProblem(arm, joints, d, stiffening, gravity, floor)
    base = problem.stiffness(np.zeros(problem.null.shape[1]))
    z_soft, z_stiff = problem.extreme(False), problem.extreme(True)
    soft, stiff = min(problem.stiffness(z_soft), base), max(problem.stiffness(z_stiff), base)
    if not soft * (1 - 1e-9) <= target <= stiff * (1 + 1e-9):
        raise InputError(
            f"a stiffness of {1e3 * target:.4g} N/m along ({', '.join(f'{x:.3g}' for x in d)}) "
            f"is out of reach at this pose: {1e3 * soft:.4g}–{1e3 * stiff:.4g} N/m is reachable "
            f"with internal tension (now {1e3 * base:.4g} N/m), every cable within "
            f"{floor:g}–{arm.max_tension:g} N and its slider within ±{arm.slider_travel:g} mm")
    end = z_stiff if target >= base else z_soft
    if abs(target - base) <= _RTOL * target:
        t_star = 0.0
    else:
        t_star = brentq(lambda t: problem.stiffness(t * end) - target, 0.0, 1.0,
                        xtol=1e-12, rtol=1e-12)
    z = t_star * end
    internal = problem.null @ z
    return InternalTension(
        joints, d, float(stiffening), problem.base, problem.base + internal, problem.null, z,
        base, target, problem.stiffness(z), (soft, stiff), problem.sliders,
        internal / arm.arrays.cable_stiffness)


__all__ = ["STABILITY_FLOOR", "InternalTension", "StiffnessPoint",
           "cable_stiffness_under_impedance", "held_tensions", "internal_tension_for_stiffness",
           "joint_stiffness", "stiffness_at", "stiffness_map", "tension_null_space",
           "unit_direction"]
