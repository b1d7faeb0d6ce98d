"""One closed-loop tick, the same for the simulated arm and (next) the motors on CAN.

Per tick: the C610s' rotor angles → multi-turn counts (:class:`~cdmtool.drives.unwrap.
RotorUnwrapper`) → slider positions X (Eq. 35, with each cable's direction sign), rotor rpm →
slider velocities v (Eq. 36); the desired X_d, v_d from the profile row and F_d from its source;
:meth:`ImpedanceController.tick`; the int16 current command. Each tick is recorded into
preallocated arrays and handed to the run-log writer, if any. No clock inside: the caller
gives the time.
"""

from __future__ import annotations

import numpy as np

from cdmtool.control.controller import ImpedanceController
from cdmtool.drives.unwrap import COUNTS_PER_TURN, RotorUnwrapper
from cdmtool.model.drive import slider_to_counts
from cdmtool.model.parameters import ArmParameters

#: the recorded per-cable channels, in the order of :class:`Recording`'s arrays
CHANNELS = ("x_desired", "v_desired", "x_command", "v_command", "x", "v", "tension",
            "tension_desired", "tension_error", "compensation", "current")
#: the run log's name of each channel (cdmtool.runlog.schema.TICK_CABLE_FIELDS)
LOG_FIELDS = ("x_desired_mm", "v_desired_mm_s", "x_command_mm", "v_command_mm_s", "x_mm",
              "v_mm_s", "tension_n", "tension_desired_n", "tension_error_n", "compensation_mm",
              "current_a")


class Recording:
    """Every tick's values: ``values[channel]`` is an (n_ticks, n_cables) view of one
    (n_ticks, channels, n_cables) block, so that a tick is recorded with one copy."""

    def __init__(self, n_ticks: int, n_cables: int):
        self.time = np.zeros(n_ticks)
        self.block = np.zeros((n_ticks, len(CHANNELS), n_cables))
        self.values = {name: self.block[:, i, :] for i, name in enumerate(CHANNELS)}
        self.count = 0


class ClosedLoop:
    """The controller between the drives' readings and their commands (see the module doc).

    ``writer``: a :class:`~cdmtool.runlog.writer.RunLogWriter` (or None); ``n_ticks``: the
    recording's capacity.
    """

    def __init__(self, controller: ImpedanceController, arm: ArmParameters, n_ticks: int,
                 writer=None):
        self.controller = controller
        self.arm = arm
        self.writer = writer
        n = len(arm.motor.direction)
        self.unwrapper = RotorUnwrapper(n, controller.period)
        motor = arm.motor
        direction = np.asarray(motor.direction, dtype=float)
        self._mm_per_count = direction / motor.counts_per_mm              # Eq. 35
        self._mm_s_per_rpm = direction * motor.lead / (60.0 * motor.gear_ratio)  # Eq. 36
        self.command = np.zeros(n, dtype=np.int16)
        self.recording = Recording(n_ticks, n)
        self._block = np.zeros((len(CHANNELS), n))
        self._row = {name: self._block[i] for i, name in enumerate(CHANNELS)}
        # the measured X, v and the controller's outputs are computed in place into the
        # tick's row: recording a tick is one copy of the row
        self.x, self.v = self._row["x"], self._row["v"]
        out = controller.output
        for name in ("x_command", "v_command", "tension_error", "compensation", "current"):
            self._row[name][:] = getattr(out, name)
            setattr(out, name, self._row[name])
        # the writer's view of a tick: the same arrays under the log's names (built once)
        self.log_row = dict(zip(LOG_FIELDS, (self._row[c] for c in CHANNELS)))

    def start(self, rotor_angle: np.ndarray, rotor_rpm: np.ndarray, time_s: float,
              slider_positions: np.ndarray) -> None:
        """Begin at known slider positions (mm): the turn count of each rotor is the one that
        puts its angle nearest to them (homing)."""
        expected = slider_to_counts(slider_positions, self.arm)
        turns = np.rint((expected - np.asarray(rotor_angle)) / COUNTS_PER_TURN).astype(np.int64)
        self.unwrapper.reset(rotor_angle, time_s, rotor_rpm, turns)
        self.controller.reset()

    def tick(self, time_s: float, rotor_angle: np.ndarray, rotor_rpm: np.ndarray,
             tension: np.ndarray, x_desired: np.ndarray, v_desired: np.ndarray,
             tension_desired: np.ndarray, a_desired: np.ndarray | None = None,
             compute_us: float = 0.0, late_us: float = 0.0,
             frame_time: np.ndarray | None = None) -> np.ndarray:
        """One tick: the int16 current command per motor (C610 counts). ``frame_time``: each
        motor's feedback frame time (s, on the CAN bus: the unwrapper predicts a late frame
        from its rpm and counts lost ones); default ``time_s`` for all."""
        counts = self.unwrapper.update_all(rotor_angle, rotor_rpm,
                                           time_s if frame_time is None else frame_time)
        np.multiply(counts, self._mm_per_count, out=self.x)
        np.multiply(rotor_rpm, self._mm_s_per_rpm, out=self.v)
        out = self.controller.tick(x_desired, v_desired, self.x, self.v, tension,
                                   tension_desired, a_desired)
        self.command[:] = out.current_counts
        row = self._row
        row["x_desired"][:] = x_desired
        row["v_desired"][:] = v_desired
        row["tension"][:] = tension
        row["tension_desired"][:] = tension_desired
        rec = self.recording
        k = rec.count
        if k < rec.time.shape[0]:
            rec.time[k] = time_s
            rec.block[k] = self._block
            rec.count = k + 1
        if self.writer is not None:
            self.writer.tick(time_s, self.log_row, compute_us, late_us)
        return self.command

    def zero_command(self) -> np.ndarray:
        """The safe command: zero current to every motor (the screws self-lock)."""
        self.command[:] = 0
        return self.command
