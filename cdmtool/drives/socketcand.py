"""A socketcand server on loopback: the emulated arm's buses for other processes.

python-can's ``socketcand`` interface is the client, so ``cdmtool stream``, ``python -m
can.logger -i socketcand …`` and ``python -m can.viewer`` talk to the emulated arm as to a
socketcand daemon in front of real buses. It speaks the part of the socketcand protocol
(linux-can/socketcand, doc/protocol.md) those clients use:

- on connect the server greets ``< hi >``; ``< open NAME >`` selects a channel (``< ok >``; an
  unknown name gets ``< error could not open bus >`` and the connection is closed, which
  python-can's client raises as a ``CanError``); ``< rawmode >`` → ``< ok >`` and from then on
  every frame on the channel arrives as ``< frame ID SECS.USECS DATA >`` (ID 3 hex digits,
  8 when extended; DATA as hex, no spaces); ``< bcmmode >`` stops that; ``< echo >`` echoes;
- ``< send ID DLC B0 … >`` puts a frame on the channel: the emulator's bus receives it and so
  does every other client in raw mode on that channel (a bus is shared; as on socketcan, the
  sender does not hear its own frame). A malformed or unknown command after the handshake is
  counted and dropped: an ``< error … >`` reply in raw mode would reach python-can's client as
  an error frame it cannot parse.

One thread serves every client (``selectors``); the emulator's side of each channel is a
:class:`ChannelBus`, a python-can bus whose ``send`` queues the frame's text and whose
:meth:`ChannelBus.flush` (called once per tick by the emulator) hands the tick's frames to the
server thread in one batch. It listens on 127.0.0.1 only.
"""

from __future__ import annotations

import collections
import dataclasses
import errno
import selectors
import socket
import threading
import time
from collections.abc import Callable, Sequence
from typing import Self

import can

from cdmtool.drives.busmap import DEFAULT_CHANNELS
from cdmtool.errors import BusError, InputError

#: the port socketcand listens on by default
DEFAULT_PORT = 29536
#: the only address served: the emulator is never reachable from another machine
LOOPBACK = "127.0.0.1"
#: after ``< ok >`` to ``< rawmode >``, frames start this much later (s): python-can's client
#: reads the ``< ok >`` with one recv() and wants it alone, not followed by frames
RAWMODE_GRACE_S = 0.05
#: a client that has not read this much of what it was sent is disconnected (a stopped viewer
#: must not grow the server's memory without bound): ≈ 10 s of three busy buses
MAX_BACKLOG_BYTES = 8 << 20
#: longest command a client may send (socketcand's own limit is about this)
MAX_COMMAND_BYTES = 4096
#: frames a channel keeps for a side that does not read them (the emulator not ticking, the
#: server not started): ≈ 10 s of one busy bus
MAX_QUEUED = 50_000
_MAX_NAME = 16


def frame_text(arbitration_id: int, extended: bool, timestamp: float, data: bytes) -> str:
    """One frame as socketcand sends it in raw mode: ``< frame 201 1765680000.123456
    1FFF00000000000 >``."""
    ident = f"{arbitration_id & 0x1FFFFFFF:08X}" if extended else f"{arbitration_id & 0x7FF:03X}"
    return f"< frame {ident} {timestamp:.6f} {bytes(data).hex().upper()} >"


def parse_send(tokens: Sequence[str]) -> tuple[int, bool, bytes] | None:
    """(ID, extended, data) of a ``send`` command's tokens ``send ID DLC B0 …``, or None when
    malformed (not hex, DLC above 8 or not the number of bytes, an ID out of range)."""
    if len(tokens) < 3:
        return None
    try:
        ident, dlc = int(tokens[1], 16), int(tokens[2], 16)
        data = bytes(int(t, 16) for t in tokens[3:])
    except ValueError:
        return None
    extended = len(tokens[1]) == 8
    if dlc > 8 or len(data) != dlc or ident > (0x1FFFFFFF if extended else 0x7FF):
        return None
    return ident, extended, data


