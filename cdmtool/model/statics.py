"""Static equilibrium and end stiffness of the tendon arm (Section 5.3, Eq. 38).

The cables are elastic, pretensioned and carry no compression; the links are rigid and heavy.
For slider positions X the arm rests where the total potential energy

    V(q) = Σ_c max(0, T_c(q))² / (2 k_c) + Σ_u m_u g z_u(q) − F·p(q),
    T_c(q) = T_pre + k_c·(l_c(q) − l_c(0) + X_c)

is at a minimum (z_u the height of link u's centre of mass, F the force on the end point p,
including the weight of a load). Its gradient is the joint torque balance
∂V/∂q = Jᵀ·T + Σ_u m_u g ∂z_u/∂q − J_pᵀ·F: the cables act on the joints with −Jᵀ·T.
:func:`static_equilibrium` minimizes V by Newton's method with the analytic gradient and a
Hessian from central differences of it.

The pretension makes a bent arm want to bend further: a cable's hole-to-hole distance across a
joint shrinks to second order as the joint bends either way (2e·cos(β/2) for a cable on the
axis), so T_pre·∂²l/∂q² softens every joint. The equilibrium of the kinematic sliders
X(q) = l(0) − l(q) is therefore not q; :func:`holding_slider_positions` gives sliders whose
equilibrium is q.

The end stiffness follows Eq. 38, K = F/ΔD, ΔD the deflection of the end point caused by the
load: loaded minus unloaded equilibrium at the same slider positions. Linearized, a small
force F moves the end by C·F, C = J_p·K_q⁻¹·J_pᵀ, K_q = ∂²V/∂q² at the equilibrium.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cdmtool.errors import InputError, ModelError
from cdmtool import jit
from cdmtool.model import engine
from cdmtool.model.cables import as_cable_values
from cdmtool.model.ik import as_point
from cdmtool.model.kinematics import as_joints
from cdmtool.model.parameters import (
    GRAVITY_M_S2,
    N_CABLES,
    N_JOINTS,
    ArmParameters,
    universal_joint_bends,
)
from cdmtool.params import check_nonnegative

#: central-difference step of the Hessian (rad)
_HESSIAN_STEP = 1e-6


#: largest Newton step (rad, max norm): keeps the first steps of a far start in the basin
_MAX_STEP = 0.3


#: step off a saddle along its direction of negative curvature (rad)
_SADDLE_STEP = 1e-3


@dataclasses.dataclass(frozen=True)
class StaticResult:
    """A static equilibrium of the arm (units: rad, mm, N)."""

    joints: np.ndarray
    #: end point (mm), (3,)
    end_point: np.ndarray
    #: cable tensions (N), (12,); a slack cable has 0
    tensions: np.ndarray
    #: which cables are slack (carry no tension), (12,) bool
    slack: np.ndarray
    converged: bool
    #: largest joint torque left unbalanced, max |∂V/∂q| (N·mm)
    residual: float
    iterations: int
    #: K_q = ∂²V/∂q² at the equilibrium (N·mm/rad²), (8, 8)
    joint_stiffness: np.ndarray
    #: total potential energy V (N·mm)
    energy: float
    #: joints (1..8) whose equilibrium angle is outside their limits
    outside_limits: tuple[int, ...]
    #: what the caller should know: joints outside their limits, an unstable equilibrium
    warnings: tuple[str, ...]
    #: whether the cable model holds here: no universal joint bent past where its cable holes
    #: meet (``arm.holes_meet_bend``)
    cable_model_holds: bool = True

    @property
    def slack_cables(self) -> tuple[int, ...]:
        """Numbers (1..12) of the slack cables."""
        return tuple(int(c) + 1 for c in np.flatnonzero(self.slack))

    @property
    def within_limits(self) -> bool:
        return not self.outside_limits


def end_force(load_g: float = 0.0, gravity: float = GRAVITY_M_S2, end_force_n: object = None) -> np.ndarray:
    """Force on the end point (N), (3,): the weight of ``load_g`` grams plus ``end_force_n``."""
    load = check_nonnegative("load", load_g, "g")
    g = check_nonnegative("gravity", gravity, "m/s²")
    force = np.array([0.0, 0.0, -load * 1e-3 * g])
    if end_force_n is not None:
        force = force + as_point(end_force_n, "end force")
    return force


class Potential:
    """V, ∂V/∂q and ∂²V/∂q² of one loading, through the kernels (:mod:`~cdmtool.model.engine`)."""

    def __init__(self, arm: ArmParameters, slider: np.ndarray, force: np.ndarray, gravity: float):
        self.kernels = engine.kernels()
        self.arrays = arm.kernel_arrays
        self.slider = np.ascontiguousarray(slider, dtype=float)
        self.weight = np.asarray(arm.link_masses, dtype=float) * gravity
        self.force = force
        self.tension = np.empty(N_CABLES)

    def value(self, q: np.ndarray) -> tuple[float, np.ndarray]:
        """V (N·mm) and ∂V/∂q (N·mm/rad); leaves the tensions at q in ``tension``."""
        grad = np.empty(N_JOINTS)
        energy = self.kernels.potential(q, self.slider, self.arrays, self.weight, self.force,
                                        self.tension, grad)
        engine.check_finite_result("potential energy or joint torque", energy, grad)
        return energy, grad

    def with_hessian(self, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        grad, hess = np.empty(N_JOINTS), np.empty((N_JOINTS, N_JOINTS))
        energy = self.kernels.potential_hessian(q, self.slider, self.arrays, self.weight,
                                                self.force, _HESSIAN_STEP, self.tension, grad,
                                                hess)
        engine.check_finite_result("potential energy or joint stiffness", energy, grad, hess)
        return energy, grad, hess


def potential_energy(arm: ArmParameters, q: object, slider_positions: object,
                     load_g: float = 0.0, gravity: float = GRAVITY_M_S2,
                     end_force_n: object = None) -> tuple[float, np.ndarray]:
    """Total potential energy V (N·mm) at pose q and its gradient ∂V/∂q (N·mm/rad), (8,):
    the cables' elastic energy, the links' and the load's weight, minus the end force's work."""
    slider = as_cable_values(slider_positions, "slider position")
    if slider.ndim != 1:
        raise InputError("give one set of 12 slider positions")
    v = Potential(arm, slider, end_force(load_g, gravity, end_force_n), float(gravity))
    return v.value(np.ascontiguousarray(as_joints(q)))


def _descent_step(grad: np.ndarray, lam: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """Newton step with the Hessian's eigenvalues made positive (|λ|, floored), capped."""
    floor = 1e-9 * max(float(np.max(np.abs(lam))), 1.0)
    step = -vec @ ((vec.T @ grad) / np.maximum(np.abs(lam), floor))
    biggest = float(np.max(np.abs(step)))
    return step * (_MAX_STEP / biggest) if biggest > _MAX_STEP else step


