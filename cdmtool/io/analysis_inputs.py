"""What `cdmtool analyze` reads: the velocities of a run log, end-point trajectories of run
logs or CSV files, as arrays for :mod:`cdmtool.analysis` (the adapters; the analysis is pure).

A run log's ticks hold the desired and the measured velocity of every cable; the desired
acceleration (for the phases) is that of the profile attached to the log, placed at the
log's ``move_start_s`` (:func:`cdmtool.analysis.velocity.desired_at`) and checked against the
ticks' desired velocity; a log without its profile takes the desired velocity's differences.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from cdmtool import interrupts
from cdmtool.errors import ConfigError, FileError, InputError
from cdmtool.formats.can_msgs import RX_TOPIC, TX_TOPIC
from cdmtool.formats.frames import RX

#: the columns of an end-point trajectory CSV (a camera or a motion tracker)
TRAJECTORY_COLUMNS = ("time_s", "x_mm", "y_mm", "z_mm")
#: attachment suffixes that are the run's profile
PROFILE_SUFFIXES = (".csv", ".parquet")


@dataclasses.dataclass(frozen=True)
class VelocityInput:
    """A run's velocities on the instants of its measurements (n,) and (n, cables)."""

    path: Path
    time: np.ndarray
    v_desired: np.ndarray
    #: (n, cables), or a function of a cable's index giving its (n,) column (a run log's:
    #: :func:`cdmtool.analysis.tracking.motion_phases` takes either)
    a_desired: Any
    v: np.ndarray
    #: frames (ticks) lost and late, per cable
    lost: np.ndarray
    late: np.ndarray
    #: "run log" or the raw log's format
    source: str
    #: the limits whose fractions are "zero" (the config the run used)
    limits: Any
    #: what the analysis should say about its input (a cut log, no profile attached…)
    notes: tuple[str, ...] = ()
    metadata: dict[str, str] = dataclasses.field(default_factory=dict)
    #: a raw log's cables, each measured at its own frames' instants: the statistics of each
    #: phase (:func:`cdmtool.analysis.velocity.cable_bands`), None for a cable without
    #: frames; ``time`` … ``v`` are then a grid of the profile's period for Fig. 9 (empty
    #: unless asked for)
    series: tuple | None = None
    #: the phases on ``time`` (raw logs: from the profile's own samples)
    phases: np.ndarray | None = None
    #: more fields per cable for the summary
    cable_extra: tuple[dict[str, Any], ...] = ()
    #: the log's duration (s), when ``time`` does not say it
    duration_s: float | None = None
    #: the commanded velocity v_c = v_d + ė (Eq. 37) and the compensation e (mm) on
    #: ``time`` (a run log's ticks); None for a raw CAN log, which holds currents, not v_c
    v_command: np.ndarray | None = None
    compensation: np.ndarray | None = None
    #: a raw log: where its profile starts and how well it fits there
    #: (:meth:`cdmtool.analysis.alignment.Alignment.summary`)
    alignment: dict[str, Any] | None = None
    #: a run log's ticks, and of them the skipped and the late
    #: (:mod:`cdmtool.analysis.velocity`'s counts); None for a raw CAN log
    ticks: int | None = None
    skipped_ticks: int | None = None
    late_ticks: int | None = None


def logged_config(metadata: dict[str, str], fallback: Any) -> Any:
    """The config a run log was made with (its metadata), else ``fallback``."""
    from cdmtool.config import Config, build

    try:
        return build(Config, tomllib.loads(metadata["config"]))
    except (KeyError, tomllib.TOMLDecodeError, ConfigError, InputError):
        return fallback


def _metadata_number(metadata: dict[str, str], key: str, default: float) -> float:
    try:
        value = float(metadata[key])
    except (KeyError, ValueError):
        return default
    return value if math.isfinite(value) else default


def _attached_profile(log, config) -> tuple[Any, str] | None:
    """The profile attached to a run log and its name, or None if it has none."""
    from cdmtool.io.profiles import read_profile

    names = [n for n in log.attachments if Path(n).suffix.lower() in PROFILE_SUFFIXES]
    if not names:
        return None
    name = names[0]
    rate = 1.0 / _metadata_number(log.metadata, "tick_period_s", 1e-3)
    with tempfile.TemporaryDirectory(prefix="cdmtool-") as folder:
        path = Path(folder) / Path(name).name
        path.write_bytes(log.attachments[name])
        try:
            profile, _ = read_profile(path, config.arm, rate)
        except InputError as e:
            raise InputError(f"{log.path}: its attached profile {name}: "
                             f"{str(e).removeprefix(str(path) + ': ')}") from None
    return profile, name


