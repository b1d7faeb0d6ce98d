"""The inner loop per motor: cable velocity control with a position term, giving a C610 current.

The C610 takes only a torque current, so the host closes the velocity loop (Section 4, Eq. 37).
Per cable, with the commanded position X_c and velocity v_c of the outer loop and the measured
X and v (from the rotor angle and speed, Eqs. 35–36):

    v_ref = v_c + k_x·(X_c − X)
    i     = i_ff + k_p·(v_ref − v) + ∫ k_i·(v_ref − v) dt,    clamped to ±i_max

where the feed-forward i_ff is what the drive needs to turn at v_c against its viscous friction
and to hold the measured tension on the lead screw. The integral stops while the output is
saturated in the direction it would grow (conditional integration: anti-windup). The current is
then quantized as the C610 takes it: a signed 16-bit value, 10000 = 10 A.

Vectorized over the cables; no I/O, no clock; ``update`` allocates nothing (the math is
:mod:`cdmtool.control.kernels`, compiled).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cdmtool.control import kernels
from cdmtool import jit

#: C610 command scale: counts per ampere (−10000…10000 = −10…10 A)
C610_COUNTS_PER_A = 1000.0
C610_MAX_COUNTS = 10000


@dataclasses.dataclass(frozen=True)
class DriveFeedForward:
    """What the drive model says a current does (per cable arrays or scalars).

    ``direction`` s_c, ``lead`` l_s [mm/rev], ``torque_constant`` [N·m/A] and ``viscous`` friction
    [N·m·s/rad] at the gearbox output.
    """

    direction: np.ndarray
    lead: float
    torque_constant: float
    viscous: float
    #: inertia at the gearbox output, rotor_inertia·gear² [kg·m²] (0: no acceleration term)
    inertia: float = 0.0
    #: Coulomb friction at the output [N·m] and the screw thread's μ·r_s [m] (friction μ·r_s·T)
    coulomb: float = 0.0
    screw_friction_arm: float = 0.0
    #: below this commanded speed [mm/s] the friction term fades linearly to 0 (no chatter at rest)
    friction_speed: float = 0.05

    @property
    def coefficients(self) -> tuple:
        """The kernel's coefficients (:func:`cdmtool.control.kernels.feed_forward`): direction,
        viscous and inertia terms per mm/s and mm/s², friction on?, 1/friction speed, Coulomb
        and screw friction, the screw's load, each in A."""
        # ω = s_c·v·2π/l_s (rad/s); τ = J·ω̇ + b·ω + s_c·T·l_s/(2π) + sgn(ω)·(τ_c + μ·r_s·T)
        w_per_v = 2.0 * math.pi / self.lead
        nm_per_n = self.lead * 1e-3 / (2.0 * math.pi)
        kt = self.torque_constant
        return (np.asarray(self.direction, dtype=float), self.viscous * w_per_v / kt,
                self.inertia * w_per_v / kt, bool(self.coulomb or self.screw_friction_arm),
                1.0 / self.friction_speed, self.coulomb / kt, self.screw_friction_arm / kt,
                nm_per_n / kt)

    def current(self, velocity_mm_s: np.ndarray, tension_n: np.ndarray, out: np.ndarray,
                acceleration_mm_s2: np.ndarray | None = None,
                scratch: np.ndarray | None = None) -> np.ndarray:
        """Current [A] that turns the output at ``velocity_mm_s`` of cable (and accelerates it at
        ``acceleration_mm_s2``) against the inertia, the viscous friction, the Coulomb and screw
        friction τ_c + μ·r_s·T in the direction of motion, and the lead screw's load
        s_c·T·l_s/(2π) (Eq. 35), into ``out``. (``scratch`` is no longer needed.)"""
        v = np.ascontiguousarray(velocity_mm_s, dtype=float)
        a = v if acceleration_mm_s2 is None else \
            np.ascontiguousarray(acceleration_mm_s2, dtype=float)
        direction = np.broadcast_to(np.asarray(self.direction, dtype=float), v.shape)
        coefficients = (np.ascontiguousarray(direction),) + self.coefficients[1:]
        _kernels().feed_forward(*coefficients, v, np.ascontiguousarray(tension_n, dtype=float),
                                a, acceleration_mm_s2 is not None and bool(self.inertia), out)
        return out


