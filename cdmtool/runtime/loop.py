"""One closed-loop tick, the same for the simulated arm and (next) the motors on CAN.

Per tick: the C610s' rotor angles → multi-turn counts (:class:`~cdmtool.drives.unwrap.
RotorUnwrapper`) → slider positions X (Eq. 35, with each cable's direction sign), rotor rpm →
slider velocities v (Eq. 36); the desired X_d, v_d from the profile row and F_d from its source;
:meth:`ImpedanceController.tick`; the int16 current command. Each tick is recorded into
preallocated arrays and handed to the run-log writer, if any. No clock inside: the caller
gives the time.

:func:`run_ticks` is the same tick and the simulated arm's step, many ticks in one call of
compiled code (the simulation's chunks, :mod:`cdmtool.runtime.simulate`), through the same
kernels (:mod:`cdmtool.control.kernels`, :func:`~cdmtool.drives.unwrap.unwrap_all`, the
plant's :func:`~cdmtool.runtime.plant.read_hardware` and :func:`~cdmtool.runtime.plant.
deliver`, the model's ``simulate``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cdmtool.control.controller import ImpedanceController
from cdmtool.control.kernels import controller_tick
from cdmtool.drives.unwrap import COUNTS_PER_TURN, RotorUnwrapper, unwrap_all
from cdmtool.model.drive import slider_mm_s_per_rpm, slider_to_counts
from cdmtool.model.kernels import simulate
from cdmtool.model.parameters import ArmParameters
from cdmtool.runtime.faults import within_limits
from cdmtool.runtime.memory import touched_zeros
from cdmtool.runtime.plant import deliver, read_hardware

#: the kernels of this module (compiled by :func:`cdmtool.jit.compiled_module`)
KERNELS = ("run_ticks",)
#: what :func:`run_ticks` stopped on: the chunk's end, a fault, the dynamics failing
CHUNK_DONE, CHUNK_FAULT, CHUNK_MODEL_ERROR = 0, 1, 2

#: the recorded per-cable channels, in the order of :class:`Recording`'s arrays
CHANNELS = ("x_desired", "v_desired", "x_command", "v_command", "x", "v", "tension",
            "tension_desired", "tension_error", "compensation", "current")
#: the run log's name of each channel (cdmtool.runlog.schema.TICK_CABLE_FIELDS)
LOG_FIELDS = ("x_desired_mm", "v_desired_mm_s", "x_command_mm", "v_command_mm_s", "x_mm",
              "v_mm_s", "tension_n", "tension_desired_n", "tension_error_n", "compensation_mm",
              "current_a")


class Recording:
    """Every tick's values: ``values[channel]`` is an (n_ticks, n_cables) view of one
    (n_ticks, channels, n_cables) block, so that a tick is recorded with one copy. Its memory
    is faulted in when made, not tick by tick."""

    def __init__(self, n_ticks: int, n_cables: int):
        self.time = touched_zeros(n_ticks)
        self.block = touched_zeros((n_ticks, len(CHANNELS), n_cables))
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
        self.mm_per_count = direction / motor.counts_per_mm              # Eq. 35
        self.mm_s_per_rpm = slider_mm_s_per_rpm(motor)                   # Eq. 36
        self.command = np.zeros(n, dtype=np.int16)
        #: whether the last tick measured each motor (nonzero: a new feedback frame since the
        #: tick before; the controller's velocity loop counts the ticks that did not)
        self.measured = self._all_measured = controller.velocity_loop.all_measured
        self.recording = Recording(n_ticks, n)
        self.row_block = np.zeros((len(CHANNELS), n))
        self._row = {name: self.row_block[i] for i, name in enumerate(CHANNELS)}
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
             frame_time: np.ndarray | None = None,
             measured: np.ndarray | None = None) -> np.ndarray:
        """One tick: the int16 current command per motor (C610 counts). ``frame_time``: each
        motor's feedback frame time (s, on the CAN bus: the unwrapper predicts a late frame
        from its rpm and counts lost ones), default ``time_s`` for all; ``measured``: whether
        each motor's feedback frame came since the tick before (nonzero; the link's
        ``fresh``), default all: one not measured is its last frame again, and its velocity
        loop holds its feedback part (:attr:`measured`)."""
        self.measured = self._all_measured if measured is None else measured
        counts = self.unwrapper.update_all(rotor_angle, rotor_rpm,
                                           time_s if frame_time is None else frame_time)
        np.multiply(counts, self.mm_per_count, out=self.x)
        np.multiply(rotor_rpm, self.mm_s_per_rpm, out=self.v)
        out = self.controller.tick(x_desired, v_desired, self.x, self.v, tension,
                                   tension_desired, a_desired, self.measured)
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
            rec.block[k] = self.row_block
            rec.count = k + 1
        if self.writer is not None:
            self.writer.tick(time_s, self.log_row, compute_us, late_us)
        return self.command

    def zero_command(self) -> np.ndarray:
        """The safe command: zero current to every motor (the screws self-lock)."""
        self.command[:] = 0
        return self.command


class ChunkArrays(NamedTuple):
    """What :func:`run_ticks` works on: the objects' live arrays (updated in place) and the
    run's constants, in groups; each group a plain tuple (its fields below, in order)."""

    period: float          # s
    plant: tuple           # pending, applied, sent currents (the command delay)
    hardware: tuple        # the constants of runtime.plant.read_hardware
    readings: tuple        # rotor angle, rpm, current counts, tension
    dynamics: tuple        # ArmDynamics.kernel_args, a (1, 12) current row, a (1, 32) record
    unwrap: tuple          # counts, last time, last rpm, lost and crowded frames, period
    scale: tuple           # mm per count, mm/s per rpm (Eqs. 35–36)
    controller: tuple      # its parameter and state tuples (control.kernels.PARAMETERS, STATE)
    use_acceleration: bool
    desired: tuple         # X_d, v_d, a_d, F_d, each (n, 12)
    tare: tuple            # last tare tick or −1, sum, count (1,)
    limits: tuple          # RunLimits.bounds, the joint limits (rad), zeros (12,) (fresh)
    saturation: tuple      # current limit, ticks before a warning, count, warned, warning tick
    row: np.ndarray        # the tick's row (channels, 12)
    command: np.ndarray    # int16 per motor
    scratch: tuple         # feed-forward, times, rpm, measured (all 1: the plant's readings)
    recording: tuple       # time (n,), block (n, 11, 12)
    end_point: np.ndarray  # (n, 3) mm