#: the per-cable tick fields :func:`run_log_velocity` keeps (``read_run_log(fields=…)``); the
#: positions x_mm it only reduces, as they are read (:func:`read_velocity_run_log`)
RUN_LOG_VELOCITY_FIELDS = ("v_desired_mm_s", "v_mm_s", "v_command_mm_s", "compensation_mm")


def run_log_velocity(log, fallback_config) -> VelocityInput:
    """The velocities of a :class:`~cdmtool.runlog.reader.RunLog` (see the module doc);
    InputError for a log without ticks or whose profile is not the one its ticks follow."""
    from cdmtool.analysis.velocity import (
        PositionVelocityCheck,
        crowded_frames_note,
        desired_at,
        late_ticks,
        sample_in_force,
        skipped_ticks,
    )
    from cdmtool.runlog.reader import tick_column

    ticks = log.ticks
    if len(ticks) == 0:
        cut = "" if log.complete else " (the file is cut before its first complete chunk)"
        raise InputError(f"{log.path} has no ticks (/cdmtool/tick){cut}: nothing to analyse")
    n = log.n_cables
    config = logged_config(log.metadata, fallback_config)
    limits = config.planner.limits
    period = _metadata_number(log.metadata, "tick_period_s", 1.0 / config.planner.rate_hz)
    time = ticks["time_s"].to_numpy()
    columns = {field: log.cable_values(field) for field in RUN_LOG_VELOCITY_FIELDS
               if tick_column(1, field) in ticks}
    v_desired, v = columns["v_desired_mm_s"], columns["v_mm_s"]
    # the check of Eq. 36: the velocity of the positions the unwrapped angles gave (Eq. 35),
    # reduced as the log was read, or here of the positions it kept
    check = next((r for r in log.reductions if isinstance(r, PositionVelocityCheck)), None)
    if check is None:
        check = PositionVelocityCheck()
        check.add(time, log.cable_values("x_mm"), v)
    notes = []
    if not log.complete:
        notes.append(f"the log is cut (its run did not close it): analysed up to "
                     f"{time[-1]:.3f} s")
    attached = _attached_profile(log, config)
    if attached is None:
        notes.append("no profile is attached to the log: the desired acceleration is the "
                     "difference of the desired velocity")
        def a_desired(c: int) -> np.ndarray:   # a cable at a time (see motion_phases)
            return np.diff(v_desired[:, c], prepend=v_desired[0, c]) / period
        first_deadline = None   # the run's clock is not known without its profile
    else:
        profile, name = attached
        if profile.n_cables > n:
            raise InputError(f"{log.path}: its profile {name} has {profile.n_cables} cables, "
                             f"the log {n}")
        # the profile is on the clock: the tick at time t plays the sample in force then
        # (sample n over [nT, (n+1)T) from move_start_s), skipped ticks or not
        clocks = [(time, _metadata_number(log.metadata, "move_start_s", 0.0))]
        if str(log.metadata.get("move_start_tick", "")).strip().isdigit():
            # logs of streams before the profile was on the clock: the k-th tick after the
            # move's first played sample k, whatever its time
            first = int(log.metadata["move_start_tick"])
            clocks.append(((np.arange(time.size) - first) * period, 0.0))
        for attempt in range(len(clocks) + 1):
            if attempt == len(clocks):
                # a stream whose tare began late (its log slow to open) started the move
                # later than move_start_s: the start that fits the ticks' own v_d
                from cdmtool.analysis.alignment import best_offset

                found = best_offset([time - time[0]] * profile.n_cables,
                                    [v_desired[:, c] for c in range(profile.n_cables)],
                                    profile.velocity, period).offset_s
                clocks.append((time, time[0] + found))
            at, start = clocks[attempt]
            # a cable at a time (a one-hour log's (ticks, cables) temporaries would be GBs);
            # a cable the profile lacks is planned at rest
            off = [np.abs(desired_at(at, start, period, profile.velocity[:, c])
                          - v_desired[:, c]).max() for c in range(profile.n_cables)]
            off += [np.abs(v_desired[:, c]).max() for c in range(profile.n_cables, n)]
            worst = float(np.max(off))
            if worst <= 1e-9 * limits.v_max:
                break
        if worst > 1e-9 * limits.v_max:
            raise InputError(f"{log.path}: its ticks do not follow its attached profile {name} "
                             f"(desired velocities differ by up to {worst:.3g} mm/s)")
        sample = sample_in_force(at, start, period, len(profile.acceleration))
        # the run's first deadline: its hold before the move, settle_s before the move's
        # start on the clock the ticks follow
        settle = _metadata_number(log.metadata, "settle_s", math.nan)
        first_deadline = start - round(settle / period) * period \
            if at is time and math.isfinite(settle) else None

        def a_desired(c: int) -> np.ndarray:   # a cable at a time; at rest past the profile's
            return profile.acceleration[sample, c] if c < profile.n_cables \
                else np.zeros(time.size)
    late = late_ticks(ticks["late_us"].to_numpy(), period) if "late_us" in ticks else 0
    lost_frames = late_frames = None
    counted = next((r for r in log.reductions if isinstance(r, FeedbackFrameCounts)), None)
    if counted is None and log.frames is not None:   # the frames were kept: count them here
        counted = FeedbackFrameCounts(config)
        counted.add_frames(log.frames)
    on_can = any(log.counts.get(topic, 0) for topic in (TX_TOPIC, RX_TOPIC))
    if counted is not None and on_can:   # a run on CAN: its frames counted as a raw log's
        lost, late_counted, _, out_of_order = counted.counts()
        lost_frames, late_frames = lost[:n], late_counted[:n]
        if note := crowded_frames_note(counted.crowded):
            notes.append(note)
        if out_of_order:
            notes.append(f"{out_of_order} feedback frames are logged out of time order "
                         "across the log's chunks: their gaps are counted as they come")
    else:
        notes.append("the log holds no CAN frames (a simulated run): no frame is lost or "
                     "late, and none is counted")
    v_command = columns.get("v_command_mm_s")
    if v_command is None:
        notes.append("the log's ticks have no commanded velocity v_c: the errors are the "
                     "deviation from the plan v − v_d only")
    return VelocityInput(log.path, time, v_desired, a_desired, v, lost_frames, late_frames,
                         "run log", limits, tuple(notes), dict(log.metadata),
                         cable_extra=tuple({"angle_check_rms_mm_s": float(x)}
                                           for x in check.rms_mm_s()),
                         v_command=v_command, compensation=columns.get("compensation_mm"),
                         ticks=int(time.size),
                         skipped_ticks=skipped_ticks(time, period, first_deadline),
                         late_ticks=late)


