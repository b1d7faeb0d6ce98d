"""The formats python-can reads (``.asc``, ``.blf``, ``.csv``, ``.trc``, ``.db``, ``.mf4`` and
their ``.gz``), through ``can.LogReader``, as :class:`~cdmtool.formats.frames.CanFrames` in parts.

ASC, BLF and TRC number their channels from 1 in the file: file channel k is bus k − 1. A
format with no channel (python-can's CSV and SQLite) is bus 0 if the map has one bus, else
bus −1 (unknown); it has no direction either (−1). CAN FD frames and error frames are skipped
and counted. MF4 needs the optional ``asammdf`` package: without it, an error says to install
it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sqlite3
import struct
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from can.io.blf import BLFParseError

from cdmtool.errors import FileError, InputError, UnknownChannel
from cdmtool.io.candump import open_log as _open
from cdmtool.formats.frames import (
    RX,
    TX,
    UNKNOWN,
    CanFrames,
    bad_frames,
    empty_frames,
    frame_problem,
)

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
    raise UnknownChannel(f"{path}: frames on channel {channel!r}, which the bus map does not name "
                     f"(its channels: {', '.join(channels)}); give the log's channel names in "
                     "bus order")


#: frames per part of a log read through python-can
_PYTHON_CAN_PART = 1 << 18


def _check_optional(path: Path) -> None:
    """InputError for a format whose reader needs a package that is not installed."""
    if ".mf4" in [s.lower() for s in path.suffixes]:
        from can.io import mf4

        if mf4.asammdf is None:
            raise InputError(f"cannot read {path}: MF4 logs are unavailable: install asammdf "
                             "(pip install asammdf)")


def python_can_parts(path: Path, channels: tuple[str, ...], first: int,
                     progress: Callable[[int], None] | None, has_channel: bool = True,
                     has_direction: bool = True) -> Iterator[CanFrames]:
    """The frames of a log python-can reads, :data:`_PYTHON_CAN_PART` at a time: ``first``
    the number of the format's first channel; ``has_channel``/``has_direction`` False for a
    format without them (every frame on the one bus or unknown; direction unknown)."""
    with _open(path) as f:  # a missing or unreadable file: our message, not python-can's
        head = f.read(1)
    rows: list[tuple] = []
    skipped = {"fd": 0, "error": 0}
    bus_of: dict = {}
    no_direction = None if has_direction else UNKNOWN
    _check_optional(path)
    with _opened(path, head) as reader:
        for msg in _messages(reader, path, head):
            if msg.is_error_frame:
                skipped["error"] += 1
                continue
            if msg.is_fd:
                skipped["fd"] += 1
                continue
            ch = msg.channel if has_channel else None
            bus = bus_of.get(ch)
            if bus is None:
                bus = bus_of[ch] = _channel_bus(ch, channels, first, path)
            rows.append((msg.timestamp, bus, msg.arbitration_id, msg.is_extended_id,
                         msg.is_remote_frame, msg.dlc,
                         bytes(msg.data[:8]).ljust(8, b"\0"),
                         no_direction if no_direction is not None
                         else RX if msg.is_rx else TX))
            if len(rows) >= _PYTHON_CAN_PART:
                yield _rows_to_frames(rows, skipped, path)
                rows, skipped = [], {"fd": 0, "error": 0}
    if progress is not None:
        progress(os.stat(path).st_size)
    yield _rows_to_frames(rows, skipped, path)


#: what python-can's readers raise for a file they cannot parse (its parsers: int() and
#: struct of a bad field, a short record, a broken gzip or SQLite file, BLF's own error); any
#: other exception is a bug and is raised
_FORMAT_ERRORS = (ValueError, struct.error, IndexError, KeyError, EOFError, zlib.error,
                  sqlite3.DatabaseError, BLFParseError)


#: the header line of python-can's CSV format
_CSV_HEADER = b"timestamp,arbitration_id,extended,remote,error,dlc,data"


def _first_line(path: Path, most: int = 4096) -> bytes:
    """The file's first line (of its content, for a .gz), at most ``most`` bytes; b"" if it
    cannot be read."""
    import gzip

    try:
        with (gzip.open(path, "rb") if path.suffix.lower() == ".gz" else open(path, "rb")) as f:
            return f.readline(most).rstrip(b"\r\n")
    except (OSError, EOFError, zlib.error):
        return b""


def _unreadable(path: Path, head: bytes, e: BaseException) -> InputError:
    """The one-line error of a file python-can could not parse: what the file is not, and
    what it looks like instead; never the parser's own exception."""
    if not head:
        return InputError(f"{path} is empty")
    suffix = "".join(path.suffixes[-2:]) if path.suffix.lower() == ".gz" else path.suffix
    first = _first_line(path)
    if suffix.lower() in (".csv", ".csv.gz") and not first.startswith(_CSV_HEADER):
        shown = first[:40].decode("utf-8", "replace") + ("…" if len(first) > 40 else "")
        what = " (a cdmtool profile: play it with sim run or stream)" \
            if first.startswith(b"time_s,") else ""
        return InputError(f"{path} is not a python-can CSV log: its header is {shown!r}, "
                          f"not {_CSV_HEADER.decode()!r}{what}")
    reason = str(e).strip().splitlines()[0] if str(e).strip() else "it does not parse"
    return InputError(f"{path} is not a readable {suffix} log: {reason}")


@contextlib.contextmanager
def _opened(path: Path, head: bytes):
    """``can.LogReader`` of the file, its errors as ours (python-can opens the file here)."""
    import can

    try:
        reader = can.LogReader(path)
    except OSError as e:
        raise FileError(f"cannot read {path}: {e.strerror or e}") from None
    except _FORMAT_ERRORS as e:
        raise _unreadable(path, head, e) from None
    with reader:
        yield reader


def _messages(reader, path: Path, head: bytes):
    """The reader's messages; a file it cannot parse is an InputError, one it cannot read a
    FileError (a gzip file's bad header is an OSError: said as unreadable too)."""
    import gzip

    messages = iter(reader)
    while True:
        try:
            msg = next(messages)
        except StopIteration:
            return
        except gzip.BadGzipFile as e:
            raise _unreadable(path, head, e) from None
        except OSError as e:
            raise FileError(f"cannot read {path}: {e.strerror or e}") from None
        except _FORMAT_ERRORS as e:
            raise _unreadable(path, head, e) from None
        yield msg


def _rows_to_frames(rows: list[tuple], skipped: dict[str, int], path: Path) -> CanFrames:
    """The frame table of python-can's messages; InputError naming the first frame classic
    CAN cannot carry (its ID would not even fit the table)."""
    n = len(rows)
    frames = empty_frames(n)
    if n:
        cols = list(zip(*rows))
        ids = np.array([min(i, 1 << 62) for i in cols[2]], dtype=np.int64)
        bad = bad_frames(ids, np.asarray(cols[3], dtype=bool), np.asarray(cols[5]))
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(f"{path}: a frame classic CAN cannot carry: "
                             + frame_problem(int(cols[2][i]), bool(cols[3][i]), 0,
                                             int(cols[5][i])))
        for f, column in zip(("time_s", "bus", "arbitration_id", "is_extended", "is_remote",
                              "dlc"), cols):
            getattr(frames, f)[:] = column
        frames.data[:] = np.frombuffer(b"".join(cols[6]), np.uint8).reshape(n, 8)
        frames.direction[:] = cols[7]
    return dataclasses.replace(frames, skipped=dict(skipped))

