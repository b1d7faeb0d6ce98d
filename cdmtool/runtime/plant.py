"""The simulated arm as the controller sees it: the model's dynamics behind the hardware's readings.

The controller never sees the model's state, only what the C610s and the tension sensors give:

* the rotor angle within one rotor turn, 0…8191 (int), and the rotor speed in rpm (int, rounded);
* the torque current the C610 reports (int counts, 1000 per A, on the command's scale);
* the cable tensions with the sensors' offsets, their Gaussian noise (seeded) and their
  resolution;

and it commands int16 current counts (10000 = 10 A), which reach the motors ``delay_ticks``
control periods after the measurement they were computed from (default one tick: the frame
goes out after the controller has run). When no command comes (``step(None)``), an emulated C610
keeps the last current (``"keep"``, what the real drive may do: the host's watchdog must cover
it) or zeroes it (``"zero"``).
"""

from __future__ import annotations

import dataclasses
import math
import sys

import numpy as np

from cdmtool.config import COMMAND_LOSS_MODES, SimSettings
from cdmtool.control.velocity import C610_COUNTS_PER_A
from cdmtool import jit
from cdmtool.model.dynamics import ArmDynamics, DynamicsState
from cdmtool.model.parameters import GRAVITY_M_S2, N_CABLES, ArmParameters

#: the kernels of this module (compiled by :func:`cdmtool.jit.compiled_module`)
KERNELS = ("read_hardware", "deliver")


@dataclasses.dataclass
class Readings:
    """One tick's measurements, as the hardware gives them (arrays of 12, updated in place)."""

    rotor_angle: np.ndarray    # int64 counts 0…8191
    rotor_rpm: np.ndarray      # int64 rpm
    current_counts: np.ndarray  # int64, 1000 per A, what the C610 reports
    tension: np.ndarray        # N, with noise and resolution


def read_hardware(theta, omega, tensions, applied, noise, noise_sd, resolution, offset, gear,
                  encoder_counts, rpm_per_rad_s, angle, rpm, current_counts, tension):
    """The hardware's readings of the model's state (kernel): the rotor angle within a turn
    (Eq. 35 on the rotor side), whole rpm, the reported current (1000 counts per A) and the
    tensions with the sensors' ``offset`` (N, one per cable), ``noise`` (standard normal, one
    per cable) × ``noise_sd`` and the sensor's ``resolution`` (0: none)."""
    for c in range(theta.shape[0]):
        turns = np.mod(gear * theta[c] / (2.0 * math.pi), 1.0)
        angle[c] = min(np.int64(math.floor(turns * encoder_counts)), encoder_counts - 1)
        rpm[c] = np.int64(np.rint(omega[c] * rpm_per_rad_s))
        current_counts[c] = np.int64(np.rint(applied[c] * C610_COUNTS_PER_A))
        t = tensions[c] + offset[c]
        if noise_sd > 0:
            t += noise[c] * noise_sd
        if resolution > 0:
            t = np.rint(t / resolution) * resolution
        tension[c] = t


def deliver(pending, sent, applied):
    """Queue the command ``sent`` (counts) and take the one ``pending.shape[0]`` ticks old
    (kernel): ``applied`` (A) is what reaches the motors this period."""
    d = pending.shape[0]
    for c in range(applied.shape[0]):
        if d == 0:
            applied[c] = sent[c] / C610_COUNTS_PER_A
        else:
            applied[c] = pending[0, c] / C610_COUNTS_PER_A
            for j in range(d - 1):
                pending[j, c] = pending[j + 1, c]
            pending[d - 1, c] = sent[c]


def _kernels():
    return jit.compiled_module(sys.modules[__name__])


