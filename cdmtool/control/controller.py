"""The impedance controller of the 12 cables: one call per control tick (Section 4).

Per tick, for every cable: filter the measured tension, ΔF = F_e − F_d (Eq. 29's input), the
admittance gives e and ė (Eqs. 31–33), X_c = X_d + e (Eq. 34), v_c = v_d + ė (Eq. 37), and the
velocity loop turns (X_c, v_c) and the measured (X, v) into a C610 current. The controller has
no clock and does no I/O: the same object drives the simulated arm and the real one.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cdmtool.control.impedance import (
    AdmittanceFilter,
    TensionFilter,
    admittance_coefficients,
    check_stability,
)
from cdmtool.control.settings import ControlSettings
from cdmtool.control.velocity import DriveFeedForward, VelocityLoop, quantize_current
from cdmtool.model.parameters import ArmParameters
from cdmtool.params import check_positive


@dataclasses.dataclass
class ControlOutput:
    """What one tick computed, per cable (arrays updated in place each tick)."""

    x_command: np.ndarray
    v_command: np.ndarray
    tension_error: np.ndarray
    compensation: np.ndarray
    current: np.ndarray
    #: the current as the C610 takes it (int16, 1000 per A)
    current_counts: np.ndarray


class ImpedanceController:
    """Impedance control (or, with ``settings.impedance`` off, plain profile tracking)."""

    def __init__(self, settings: ControlSettings, arm: ArmParameters, period: float = 1e-3, *,
                 check: bool = True):
        """``check=False`` bypasses :func:`check_stability` (only to show that the check is
        real: the loop then diverges)."""
        self.settings = settings
        self.period = check_positive("control period", period, "s")
        n = len(arm.motor.direction)
        if settings.impedance and check:
            check_stability(settings.inertia, settings.damping, settings.stiffness,
                            arm.arrays.cable_stiffness)
        self.admittance = AdmittanceFilter(admittance_coefficients(
            settings.inertia, settings.damping, settings.stiffness, self.period))
        self.tension_filter = TensionFilter(settings.tension_filter_s, self.period, n)
        motor = arm.motor
        self.velocity_loop = VelocityLoop(
            n, self.period, settings.position_gain, settings.velocity_gain,
            settings.velocity_integral_gain, min(settings.max_current, motor.max_current),
            DriveFeedForward(np.asarray(motor.direction, dtype=float), motor.lead,
                             motor.torque_constant, motor.viscous_friction,
                             motor.rotor_inertia * motor.gear_ratio ** 2,
                             motor.coulomb_friction,
                             motor.screw_friction * motor.screw_radius * 1e-3))
        zeros = [np.zeros(n) for _ in range(5)]
        self.output = ControlOutput(*zeros, np.zeros(n, dtype=np.int16))
        self._scratch = np.zeros(n)

    def reset(self) -> None:
        self.admittance.reset()
        self.tension_filter.reset()
        self.velocity_loop.reset()

    def tick(self, x_desired: np.ndarray, v_desired: np.ndarray, x: np.ndarray, v: np.ndarray,
             tension: np.ndarray, tension_desired: np.ndarray,
             a_desired: np.ndarray | None = None) -> ControlOutput:
        """One control tick for every cable (mm, mm/s, N); returns :attr:`output`.
        ``a_desired`` (mm/s², the profile's acceleration), if given, is fed forward."""
        out = self.output
        filtered = self.tension_filter.update(tension)
        np.subtract(filtered, tension_desired, out=out.tension_error)
        if self.settings.impedance:
            e, rate = self.admittance.update(out.tension_error)
            out.compensation[:] = e
            np.add(x_desired, e, out=out.x_command)
            np.add(v_desired, rate, out=out.v_command)
        else:
            out.x_command[:] = x_desired
            out.v_command[:] = v_desired
        current = self.velocity_loop.update(out.x_command, out.v_command, x, v, filtered,
                                            a_desired)
        out.current[:] = current
        quantize_current(current, out.current_counts, self._scratch)
        return out
