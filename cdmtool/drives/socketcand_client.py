"""A socketcand client for the 1 kHz loop: python-can interface ``cdmtool_socketcand``.

The same protocol as python-can's own ``socketcand`` interface (linux-can/socketcand,
doc/protocol.md; the server is :mod:`cdmtool.drives.socketcand`): ``< hi >``, ``< open CH >``,
``< rawmode >``, frames in as ``< frame ID SECS.USECS DATA >`` and out as ``< send ID DLC B0 …
>``. The difference is the cost per frame. python-can's client parses one frame per ``recv()``
call, with a ``select()`` each time its buffer is empty — about 15 µs a frame measured here, so
the 15 frames of a 1 ms tick on three buses cost ~250 µs. :meth:`SocketcandClientBus.drain`
reads everything waiting with one non-blocking ``recv`` and parses all complete frames with
one regular expression: a few µs a frame. :class:`~cdmtool.drives.link.ArmLink` uses
``drain()`` where a bus has it and ``recv(0)`` otherwise, so any python-can bus still works.

Registered with python-can (entry point ``can.interface``), so that ``--interface
cdmtool_socketcand`` or python-can's own config select it like any interface; ``stream --sim``
uses it to reach its ``sim serve`` child.
"""

from __future__ import annotations

import re
import socket
import time
from typing import Any

import can

#: one frame in raw mode: ID, timestamp, data
_FRAME = re.compile(rb"< frame ([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8}) (\d+)\.(\d{6}) ([0-9A-Fa-f]*) >")
#: how long the handshake may take (s)
HANDSHAKE_TIMEOUT_S = 5.0
_READ = 1 << 16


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
        self._buffer = b""
        self._pending: list[tuple[float, int, bool, bytes]] = []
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
    def drain(self) -> list[tuple[float, int, bool, bytes]]:
        """Every complete frame waiting, without blocking: (timestamp, ID, extended, data)."""
        frames = self._pending
        self._pending = []
        try:
            while True:
                chunk = self._socket.recv(_READ)
                if not chunk:
                    raise can.CanOperationError(f"socketcand closed {self.channel}")
                self._buffer += chunk
                if len(chunk) < _READ:
                    break
        except BlockingIOError:
            pass
        except OSError as e:
            raise can.CanOperationError(f"socketcand receive on {self.channel}: {e}") from e
        buffer = self._buffer
        cut = buffer.rfind(b">") + 1
        if cut:
            for ident, secs, usecs, data in _FRAME.findall(buffer, 0, cut):
                frames.append((int(secs) + int(usecs) * 1e-6, int(ident, 16), len(ident) == 8,
                               bytes.fromhex(data.decode("ascii"))))
            self._buffer = buffer[cut:]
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

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else \
            f"{msg.arbitration_id:03X}"
        data = bytes(msg.data[:msg.dlc])
        text = f"< send {ident} {len(data)} {' '.join(f'{b:02X}' for b in data)} >"
        try:
            self._socket.sendall(text.encode("ascii"))
        except BlockingIOError as e:
            raise can.CanOperationError(f"socketcand send on {self.channel}: the socket's "
                                        "buffer is full") from e
        except OSError as e:
            raise can.CanOperationError(f"socketcand send on {self.channel}: {e}") from e

    def shutdown(self) -> None:
        super().shutdown()
        self._socket.close()
