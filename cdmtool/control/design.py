"""The impedance's parameters from the arm in use: K_d from β, M_d and B_d from a settling time.

**K_d from the stiffening β** (Section 4; DESIGN.md §3). With the slider position-controlled,
the compensation e = ΔF/K_d (Eqs. 29, 34) turns a cable of stiffness k = EA/ℓ into one of
k/(1 − k/K_d) at rest. Asking for a cable β times stiffer gives

    K_d = k·β/(β − 1),  and the stability margin  K_d/k − 1 = 1/(β − 1),

as the tension loop M_d s² + B_d s + (K_d − k) is stable only for K_d > k. k is the model's
(the default arm or a calibrated overlay), so K_d never goes stale when the arm changes. A k
known only to a relative uncertainty u (``arm.cable_rigidity_rel_uncertainty``, e.g. from a
calibration) may really be k·(1 + u): the margin is required to hold there,
K_d/(k·(1 + u)) − 1 ≥ ``control.min_margin``.

**M_d and B_d from a settling time and a damping ratio.** A cable's slider sees the cable in
series with the arm, so its tension loop is M_d s² + B_d s + (K_d − k_eff) with k_eff between 0
(the arm gives way freely) and k (the arm held): the held arm, M_d s² + B_d s + (K_d − k), is
the slowest it settles, the free arm, M_d s² + B_d s + K_d, the least damped it is. M_d and B_d
are set for both worst cases: ζ = B_d/(2√(K_d·M_d)), the damping ratio of the free case
(every k_eff then has a damping ratio ≥ ζ), and t_s = 4/σ, σ the decay rate of the held loop's
slowest root (the 2 % rule; every k_eff then settles at least as fast). With B_d = 2ζ√(K_d M_d)
that σ fixes M_d (:func:`inertia_and_damping`), and the roots are the same on every cable,
whatever its k. The held loop is the one a small margin makes slow: K_d − k = k·margin.

Pure: no I/O, no clock.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cdmtool.control.impedance import check_stability
from cdmtool.control.settings import ControlSettings
from cdmtool.errors import InputError
from cdmtool.model.experiments import impedance_for_stiffening
from cdmtool.model.parameters import ArmParameters
from cdmtool.params import check_number

#: the 2 % settling rule: t_s = SETTLING_TIME_CONSTANTS / σ (σ: the slowest pole's decay rate)
SETTLING_TIME_CONSTANTS = 4.0


def slowest_decay_rate(settling_time_s: float) -> float:
    """σ = 4/t_s (1/s): the decay rate of the slowest pole that settles within 2 % in t_s."""
    t = check_number("control.settling_time_s", settling_time_s, "s", minimum=0.0,
                     exclusive=True)
    return SETTLING_TIME_CONSTANTS / t


def inertia_and_damping(impedance_stiffness: object, loop_stiffness: object,
                        settling_time_s: float, damping_ratio: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    """M_d (N·s²/mm) and B_d (N·s/mm) per cable: B_d = 2ζ√(K_d·M_d) (ζ: the damping ratio of
    M_d s² + B_d s + K_d), and the slowest root of M_d s² + B_d s + K' (K' = K_d − k > 0, N/mm)
    decays at σ = 4/t_s.

    With w = 1/√M_d: if ζ²K_d ≥ K' the held loop's roots are real and −σ is the slower root of
    s² + 2ζ√K_d·w·s + K'w², so K'w² − 2ζσ√K_d·w + σ² = 0, whose larger root
    w = σ(ζ√K_d + √(ζ²K_d − K'))/K' makes it the slower one; otherwise the roots are complex
    and σ = B_d/(2M_d) = ζ√K_d·w."""
    kd, k_loop = (np.asarray(x, dtype=float) for x in (impedance_stiffness, loop_stiffness))
    sigma = slowest_decay_rate(settling_time_s)
    z = check_number("control.damping_ratio", damping_ratio, "", minimum=0.0, exclusive=True)
    root_kd = np.sqrt(kd)
    real = z * z * kd >= k_loop
    w = np.where(real, sigma * (z * root_kd + np.sqrt(np.maximum(z * z * kd - k_loop, 0.0)))
                 / k_loop, sigma / (z * root_kd))
    inertia = 1.0 / w ** 2
    return inertia, 2.0 * z * np.sqrt(kd * inertia)


def tension_loop_poles(inertia: object, damping: object, loop_stiffness: object) -> np.ndarray:
    """The roots (1/s, complex, (n, 2), slow one first) of M_d s² + B_d s + K' per cable."""
    m, b, k = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in
                                    (inertia, damping, loop_stiffness)))
    root = np.sqrt((b * b - 4.0 * m * k).astype(complex))
    poles = np.stack([(-b + root) / (2.0 * m), (-b - root) / (2.0 * m)], axis=-1)
    slow_first = np.argsort(-poles.real, axis=-1)  # the slowest has the largest real part
    return np.take_along_axis(poles, slow_first, axis=-1)


