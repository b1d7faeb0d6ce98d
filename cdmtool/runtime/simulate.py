"""Closed-loop simulation: the impedance controller against the simulated arm, in simulated time.

:func:`simulate_run` rests the arm (with its load hung from the start, as in the paper) for
``settle_s``, plays the profile at the control rate, rests again, and returns every tick's values
(:class:`SimRun`); with ``log_path`` it writes the run log (MCAP: ticks, end points every
:data:`END_POINT_EVERY` ticks, events, the ``cdmtool`` metadata record, the profile and the
config as attachments). The plant is seen only through the hardware's readings
(:mod:`cdmtool.runtime.plant`). The ticks run :data:`CHUNK_TICKS` at a time in compiled code
(:func:`cdmtool.runtime.loop.run_ticks`), on the live arrays of a :class:`~cdmtool.runtime.
loop.ClosedLoop` (the tick the motors on CAN use, one call a tick) and a :class:`SimulatedArm`,
through the same kernels as their per-tick methods: the same run to the last bit
(tests/test_fast_loop.py). Between chunks, in Python: the events (tare, faults — a fault stops
the run at its own tick —, current-saturation warnings), the log, progress and a stop signal's note (:mod:`cdmtool.interrupts`).

Safety: however the run ends — done, a fault, an exception, Ctrl-C or SIGTERM — the last
command is zero current to every motor (the screws self-lock), a ``stop`` event gives the
reason ("interrupted by SIGTERM"), and the log is closed; a run interrupted raises
:class:`~cdmtool.interrupts.Interrupted` with its ``result`` so far.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cdmtool import interrupts
from cdmtool.config import Config
from cdmtool.control.controller import ImpedanceController
from cdmtool import jit
from cdmtool.model.parameters import GRAVITY_M_S2, N_CABLES, N_JOINTS
from cdmtool.model.poses import holding_slider_positions
from cdmtool.params import check_integer, check_nonnegative, check_number
from cdmtool.planning.profile import Profile
from cdmtool.runtime import loop as loop_module
from cdmtool.runtime.faults import RunLimits, limit_fault
from cdmtool.runtime.loop import CHUNK_FAULT, CHUNK_MODEL_ERROR, ChunkArrays, ClosedLoop
from cdmtool.runtime.plant import SimulatedArm
from cdmtool.runtime.session import (
    CONTROL_RATE_HZ,
    ProfileAttachment,
    Tare,
    on_ticks,
    open_run_log,
    resolve_desired_tension,
    run_config,
    run_metadata,
    safe_stop,
    stop_reason as reason_of,
)

__all__ = ["CONTROL_RATE_HZ", "END_POINT_EVERY", "SATURATION_TICKS", "SimRun", "simulate_run"]

#: ticks between two end points in the run log
END_POINT_EVERY = 10
#: consecutive ticks at the current limit before a warning (0.1 s)
SATURATION_TICKS = 100
#: ticks per call of the compiled loop (1 s of the run: faults stop at their own tick)
CHUNK_TICKS = 1000


@dataclasses.dataclass(frozen=True)
class SimRun:
    """Every tick of a simulated run (the contract of issue 7; arrays (n,) or (n, 12))."""

    time: np.ndarray
    x_desired: np.ndarray
    v_desired: np.ndarray
    x_command: np.ndarray
    v_command: np.ndarray
    x: np.ndarray
    v: np.ndarray
    tension: np.ndarray
    tension_desired: np.ndarray
    tension_error: np.ndarray
    compensation: np.ndarray
    current: np.ndarray
    end_point: np.ndarray
    move_start: int
    move_end: int
    desired_source: str
    log_path: Path | None
    events: tuple[tuple[float, str, str], ...]
    #: the profile's desired acceleration per tick (mm/s², (n, 12)), for the phases
    a_desired: np.ndarray | None = None
    #: why the run ended: "done", or the fault / error that stopped it
    stop_reason: str = "done"


def _check_inputs(load_g: float, settle_s: float) -> None:
    check_nonnegative("load", load_g, "g")
    check_number("settle time", settle_s, "s", minimum=0.0, maximum=3600.0)


@jit.compiled_mode
def simulate_run(profile: Profile, config: Config, *, load_g: float = 0.0,
                 gravity: float = GRAVITY_M_S2, impedance: bool | None = None,
                 desired_tension: str | float | Path = "auto",
                 from_joints: np.ndarray | None = None, seed: int = 0, settle_s: float = 0.5,
                 log_path: Path | None = None, profile_path: Path | None = None,
                 progress: Callable[[int, int], None] | None = None,
                 check_stability: bool = True, plant_config: Config | None = None) -> SimRun:
    """Run the impedance controller against the simulated arm (see the module doc).

    ``desired_tension``: "auto" (model when the start pose is known, else tare), "model",
    "tare", a number (N, every cable) or the Path of an unloaded run log. ``from_joints``: the
    start pose (rad; the sliders hold it unloaded, the load then hangs on them); default
    straight with the sliders at 0. ``check_stability=False`` bypasses the K_d > k check.
    ``plant_config``: the arm the plant simulates, its ``[arm]`` and ``[sim]`` (default
    ``config``'s): a hidden "real" arm the host's config does not know, as a calibration meets.
    """
    config = run_config(profile, config, impedance)
    _check_inputs(load_g, settle_s)
    seed = check_integer("seed", seed, minimum=0)
    settings = config.control
    arm = config.arm
    period = 1.0 / CONTROL_RATE_HZ
    controller = ImpedanceController(settings, arm, period, check=check_stability)

    x0 = np.zeros(N_CABLES) if from_joints is None else \
        holding_slider_positions(arm, from_joints, gravity=gravity)
    n_pre = n_post = round(settle_s * CONTROL_RATE_HZ)
    x_desired = on_ticks(profile.position, n_pre, n_post) + x0
    v_desired = on_ticks(profile.velocity, n_pre, n_post)
    a_desired = on_ticks(profile.acceleration, n_pre, n_post)
    n = x_desired.shape[0]
    time = np.arange(n) * period
    move_start, move_end = n_pre, n_pre + profile.n_samples - 1

    attachment = ProfileAttachment.once(profile, profile_path)
    source, f_desired = resolve_desired_tension(desired_tension, config, x_desired, time,
                                                move_start, period,
                                                pose_known=from_joints is not None,
                                                gravity=gravity, attachment=attachment)

    truth = config if plant_config is None else plant_config
    plant = SimulatedArm(truth.arm, truth.sim, period, load_g=load_g, gravity=gravity, seed=seed)
    plant.reset(x0)
    metadata = run_metadata(config, profile_path=profile_path, load_g=load_g, gravity=gravity,
                            source=source, seed=seed, settle_s=settle_s,
                            move_start_s=move_start * period, move_end_s=move_end * period,
                            move_start_tick=move_start,
                            simulated=True)
    # everything the run needs is allocated before the log is opened: from then on every
    # path ends in safe_stop, which closes it
    loop = ClosedLoop(controller, arm, n)
    end_point = np.zeros((n, 3))
    events: list[tuple[float, str, str]] = []
    writer = None

    def send_zero() -> None:
        plant.send_zero(loop.zero_command())

    def event(t: float, kind: str, reason: str) -> None:
        events.append((t, kind, reason))
        if writer is not None:
            writer.event(t, kind, reason)

    max_current = min(settings.max_current, arm.motor.max_current)
    tare = Tare(N_CABLES)
    # the limits `stream` stops on (arm.* and [stream]), checked by the same kernel
    limits = RunLimits.of(config)
    chunks = _Chunks(plant, loop, x_desired, v_desired, a_desired, f_desired,
                     max(n_pre - 1, 0) if source == "tare" else -1, tare, max_current,
                     end_point, limits)
    stop_reason = "done"
    k = 0

    def result() -> SimRun:
        rec = loop.recording
        m = rec.count
        v = rec.values
        return SimRun(
            time=rec.time[:m].copy(), x_desired=v["x_desired"][:m],
            v_desired=v["v_desired"][:m], x_command=v["x_command"][:m],
            v_command=v["v_command"][:m], x=v["x"][:m], v=v["v"][:m],
            tension=v["tension"][:m], tension_desired=v["tension_desired"][:m],
            tension_error=v["tension_error"][:m], compensation=v["compensation"][:m],
            current=v["current"][:m], end_point=end_point[:m], move_start=move_start,
            move_end=move_end, desired_source=source,
            log_path=None if log_path is None else Path(log_path), events=tuple(events),
            a_desired=a_desired[:m], stop_reason=stop_reason)

    try:
        interrupts.check()   # a stop signal noted before the run: no log, zero current
        if log_path is not None:   # held: a stop signal while it opens ends in safe_stop
            with interrupts.held():
                writer = open_run_log(log_path, metadata, attachment(), in_process=True)
            loop.writer = writer
        event(0.0, "start", f"simulated run: {n} ticks at {CONTROL_RATE_HZ:g} Hz, load "
                            f"{load_g:g} g, impedance {'on' if settings.impedance else 'off'}, "
                            f"F_d from {source}")
        readings = plant.measure()
        loop.start(readings.rotor_angle, readings.rotor_rpm, 0.0, x0)
        while k < n:
            # chunks end on the ticks progress is told of: 0, 1000, 2000, …
            end = 1 if k == 0 else min(n, k + CHUNK_TICKS)
            k_next, status, bad = chunks.run(k, end)
            last = k_next if status == CHUNK_MODEL_ERROR else k_next - 1
            ticks: list[tuple[int, str, str]] = []
            if k <= chunks.last_tare <= last:
                f = f_desired[chunks.last_tare]
                ticks.append((chunks.last_tare, "tare", f"F_d = mean of {tare.count} tension "
                              "readings at rest: " + ", ".join(f"{x:.2f}" for x in f) + " N"))
            for c in np.flatnonzero((chunks.warn_tick >= k) & (chunks.warn_tick <= last)):
                reason = (f"cable {c + 1:02d}: current at its {max_current:g} A limit for "
                          f"{SATURATION_TICKS} ticks")
                ticks.append((int(chunks.warn_tick[c]), "warning", reason))
            if status == CHUNK_FAULT:
                rec = loop.recording.values
                stop_reason = "fault: " + limit_fault(
                    limits, rec["tension"][last], rec["x"][last], rec["v"][last],
                    plant.readings.current_counts, joints=plant.dynamics.state.joints)
                ticks.append((last, "fault", stop_reason))
            k = last
            chunks.log(writer, event, end_point, ticks)
            if status == CHUNK_MODEL_ERROR:
                plant.dynamics.advanced(bad, chunks.currents)   # raises
            if status == CHUNK_FAULT:
                k += 1
                break
            if progress is not None and k % CHUNK_TICKS == 0:
                progress(k, n)
            k += 1
            if k < n:   # between chunks: the safe point of a stop signal
                interrupts.check()
    except BaseException as e:
        stop_reason = reason_of(e)
        safe_stop(send_zero, event, min(k, n - 1) * period, stop_reason, writer)
        if isinstance(e, interrupts.Interrupted):
            e.result = result()   # the caller prints what the run did until then
        raise
    safe_stop(send_zero, event, min(k, n - 1) * period, stop_reason, writer)
    if progress is not None:
        progress(n, n)
    return result()


class _Chunks:
    """Runs of ticks through the compiled loop (:func:`cdmtool.runtime.loop.run_ticks`) on the
    live arrays of ``plant`` and ``loop``, and the objects brought up to date after each, so
    that they read as if every tick had gone through :meth:`ClosedLoop.tick` and
    :meth:`SimulatedArm.step`. Noise is drawn here, from the plant's generator, in the order
    the per-tick plant draws it."""

    def __init__(self, plant: SimulatedArm, loop: ClosedLoop, x_desired: np.ndarray,
                 v_desired: np.ndarray, a_desired: np.ndarray, f_desired: np.ndarray,
                 last_tare: int, tare: Tare, max_current: float, end_point: np.ndarray,
                 limits: RunLimits):
        self.plant, self.loop, self.last_tare = plant, loop, last_tare
        self.kernel = jit.compiled_module(loop_module).run_ticks
        n = N_CABLES
        dyn = plant.dynamics
        self.currents = np.zeros((1, n))
        self.sent = np.zeros(n)
        self.warn_tick = np.full(n, -1, dtype=np.int64)
        self.noise = np.zeros((CHUNK_TICKS, n))
        controller = loop.controller
        r = plant.readings
        u = loop.unwrapper
        self._arrays = ChunkArrays(
            period=controller.period,
            plant=(plant.pending, plant.applied_current, self.sent),
            hardware=plant.hardware,
            readings=(r.rotor_angle, r.rotor_rpm, r.current_counts, r.tension),
            dynamics=(*dyn.kernel_args, self.currents, np.zeros((1, N_JOINTS + 2 * n))),
            unwrap=(*u.state, u.period),
            scale=(loop.mm_per_count, loop.mm_s_per_rpm),
            controller=(controller.parameters, controller.state),
            use_acceleration=bool(controller.velocity_loop.feed_forward.inertia),
            desired=tuple(np.ascontiguousarray(a) for a in (x_desired, v_desired, a_desired))
            + (f_desired,),
            tare=(last_tare, tare.total, tare.counts),
            limits=(limits.bounds, limits.joint_limits, np.zeros(n)),
            saturation=(float(max_current), SATURATION_TICKS, np.zeros(n, dtype=np.int64),
                        np.zeros(n, dtype=bool), self.warn_tick),
            row=loop.row_block, command=controller.output.current_counts,
            scratch=(np.zeros(n), np.zeros(n), np.zeros(n),
                     controller.velocity_loop.all_measured),
            recording=(loop.recording.time, loop.recording.block), end_point=end_point)
        self._k0 = 0

    def run(self, k0: int, k1: int) -> tuple[int, int, int]:
        """Ticks k0…k1 − 1 (see :func:`~cdmtool.runtime.loop.run_ticks`): (next tick, status,
        the dynamics' code)."""
        plant, loop = self.plant, self.loop
        first = max(k0, 1)
        noise = self.noise[:max(k1 - first, 0)]
        if plant.sim.tension_noise > 0 and noise.shape[0]:
            plant.rng.standard_normal(out=noise)
        k, status, bad = self.kernel(k0, k1, noise, first, self._arrays)
        recorded = k + 1 if status == CHUNK_MODEL_ERROR else k
        stepped = recorded - k0 - (status == CHUNK_FAULT)
        loop.recording.count = recorded
        if stepped > 0:
            plant.last_sent = self.sent.copy()
        plant.dynamics.advanced_by(stepped)
        plant.state = plant.dynamics.state
        self._k0, self._k1 = k0, recorded
        return k, status, bad

    def log(self, writer, event, end_point: np.ndarray,
            ticks: list[tuple[int, str, str]]) -> None:
        """The last run's events, in the order the per-tick loop gives them (a tare before
        its tick, faults and warnings after), and with a log its ticks between them and then
        its end points (every :data:`END_POINT_EVERY` ticks: each message of another channel
        hands the writer the ticks it holds, so they go after the chunk's ticks)."""
        ticks = sorted(ticks, key=lambda item: item[0])
        period = self._arrays.period
        if writer is None:
            for k, kind, reason in ticks:
                event(k * period, kind, reason)
            return
        rec = self.loop.recording
        k = self._k0
        for at, kind, reason in ticks + [(self._k1, "", "")]:
            stop = min(at if kind == "tare" else at + 1, self._k1)
            if stop > k:  # the recording's channels are the log's fields, in its order
                writer.ticks(rec.time[k:stop], rec.block[k:stop], kept=True)
            k = max(k, stop)
            if kind:
                event(at * period, kind, reason)
        logged = np.arange(-(-self._k0 // END_POINT_EVERY) * END_POINT_EVERY, self._k1,
                           END_POINT_EVERY)
        writer.end_points(logged * period, end_point[logged])


def warm_up() -> None:
    """Compile every kernel of the closed loop with the types it runs with — the chunk loop of
    :func:`simulate_run` and the per-tick objects (:class:`ClosedLoop`, the controller's parts,
    the unwrapper, :class:`SimulatedArm`) — so that numba's on-disk cache is complete (``make``
    runs this after installing, with :func:`cdmtool.model.engine.warm_up`)."""
    from cdmtool.control.velocity import quantize_current
    from cdmtool.planning.convolution import convolution_profile
    from cdmtool.planning.limits import MoveLimits

    config = Config()
    profile = convolution_profile(np.full(1, 0.01), MoveLimits(), CONTROL_RATE_HZ, "phase",
                                  None)
    simulate_run(profile, config, load_g=10.0, settle_s=0.002)
    arm = config.arm
    controller = ImpedanceController(config.control, arm)
    loop = ClosedLoop(controller, arm, 2)
    plant = SimulatedArm(arm, config.sim)
    r = plant.measure()
    loop.start(r.rotor_angle, r.rotor_rpm, 0.0, np.zeros(N_CABLES))
    zeros = np.zeros(N_CABLES)
    plant.step(loop.tick(0.001, r.rotor_angle, r.rotor_rpm, r.tension, zeros, zeros, zeros,
                         zeros, frame_time=np.full(N_CABLES, 0.001)))
    loop.unwrapper.update(0, 0, 0, 0.002)
    controller.admittance.update(zeros)
    controller.velocity_loop.feed_forward.current(zeros, zeros, np.zeros(N_CABLES), zeros)
    quantize_current(zeros)


if __name__ == "__main__":
    warm_up()
