"""The host's side of the arm on CAN: the 12 C610s and the tension sensors behind their buses.

:class:`ArmLink` drains every bus without blocking (:meth:`~ArmLink.poll`), keeps each motor's
latest feedback (rotor angle, rpm, torque current; the time the host received it and the
frame's own timestamp) and each cable's latest tension, and sends one int16 current per motor
in the command frames its bus needs (0x200 for ESC IDs 1–4, 0x1FF for 5–8; DESIGN §2). Every
frame in and out can be handed to ``on_frame`` (the run log's ``/can/rx`` and ``/can/tx``).

Sending is serialized by :attr:`~ArmLink.send_lock`, which the stream's watchdog takes too; no
current is ever put on a periodic (kernel) send task: if the process hangs, nothing keeps
sending the last current.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence

import can
import numpy as np

from cdmtool.drives import c610, tension
from cdmtool.drives.busmap import BusMap
from cdmtool.errors import BusError

#: direction names handed to ``on_frame`` (the run log's /can/rx and /can/tx)
RX, TX = "rx", "tx"
_unpack_feedback = c610.unpack_feedback


class ArmLink:
    """The motors and sensors of ``n`` cables on ``buses`` (see the module doc).

    ``busmap``: where each cable's motor is (validated); ``buses``: one python-can bus per
    bus index of the map; ``tension_dbc``: a lab's own tension-sensor layout (default the
    shipped one, decoded with the fast codec); ``on_frame(direction, time_s, bus, arbitration_id, data)``: called
    for every frame received and sent (``direction`` "rx" or "tx"; ``time_s``: the frame's
    timestamp, or the host's wall time for a sent frame; seconds since the epoch).
    """

    def __init__(self, buses: Sequence[can.BusABC], busmap: BusMap, *,
                 on_frame: Callable[[str, float, int, int, bytes], None] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 tension_dbc: tension.TensionDbc | None = None):
        if len(buses) != busmap.n_buses:
            raise ValueError(f"{len(buses)} buses for a map of {busmap.n_buses}")
        self.buses = list(buses)
        self.busmap = busmap
        self.n = busmap.n_cables
        self.on_frame = on_frame
        #: a lab's own tension DBC (``bus.tension_dbc``), or None for the shipped layout
        self.tension_dbc = tension_dbc
        #: called with (cable index, angle, rpm, frame time) for a feedback frame that a newer
        #: one of the same motor replaces within one poll: the stream unwraps it, so that
        #: every frame is unwrapped, not only each tick's latest
        self.on_feedback: Callable[[int, int, int, float], object] | None = None
        self._fresh = [False] * self.n
        self._now = 0.0
        self.clock = clock
        self._drains = [getattr(bus, "drain", None) for bus in self.buses]
        self.send_lock = threading.Lock()
        # (bus, ESC ID) → cable index, −1 where no cable is mapped
        self._cable_at = busmap.table - 1
        # (bus, tension frame k) → whether frame k is sent on that bus
        self.n_tension_frames = tension.n_tension_frames(self.n)
        self._tension_on = np.zeros((busmap.n_buses, self.n_tension_frames), dtype=bool)
        for bus in range(busmap.n_buses):
            for frame in busmap.tension_frames(bus):
                self._tension_on[bus, frame.index] = True
        # the command frames: (bus, arbitration ID, the cable index in each of the 4 slots)
        self.command_frames: list[tuple[int, int, tuple[int, ...]]] = [
            (bus, frame.arbitration_id, tuple(c - 1 for c in frame.cables))
            for bus in range(busmap.n_buses) for frame in busmap.command_frames(bus)]
        self._messages = [can.Message(arbitration_id=frame_id, is_extended_id=False,
                                      data=bytes(8), dlc=8)
                          for _, frame_id, _ in self.command_frames]
        self._slot_counts = [0, 0, 0, 0]
        self.angle = np.zeros(self.n, dtype=np.int64)
        self.rpm = np.zeros(self.n, dtype=np.int64)
        self.current = np.zeros(self.n, dtype=np.int64)
        #: the frame's own timestamp (s, the sender's clock) and the host's clock at receipt
        self.frame_time = np.full(self.n, np.nan)
        self.received_at = np.full(self.n, np.nan)
        self.tension = np.full(self.n, np.nan)
        self.tension_received_at = np.full(self.n, np.nan)
        self.frames_in = 0
        self.frames_out = 0
        self.unknown_frames = 0
        self.error_frames = 0

    # -- receiving ---------------------------------------------------------------------------
    def poll(self) -> int:
        """Read every frame waiting on every bus, without blocking; returns how many. A bus
        with a ``drain()`` (cdmtool's socketcand client) gives them all at once; any other
        python-can bus is read with ``recv(0)`` until it has none."""
        count = 0
        fresh = self._fresh
        for c in range(self.n):
            fresh[c] = False
        self._now = self.clock()
        for bus_index, bus in enumerate(self.buses):
            drain = self._drains[bus_index]
            try:
                if drain is not None:
                    for stamp, ident, extended, data in drain():
                        self._receive(bus_index, stamp, ident, extended, False, data)
                        count += 1
                    continue
                while True:
                    msg = bus.recv(0.0)
                    if msg is None:
                        break
                    count += 1
                    self._receive(bus_index, msg.timestamp, msg.arbitration_id,
                                  msg.is_extended_id, msg.is_error_frame, msg.data)
            except can.CanError as e:
                raise BusError(f"bus {bus_index} ({bus.channel_info}): receive failed: "
                               f"{e}") from None
        self.frames_in += count
        return count

    def _receive(self, bus: int, stamp: float, arbitration_id: int, extended: bool,
                 error: bool, data) -> None:
        now = self._now
        if self.on_frame is not None:
            self.on_frame(RX, stamp, bus, arbitration_id, bytes(data))
        if error:
            self.error_frames += 1
            return
        if extended or len(data) != 8:
            self.unknown_frames += 1
            return
        if c610.is_feedback(arbitration_id):
            c = self._cable_at[bus, arbitration_id - c610.FEEDBACK_BASE]
            if c < 0:
                self.unknown_frames += 1
                return
            angle, rpm, current = _unpack_feedback(data)
            if self._fresh[c] and self.on_feedback is not None:
                # a second frame of this motor before the tick: the one it replaces is
                # unwrapped first (the tick unwraps the latest)
                self.on_feedback(c, int(self.angle[c]), int(self.rpm[c]),
                                 float(self.frame_time[c]))
            self._fresh[c] = True
            self.angle[c] = angle
            self.rpm[c] = rpm
            self.current[c] = current
            self.frame_time[c] = stamp
            self.received_at[c] = now
            return
        if self.tension_dbc is not None:
            carried = self.tension_dbc.decode(arbitration_id, data)
            if carried is None:
                self.unknown_frames += 1
                return
            for c, value in carried:
                self.tension[c] = value
                self.tension_received_at[c] = now
            return
        k = arbitration_id - tension.TENSION_BASE
        if 0 <= k < self.n_tension_frames and self._tension_on[bus, k]:
            values = tension.decode_tensions(data)
            first = tension.CABLES_PER_FRAME * k
            last = min(first + tension.CABLES_PER_FRAME, self.n)
            self.tension[first:last] = values[:last - first]
            self.tension_received_at[first:last] = now
            return
        self.unknown_frames += 1

    def feedback_age(self, now: float | None = None) -> np.ndarray:
        """Seconds since each motor's last feedback frame (inf if none yet)."""
        now = self.clock() if now is None else now
        return np.where(np.isfinite(self.received_at), now - self.received_at, np.inf)

    def tension_age(self, now: float | None = None) -> np.ndarray:
        now = self.clock() if now is None else now
        return np.where(np.isfinite(self.tension_received_at), now - self.tension_received_at,
                        np.inf)

    def describe(self, c: int) -> str:
        """``cable 05 (bus 1 can1, ESC 1, feedback 0x201)`` for cable index c."""
        bus, esc = self.busmap.bus_of(c + 1), self.busmap.esc_of(c + 1)
        return (f"cable {c + 1:02d} (bus {bus} {self.busmap.channels[bus]}, ESC {esc}, "
                f"feedback 0x{c610.FEEDBACK_BASE + esc:03X})")

    def wait_for_feedback(self, timeout_s: float, poll_s: float = 1e-3) -> list[int]:
        """Poll until every motor has sent feedback and every cable a tension, or the timeout;
        returns the cables still silent (their feedback or their tension)."""
        end = self.clock() + timeout_s
        while True:
            self.poll()
            silent = [c for c in range(self.n)
                      if not (np.isfinite(self.received_at[c])
                              and np.isfinite(self.tension_received_at[c]))]
            if not silent or self.clock() >= end:
                return silent
            time.sleep(poll_s)

    # -- sending -----------------------------------------------------------------------------
    def send_currents(self, counts: np.ndarray) -> None:
        """One int16 current per motor (C610 counts, 10000 = 10 A), in the frames the map
        needs. Raises BusError when a bus refuses a frame."""
        slot_counts = self._slot_counts
        values = counts.tolist()
        with self.send_lock:
            for (bus, frame_id, slots), msg in zip(self.command_frames, self._messages):
                for i, c in enumerate(slots):
                    slot_counts[i] = values[c] if c >= 0 else 0
                msg.data = bytearray(c610.encode_command(slot_counts))
                self._send(bus, msg)

    def send_zero(self, lock_timeout: float = -1) -> None:
        """Zero current to every motor (the screws self-lock: the safe state). Every frame is
        tried even when one fails; the first failure is raised after. ``lock_timeout`` (s):
        how long to wait for a send in progress on another thread (the watchdog's stop does
        not wait long for a loop that hangs inside a send; it sends anyway)."""
        zeros = bytearray(8)
        locked = self.send_lock.acquire(timeout=lock_timeout)
        failure: BusError | None = None
        try:
            for (bus, _, _), msg in zip(self.command_frames, self._messages):
                msg.data = zeros
                try:
                    self._send(bus, msg)
                except BusError as e:
                    failure = failure or e
        finally:
            if locked:
                self.send_lock.release()
        if failure is not None:
            raise failure

    def _send(self, bus: int, msg: can.Message) -> None:
        try:
            self.buses[bus].send(msg, timeout=0.005)
        except (can.CanError, OSError) as e:
            raise BusError(f"bus {bus} ({self.buses[bus].channel_info}): send of "
                           f"0x{msg.arbitration_id:03X} failed: {e}") from None
        self.frames_out += 1
        if self.on_frame is not None:
            self.on_frame(TX, time.time(), bus, msg.arbitration_id, bytes(msg.data))
