"""Raw CAN logs: read every format python-can reads, decode the C610 and tension frames with
the bus map, and write candump logs and MCAP files of ``can_msgs/msg/Frame``.

- :func:`read_can_log` reads a log into :class:`~cdmtool.io.frames.CanFrames` (the frame table).
  candump ``.log`` files (``candump -l``/``-L``, and python-can's ``.log`` with its ``R``/``T``
  direction markers) go through the vectorized parser of :mod:`cdmtool.io.candump`;
  ``.asc``, ``.blf``, ``.csv`` and ``.trc`` through ``can.LogReader``; ``.mcap`` through the
  ``/can/tx`` and ``/can/rx`` channels (:mod:`cdmtool.io.can_msgs`).
- Channel names map to bus indexes through ``channels`` (the bus map's names, in bus order). A
  frame on a channel the map does not name is an error that names it and the known ones: a
  wrong map would otherwise decode the right IDs on the wrong motors, or drop them. ASC, BLF
  and TRC number their channels from 1 in the file: file channel k is bus k − 1. A format with
  no channel (python-can's CSV) is bus 0 if the map has one bus, else bus −1 (unknown; such
  frames decode to no cable, and :func:`motor_feedback`'s caller sees the motors missing);
  it has no direction either (−1). Times are as the file holds them: ASC's are relative to
  its start, the others' seconds since the epoch.
- CAN FD frames and error frames are skipped and counted (:attr:`CanFrames.skipped`): the C610
  speaks classic CAN only.
- :func:`motor_feedback`, :func:`motor_commands` and :func:`tensions` decode every frame of a
  kind at once (big-endian numpy views of the data bytes, the layouts of
  :mod:`cdmtool.drives.c610` and :mod:`cdmtool.drives.tension`), per cable;
  :func:`missing_cables` says which cables have no frame at all. :func:`decode_can_log`
  does it part by part (:func:`iter_can_log`), keeping only the values: a one-hour log
  decodes in a fraction of the memory its frames take.
- :func:`write_candump` and :func:`write_frames_mcap` write frames back, atomically; a
  candump log read and written again is the same bytes, through MCAP too.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from cdmtool.drives.c610 import (
    COMMAND_ID_HIGH,
    COMMAND_ID_LOW,
    ESC_IDS,
    FEEDBACK_BASE,
    decode_feedback_array,
)
from cdmtool.drives.tension import (
    CABLES_PER_FRAME,
    N_PER_COUNT,
    TENSION_BASE,
    n_tension_frames,
    tension_frame_bus,
)
from cdmtool.errors import FileError, InputError
from cdmtool.io.candump import candump_parts as _candump_parts
from cdmtool.io.candump import open_log as _open
from cdmtool.io.frames import (
    FRAME_FIELDS,
    RX,
    TX,
    UNKNOWN,
    CanFrames,
    add_skipped,
    concat_frames,
    empty_frames,
)
from cdmtool.io.mcap_records import MAGIC, CanChannelReader, read_records

#: the bus map's default channel names (bus 0, 1, 2)
DEFAULT_CHANNELS = ("can0", "can1", "can2")
#: suffixes read_can_log reads
CAN_LOG_SUFFIXES = (".log", ".asc", ".blf", ".csv", ".trc", ".mcap")
#: suffixes read through python-can's LogReader, and the number of their first channel
_PYTHON_CAN_FIRST_CHANNEL = {".asc": 0, ".blf": 0, ".csv": 0, ".trc": 1}


# --- reading -------------------------------------------------------------------------------

def _source(path: str | Path, channels: Sequence[str]) -> tuple[Path, tuple[str, ...], str]:
    path = Path(path)
    channels = tuple(str(c) for c in channels)
    if not channels or len(set(channels)) != len(channels):
        raise InputError(f"the bus channels must be distinct names (got {', '.join(channels)})")
    suffix = path.suffix.lower()
    if suffix not in CAN_LOG_SUFFIXES:
        raise InputError(f"cannot read {path}: a CAN log must end in one of "
                         f"{', '.join(CAN_LOG_SUFFIXES)} (got {suffix or 'no suffix'})")
    if path.is_dir():
        raise FileError(f"cannot read {path}: it is a folder")
    return path, channels, suffix


def _empty(path: Path, skipped: dict[str, int]) -> InputError:
    said = ", ".join(f"{n:,} {SKIPPED_NAMES[k]}" for k, n in skipped.items() if n)
    more = f" (skipped: {said})" if said else ""
    return InputError(f"{path} holds no classic CAN frames: the log is empty{more}")


def _parts(path: Path, channels: tuple[str, ...], suffix: str,
           progress: Callable[[int], None] | None) -> Iterator[tuple[CanFrames, float]]:
    """(part, the file's frames per frame of the part as an estimate, or 0)."""
    if suffix == ".log":
        yield from _candump_parts(path, channels, progress)
    elif suffix == ".mcap":
        yield _read_mcap(path, channels, progress), 0.0
    else:
        for part in _python_can_parts(path, channels, _PYTHON_CAN_FIRST_CHANNEL[suffix],
                                      progress):
            yield part, 0.0


def read_can_log(path: str | Path, channels: Sequence[str] = DEFAULT_CHANNELS,
                 progress: Callable[[int], None] | None = None) -> CanFrames:
    """Every classic CAN frame of a log, chosen by suffix (:data:`CAN_LOG_SUFFIXES`).

    ``channels``: the bus map's channel names, bus 0 first. ``progress``: called with the
    number of bytes read since its last call (the total is the file's size). InputError for
    an unknown suffix, a malformed line (``path:line`` and the line), a channel the map does
    not name, an empty log; FileError for a file that cannot be read. A candump log is read
    into arrays allocated once (26 bytes a frame: a one-hour log of 65 M frames is 1.7 GB);
    :func:`decode_can_log` keeps only the decoded values.
    """
    path, channels, suffix = _source(path, channels)
    if suffix == ".mcap":  # one part
        frames = _read_mcap(path, channels, progress)
    else:
        out = _Filling()
        for part, scale in _parts(path, channels, suffix, progress):
            out.append(part, int(len(part) * scale) + 1024)
        frames = out.result()
    if not len(frames):
        raise _empty(path, frames.skipped)
    return frames


def iter_can_log(path: str | Path, channels: Sequence[str] = DEFAULT_CHANNELS,
                 progress: Callable[[int], None] | None = None) -> Iterator[CanFrames]:
    """The frames of a log in parts, in log order (a candump log: one part per 8 MB read;
    python-can's formats: 2¹⁸ frames; MCAP: one part, its frames put in time order), so that
    a long log is decoded with the memory of one part. The errors of :func:`read_can_log`,
    raised when the reading gets there (an empty log: after its last part)."""
    path, channels, suffix = _source(path, channels)
    n = 0
    skipped: dict[str, int] = {}
    for part, _ in _parts(path, channels, suffix, progress):
        n += len(part)
        add_skipped(skipped, part.skipped)
        yield part
    if not n:
        raise _empty(path, skipped)


#: the kinds of CanFrames.skipped, as said to a user
SKIPPED_NAMES = {"fd": "CAN FD frames", "error": "error frames"}


class _Appender:
    """Named arrays appended part by part into arrays allocated once, from an estimate of
    the final length (grown by doubling if it was short): no join at the end, so the peak
    memory is the result's, and no heap of freed parts left behind."""

    def __init__(self) -> None:
        self.arrays: dict[str, np.ndarray] | None = None
        self.n = 0

    def append(self, columns: dict[str, np.ndarray], estimate: int) -> None:
        k = len(next(iter(columns.values())))
        if self.arrays is None:
            self.arrays = {f: np.zeros((max(estimate, k), *v.shape[1:]), dtype=v.dtype)
                           for f, v in columns.items()}
        capacity = len(next(iter(self.arrays.values())))
        if self.n + k > capacity:
            size = max(2 * capacity, self.n + k)
            for f, v in self.arrays.items():
                grown = np.zeros((size, *v.shape[1:]), dtype=v.dtype)
                grown[:self.n] = v[:self.n]
                self.arrays[f] = grown
        for f, v in columns.items():
            self.arrays[f][self.n:self.n + k] = v
        self.n += k

    def result(self, empty: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The arrays (views of their first n rows); ``empty`` if nothing was appended."""
        if self.arrays is None:
            return empty
        return {f: v[:self.n] for f, v in self.arrays.items()}


class _Filling:
    """CanFrames appended chunk by chunk (:class:`_Appender`); the estimate is the first
    chunk's frames per byte times the file's size, 2 % over."""

    def __init__(self) -> None:
        self.columns = _Appender()
        self.skipped: dict[str, int] = {}

    def append(self, part: CanFrames, estimate: int) -> None:
        add_skipped(self.skipped, part.skipped)
        self.columns.append({f: getattr(part, f) for f in FRAME_FIELDS}, estimate)

    def result(self) -> CanFrames:
        empty = empty_frames()
        arrays = self.columns.result({f: getattr(empty, f) for f in FRAME_FIELDS})
        return CanFrames(**arrays, skipped=self.skipped)


def _channel_bus(channel, channels: tuple[str, ...], first: int, path: Path) -> int:
    """The bus of a python-can Message's channel: a name of the map, a file channel number
    (``first`` is the format's first number), or None (one bus: 0; else −1)."""
    if channel is None:
        return 0 if len(channels) == 1 else -1
    if isinstance(channel, str) and channel in channels:
        return channels.index(channel)
    if isinstance(channel, int) or (isinstance(channel, str) and channel.isdigit()):
        bus = int(channel) - first
        if 0 <= bus < len(channels):
            return bus
        shown = int(channel) + (1 - first)  # as the file numbers it, from 1
        raise InputError(f"{path}: frames on channel {shown}, but the bus map has "
                         f"{len(channels)} bus{'es' if len(channels) > 1 else ''} "
                         f"(channels 1–{len(channels)}: {', '.join(channels)})")
    raise InputError(f"{path}: frames on channel {channel!r}, which the bus map does not name "
                     f"(its channels: {', '.join(channels)}); give the log's channel names in "
                     "bus order (--channels)")


#: frames per part of a log read through python-can
_PYTHON_CAN_PART = 1 << 18


def _python_can_parts(path: Path, channels: tuple[str, ...], first: int,
                      progress: Callable[[int], None] | None) -> Iterator[CanFrames]:
    import can

    with _open(path) as f:  # a missing or unreadable file: our message, not python-can's
        head = f.read(1)
    rows: list[tuple] = []
    skipped = {"fd": 0, "error": 0}
    bus_of: dict = {}
    no_direction = UNKNOWN if path.suffix.lower() == ".csv" else None  # CSV has no column
    try:
        reader = can.LogReader(path)
        with reader:
            for msg in reader:
                if msg.is_error_frame:
                    skipped["error"] += 1
                    continue
                if msg.is_fd:
                    skipped["fd"] += 1
                    continue
                ch = msg.channel
                bus = bus_of.get(ch)
                if bus is None:
                    bus = bus_of[ch] = _channel_bus(ch, channels, first, path)
                rows.append((msg.timestamp, bus, msg.arbitration_id, msg.is_extended_id,
                             msg.is_remote_frame, msg.dlc,
                             bytes(msg.data[:8]).ljust(8, b"\0"),
                             no_direction if no_direction is not None
                             else RX if msg.is_rx else TX))
                if len(rows) >= _PYTHON_CAN_PART:
                    yield _rows_to_frames(rows, skipped)
                    rows, skipped = [], {"fd": 0, "error": 0}
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 (python-can's parsers raise ValueError, struct.error, IndexError…)
        what = "is empty" if not head else f"is not a readable {path.suffix} log"
        raise InputError(f"{path} {what} ({type(e).__name__}: {e})"
                         if head else f"{path} {what}") from None
    if progress is not None:
        progress(_fsize(path))
    yield _rows_to_frames(rows, skipped)


def _rows_to_frames(rows: list[tuple], skipped: dict[str, int]) -> CanFrames:
    n = len(rows)
    frames = empty_frames(n)
    if n:
        cols = list(zip(*rows))
        for f, column in zip(("time_s", "bus", "arbitration_id", "is_extended", "is_remote",
                              "dlc"), cols):
            getattr(frames, f)[:] = column
        frames.data[:] = np.frombuffer(b"".join(cols[6]), np.uint8).reshape(n, 8)
        frames.direction[:] = cols[7]
    return dataclasses.replace(frames, skipped=dict(skipped))


def _frame_bus(frame_ids: np.ndarray, channels: tuple[str, ...], path: Path) -> np.ndarray:
    """Bus indexes of ``header.frame_id`` values: our decimal bus indexes, or channel names
    of the map (what another tool may write); InputError naming any other."""
    from cdmtool.io.can_msgs import bus_of

    bus = bus_of(frame_ids)
    names = np.asarray(frame_ids, dtype=str)
    for index, name in enumerate(channels):
        bus[(bus < 0) & (names == name)] = index
    bad = (bus < 0) | (bus >= len(channels))
    if bad.any():
        name = str(names[bad][0])
        raise InputError(f"{path}: frames with frame_id {name!r}, which is neither a bus of "
                         f"the bus map (0–{len(channels) - 1}) nor one of its channels "
                         f"({', '.join(channels)})")
    return bus.astype(np.int16)


#: MCAP metadata record of a file written by write_frames_mcap
CAN_LOG_METADATA = "cdmtool.can_log"


class _McapFrames(CanChannelReader):
    """The ``/can/*`` frames of an MCAP file (:class:`~cdmtool.io.mcap_records.CanChannelReader`)
    as CanFrames a chunk at a time (error frames skipped and counted, the bus of each frame_id
    in the bus map), and whether :func:`write_frames_mcap` wrote the file, with directions it
    inferred."""

    def __init__(self, path: Path, channels: tuple[str, ...]):
        super().__init__(f"{path}: a CAN frame message cannot be decoded")
        self.path = path
        self.bus_channels = channels
        self.parts: list[CanFrames] = []
        self.ours = self.inferred = False

    def metadata_record(self, record) -> None:
        if record.name == CAN_LOG_METADATA:
            self.ours = True
            self.inferred = record.metadata.get("direction") == "inferred"

    def keep(self, decoded, directions: np.ndarray) -> None:
        keep = ~decoded.is_error
        part = empty_frames(int(keep.sum()))
        sec, ns = np.divmod(decoded.stamp_ns[keep], 1_000_000_000)
        part.time_s[:] = sec + ns / 1e9
        part.bus[:] = _frame_bus(decoded.frame_id[keep], self.bus_channels, self.path)
        part.arbitration_id[:] = decoded.id[keep]
        part.is_extended[:] = decoded.is_extended[keep]
        part.is_remote[:] = decoded.is_rtr[keep]
        part.dlc[:] = decoded.dlc[keep]
        part.data[:] = decoded.data[keep]
        part.direction[:] = directions[keep]
        part.skipped["error"] = int((~keep).sum())
        self.parts.append(part)


def _read_mcap(path: Path, channels: tuple[str, ...],
               progress: Callable[[int], None] | None) -> CanFrames:
    """The ``/can/tx`` and ``/can/rx`` frames of an MCAP file in time order (a file of
    :func:`write_frames_mcap`: in the order of the log it was made from, so that a round trip
    keeps it); a file cut short (its writer killed) reads up to its last complete chunk
    (:attr:`CanFrames.complete` is False). Error frames are skipped and counted."""
    from cdmtool.io.can_msgs import RX_TOPIC, TX_TOPIC

    sink = _McapFrames(path, channels)
    with _open(path) as stream:
        magic = stream.read(len(MAGIC))
        if magic != MAGIC:
            raise InputError(f"{path} {'is empty' if not magic else 'is not an MCAP file'}")
        size = os.fstat(stream.fileno()).st_size
        done = read_records(stream, size, sink, progress)
    if not sink.header:
        raise InputError(f"{path} is cut inside its MCAP header")
    if progress is not None:
        progress(max(0, size - done))
    if not sink.frame_topics:
        raise InputError(f"{path} holds no CAN frames: it has no {TX_TOPIC} or {RX_TOPIC} "
                         "channel")
    frames = concat_frames(sink.parts)
    if not sink.ours:  # a run log writes its tx and rx frames in batches of their own
        frames = frames.sorted_by_time()
    if sink.inferred:  # the log the file was made from did not say: neither do we
        frames.direction[:] = UNKNOWN
    return dataclasses.replace(frames, complete=sink.complete)


# --- decoding ------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class MotorFeedback:
    """The feedback frames of one cable's motor, in log order (:mod:`cdmtool.drives.c610`)."""

    cable: int
    time_s: np.ndarray
    #: rotor angle within one rotor turn, 0…8191
    angle: np.ndarray
    #: rotor speed, rpm
    rpm: np.ndarray
    #: torque current, command counts (1000 per A)
    current: np.ndarray

    def __len__(self) -> int:
        return len(self.time_s)


@dataclasses.dataclass(frozen=True, eq=False)
class MotorCommands:
    """The current commanded to one cable's motor (0x200 / 0x1FF frames), in log order."""

    cable: int
    time_s: np.ndarray
    #: command counts, 1000 per A
    current: np.ndarray

    def __len__(self) -> int:
        return len(self.time_s)


@dataclasses.dataclass(frozen=True, eq=False)
class CableTension:
    """One cable's tension from the tension frames (:mod:`cdmtool.drives.tension`)."""

    cable: int
    time_s: np.ndarray
    tension_n: np.ndarray

    def __len__(self) -> int:
        return len(self.time_s)


def _check_map(cable_bus: Sequence[int], cable_esc_id: Sequence[int]) -> tuple[np.ndarray, ...]:
    bus = np.asarray(cable_bus, dtype=np.int64)
    esc = np.asarray(cable_esc_id, dtype=np.int64)
    if bus.shape != esc.shape or bus.ndim != 1 or not len(bus):
        raise InputError(f"the bus map needs one bus and one ESC ID per cable (got "
                         f"{len(bus)} buses and {len(esc)} ESC IDs)")
    if (bus < 0).any() or not np.isin(esc, list(ESC_IDS)).all():
        raise InputError("the bus map's buses are indexes from 0 and its ESC IDs 1–8")
    return bus, esc


def _frame_keys(frames: CanFrames) -> np.ndarray:
    """Per frame ``bus << 16 | ID`` (uint32) where it can carry a C610 or tension layout —
    a standard ID with 8 data bytes on a known bus — else 0xFFFFFFFF: one compare then finds
    a (bus, ID)'s frames, with 4 bytes a frame of scratch (a one-hour log is 43 M frames)."""
    usable = ~frames.is_extended & ~frames.is_remote & (frames.dlc == 8) & (frames.bus >= 0)
    keys = frames.bus.astype(np.uint32) << np.uint32(16)
    keys |= frames.arbitration_id
    keys[~usable] = 0xFFFFFFFF
    return keys


def _rows(keys: np.ndarray, bus: int, ident: int) -> np.ndarray:
    return np.flatnonzero(keys == np.uint32((int(bus) << 16) | int(ident)))


def motor_feedback(frames: CanFrames, cable_bus: Sequence[int],
                   cable_esc_id: Sequence[int]) -> list[MotorFeedback]:
    """Every C610 feedback frame (ID 0x200 + ESC ID) decoded, per cable 1…n of the bus map:
    angle [0:1] unsigned, rpm [2:3] and current [4:5] signed, big-endian."""
    bus, esc = _check_map(cable_bus, cable_esc_id)
    keys = _frame_keys(frames)
    out = []
    for c in range(len(bus)):
        rows = _rows(keys, bus[c], FEEDBACK_BASE + esc[c])
        out.append(MotorFeedback(c + 1, frames.time_s[rows],
                                 *decode_feedback_array(frames.data[rows])))
    return out


def motor_commands(frames: CanFrames, cable_bus: Sequence[int],
                   cable_esc_id: Sequence[int]) -> list[MotorCommands]:
    """Every C610 command frame (0x200: ESC IDs 1–4, 0x1FF: 5–8) decoded, per cable: the
    signed big-endian current of its ESC's byte pair."""
    bus, esc = _check_map(cable_bus, cable_esc_id)
    keys = _frame_keys(frames)
    words = frames.data.view(">i2")
    groups: dict[tuple[int, int], np.ndarray] = {}  # four cables share a (bus, frame)
    out = []
    for c in range(len(bus)):
        frame = COMMAND_ID_LOW if esc[c] <= 4 else COMMAND_ID_HIGH
        rows = groups.get((bus[c], frame))
        if rows is None:
            rows = groups[bus[c], frame] = _rows(keys, bus[c], frame)
        out.append(MotorCommands(c + 1, frames.time_s[rows],
                                 words[rows, (esc[c] - 1) % 4].astype(np.int16)))
    return out


def tensions(frames: CanFrames, cable_bus: Sequence[int]) -> list[CableTension]:
    """Every tension frame decoded, per cable: frame 0x301 + k on the bus of cable 4k + 1
    carries cables 4k + 1 … 4k + 4, unsigned big-endian, 0.01 N per count."""
    bus = np.asarray(cable_bus, dtype=np.int64)
    if bus.ndim != 1 or not len(bus) or (bus < 0).any():
        raise InputError("the bus map needs one bus index (from 0) per cable")
    keys = _frame_keys(frames)
    words = frames.data.view(">u2")
    out = []
    for k in range(n_tension_frames(len(bus))):
        rows = _rows(keys, tension_frame_bus(k, bus), TENSION_BASE + k)
        for j in range(CABLES_PER_FRAME):
            cable = CABLES_PER_FRAME * k + j + 1
            if cable <= len(bus):
                out.append(CableTension(cable, frames.time_s[rows],
                                        words[rows, j] * N_PER_COUNT))
    return out


def missing_cables(series: Sequence[MotorFeedback | MotorCommands | CableTension]
                   ) -> list[int]:
    """The cables with no frame at all in ``series`` (a decoding's result)."""
    return [s.cable for s in series if not len(s)]


#: what decode_can_log decodes
DECODED_KINDS = ("feedback", "commands", "tensions")


@dataclasses.dataclass(frozen=True, eq=False)
class DecodedLog:
    """A raw CAN log decoded with the bus map: per cable (index c − 1) its feedback, commands
    and tensions (empty lists for kinds not asked for), and what was read."""

    feedback: list[MotorFeedback]
    commands: list[MotorCommands]
    tensions: list[CableTension]
    #: frames read (every classic frame, decoded or not)
    frames: int
    #: time of the log's first frame, s
    start_s: float
    skipped: dict[str, int]
    complete: bool

    @property
    def missing_motors(self) -> list[int]:
        """The cables whose motor sent no feedback frame at all."""
        return missing_cables(self.feedback)


_SERIES = {"feedback": (MotorFeedback, ("time_s", "angle", "rpm", "current")),
           "commands": (MotorCommands, ("time_s", "current")),
           "tensions": (CableTension, ("time_s", "tension_n"))}


def decode_can_log(path: str | Path, cable_bus: Sequence[int], cable_esc_id: Sequence[int],
                   channels: Sequence[str] = DEFAULT_CHANNELS,
                   progress: Callable[[int], None] | None = None,
                   kinds: Sequence[str] = DECODED_KINDS) -> DecodedLog:
    """Read a raw CAN log part by part (:func:`iter_can_log`) and keep only its decoded
    ``kinds`` per cable: the memory is that of the values, not of the frames (a one-hour log
    of 12 motors at 1 kHz: 43 M feedback frames, 0.6 GB of feedback). The errors of
    :func:`read_can_log`."""
    unknown = set(kinds) - set(DECODED_KINDS)
    if unknown:
        raise InputError(f"cannot decode {', '.join(sorted(unknown))}: the kinds are "
                         f"{', '.join(DECODED_KINDS)}")
    _check_map(cable_bus, cable_esc_id)
    n_cables = len(cable_bus)
    decoders = {"feedback": lambda f: motor_feedback(f, cable_bus, cable_esc_id),
                "commands": lambda f: motor_commands(f, cable_bus, cable_esc_id),
                "tensions": lambda f: tensions(f, cable_bus)}
    store = {k: [_Appender() for _ in range(n_cables)] for k in kinds}
    path, channels, suffix = _source(path, channels)
    n, start, complete = 0, math.inf, True
    skipped: dict[str, int] = {}
    for part, scale in _parts(path, channels, suffix, progress):
        n += len(part)
        if len(part):
            start = min(start, float(part.time_s.min()))
        complete &= part.complete
        add_skipped(skipped, part.skipped)
        for kind in kinds:
            _, names = _SERIES[kind]
            for c, series in enumerate(decoders[kind](part)):
                if len(series):
                    store[kind][c].append({f: getattr(series, f) for f in names},
                                          int(len(series) * scale) + 1024)
    if not n:
        raise _empty(path, skipped)
    out: dict[str, list] = {k: [] for k in DECODED_KINDS}
    for kind in kinds:
        cls, names = _SERIES[kind]
        empty = decoders[kind](empty_frames())
        for c in range(n_cables):
            none = {f: getattr(empty[c], f) for f in names}
            out[kind].append(cls(c + 1, **store[kind][c].result(none)))
    return DecodedLog(**out, frames=n, start_s=start, skipped=skipped, complete=complete)


# --- writing -------------------------------------------------------------------------------

#: frames formatted at once by write_candump
_WRITE_CHUNK = 1 << 18
_HEX_CHARS = np.frombuffer(b"0123456789ABCDEF", np.uint8)
_DIRECTION_MARK = {RX: b" R", TX: b" T", UNKNOWN: b""}


def check_writable(frames: CanFrames, channels: Sequence[str], what: str) -> None:
    """InputError unless every frame can be written with ``channels``: a known bus among
    them, a time of 0 s or more; ``what`` names the output."""
    if not len(frames):
        raise InputError(f"no CAN frames to write to the {what}")
    bus = frames.bus
    if bus.min() < 0:
        raise InputError(f"{int((bus < 0).sum()):,} frames are on no known bus (the log "
                         f"does not name their channel): the {what} needs the bus of every "
                         "frame; a log of one bus reads as that bus given one channel "
                         "(--channels NAME)")
    if bus.max() >= len(channels):
        raise InputError(f"frames on bus {int(bus.max())}, but the bus map names only "
                         f"{len(channels)} channels ({', '.join(channels)})")
    if frames.time_s.min() < 0 or not np.isfinite(frames.time_s).all():
        raise InputError(f"the {what} needs times of 0 s or more")


def format_candump(frames: CanFrames, channels: Sequence[str] = DEFAULT_CHANNELS) -> bytes:
    """The lines of a candump log (``candump -l`` format, upper-case hex, microseconds),
    with python-can's `` R``/`` T`` marker where the direction is known. All at once with
    numpy: the lines are grouped by their layout (digits of the seconds, channel, ID length,
    data length, marker), each group filled column by column."""
    names = [str(c).encode() for c in channels]
    micros = np.round(frames.time_s * 1e6).astype(np.int64)
    sec, usec = np.divmod(micros, 1_000_000)
    sec_digits = np.maximum(1, np.searchsorted(10 ** np.arange(19, dtype=np.int64), sec,
                                               side="right"))
    key = ((((sec_digits * 1024 + frames.bus) * 2 + frames.is_extended) * 2
            + frames.is_remote) * 16 + frames.dlc) * 3 + (frames.direction + 1)
    groups, inverse = np.unique(key, return_inverse=True)
    inverse = inverse.reshape(-1)
    layouts = []
    lengths = np.zeros(len(groups), dtype=np.int64)
    for g, k in enumerate(groups.tolist()):
        k, direction = divmod(k, 3)
        k, code = divmod(k, 16)
        k, remote = divmod(k, 2)
        k, ext = divmod(k, 2)
        digits, bus = divmod(k, 1024)
        code = min(code, 8)  # a DLC of 9–15 still means 8 bytes (candump writes no more)
        payload = 1 + (code > 0) if remote else 2 * code
        mark = _DIRECTION_MARK[direction - 1]
        head = 1 + digits + 1 + 6 + 2 + len(names[bus]) + 1
        id_len = 8 if ext else 3
        layouts.append((digits, names[bus], id_len, remote, code, payload, mark, head))
        lengths[g] = head + id_len + 1 + payload + len(mark) + 1
    line_len = lengths[inverse]
    # each line in a row of a table as wide as the longest, kept up to its length at the end
    table = np.empty((len(frames), int(lengths.max(initial=1))), dtype=np.uint8)
    order = np.argsort(inverse, kind="stable")
    bounds = np.searchsorted(inverse[order], np.arange(len(groups) + 1))
    for g, (digits, name, id_len, remote, code, payload, mark, head) in enumerate(layouts):
        rows = order[bounds[g]:bounds[g + 1]]
        m = np.empty((len(rows), int(lengths[g])), dtype=np.uint8)
        m[:, 0] = ord("(")
        s = sec[rows]
        for j in range(digits):
            m[:, 1 + j] = 48 + (s // 10 ** (digits - 1 - j)) % 10
        m[:, 1 + digits] = ord(".")
        u = usec[rows]
        for j in range(6):
            m[:, 2 + digits + j] = 48 + (u // 10 ** (5 - j)) % 10
        c = 8 + digits
        m[:, c:c + 2] = np.frombuffer(b") ", np.uint8)
        m[:, c + 2:c + 2 + len(name)] = np.frombuffer(name, np.uint8)
        m[:, head - 1] = ord(" ")
        ident = frames.arbitration_id[rows].astype(np.int64)
        for j in range(id_len):
            m[:, head + j] = _HEX_CHARS[(ident >> (4 * (id_len - 1 - j))) & 15]
        p = head + id_len
        m[:, p] = ord("#")
        if remote:
            m[:, p + 1] = ord("R")
            if code:
                m[:, p + 2] = 48 + code
        elif payload:
            d = frames.data[rows, :payload // 2]
            m[:, p + 1:p + 1 + payload:2] = _HEX_CHARS[d >> 4]
            m[:, p + 2:p + 2 + payload:2] = _HEX_CHARS[d & 15]
        q = p + 1 + payload
        if mark:
            m[:, q:q + 2] = np.frombuffer(mark, np.uint8)
        m[:, -1] = 10
        table[rows, :m.shape[1]] = m
    return table[np.arange(table.shape[1]) < line_len[:, None]].tobytes()


def write_candump(path: str | Path, frames: CanFrames,
                  channels: Sequence[str] = DEFAULT_CHANNELS) -> Path:
    """Write ``frames`` as a candump log (:func:`format_candump`), atomically: the file is
    complete or not there. Bus b is written as ``channels[b]``."""
    from cdmtool.io.files import atomic_output

    channels = tuple(channels)
    check_writable(frames, channels, "candump log")
    with atomic_output(path, "wb") as f:
        for start in range(0, len(frames), _WRITE_CHUNK):
            part = frames.take(slice(start, start + _WRITE_CHUNK))
            f.write(format_candump(part, channels))
    return Path(path)


def _stamp_ns(time_s: np.ndarray) -> np.ndarray:
    """Times in s as int64 ns: whole seconds apart from the fraction, so that no
    nanosecond is lost to float64's 2^53 (1.7e18 ns does not fit it exactly)."""
    sec = np.floor(time_s)
    return sec.astype(np.int64) * 1_000_000_000 + np.round((time_s - sec) * 1e9).astype(np.int64)


def infer_direction(frames: CanFrames) -> np.ndarray:
    """Directions, with the unknown ones taken from the C610 protocol: the host sends the
    command frames (0x200, 0x1FF), everything else is received."""
    ident = frames.arbitration_id
    command = ~frames.is_extended & ((ident == COMMAND_ID_LOW) | (ident == COMMAND_ID_HIGH))
    return np.where(frames.direction == UNKNOWN, np.where(command, TX, RX),
                    frames.direction).astype(np.int8)


def summary(frames: CanFrames, channels: Sequence[str] = DEFAULT_CHANNELS) -> dict:
    """What a set of frames holds, as plain values: ``frames``, ``tx_frames`` and
    ``rx_frames`` (as :func:`write_frames_mcap` files them), ``direction`` (``logged`` or
    ``inferred``), ``buses`` (frames per channel name), ``skipped``, ``start_s``, ``end_s``,
    ``complete``."""
    tx = int((infer_direction(frames) == TX).sum())
    buses, counts = np.unique(frames.bus, return_counts=True)
    return {
        "frames": len(frames),
        "tx_frames": tx,
        "rx_frames": len(frames) - tx,
        "direction": "inferred" if (frames.direction == UNKNOWN).any() else "logged",
        "buses": {(channels[b] if 0 <= b < len(channels) else "unknown"): int(n)
                  for b, n in zip(buses.tolist(), counts.tolist())},
        "skipped": {k: int(v) for k, v in frames.skipped.items()},
        "start_s": float(frames.time_s.min()) if len(frames) else None,
        "end_s": float(frames.time_s.max()) if len(frames) else None,
        "complete": frames.complete,
    }


def write_frames_mcap(path: str | Path, frames: CanFrames,
                      channels: Sequence[str] = DEFAULT_CHANNELS,
                      metadata: dict[str, str] | None = None) -> Path:
    """Write ``frames`` as an MCAP file of ``can_msgs/msg/Frame`` (ROS 2 profile): sent frames
    on ``/can/tx``, received ones on ``/can/rx``, ``header.frame_id`` the bus index;
    atomically. Frames of unknown direction go where the C610 protocol puts them
    (:func:`infer_direction`), and the metadata record ``cdmtool.can_log`` says
    ``direction = inferred`` so that reading the file gives them back as unknown. Its other
    keys: ``channels`` (comma-separated) and ``metadata``'s."""
    from mcap.writer import CompressionType, Writer

    from cdmtool.io.files import atomic_output
    from cdmtool.io.can_msgs import (
        MESSAGE_ENCODING,
        MESSAGE_SIZE,
        RX_TOPIC,
        SCHEMA,
        SCHEMA_ENCODING,
        SCHEMA_NAME,
        TX_TOPIC,
        encode_frames,
    )

    channels = tuple(channels)
    check_writable(frames, channels, "MCAP file")
    inferred = bool((frames.direction == UNKNOWN).any())
    direction = infer_direction(frames)
    record = {"channels": ",".join(channels),
              "direction": "inferred" if inferred else "logged", **(metadata or {})}
    with atomic_output(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="cdmtool")
        schema = writer.register_schema(SCHEMA_NAME, SCHEMA_ENCODING, SCHEMA)
        topic_id = {TX: writer.register_channel(TX_TOPIC, MESSAGE_ENCODING, schema),
                    RX: writer.register_channel(RX_TOPIC, MESSAGE_ENCODING, schema)}
        writer.add_metadata(CAN_LOG_METADATA, {str(k): str(v) for k, v in record.items()})
        for start in range(0, len(frames), _WRITE_CHUNK):
            part = frames.take(slice(start, start + _WRITE_CHUNK))
            stamps = _stamp_ns(part.time_s)
            blob = encode_frames(stamps, part.bus, part.arbitration_id, part.dlc, part.data,
                                 is_extended=part.is_extended, is_rtr=part.is_remote).tobytes()
            ids = np.where(direction[start:start + _WRITE_CHUNK] == TX, topic_id[TX],
                           topic_id[RX]).tolist()
            add = writer.add_message
            for i, (cid, stamp) in enumerate(zip(ids, stamps.tolist())):
                add(cid, stamp, blob[i * MESSAGE_SIZE:(i + 1) * MESSAGE_SIZE], stamp)
        writer.finish()
    return Path(path)


def _fsize(path: Path) -> int:
    return os.stat(path).st_size