class SimulatedArm:
    """:class:`~cdmtool.model.dynamics.ArmDynamics` seen through the C610s and tension sensors.

    ``measure()`` reads the hardware now; ``step(counts)`` sends one int16 command per motor and
    advances one control period. ``state`` is the model's truth (for the log's end point and for
    tests), never given to the controller.
    """

    def __init__(self, arm: ArmParameters, sim: SimSettings, period: float = 1e-3, *,
                 load_g: float = 0.0, gravity: float = GRAVITY_M_S2, seed: int = 0):
        if sim.on_command_loss not in COMMAND_LOSS_MODES:  # SimSettings checks it too
            raise ValueError(sim.on_command_loss)
        self.arm, self.sim, self.period = arm, sim, float(period)
        self.dynamics = ArmDynamics(arm, period, load_g=load_g, gravity=gravity)
        self.rng = np.random.default_rng(seed)
        #: the commands in flight (counts), oldest first: ``delay_ticks`` rows
        self._pending = np.zeros((sim.delay_ticks, N_CABLES))
        self._applied = np.zeros(N_CABLES)
        self._noise = np.zeros(N_CABLES)
        self.readings = Readings(np.zeros(N_CABLES, dtype=np.int64),
                                 np.zeros(N_CABLES, dtype=np.int64),
                                 np.zeros(N_CABLES, dtype=np.int64), np.zeros(N_CABLES))
        m = arm.motor
        #: :func:`read_hardware`'s constants: noise, resolution, the sensors' offsets, gear,
        #: counts, rpm per rad/s
        self.hardware = (float(sim.tension_noise), float(sim.tension_resolution),
                         np.asarray(sim.tension_offset, dtype=float), float(m.gear_ratio),
                         int(m.encoder_counts),
                         m.gear_ratio * 60.0 / (2.0 * math.pi))
        k = _kernels()
        self._read, self._deliver = k.read_hardware, k.deliver
        self.state: DynamicsState = self.dynamics.state
        self.reset()

    def reset(self, slider_positions: object = None) -> DynamicsState:
        """Rest in the static equilibrium of these sliders (mm, default 0) under the load,
        with no command in flight and zero current."""
        self.state = self.dynamics.reset(slider_positions=slider_positions)
        self._pending[:] = 0.0
        self._applied[:] = 0.0
        #: the last command sent (counts), whether or not it has reached the motors yet
        self.last_sent = np.zeros(N_CABLES)
        return self.state

    @property
    def applied_current(self) -> np.ndarray:
        """The current (A) the motors applied in the last period."""
        return self._applied

    @property
    def pending(self) -> np.ndarray:
        """The commands in flight (counts, (delay_ticks, 12)), oldest first."""
        return self._pending

    def measure(self) -> Readings:
        """The hardware's readings of the present state (see the module doc)."""
        r = self.readings
        if self.sim.tension_noise > 0:
            self.rng.standard_normal(out=self._noise)
        theta, omega, tensions = self.dynamics.drive_state
        self._read(theta, omega, tensions, self._applied, self._noise, *self.hardware,
                   r.rotor_angle, r.rotor_rpm, r.current_counts, r.tension)
        return r

    def send_zero(self, command_counts: np.ndarray | None = None) -> None:
        """The safe stop: zero current reaches every motor at once (nothing left in flight) and
        stays there."""
        self._pending[:] = 0.0
        self.last_sent = np.zeros(N_CABLES)
        self._applied[:] = 0.0

    def step(self, command_counts: np.ndarray | None) -> DynamicsState:
        """Send one int16 current command per motor (``None``: no command this tick) and advance
        one period; the motors apply the command sent ``delay_ticks`` ticks ago."""
        if command_counts is None:
            last = self._pending[-1] if len(self._pending) else \
                self._applied * C610_COUNTS_PER_A
            sent = last.copy() if self.sim.on_command_loss == "keep" else np.zeros(N_CABLES)
        else:
            sent = np.asarray(command_counts, dtype=float).copy()
        self.last_sent = sent
        self._deliver(self._pending, sent, self._applied)
        self.state = self.dynamics.step(self._applied)
        return self.state
