"""Raw CAN logs: read every format python-can reads, decode the C610 and tension frames with
the bus map, and write candump logs and MCAP files of ``can_msgs/msg/Frame``.

- :func:`read_can_log` reads a log into :class:`~cdmtool.io.frames.CanFrames` (the frame table).
  candump ``.log`` files (``candump -l``/``-L``, and python-can's ``.log`` with its ``R``/``T``
  direction markers) go through a vectorized parser working on the file's bytes in chunks;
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
import re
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
#: bytes of a candump log parsed at once
CHUNK_BYTES = 8 << 20
#: CAN_ERR_FLAG of a SocketCAN ID: an error frame
_CAN_ERR_FLAG = 0x20000000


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


def _open(path: Path):
    try:
        return open(path, "rb")
    except OSError as e:
        raise FileError(f"cannot read {path}: {e.strerror or e}") from None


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


def _candump_parts(path: Path, channels: tuple[str, ...],
                   progress: Callable[[int], None] | None) -> Iterator[tuple[CanFrames, float]]:
    """The frames of each chunk of a candump log, and the file's size over the chunk's."""
    parser = _CandumpParser(path, channels)
    with _open(path) as f:
        size = os.fstat(f.fileno()).st_size
        tail = b""
        while True:
            try:
                block = f.read(CHUNK_BYTES)
            except OSError as e:
                raise FileError(f"cannot read {path}: {e.strerror or e}") from None
            if not block:
                break
            buf = tail + block
            cut = buf.rfind(b"\n") + 1
            tail = buf[cut:]
            if progress is not None:
                progress(len(block))
            if cut:
                yield parser.parse(buf[:cut]), 1.02 * size / cut
        if tail:
            yield parser.parse(tail, last=True), 0.0


_HEX_VALUE = np.full(256, 255, dtype=np.uint8)
for _i, _c in enumerate(b"0123456789abcdef"):
    _HEX_VALUE[_c] = _i
for _i, _c in enumerate(b"ABCDEF"):
    _HEX_VALUE[_c] = 10 + _i
_DIGIT_VALUE = np.full(256, 255, dtype=np.uint8)
_DIGIT_VALUE[ord("0"):ord("9") + 1] = np.arange(10, dtype=np.uint8)

#: one candump line, for the lines the vectorized pass does not take (and its errors)
_LINE = re.compile(r"\((\d+(?:\.\d*)?)\)\s+(\S+)\s+([0-9A-Fa-f]+)#(\S*)(?:\s+([RrTt]))?")


def _first_and_count(positions: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Per line [lo, hi): the first of the sorted ``positions`` inside it (or lo) and how
    many fall inside."""
    i = np.searchsorted(positions, lo)
    count = np.searchsorted(positions, hi) - i
    first = positions[np.minimum(i, len(positions) - 1)] if len(positions) else lo
    return np.where(count > 0, first, lo), count


class _Lines:
    """The lines of one chunk and what the passes made of them; compressed to frames at the
    end. ``state``: 0 not parsed yet, 1 a frame, 2 not one (blank, or skipped)."""

    def __init__(self, n: int):
        self.state = np.zeros(n, dtype=np.int8)
        self.frames = empty_frames(n)
        self.frames.direction[:] = UNKNOWN
        self.skipped = {"fd": 0, "error": 0}

    def put(self, rows: np.ndarray, time_s, bus, ident, extended, dlc, data, direction,
            remote=False) -> None:
        f = self.frames
        f.time_s[rows] = time_s
        f.bus[rows] = bus
        f.arbitration_id[rows] = ident
        f.is_extended[rows] = extended
        f.is_remote[rows] = remote
        f.dlc[rows] = dlc
        f.data[rows] = data
        f.direction[rows] = direction
        self.state[rows] = 1

    def result(self) -> CanFrames:
        keep = self.state == 1
        return dataclasses.replace(self.frames.take(keep), skipped=dict(self.skipped))


#: bytes of padding around a chunk, so that the gathers never index outside it
_PAD = 32
#: a line length shared by at least this many lines of a chunk is parsed as a table
_TEMPLATE_MIN_LINES = 32


