"""A move on the motors over CAN: pre-flight, tare, the 1 kHz loop, the safe stop.

:func:`stream_run` plays a profile through :class:`~cdmtool.runtime.loop.ClosedLoop` — the tick
``sim run`` uses, the same controller — against whatever answers on the buses of an
:class:`~cdmtool.drives.link.ArmLink`: the 12 RM2006/C610s, or the emulated arm.

1. Pre-flight, before any current: every motor answers (feedback from its ESC ID on its bus)
   and every cable's tension is within [``stream.slack_tension``, ``arm.max_tension``]. The
   feedback's arrivals are watched for ``stream.phase_probe_s``: where they fall in one
   window of the period, the ticks are put just after it
   (:func:`~cdmtool.runtime.realtime.tick_phase`).
2. Tare: ``stream.tare_s`` at rest with zero current (the screws self-lock), the tensions
   averaged (F_d = tare) and the rotors' turn counts homed (X = 0 where the run starts).
3. The loop, paced by a monotonic clock (:class:`~cdmtool.runtime.realtime.Pacer`): drain the
   buses, the controller's tick, the current commands, the safety checks, the run log.
4. However it ends — done, a fault, lost feedback, a limit, a send error, Ctrl-C or SIGTERM
   (noted by the handler, acted on at the next tick or pre-flight step:
   :mod:`cdmtool.interrupts`), an exception, the loop stalling (the watchdog, from its own
   thread) — zero current goes to every motor (three times, a tick apart), a ``stop`` event
   gives the reason ("interrupted by SIGTERM"), and the log is closed. A stop signal while
   the cables move is a soft stop first: from the next tick the loop plays the fastest
   jerk-limited stop from the commanded state (:func:`~cdmtool.planning.online.stop_samples`,
   within the planner's deceleration and jerk) and :data:`SOFT_STOP_SETTLE_S` at rest, every
   check running (a ``stopping`` event), then the zero; a second signal, or a fault, cuts the
   current at once. A stop for any reason
   but "done" raises :class:`~cdmtool.errors.SafetyStop` (or re-raises the exception, an
   :class:`~cdmtool.interrupts.Interrupted` with the run's ``result`` so far) after that.

``dry_run`` does all of it but sends zero current in every command frame (the commands the
controller computed are still logged).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cdmtool import interrupts
from cdmtool.analysis.velocity import LATE_TICK_FRACTION, crowded_frames_note
from cdmtool.config import Config
from cdmtool.config.stream import StreamSettings
from cdmtool.control.controller import ImpedanceController
from cdmtool.drives.link import ArmLink
from cdmtool.errors import BusError, SafetyStop
from cdmtool import jit
from cdmtool.model import engine
from cdmtool.model.parameters import GRAVITY_M_S2, N_CABLES
from cdmtool.model.poses import holding_slider_positions
from cdmtool.planning.online import load_stop_kernels, stop_limits, stop_samples, stop_ticks
from cdmtool.planning.profile import Profile
from cdmtool.runtime import faults
from cdmtool.runtime.faults import RunLimits, limit_fault, within_limits
from cdmtool.runtime.loop import ClosedLoop
from cdmtool.runtime.memory import touched_zeros
from cdmtool.runtime.realtime import (
    Pacer,
    Watchdog,
    realtime_scheduling,
    resolve_pacing,
    tick_phase,
)
from cdmtool.runtime.session import (
    CONTROL_RATE_HZ,
    ProfileAttachment,
    Tare,
    git_commit,
    on_ticks,
    open_run_log,
    resolve_desired_tension,
    run_config,
    run_log_writer,
    run_metadata,
    safe_stop,
    stop_reason as reason_of,
)

#: zero-current frames sent by the safe stop, a tick apart
ZERO_REPEATS = 3
#: how long the safe stop goes on sending zero, a tick apart, to a bus that refuses it (s)
ZERO_RETRY_S = 0.5
#: a tick that starts later than this after its deadline is late: a deadline miss (s; the
#: definition is :func:`cdmtool.analysis.velocity.is_late_tick`'s)
DEADLINE_MISS_S = LATE_TICK_FRACTION / CONTROL_RATE_HZ
#: from the log's start to the tare's first tick (s): time to open the log, start its writer
#: and set up the loop's scheduling, nothing imported or formatted there (5-8 ms measured on 2
#: cores, 9-17 ms beside two busy loops; a set-up held longer starts the tare late, its first
#: deadlines counted as the tare's skipped ticks)
START_LEAD_S = 0.04
#: how long a soft stop holds the cables at rest, the loop running, before the zero current
#: (s): the motors' velocity loop catching up with the stop
SOFT_STOP_SETTLE_S = 0.05
#: the live status line's period (s)
STATUS_EVERY_S = 0.1


@dataclasses.dataclass(frozen=True)
class StreamResult:
    """What a run did: its ticks' values (arrays (n,) or (n, 12), as :class:`SimRun`) and its
    timing."""

    time: np.ndarray
    x_desired: np.ndarray
    v_desired: np.ndarray
    a_desired: np.ndarray
    #: the commanded velocity v_c = v_d + ė (Eq. 37): what the drives were told
    v_command: np.ndarray
    x: np.ndarray
    v: np.ndarray
    tension: np.ndarray
    current: np.ndarray
    compensation: np.ndarray
    compute_us: np.ndarray
    late_us: np.ndarray
    #: whether each tick's wait began before its deadline (its lateness, if any, was the OS's)
    waited_on_time: np.ndarray
    #: the samples of the hold-move-hold each tick played (on the clock: a skipped tick's
    #: sample is not played), and the move's first and last of them
    sample: np.ndarray
    move_start: int
    move_end: int
    desired_source: str
    stop_reason: str
    events: tuple[tuple[float, str, str], ...]
    notes: tuple[str, ...]
    lost_frames: int
    unknown_frames: int
    #: CAN error frames received (a bus in trouble: wiring, termination, bitrate)
    error_frames: int
    frames_in: int
    frames_out: int
    skipped_ticks: int
    log_path: Path | None
    dry_run: bool
    #: command frames on the buses that this host did not send (another host's)
    foreign_frames: int = 0
    #: this host's own command frames that the buses echoed back
    echoed_frames: int = 0
    #: deadlines the tare's pacing skipped (before the run's first tick: not its ticks)
    tare_skipped_ticks: int = 0
    #: the run's last samples no tick played: the loop was held past their deadlines and the
    #: run ended at its next wake-up (not in ``skipped_ticks``, which counts the deadlines
    #: between the first and the last tick, as ``analyze`` counts them from the log)
    unplayed_end_ticks: int = 0
    #: feedback frames of other values less than a quarter period after their motor's
    #: previous one: stamped when read, not when on the bus (:mod:`cdmtool.drives.unwrap`)
    crowded_frames: int = 0
    #: motor-ticks of the loop whose motor sent no new feedback frame since the tick before
    #: (its velocity loop held its feedback part: :func:`~cdmtool.control.kernels.
    #: velocity_loop`)
    stale_feedback: int = 0

    @property
    def ticks(self) -> int:
        return len(self.time)

    def summary(self, moving: np.ndarray | None = None) -> dict:
        """The numbers ``cdmtool stream`` prints: ticks, deadline misses (and of them the
        ``held_misses``: ticks the loop waited for on time and the OS or the machine woke it
        late), worst and p99 tick compute time, max velocity error (while the profile moves),
        max tension, lost frames; the largest tracking error |v − v_c| and deviation from the
        plan |v − v_d| while moving (``max_velocity_error_mm_s`` is the tracking error)."""
        from cdmtool.analysis.tracking import largest_errors
        from cdmtool.analysis.velocity import is_late_tick

        compute = self.compute_us
        missed = is_late_tick(self.late_us, 1.0 / CONTROL_RATE_HZ)
        if moving is None:
            moving = np.zeros(self.ticks, dtype=bool)
            moving[(self.sample >= self.move_start) & (self.sample <= self.move_end)] = True
            moving = moving[:, None] & np.ones((1, self.v.shape[1]), dtype=bool)
        errors = largest_errors(self.v_desired, self.v_command, self.v, moving)
        misses = int(missed.sum()) + self.skipped_ticks
        deadlines = self.ticks + self.skipped_ticks  # a skipped tick's deadline passed too
        return {
            "ticks": self.ticks,
            "deadlines": deadlines,
            "deadline_misses": misses,
            "deadline_miss_rate": misses / deadlines if deadlines else 0.0,
            "held_misses": int((missed & self.waited_on_time).sum()),
            "late_ticks": int(missed.sum()),
            "skipped_ticks": self.skipped_ticks,
            "tare_skipped_ticks": self.tare_skipped_ticks,
            "unplayed_end_ticks": self.unplayed_end_ticks,
            "compute_us_median": float(np.median(compute)) if compute.size else 0.0,
            "compute_us_p99": float(np.percentile(compute, 99)) if compute.size else 0.0,
            "compute_us_worst": float(compute.max()) if compute.size else 0.0,
            "late_us_p99": float(np.percentile(self.late_us, 99)) if compute.size else 0.0,
            "late_us_worst": float(self.late_us.max()) if compute.size else 0.0,
            "max_velocity_error_mm_s": errors["max_tracking_error_mm_s"],
            **errors,
            "max_tension_n": float(np.nanmax(self.tension)) if self.tension.size else 0.0,
            "lost_frames": self.lost_frames,
            "crowded_frames": self.crowded_frames,
            "stale_feedback": self.stale_feedback,
            "unknown_frames": self.unknown_frames,
            "error_frames": self.error_frames,
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "foreign_frames": self.foreign_frames,
            "echoed_frames": self.echoed_frames,
            "stop_reason": self.stop_reason,
            "dry_run": self.dry_run,
            "log": None if self.log_path is None else str(self.log_path),
        }


#: what a watchdog stop means, and the setting to change, in the stop reason
_WATCHDOG_CAUSE = ("the loop was held that long (another process took its core: a shared "
                   "machine) or it hung; the timeout is stream.watchdog_s = {:g} ms and a tick "
                   "(raise it where the machine is shared: 0.2 s with --sim)")


def _limit_fault(link: ArmLink, loop: ClosedLoop, limits: RunLimits, now: float,
                 within=within_limits) -> str:
    """Why the run must stop at this tick, or "": another host commanding the run's ESCs
    (:attr:`ArmLink.foreign_command`), then the checks ``sim run`` makes too
    (:func:`~cdmtool.runtime.faults.limit_fault` on the link's latest readings: feedback
    lost, a tension out of range, a slider beyond its travel or too fast, a reported current
    beyond the C610's range). ``within``: :func:`~cdmtool.runtime.faults.within_limits`,
    compiled."""
    if link.foreign_command:
        return link.foreign_command
    return limit_fault(limits, link.tension, loop.x, loop.v, link.current,
                       received_at=link.received_at,
                       tension_received_at=link.tension_received_at, now=now,
                       describe=link.describe, within=within)


def _preflight(link: ArmLink, arm, settings: StreamSettings, period: float,
               expected: np.ndarray | None = None, start: str = "") -> float | None:
    """Every motor and sensor answers and every tension is within [slack_tension,
    max_tension] (else BusError, SafetyStop); then the ticks' phase: just after the feedback
    arrives, where it arrives at a common phase (the emulated arm's one timer; C610s on
    free-running timers have none: None); and no other host sends command frames on the
    buses (:func:`_check_no_other_host`). ``expected``: the tensions at the profile's
    start (:func:`_check_start`; None: not checked)."""
    interrupts.check()
    started = link.clock()
    silent = link.wait_for_feedback(settings.preflight_timeout_s)
    if silent:
        raise BusError("pre-flight: no answer from " + ", ".join(
            link.describe(c) + ("" if np.isfinite(link.received_at[c]) else " [no feedback]")
            + ("" if np.isfinite(link.tension_received_at[c]) else " [no tension]")
            for c in silent[:4]) + (f" and {len(silent) - 4} more" if len(silent) > 4 else "")
            + f" within {settings.preflight_timeout_s:g} s")
    tension = link.tension.copy()
    if tension.max() > arm.max_tension or tension.min() < settings.slack_tension:
        c = int(np.argmax(np.maximum(tension - arm.max_tension,
                                     settings.slack_tension - tension)))
        raise SafetyStop(f"pre-flight: cable {c + 1:02d} tension {tension[c]:.2f} N outside "
                         f"[stream.slack_tension {settings.slack_tension:g}, arm.max_tension "
                         f"{arm.max_tension:g}] N; nothing was sent")
    if expected is not None:
        _check_start(link, expected, settings, start)
    interrupts.check()
    phase = tick_phase(link.feedback_arrivals(settings.phase_probe_s), period)
    _check_no_other_host(link, settings.listen_s - (link.clock() - started))
    return phase


def start_tensions(arm, x0: np.ndarray, from_joints: np.ndarray | None, gravity: float,
                   load_g: float) -> np.ndarray:
    """The tensions (N) the arm holds at rest where the profile starts: the static
    equilibrium of the start's slider positions ``x0`` (the start pose's, or 0: straight)
    with the load known to hang (0 on the motors, where it is not known)."""
    from cdmtool.model.statics import static_equilibrium

    return static_equilibrium(arm, x0, load_g, gravity, q_start=from_joints,
                              strict=False).tensions


def _check_start(link: ArmLink, expected: np.ndarray, settings: StreamSettings,
                 start: str) -> None:
    """The arm where the profile starts: every tension at rest within
    ``stream.start_tolerance`` of ``expected`` (else SafetyStop, printing each cable's
    offset)."""
    offset = link.tension - expected
    if np.abs(offset).max() <= settings.start_tolerance:
        return
    raise SafetyStop(
        f"pre-flight: the arm is not where the profile starts ({start}): the tensions at rest "
        f"differ from the model's there by more than stream.start_tolerance "
        f"{settings.start_tolerance:g} N; measured − expected per cable: "
        + ", ".join(f"{c + 1:02d} {d:+.2f} N" for c, d in enumerate(offset))
        + " (a run that ended at a pose leaves the arm there: move it back, or plan from "
        "there; nothing was sent)")


def _check_no_other_host(link: ArmLink, more_s: float) -> None:
    """Listen ``more_s`` longer (if > 0): any command frame this host did not send (it has
    sent none yet) is another host's, and refuses the run (SafetyStop, naming each ID, bus and
    what kind of controller sends it)."""
    end = link.clock() + max(more_s, 0.0)
    while link.clock() < end and not link.foreign_seen:
        interrupts.check()
        link.poll()
        time.sleep(1e-3)
    link.poll()
    report = link.foreign_report()
    if report:
        raise SafetyStop(f"pre-flight: {report}; nothing was sent")


@jit.compiled_mode
def stream_run(profile: Profile, config: Config, link: ArmLink, *,
               impedance: bool | None = None, desired_tension: str | float | Path = "auto",
               from_joints: np.ndarray | None = None, gravity: float = GRAVITY_M_S2,
               dry_run: bool = False, log_path: Path | None = None,
               profile_path: Path | None = None, realtime: bool = True,
               status: Callable[[dict], None] | None = None,
               tick_hook: Callable[[int], None] | None = None,
               metadata: dict[str, str] | None = None,
               settings: StreamSettings | None = None,
               known_load_g: float | None = None) -> StreamResult:
    """Play ``profile`` on the motors behind ``link`` (see the module doc).

    ``from_joints``: the pose the arm starts in (rad), if known (F_d = model needs it);
    ``status(dict)``: called every :data:`STATUS_EVERY_S` with time left, worst tracking error
    and largest tension; ``tick_hook(k)``: called inside each tick with its sample k (on the
    clock: a skipped tick's k is not seen; tests inject faults with it); ``metadata``: added
    to the log's metadata record (the bus map, the interface…); ``known_load_g``: the load
    known to hang at the end point (the emulated arm's), which the pre-flight's start check
    expects (None: unknown, the arm expected unloaded).
    """
    settings = StreamSettings() if settings is None else settings
    config = run_config(profile, config, impedance)
    control = config.control
    arm = config.arm
    period = 1.0 / CONTROL_RATE_HZ
    controller = ImpedanceController(control, arm, period)

    # the sliders' absolute positions (for the static map) are the start pose's; the host's X
    # is homed to 0 where the run starts, so the profile is played relative to it
    x0 = np.zeros(N_CABLES) if from_joints is None else \
        holding_slider_positions(arm, from_joints, gravity=gravity)
    n_tare = max(1, round(settings.tare_s * CONTROL_RATE_HZ))
    # as in `sim run`: the controller holds the start for settle_s (the impedance reaches its
    # steady state under the load before the move, not during it), then the move, then holds
    n_pre = n_post = round(settings.settle_s * CONTROL_RATE_HZ)
    n = n_pre + profile.n_samples + n_post
    times = np.arange(n) * period
    # a stop signal during the move decelerates every cable within the planner's limits
    # first (the soft stop): room after the run's last tick for the longest stop from any
    # sample, the profile held at its last sample there like the ticks after the move
    a_stop, j_stop = stop_limits(config.planner.limits)
    settle_ticks = round(SOFT_STOP_SETTLE_S * CONTROL_RATE_HZ)
    room = stop_ticks(profile.velocity, profile.acceleration, a_stop, j_stop,
                      period) + settle_ticks
    load_stop_kernels()   # compiled: the tick a signal is seen computes its stop in µs
    n_room = n + room
    x_relative = on_ticks(profile.position, n_pre, n_post + room)
    v_desired = on_ticks(profile.velocity, n_pre, n_post + room)
    a_desired = on_ticks(profile.acceleration, n_pre, n_post + room)
    move_start, move_end = n_pre, n_pre + profile.n_samples - 1
    # before the loop (no current yet): if anything fails — F_d's log unreadable, a silent
    # motor, a tension out of range, Ctrl-C while it waits — zero current goes to every
    # motor all the same
    # every frame from the pre-flight on is logged: kept here until the log is open
    before_log: list[np.ndarray] = []
    if log_path is not None:
        link.on_frames = lambda rows: before_log.append(rows.copy())
    try:
        profile_attachment = ProfileAttachment.once(profile, profile_path)
        source, f_desired = resolve_desired_tension(
            desired_tension, config, x_relative[:n] + x0, times, move_start, period,
            pose_known=from_joints is not None, gravity=gravity, attachment=profile_attachment)
        f_desired = on_ticks(f_desired, 0, room)
        limits = RunLimits.of(config, settings)
        within = jit.compiled_module(faults).within_limits
        # what the log needs that takes time, made before the run's clock starts (the lead
        # before the tare is for opening the log): the profile's bytes and their hash (a long
        # profile planned in memory takes a good part of a second to format), the git commit
        # (a subprocess), the writer's modules (multiprocessing with them: 3-5 ms)
        attachment = None if log_path is None else profile_attachment()
        git_commit()
        if log_path is not None:
            run_log_writer()

        # the pre-flight: the motors heard, the start pose's tensions
        expected = start_tensions(arm, x0, from_joints, gravity, known_load_g or 0.0)
        start_name = "straight, sliders at 0" if from_joints is None else \
            "joints " + " ".join(f"{q:g}" for q in np.round(np.degrees(from_joints), 3)) + " deg"
        phase = _preflight(link, arm, settings, period, expected, start_name)
        phase_note = (f"ticks {phase * 1e3:.2f} ms into the period, just after the feedback "
                      "arrives" if phase is not None else
                      "the feedback arrives at no common phase" if settings.phase_probe_s else
                      "the ticks' phase not chosen (stream.phase_probe_s = 0)")

        # one tick on a throwaway loop first, and the limit checks: whatever is compiled or cached
        # on a first call happens here, not inside the 1 kHz loop
        zeros = np.zeros(N_CABLES)
        throwaway = ClosedLoop(ImpedanceController(control, arm, period), arm, 1)
        throwaway.tick(0.0, zeros.astype(np.int64), zeros.astype(np.int64), zeros, zeros, zeros,
                       zeros, zeros, frame_time=zeros)
        _limit_fault(link, throwaway, limits, 0.0, within)
        loop = ClosedLoop(controller, arm, n_room)
        compute_us = touched_zeros(n_room)
        late_us = touched_zeros(n_room)
        waited_on_time = np.ones(n_room, dtype=bool)
        played = np.zeros(n_room, dtype=np.int64)
        events: list[tuple[float, str, str]] = []
        # One time axis for the log: 0 is the log's start (wall clock); the tare starts
        # START_LEAD_S later (time to open the log and start its writer) and the move after it.
        wall_minus_monotonic = time.time() - time.monotonic()
        log_zero_ns = time.time_ns()
        log_zero = log_zero_ns * 1e-9
        tare_start = time.monotonic() + START_LEAD_S
        if phase is not None:
            tare_start += (phase - tare_start) % period
        move_start_s = tare_start + wall_minus_monotonic - log_zero + (n_tare + n_pre) * period
        # the load and the seed are the emulated arm's (given in ``metadata``); on the motors the
        # load is not known: "" (such a log is not an unloaded F_d source)
        meta = run_metadata(config, profile_path=profile_path, load_g=0.0, gravity=gravity,
                            source=source, seed=0, settle_s=settings.settle_s,
                            move_start_s=move_start_s,
                            move_end_s=move_start_s + (move_end - move_start) * period,
                            simulated=False, move_start_tick=move_start,
                            dry_run=str(dry_run).lower(), tare_s=repr(n_tare * period))
        meta["load_g"] = ""
        meta.update(metadata or {})
        writer = None

        def log_frames(rows: np.ndarray) -> None:   # stamped with their own (wall) timestamps
            writer.frame_rows(rows, log_zero)

        def event(t: float, kind: str, reason: str) -> None:
            events.append((t, kind, reason))
            if writer is not None:
                writer.event(t, kind, reason)

        def warn(t: float, text: str) -> None:   # a note of the result, a warning event too
            notes.append(text)
            event(t, "warning", text)

        watchdog = Watchdog(settings.watchdog_s + period, lambda reason: link.send_zero(), period)
        # a loop that is not real-time (tests, --no-realtime) sleeps: it has no core of its own
        pacing = resolve_pacing(settings.pacing) if realtime else "sleep"
        pacer = Pacer(period, pacing=pacing)
        stop_reason = "done"
        k = 0
        t = 0.0
        tare_skipped = None   # the pacer's skipped deadlines when the loop starts
        unplayed = 0          # the run's last samples, held past (_held_past_end)
        notes: list[str] = []
        error: BaseException | None = None
        stop_note = interrupts.NOTE   # a stop signal's note: looked at on every tick
    except BaseException as error:
        try:
            _zero_all(link)
        except BusError as refused:   # the error that stopped the run is the one raised
            error.zero_refused = str(refused)
        raise
    try:
        interrupts.check()   # one noted since the pre-flight: zero current, no log
        if log_path is not None:
            # no sender thread: the loop passes the log to its writer process itself after
            # each tick's work (:meth:`~RunLogWriter.pump`), so that no other thread takes the
            # interpreter lock from it. Opened within the try and with signals held: a stop
            # signal while it opens is acted on at the tare's first tick, whose safe stop
            # closes it
            with interrupts.held():
                writer = open_run_log(log_path, meta, attachment, start_ns=log_zero_ns,
                                      sender_thread=False)
                for rows in before_log:   # the pre-flight's, before the log's time 0
                    log_frames(rows)
                before_log.clear()
                link.on_frames = log_frames
        with realtime_scheduling(realtime, pacing=pacing) as sched_notes:
            for text in sched_notes:
                warn(0.0, text)
            event(0.0, "start", f"stream: {n} ticks at {CONTROL_RATE_HZ:g} Hz after a "
                                f"{n_tare * period:g} s tare, impedance "
                                f"{'on' if control.impedance else 'off'}, F_d from {source}, "
                                f"pacing {pacing}, {phase_note}"
                                + (", DRY RUN (zero current)" if dry_run else ""))
            tare = Tare()
            if writer is not None:
                writer.pump(budget=None)   # the attachments, before the first tick
            link.poll()   # what queued up while the log opened: not the first tick's work
            watchdog.start(armed=False)    # its thread and timer: not the first tick's work
            pacer.start(at=tare_start)
            for i in range(n_tare):        # at rest, zero current: tare and homing
                pacer.wait()
                if i == 0:                 # watching from the first deadline on
                    watchdog.feed()
                if stop_note.signal_name:
                    raise interrupts.Interrupted(stop_note.signal_name)
                link.poll()
                link.send_zero()
                watchdog.feed()
                value = tare.add(link.tension)
                if writer is not None:
                    writer.pump()
            t = pacer.deadline(pacer.tick - 1) + wall_minus_monotonic - log_zero
            if source == "tare":
                f_desired[:] = value
                event(t, "tare", f"F_d = mean of {tare.count} tension readings at rest: "
                      + ", ".join(f"{f:.2f}" for f in value) + " N")
            loop.start(link.angle, link.rpm, link.frame_time.copy(), np.zeros(N_CABLES))
            # every feedback frame is unwrapped as it arrives (two frames of a motor between
            # ticks are not a lost one); the tick's own update then sees nothing new
            link.unwrapper = loop.unwrapper
            next_status = 0.0
            command = loop.command
            # the hold-move-hold is on the clock from here: the pacer's tick j after the
            # tare's plays sample j (deadline + j·T), so a skipped tick skips its sample and
            # the ones after it keep their time (a tare that began late, its log slow to open,
            # delays the whole of it)
            first_tick = pacer.tick
            tare_skipped = pacer.skipped
            i = 0                          # the ticks run (fewer than n after skipped ones)
            end = n                        # a soft stop's last sample + 1, once it starts
            # the stop signals acted on: none yet (one noted since the tare's last tick is
            # acted on at the first tick; a second one cuts a soft stop short)
            signals = 0
            soft = None                    # the soft stop's signal, once it starts
            while pacer.tick - first_tick < end:
                late = pacer.wait()
                woke = time.perf_counter()
                k = pacer.tick - 1 - first_tick    # the sample on the clock
                if k >= end:                   # the last deadlines were skipped
                    unplayed = end - (int(played[i - 1]) + 1 if i else 0)
                    warn(pacer.deadline(first_tick + end - 1) + wall_minus_monotonic - log_zero,
                         _held_past_end(unplayed, end, soft,
                                        v_desired[played[i - 1]] if i else None))
                    break
                waited_on_time[i] = pacer.waited_on_time
                played[i] = k
                if watchdog.fired:
                    raise SafetyStop(f"{watchdog.reason}: "
                                     + _WATCHDOG_CAUSE.format(settings.watchdog_s * 1e3) + (
                        f"; its zero-current send failed: {watchdog.error}"
                        if watchdog.error is not None else ""))
                t = pacer.deadline(pacer.tick - 1) + wall_minus_monotonic - log_zero
                if stop_note.count != signals:
                    stop = None if soft or k == 0 else stop_samples(
                        x_relative[k - 1], v_desired[k - 1], a_desired[k - 1], a_stop, j_stop,
                        period)
                    if stop is None:   # at rest, or a second signal: zero current at once
                        raise interrupts.Interrupted(stop_note.signal_name)
                    end = k + _play_soft_stop(stop, settle_ticks, k, x_relative, v_desired,
                                              a_desired, f_desired)
                    signals, soft = stop_note.count, stop_note.signal_name
                    event(t, "stopping", f"{soft}: every cable decelerates within "
                          f"{a_stop:g} mm/s² and {j_stop:g} mm/s³ ({(end - k) * period:.3f} s), "
                          "then zero current; a second signal cuts it at once")
                link.poll()
                now = link.clock()
                if tick_hook is not None:
                    tick_hook(k)
                # the unwrapper sees each motor's own frame time: a motor whose frame is late
                # is predicted from its rpm, and lost frames are counted; one whose frame did
                # not come since the last tick's poll is not measured again
                loop.tick(t, link.angle, link.rpm, link.tension, x_relative[k], v_desired[k],
                          f_desired[k], a_desired[k], frame_time=link.frame_time,
                          measured=link.fresh)
                fault = _limit_fault(link, loop, limits, now, within)
                if fault:
                    stop_reason = f"fault: {fault}"
                    event(t, "fault", stop_reason)
                    break
                if dry_run:
                    link.send_zero()
                else:
                    link.send_currents(command)
                compute_us[i] = (time.perf_counter() - woke) * 1e6
                late_us[i] = late * 1e6
                i += 1
                if writer is not None:
                    writer.tick(t, loop.log_row, compute_us[i - 1], late_us[i - 1])
                    writer.pump()
                watchdog.feed()
                if status is not None and k * period >= next_status:
                    # the worst since the last report; the caller prints it from a thread of
                    # its own (no terminal I/O in the tick)
                    next_status = k * period + STATUS_EVERY_S
                    since = slice(max(i - round(STATUS_EVERY_S / period), 0), i)
                    rec = loop.recording.values
                    status({"time_s": k * period, "time_left_s": (end - 1 - k) * period,
                            "max_velocity_error_mm_s": float(np.abs(
                                rec["v"][since] - rec["v_command"][since]).max()),
                            "max_tension_n": float(rec["tension"][since].max())})
            if soft:   # the soft stop is over: the cables at rest, the current goes
                raise interrupts.Interrupted(soft)
    except BaseException as e:  # noqa: BLE001 (every way out ends in the safe stop below)
        error = e
        stop_reason = reason_of(e)
    finally:
        stop_time = time.time() - log_zero
        def stop_motors() -> None:
            """Zero current to every motor, then what the run's feedback frames' stamps say
            (crowded frames, counted up to the zero), then the watchdog ends (it must not go
            on sending, unlogged, while the log closes)."""
            try:
                if note := _zero_all(link):
                    warn(stop_time, note)
                if note := crowded_frames_note(loop.unwrapper.crowded_frames, link.describe):
                    warn(stop_time, note)
            finally:
                watchdog.stop()

        try:
            safe_stop(stop_motors, event, stop_time, stop_reason, writer)
        finally:
            watchdog.stop()
            link.on_frames = None
            link.unwrapper = None
    if error is not None and not isinstance(error, (SafetyStop, BusError,
                                                    interrupts.Interrupted)):
        raise error
    if link.foreign_seen and not link.foreign_command:   # to IDs this run does not use
        notes.append(link.foreign_report())
    rec = loop.recording
    m = rec.count
    v = rec.values
    result = StreamResult(
        time=rec.time[:m].copy(), x_desired=v["x_desired"][:m], v_desired=v["v_desired"][:m],
        a_desired=a_desired[played[:m]], v_command=v["v_command"][:m], x=v["x"][:m],
        v=v["v"][:m], tension=v["tension"][:m],
        current=v["current"][:m], compensation=v["compensation"][:m],
        compute_us=compute_us[:m], late_us=late_us[:m], waited_on_time=waited_on_time[:m],
        sample=played[:m].copy(), move_start=move_start,
        move_end=move_end, desired_source=source, stop_reason=stop_reason,
        events=tuple(events), notes=tuple(notes),
        lost_frames=int(loop.unwrapper.lost_frames.sum()), unknown_frames=link.unknown_frames,
        error_frames=link.error_frames,
        frames_in=link.frames_in, frames_out=link.frames_out,
        # the deadlines from the first to the last tick that no tick ran at (the counts of
        # cdmtool.analysis.velocity): those a tick's sample skipped
        skipped_ticks=int(played[m - 1]) + 1 - m if m else 0,
        log_path=None if writer is None else Path(log_path), dry_run=dry_run,
        foreign_frames=sum(link.foreign_seen.values()), echoed_frames=link.echoed_frames,
        tare_skipped_ticks=pacer.skipped if tare_skipped is None else tare_skipped,
        unplayed_end_ticks=unplayed, crowded_frames=int(loop.unwrapper.crowded_frames.sum()),
        stale_feedback=int(controller.velocity_loop.unmeasured.sum()))
    if isinstance(error, interrupts.Interrupted):
        error.result = result   # the caller prints what the run did until then
        raise error
    if stop_reason != "done":
        stop = SafetyStop(f"the run stopped: {stop_reason} (zero current sent to every motor"
                          + (f"; its log: {log_path}" if log_path else "") + ")")
        stop.result = result
        raise stop
    return result


def _held_past_end(unplayed: int, end: int, soft: str | None,
                   v_last: np.ndarray | None) -> str:
    """What a run held past its last ``unplayed`` deadlines (of ``end`` samples) says: it
    ended at the loop's next wake-up, those samples unplayed; after a soft stop
    (``soft``: its signal), the largest velocity its last tick played commanded (``v_last``,
    mm/s) — the cables were not all brought to rest by the loop, the zero current and the
    self-locking screws stopped them."""
    text = (f"the loop was held past the run's last {unplayed} deadline"
            f"{'' if unplayed == 1 else 's'} (samples {end - unplayed}–{end - 1}, unplayed): it "
            "ended at its next wake-up")
    if soft and v_last is not None:
        text += (f"; the soft stop's last tick played commanded up to "
                 f"{float(np.abs(v_last).max()):.3g} mm/s, and the zero current stopped the rest")
    return text


def _play_soft_stop(stop: np.ndarray, settle: int, k: int, x_relative: np.ndarray,
                    v_desired: np.ndarray, a_desired: np.ndarray, f_desired: np.ndarray) -> int:
    """The soft stop's samples (:func:`stop_samples`, (4, ticks, cables)), then ``settle``
    ticks at rest where it ends, played from sample k on in place of the profile's; F_d held
    at sample k − 1's. Returns their ticks."""
    m = min(stop.shape[1], len(x_relative) - k)
    x_relative[k:k + m] = stop[0, :m]
    v_desired[k:k + m] = stop[1, :m]
    a_desired[k:k + m] = stop[2, :m]
    end = min(k + m + settle, len(x_relative))
    x_relative[k + m:end] = stop[0, m - 1]
    v_desired[k + m:end] = 0.0
    a_desired[k + m:end] = 0.0
    f_desired[k:end] = f_desired[k - 1]
    return end - k


def _zero_all(link: ArmLink, retry_s: float = ZERO_RETRY_S) -> str | None:
    """Zero current to every motor, :data:`ZERO_REPEATS` times a tick apart; every bus is tried
    even if one fails. While a bus refuses it, the zero is sent again every tick for up to
    ``retry_s``: a C610's behaviour when its commands stop is not documented (DESIGN §2), so a
    bus that recovers gets the zero. Then a note of the refusals (None if there was none); if
    the zero never went out on every bus, the first failure is raised, saying so."""
    failure: BusError | None = None
    tries = refusals = 0
    deadline = time.monotonic() + retry_s
    while True:
        try:
            link.send_zero()
            refused = False
        except BusError as e:
            failure = failure or e
            refused = True
            refusals += 1
        tries += 1
        if tries >= ZERO_REPEATS and (not refused or time.monotonic() >= deadline):
            break
        time.sleep(1.0 / CONTROL_RATE_HZ)
    if failure is None:
        return None
    if refused:
        raise BusError(f"{failure}; the zero was refused for {retry_s:g} s ({tries} tries): "
                       "that bus's motors stop only by their C610s' own command timeout")
    return (f"the safe stop's zero was refused {refusals} of {tries} times ({failure}), then "
            "went out on every bus")


def load_kernels(given_up: Callable[[], bool] = lambda: False) -> None:
    """Load numba and every compiled kernel a run calls, from the on-disk cache (about a
    second a process): the arm model's (the unloaded static map of F_d = model solves its
    equilibria compiled, not interpreted) and the stream's own (:func:`warm_up`).
    ``stream --sim`` calls it while the emulated arm's child starts; ``given_up()`` true
    between the steps (the child ended) leaves the rest to the run."""
    engine.compiled()
    if not given_up():
        warm_up()


def warm_up() -> None:
    """Compile the kernels only the stream runs — the compiled receive and send, the
    socketcand parser and formatter, the limit checks, the soft stop — so that numba's on-disk
    cache is complete (``make`` runs this after installing)."""
    import can

    from cdmtool.drives import socketcand_client
    from cdmtool.drives.busmap import BusMap
    from cdmtool.formats.frames import RX, frame_rows

    config = Config()
    buses = [can.Bus(interface="virtual", channel=f"cdmtool-warm-up-{b}")
             for b in range(BusMap(config.bus).n_buses)]
    try:
        link = ArmLink(buses, BusMap(config.bus))
        loop = ClosedLoop(ImpedanceController(config.control, config.arm), config.arm, 1)
        _limit_fault(link, loop, RunLimits.of(config), 0.0,
                     jit.compiled_module(faults).within_limits)
    finally:
        for bus in buses:
            bus.shutdown()
    kernels = socketcand_client._kernels()
    kernels.parse_frames(np.zeros(1, dtype=np.uint8), 0, frame_rows(1), 0, 0, RX)
    kernels.send_text(frame_rows(1), 0, np.zeros(1, dtype=np.uint8))
    with jit.using("compiled"):
        load_stop_kernels()


if __name__ == "__main__":
    warm_up()
