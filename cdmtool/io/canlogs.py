"""Raw CAN logs: read every format python-can reads into the frame table.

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
- Decoding the frames with the bus map is :mod:`cdmtool.io.can_decode`'s; writing them
  (candump, MCAP) :mod:`cdmtool.io.can_writers`'.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from cdmtool.errors import FileError, InputError
from cdmtool.io.candump import candump_parts as _candump_parts
from cdmtool.io.frames import FRAME_FIELDS, CanFrames, add_skipped, empty_frames
from cdmtool.io.mcap_frames import read_mcap_frames
from cdmtool.io.python_can_logs import PYTHON_CAN_FIRST_CHANNEL, python_can_parts

#: the bus map's default channel names (bus 0, 1, 2)
DEFAULT_CHANNELS = ("can0", "can1", "can2")
#: suffixes read_can_log reads
CAN_LOG_SUFFIXES = (".log", ".asc", ".blf", ".csv", ".trc", ".mcap")


# --- reading -------------------------------------------------------------------------------

def log_source(path: str | Path, channels: Sequence[str]) -> tuple[Path, tuple[str, ...], str]:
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


def empty_log_error(path: Path, skipped: dict[str, int]) -> InputError:
    said = ", ".join(f"{n:,} {SKIPPED_NAMES[k]}" for k, n in skipped.items() if n)
    more = f" (skipped: {said})" if said else ""
    return InputError(f"{path} holds no classic CAN frames: the log is empty{more}")


def can_log_parts(path: Path, channels: tuple[str, ...], suffix: str,
           progress: Callable[[int], None] | None) -> Iterator[tuple[CanFrames, float]]:
    """(part, the file's frames per frame of the part as an estimate, or 0)."""
    if suffix == ".log":
        yield from _candump_parts(path, channels, progress)
    elif suffix == ".mcap":
        yield read_mcap_frames(path, channels, progress), 0.0
    else:
        for part in python_can_parts(path, channels, PYTHON_CAN_FIRST_CHANNEL[suffix],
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
    :func:`cdmtool.io.can_decode.decode_can_log` keeps only the decoded values.
    """
    path, channels, suffix = log_source(path, channels)
    if suffix == ".mcap":  # one part
        frames = read_mcap_frames(path, channels, progress)
    else:
        out = _Filling()
        for part, scale in can_log_parts(path, channels, suffix, progress):
            out.append(part, int(len(part) * scale) + 1024)
        frames = out.result()
    if not len(frames):
        raise empty_log_error(path, frames.skipped)
    return frames


def iter_can_log(path: str | Path, channels: Sequence[str] = DEFAULT_CHANNELS,
                 progress: Callable[[int], None] | None = None) -> Iterator[CanFrames]:
    """The frames of a log in parts, in log order (a candump log: one part per 8 MB read;
    python-can's formats: 2¹⁸ frames; MCAP: one part, its frames put in time order), so that
    a long log is decoded with the memory of one part. The errors of :func:`read_can_log`,
    raised when the reading gets there (an empty log: after its last part)."""
    path, channels, suffix = log_source(path, channels)
    n = 0
    skipped: dict[str, int] = {}
    for part, _ in can_log_parts(path, channels, suffix, progress):
        n += len(part)
        add_skipped(skipped, part.skipped)
        yield part
    if not n:
        raise empty_log_error(path, skipped)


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

    def append(self, part: CanFrames, estimate: int) -> None:
        add_skipped(self.skipped, part.skipped)
        self.columns.append({f: getattr(part, f) for f in FRAME_FIELDS}, estimate)

    def result(self) -> CanFrames:
        empty = empty_frames()
        arrays = self.columns.result({f: getattr(empty, f) for f in FRAME_FIELDS})
        return CanFrames(**arrays, skipped=self.skipped)

