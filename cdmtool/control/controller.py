"""The impedance controller of the 12 cables: one call per control tick (Section 4).

Per tick, for every cable: filter the measured tension, ΔF = F_e − F_d (Eq. 29's input), the
admittance gives e and ė (Eqs. 31–33), X_c = X_d + e (Eq. 34), v_c = v_d + ė (Eq. 37), and the
velocity loop turns (X_c, v_c) and the measured (X, v) into a C610 current. The controller has
no clock and does no I/O: the same object drives the simulated arm and the real one.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cdmtool.control import kernels
from cdmtool.control.design import impedance_design
from cdmtool.control.impedance import AdmittanceFilter, TensionFilter, admittance_coefficients
from cdmtool.control.settings import ControlSettings
from cdmtool.control.velocity import DriveFeedForward, VelocityLoop
from cdmtool import jit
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
        """M_d, B_d, K_d come from the arm in use (:func:`~cdmtool.control.design.
        impedance_design`); with impedance on they must pass its check (a stable tension loop,
        the margin). ``check=False`` bypasses it (only to show that the check is real: the
        loop then diverges)."""
        self.settings = settings
        self.period = check_positive("control period", period, "s")
        n = len(arm.motor.direction)
        #: M_d, B_d, K_d per cable and where they came from
        self.design = design = impedance_design(settings, arm)
        if settings.impedance and check:
            design.check()
        self.admittance = AdmittanceFilter(admittance_coefficients(
            design.inertia, design.damping, design.stiffness, self.period))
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
        self._feed, self._zeros = np.zeros(n), np.zeros(n)
        self._kernel = jit.compiled_module(kernels).controller_tick
        f, a, loop = self.tension_filter, self.admittance, self.velocity_loop
        #: the kernel's parameter tuple (:data:`cdmtool.control.kernels.PARAMETERS`)
        self.parameters = (bool(settings.impedance), f.alpha, *a.coefficients, *loop.gains,
                           *loop.feed_forward_coefficients)
        #: the kernel's state tuple (:data:`cdmtool.control.kernels.STATE`): the objects' own
        #: arrays, updated in place
        self.state = (f.value, f.last, f.started, *a.history, a.compensation,
                      a.compensation_rate, loop.integral, loop.feedback, loop.unmeasured,
                      loop.current, loop.saturated)

    def outputs(self) -> tuple:
        """The kernel's output arrays: :attr:`output`'s and a scratch array."""
        out = self.output
        return (out.x_command, out.v_command, out.tension_error, out.compensation, out.current,
                out.current_counts, self._feed)

    def reset(self) -> None:
        self.admittance.reset()
        self.tension_filter.reset()
        self.velocity_loop.reset()

    def tick(self, x_desired: np.ndarray, v_desired: np.ndarray, x: np.ndarray, v: np.ndarray,
             tension: np.ndarray, tension_desired: np.ndarray,
             a_desired: np.ndarray | None = None,
             measured: np.ndarray | None = None) -> ControlOutput:
        """One control tick for every cable (mm, mm/s, N); returns :attr:`output`.
        ``a_desired`` (mm/s², the profile's acceleration), if given, is fed forward;
        ``measured`` (per cable, nonzero: default all): X and v are new readings, where not
        the velocity loop's feedback part is held (:func:`cdmtool.control.kernels.
        velocity_loop`)."""
        use_a = a_desired is not None and bool(self.velocity_loop.feed_forward.inertia)
        x_desired, v_desired, x, v = (np.ascontiguousarray(a, dtype=float)
                                      for a in (x_desired, v_desired, x, v))
        self._kernel(self.parameters, self.state, x_desired, v_desired, x, v,
                     self.velocity_loop.all_measured if measured is None else
                     np.ascontiguousarray(measured, dtype=np.int64), *(
                         np.ascontiguousarray(a, dtype=float) for a in (
                             tension, tension_desired,
                             self._zeros if a_desired is None else a_desired)),
                     use_a, *self.outputs())
        return self.output
