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

Vectorized over the cables; no I/O, no clock; ``update`` allocates nothing.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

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

    def current(self, velocity_mm_s: np.ndarray, tension_n: np.ndarray, out: np.ndarray,
                acceleration_mm_s2: np.ndarray | None = None,
                scratch: np.ndarray | None = None) -> np.ndarray:
        """Current [A] that turns the output at ``velocity_mm_s`` of cable (and accelerates it at
        ``acceleration_mm_s2``) against the inertia, the viscous friction, the Coulomb and screw
        friction τ_c + μ·r_s·T in the direction of motion, and the lead screw's load
        s_c·T·l_s/(2π) (Eq. 35), into ``out``."""
        # ω = s_c·v·2π/l_s (rad/s); τ = J·ω̇ + b·ω + s_c·T·l_s/(2π) + sgn(ω)·(τ_c + μ·r_s·T)
        w_per_v = 2.0 * math.pi / self.lead
        nm_per_n = self.lead * 1e-3 / (2.0 * math.pi)
        kt = self.torque_constant
        np.multiply(velocity_mm_s, self.viscous * w_per_v / kt, out=out)
        if acceleration_mm_s2 is not None and self.inertia:
            out += acceleration_mm_s2 * (self.inertia * w_per_v / kt)
        if self.coulomb or self.screw_friction_arm:
            tmp = np.empty_like(out) if scratch is None else scratch
            # sgn(v) faded in over ±friction_speed, times (τ_c + μ·r_s·T)/K_t
            np.multiply(velocity_mm_s, 1.0 / self.friction_speed, out=tmp)
            np.clip(tmp, -1.0, 1.0, out=tmp)
            tmp *= self.coulomb / kt + np.abs(tension_n) * (self.screw_friction_arm / kt)
            out += tmp
        out += tension_n * (nm_per_n / kt)
        out *= self.direction
        return out


def quantize_current(current_a: np.ndarray, out: np.ndarray | None = None,
                     scratch: np.ndarray | None = None) -> np.ndarray:
    """Currents [A] as the C610 takes them: int16 counts, 1000 per A, rounded to the nearest
    count and clamped to ±10000 (into ``out``, an int16 array, if given; ``scratch``, a float
    array of the same shape, avoids allocating)."""
    counts = np.multiply(current_a, C610_COUNTS_PER_A, out=scratch)
    np.rint(counts, out=counts)
    np.clip(counts, -C610_MAX_COUNTS, C610_MAX_COUNTS, out=counts)
    if out is None:
        return counts.astype(np.int16)
    np.copyto(out, counts, casting="unsafe")
    return out


class VelocityLoop:
    """PI velocity control with a position term and feed-forward, per cable (see module doc).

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
        self.saturated = np.zeros(n, dtype=bool)
        self._error = np.zeros(n)
        self._ff = np.zeros(n)
        self._grow = np.zeros(n, dtype=bool)
        self._magnitude = np.zeros(n)
        self._scratch = np.zeros(n)

    def reset(self) -> None:
        self.current[:] = 0.0
        self.integral[:] = 0.0
        self.saturated[:] = False

    def update(self, x_command: np.ndarray, v_command: np.ndarray, x: np.ndarray,
               v: np.ndarray, tension: np.ndarray, a_command: np.ndarray | None = None
               ) -> np.ndarray:
        """One tick: the current [A] per cable (clamped to ±max_current), updated in place;
        ``a_command`` [mm/s²], if given, adds the feed-forward of the acceleration."""
        err, i = self._error, self.current
        # v_ref − v = v_c + k_x·(X_c − X) − v
        np.subtract(x_command, x, out=err)
        err *= self.k_x
        err += v_command
        err -= v
        self.feed_forward.current(v_command, tension, self._ff, a_command, self._scratch)
        # i before the integrator's new step, to decide whether it may grow
        np.multiply(err, self.k_p, out=i)
        i += self._ff
        i += self.integral
        # anti-windup: integrate unless the output is saturated and the error pushes it further
        np.multiply(err, i, out=self._ff)
        np.greater(self._ff, 0.0, out=self._grow)
        np.abs(i, out=self._magnitude)
        np.greater(self._magnitude, self.max_current, out=self.saturated)
        self._grow &= self.saturated
        np.multiply(err, self.k_i * self.period, out=self._ff)
        np.copyto(self._ff, 0.0, where=self._grow)
        self.integral += self._ff
        i += self._ff
        np.clip(i, -self.max_current, self.max_current, out=i)
        return i