class FeedbackFrameCounts:
    """Per cable, its motor's feedback frames lost, late, duplicated and crowded, by the rule
    a raw log's are counted with (:func:`cdmtool.analysis.velocity.motor_frames`), counted a batch
    of a run log's frames at a time as it is read (:meth:`add_frames`): a stream's one-hour
    log holds 47 M frames, which are then not kept. The bus map and the feedback rate are the
    log's own config (its metadata, which cdmtool writes before any frame), else
    ``fallback_config``'s. Each motor's last frame is carried to the next batch, so that the
    counts are those of all its frames in time order; a frame older than the batch before's
    last is counted in :attr:`out_of_order` (its gap then is taken as it comes). Batches are
    gathered up to :data:`BATCH_FRAMES` before they are counted (fewer, larger numpy calls);
    :meth:`counts` counts what is left."""

    #: frames gathered before they are counted
    BATCH_FRAMES = 1 << 18
    #: the frames it counts: the received (feedback) ones (``read_run_log`` decodes no other)
    frame_directions = (RX,)

    def __init__(self, fallback_config) -> None:
        self.fallback = fallback_config
        self.config = None
        self._lost = self._late = self._duplicates = self._crowded = np.zeros(0, dtype=int)
        self._out_of_order = 0
        self._last: list[tuple | None] = []
        self._pending: list = []
        self._pending_frames = 0

    def add_frames(self, frames, metadata: dict[str, str] | None = None) -> None:
        """A batch of frames (a :class:`~cdmtool.formats.frames.CanFrames`, both directions, in
        any order within it)."""
        if self.config is None:
            self.config = logged_config(metadata or {}, self.fallback)
            n = len(self.config.bus.cable_bus)
            self._lost, self._late, self._duplicates, self._crowded = (
                np.zeros(n, dtype=int) for _ in range(4))
            self._last = [None] * n
        self._pending.append(frames)
        self._pending_frames += len(frames.time_s)
        if self._pending_frames >= self.BATCH_FRAMES:
            self._count()

    def counts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Lost, late and duplicated feedback frames per cable of the bus map, and how many
        frames came out of time order."""
        self._count()
        return self._lost, self._late, self._duplicates, self._out_of_order

    @property
    def crowded(self) -> np.ndarray:
        """Per cable, its motor's crowded frames (:mod:`cdmtool.analysis.velocity`)."""
        self._count()
        return self._crowded

    def _count(self) -> None:
        from cdmtool.analysis.velocity import motor_frames
        from cdmtool.formats.frames import concat_frames
        from cdmtool.io.can_decode import motor_feedback

        if not self._pending:
            return
        frames = concat_frames(self._pending) if len(self._pending) > 1 else self._pending[0]
        self._pending, self._pending_frames = [], 0
        bus = self.config.bus
        for c, fb in enumerate(motor_feedback(frames, bus.cable_bus, bus.cable_esc_id)):
            if not len(fb):
                continue
            fields = (fb.time_s, fb.rpm, fb.angle, fb.current)
            last = self._last[c]
            if last is not None:   # the gap from the last frame before, and a duplicate of it
                self._out_of_order += int(np.count_nonzero(fb.time_s < last[0]))
                fields = tuple(np.concatenate([[a], b]) for a, b in zip(last, fields))
            keep, twice, lost, late, crowded = motor_frames(
                fields[0], 1.0 / bus.feedback_rate_hz, *fields[1:],
                what=f"cable {c + 1:02d}'s motor")
            self._duplicates[c] += twice
            self._lost[c] += lost
            self._late[c] += late
            self._crowded[c] += crowded
            self._last[c] = tuple(f[keep[-1]] for f in fields)


