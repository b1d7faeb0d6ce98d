"""candump logs (``candump -l``/``-L``, and python-can's ``.log`` with its ``R``/``T``
direction markers), parsed by a vectorized parser working on the file's bytes in chunks of
:data:`CHUNK_BYTES` into :class:`~cdmtool.formats.frames.CanFrames`
(:class:`_CandumpParser` says how).
"""

from __future__ import annotations

import dataclasses
import gzip
import os
import re
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from cdmtool.errors import FileError, InputError, UnknownChannel
from cdmtool.formats.frames import RX, TX, UNKNOWN, CanFrames, empty_frames

class _CutLine(Exception):
    """The file ends inside a line that is not a candump line (without its newline): cut."""


#: bytes of a candump log parsed at once
CHUNK_BYTES = 8 << 20
#: CAN_ERR_FLAG of a SocketCAN ID: an error frame
_CAN_ERR_FLAG = 0x20000000


def open_log(path: Path):
    """A log opened for reading; FileError saying why it cannot be."""
    try:
        return open(path, "rb")
    except OSError as e:
        raise FileError(f"cannot read {path}: {e.strerror or e}") from None


def candump_parts(path: Path, channels: tuple[str, ...],
                  progress: Callable[[int], None] | None) -> Iterator[tuple[CanFrames, float]]:
    """The frames of each chunk of a candump log (``.gz``: decompressed as it is read), and
    the file's size over the bytes of the file the chunk took."""
    parser = _CandumpParser(path, channels)
    compressed = path.suffix.lower() == ".gz"
    with open_log(path) as raw:
        size = os.fstat(raw.fileno()).st_size
        f = gzip.GzipFile(fileobj=raw) if compressed else raw
        tail = b""
        done = 0
        while True:
            try:
                block = f.read(CHUNK_BYTES)
            except OSError as e:  # gzip.BadGzipFile is one
                raise FileError(f"cannot read {path}: {e.strerror or e}") from None
            except (EOFError, zlib.error) as e:
                raise InputError(f"{path} is a cut or corrupt gzip file ({e})") from None
            if not block:
                break
            buf = tail + block
            cut = buf.rfind(b"\n") + 1
            tail = buf[cut:]
            taken = raw.tell() if compressed else cut
            if progress is not None:
                progress(raw.tell() - done if compressed else len(block))
                done = raw.tell()
            if cut:
                yield parser.parse(buf[:cut]), 1.02 * size / max(taken, 1)
        if tail:  # no newline at the end: the file may end inside its last line
            try:
                yield parser.parse(tail, last=True), 0.0
            except _CutLine:  # read up to the cut, and say the log is cut
                yield dataclasses.replace(empty_frames(), complete=False), 0.0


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
        raise UnknownChannel(
            f"{self.path}:{self.line0 + row + 1}: frames on channel {name!r}, which the bus "
            f"map does not name (its channels: {', '.join(self.channels)}); give the log's "
            "channel names in bus order")

    def _malformed(self, row: int, line: bytes, last: bool, why: str = ""):
        if last:  # a line the file ends inside, without its newline: cut there
            raise _CutLine
        shown = line.decode("utf-8", "replace")
        if len(shown) > 80:
            shown = shown[:77] + "…"
        raise InputError(f"{self.path}:{self.line0 + row + 1}: not a candump line"
                         f"{': ' + why if why else ''}: {shown!r}")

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
