"""A socketcand client for the 1 kHz loop: python-can interface ``cdmtool_socketcand``.

The same protocol as python-can's own ``socketcand`` interface (linux-can/socketcand,
doc/protocol.md; the server is :mod:`cdmtool.drives.socketcand`): ``< hi >``, ``< open CH >``,
``< rawmode >``, frames in as ``< frame ID SECS.USECS DATA >`` and out as ``< send ID DLC B0 …
>``. The difference is the cost per frame. python-can's client parses one frame per ``recv()``
call, with a ``select()`` each time its buffer is empty — about 15 µs a frame measured here, so
the 15 frames of a 1 ms tick on three buses cost ~250 µs. :meth:`SocketcandClientBus.drain_rows`
reads everything waiting into a buffer of its own with one non-blocking ``recv_into`` and
parses all complete frames into rows of an array (:data:`~cdmtool.formats.frames.FRAME_ROW`)
with one compiled kernel: no Python object per frame. :class:`~cdmtool.drives.link.ArmLink`
uses ``drain_rows()`` where a bus has it and ``recv(0)`` otherwise, so any python-can bus
still works.

Registered with python-can (entry point ``can.interface``), so that ``--interface
cdmtool_socketcand`` or python-can's own config select it like any interface; ``stream --sim``
uses it to reach its ``sim serve`` child.
"""

from __future__ import annotations

import socket
import sys
import time
from typing import Any

import can
import numpy as np

from cdmtool.formats.frames import (
    EXTENDED,
    MAX_EXTENDED_ID,
    MAX_STANDARD_ID,
    RX,
    TX,
    frame_rows,
    put_message,
)
from cdmtool import jit

#: how long the handshake may take (s)
HANDSHAKE_TIMEOUT_S = 5.0
#: the receive buffer (bytes): ~1,300 frames of text
_READ = 1 << 16
#: the kernels of this module (compiled by :func:`cdmtool.jit.compiled_module`)
KERNELS = ("_hex_digit", "_decimal", "_parse_frame", "parse_frames", "_put", "_put_hex",
           "send_text")
_LT, _GT, _SPACE, _DOT = ord("<"), ord(">"), ord(" "), ord(".")
_FRAME_WORD = np.frombuffer(b" frame ", dtype=np.uint8)
_SEND_WORD = np.frombuffer(b"< send ", dtype=np.uint8)
_HEX_DIGITS = np.frombuffer(b"0123456789ABCDEF", dtype=np.uint8)
#: the longest ``< send … >`` element: an extended ID and 8 bytes
_MAX_SEND = len(b"< send 12345678 8 11 22 33 44 55 66 77 88 >")
#: frames whose text :meth:`SocketcandClientBus.send_rows` writes in one call
_SENDS_AT_ONCE = 8
#: more digits of seconds than this is not a timestamp
_MAX_SECONDS_DIGITS = 15


def _hex_digit(c) -> int:
    """The value of one ASCII hex digit, or −1 (kernel)."""
    if 48 <= c <= 57:
        return c - 48
    if 65 <= c <= 70:
        return c - 55
    if 97 <= c <= 102:
        return c - 87
    return -1


def _decimal(text, p, j) -> tuple[int, int]:
    """The number the decimal digits from ``text[p]`` on (before ``j``) write, and where they
    end (kernel)."""
    value = 0
    while p < j and 48 <= text[p] <= 57:
        value = value * 10 + (text[p] - 48)
        p += 1
    return value, p