def run_ticks(k0, k1, noise, noise_first, a):
    """Ticks ``k0``…``k1 − 1`` of a simulated run in one call (kernel): per tick, exactly what
    :class:`ClosedLoop` and :class:`~cdmtool.runtime.plant.SimulatedArm` do one call at a time
    — the hardware's readings (``noise[k − noise_first]``; tick 0 uses the readings already
    taken), the end point, the tare, the unwrap (Eqs. 35–36), the controller
    (:func:`~cdmtool.control.kernels.controller_tick`), the recording, the fault check (of
    :func:`cdmtool.runtime.faults.within_limits`, the check ``stream`` makes: tensions,
    slack, travel, speed, reported current, and the plant's joints), the current-saturation
    count, the command delay and one period of the dynamics.

    ``a``: a :class:`ChunkArrays`. Returns (next tick, CHUNK_DONE | CHUNK_FAULT |
    CHUNK_MODEL_ERROR, the simulate kernel's code): a fault stops after its tick is recorded,
    a model error before the period of its tick is advanced (the state saved before it in
    ``a.dynamics``).
    """
    period = a.period
    pending, applied, sent = a.plant
    noise_sd, resolution, offset, gear, encoder_counts, rpm_per_rad_s = a.hardware
    angle, rpm, current_counts, tension = a.readings
    (state, params, loads, dt, substeps, out, work, saved_state, saved_out, currents,
     record) = a.dynamics
    counts, last_time, last_rpm, frame_counts, unwrap_period = a.unwrap
    mm_per_count, mm_s_per_rpm = a.scale
    p, s = a.controller
    use_acceleration = a.use_acceleration
    x_desired, v_desired, a_desired, f_desired = a.desired
    last_tare, tare_sum, tare_count = a.tare
    bounds, joint_limits, fresh = a.limits
    max_current, warn_ticks, saturated, warned, warn_tick = a.saturation
    row, command, end_point = a.row, a.command, a.end_point
    feed, times, rpm_f, measured = a.scratch
    rec_time, rec_block = a.recording
    nc = angle.shape[0]
    nq = (state.shape[0] - 2 * nc) // 2
    theta, omega = state[2 * nq:2 * nq + nc], state[2 * nq + nc:]
    tensions = out[:nc]
    n = x_desired.shape[0]
    for k in range(k0, k1):
        t = k * period
        if k > 0:
            read_hardware(theta, omega, tensions, applied, noise[k - noise_first], noise_sd,
                          resolution, offset, gear, encoder_counts, rpm_per_rad_s, angle, rpm,
                          current_counts, tension)
        for i in range(3):
            end_point[k, i] = out[nc + i]
        if k <= last_tare:
            for c in range(nc):
                tare_sum[c] += tension[c]
            tare_count[0] += 1
            for c in range(nc):
                f_desired[k, c] = tare_sum[c] / tare_count[0]
            if k == last_tare:
                for j in range(k + 1, n):
                    for c in range(nc):
                        f_desired[j, c] = f_desired[k, c]
        # the tick of ClosedLoop: unwrap, X and v (Eqs. 35–36), the controller
        for c in range(nc):
            times[c] = t
            rpm_f[c] = rpm[c]
        unwrap_all(counts, last_time, last_rpm, frame_counts, angle, rpm_f, times,
                   unwrap_period)
        for c in range(nc):
            row[4, c] = counts[c] * mm_per_count[c]
            row[5, c] = rpm[c] * mm_s_per_rpm[c]
        controller_tick(p, s, x_desired[k], v_desired[k], row[4], row[5], measured, tension,
                        f_desired[k], a_desired[k], use_acceleration, row[2], row[3], row[8],
                        row[9], row[10], command, feed)
        for c in range(nc):
            row[0, c] = x_desired[k, c]
            row[1, c] = v_desired[k, c]
            row[6, c] = tension[c]
            row[7, c] = f_desired[k, c]
        rec_time[k] = t
        rec_block[k] = row
        if not within_limits(fresh, fresh, tension, row[4], row[5], current_counts, 0.0,
                             bounds, state[:nq], joint_limits):
            return k + 1, CHUNK_FAULT, -1
        for c in range(nc):
            if abs(row[10, c]) >= max_current:
                saturated[c] += 1
            else:
                saturated[c] = 0
            if saturated[c] >= warn_ticks and not warned[c]:
                warned[c] = True
                warn_tick[c] = k
        # the plant's step: the command delay, one period of the dynamics
        for c in range(nc):
            sent[c] = command[c]
        deliver(pending, sent, applied)
        for c in range(nc):
            currents[0, c] = applied[c]
        saved_state[:] = state
        saved_out[:] = out
        bad = simulate(state, currents, params, loads, dt, substeps, record, out, work)
        if bad != -1:
            return k, CHUNK_MODEL_ERROR, bad
    return k1, CHUNK_DONE, -1