def _line_search(v: Potential, q: np.ndarray, energy: float, grad: np.ndarray,
                 step: np.ndarray) -> np.ndarray | None:
    """q + α·step for the largest α = 2⁻ᵏ that lowers V enough (Armijo), or None."""
    slope = float(grad @ step)
    alpha = 1.0
    while alpha > 1e-10:
        trial = q + alpha * step
        trial_energy, trial_grad = v.value(trial)
        # Armijo on V, or, where V no longer resolves the decrease, a smaller torque
        if trial_energy <= energy + 1e-4 * alpha * slope or (
                abs(trial_energy - energy) <= 1e-12 * (1.0 + abs(energy))
                and np.max(np.abs(trial_grad)) < np.max(np.abs(grad))):
            return trial
        alpha *= 0.5
    return None


def _leave_saddle(v: Potential, q: np.ndarray, energy: float,
                  direction: np.ndarray) -> np.ndarray | None:
    """A step along a direction of negative curvature that lowers V, or None (neutral)."""
    best, best_energy = None, energy - 1e-12 * (1.0 + abs(energy))
    for sign in (1.0, -1.0):
        trial = q + sign * _SADDLE_STEP * direction
        trial_energy = v.value(trial)[0]
        if trial_energy < best_energy:
            best, best_energy = trial, trial_energy
    return best


def static_equilibrium(arm: ArmParameters, slider_positions: object, load_g: float = 0.0,
                       gravity: float = GRAVITY_M_S2, end_force_n: object = None,
                       q_start: object = None, *, strict: bool = True,
                       tolerance: float = 1e-6, max_iterations: int = 100) -> StaticResult:
    """The arm's rest pose for slider positions X (mm, (12,)), under gravity (m/s², along −z)
    with ``load_g`` grams hung at the end point and an extra end force (N, base frame).

    Minimizes the potential energy from q_start (default straight) until the unbalanced joint
    torque is below ``tolerance`` N·mm (or below the rounding noise of the torques,
    :func:`torque_noise`, if that is larger: very stiff cables). A result outside the joint
    limits or unstable is
    returned with ``warnings``; with ``strict`` (default) failing to converge raises
    :class:`ModelError`, otherwise the result says ``converged=False``.
    """
    slider = as_cable_values(slider_positions, "slider position")
    if slider.ndim != 1:
        raise InputError("give one set of 12 slider positions")
    force = end_force(load_g, gravity, end_force_n)
    v = Potential(arm, slider, force, float(gravity))
    q = np.zeros(N_JOINTS) if q_start is None else as_joints(q_start).copy()
    with np.errstate(all="ignore"):  # an overflow shows as no convergence or a ModelError
        return _minimize(arm, v, q, strict, max(tolerance, torque_noise(arm)), max_iterations)


