"""Raw CAN logs: read every format python-can reads into the frame table.

- :func:`read_can_log` reads a log into :class:`~cdmtool.formats.frames.CanFrames` (the frame table),
  through the format its suffix is registered with (:data:`LOG_FORMATS`, :func:`log_format`).
  candump ``.log`` files (``candump -l``/``-L``, and python-can's ``.log`` with its ``R``/``T``
  direction markers, also ``.log.gz``) go through the vectorized parser of
  :mod:`cdmtool.io.candump`; ``.asc``, ``.blf``, ``.csv``, ``.trc``, ``.db`` and ``.mf4``
  (and their ``.gz`` where python-can reads them) through ``can.LogReader``; ``.mcap`` through
  the ``/can/tx`` and ``/can/rx`` channels (:mod:`cdmtool.formats.can_msgs`).
- Channel names map to bus indexes through ``channels`` (the bus map's names, in bus order). A
  frame on a channel the map does not name is an error that names it and the known ones: a
  wrong map would otherwise decode the right IDs on the wrong motors, or drop them. ASC, BLF
  and TRC number their channels from 1 in the file: file channel k is bus k − 1. A format with
  no channel (python-can's CSV and SQLite) is bus 0 if the map has one bus, else bus −1 (unknown; such
  frames decode to no cable, and :func:`motor_feedback`'s caller sees the motors missing);
  it has no direction either (−1). Times are as the file holds them: ASC's are relative to
  its start, the others' seconds since the epoch.
- CAN FD frames and error frames are skipped and counted (:attr:`CanFrames.skipped`): the C610
  speaks classic CAN only.
- Decoding the frames with the bus map is :mod:`cdmtool.io.can_decode`'s; writing them
  (candump, MCAP) :mod:`cdmtool.io.can_writers`'.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from cdmtool import interrupts
from cdmtool.drives.busmap import DEFAULT_CHANNELS
from cdmtool.errors import FileError, InputError
from cdmtool.formats.frames import (
    FRAME_FIELDS,
    CanFrames,
    add_skipped,
    bad_frames,
    empty_frames,
    first_problem,
)
from cdmtool.io.candump import candump_parts as _candump_parts
from cdmtool.io.mcap_frames import read_mcap_frames
from cdmtool.io.python_can_logs import python_can_parts

#: the bus map's default channel names (bus 0, 1, 2)

#: (a part of a log's frames, the file's frames per frame of the part as an estimate, or 0)
Parts = Iterator[tuple[CanFrames, float]]


@dataclasses.dataclass(frozen=True)
class LogFormat:
    """A raw-log format, by the suffix of its files (as python-can's ``can.io`` chooses its
    readers and writers): what it is, its reader (``parts(path, channels, progress)``) and its
    writer where cdmtool has one (``write(path, frames, channels)``)."""

    suffix: str
    name: str
    parts: Callable[[Path, tuple[str, ...], Callable[[int], None] | None], Parts]
    write: Callable[[Path, CanFrames, tuple[str, ...]], Path] | None = None
    #: read in one part (all at once, in time order)
    whole: bool = False


#: the registered formats, by suffix (lower case, ``.asc.gz`` for a compressed one)
LOG_FORMATS: dict[str, LogFormat] = {}


def register_log_format(fmt: LogFormat) -> LogFormat:
    """Add (or replace) the format of a suffix."""
    LOG_FORMATS[fmt.suffix.lower()] = fmt
    return fmt


def log_format(path: str | Path) -> LogFormat | None:
    """The format of a file by its suffix, the longest registered one first (``x.asc.gz``:
    ``.asc.gz``); None if no format is registered for it."""
    suffixes = [s.lower() for s in Path(path).suffixes]
    for k in range(len(suffixes), 0, -1):
        fmt = LOG_FORMATS.get("".join(suffixes[-k:]))
        if fmt is not None:
            return fmt
    return None


def can_log_suffixes() -> tuple[str, ...]:
    """The suffixes read_can_log reads."""
    return tuple(LOG_FORMATS)


def _candump(path: Path, channels: tuple[str, ...], progress) -> Parts:
    yield from _candump_parts(path, channels, progress)


def _mcap(path: Path, channels: tuple[str, ...], progress) -> Parts:
    yield read_mcap_frames(path, channels, progress), 0.0


def _python_can(first: int, has_channel: bool = True, has_direction: bool = True):
    """A reader through ``can.LogReader``: ``first`` the number of the file's first channel."""
    def parts(path: Path, channels: tuple[str, ...], progress) -> Parts:
        for part in python_can_parts(path, channels, first, progress, has_channel=has_channel,
                                     has_direction=has_direction):
            yield part, 0.0
    return parts


def _write_candump(path: Path, frames: CanFrames, channels: tuple[str, ...]) -> Path:
    from cdmtool.io.can_writers import write_candump

    return write_candump(path, frames, channels)


def _write_mcap(path: Path, frames: CanFrames, channels: tuple[str, ...]) -> Path:
    from cdmtool.io.can_writers import write_frames_mcap

    return write_frames_mcap(path, frames, channels)