@dataclasses.dataclass
class ServerStats:
    """What the server counted since it started."""

    clients_connected: int = 0
    #: frames clients sent (``< send >``) onto a channel
    frames_from_clients: int = 0
    #: frames written to clients (one per client that got it)
    frames_to_clients: int = 0
    #: commands dropped: malformed, unknown or out of place
    bad_commands: int = 0
    #: clients refused at ``< open >`` (unknown channel)
    refused_clients: int = 0
    #: clients disconnected for not reading (backlog above MAX_BACKLOG_BYTES)
    dropped_clients: int = 0

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


class ChannelBus(can.BusABC):
    """The emulator's end of one socketcand channel: ``recv`` gives the frames clients sent,
    ``send`` queues a frame for every client in raw mode, ``flush`` hands the queue over."""

    def __init__(self, server: SocketcandServer, name: str, **kwargs):
        self._server = server
        # bounded, as a CAN controller's buffers are: the oldest frames go first
        self._inbox: collections.deque[can.Message] = collections.deque(maxlen=MAX_QUEUED)
        self._outbox: collections.deque[tuple[int, bool, float, bytes]] = \
            collections.deque(maxlen=MAX_QUEUED)
        self._arrived = threading.Condition()
        self._closed = False
        super().__init__(channel=name, **kwargs)
        self.channel = name
        self.channel_info = f"socketcand server channel {name} on {LOOPBACK}:{server.port}"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Queue ``msg`` for the clients (sent at the next :meth:`flush`; the server thread
        formats it, off the emulator's tick)."""
        self._outbox.append((msg.arbitration_id, msg.is_extended_id,
                             msg.timestamp or time.time(), bytes(msg.data[:msg.dlc])))

    def flush(self) -> None:
        """Hand the queued frames to the server thread (one wake-up for a tick's frames)."""
        self._server._wake()

    def _deliver(self, msg: can.Message) -> None:
        self._inbox.append(msg)
        with self._arrived:
            self._arrived.notify()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        inbox = self._inbox
        if inbox:
            return inbox.popleft(), False
        if timeout == 0:
            return None, False
        with self._arrived:
            self._arrived.wait_for(lambda: inbox or self._closed, timeout)
        return (inbox.popleft() if inbox else None), False

    def shutdown(self) -> None:
        """Close the channel: a ``recv`` waiting on it returns at once."""
        with self._arrived:
            self._closed = True
            self._arrived.notify_all()
        super().shutdown()


class _Client:
    __slots__ = ("channel", "closing", "inbuf", "outbuf", "peer", "raw_from", "sock", "state",
                 "waiting")

    def __init__(self, sock: socket.socket, peer: object):
        self.sock, self.peer = sock, peer
        self.state = "nobus"            # → "bcm" after open, "raw" after rawmode
        self.channel = -1
        self.raw_from = 0.0             # monotonic time from which raw frames are sent
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.closing = False            # close once outbuf is written
        self.waiting = False            # registered for EVENT_WRITE (the socket was full)


def _check_channels(channels: Sequence[str]) -> tuple[str, ...]:
    names = tuple(channels)
    if not names:
        raise InputError("the socketcand server needs at least one channel")
    for name in names:
        if not isinstance(name, str) or not name or len(name) > _MAX_NAME \
                or any(ch.isspace() or ch in "<>" for ch in name):
            raise InputError(f"socketcand channel names are 1–{_MAX_NAME} characters without "
                             f"spaces or '<>' (got {name!r})")
    if len(set(names)) != len(names):
        raise InputError(f"socketcand channel names must differ (got {', '.join(names)})")
    return names


class SocketcandServer:
    """A socketcand server on 127.0.0.1:``port`` (0: any free port; see :attr:`port`) with one
    channel per name in ``channels``; :attr:`buses` are the emulator's ends, in that order.

    The port is bound when the server is made: a port in use is a :class:`BusError` before
    anything starts. :meth:`start` serves in a daemon thread; :meth:`close` (or ``with``)
    disconnects every client and shuts the buses down.
    """

    def __init__(self, channels: Sequence[str] = DEFAULT_CHANNELS, port: int = DEFAULT_PORT):
        self.channels = _check_channels(channels)
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise InputError(f"the port must be an integer 0–65535 (got {port!r})")
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            listener.bind((LOOPBACK, port))
            listener.listen(16)
        except OSError as e:
            listener.close()
            if e.errno == errno.EADDRINUSE:
                raise BusError(f"port {port} on {LOOPBACK} is in use (another `cdmtool sim "
                               "serve` or a socketcand daemon?): choose another port") from None
            raise BusError(f"cannot listen on {LOOPBACK}:{port}: {e.strerror or e}") from None
        listener.setblocking(False)
        self._listener = listener
        self.port: int = listener.getsockname()[1]
        self.stats = ServerStats()
        #: called on the server's thread with the number of clients connected, as each
        #: connects (``sim serve``'s reset of the arm for a new client)
        self.on_connect: Callable[[int], None] | None = None
        self._index = {name: i for i, name in enumerate(self.channels)}
        self.buses = [ChannelBus(self, name) for name in self.channels]
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._woken = False
        self._stopping = False
        self._selector = selectors.DefaultSelector()
        self._selector.register(listener, selectors.EVENT_READ, None)
        self._selector.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._clients: dict[socket.socket, _Client] = {}
        self._thread: threading.Thread | None = None
        #: the exception that ended the server thread, if one did (a bug)
        self.error: BaseException | None = None

    @property
    def address(self) -> tuple[str, int]:
        return LOOPBACK, self.port

    @property
    def clients(self) -> int:
        """Clients connected now."""
        return len(self._clients)

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._serve, name="socketcand-server",
                                            daemon=True)
            self._thread.start()

    def close(self) -> None:
        """Stop serving, disconnect every client, shut the buses down (idempotent)."""
        self._stopping = True
        self._wake(force=True)
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5)
        for client in list(self._clients.values()):
            self._drop(client)
        for sock in (self._listener, self._wake_r, self._wake_w):
            sock.close()
        self._selector.close()
        for bus in self.buses:
            bus.shutdown()
            with bus._arrived:
                bus._arrived.notify_all()

    # -- the server thread --------------------------------------------------------------

    def _wake(self, force: bool = False) -> None:
        if self._woken and not force:
            return
        self._woken = True
        try:
            self._wake_w.send(b"\0")
        except (BlockingIOError, OSError):
            pass  # already a byte waiting, or closing

    @property
    def running(self) -> bool:
        """Whether the server thread is serving (False before :meth:`start`, after
        :meth:`close`, or if it failed: see :attr:`error`)."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def thread_id(self) -> int:
        """The OS's ID of the server thread (for its scheduling), 0 before :meth:`start`."""
        return 0 if self._thread is None else self._thread.native_id or 0

    def _serve(self) -> None:
        try:
            self._serve_forever()
        except Exception as e:  # noqa: BLE001 (kept for the owner: a bug, not the clients')
            self.error = e
            for client in list(self._clients.values()):
                self._drop(client)

    def _serve_forever(self) -> None:
        select = self._selector.select
        while not self._stopping:
            for key, mask in select(0.5):
                if key.data is None:
                    self._accept()
                elif key.data == "wake":
                    try:
                        while self._wake_r.recv(4096):
                            pass
                    except (BlockingIOError, OSError):
                        pass
                else:
                    client = key.data
                    if mask & selectors.EVENT_READ and not client.closing:
                        self._read(client)
            self._woken = False
            self._distribute()
            self._write_all()

    def _accept(self) -> None:
        while True:
            try:
                sock, peer = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(sock, peer)
            self._clients[sock] = client
            self._selector.register(sock, selectors.EVENT_READ, client)
            self.stats.clients_connected += 1
            if self.on_connect is not None:
                self.on_connect(len(self._clients))
            client.outbuf += b"< hi >"

    def _distribute(self) -> None:
        """The emulator's queued frames of each channel to every client in raw mode on it."""
        now = time.monotonic()
        for i, bus in enumerate(self.buses):
            box = bus._outbox
            if not box:
                continue
            clients = [c for c in self._clients.values()
                       if c.channel == i and c.state == "raw" and c.raw_from <= now]
            if not clients:  # a bus nobody listens to: the frames are gone, as on CAN
                box.clear()
                continue
            lines = []
            while box:
                lines.append(frame_text(*box.popleft()))
            blob = "".join(lines).encode("ascii")
            for client in clients:
                client.outbuf += blob
            self.stats.frames_to_clients += len(lines) * len(clients)

    def _write_all(self) -> None:
        for client in list(self._clients.values()):
            if client.outbuf:
                self._write(client)
            elif client.closing:
                self._drop(client)

    def _write(self, client: _Client) -> None:
        try:
            n = client.sock.send(client.outbuf)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            self._drop(client)
            return
        del client.outbuf[:n]
        if client.closing and not client.outbuf:
            self._drop(client)
        elif len(client.outbuf) > MAX_BACKLOG_BYTES:
            self.stats.dropped_clients += 1
            self._drop(client)
        elif client.waiting != bool(client.outbuf):
            client.waiting = bool(client.outbuf)
            events = selectors.EVENT_READ | (selectors.EVENT_WRITE if client.waiting else 0)
            self._selector.modify(client.sock, events, client)

    def _drop(self, client: _Client) -> None:
        if self._clients.pop(client.sock, None) is None:
            return
        try:
            self._selector.unregister(client.sock)
        except (KeyError, ValueError):
            pass
        client.sock.close()

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop(client)
            return
        buf = client.inbuf
        buf += data
        pos = 0
        while not client.closing:
            start = buf.find(b"<", pos)
            if start < 0:
                pos = len(buf)
                break
            end = buf.find(b">", start)
            if end < 0:
                pos = start
                if len(buf) - start > MAX_COMMAND_BYTES:
                    self.stats.bad_commands += 1
                    pos = len(buf)
                break
            self._command(client, buf[start + 1:end].decode("ascii", "replace").split())
            pos = end + 1
        del buf[:pos]

    def _reply(self, client: _Client, text: str) -> None:
        client.outbuf += text.encode("ascii")

    def _command(self, client: _Client, tokens: list[str]) -> None:
        word = tokens[0] if tokens else ""
        if client.state == "nobus":
            if word == "open" and len(tokens) == 2 and tokens[1] in self._index:
                client.channel = self._index[tokens[1]]
                client.state = "bcm"
                self._reply(client, "< ok >")
            elif word == "open":
                self.stats.refused_clients += 1
                self._reply(client, "< error could not open bus >")
                client.closing = True
            else:
                self.stats.bad_commands += 1
                self._reply(client, "< error unknown command >")
        elif word == "send":
            self._send(client, tokens)
        elif word == "echo":
            self._reply(client, "< echo >")
        elif word == "rawmode" and client.state == "bcm":
            client.state = "raw"
            client.raw_from = time.monotonic() + RAWMODE_GRACE_S
            self._reply(client, "< ok >")
        elif word == "bcmmode" and client.state == "raw":
            client.state = "bcm"
            self._reply(client, "< ok >")
        else:
            self.stats.bad_commands += 1

    def _send(self, sender: _Client, tokens: list[str]) -> None:
        frame = parse_send(tokens)
        if frame is None:
            self.stats.bad_commands += 1
            return
        ident, extended, data = frame
        now = time.time()
        bus = self.buses[sender.channel]
        bus._deliver(can.Message(timestamp=now, arbitration_id=ident, is_extended_id=extended,
                                 dlc=len(data), data=data, channel=bus.channel, is_rx=True))
        self.stats.frames_from_clients += 1
        text = None
        ready = time.monotonic()
        for client in self._clients.values():
            if client is not sender and client.channel == sender.channel \
                    and client.state == "raw" and client.raw_from <= ready:
                if text is None:
                    text = frame_text(ident, extended, now, data).encode("ascii")
                client.outbuf += text
                self.stats.frames_to_clients += 1