@dataclasses.dataclass(frozen=True)
class ImpedanceDesign:
    """M_d, B_d, K_d per cable (arrays (12,)) and where they came from."""

    #: k = EA/ℓ of the model in use (N/mm)
    cable_stiffness: np.ndarray
    #: relative uncertainty u of each k (the margin must hold at k·(1 + u))
    uncertainty: np.ndarray
    inertia: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    #: β when K_d comes from it, None when K_d is the config's explicit control.stiffness
    stiffening: float | None
    #: settling time and damping ratio when M_d and B_d come from them, else None
    settling_time_s: float | None
    damping_ratio: float | None
    min_margin: float

    @property
    def margin(self) -> np.ndarray:
        """K_d/k − 1 per cable: how far the tension loop is from instability."""
        return self.stiffness / self.cable_stiffness - 1.0

    @property
    def margin_at_uncertainty(self) -> np.ndarray:
        """K_d/(k·(1 + u)) − 1 per cable: the margin left if each k is really k·(1 + u)."""
        return self.stiffness / (self.cable_stiffness * (1.0 + self.uncertainty)) - 1.0

    @property
    def cable_stiffening(self) -> np.ndarray:
        """k'/k = 1/(1 − k/K_d) per cable: how many times stiffer each cable is at rest."""
        return 1.0 / (1.0 - self.cable_stiffness / self.stiffness)

    @property
    def poles(self) -> np.ndarray:
        """Roots of M_d s² + B_d s + (K_d − k) per cable (1/s), (12, 2), slow one first."""
        return tension_loop_poles(self.inertia, self.damping,
                                  self.stiffness - self.cable_stiffness)

    @property
    def free_damping_ratio(self) -> np.ndarray:
        """ζ = B_d/(2√(K_d·M_d)) per cable: the least damped the loop is (the arm free)."""
        return self.damping / (2.0 * np.sqrt(self.stiffness * self.inertia))

    @property
    def settling_time(self) -> np.ndarray:
        """4/σ per cable (s), σ the slowest pole's decay rate (inf if the loop is unstable)."""
        decay = -self.poles[:, 0].real
        with np.errstate(divide="ignore"):
            return np.where(decay > 0, SETTLING_TIME_CONSTANTS / np.maximum(decay, 1e-300),
                            np.inf)

    def check(self) -> None:
        """Refuse an unstable tension loop (:func:`check_stability`) and a margin below
        ``control.min_margin`` at k·(1 + u), naming the cable (:class:`InputError`)."""
        check_stability(self.inertia, self.damping, self.stiffness, self.cable_stiffness)
        worst = self.margin_at_uncertainty
        c = int(np.argmin(worst))
        if worst[c] >= self.min_margin:
            return
        u = float(self.uncertainty[c])
        at = f"k·(1 + {u:g}) = {self.cable_stiffness[c] * (1 + u):.4g} N/mm" if u else \
            f"k = {self.cable_stiffness[c]:.4g} N/mm"
        # the largest β that passes: β/(β − 1) ≥ (1 + min_margin)(1 + u)
        ratio = (1.0 + self.min_margin) * (1.0 + u)
        fix = (f"lower control.stiffening to at most {ratio / (ratio - 1.0):.3g}"
               if self.stiffening is not None else
               f"raise its control.stiffness to at least "
               f"{ratio * self.cable_stiffness[c]:.4g} N/mm")
        raise InputError(
            f"cable {c + 1:02d}: the impedance's stability margin K_d/k − 1 is "
            f"{100 * worst[c]:.3g} % at {at} (K_d = {self.stiffness[c]:.4g} N/mm), below "
            f"control.min_margin = {100 * self.min_margin:g} %: {fix}, or calibrate k")

    def describe(self) -> str:
        """One line for the person at the shell: β or explicit K_d, the margin, the poles."""
        source = (f"K_d = k·β/(β − 1), β = {self.stiffening:g}" if self.stiffening is not None
                  else "K_d explicit (control.stiffness)")
        margin = f"margin K_d/k − 1 = {_span(100 * self.margin, '.3g')} %"
        if self.uncertainty.any():
            margin += f" ({_span(100 * self.margin_at_uncertainty, '.3g')} % at k·(1 + u))"
        poles = self.poles
        slow, fast = poles[:, 0], poles[:, 1]
        return (f"{source}; {margin}, min {100 * self.min_margin:g} %; poles of "
                f"M_d s² + B_d s + (K_d − k) {_poles(slow)} and {_poles(fast)} 1/s (2 % settling "
                f"{_span(self.settling_time, '.3g')} s); damping ratio "
                f"{_span(self.free_damping_ratio, '.3g')} with the arm free")

    def summary(self) -> dict:
        """JSON-ready values (lists per cable)."""
        poles = self.poles
        return {
            "stiffening": self.stiffening,
            "cable_stiffness_n_mm": self.cable_stiffness.tolist(),
            "cable_stiffness_rel_uncertainty": self.uncertainty.tolist(),
            "stiffness_n_mm": self.stiffness.tolist(),
            "inertia_n_s2_mm": self.inertia.tolist(),
            "damping_n_s_mm": self.damping.tolist(),
            "margin": self.margin.tolist(),
            "margin_at_uncertainty": self.margin_at_uncertainty.tolist(),
            "min_margin": self.min_margin,
            "settling_time_s": self.settling_time.tolist(),
            "free_damping_ratio": self.free_damping_ratio.tolist(),
            "poles_real": poles.real.tolist(),
            "poles_imag": poles.imag.tolist(),
        }


