"""Inverse kinematics of the redundant arm: damped least squares within the joint limits.

The end point (3 coordinates) leaves 5 of the 8 joints free; the solver takes damped
least-squares steps (Levenberg–Marquardt) toward the target, keeps the joints inside their
limits by projection (a joint at a limit that the step pushes outward is held there), and
spends the redundancy on a small pull toward a rest pose (q_start, or the straight arm) in the
null space of the end point's Jacobian.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from cdmtool.errors import InputError, ModelError
from cdmtool.model import engine
from cdmtool.model.kinematics import as_joints
from cdmtool.model.parameters import N_JOINTS, ArmParameters
from cdmtool.params import check_finite

Residual = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclasses.dataclass(frozen=True)
class LeastSquaresFit:
    """Outcome of :func:`damped_least_squares`."""

    joints: np.ndarray
    residual: np.ndarray
    iterations: int
    converged: bool


def damped_least_squares(residual: Residual, q0: np.ndarray, lower: np.ndarray,
                         upper: np.ndarray, *, tolerance: float, q_rest: np.ndarray | None = None,
                         rest_gain: float = 0.0, max_iterations: int = 200) -> LeastSquaresFit:
    """Minimize |r(q)|² over lower ≤ q ≤ upper by Levenberg–Marquardt steps.

    ``residual(q)`` returns r (m,) and ∂r/∂q (m, n). Each step solves
    (JᵀJ + μI)·Δq = −Jᵀr over the joints not held at a limit, adds
    (I − (JᵀJ + μI)⁻¹JᵀJ)·rest_gain·(q_rest − q) (the null-space pull), and is kept only if it
    lowers |r|; μ shrinks after a kept step and grows after a refused one. Stops when
    |r| ≤ tolerance (converged), when the steps vanish, or after ``max_iterations``.
    """
    q = np.clip(np.asarray(q0, dtype=float), lower, upper)
    r, jac = residual(q)
    cost = float(r @ r)
    mu = 1e-3 * max(float(np.max(np.sum(jac * jac, axis=0))), 1e-12)
    it = 0
    for it in range(1, max_iterations + 1):
        if cost <= tolerance * tolerance:
            return LeastSquaresFit(q, r, it - 1, True)
        grad = jac.T @ r
        held = ((q <= lower) & (grad > 0)) | ((q >= upper) & (grad < 0))
        jf = np.where(held, 0.0, jac)
        normal = jf.T @ jf
        accepted = False
        while not accepted and mu < 1e12 * (1.0 + float(np.max(np.diag(normal)))):
            system = normal + mu * np.eye(q.size)
            task = -np.linalg.solve(system, jf.T @ r)
            pulls = [True, False] if (q_rest is not None and rest_gain > 0.0) else [False]
            for pull in pulls:
                step = task
                if pull:
                    rest = np.where(held, 0.0, rest_gain * (q_rest - q))
                    step = task + rest - np.linalg.solve(system, normal @ rest)
                q_new = np.clip(q + step, lower, upper)
                r_new, jac_new = residual(q_new)
                cost_new = float(r_new @ r_new)
                if cost_new < cost:
                    accepted = True
                    break
            if not accepted:
                mu *= 4.0
        if not accepted:
            break
        small = float(np.max(np.abs(q_new - q))) < 1e-14
        q, r, jac, cost = q_new, r_new, jac_new, cost_new
        mu = max(mu / 3.0, 1e-15)
        if small:
            break
    return LeastSquaresFit(q, r, it, cost <= tolerance * tolerance)


@dataclasses.dataclass(frozen=True)
class IKResult:
    """Joint angles (rad) that put the end point on a target."""

    joints: np.ndarray
    #: end point reached (mm), (3,)
    end_point: np.ndarray
    #: distance from the target (mm)
    residual: float
    iterations: int


def _end_residual(arm: ArmParameters, target: np.ndarray) -> Residual:
    arrays = arm.kernel_arrays
    kernel = engine.kernels().end_point_jacobian

    def residual(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        point, jac = np.empty(3), np.empty((3, N_JOINTS))
        kernel(q, arrays, point, jac)
        engine.check_finite_result("end point or Jacobian", point, jac)
        return point - target, jac

    return residual


def _num(x: float) -> str:
    return f"{x:.1f}" if abs(x) < 1e6 else f"{x:.4g}"


def _mm(point: np.ndarray) -> str:
    return "(" + ", ".join(_num(x) for x in point) + ")"


def as_point(target_mm: object, what: str = "target") -> np.ndarray:
    """A finite 3-D point (mm) or InputError."""
    p = np.asarray(target_mm, dtype=float)
    if p.shape != (3,):
        raise InputError(f"{what} must have 3 coordinates x, y, z in mm (got shape {p.shape})")
    check_finite(p, lambda i: f"{what} coordinate {'xyz'[i[0]]}")
    return p


def inverse_kinematics(target_mm: object, arm: ArmParameters, q_start: object = None, *,
                       tolerance_mm: float = 1e-6, rest_gain: float = 0.05,
                       attempts: int = 4) -> IKResult:
    """Joints within the limits that put the end point at ``target_mm`` (base frame, mm).

    Starts from q_start (default straight) and pulls toward it in the null space. If that
    start gets stuck against the limits, retries from ``attempts − 1`` seeded starts.
    Raises :class:`ModelError` if the target is beyond the reach 4L or is not reached.
    """
    target = as_point(target_mm)
    distance = math.hypot(*target)  # no overflow for huge coordinates
    if distance > arm.reach * (1.0 + 1e-9):
        raise ModelError(f"target {_mm(target)} mm is {_num(distance)} mm from the base, beyond "
                         f"the arm's reach of "
                         f"{arm.reach:g} mm")
    limit = arm.joint_limits
    rest = np.zeros(N_JOINTS) if q_start is None else as_joints(q_start, arm)
    residual = _end_residual(arm, target)
    rng = np.random.default_rng(0)
    best: LeastSquaresFit | None = None
    for k in range(max(1, attempts)):
        start = rest if k == 0 else rng.uniform(-0.5, 0.5, N_JOINTS) * limit
        fit = damped_least_squares(residual, start, -limit, limit, tolerance=tolerance_mm,
                                   q_rest=rest, rest_gain=rest_gain)
        if best is None or np.linalg.norm(fit.residual) < np.linalg.norm(best.residual):
            best = fit
        if fit.converged:
            break
    assert best is not None
    miss = float(np.linalg.norm(best.residual))
    if not best.converged:
        raise ModelError(f"target {_mm(target)} mm is not reachable "
                         f"within the joint limits: the closest end point found is {miss:.3g} mm "
                         f"away")
    return IKResult(best.joints, best.residual + target, miss, best.iterations)