def read_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """An end-point trajectory: time (s, (n,)) and points (mm, (n, 3)) of a run log's
    ``/cdmtool/end_point`` or of a CSV file with the columns time_s, x_mm, y_mm, z_mm.
    FileError if it cannot be read, InputError if it holds no usable trajectory."""
    path = Path(path)
    if path.suffix.lower() == ".mcap":
        from cdmtool.runlog.reader import read_run_log

        return run_log_trajectory(read_run_log(path, fields=()))   # no tick field: the end point
    if path.suffix.lower() == ".csv":
        return _trajectory_of(_trajectory_csv(path), path)
    raise InputError(f"cannot read {path}: a trajectory is a run log (.mcap) or a CSV file "
                     f"with the columns {', '.join(TRAJECTORY_COLUMNS)}")


def run_log_trajectory(log) -> tuple[np.ndarray, np.ndarray]:
    """:func:`read_trajectory` of a run log already read (its ``end_point``)."""
    if len(log.end_point) == 0:
        raise InputError(f"{log.path} has no end point (/cdmtool/end_point): no trajectory")
    return _trajectory_of(log.end_point, log.path)


def _trajectory_of(frame, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Time and points of a trajectory's table (columns :data:`TRAJECTORY_COLUMNS`), checked:
    finite, at least 2 samples, time increasing."""
    from cdmtool.params import check_finite

    time = check_finite(frame["time_s"].to_numpy(dtype=float),
                        lambda i: f"{path}: time_s at row {i[0] + 1}")
    points = check_finite(frame[["x_mm", "y_mm", "z_mm"]].to_numpy(dtype=float),
                          lambda i: f"{path}: {TRAJECTORY_COLUMNS[i[1] + 1]} at row {i[0] + 1}")
    if time.size < 2:
        raise InputError(f"{path}: a trajectory needs at least 2 samples (got {time.size})")
    step = np.flatnonzero(np.diff(time) <= 0.0)
    if step.size:
        raise InputError(f"{path}: time_s must increase (row {step[0] + 2} is at "
                         f"{time[step[0] + 1]:g} s, after {time[step[0]]:g} s)")
    return time, points


def _trajectory_csv(path: Path):
    import pandas as pd

    if path.is_dir():
        raise FileError(f"cannot read {path}: it is a folder")
    try:
        frame = pd.read_csv(path)
    except OSError as e:
        raise FileError(f"cannot read {path}: {e.strerror or e}") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError,
            ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InputError(f"cannot read {path}: not a CSV table ({first})") from None
    missing = [c for c in TRAJECTORY_COLUMNS if c not in frame.columns]
    if missing:
        raise InputError(f"{path}: missing column{'s' if len(missing) > 1 else ''} "
                         f"{', '.join(missing)} (a trajectory has {', '.join(TRAJECTORY_COLUMNS)})")
    for name in TRAJECTORY_COLUMNS:
        if not pd.api.types.is_numeric_dtype(frame[name]):
            raise InputError(f"{path}: column {name} holds text, not numbers")
    return frame


def force_of(mass_g: float | None, force_n: float | None, gravity: float | None) -> float:
    """The load's force F (N): ``force_n``, or m·g from ``mass_g`` (grams; ``gravity`` in
    m/s², default 9.81); one of the two, > 0 (Eq. 38 divides by ΔD, and a zero force gives no
    deflection to divide). A ``gravity`` with ``force_n`` does not apply: refused, not
    ignored."""
    from cdmtool.model.parameters import GRAVITY_M_S2
    from cdmtool.params import check_number

    if (mass_g is None) == (force_n is None):
        raise InputError("give the load as --mass-g GRAMS or --force-n NEWTONS (one of them)")
    if force_n is not None:
        if gravity is not None:
            raise InputError("--g applies to --mass-g only: --force-n is the force itself")
        return check_number("--force-n", force_n, "N", minimum=0.0, exclusive=True)
    m = check_number("--mass-g", mass_g, "g", minimum=0.0, exclusive=True)
    g = GRAVITY_M_S2 if gravity is None else gravity
    return m * 1e-3 * check_number("--g", g, "m/s²", minimum=0.0, exclusive=True)


#: a raw log moves where a measured velocity exceeds this fraction of v_max
LOG_MOVES = 0.01

#: the ROS 2 message of raw CAN frames in MCAP
CAN_FRAME_SCHEMA = "can_msgs/msg/Frame"


def mcap_is_raw_can(path: str | Path) -> bool:
    """Whether an MCAP file holds raw CAN frames (can_msgs/msg/Frame) and is not a cdmtool run
    log (no /cdmtool/ channel, no cdmtool metadata before its first message). A file that
    cannot be read counts as a run log, whose reader says what is wrong with it."""
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    from cdmtool.runlog.schema import METADATA_NAME

    raw = False
    try:
        with open(path, "rb") as stream:
            for record in StreamReader(stream, record_size_limit=1 << 30).records:
                if isinstance(record, Schema) and record.name == CAN_FRAME_SCHEMA:
                    raw = True
                elif (isinstance(record, Channel) and record.topic.startswith("/cdmtool/")) \
                        or (isinstance(record, Metadata) and record.name == METADATA_NAME):
                    return False
                elif isinstance(record, Message):
                    break
    except Exception:  # noqa: BLE001 (a cut or corrupt file: mcap's, struct's, zstandard's errors share no base)
        return False
    return raw


def _command_ticks(decoded, cable_bus, first: float, period: float):
    """The command ticks of a decoded raw log (s from its first frame) and which of them send
    zero current to every motor (:func:`cdmtool.analysis.alignment.command_ticks`); the
    cables of a bus share its frames: one time per frame, any of its currents."""
    from cdmtool.analysis.alignment import command_ticks

    by_bus: dict[int, list[int]] = {}
    for c, b in enumerate(cable_bus):
        by_bus.setdefault(b, []).append(c)
    times, nonzero = [], []
    for members in by_bus.values():
        parts = [decoded.commands[c] for c in members]
        if all(len(p) == len(parts[0]) for p in parts):
            times.append(parts[0].time_s - first)
            nonzero.append(np.any([p.current != 0 for p in parts], axis=0))
        else:
            times += [p.time_s - first for p in parts]
            nonzero += [p.current != 0 for p in parts]
    return command_ticks(times, nonzero, period)


def raw_log_velocity(path: Path, config, profile_path: Path | None, offset: float | None,
                     bus_channels: tuple[str, ...] | None, progress=None,
                     figure: bool = True) -> VelocityInput:
    """The velocities of a raw CAN log (every format :func:`cdmtool.io.canlogs.read_can_log`
    reads, decoded part by part with the config's bus map) against its desired
    ``profile_path``, whose time 0 is ``offset`` s after the log's first frame (negative:
    before it), by default the clock of a cdmtool stream's commands
    (:func:`cdmtool.analysis.alignment.timeline_offset`) where it agrees with the offset that
    best fits the measured velocities to the profile (:func:`~cdmtool.analysis.alignment.
    best_offset`), else that best fit; InputError if the fit is poor (docs/analysis.md). Each cable at its feedback frames: v from the
    rpm (Eq. 36), checked against the unwrapped angle's differences; the desired velocity and
    phase of the profile's sample in force then (the phases from the profile's own samples).
    Only each cable's statistics are kept, and with ``figure`` the grid Fig. 9 is drawn on."""
    from cdmtool.analysis.alignment import (
        POOR_FIT,
        TIMELINE_AGREES_S,
        best_offset,
        fit_quality,
        timeline_offset,
    )
    from cdmtool.analysis.tracking import motion_phases
    from cdmtool.analysis.velocity import (
        cable_bands,
        crowded_frames_note,
        desired_at,
        motor_frames,
        unwrap_counts,
        velocity_from_positions,
    )
    from cdmtool.io.can_decode import decode_can_log
    from cdmtool.io.profiles import read_profile
    from cdmtool.model.drive import slider_mm_s_per_rpm
    from cdmtool.params import check_number

    if profile_path is None:
        raise InputError(f"{path} is a raw CAN log: give its desired profile with --profile "
                         "PROFILE.csv")
    if offset is not None:
        check_number("--offset", offset, "s")
    bus = config.bus
    channels = tuple(bus_channels) if bus_channels is not None else tuple(bus.channels)
    if max(bus.cable_bus) >= len(channels):
        raise InputError(f"--bus-channel: the bus map puts motors on {max(bus.cable_bus) + 1} "
                         f"buses, but {len(channels)} channel{'s are' if len(channels) > 1 else ' is'}"
                         f" named ({', '.join(channels)})")
    n = len(bus.cable_bus)
    profile, _ = read_profile(profile_path, config.arm, config.planner.rate_hz)
    if profile.n_cables != n:
        raise InputError(f"{profile_path} has {profile.n_cables} cables, but the bus map "
                         f"(bus.cable_bus) has {n} motors: give the profile the log ran")
    limits = config.planner.limits
    period = 1.0 / profile.rate_hz
    kinds = ("feedback",) if offset is not None else ("feedback", "commands")
    decoded = decode_can_log(path, bus.cable_bus, bus.cable_esc_id, channels, progress, kinds)
    feedback = decoded.feedback
    first, complete = decoded.start_s, decoded.complete
    missing = decoded.missing_motors
    if len(missing) == n:
        raise InputError(f"{path} has no C610 feedback frame of any motor of the bus map "
                         "(bus.cable_bus, bus.cable_esc_id, --bus-channel)")
    last = max(float(f.time_s.max()) for f in feedback if len(f))
    ticks, zero = _command_ticks(decoded, bus.cable_bus, first, period) \
        if "commands" in kinds else (np.zeros(0), np.zeros(0, dtype=bool))
    del decoded
    motor = config.arm.motor
    direction = np.asarray(motor.direction, dtype=float)
    # each cable's frames in time order, its velocity from the rpm (Eq. 36; in float32 for
    # the alignment, which uses no more precision, and again in float64 for the bands)
    mm_s_per_rpm = slider_mm_s_per_rpm(motor)
    frames, duplicates = [], np.zeros(n, dtype=int)
    lost, late, crowded = (np.zeros(n, dtype=int) for _ in range(3))
    feedback_period = 1.0 / bus.feedback_rate_hz
    for c in range(n):
        interrupts.check()   # each cable's work is seconds on a long log
        fb, feedback[c] = feedback[c], None
        if not len(fb):
            frames.append(None)
            continue
        keep, duplicates[c], lost[c], late[c], crowded[c] = motor_frames(
            fb.time_s, feedback_period, fb.rpm, fb.angle, fb.current,
            what=f"cable {c + 1:02d}'s motor")
        t, rpm, angle = fb.time_s[keep], fb.rpm[keep], fb.angle[keep]
        frames.append((t - first, rpm, angle,
                       (rpm * np.float32(mm_s_per_rpm[c])).astype(np.float32)))
        del fb, keep, t, rpm, angle
    times = [np.zeros(0) if f is None else f[0] for f in frames]
    speeds = [np.zeros(0) if f is None else f[3] for f in frames]
    duration = profile.n_samples * period
    if offset is not None:
        if offset > last - first:
            raise InputError(f"--offset {offset:g} s is beyond the log, which lasts "
                             f"{last - first:.6g} s")
        if offset + duration < 0.0:
            raise InputError(f"--offset {offset:g} s puts the whole profile "
                             f"({duration:.6g} s) before the log's first frame")
        alignment = fit_quality(times, speeds, profile.velocity, period, offset)
    else:
        alignment = best_offset(times, speeds, profile.velocity, period, interrupts.check)
        # a capture of a cdmtool stream carries its clock: its commands (tare, hold, move);
        # the velocities' best fit has the drives' lag in it
        settings = config.stream
        clock = timeline_offset(ticks, zero, period, max(1, round(settings.tare_s / period)),
                                round(settings.settle_s / period))
        if clock is not None and abs(clock - alignment.offset_s) <= TIMELINE_AGREES_S:
            alignment = fit_quality(times, speeds, profile.velocity, period, clock,
                                    "stream timeline")
        if not alignment.moving_frames:
            moves = any(s.size and float(np.abs(s).max()) > LOG_MOVES * limits.v_max
                        for s in speeds)
            raise InputError(
                f"{path}: {profile_path} fits the log poorly: " + (
                    "wherever it is placed, it fits the log's motion worse than no move at "
                    "all (not the log of this profile?)" if moves else
                    "no part of its move is in the log (its frames are at rest)")
                + "; --offset SECONDS (from the log's first frame) analyses it anyway")
        if alignment.poor:
            raise InputError(
                f"{path}: {profile_path} fits the log poorly at its best (offset "
                f"{alignment.offset_s:.4f} s: RMS {alignment.rms_mm_s:.3g} mm/s against the "
                f"profile's {alignment.moving_rms_mm_s:.3g} mm/s, fit {alignment.fit:.2f}, poor "
                f"from {POOR_FIT:g}): not the log of this profile? --offset SECONDS "
                "analyses it anyway")
    del times, speeds
    start = alignment.offset_s
    phases_profile = motion_phases(profile.velocity, profile.acceleration, limits)
    grid = np.arange(0.0, last - first + 0.5 * period, period) if figure else np.zeros(0)
    v_grid = np.full((grid.size, n), np.nan, dtype=np.float32)
    vd_grid = np.full((grid.size, n), np.nan, dtype=np.float32)
    phase_grid = np.zeros((grid.size, n), dtype=np.int8)
    bands: list[dict | None] = []
    extra = []
    for c in range(n):
        interrupts.check()
        if frames[c] is None:
            bands.append(None)
            extra.append({"angle_check_rms_mm_s": None, "duplicate_frames": 0})
            continue
        (t, rpm, angle, _), frames[c] = frames[c], None
        rpm = rpm.astype(float)
        v = mm_s_per_rpm[c] * rpm  # Eq. 36
        v_angle = velocity_from_positions(
            t, direction[c] * unwrap_counts(t, angle, rpm, motor.encoder_counts)
            / motor.counts_per_mm)
        extra.append({"angle_check_rms_mm_s": float(np.sqrt(np.mean((v - v_angle) ** 2))),
                      "duplicate_frames": int(duplicates[c])})
        del v_angle, rpm, angle
        v_desired = desired_at(t, start, period, profile.velocity[:, c])
        phases = desired_at(t, start, period, phases_profile[:, c])
        bands.append(cable_bands(t, v_desired, v, phases))
        if grid.size:  # in each period of the grid the cable's last frame
            k = np.clip(np.searchsorted(t, grid + period, side="left") - 1, 0, None)
            v_grid[:, c], vd_grid[:, c], phase_grid[:, c] = v[k], v_desired[k], phases[k]
    notes = []
    if alignment.poor:
        notes.append(f"the profile fits the log poorly at --offset {offset:g} s (RMS "
                     f"{alignment.rms_mm_s:.3g} mm/s against the profile's "
                     f"{alignment.moving_rms_mm_s:.3g} mm/s): these numbers may not be of "
                     "this move")
    notes += ["a raw CAN log holds currents, not the commanded velocity v_c: its errors are the "
             "deviation from the plan v − v_d (the tracking error v − v_c plus the compensation "
             "ė impedance added); the run log (MCAP) of the same run gives the tracking error "
             "too"]
    if missing:
        notes.append(f"no feedback from cable{'s' if len(missing) > 1 else ''} "
                     f"{', '.join(f'{c:02d}' for c in missing)}: not analysed")
    if duplicates.any():
        twice = np.flatnonzero(duplicates)
        notes.append(f"{int(duplicates.sum())} feedback frame{'s' if duplicates.sum() > 1 else ''}"
                     f" logged twice (cable{'s' if twice.size > 1 else ''} "
                     f"{', '.join(f'{c + 1:02d}' for c in twice)}): each counted once")
    if note := crowded_frames_note(crowded):
        notes.append(note)
    if not complete:
        notes.append("the log is cut (its writer did not close it): analysed up to its cut")
    kind = {".log": "candump log", ".mcap": "MCAP of can_msgs/msg/Frame"}.get(
        path.suffix.lower(), f"{path.suffix.lstrip('.')} log")
    # (the desired acceleration is not used: the phases come with the grid)
    return VelocityInput(path, grid, vd_grid, np.broadcast_to(np.float32(0.0), vd_grid.shape),
                         v_grid, lost, late,
                         kind, limits, tuple(notes),
                         {"profile": str(profile_path), "profile_start_s": repr(start)},
                         series=tuple(bands), phases=phase_grid, cable_extra=tuple(extra),
                         duration_s=last - first, alignment=alignment.summary())