def _kernels():
    return jit.compiled_module(kernels)


def quantize_current(current_a: np.ndarray, out: np.ndarray | None = None,
                     scratch: np.ndarray | None = None) -> np.ndarray:
    """Currents [A] as the C610 takes them: int16 counts, 1000 per A, rounded to the nearest
    count and clamped to ±10000 (into ``out``, an int16 array, if given; ``scratch`` is no
    longer needed)."""
    current = np.ascontiguousarray(current_a, dtype=float)
    counts = np.empty(current.shape, dtype=np.int16) if out is None else out
    _kernels().quantize(current.reshape(-1), counts.reshape(-1))
    return counts


class VelocityLoop:
    """PI velocity control with a position term and feed-forward, per cable (see module doc;
    :func:`cdmtool.control.kernels.velocity_loop`).

    ``position_gain`` k_x [1/s], ``proportional`` k_p [A·s/mm], ``integral`` k_i [A/mm],
    ``max_current`` [A]; ``period`` T [s].
    """

    def __init__(self, n: int, period: float, position_gain: float, proportional: float,
                 integral: float, max_current: float, feed_forward: DriveFeedForward):
        self.period = float(period)
        self.k_x, self.k_p, self.k_i = float(position_gain), float(proportional), float(integral)
        self.max_current = float(max_current)
        self.feed_forward = feed_forward
        self.current = np.zeros(n)
        self.integral = np.zeros(n)
        #: the feedback part k_p·e_v + ∫ of the last tick each cable was measured (held
        #: while its readings are not new)
        self.feedback = np.zeros(n)
        #: the ticks each cable was not measured at since the reset
        self.unmeasured = np.zeros(n, dtype=np.int64)
        self.saturated = np.zeros(n, dtype=bool)
        self._ff = np.zeros(n)
        self._zeros = np.zeros(n)
        #: ``measured`` when every reading is new (the kernels take the flags as int64, as
        #: the link files them: one compiled version, no conversion in the loop)
        self.all_measured = np.ones(n, dtype=np.int64)
        #: the kernels' gains (k_x, k_p, k_i·T, max_current) and feed-forward coefficients
        self.gains = (self.k_x, self.k_p, self.k_i * self.period, self.max_current)
        self.feed_forward_coefficients = (np.ascontiguousarray(np.broadcast_to(
            np.asarray(feed_forward.direction, dtype=float), (n,))),) + \
            feed_forward.coefficients[1:]
        k = _kernels()
        self._feed_forward, self._loop = k.feed_forward, k.velocity_loop

    def reset(self) -> None:
        self.current[:] = 0.0
        self.integral[:] = 0.0
        self.feedback[:] = 0.0
        self.unmeasured[:] = 0
        self.saturated[:] = False

    def update(self, x_command: np.ndarray, v_command: np.ndarray, x: np.ndarray,
               v: np.ndarray, tension: np.ndarray, a_command: np.ndarray | None = None,
               measured: np.ndarray | None = None) -> np.ndarray:
        """One tick: the current [A] per cable (clamped to ±max_current), updated in place;
        ``a_command`` [mm/s²], if given, adds the feed-forward of the acceleration;
        ``measured`` (per cable, nonzero: default all): X and v are new readings (where not,
        the feedback part is held)."""
        v_command = np.ascontiguousarray(v_command, dtype=float)
        self._feed_forward(*self.feed_forward_coefficients, v_command,
                           np.ascontiguousarray(tension, dtype=float),
                           self._zeros if a_command is None else
                           np.ascontiguousarray(a_command, dtype=float),
                           a_command is not None and bool(self.feed_forward.inertia), self._ff)
        self._loop(*self.gains, np.ascontiguousarray(x_command, dtype=float), v_command,
                   np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(v, dtype=float),
                   self.all_measured if measured is None else
                   np.ascontiguousarray(measured, dtype=np.int64),
                   self._ff, self.integral, self.feedback, self.unmeasured, self.current,
                   self.saturated)
        return self.current