def _digits(columns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Decimal digit columns (n, w) → (int64 values, all-digits mask)."""
    d = _DIGIT_VALUE[columns]
    value = np.zeros(len(d), dtype=np.int64)
    for j in range(d.shape[1]):
        value = value * 10 + d[:, j]
    return value, d.max(axis=1, initial=0) < 10


def _hex(columns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hex digit columns (n, w) → (int64 values, all-hex mask)."""
    h = _HEX_VALUE[columns]
    value = np.zeros(len(h), dtype=np.int64)
    for j in range(h.shape[1]):
        value = (value << 4) | h[:, j]
    return value, h.max(axis=1, initial=0) < 16


def _hex_bytes(columns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2k hex digit columns (n, 2k) → ((n, 8) data bytes, all-hex mask)."""
    h = _HEX_VALUE[columns]
    data = np.zeros((len(h), 8), dtype=np.uint8)
    data[:, :h.shape[1] // 2] = (h[:, 0::2] << 4) | h[:, 1::2]
    return data, h.max(axis=1, initial=0) < 16


_ASCII_ZEROS = np.uint64(0x3030303030303030)
_HIGH_NIBBLES = np.uint64(0xF0F0F0F0F0F0F0F0)
_SIXES = np.uint64(0x0606060606060606)


def _decimal16(columns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Up to 16 decimal digit columns (n, w) → (int64 values, all-digits mask), 8 digits at a
    time in a uint64: each byte checked to be '0'…'9', then pairs, quads and octets combined
    by three multiplications (the first digit is the lowest byte)."""
    n, w = columns.shape
    block = np.full((n, 16), ord("0"), dtype=np.uint8)
    block[:, 16 - w:] = columns
    v = block.view("<u8")
    ok = ((v & _HIGH_NIBBLES) == _ASCII_ZEROS) & (((v + _SIXES) & _HIGH_NIBBLES) == _ASCII_ZEROS)
    v = v - _ASCII_ZEROS
    v = (v * np.uint64(10) + (v >> np.uint64(8))) & np.uint64(0x00FF00FF00FF00FF)
    v = (v * np.uint64(100) + (v >> np.uint64(16))) & np.uint64(0x0000FFFF0000FFFF)
    v = (v * np.uint64(10000) + (v >> np.uint64(32))) & np.uint64(0x00000000FFFFFFFF)
    return v[:, 0].astype(np.int64) * 100_000_000 + v[:, 1].astype(np.int64), ok.all(axis=1)


def _fromhex(columns: np.ndarray) -> np.ndarray | None:
    """Hex digit columns (n, 2k), every row whole → (n, k) bytes; None if one is not a hex
    digit (``bytes.fromhex`` would skip a space: the length says so)."""
    n, w = columns.shape
    try:
        raw = bytes.fromhex(np.ascontiguousarray(columns).tobytes().decode("ascii"))
    except (ValueError, UnicodeDecodeError):
        return None
    if len(raw) * 2 != n * w:
        return None
    return np.frombuffer(raw, np.uint8).reshape(n, w // 2)


def _name_keys(columns: np.ndarray) -> np.ndarray:
    """Channel name columns (n, w ≤ 8) → one uint64 per row, to compare names at once."""
    n, w = columns.shape
    block = np.zeros((n, 8), dtype=np.uint8)
    block[:, :w] = columns
    return block.view("<u8")[:, 0]


class _CandumpParser:
    """Parses chunks of a candump log (each ending at a line end), counting lines across
    chunks for the error messages. Three passes, each taking what the one before left:

    1. lines of one length (nearly all of a log: one DLC, one ID width, seconds of one width)
       as a table whose columns are the fields — the layout read from the first such line,
       every byte of every line checked against it;
    2. the other regular lines ``(S.UUUUUU) CHANNEL ID#DATA [R|T]`` at once, their fields
       found by searching the delimiters;
    3. the rest one by one (remote frames, CAN FD, odd spacing), which is also where a
       malformed line is reported.
    """

    def __init__(self, path: Path, channels: tuple[str, ...]):
        self.path = path
        self.channels = channels
        self.names = [c.encode() for c in channels]
        self.line0 = 0  # lines before the current chunk

    def parse(self, buf: bytes, last: bool = False) -> CanFrames:
        a = np.zeros(len(buf) + 2 * _PAD, dtype=np.uint8)
        a[_PAD:_PAD + len(buf)] = np.frombuffer(buf, np.uint8)
        nl = np.flatnonzero(a == 10)
        if last and (not len(nl) or nl[-1] != _PAD + len(buf) - 1):
            nl = np.append(nl, _PAD + len(buf))  # the file ends inside its last line
        starts = np.concatenate(([_PAD], nl[:-1] + 1))
        ends = nl.copy()
        ends -= (ends > starts) & (a[ends - 1] == 13)
        lines = _Lines(len(starts))
        lines.state[ends == starts] = 2
        self._tables(a, starts, ends, lines)
        rows = np.flatnonzero(lines.state == 0)
        if len(rows):
            self._searched(a, starts, ends, rows, lines)
        for row in np.flatnonzero(lines.state == 0).tolist():
            line = bytes(a[starts[row]:ends[row]])
            self._parse_line(row, line, last and row == len(starts) - 1, lines)
        self.line0 += len(starts)
        return lines.result()

    def _bus_of(self, channel_columns: np.ndarray, ok: np.ndarray, rows: np.ndarray
                ) -> np.ndarray:
        """Bus per row from the channel's columns (n, w); InputError for an ok row whose
        channel the map does not name."""
        bus = np.full(len(channel_columns), -1, dtype=np.int16)
        width = channel_columns.shape[1]
        keys = _name_keys(channel_columns) if width <= 8 else None
        for index, name in enumerate(self.names):
            if len(name) != width:
                continue
            column = np.frombuffer(name, np.uint8)
            if keys is not None:
                match = keys == _name_keys(column[None, :])[0]
            else:
                match = (channel_columns == column).all(axis=1)
            bus[match] = index
        unknown = ok & (bus < 0)
        if unknown.any():
            i = int(np.flatnonzero(unknown)[0])
            self._unknown_channel(bytes(channel_columns[i]).decode("ascii", "replace"),
                                  int(rows[i]))
        return bus

    def _tables(self, a: np.ndarray, starts, ends, lines: _Lines) -> None:
        """Pass 1."""
        lengths = ends - starts
        values, counts = np.unique(lengths[lines.state == 0], return_counts=True)
        for length in values[counts >= _TEMPLATE_MIN_LINES].tolist():
            rows = np.flatnonzero((lengths == length) & (lines.state == 0))
            layout = _layout(bytes(a[starts[rows[0]]:ends[rows[0]]]))
            if layout is None:
                continue
            n = len(rows)
            first = int(starts[rows[0]])
            if rows[-1] - rows[0] == n - 1 and starts[rows[-1]] - first == (n - 1) * (length + 1):
                m = a[first:first + n * (length + 1)].reshape(n, length + 1)  # a view
            else:
                m = a[starts[rows][:, None] + np.arange(length)]
            close, sp2, hash_, sp3 = layout
            if close - 7 - 1 + 6 > 16:  # more than 10 digits of seconds
                continue
            ok = (m[:, 0] == ord("(")) & (m[:, close] == ord(")")) \
                & (m[:, close + 1] == ord(" ")) & (m[:, sp2] == ord(" ")) \
                & (m[:, hash_] == ord("#")) & (m[:, close - 7] == ord("."))
            digits = np.concatenate((m[:, 1:close - 7], m[:, close - 6:close]), axis=1)
            micros, good = _decimal16(digits)
            ok &= good
            id_len = hash_ - sp2 - 1
            id_cols = m[:, sp2 + 1:hash_]
            if id_len == 3:
                id_cols = np.concatenate((np.full((n, 1), ord("0"), np.uint8), id_cols), axis=1)
            data_end = length if sp3 is None else sp3
            id_bytes = _fromhex(id_cols)
            data_bytes = _fromhex(m[:, hash_ + 1:data_end])
            if id_bytes is None or data_bytes is None:  # a bad digit somewhere: by field
                ident, good = _hex(m[:, sp2 + 1:hash_])
                ok &= good
                data, good = _hex_bytes(m[:, hash_ + 1:data_end])
                ok &= good
            else:
                ident = id_bytes.view(">u2" if id_len == 3 else ">u4")[:, 0].astype(np.int64)
                data = np.zeros((n, 8), dtype=np.uint8)
                data[:, :data_bytes.shape[1]] = data_bytes
            if sp3 is None:
                direction = UNKNOWN
            else:
                mark = m[:, sp3 + 1] | 0x20
                ok &= (m[:, sp3] == ord(" ")) & ((mark == ord("r")) | (mark == ord("t")))
                direction = np.where(mark == ord("t"), TX, RX)
            extended = id_len == 8
            ok &= self._finish(rows, ok, ident, extended, lines)
            bus = self._bus_of(m[:, close + 2:sp2], ok, rows)
            seconds, micros = np.divmod(micros[ok], 1_000_000)
            lines.put(rows[ok], seconds + micros / 1e6, bus[ok], ident[ok], extended,
                      (data_end - hash_ - 1) // 2, data[ok],
                      direction if sp3 is None else direction[ok])

    def _finish(self, rows, ok, ident, extended, lines: _Lines) -> np.ndarray:
        """Error frames among the ok rows counted and marked done; False where an ID is out
        of range (left for pass 3 to report)."""
        extended = np.broadcast_to(extended, ident.shape)
        error = ok & extended & ((ident & _CAN_ERR_FLAG) != 0)
        lines.skipped["error"] += int(error.sum())
        lines.state[rows[error]] = 2
        in_range = np.where(extended, ident <= 0x1FFFFFFF, ident <= 0x7FF)
        return in_range & ~error

    def _searched(self, a: np.ndarray, starts, ends, rows, lines: _Lines) -> None:
        """Pass 2: the regular lines among ``rows``, their delimiters searched."""
        starts, ends = starts[rows], ends[rows]
        close, n_close = _first_and_count(np.flatnonzero(a == ord(")")), starts, ends)
        hashes, n_hash = _first_and_count(np.flatnonzero(a == ord("#")), starts, ends)
        space_pos = np.flatnonzero(a == ord(" "))
        sp1, n_space = _first_and_count(space_pos, starts, ends)
        sp2, _ = _first_and_count(space_pos, sp1 + 1, ends)
        sp3, _ = _first_and_count(space_pos, sp2 + 1, ends)
        has_dir = n_space == 3
        data_end = np.where(has_dir, sp3, ends)
        id_len = hashes - sp2 - 1
        data_len = data_end - hashes - 1
        int_len = close - 8 - starts
        ok = ((ends - starts >= 14) & (n_close == 1) & (n_hash == 1)
              & ((n_space == 2) | has_dir) & (a[starts] == ord("("))
              & (sp1 == close + 1) & (sp2 > sp1 + 1) & ((id_len == 3) | (id_len == 8))
              & (data_len >= 0) & (data_len <= 16) & (data_len % 2 == 0)
              & (int_len >= 1) & (int_len <= 12) & (a[close - 7] == ord(".")))
        mark = a[sp3 + 1] | 0x20
        ok &= ~has_dir | ((ends == sp3 + 2) & ((mark == ord("r")) | (mark == ord("t"))))
        direction = np.where(has_dir, np.where(mark == ord("t"), TX, RX), UNKNOWN)
        # right-aligned fields: the unused leading columns are masked to '0'
        k = np.arange(12)
        cols = a[(close - 19)[:, None] + k]
        seconds, good = _digits(np.where(k >= (12 - int_len)[:, None], cols, ord("0")))
        ok &= good
        micros, good = _digits(a[(close - 6)[:, None] + np.arange(6)])
        ok &= good
        k = np.arange(8)
        cols = a[(hashes - 8)[:, None] + k]
        ident, good = _hex(np.where(k >= (8 - id_len)[:, None], cols, ord("0")))
        ok &= good
        k = np.arange(16)
        cols = a[(hashes + 1)[:, None] + k]
        data, good = _hex_bytes(np.where(k < data_len[:, None], cols, ord("0")))
        ok &= good
        extended = id_len == 8
        ok &= self._finish(rows, ok, ident, extended, lines)
        # channel → bus: compare each name's bytes where the channel has its length
        bus = np.full(len(rows), -1, dtype=np.int16)
        width = sp2 - sp1 - 1
        for index, name in enumerate(self.names):
            match = ok & (width == len(name))
            for j, byte in enumerate(name):
                match &= a[sp1 + 1 + j] == byte
            bus[match] = index
        unknown = ok & (bus < 0)
        if unknown.any():
            i = int(np.flatnonzero(unknown)[0])
            self._unknown_channel(bytes(a[sp1[i] + 1:sp2[i]]).decode("ascii", "replace"),
                                  int(rows[i]))
        lines.put(rows[ok], (seconds + micros / 1e6)[ok], bus[ok], ident[ok], extended[ok],
                  data_len[ok] // 2, data[ok], direction[ok])

    def _unknown_channel(self, name: str, row: int):
        raise InputError(
            f"{self.path}:{self.line0 + row + 1}: frames on channel {name!r}, which the bus "
            f"map does not name (its channels: {', '.join(self.channels)}); give the log's "
            "channel names in bus order (--channels)")

    def _malformed(self, row: int, line: bytes, last: bool, why: str = ""):
        shown = line.decode("utf-8", "replace")
        if len(shown) > 80:
            shown = shown[:77] + "…"
        cut = " (the file ends inside this line: cut short?)" if last else ""
        raise InputError(f"{self.path}:{self.line0 + row + 1}: not a candump line"
                         f"{': ' + why if why else ''}{cut}: {shown!r}")

    def _parse_line(self, row: int, line: bytes, last: bool, lines: _Lines) -> None:
        """Pass 3: one line; InputError naming it if it is not a candump line."""
        try:
            text = line.decode("ascii").strip()
        except UnicodeDecodeError:
            self._malformed(row, line, last, "not ASCII")
        lines.state[row] = 2
        if not text:
            return
        m = _LINE.fullmatch(text)
        if m is None:
            self._malformed(row, line, last)
        stamp, channel, ident_hex, payload, marker = m.groups()
        if len(ident_hex) not in (3, 8):
            self._malformed(row, line, last, "an ID has 3 or 8 hex digits")
        ident = int(ident_hex, 16)
        extended = len(ident_hex) == 8
        if extended and ident & _CAN_ERR_FLAG:
            lines.skipped["error"] += 1
            return
        if ident > (0x1FFFFFFF if extended else 0x7FF):
            self._malformed(row, line, last, f"ID {ident_hex} is out of range")
        if payload.startswith("#"):
            lines.skipped["fd"] += 1
            return
        remote = payload[:1] in ("R", "r")
        if remote:
            if payload[1:] not in ("", *"012345678"):
                self._malformed(row, line, last, "a remote frame's DLC is one digit 0–8")
            dlc, data = int(payload[1:] or 0), b""
        else:
            if len(payload) % 2 or len(payload) > 16 or not _HEX_TEXT.fullmatch(payload):
                self._malformed(row, line, last, "the data are 0–8 bytes as hex digit pairs")
            data = bytes.fromhex(payload)
            dlc = len(data)
        if channel not in self.channels:
            self._unknown_channel(channel, row)
        direction = UNKNOWN if marker is None else (TX if marker in "Tt" else RX)
        row_data = np.zeros(8, dtype=np.uint8)
        row_data[:len(data)] = np.frombuffer(data, np.uint8)
        lines.put(np.array([row]), float(stamp), self.channels.index(channel), ident, extended,
                  dlc, row_data, direction, remote)


_HEX_TEXT = re.compile(r"[0-9A-Fa-f]*")


def _layout(line: bytes) -> tuple[int, int, int, int | None] | None:
    """Column positions (close, second space, '#', third space or None) of a regular line,
    or None if ``line`` is not one (pass 1 then leaves its length to the other passes)."""
    text = line.decode("latin-1")
    m = _LINE.fullmatch(text)
    if m is None or " " in text[:text.find(")")] or "\t" in text:
        return None
    close = text.find(")")
    sp2 = text.find(" ", close + 2)
    hash_ = text.find("#")
    sp3 = text.find(" ", hash_)
    payload = m.group(4)
    if (text[close + 1] != " " or text[close + 2] == " " or close < 9 or text[close - 7] != "."
            or len(m.group(3)) not in (3, 8) or len(payload) % 2 or len(payload) > 16
            or not _HEX_TEXT.fullmatch(payload) or text[sp2 + 1] == " "
            or (sp3 >= 0 and sp3 != len(text) - 2)):
        return None
    return close, sp2, hash_, (sp3 if sp3 >= 0 else None)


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