def load_velocity(path: Path, config, profile: Path | None = None, offset: float | None = None,
                  bus_channels: tuple[str, ...] | None = None, progress=None,
                  figure: bool = True):
    """The :class:`VelocityInput` of a run log (MCAP written by
    cdmtool) or a raw CAN log (with its ``profile``; ``progress(bytes)`` as it is read)."""
    from cdmtool.errors import UnknownChannel

    if not is_raw_log(_readable(path)):
        for name, value in (("--profile", profile), ("--offset", offset),
                            ("--bus-channel", bus_channels)):
            if value is not None:
                raise InputError(f"{name} does not apply to run log {path}: its ticks hold the "
                                 "desired and the measured velocity")
        return run_log_velocity(read_velocity_run_log(path, config), config)
    try:
        return raw_log_velocity(path, config, profile, offset, bus_channels, progress, figure)
    except UnknownChannel as e:
        raise e.with_option("--bus-channel") from None


def _readable(path: Path) -> Path:
    """``path``, or FileError if it is a folder or missing."""
    if path.is_dir():
        raise FileError(f"cannot read {path}: it is a folder")
    if not path.exists():
        raise FileError(f"cannot read {path}: no such file")
    return path


def read_velocity_run_log(path: Path, config):
    """A run log with the tick fields of :data:`RUN_LOG_VELOCITY_FIELDS` and its end point
    (which :func:`run_log_trajectory` takes); its positions' check and its feedback frames'
    counts reduced as they are read, neither kept (a one-hour log's positions are 350 MB, a
    stream's frames 47 M). ``config``: the fallback of the log's own (:func:`logged_config`)."""
    from cdmtool.analysis.velocity import PositionVelocityCheck
    from cdmtool.runlog.reader import read_run_log

    return read_run_log(_readable(path), RUN_LOG_VELOCITY_FIELDS,
                        (PositionVelocityCheck(), FeedbackFrameCounts(config)), frames=False)


def is_raw_log(path: Path) -> bool:
    """Whether ``path`` is read as a raw CAN log (not a cdmtool run log)."""
    return path.suffix.lower() != ".mcap" or not is_run_log(path)


def is_raw_log_file(path: Path) -> bool:
    """Whether ``path`` is a raw CAN log (a folder or a missing file is not: its own error
    says what it is)."""
    return path.is_file() and is_raw_log(path)


def is_run_log(path: Path) -> bool:
    """Whether an MCAP file is a cdmtool run log (its first records name /cdmtool/ topics or
    the cdmtool metadata), not a raw CAN recording; unreadable files count as run logs, so
    that the run-log reader reports what is wrong with them."""
    return not mcap_is_raw_can(path)