def torque_noise(arm: ArmParameters) -> float:
    """Rounding noise (N·mm) of the joint torques: each tension T = T_pre + k·(l(q) − l(0) + X)
    loses k·l(0)·ε = EA·ε to the difference of lengths, and acts on a lever of about the hole
    radius; 100·ε·12·EA·r (3.5e-8 N·mm with the defaults, more for very stiff cables)."""
    return (100.0 * np.finfo(float).eps * N_CABLES * arm.cable_rigidity
            * max(arm.cable_rigidity_scale) * arm.hole_radius)


def _minimize(arm: ArmParameters, v: Potential, q: np.ndarray, strict: bool, tolerance: float,
              max_iterations: int) -> StaticResult:
    """Newton's method on V from q (see :func:`static_equilibrium`)."""
    energy, grad, hess = v.with_hessian(q)
    iterations = 0
    while iterations < max_iterations:
        lam, vec = np.linalg.eigh(hess)
        balanced = float(np.max(np.abs(grad))) <= tolerance
        if balanced and lam[0] > 0.0:
            break
        trial = None if balanced else _line_search(v, q, energy, grad,
                                                   _descent_step(grad, lam, vec))
        if trial is None and lam[0] < 0.0:  # at (or stuck near) a saddle: roll off it
            trial = _leave_saddle(v, q, energy, vec[:, 0])
        if trial is None:
            break
        iterations += 1
        q = trial
        energy, grad, hess = v.with_hessian(q)
    residual = float(np.max(np.abs(grad)))
    converged = residual <= tolerance
    if strict and not converged:
        raise ModelError(f"no static equilibrium found for these slider positions: {residual:.3g} "
                         f"N·mm of joint torque left unbalanced after {iterations} iterations")
    return _result(arm, q, v, energy, hess, residual, converged, iterations)


def _result(arm: ArmParameters, q: np.ndarray, v: Potential, energy: float, hess: np.ndarray,
            residual: float, converged: bool, iterations: int) -> StaticResult:
    v.value(q)  # leaves the tensions at q itself
    tensions = v.tension.copy()
    point, jac = _end_point_and_jacobian(q, arm)
    outside = tuple(int(j) + 1 for j in np.flatnonzero(np.abs(q) > arm.joint_limits))
    warnings = [f"joint {j} rests at {math.degrees(q[j - 1]):.4g}°, outside its limits "
                f"±{arm.joint_limits_deg[j - 1]:g}°" for j in outside]
    over = np.flatnonzero(tensions > arm.max_tension)
    if over.size:
        warnings.append(f"cable {over[0] + 1:02d} carries {tensions[over[0]]:.4g} N, more than "
                        f"the drive's {arm.max_tension:g} N")
    holds = True
    for u, bend in enumerate(universal_joint_bends(q)):
        if bend >= arm.holes_meet_bend:
            holds = False
            warnings.append(f"universal joint {u + 1} bends {math.degrees(bend):.3g}°, past the "
                            f"{math.degrees(arm.holes_meet_bend):.3g}° where its cable holes meet: "
                            f"the cable model does not hold there")
    lowest = float(np.linalg.eigvalsh(hess)[0])
    if lowest <= 0.0:
        warnings.append(f"the equilibrium is not stable: the joint stiffness has an eigenvalue of "
                        f"{lowest:.3g} N·mm/rad²")
    return StaticResult(q.copy(), point, tensions, tensions <= 0.0, converged, residual,
                        iterations, hess, float(energy), outside, tuple(warnings), holds)


def _end_point_and_jacobian(q: np.ndarray, arm: ArmParameters) -> tuple[np.ndarray, np.ndarray]:
    point, jac = np.empty(3), np.empty((3, N_JOINTS))
    engine.kernels().end_point_jacobian(np.ascontiguousarray(q), arm.kernel_arrays, point, jac)
    engine.check_finite_result("end point or Jacobian", point, jac)
    return point, jac


