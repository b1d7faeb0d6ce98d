"""Position-based impedance control, the outer tension loop (Section 4, Eqs. 28–34, 37).

Each cable's tension error ΔF = F_e − F_d (measured minus desired, N) drives the admittance

    H(s) = E(s)/ΔF(s) = 1/(M_d s² + B_d s + K_d)                                  (Eq. 29)

whose output e (mm) offsets the planned slider position and velocity: X_c = X_d + e (Eq. 34),
v_c = v_d + ė (Eq. 37). Discretized with the bilinear transform s → (2/T)(z − 1)/(z + 1)
(Eqs. 31–33):

    w1 = 4M + 2BT + KT²,  w2 = 2KT² − 8M,  w3 = KT² + 4M − 2BT,
    e(n) = [T²(ΔF(n) + 2ΔF(n−1) + ΔF(n−2)) − w2·e(n−1) − w3·e(n−2)] / w1.

ė comes from the same transform applied to s·H(s), whose numerator is 2T(z² − 1):

    ė(n) = [2T(ΔF(n) − ΔF(n−2)) − w2·ė(n−1) − w3·ė(n−2)] / w1,

which equals the trapezoidal derivative of e, ė(n) = (2/T)(e(n) − e(n−1)) − ė(n−1): e and ė
stay consistent (the integral of ė over the samples is e). A constant ΔF settles at e = ΔF/K_d.

With the slider position-controlled, a cable of stiffness k = EA/ℓ under this compensation
behaves quasi-statically as k/(1 − k/K_d): positive feedback on tension, which stiffens the arm,
and the tension loop M_d s² + B_d s + (K_d − k) is stable only for K_d > k, B_d > 0, M_d > 0
(:func:`check_stability`).

Everything here is vectorized over the 12 cables and does no I/O; ``update`` allocates nothing
(the per-sample math is :mod:`cdmtool.control.kernels`, compiled).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cdmtool.control import kernels
from cdmtool.errors import InputError
from cdmtool import jit
from cdmtool.params import check_finite


@dataclasses.dataclass(frozen=True)
class AdmittanceCoefficients:
    """The discrete admittance of Eqs. 31–33 per cable, normalized by w1 (arrays of shape (n,)).

    e(n) = b0·ΔF(n) + b1·ΔF(n−1) + b2·ΔF(n−2) − a1·e(n−1) − a2·e(n−2), and ė(n) the same with
    numerator (d0, 0, −d0).
    """

    b0: np.ndarray
    b1: np.ndarray
    b2: np.ndarray
    a1: np.ndarray
    a2: np.ndarray
    #: numerator of the velocity filter s·H(s): 2T/w1
    d0: np.ndarray


def admittance_coefficients(inertia: object, damping: object, stiffness: object,
                            period: float) -> AdmittanceCoefficients:
    """Bilinear-transform coefficients of H(s) = 1/(M_d s² + B_d s + K_d) (Eqs. 31–33).

    ``inertia`` M_d [N·s²/mm], ``damping`` B_d [N·s/mm], ``stiffness`` K_d [N/mm] per cable;
    ``period`` T [s]. Equal to ``scipy.signal.cont2discrete(([1], [M, B, K]), T, 'bilinear')``.
    """
    m, b, k = (np.atleast_1d(np.asarray(x, dtype=float)) for x in (inertia, damping, stiffness))
    t = float(period)
    w1 = 4.0 * m + 2.0 * b * t + k * t * t
    w2 = 2.0 * k * t * t - 8.0 * m
    w3 = k * t * t + 4.0 * m - 2.0 * b * t
    g = t * t / w1
    return AdmittanceCoefficients(g, 2.0 * g, g.copy(), w2 / w1, w3 / w1, 2.0 * t / w1)


def check_stability(inertia: object, damping: object, stiffness: object,
                    cable_stiffness: object) -> None:
    """Refuse impedance parameters whose tension loop is unstable.

    With the slider position-controlled the loop is M_d s² + B_d s + (K_d − k), k = EA/ℓ the
    cable's stiffness [N/mm]: stable only for M_d > 0, B_d > 0 and K_d > k. Raises
    :class:`InputError` naming the cable and its k.
    """
    m, b, kd, k = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in
                                        (inertia, damping, stiffness, cable_stiffness)))
    for name, values in (("M_d", m), ("B_d", b), ("K_d", kd)):
        check_finite(values, lambda i, name=name: f"{name} of cable {i[0] + 1:02d}")
    for c in range(k.size):
        cable = f"cable {c + 1:02d}"
        if m[c] <= 0 or b[c] <= 0:
            raise InputError(f"{cable}: the impedance needs M_d > 0 and B_d > 0 "
                             f"(got M_d = {m[c]:g} N·s²/mm, B_d = {b[c]:g} N·s/mm)")
        if kd[c] <= k[c]:
            raise InputError(
                f"{cable}: K_d = {kd[c]:g} N/mm must exceed the cable's stiffness "
                f"k = EA/ℓ = {k[c]:.4g} N/mm, or the tension loop M_d s² + B_d s + (K_d − k) "
                "is unstable")


class AdmittanceFilter:
    """The outer tension loop of n cables: ΔF in, the compensation e and its rate ė out
    (:func:`cdmtool.control.kernels.admittance`)."""

    def __init__(self, coefficients: AdmittanceCoefficients):
        self.c = coefficients
        n = coefficients.b0.size
        self.compensation = np.zeros(n)       # e(n), mm
        self.compensation_rate = np.zeros(n)  # ė(n), mm/s
        #: ΔF, e and ė at n−1 and n−2
        self.history = tuple(np.zeros(n) for _ in range(6))
        c = coefficients
        self.coefficients = tuple(np.ascontiguousarray(a, dtype=float)
                                  for a in (c.b0, c.b1, c.b2, c.a1, c.a2, c.d0))
        self._kernel = jit.compiled_module(kernels).admittance

    def reset(self) -> None:
        for a in (self.compensation, self.compensation_rate, *self.history):
            a[:] = 0.0

    def update(self, tension_error: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One sample: ΔF(n) (N, (n,)) → (e(n) mm, ė(n) mm/s), arrays updated in place."""
        self._kernel(*self.coefficients, *self.history,
                     np.ascontiguousarray(tension_error, dtype=float), self.compensation,
                     self.compensation_rate)
        return self.compensation, self.compensation_rate


class TensionFilter:
    """First-order low-pass of the measured tensions before ΔF (time constant τ, s).

    Discretized with the bilinear transform too: y(n) = y(n−1) + α·(x(n) + x(n−1) − 2y(n−1))/2
    with α = 2T/(2τ + T); τ = 0 passes the tensions through
    (:func:`cdmtool.control.kernels.tension_filter`).
    """

    def __init__(self, time_constant: float, period: float, n: int):
        self.alpha = 2.0 * period / (2.0 * time_constant + period)
        self.value = np.zeros(n)
        self.last = np.zeros(n)
        #: [0] until the first sample after a reset, which passes through
        self.started = np.zeros(1, dtype=np.int64)
        self._kernel = jit.compiled_module(kernels).tension_filter

    def reset(self, tension: np.ndarray | None = None) -> None:
        self.started[0] = tension is not None
        if tension is not None:
            self.value[:] = tension
            self.last[:] = tension

    def update(self, tension: np.ndarray) -> np.ndarray:
        self._kernel(self.alpha, self.value, self.last, self.started,
                     np.ascontiguousarray(tension, dtype=float))
        return self.value