def _parse_frame(text, i, j, rows, k) -> int:
    """The element ``text[i…j]`` (``<`` … ``>``) into ``rows[k]`` (kernel): 1 if it is a
    frame, ``< frame ID SECS.USECS DATA >`` (ID 3 or 8 hex digits, USECS 6 digits, DATA an even
    number of hex digits, at most 16); 0 if it is no frame (``< ok >``, ``< error … >``); −1
    if it is a frame element that is malformed."""
    p = i + 1
    for q in range(_FRAME_WORD.shape[0]):
        if p + q >= j or text[p + q] != _FRAME_WORD[q]:
            return 0
    p += _FRAME_WORD.shape[0]
    ident = 0
    start = p
    while p < j and _hex_digit(text[p]) >= 0:
        ident = ident * 16 + _hex_digit(text[p])
        p += 1
    digits = p - start
    if not (digits == 3 and ident <= MAX_STANDARD_ID
            or digits == 8 and ident <= MAX_EXTENDED_ID) or text[p] != _SPACE:
        return -1
    p += 1
    start = p
    seconds, p = _decimal(text, p, j)
    if p == start or p - start > _MAX_SECONDS_DIGITS or text[p] != _DOT:
        return -1
    start = p + 1
    micros, p = _decimal(text, start, j)
    if p - start != 6 or text[p] != _SPACE:
        return -1
    p += 1
    start = p
    while p < j and _hex_digit(text[p]) >= 0:
        p += 1
    n_hex = p - start
    if n_hex % 2 or n_hex > 16 or p != j - 1 or text[p] != _SPACE:
        return -1
    row = rows[k]
    row["time_s"] = seconds + micros * 1e-6
    row["id"] = ident
    row["dlc"] = n_hex // 2
    row["flags"] = EXTENDED if digits == 8 else 0
    for b in range(8):
        row["data"][b] = 0
    for b in range(n_hex // 2):
        row["data"][b] = _hex_digit(text[start + 2 * b]) * 16 + _hex_digit(text[start + 2 * b + 1])
    return 1


def parse_frames(text, size, rows, start, bus, direction):
    """The complete frames of ``text[:size]`` (raw-mode socketcand) into ``rows[start:]``, with
    ``bus`` and ``direction`` (kernel). Text between elements and elements that are no frame
    are skipped; it stops when ``rows`` is full, and moves what it has not parsed (an element
    not complete yet) to the start of ``text``. Returns (the rows filled up to, the bytes left
    at the start of ``text``, the malformed frame elements)."""
    k = start
    i = 0
    malformed = 0
    while k < rows.shape[0]:
        while i < size and text[i] != _LT:
            i += 1
        j = i + 1
        while j < size and text[j] != _GT:
            if text[j] == _LT:      # what came before was no complete element
                i = j
            j += 1
        if j >= size:
            break
        got = _parse_frame(text, i, j, rows, k)
        if got > 0:
            rows[k]["bus"] = bus
            rows[k]["direction"] = direction
            k += 1
        elif got < 0:
            malformed += 1
        i = j + 1
    i = min(i, size)
    rest = size - i
    for q in range(rest):
        text[q] = text[i + q]
    return k, rest, malformed


def _put(out, p, word) -> int:
    """``word`` (bytes) into ``out`` at ``p``; returns where it ends (kernel)."""
    for q in range(word.shape[0]):
        out[p + q] = word[q]
    return p + word.shape[0]


def _put_hex(out, p, value, digits) -> int:
    """``value`` as ``digits`` upper-case hex digits into ``out`` at ``p`` (kernel)."""
    for q in range(digits):
        out[p + digits - 1 - q] = _HEX_DIGITS[(value >> (4 * q)) & 0xF]
    return p + digits


def send_text(rows, n, out) -> int:
    """The socketcand ``< send ID DLC B0 … >`` elements of ``rows[:n]`` into ``out`` (kernel:
    ID 3 upper-case hex digits, 8 when extended; each data byte 2, space-separated); returns
    their length (``out`` holds at least ``n`` × :data:`_MAX_SEND` bytes)."""
    p = 0
    for k in range(n):
        row = rows[k]
        p = _put(out, p, _SEND_WORD)
        if row["flags"] & EXTENDED:
            p = _put_hex(out, p, np.int64(row["id"]) & MAX_EXTENDED_ID, 8)
        else:
            p = _put_hex(out, p, np.int64(row["id"]) & MAX_STANDARD_ID, 3)
        out[p] = _SPACE
        dlc = min(np.int64(row["dlc"]), 8)
        out[p + 1] = 48 + dlc
        out[p + 2] = _SPACE
        p += 3
        for b in range(dlc):
            if b:
                out[p] = _SPACE
                p += 1
            p = _put_hex(out, p, np.int64(row["data"][b]), 2)
        out[p] = _SPACE
        out[p + 1] = _GT
        p += 2
    return p


def _kernels():
    return jit.compiled_module(sys.modules[__name__])


class SocketcandClientBus(can.BusABC):
    """One socketcand channel (``channel``, e.g. "can0") on ``host``:``port``, raw mode."""

    def __init__(self, channel: Any = "can0", host: str = "127.0.0.1", port: int = 29536,
                 can_filters=None, **kwargs: Any):
        self.channel = str(channel)
        self.channel_info = f"cdmtool socketcand client on {self.channel}@{host}:{port}"
        try:
            self._socket = socket.create_connection((host, int(port)),
                                                    timeout=HANDSHAKE_TIMEOUT_S)
        except OSError as e:
            raise can.CanInitializationError(
                f"cannot connect to socketcand at {host}:{port}: {e.strerror or e}") from e
        self._socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buffer = b""          # the handshake's
        self._pending: list[tuple[float, int, bool, bytes]] = []
        self._text = np.zeros(_READ, dtype=np.uint8)    # the frames' text, read into
        self._text_view = memoryview(self._text)
        self._filled = 0
        self._rows = frame_rows(256)                     # drain()'s
        self._parse = _kernels().parse_frames
        self._parse(self._text, 0, self._rows, 0, 0, RX)   # compiled (or loaded) now
        self._send_text = _kernels().send_text
        self._sends = np.zeros(_MAX_SEND * _SENDS_AT_ONCE, dtype=np.uint8)   # send_rows' text
        self._sends_view = memoryview(self._sends)
        self._one = frame_rows(1)                                # send()'s frame, as a row
        self._send_text(self._one, 0, self._sends)              # compiled (or loaded) now
        #: frame elements that did not parse, since the bus opened
        self.malformed_frames = 0
        try:
            self._expect(b"< hi >")
            self._socket.sendall(f"< open {self.channel} >".encode("ascii"))
            self._expect(b"< ok >")
            self._socket.sendall(b"< rawmode >")
            self._expect(b"< ok >")
        except (OSError, can.CanError) as e:
            self._socket.close()
            if isinstance(e, can.CanError):
                raise
            raise can.CanInitializationError(f"socketcand handshake failed: {e}") from e
        self._socket.setblocking(False)
        leftover = self._buffer[:_READ]         # what came right after the handshake
        self._text[:len(leftover)] = np.frombuffer(leftover, dtype=np.uint8)
        self._filled = len(leftover)
        super().__init__(channel=self.channel, can_filters=can_filters, **kwargs)

    def _expect(self, reply: bytes) -> None:
        """Read the next ``< … >`` of the handshake; anything after it stays in the buffer."""
        end_time = time.monotonic() + HANDSHAKE_TIMEOUT_S
        while b">" not in self._buffer:
            if time.monotonic() > end_time:
                raise can.CanInitializationError(f"socketcand: no {reply.decode()} in time")
            chunk = self._socket.recv(4096)
            if not chunk:
                raise can.CanInitializationError("socketcand closed the connection")
            self._buffer += chunk
        end = self._buffer.index(b">") + 1
        got, self._buffer = self._buffer[:end].strip(), self._buffer[end:]
        if got != reply:
            raise can.CanInitializationError(
                f"socketcand on {self.channel}: expected {reply.decode()}, got "
                f"{got.decode(errors='replace')}")

    # -- the fast path -----------------------------------------------------------------------
    def drain_rows(self, rows: np.ndarray, start: int = 0, bus: int = 0) -> tuple[int, int]:
        """Every complete frame waiting, without blocking, into ``rows[start:]``
        (:data:`~cdmtool.formats.frames.FRAME_ROW`, ``bus`` their bus index): returns (the rows
        filled up to, the frame elements that did not parse). Stops when ``rows`` is full:
        call it again for the rest."""
        text, view, parse = self._text, self._text_view, self._parse
        k = start
        malformed = 0
        while True:
            free = _READ - self._filled
            got = -1        # nothing read (no room left: rows filled before the text parsed)
            if free:
                try:
                    got = self._socket.recv_into(view[self._filled:])
                except BlockingIOError:
                    got = -1
                except OSError as e:
                    raise can.CanOperationError(
                        f"socketcand receive on {self.channel}: {e}") from e
                if got == 0:
                    raise can.CanOperationError(f"socketcand closed {self.channel}")
            k, self._filled, bad = parse(text, self._filled + max(got, 0), rows, k, bus, RX)
            malformed += bad
            if self._filled == _READ and k < len(rows):   # a buffer's worth, no element end
                self._filled = 0
                malformed += 1
            if k == len(rows) or got < free:    # full, or nothing more waiting
                self.malformed_frames += malformed
                return k, malformed

    def drain(self) -> list[tuple[float, int, bool, bytes]]:
        """Every complete frame waiting, without blocking: (timestamp, ID, extended, data)."""
        frames = self._pending
        self._pending = []
        rows = self._rows
        while True:
            end, _ = self.drain_rows(rows)
            frames += [(float(r["time_s"]), int(r["id"]), bool(r["flags"] & EXTENDED),
                        bytes(r["data"][:r["dlc"]])) for r in rows[:end]]
            if end < len(rows):
                return frames

    # -- python-can's BusABC -----------------------------------------------------------------
    def _recv_internal(self, timeout: float | None):
        if not self._pending:
            self._pending = self.drain()
        if not self._pending and timeout != 0:
            import select

            select.select([self._socket], [], [], timeout)
            self._pending = self.drain()
        if not self._pending:
            return None, False
        stamp, ident, extended, data = self._pending.pop(0)
        return can.Message(timestamp=stamp, arbitration_id=ident, is_extended_id=extended,
                           data=data, dlc=len(data), is_rx=True, channel=self.channel), False

    def send_rows(self, rows: np.ndarray) -> None:
        """Send every frame of ``rows`` (:data:`~cdmtool.formats.frames.FRAME_ROW`), their text
        made by one compiled pass and written in one call per 8 frames: the 1 kHz loop's
        command frames."""
        for start in range(0, len(rows), _SENDS_AT_ONCE):
            batch = rows[start:start + _SENDS_AT_ONCE]
            self._write(self._sends_view[:self._send_text(batch, len(batch), self._sends)])

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        problem = put_message(self._one, 0, 0, TX, 0.0, msg.arbitration_id, msg.is_extended_id,
                              False, False, msg.data[:msg.dlc])
        if problem:
            raise can.CanOperationError(f"socketcand send on {self.channel}: {problem}")
        self.send_rows(self._one)

    def _write(self, text) -> None:
        try:
            self._socket.sendall(text)
        except BlockingIOError as e:
            raise can.CanOperationError(f"socketcand send on {self.channel}: the socket's "
                                        "buffer is full") from e
        except OSError as e:
            raise can.CanOperationError(f"socketcand send on {self.channel}: {e}") from e

    def shutdown(self) -> None:
        super().shutdown()
        self._socket.close()
