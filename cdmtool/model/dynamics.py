"""Light dynamics of the arm and its 12 drives, for closed-loop work at a 1 kHz control rate.

* Motors: the C610 current command i (A, clamped to ±max_current) gives the gearbox output a
  torque K_t·i; the output (rotor inertia × gear², viscous and Coulomb friction) turns the lead
  screw, which moves the slider by X = s_c·θ_M/(2π)·l_s (Eq. 35). The cable's tension pulls
  back with s_c·T·l_s/(2π). The screw self-locks: its thread's friction μ·r_s·T grows with the
  tension and exceeds that pull (μ > tan λ), so a motor at zero current holds its cable at any
  tension; the gearbox adds a constant Coulomb friction τ_c. Driving needs
  K_t·i > τ_c + T·(μ·r_s + l_s/2π): 10 A pull in up to ≈ 3100 N with the defaults.
* Cables: elastic, pretensioned, no compression: T_c = max(0, T_pre + k_c·(l_c(q) − l_c(0) + X_c)).
* Links: rigid, with their masses, centres of mass and transverse inertias (and a point load at
  the end), joint viscous damping, gravity along −z and an optional end force;
  M(q)·q̈ = −∂V/∂q − D·q̇ with V the potential energy of :mod:`cdmtool.model.statics` (the
  velocity-product terms of M are neglected: the arm moves slowly). At rest the dynamics
  therefore settle exactly where :func:`~cdmtool.model.statics.static_equilibrium` says.

Integration: semi-implicit (symplectic) Euler in ``substeps`` steps per control period, with
the damping and the viscous friction implicit. The default arm's link modes on its cables lie
below 30 Hz near the straight pose (ω·h ≈ 0.2 at 1 kHz, stable up to 2), so one step per
period does; ``substeps`` is chosen from the fastest mode at reset. The hot loop is compiled
(:mod:`cdmtool.model.kernels` through :func:`cdmtool.model.engine.compiled`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cdmtool.errors import InputError, ModelError
from cdmtool import jit
from cdmtool.model import engine
from cdmtool.model.cables import as_cable_values
from cdmtool.model.drive import (
    motor_angle_to_rotor_counts,
    motor_angle_to_slider,
    motor_speed_to_rotor_rpm,
    slider_to_motor_angle,
)
from cdmtool.model.kernels import simulate_work
from cdmtool.model.kinematics import as_joints
from cdmtool.model.parameters import (
    GRAVITY_M_S2,
    N_CABLES,
    N_JOINTS,
    ArmParameters,
    check_slider_travel,
)
from cdmtool.model.statics import end_force, static_equilibrium
from cdmtool.params import check_integer, check_nonnegative, check_number

#: the longest control period (s) and the most sub-steps per period the dynamics accept
MAX_PERIOD, MAX_SUBSTEPS = 1.0, 10_000


@dataclasses.dataclass(frozen=True)
class DynamicsState:
    """What the simulated arm and its drives read at one instant (rad, mm, N, A)."""

    #: simulated time since reset (s)
    time: float
    joints: np.ndarray
    #: rad/s, (8,)
    joint_velocities: np.ndarray
    #: mm, (3,)
    end_point: np.ndarray
    #: gearbox output angles θ_M (rad), (12,)
    motor_angles: np.ndarray
    #: gearbox output speeds (rad/s), (12,)
    motor_speeds: np.ndarray
    #: torque current applied in the last period (A, after clamping), (12,)
    currents: np.ndarray
    #: cable tensions (N), (12,)
    tensions: np.ndarray
    arm: ArmParameters = dataclasses.field(repr=False, compare=False)

    @property
    def slider_positions(self) -> np.ndarray:
        """Slider positions X (mm), (12,) (Eq. 35)."""
        return motor_angle_to_slider(self.motor_angles, self.arm)

    @property
    def slider_velocities(self) -> np.ndarray:
        """Slider velocities (mm/s), (12,)."""
        return motor_angle_to_slider(self.motor_speeds, self.arm)

    @property
    def rotor_angle_counts(self) -> np.ndarray:
        """Rotor angle within one revolution as the C610 reports it, 0..8191, (12,) int."""
        return motor_angle_to_rotor_counts(self.motor_angles, self.arm)

    @property
    def rotor_speed_rpm(self) -> np.ndarray:
        """Rotor speed (rpm, signed), (12,)."""
        return motor_speed_to_rotor_rpm(self.motor_speeds, self.arm)


@dataclasses.dataclass(frozen=True)
class DynamicsRecord:
    """Samples at the end of each control period of :meth:`ArmDynamics.run`."""

    time: np.ndarray
    #: (n, 8) rad
    joints: np.ndarray
    #: (n, 12) mm
    slider_positions: np.ndarray
    #: (n, 12) N
    tensions: np.ndarray


def largest_generalized_eigenvalue(stiffness: np.ndarray, mass: np.ndarray) -> float:
    """The largest λ of K·v = λ·M·v (K symmetric, M symmetric positive definite): the
    largest eigenvalue of L⁻¹·K·L⁻ᵀ with M = L·Lᵀ (Cholesky), as LAPACK's ``sygv`` finds it —
    numpy's own LAPACK, not scipy.linalg, whose import (0.15 s) would delay every process
    that starts the plant, the emulated arm's first of all. Raises numpy's LinAlgError
    when M is not positive definite."""
    inverse = np.linalg.inv(np.linalg.cholesky(mass))
    reduced = inverse @ stiffness @ inverse.T
    return float(np.linalg.eigvalsh(0.5 * (reduced + reduced.T))[-1])


class ArmDynamics:
    """The arm and its 12 motors, advanced one control period at a time.

    ``ArmDynamics(arm, dt=0.001)`` starts at rest in the static equilibrium of the straight
    sliders; ``reset(...)`` restarts it, ``step(currents)`` advances one period. ``substeps``
    (default: automatic) splits each period so that h·ω_max ≤ 0.5 for the fastest mode of the
    links on the cables at the start pose (the method is stable up to 2).
    """

    def __init__(self, arm: ArmParameters, dt: float = 0.001, substeps: int | None = None,
                 load_g: float = 0.0, gravity: float = GRAVITY_M_S2, end_force_n: object = None):
        check_number("dt", dt, "s", minimum=0.0, exclusive=True, maximum=MAX_PERIOD)
        if substeps is not None:
            check_number("substeps", check_integer("substeps", substeps, minimum=1),
                         maximum=MAX_SUBSTEPS)
        self.arm = arm
        self.dt = float(dt)
        self._fixed_substeps = substeps
        self.substeps = substeps or 1
        self._arrays = arm.kernel_arrays
        self._kernels = engine.compiled()
        self._gravity = check_nonnegative("gravity", gravity, "m/s²")
        # the kernel's state [q | q̇ | θ | ω], loads [weights | end force | end mass] and
        # outputs [T | end point | applied currents], each one array (fewer arguments to pass)
        self._state = np.zeros(2 * N_JOINTS + 2 * N_CABLES)
        self._loads = np.zeros(len(arm.link_masses) + 4)
        self._out = np.zeros(2 * N_CABLES + 3)
        # the state and readings before an advance, restored if it fails
        self._saved = (self._state.copy(), self._out.copy())
        self._one = (np.zeros((1, N_CABLES)), np.empty((1, N_JOINTS + 2 * N_CABLES)))
        self._work = simulate_work(N_JOINTS, N_CABLES)
        self._time = 0.0
        self.set_load(load_g, end_force_n)
        self.reset()

    def set_load(self, load_g: float = 0.0, end_force_n: object = None) -> None:
        """Hang ``load_g`` grams on the end point (and push it with ``end_force_n`` N) from now
        on; the sliders and links keep their state."""
        force = end_force(load_g, self._gravity, end_force_n)
        self._load = (float(load_g), end_force_n)
        self._loads[:-4] = np.asarray(self.arm.link_masses) * self._gravity
        self._loads[-4:-1] = force
        self._loads[-1] = self._load[0] * 1e-3

    @jit.compiled_mode
    def reset(self, q: object = None, slider_positions: object = None) -> DynamicsState:
        """Rest at joints q (rad) with the sliders at X (mm, default 0).

        Without q the arm starts at its static equilibrium for those sliders and the load.
        """
        x = np.zeros(N_CABLES) if slider_positions is None else \
            as_cable_values(slider_positions, "slider position")
        if x.ndim != 1:
            raise InputError("give one set of 12 slider positions")
        check_slider_travel(x, self.arm)
        if q is None:
            q = static_equilibrium(self.arm, x, self._load[0], self._gravity, self._load[1]).joints
        joints = as_joints(q)
        self._state[:] = 0.0
        self._state[:N_JOINTS] = joints
        self._state[2 * N_JOINTS:2 * N_JOINTS + N_CABLES] = slider_to_motor_angle(x, self.arm)
        self._out[:] = 0.0
        self._time = 0.0
        self._advance(self._one[0][:0], self._one[1])
        if self._fixed_substeps is None:
            self.substeps = self._stable_substeps(joints, x)
        return self.state

    def _stable_substeps(self, joints: np.ndarray, slider: np.ndarray) -> int:
        """Sub-steps per period that keep h·ω_max ≤ 0.5 at the current pose."""
        q = np.ascontiguousarray(joints)
        tension, grad, hess = np.empty(N_CABLES), np.empty(N_JOINTS), np.empty((N_JOINTS, N_JOINTS))
        n_links = len(self.arm.link_masses)
        self._kernels.potential_hessian(q, slider, self._arrays, self._loads[:n_links],
                                        self._loads[n_links:-1], 1e-6, tension, grad, hess)
        mass = np.empty((N_JOINTS, N_JOINTS))
        self._kernels.mass_matrix(q, self._arrays, self._loads[-1], mass)
        engine.check_finite_result("joint stiffness or mass matrix", hess, mass)
        # ω² = eigenvalues of M⁻¹·K, with M in kg·mm² and K in N·mm/rad = 1000 kg·mm²/s²
        omega_max = math.sqrt(max(largest_generalized_eigenvalue(1000.0 * hess, mass), 0.0))
        needed = max(1, math.ceil(omega_max * self.dt / 0.5))
        if needed > MAX_SUBSTEPS:
            raise ModelError(f"the arm's fastest mode ({omega_max / (2 * math.pi):.3g} Hz) needs "
                             f"{needed} sub-steps per period of {self.dt:g} s to integrate, more "
                             f"than {MAX_SUBSTEPS}: the cables are too stiff for this model")
        return needed

    @property
    def drive_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Views of the live state (updated by every advance): the motors' output angles θ
        (rad) and speeds ω (rad/s) and the cable tensions T (N), each (12,)."""
        nq, nc = N_JOINTS, N_CABLES
        return (self._state[2 * nq:2 * nq + nc], self._state[2 * nq + nc:], self._out[:nc])

    @property
    def kernel_args(self) -> tuple:
        """What a caller that runs :func:`cdmtool.model.kernels.simulate` itself (a compiled
        loop of many periods) passes: (state, params, loads, dt, substeps, out, work, saved
        state, saved out) — the live arrays; save the state into the last two before each call
        and report each call with :meth:`advanced` (many that succeeded: :meth:`advanced_by`)."""
        return (self._state, self._arrays, self._loads, self.dt, self.substeps, self._out,
                self._work, *self._saved)

    def _advance(self, currents: np.ndarray, record: np.ndarray) -> None:
        self._saved[0][:], self._saved[1][:] = self._state, self._out
        bad = self._kernels.simulate(self._state, currents, self._arrays, self._loads, self.dt,
                                     self.substeps, record, self._out, self._work)
        self.advanced(bad, currents)

    def advanced(self, bad: int, currents: np.ndarray) -> None:
        """Account for one call of the simulate kernel over ``currents`` (A, (n, 12)) that
        returned ``bad``: the time advances, or, for a failure, the state saved before the call
        is restored and the error raised (:class:`InputError` for a current that is not
        finite, :class:`ModelError` for a state that stopped being finite)."""
        if bad >= 0:  # nothing was advanced
            as_cable_values(currents[bad // N_CABLES], "motor current")  # raises, naming it
        if bad < -1:
            self._state[:], self._out[:] = self._saved
            raise ModelError(f"the simulated arm's state stopped being finite in period "
                             f"{-2 - bad + 1} of {currents.shape[0]}: the [arm] parameters are "
                             f"beyond what the model can integrate (the state before the call is "
                             f"kept)")
        self._time += currents.shape[0] * self.dt

    def advanced_by(self, periods: int) -> None:
        """Account for ``periods`` one-period calls of the simulate kernel that succeeded (a
        caller's compiled loop, :attr:`kernel_args`): the time advances as that many
        :meth:`step` calls advance it, to the bit."""
        t, dt = self._time, self.dt
        for _ in range(periods):
            t += dt
        self._time = t

    def step(self, currents_a: object) -> DynamicsState:
        """Apply motor currents (A, (12,)) for one period ``dt`` and read the new state."""
        currents, record = self._one
        i = np.asarray(currents_a, dtype=float)
        if i.shape != (N_CABLES,):
            if i.ndim == 2 and i.shape[1] == N_CABLES:
                raise InputError("give one motor current per cable for one step")
            as_cable_values(i, "motor current")  # raises, naming the shape
        currents[0] = i
        self._advance(currents, record)
        return self.state

    def run(self, currents_a: object) -> DynamicsRecord:
        """Apply a sequence of currents (A, (n, 12)), one row per period, in one call."""
        i = np.ascontiguousarray(np.atleast_2d(as_cable_values(currents_a, "motor current")))
        n = i.shape[0]
        record = np.empty((n, N_JOINTS + 2 * N_CABLES))
        start = self._time
        self._advance(i, record)
        return DynamicsRecord(start + self.dt * np.arange(1, n + 1), record[:, :N_JOINTS],
                              record[:, N_JOINTS:N_JOINTS + N_CABLES],
                              record[:, N_JOINTS + N_CABLES:])

    @property
    def state(self) -> DynamicsState:
        """The readings now (copies)."""
        s, o = self._state.copy(), self._out.copy()
        nq, nc = N_JOINTS, N_CABLES
        return DynamicsState(self._time, s[:nq], s[nq:2 * nq], o[nc:nc + 3],
                             s[2 * nq:2 * nq + nc], s[2 * nq + nc:], o[nc + 3:], o[:nc], self.arm)