def _span(values: np.ndarray, fmt: str) -> str:
    lo, hi = float(np.min(values)), float(np.max(values))
    same = format(lo, fmt) == format(hi, fmt)
    return format(lo, fmt) if same else f"{format(lo, fmt)}…{format(hi, fmt)}"


def _poles(poles: np.ndarray) -> str:
    re = _span(poles.real, ".3g")
    im = float(np.max(np.abs(poles.imag) / np.maximum(np.abs(poles), 1e-300)))
    return re if im < 1e-6 else f"{re} ± {_span(np.abs(poles.imag), '.3g')}j"


def impedance_design(settings: ControlSettings, arm: ArmParameters) -> ImpedanceDesign:
    """M_d, B_d, K_d for the arm in use: K_d = k·β/(β − 1) from ``control.stiffening`` unless
    ``control.stiffness`` gives it per cable; M_d and B_d from ``control.settling_time_s`` and
    ``control.damping_ratio`` unless ``control.inertia`` and ``control.damping`` give them.
    Not checked (:meth:`ImpedanceDesign.check`): impedance off needs no stable loop."""
    k = np.asarray(arm.arrays.cable_stiffness, dtype=float)
    u = np.asarray(arm.cable_rigidity_rel_uncertainty, dtype=float)
    explicit_kd = bool(settings.stiffness)
    kd = (np.asarray(settings.stiffness, dtype=float) if explicit_kd
          else impedance_for_stiffening(k, settings.stiffening))
    given = {name: bool(getattr(settings, name)) for name in ("inertia", "damping")}
    if given["inertia"] != given["damping"]:
        missing, there = ("damping", "inertia") if given["inertia"] else ("inertia", "damping")
        raise InputError(f"control.{there} is given but control.{missing} is not: give both "
                         f"(M_d and B_d) or neither (both from control.settling_time_s and "
                         f"control.damping_ratio)")
    if given["inertia"]:
        inertia = np.asarray(settings.inertia, dtype=float)
        damping = np.asarray(settings.damping, dtype=float)
    else:
        # K' = K_d − k ≤ 0 is an unstable loop whatever M_d, B_d: keep them finite and
        # positive, and let check() name the cable
        loop = np.where(kd > k, kd - k, np.abs(k) * 1e-9)
        inertia, damping = inertia_and_damping(kd, loop, settings.settling_time_s,
                                               settings.damping_ratio)
    derived = not given["inertia"]
    return ImpedanceDesign(k, u, inertia, damping, kd,
                           None if explicit_kd else float(settings.stiffening),
                           float(settings.settling_time_s) if derived else None,
                           float(settings.damping_ratio) if derived else None,
                           float(settings.min_margin))
