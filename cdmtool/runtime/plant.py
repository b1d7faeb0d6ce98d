"""The simulated arm as the controller sees it: the model's dynamics behind the hardware's readings.

The controller never sees the model's state, only what the C610s and the tension sensors give:

* the rotor angle within one rotor turn, 0…8191 (int), and the rotor speed in rpm (int, rounded);
* the torque current the C610 reports (int counts, 1000 per A, on the command's scale);
* the cable tensions with the sensor's Gaussian noise (seeded) and its resolution;

and it commands int16 current counts (10000 = 10 A), which reach the motors ``delay_ticks``
control periods after the measurement they were computed from (default one tick: the frame
goes out after the controller has run). When no command comes (``step(None)``), an emulated C610
keeps the last current (``"keep"``, what the real drive may do: the host's watchdog must cover
it) or zeroes it (``"zero"``).
"""

from __future__ import annotations

import collections
import dataclasses

import numpy as np

from cdmtool.control.velocity import C610_COUNTS_PER_A
from cdmtool.io.config import COMMAND_LOSS_MODES, SimSettings
from cdmtool.model.dynamics import ArmDynamics, DynamicsState
from cdmtool.model.parameters import N_CABLES, ArmParameters


@dataclasses.dataclass
class Readings:
    """One tick's measurements, as the hardware gives them (arrays of 12, updated in place)."""

    rotor_angle: np.ndarray    # int64 counts 0…8191
    rotor_rpm: np.ndarray      # int64 rpm
    current_counts: np.ndarray  # int64, 1000 per A, what the C610 reports
    tension: np.ndarray        # N, with noise and resolution


class SimulatedArm:
    """:class:`~cdmtool.model.dynamics.ArmDynamics` seen through the C610s and tension sensors.

    ``measure()`` reads the hardware now; ``step(counts)`` sends one int16 command per motor and
    advances one control period. ``state`` is the model's truth (for the log's end point and for
    tests), never given to the controller.
    """

    def __init__(self, arm: ArmParameters, sim: SimSettings, period: float = 1e-3, *,
                 load_g: float = 0.0, gravity: float = 9.81, seed: int = 0):
        if sim.on_command_loss not in COMMAND_LOSS_MODES:  # SimSettings checks it too
            raise ValueError(sim.on_command_loss)
        self.arm, self.sim, self.period = arm, sim, float(period)
        self.dynamics = ArmDynamics(arm, period, load_g=load_g, gravity=gravity)
        self._rng = np.random.default_rng(seed)
        self._pending: collections.deque[np.ndarray] = collections.deque()
        self._applied = np.zeros(N_CABLES)
        self._noise = np.zeros(N_CABLES)
        self.readings = Readings(np.zeros(N_CABLES, dtype=np.int64),
                                 np.zeros(N_CABLES, dtype=np.int64),
                                 np.zeros(N_CABLES, dtype=np.int64), np.zeros(N_CABLES))
        self.state: DynamicsState = self.dynamics.state
        self.reset()

    def reset(self, slider_positions: object = None) -> DynamicsState:
        """Rest in the static equilibrium of these sliders (mm, default 0) under the load,
        with no command in flight and zero current."""
        self.state = self.dynamics.reset(slider_positions=slider_positions)
        self._pending.clear()
        for _ in range(self.sim.delay_ticks):
            self._pending.append(np.zeros(N_CABLES))
        self._applied[:] = 0.0
        #: the last command sent (counts), whether or not it has reached the motors yet
        self.last_sent = np.zeros(N_CABLES)
        return self.state

    @property
    def applied_current(self) -> np.ndarray:
        """The current (A) the motors applied in the last period."""
        return self._applied

    def measure(self) -> Readings:
        """The hardware's readings of the present state (see the module doc)."""
        s, r = self.state, self.readings
        r.rotor_angle[:] = s.rotor_angle_counts          # the model's Eq. 35 on the rotor side
        np.rint(s.rotor_speed_rpm, out=self._noise)      # the C610 reports whole rpm
        r.rotor_rpm[:] = self._noise
        np.rint(self._applied * C610_COUNTS_PER_A, out=self._noise)
        r.current_counts[:] = self._noise
        tension = r.tension
        if self.sim.tension_noise > 0:
            self._rng.standard_normal(out=self._noise)
            np.multiply(self._noise, self.sim.tension_noise, out=tension)
            tension += s.tensions
        else:
            tension[:] = s.tensions
        q = self.sim.tension_resolution
        if q > 0:
            tension /= q
            np.rint(tension, out=tension)
            tension *= q
        return r

    def send_zero(self, command_counts: np.ndarray | None = None) -> None:
        """The safe stop: zero current reaches every motor at once (nothing left in flight) and
        stays there."""
        self._pending.clear()
        for _ in range(self.sim.delay_ticks):
            self._pending.append(np.zeros(N_CABLES))
        self.last_sent = np.zeros(N_CABLES)
        self._applied[:] = 0.0

    def step(self, command_counts: np.ndarray | None) -> DynamicsState:
        """Send one int16 current command per motor (``None``: no command this tick) and advance
        one period; the motors apply the command sent ``delay_ticks`` ticks ago."""
        if command_counts is None:
            last = self._pending[-1] if self._pending else self._applied * C610_COUNTS_PER_A
            sent = last.copy() if self.sim.on_command_loss == "keep" else np.zeros(N_CABLES)
        else:
            sent = np.asarray(command_counts, dtype=float).copy()
        self._pending.append(sent)
        self.last_sent = sent
        counts = self._pending.popleft()
        np.divide(counts, C610_COUNTS_PER_A, out=self._applied)
        self.state = self.dynamics.step(self._applied)
        return self.state