for _fmt in (
        LogFormat(".log", "candump log", _candump, _write_candump),
        LogFormat(".asc", "Vector ASC log", _python_can(0)),
        LogFormat(".blf", "Vector BLF log", _python_can(0)),
        LogFormat(".csv", "python-can CSV log", _python_can(0, False, False)),
        LogFormat(".trc", "PEAK TRC log", _python_can(1)),
        LogFormat(".db", "python-can SQLite log", _python_can(0, False, False)),
        LogFormat(".mf4", "ASAM MDF 4 log", _python_can(0)),
        LogFormat(".mcap", "MCAP of can_msgs/msg/Frame", _mcap, _write_mcap, whole=True),
        # gzip-compressed: python-can reads its text formats, BLF and MF4 so (not SQLite)
        LogFormat(".log.gz", "gzip-compressed candump log", _candump),
        LogFormat(".asc.gz", "gzip-compressed Vector ASC log", _python_can(0)),
        LogFormat(".blf.gz", "gzip-compressed Vector BLF log", _python_can(0)),
        LogFormat(".csv.gz", "gzip-compressed python-can CSV log", _python_can(0, False, False)),
        LogFormat(".trc.gz", "gzip-compressed PEAK TRC log", _python_can(1)),
        LogFormat(".mf4.gz", "gzip-compressed ASAM MDF 4 log", _python_can(0))):
    register_log_format(_fmt)


# --- reading -------------------------------------------------------------------------------

def log_source(path: str | Path, channels: Sequence[str]) -> tuple[Path, tuple[str, ...],
                                                                  LogFormat]:
    path = Path(path)
    channels = tuple(str(c) for c in channels)
    if not channels or len(set(channels)) != len(channels):
        raise InputError(f"the bus channels must be distinct names (got {', '.join(channels)})")
    fmt = log_format(path)
    if fmt is None:
        suffix = "".join(path.suffixes[-2:]) if path.suffix.lower() == ".gz" else path.suffix
        raise InputError(f"cannot read {path}: a CAN log must end in one of "
                         f"{', '.join(can_log_suffixes())} (got {suffix or 'no suffix'})")
    if path.is_dir():
        raise FileError(f"cannot read {path}: it is a folder")
    return path, channels, fmt


def empty_log_error(path: Path, skipped: dict[str, int]) -> InputError:
    said = ", ".join(f"{n:,} {SKIPPED_NAMES[k]}" for k, n in skipped.items() if n)
    more = f" (skipped: {said})" if said else ""
    return InputError(f"{path} holds no classic CAN frames: the log is empty{more}")


def can_log_parts(path: Path, channels: tuple[str, ...], fmt: LogFormat,
                  progress: Callable[[int], None] | None) -> Parts:
    """(part, the file's frames per frame of the part as an estimate, or 0); a stop signal
    is acted on between parts (a long log is read for minutes)."""
    for part in fmt.parts(path, channels, progress):
        interrupts.check()
        frames = part[0]
        bad = bad_frames(frames.arbitration_id, frames.is_extended, frames.dlc)
        if bad.any():   # every format's frames, as the candump parser checks its own
            raise InputError(f"{path}: a frame classic CAN cannot carry: " + first_problem(
                bad, frames.arbitration_id, frames.is_extended, frames.dlc))
        yield part


def read_can_log(path: str | Path, channels: Sequence[str] = DEFAULT_CHANNELS,
                 progress: Callable[[int], None] | None = None) -> CanFrames:
    """Every classic CAN frame of a log, chosen by suffix (:data:`LOG_FORMATS`).

    ``channels``: the bus map's channel names, bus 0 first. ``progress``: called with the
    number of bytes read since its last call (the total is the file's size). InputError for
    an unknown suffix, a malformed line (``path:line`` and the line), a channel the map does
    not name, an empty log; FileError for a file that cannot be read. A candump log is read
    into arrays allocated once (26 bytes a frame: a one-hour log of 65 M frames is 1.7 GB);
    :func:`cdmtool.io.can_decode.decode_can_log` keeps only the decoded values.
    """
    path, channels, fmt = log_source(path, channels)
    if fmt.whole:  # one part
        frames = next(iter(can_log_parts(path, channels, fmt, progress)))[0]
    else:
        out = _Filling()
        for part, scale in can_log_parts(path, channels, fmt, progress):
            out.append(part, int(len(part) * scale) + 1024)
        frames = out.result()
    if not len(frames):
        raise empty_log_error(path, frames.skipped)
    return frames


#: the kinds of CanFrames.skipped, as said to a user
SKIPPED_NAMES = {"fd": "CAN FD frames", "error": "error frames"}


class Appender:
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
    """CanFrames appended chunk by chunk (:class:`Appender`); the estimate is the first
    chunk's frames per byte times the file's size, 2 % over."""

    def __init__(self) -> None:
        self.columns = Appender()
        self.skipped: dict[str, int] = {}
        self.complete = True

    def append(self, part: CanFrames, estimate: int) -> None:
        add_skipped(self.skipped, part.skipped)
        self.complete &= part.complete
        self.columns.append({f: getattr(part, f) for f in FRAME_FIELDS}, estimate)

    def result(self) -> CanFrames:
        empty = empty_frames()
        arrays = self.columns.result({f: getattr(empty, f) for f in FRAME_FIELDS})
        return CanFrames(**arrays, skipped=self.skipped, complete=self.complete)