def end_jacobian(q: object, arm: ArmParameters) -> np.ndarray:
    """∂p/∂q of the end point (mm/rad), (3, 8)."""
    return _end_point_and_jacobian(as_joints(q), arm)[1]


def cartesian_compliance(result: StaticResult, arm: ArmParameters) -> np.ndarray:
    """C = J_p·K_q⁻¹·J_pᵀ (mm/N), (3, 3): end point motion per newton of extra end force,
    linearized at an equilibrium. Its inverse is the Cartesian stiffness K_x (N/mm)."""
    jac = end_jacobian(result.joints, arm)
    try:
        return jac @ np.linalg.solve(result.joint_stiffness, jac.T)
    except np.linalg.LinAlgError:
        raise ModelError("the joint stiffness is singular at this equilibrium (the arm is free "
                         "to move along some direction): its compliance is infinite") from None


def cartesian_stiffness(result: StaticResult, arm: ArmParameters) -> np.ndarray:
    """K_x = (J_p·K_q⁻¹·J_pᵀ)⁻¹ (N/mm), (3, 3), at an equilibrium.

    Raises :class:`ModelError` where the end cannot move along some direction to first order
    (e.g. along the straight, unloaded, weightless arm), as K_x is infinite there.
    """
    compliance = cartesian_compliance(result, arm)
    if np.linalg.cond(compliance) > 1e12:
        raise ModelError("the Cartesian stiffness is infinite along a direction the end point "
                         "cannot move in this pose (the compliance matrix is singular)")
    return np.linalg.inv(compliance)


@dataclasses.dataclass(frozen=True)
class EndStiffness:
    """End stiffness under a load, K = F/ΔD (Eq. 38), and its linearization."""

    unloaded: StaticResult
    loaded: StaticResult
    #: force of the load on the end point (N), (3,)
    force_n: np.ndarray
    #: ΔD: loaded minus unloaded end point (mm), (3,)
    deflection_mm: np.ndarray
    #: ΔD along the force (mm; positive: the end gives way)
    deflection_along_load_mm: float
    #: |F| / ΔD along the force (N/mm) (Eq. 38); None if the end did not give way along the
    #: force (ΔD·F ≤ 0: K is undefined there)
    stiffness_n_per_mm: float | None
    #: C at the unloaded equilibrium (mm/N), (3, 3): predicts ΔD ≈ C·F for small loads
    compliance_mm_per_n: np.ndarray

    @property
    def stiffness_n_per_m(self) -> float | None:
        """Eq. 38 in the paper's unit (N/m), or None (see ``stiffness_n_per_mm``). The paper
        took F = 1 N for 100 g."""
        k = self.stiffness_n_per_mm
        return None if k is None else 1000.0 * k

    @property
    def linear_deflection_mm(self) -> np.ndarray:
        """The linearized prediction C·F of the deflection (mm), (3,)."""
        return self.compliance_mm_per_n @ self.force_n


def end_stiffness(arm: ArmParameters, slider_positions: object, load_g: float = 100.0,
                  gravity: float = GRAVITY_M_S2, end_force_n: object = None,
                  q_start: object = None) -> EndStiffness:
    """Deflection and stiffness of the end under a load at fixed slider positions (Eq. 38).

    The load is ``load_g`` grams under ``gravity`` plus ``end_force_n`` (N); the links weigh
    in both equilibria. ΔD = loaded − unloaded end point, K = |F| / (ΔD·F/|F|).

    A load too small to measure — its linear deflection |C·F| below 100× the resolution of
    the equilibria (``_RESOLUTION_MARGIN``) — raises :class:`InputError`: ΔD would be rounding
    noise, and K anything up to infinity.
    """
    force = end_force(load_g, gravity, end_force_n)
    magnitude = math.hypot(*force)  # no overflow for huge loads
    if magnitude == 0.0:
        raise InputError("the load must exert a force: give load_g > 0 (with gravity > 0) or an "
                         "end force")
    unloaded = static_equilibrium(arm, slider_positions, 0.0, gravity, None, q_start)
    compliance = cartesian_compliance(unloaded, arm)
    predicted = math.hypot(*(compliance @ force))
    resolution = _deflection_resolution(unloaded, arm)
    if predicted < _RESOLUTION_MARGIN * resolution:
        raise InputError(f"the load is too small to measure: its force {magnitude:.3g} N "
                         f"deflects the end by about {predicted:.2g} mm, below "
                         f"{_RESOLUTION_MARGIN:g}× the {resolution:.1g} mm to which the "
                         f"equilibria are solved; give a larger load (≥ "
                         f"{_RESOLUTION_MARGIN * resolution / predicted * magnitude:.2g} N)")
    loaded = static_equilibrium(arm, slider_positions, load_g, gravity, end_force_n,
                                unloaded.joints)
    deflection = loaded.end_point - unloaded.end_point
    along = float(deflection @ force) / magnitude
    stiffness = magnitude / along if along > 0 else None
    return EndStiffness(unloaded, loaded, force, deflection, along, stiffness, compliance)


