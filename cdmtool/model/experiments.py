"""The paper's load and stiffness experiments on the arm model, quasi-statically (Section 5.3).

**Impedance at rest.** With the slider position-controlled, the outer tension loop settles at
e = ΔF/K_d (Eq. 29 at s = 0) and the slider stands at X + e (Eq. 34), ΔF = T − F_d. A cable
of stiffness k = EA/ℓ, T = F_d + k·(l − l_d) + k·e with F_d the tension at the unloaded
pose's length l_d, then obeys T − F_d = k/(1 − k/K_d)·(l − l_d): the compensation makes it a
cable of stiffness k' = k/(1 − k/K_d) (:func:`compensated_cable_stiffness`), anchored so that
its tension at the unloaded pose is still F_d. Only the cables are stiffened: the links'
weight and the pretension's geometric softening (:mod:`cdmtool.model.statics`) are not, so
the arm's deflection falls by a little more or less than k'/k (:func:`impedance_end_stiffness`).

**Load experiment** (Fig. 10): a load hangs at the end of the arm held at a pose; per load the
deflection, the tensions, the slack cables and the margin to every limit of the arm
(:func:`load_case`), and the largest load it holds within them (:func:`largest_load`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cdmtool.errors import InputError, ModelError
from cdmtool import jit
from cdmtool.model.cables import cable_lengths_and_jacobian, straight_cable_lengths
from cdmtool.model.parameters import GRAVITY_M_S2, ArmParameters
from cdmtool.model.statics import EndStiffness, end_stiffness, static_equilibrium
from cdmtool.params import check_finite, check_nonnegative, check_number


def compensated_cable_stiffness(cable_stiffness: object, impedance_stiffness: object) -> np.ndarray:
    """k' = k/(1 − k/K_d) (N/mm): a cable of stiffness k under the compensation e = ΔF/K_d at
    rest (Eqs. 29, 34). Defined for K_d > k only, the tension loop's stability condition;
    :class:`InputError` naming the cable otherwise."""
    k = np.asarray(cable_stiffness, dtype=float)
    kd = np.broadcast_to(np.asarray(impedance_stiffness, dtype=float), k.shape)
    check_finite(kd, lambda i: f"K_d of cable {i[0] + 1:02d}")
    for c in np.flatnonzero(kd <= k):
        raise InputError(f"cable {c + 1:02d}: K_d = {kd[c]:g} N/mm must exceed the cable's "
                         f"stiffness k = EA/ℓ = {k[c]:.4g} N/mm")
    return k / (1.0 - k / kd)


def impedance_for_stiffening(cable_stiffness: object, stiffening: float) -> np.ndarray:
    """K_d = k·β/(β − 1) = k/(1 − 1/β) (N/mm): the impedance stiffness that makes each cable
    β times stiffer at rest, the inverse of :func:`compensated_cable_stiffness` (β > 1)."""
    beta = check_number("stiffening", stiffening, "", minimum=1.0, exclusive=True)
    return np.asarray(cable_stiffness, dtype=float) / (1.0 - 1.0 / beta)


def _with_cable_stiffness(arm: ArmParameters, stiffness: np.ndarray) -> ArmParameters:
    """The arm with cable c of stiffness ``stiffness[c]`` (N/mm) instead of EA/ℓ_c.

    ArmParameters has one EA for all cables; the per-cable stiffness lives in its flat arrays,
    which the statics read. EA is scaled by the largest stiffening so that the statics' rounding
    estimate (:func:`~cdmtool.model.statics.torque_noise`) covers the stiffest cable.
    """
    ratio = float(np.max(stiffness / arm.arrays.cable_stiffness))
    stiffer = dataclasses.replace(arm, cable_rigidity=arm.cable_rigidity * ratio)
    arrays = arm.arrays._replace(cable_stiffness=np.ascontiguousarray(stiffness, dtype=float))
    stiffer.__dict__["arrays"] = arrays  # the cached properties of the frozen dataclass
    stiffer.__dict__["kernel_arrays"] = tuple(arrays)
    return stiffer


def arm_with_tensions(arm: ArmParameters, q: object, tensions: object,
                      cable_stiffness: object | None = None) -> tuple[ArmParameters, np.ndarray]:
    """The arm with cables of stiffness ``cable_stiffness`` (N/mm, default EA/ℓ) and the slider
    positions X (mm) that put ``tensions`` (N, all > 0) on them at pose q:
    X = (T − T_pre)/k − (l(q) − l(0)). With the compensation's k' = k/(1 − k/K_d) this is the
    arm at rest under impedance control with F_d = ``tensions`` at q."""
    stiff = arm.arrays.cable_stiffness if cable_stiffness is None else \
        np.asarray(cable_stiffness, dtype=float)
    lengths = cable_lengths_and_jacobian(q, arm)[0]
    sliders = ((np.asarray(tensions, dtype=float) - arm.pretension) / stiff
               - (lengths - straight_cable_lengths(arm)))
    same = cable_stiffness is None or np.array_equal(stiff, arm.arrays.cable_stiffness)
    return (arm if same else _with_cable_stiffness(arm, stiff)), sliders


@dataclasses.dataclass(frozen=True)
class ImpedanceDeflection:
    """The end under a load with the compensation at rest (quasi-static, Eqs. 29, 34, 38)."""

    #: unloaded and loaded equilibria of the compensated arm, ΔD and K = F/ΔD
    stiffness: EndStiffness
    #: the compensation e = ΔF/K_d the loaded arm settles at (mm), (12,)
    compensation_mm: np.ndarray
    #: where the sliders then stand, X + e (mm), (12,)
    slider_positions_mm: np.ndarray


def impedance_end_stiffness(arm: ArmParameters, slider_positions: object,
                            impedance_stiffness: object, load_g: float = 100.0,
                            gravity: float = GRAVITY_M_S2, q_start: object = None) -> ImpedanceDeflection:
    """Deflection and stiffness of the end under a load with impedance control at rest.

    F_d is the unloaded arm's tension at the sliders X (the desired tension of the paper's
    experiment, taken before the load hangs). Each cable becomes one of stiffness
    k' = k/(1 − k/K_d) whose tension at the unloaded pose q_u is still F_d: the statics of
    that arm at sliders X' = (F_d − T_pre)/k' − (l(q_u) − l(0)) give the loaded equilibrium
    (a cable the load slackens is slack in both descriptions).
    """
    unloaded = static_equilibrium(arm, slider_positions, 0.0, gravity, None, q_start)
    if unloaded.slack.any():
        raise ModelError(f"cable {unloaded.slack_cables[0]:02d} is slack on the unloaded arm: its "
                         "desired tension is 0 and the compensation at rest is not defined")
    k = arm.arrays.cable_stiffness
    stiff = compensated_cable_stiffness(k, impedance_stiffness)
    compensated, sliders = arm_with_tensions(arm, unloaded.joints, unloaded.tensions, stiff)
    result = end_stiffness(compensated, sliders, load_g, gravity, q_start=unloaded.joints)
    compensation = (result.loaded.tensions - unloaded.tensions) / np.broadcast_to(
        np.asarray(impedance_stiffness, dtype=float), k.shape)
    return ImpedanceDeflection(result, compensation,
                               np.asarray(slider_positions, dtype=float) + compensation)


@jit.compiled_mode
def stiffening_for_deflection(arm: ArmParameters, slider_positions: object,
                              deflection_mm: float = 1.96, load_g: float = 100.0,
                              gravity: float = GRAVITY_M_S2, q_start: object = None) -> float:
    """The stiffening β (K_d = k/(1 − 1/β) on every cable) under which ``load_g`` deflects the
    end by ``deflection_mm`` at rest (Section 5.3: 1.96 mm under 100 g with impedance control).

    The deflection falls monotonically as β grows; the root is bracketed in β ∈ (1, 1000].
    """
    target = check_number("deflection", deflection_mm, "mm", minimum=0.0, exclusive=True)
    k = arm.arrays.cable_stiffness

    def miss(log_excess: float) -> float:
        beta = 1.0 + math.exp(log_excess)
        kd = impedance_for_stiffening(k, beta)
        found = impedance_end_stiffness(arm, slider_positions, kd, load_g, gravity, q_start)
        return found.stiffness.deflection_along_load_mm - target

    lo, hi = math.log(1e-3), math.log(999.0)
    if not miss(lo) > 0.0 > miss(hi):
        raise ModelError(f"no impedance stiffening between 1 and 1000 gives a deflection of "
                         f"{target:g} mm under {load_g:g} g")
    from scipy.optimize import brentq  # slow to import: only the calibration needs it

    return 1.0 + math.exp(brentq(miss, lo, hi, xtol=1e-10, rtol=1e-12))


def pull_in_current(arm: ArmParameters, tension: object) -> np.ndarray:
    """Current (A) a drive needs to pull its cable in against tension T (N): the screw's lead
    and thread friction and the gearbox's Coulomb friction, (τ_c + T·(l_s/2π + μ·r_s))/K_t
    (see :mod:`cdmtool.model.dynamics`). Holding needs none: the lead screw self-locks."""
    a = arm.arrays
    per_n = a.lead * 1e-3 / (2.0 * math.pi) + a.screw_friction_per_n
    return (a.coulomb_friction + np.asarray(tension, dtype=float) * per_n) / a.torque_constant


#: the limits of :func:`load_case`, in the order they are reported
LIMITS = ("tension", "joints", "slider_travel", "current")


@dataclasses.dataclass(frozen=True)
class LoadCase:
    """The arm under one load (Fig. 10): deflection, tensions and the margin to every limit."""

    load_g: float
    #: unloaded and loaded equilibria, ΔD and K = F/ΔD (Eq. 38)
    stiffness: EndStiffness
    #: where the sliders stand under the load (mm), (12,): X, plus e with impedance
    slider_positions_mm: np.ndarray
    #: margin to each limit of :data:`LIMITS`, > 0 within it: max_tension − max T (N); the
    #: joint limit less the largest |q| (°); the slider travel less the largest |X| (mm); the
    #: drives' current less the current that pulls the tightest cable in (A). A slack cable
    #: (listed in ``stiffness.loaded.slack_cables``) is reported, not a limit: the others hold.
    margins: dict[str, float]
    #: why the arm does not hold the load (empty if it does): limits crossed, model warnings
    violations: tuple[str, ...]

    @property
    def holds(self) -> bool:
        return not self.violations


def load_case(arm: ArmParameters, slider_positions: object, load_g: float,
              gravity: float = GRAVITY_M_S2, q_start: object = None,
              impedance_stiffness: object = None) -> LoadCase:
    """The arm at sliders X (held at q_start) under ``load_g`` grams at its end, without
    impedance control (``impedance_stiffness`` None) or with it at rest (K_d per cable)."""
    load = check_nonnegative("load", load_g, "g")
    x = np.asarray(slider_positions, dtype=float)
    if impedance_stiffness is None:
        result, sliders = end_stiffness(arm, x, load, gravity, q_start=q_start), x
    else:
        found = impedance_end_stiffness(arm, x, impedance_stiffness, load, gravity, q_start)
        result, sliders = found.stiffness, found.slider_positions_mm
    loaded = result.loaded
    tension = loaded.tensions
    margins = {
        "tension": float(arm.max_tension - tension.max()),
        "joints": float(np.min(np.asarray(arm.joint_limits_deg)
                               - np.degrees(np.abs(loaded.joints)))),
        "slider_travel": float(arm.slider_travel - np.max(np.abs(sliders))),
        "current": float(arm.motor.max_current - pull_in_current(arm, tension.max())),
    }
    crossed = {
        "tension": f"cable {int(np.argmax(tension)) + 1:02d} carries {tension.max():.4g} N, "
                   f"more than the drive's {arm.max_tension:g} N",
        "joints": f"a joint rests {-margins['joints']:.3g}° beyond its limit",
        "slider_travel": f"a slider stands {-margins['slider_travel']:.3g} mm beyond its travel",
        "current": f"pulling the tightest cable in needs {-margins['current']:.3g} A more than "
                   f"the drives' {arm.motor.max_current:g} A",
    }
    violations = [crossed[name] for name in LIMITS if margins[name] <= 0.0]
    violations += [w for w in result.unloaded.warnings + loaded.warnings if w not in violations
                   and "outside its limits" not in w and "more than the drive" not in w]
    return LoadCase(load, result, sliders, margins, tuple(violations))


@jit.compiled_mode
def largest_load(arm: ArmParameters, slider_positions: object, gravity: float = GRAVITY_M_S2,
                 q_start: object = None, impedance_stiffness: object = None,
                 resolution_g: float = 1.0, ceiling_g: float = 100_000.0) -> float:
    """The largest load (g, a multiple of ``resolution_g``) the arm holds within its
    limits (:func:`load_case`): doubling from 100 g until a load is not held, then bisection;
    one ``resolution_g`` more is not held. Assumes
    that a load the arm cannot hold is not followed by a larger one it can. A load whose
    equilibrium the model cannot find counts as not held; ``ceiling_g`` if all are held."""
    step = check_number("resolution", resolution_g, "g", minimum=0.0, exclusive=True)

    def holds(load: float) -> bool:
        try:
            return load_case(arm, slider_positions, load, gravity, q_start,
                             impedance_stiffness).holds
        except ModelError:
            return False

    # in whole steps: lo·step is held, hi·step is not
    if not holds(step):
        return 0.0
    lo, hi = 1, max(2, math.ceil(100.0 / step))
    while holds(hi * step):
        lo, hi = hi, 2 * hi
        if hi * step > ceiling_g:
            return ceiling_g
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if holds(mid * step) else (lo, mid)
    return lo * step


__all__ = ["LIMITS", "ImpedanceDeflection", "LoadCase", "arm_with_tensions",
           "compensated_cable_stiffness", "impedance_end_stiffness", "impedance_for_stiffening",
           "largest_load", "load_case", "pull_in_current", "stiffening_for_deflection"]
