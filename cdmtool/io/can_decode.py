"""Decoding raw CAN frames with the bus map: C610 feedback and commands and the tension frames,
per cable.

:func:`motor_feedback`, :func:`motor_commands` and :func:`tensions` decode every frame of a
kind at once (big-endian numpy views of the data bytes, the layouts of
:mod:`cdmtool.drives.c610` and :mod:`cdmtool.drives.tension`), per cable;
:func:`missing_cables` says which cables have no frame at all. :func:`decode_can_log`
does it part by part (:func:`cdmtool.io.canlogs.can_log_parts`), keeping only the values: a
one-hour log decodes in a fraction of the memory its frames take.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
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
    TensionDbc,
    tension_frame_bus,
)
from cdmtool.errors import InputError
from cdmtool.io.canlogs import (
    DEFAULT_CHANNELS,
    Appender,
    can_log_parts,
    empty_log_error,
    log_source,
)
from cdmtool.formats.frames import CanFrames, add_skipped, empty_frames

@dataclasses.dataclass(frozen=True, eq=False)
class CableSeries:
    """One cable's values decoded from a kind of frame, at the frames' times, in log order."""

    cable: int
    time_s: np.ndarray

    def __len__(self) -> int:
        return len(self.time_s)


@dataclasses.dataclass(frozen=True, eq=False)
class MotorFeedback(CableSeries):
    """The feedback frames of one cable's motor (:mod:`cdmtool.drives.c610`)."""

    #: rotor angle within one rotor turn, 0…8191
    angle: np.ndarray
    #: rotor speed, rpm
    rpm: np.ndarray
    #: torque current, command counts (1000 per A)
    current: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class MotorCommands(CableSeries):
    """The current commanded to one cable's motor (0x200 / 0x1FF frames)."""

    #: command counts, 1000 per A
    current: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class CableTension(CableSeries):
    """One cable's tension from the tension frames (:mod:`cdmtool.drives.tension`)."""

    tension_n: np.ndarray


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


def tensions(frames: CanFrames, cable_bus: Sequence[int],
             tension_dbc: TensionDbc | None = None) -> list[CableTension]:
    """Every tension frame decoded, per cable: frame 0x301 + k on the bus of cable 4k + 1
    carries cables 4k + 1 … 4k + 4, unsigned big-endian, 0.01 N per count — or, with a lab's
    own ``tension_dbc`` (``bus.tension_dbc``), its frames' ``CableNN_Tension`` signals on any
    bus, as the live link decodes them (:class:`~cdmtool.drives.tension.TensionDbc`)."""
    bus = np.asarray(cable_bus, dtype=np.int64)
    if bus.ndim != 1 or not len(bus) or (bus < 0).any():
        raise InputError("the bus map needs one bus index (from 0) per cable")
    if tension_dbc is not None:
        return _lab_tensions(frames, len(bus), tension_dbc)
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


def _lab_tensions(frames: CanFrames, n_cables: int, lab: TensionDbc) -> list[CableTension]:
    """The tensions of a lab's DBC: each of its frames decoded (through cantools) where it
    carries its signals; a frame too short for them is not a tension."""
    usable = ~frames.is_extended & ~frames.is_remote
    times: list[list[float]] = [[] for _ in range(n_cables)]
    values: list[list[float]] = [[] for _ in range(n_cables)]
    for ident in lab.frames:
        for r in np.flatnonzero(usable & (frames.arbitration_id == ident)).tolist():
            carried = lab.decode(ident, bytes(frames.data[r, :frames.dlc[r]]))
            for c, value in carried or ():
                if c < n_cables:
                    times[c].append(float(frames.time_s[r]))
                    values[c].append(value)
    out = []
    for c in range(n_cables):
        order = np.argsort(np.asarray(times[c]), kind="stable")
        out.append(CableTension(c + 1, np.asarray(times[c], dtype=float)[order],
                                np.asarray(values[c], dtype=float)[order]))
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
                   kinds: Sequence[str] = DECODED_KINDS,
                   tension_dbc: TensionDbc | None = None) -> DecodedLog:
    """Read a raw CAN log part by part (:func:`~cdmtool.io.canlogs.can_log_parts`) and keep
    only its decoded ``kinds`` per cable: the memory is that of the values, not of the frames
    (a one-hour log of 12 motors at 1 kHz: 43 M feedback frames, 0.6 GB of feedback).
    ``tension_dbc``: the lab's tension layout (``bus.tension_dbc``), as :func:`tensions`. The errors of
    :func:`read_can_log`."""
    unknown = set(kinds) - set(DECODED_KINDS)
    if unknown:
        raise InputError(f"cannot decode {', '.join(sorted(unknown))}: the kinds are "
                         f"{', '.join(DECODED_KINDS)}")
    _check_map(cable_bus, cable_esc_id)
    n_cables = len(cable_bus)
    decoders = {"feedback": lambda f: motor_feedback(f, cable_bus, cable_esc_id),
                "commands": lambda f: motor_commands(f, cable_bus, cable_esc_id),
                "tensions": lambda f: tensions(f, cable_bus, tension_dbc)}
    store = {k: [Appender() for _ in range(n_cables)] for k in kinds}
    path, channels, fmt = log_source(path, channels)
    n, start, complete = 0, math.inf, True
    skipped: dict[str, int] = {}
    for part, scale in can_log_parts(path, channels, fmt, progress):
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
        raise empty_log_error(path, skipped)
    out: dict[str, list] = {k: [] for k in DECODED_KINDS}
    for kind in kinds:
        cls, names = _SERIES[kind]
        empty = decoders[kind](empty_frames())
        for c in range(n_cables):
            none = {f: getattr(empty[c], f) for f in names}
            out[kind].append(cls(c + 1, **store[kind][c].result(none)))
    return DecodedLog(**out, frames=n, start_s=start, skipped=skipped, complete=complete)