#: a deflection is measured only if it is this many times the equilibria's resolution
_RESOLUTION_MARGIN = 100.0


def _deflection_resolution(result: StaticResult, arm: ArmParameters,
                           tolerance: float = 1e-6) -> float:
    """How far (mm) the end point of an equilibrium solved to ``tolerance`` N·mm of joint
    torque (or the torques' noise) may be from the exact one: |J_p·K_q⁻¹|₂·tolerance·√8."""
    tolerance = max(tolerance, torque_noise(arm))
    jac = end_jacobian(result.joints, arm)
    return float(np.linalg.norm(jac @ np.linalg.pinv(result.joint_stiffness), 2)
                 * tolerance * math.sqrt(N_JOINTS))


@jit.compiled_mode
def calibrate_cable_rigidity(arm: ArmParameters, deflection_mm: float = 16.81,
                             load_g: float = 100.0, gravity: float = GRAVITY_M_S2) -> ArmParameters:
    """The arm with ``cable_rigidity`` (EA) set so that ``load_g`` at the end of the straight arm
    (sliders at 0) deflects it by ``deflection_mm`` (Section 5.3: 100 g → 16.81 mm).

    The deflection falls as EA grows. Too soft an arm buckles under the cables' pretension (the
    straight arm is then no stable equilibrium within the limits); such EA count as too soft.
    The root is found on log EA, bracketed by factors of 2 from the arm's value.
    """
    target = check_nonnegative("deflection", deflection_mm, "mm")
    zero = np.zeros(N_CABLES)

    def miss(log_ea: float) -> float:
        trial = dataclasses.replace(arm, cable_rigidity=math.exp(log_ea))
        try:
            result = end_stiffness(trial, zero, load_g, gravity)
        except ModelError:
            return math.inf
        if result.unloaded.warnings or result.loaded.warnings:
            return math.inf  # buckled or beyond the joint limits: softer than any target
        return result.deflection_along_load_mm - target

    log_ea = math.log(arm.cable_rigidity)
    lo, hi = log_ea, log_ea
    step = math.log(2.0)
    for _ in range(30):
        if miss(lo) > 0:
            break
        lo -= step
    for _ in range(30):
        if miss(hi) < 0:
            break
        hi += step
    lo_miss, hi_miss = miss(lo), miss(hi)
    if not (lo_miss > 0 > hi_miss):
        raise ModelError(f"no cable rigidity gives a deflection of {target:g} mm under "
                         f"{load_g:g} g")
    while math.isinf(lo_miss):  # shrink the bracket onto stable arms before the root finder
        mid = 0.5 * (lo + hi)
        mid_miss = miss(mid)
        if mid_miss > 0:
            lo, lo_miss = mid, mid_miss
        else:
            hi = mid
        if hi - lo < 1e-9:
            raise ModelError(f"the arm buckles before its deflection under {load_g:g} g falls to "
                             f"{target:g} mm")
    from scipy.optimize import (
        brentq,  # only calibration needs it, and it is slow to import
    )

    return dataclasses.replace(arm, cable_rigidity=round(math.exp(
        brentq(miss, lo, hi, xtol=1e-10, rtol=1e-12)), 1))


def check_load_held(loaded: StaticResult, arm: ArmParameters, load_g: float,
                    consequence: str = "") -> None:
    """:class:`InputError` (exit 3) if ``loaded``, the equilibrium with ``load_g`` grams at the
    end, is one the model cannot hold: a universal joint bent past where the cable model holds,
    a cable above what the drive holds, or no equilibrium found. ``consequence``: what is
    therefore not done, added to the message."""
    over = np.flatnonzero(loaded.tensions > arm.max_tension)
    if loaded.converged and loaded.cable_model_holds and not over.size:
        return
    why = [w for w in loaded.warnings if "does not hold" in w or "more than the drive" in w]
    if not loaded.converged:
        why.append("the statics find no equilibrium")
    raise InputError(f"--load-g {load_g:g} g is more than the arm can hold in the model: "
                     + "; ".join(why) + (f" ({consequence})" if consequence else ""))
