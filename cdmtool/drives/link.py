"""The host's side of the arm on CAN: the 12 C610s and the tension sensors behind their buses.

:class:`ArmLink` drains every bus without blocking (:meth:`~ArmLink.poll`), keeps each motor's
latest feedback (rotor angle, rpm, torque current; the time the host received it and the
frame's own timestamp) and each cable's latest tension, and sends one int16 current per motor
in the command frames its bus needs (0x200 for ESC IDs 1–4, 0x1FF for 5–8; DESIGN §2). Every
frame in and out can be handed to ``on_frames`` (the run log's ``/can/rx`` and ``/can/tx``).

A poll's frames are rows of one preallocated array (:data:`~cdmtool.formats.frames.FRAME_ROW`),
decoded and filed by one compiled kernel (:func:`receive_frames`): a bus with ``drain_rows``
(cdmtool's socketcand client) parses straight into them; any other python-can bus is read
with ``recv(0)``, one row per message.

Sending is serialized by :attr:`~ArmLink.send_lock`, which the stream's watchdog takes too; no
current is ever put on a periodic (kernel) send task: if the process hangs, nothing keeps
sending the last current.
"""

from __future__ import annotations

import collections
import sys
import threading
import time
from collections.abc import Callable, Sequence

import can
import numpy as np

from cdmtool import interrupts
from cdmtool.drives import c610, tension
from cdmtool.drives.busmap import BusMap
from cdmtool.drives.c610 import (
    COMMAND_ID_HIGH,
    COMMAND_ID_LOW,
    FEEDBACK_BASE,
    GM6020_COMMAND_ID_HIGH,
    GM6020_ONLY_FEEDBACK,
    feedback_fields,
)
from cdmtool.formats.frames import ERROR, EXTENDED, REMOTE, RX, TX, frame_rows, put_message
from cdmtool.drives.tension import CABLES_PER_FRAME, TENSION_BASE, tension_field
from cdmtool.drives.unwrap import RotorUnwrapper, unwrap_motor
from cdmtool.errors import BusError
from cdmtool import jit

#: the kernels of this module (compiled by :func:`cdmtool.jit.compiled_module`)
KERNELS = ("receive_frames",)
#: :func:`receive_frames`' ``modes``: decode the shipped tension layout; unwrap the frames a
#: newer one replaces
DECODE_TENSION, UNWRAP = 1, 2
#: rows of one poll's batch: a bus with more waiting is read again after these are filed
POLL_ROWS = 1024
#: command frames this host sent that an echo may still come back for (a bus that echoes
#: sent frames: python-can's ``receive_own_messages``, a socketcand ``< echo >``): ≈ 85 ms of
#: three buses' frames at 1 kHz
ECHO_RING = 256


def receive_frames(rows, n, routes, modes, feedback, times, unwrap_ints, unwrap_floats, period,
                   others):
    """File ``rows[:n]`` (kernel): each feedback frame's angle, rpm and current
    (``feedback`` rows 0–2) of the cable ``cable_at[bus, ESC ID]`` (``routes[:, :9]``), with
    its own time and the host's clock when its bus was read, ``read_at[bus]`` (``times``
    rows 0, 1; ``read_at``: row 4); each tension frame of the shipped layout (``modes`` &
    :data:`DECODE_TENSION`) where ``tension_on[bus, frame]`` (``routes[:, 9:]``), with
    ``read_at[bus]`` (``times`` rows 2, 3).
    A motor's frame that a newer one replaces since the poll began (``feedback`` row 3 set) is
    unwrapped first (``modes`` & :data:`UNWRAP`: with a
    :class:`~cdmtool.drives.unwrap.RotorUnwrapper`'s ``ints`` and ``floats``), so that every
    frame is unwrapped. Frames that are neither (any length, standard or extended ID), without
    :data:`DECODE_TENSION`, are listed in ``others`` for the caller (a lab's own tension
    layout; ``others`` as long as ``rows``); so are, always, the command frames (0x200, 0x1FF,
    the GM6020's 0x2FF: this host's own, echoed, or another host's) and the feedback only a
    GM6020 sends (0x209–0x20B), for :meth:`ArmLink.receive_rows` to tell apart. Rows of a bus
    ``cable_at`` has no row for, and remote frames, are unknown. Returns (unknown frames,
    error frames, frames listed in ``others``). Few arguments: each costs its call 30–60 ns
    (a tick's 12 frames take ~50 ns to file)."""
    angle, rpm, current, fresh = feedback[0], feedback[1], feedback[2], feedback[3]
    frame_time, received_at = times[0], times[1]
    tension_n, tension_received_at = times[2], times[3]
    read_at = times[4]
    cable_at, tension_on = routes[:, :9], routes[:, 9:]
    decode_tension, unwrap = modes & DECODE_TENSION, modes & UNWRAP
    counts, frames = unwrap_ints[0], unwrap_ints[1:]
    last_time, last_rpm = unwrap_floats[0], unwrap_floats[1]
    unknown = 0
    errors = 0
    n_others = 0
    n_frames = tension_on.shape[1]
    n_cables = angle.shape[0]
    for r in range(n):
        row = rows[r]
        flags = row["flags"]
        if flags & ERROR:
            errors += 1
            continue
        bus = np.int64(row["bus"])
        if flags & REMOTE or bus >= cable_at.shape[0]:
            unknown += 1
            continue
        ident = np.int64(row["id"])
        if not flags & EXTENDED and (ident == COMMAND_ID_LOW or ident == COMMAND_ID_HIGH
                                     or ident == GM6020_COMMAND_ID_HIGH
                                     or GM6020_ONLY_FEEDBACK[0] <= ident
                                     <= GM6020_ONLY_FEEDBACK[-1]):
            others[n_others] = r     # a command (ours echoed, or another host's), a GM6020
            n_others += 1
            continue
        if flags & EXTENDED or row["dlc"] != 8:   # no C610's, no shipped sensor's; a lab's?
            if decode_tension:
                unknown += 1
            else:
                others[n_others] = r
                n_others += 1
            continue
        esc = ident - FEEDBACK_BASE
        if 1 <= esc <= 8:
            c = cable_at[bus, esc]
            if c < 0:
                unknown += 1
                continue
            if fresh[c] and unwrap:
                unwrap_motor(counts, last_time, last_rpm, frames, c, angle[c], rpm[c],
                             frame_time[c], period)
            a, v, i = feedback_fields(row["data"])
            fresh[c] = 1
            angle[c] = a
            rpm[c] = v
            current[c] = i
            frame_time[c] = row["time_s"]
            received_at[c] = read_at[bus]
            continue
        if not decode_tension:
            others[n_others] = r
            n_others += 1
            continue
        k = ident - TENSION_BASE
        if 0 <= k < n_frames and tension_on[bus, k]:
            first = CABLES_PER_FRAME * k
            for slot in range(min(CABLES_PER_FRAME, n_cables - first)):
                tension_n[first + slot] = tension_field(row["data"], slot)
                tension_received_at[first + slot] = read_at[bus]
            continue
        unknown += 1
    return unknown, errors, n_others


def _kernels():
    return jit.compiled_module(sys.modules[__name__])


class ArmLink:
    """The motors and sensors of ``n`` cables on ``buses`` (see the module doc).

    ``busmap``: where each cable's motor is (validated); ``buses``: one python-can bus per
    bus index of the map; ``tension_dbc``: a lab's own tension-sensor layout (default the
    shipped one, decoded with the compiled codec); ``on_frames(rows)``: called with the
    frames of each bus's read and of each send as :data:`~cdmtool.formats.frames.FRAME_ROW`
    rows (``direction`` RX or TX; ``time_s``: the frame's timestamp, or the host's wall time
    for a sent frame; seconds since the epoch), a view valid during the call only.
    """

    def __init__(self, buses: Sequence[can.BusABC], busmap: BusMap, *,
                 on_frames: Callable[[np.ndarray], None] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 tension_dbc: tension.TensionDbc | None = None):
        if len(buses) != busmap.n_buses:
            raise ValueError(f"{len(buses)} buses for a map of {busmap.n_buses}")
        self.buses = list(buses)
        self.busmap = busmap
        self.n = busmap.n_cables
        self.on_frames = on_frames
        #: a lab's own tension DBC (``bus.tension_dbc``), or None for the shipped layout
        self.tension_dbc = tension_dbc
        #: a feedback frame that a newer one of the same motor replaces within one poll is
        #: unwrapped by this (the stream's), so that every frame is unwrapped, not only each
        #: tick's latest; None: not unwrapped
        self.unwrapper: RotorUnwrapper | None = None
        self._no_unwrapper = RotorUnwrapper(self.n)
        self.clock = clock
        self._drain_rows = [getattr(bus, "drain_rows", None) for bus in self.buses]
        self._rows = frame_rows(POLL_ROWS)
        self._others = np.zeros(POLL_ROWS, dtype=np.int64)
        self._receive_frames = _kernels().receive_frames
        self.send_lock = threading.Lock()
        self.n_tension_frames = tension.n_tension_frames(self.n)
        # where each frame goes, as the compiled receive takes it: (bus, ESC ID) → the cable
        # index, −1 where no cable is mapped (columns 0–8); (bus, tension frame k) → 1 where
        # frame k is sent on that bus (columns 9…)
        self._routes = np.zeros((busmap.n_buses, 9 + self.n_tension_frames), dtype=np.int64)
        self._routes[:, :9] = busmap.table - 1
        for bus in range(busmap.n_buses):
            for frame in busmap.tension_frames(bus):
                self._routes[bus, 9 + frame.index] = 1
        # the command frames: (bus, arbitration ID, the cable index in each of the 4 slots)
        self.command_frames: list[tuple[int, int, tuple[int, ...]]] = [
            (bus, frame.arbitration_id, tuple(c - 1 for c in frame.cables))
            for bus in range(busmap.n_buses) for frame in busmap.command_frames(bus)]
        # another host on the bus (DESIGN §2): what this host sent, to tell its own command
        # frames coming back (a bus that echoes) from another host's: each sent frame is
        # matched by at most one echo, within the last ECHO_RING frames sent
        self._echo_ring: list[tuple[int, int, bytes] | None] = [None] * ECHO_RING
        self._echo_pending: dict[tuple[int, int, bytes], collections.deque] = {}
        self._echo_next = 0
        self._our_commands = {(bus, frame_id): slots
                              for bus, frame_id, slots in self.command_frames}
        #: this host's own command frames that came back (echoes)
        self.echoed_frames = 0
        #: command frames no send of this host accounts for, per (bus, arbitration ID)
        self.foreign_seen: dict[tuple[int, int], int] = {}
        #: the buses on which a GM6020's own frames were seen (0x2FF, feedback 0x209–0x20B)
        self.gm6020_buses: set[int] = set()
        #: why another host's frame is a fault ("" until a foreign command frame addresses an
        #: ESC of this link's map): the first such frame, described
        self.foreign_command = ""
        self._messages = [can.Message(arbitration_id=frame_id, is_extended_id=False,
                                      data=bytes(8), dlc=8)
                          for _, frame_id, _ in self.command_frames]
        # the command frames as rows (their payloads filled by one compiled pass; what
        # on_frames is handed), each bus's a run of them: (bus, first row, end)
        self._sent = frame_rows(len(self.command_frames))
        for k, (bus, frame_id, _) in enumerate(self.command_frames):
            self._sent[k] = (0.0, frame_id, bus, TX, 8, 0, (0,) * 8)
        #: each command row's (bus, id), which never change: the start of its echo's key
        self._sent_heads = [(int(bus), int(frame_id)) for bus, frame_id, _ in self.command_frames]
        self._slots = np.array([slots for _, _, slots in self.command_frames],
                               dtype=np.int64).reshape(-1, 4)
        self._bus_rows: list[tuple[int, int, int]] = []
        for k, (bus, _, _) in enumerate(self.command_frames):   # in bus order
            if self._bus_rows and self._bus_rows[-1][0] == bus:
                self._bus_rows[-1] = (bus, self._bus_rows[-1][1], k + 1)
            else:
                self._bus_rows.append((bus, k, k + 1))
        self._send_rows = [getattr(bus, "send_rows", None) for bus in self.buses]
        self._command_payloads = jit.compiled_module(c610).command_payloads
        # the loop's own currents are int16 (ClosedLoop.command): compiled (or loaded) for
        # them now, not on the loop's first tick
        self._no_current = np.zeros(self.n, dtype=np.int16)
        self._command_payloads(self._no_current, self._slots, self._sent, 0.0)
        # each motor's latest angle, rpm, current and whether it came since the poll began
        # (``fresh``, 1 or 0: the loop polls once a tick, so whether the tick measured it);
        # the times and tensions: rows of two arrays, which the compiled receive takes whole
        self._feedback = np.zeros((4, self.n), dtype=np.int64)
        self._times = np.full((5, max(self.n, busmap.n_buses)), np.nan)
        self.angle, self.rpm, self.current, self.fresh = self._feedback
        #: the frame's own timestamp (s, the sender's clock) and the host's clock at receipt
        n = self.n
        self.frame_time, self.received_at = self._times[0, :n], self._times[1, :n]
        self.tension, self.tension_received_at = self._times[2, :n], self._times[3, :n]
        self.frames_in = 0
        self.frames_out = 0
        self.unknown_frames = 0
        self.error_frames = 0
        # the host's clock when each bus was last read: what a frame read then is stamped with
        self._read_at = self._times[4, :busmap.n_buses]
        self._read_at[:] = 0.0
        self._file(self._rows, 0)   # compiled (or loaded) now, not in the loop

    # -- receiving ---------------------------------------------------------------------------
    def poll(self) -> int:
        """Read every frame waiting on every bus, without blocking, and file them (see the
        module doc): the buses' frames in one batch of rows, filed when it is full and at the
        end, each stamped with the host's clock when its bus was read (not when the poll
        began: a poll the OS holds up half way has still read fresh frames after it). Returns
        how many."""
        self.fresh[:] = 0
        read_at, clock = self._read_at, self.clock
        end = 0
        count = 0
        for bus_index, bus in enumerate(self.buses):
            drain_rows = self._drain_rows[bus_index]
            try:
                while True:
                    if drain_rows is not None:
                        end, malformed = drain_rows(self._rows, end, bus_index)
                        self.unknown_frames += malformed
                    else:
                        end = self._read_messages(bus, bus_index, end)
                    read_at[bus_index] = clock()
                    if end < POLL_ROWS:
                        break
                    self.receive_rows(self._rows, end)
                    count += end
                    end = 0
            except can.CanError as e:
                raise BusError(f"bus {bus_index} ({bus.channel_info}): receive failed: "
                               f"{e}") from None
        self.receive_rows(self._rows, end)
        count += end
        self.frames_in += count
        return count

    def _read_messages(self, bus: can.BusABC, bus_index: int, end: int) -> int:
        """The messages waiting on a python-can bus (``recv(0)``) as rows from ``end`` on, up
        to a full batch; returns the rows filled up to. Frames no row can carry (CAN FD's of
        over 8 bytes, an ID out of range) are counted unknown here."""
        while end < POLL_ROWS:
            msg = bus.recv(0.0)
            if msg is None:
                break
            if self._to_row(end, bus_index, msg.timestamp, msg.arbitration_id,
                            msg.is_extended_id, msg.is_error_frame, msg.is_remote_frame,
                            msg.data):
                end += 1
        return end

    def _to_row(self, r: int, bus: int, stamp: float, arbitration_id: int, extended: bool,
                error: bool, remote: bool, data) -> bool:
        """A received message into row ``r``; one no row can carry is counted unknown."""
        if put_message(self._rows, r, bus, RX, stamp, arbitration_id, extended, remote, error,
                       data):
            self.unknown_frames += 1
            return False
        return True

    def _receive(self, bus: int, stamp: float, arbitration_id: int, extended: bool,
                 error: bool, data) -> None:
        """One received frame (the way tests inject one), filed as :meth:`poll` files a
        batch."""
        if self._to_row(0, bus, stamp, arbitration_id, extended, error, False, data):
            self.receive_rows(self._rows, 1, self.clock())

    def receive_rows(self, rows: np.ndarray, end: int, now: float | None = None) -> None:
        """Log and file ``rows[:end]`` (:func:`receive_frames`), received at ``now`` (default:
        when :meth:`poll` last read each row's bus); frames of a lab's own tension layout are
        decoded here."""
        if not end:                  # a poll that found nothing: no call into the kernel
            return
        if now is not None:
            self._read_at[:] = now
        if self.on_frames is not None:
            self.on_frames(rows[:end])
        if end <= POLL_ROWS:
            self._file(rows, end)
            return
        for start in range(0, end, POLL_ROWS):   # at most a batch at a time (``_others``)
            self._file(rows[start:], min(POLL_ROWS, end - start))

    def _file(self, rows: np.ndarray, end: int) -> None:
        """:func:`receive_frames` of ``rows[:end]``, at most :data:`POLL_ROWS`."""
        unwrapper = self.unwrapper or self._no_unwrapper
        lab = self.tension_dbc
        unknown, errors, n_others = self._receive_frames(
            rows, end, self._routes, (DECODE_TENSION if lab is None else 0) |
            (UNWRAP if self.unwrapper is not None else 0), self._feedback, self._times,
            unwrapper.ints, unwrapper.floats, unwrapper.period, self._others)
        self.unknown_frames += unknown
        self.error_frames += errors
        if n_others:
            self._receive_others(rows, n_others)

    def _receive_others(self, rows: np.ndarray, n_others: int) -> None:
        """The frames the compiled pass listed in ``_others``: command frames (this host's
        echoed, or another host's: :meth:`_command_frame`), a GM6020's own feedback, a lab's
        own tension layout."""
        lab = self.tension_dbc
        for r in self._others[:n_others].tolist():
            row = rows[r]
            ident = int(row["id"])
            if not row["flags"] & EXTENDED:
                if ident in (COMMAND_ID_LOW, COMMAND_ID_HIGH, GM6020_COMMAND_ID_HIGH):
                    self._command_frame(row)
                    continue
                if ident in GM6020_ONLY_FEEDBACK:
                    self.gm6020_buses.add(int(row["bus"]))
                    self.unknown_frames += 1
                    continue
            if lab is None:
                self.unknown_frames += 1
                continue
            carried = lab.decode(ident, bytes(row["data"][:row["dlc"]]))
            if carried is None:
                self.unknown_frames += 1
                continue
            for c, value in carried:
                self.tension[c] = value
                self.tension_received_at[c] = self._read_at[row["bus"]]

    # -- another host on the bus ---------------------------------------------------------------
    def _command_frame(self, row) -> None:
        """A received command frame: the echo of one this host sent (same bus, ID and payload,
        among the last :data:`ECHO_RING` sent and not matched yet), or another host's."""
        bus, ident = int(row["bus"]), int(row["id"])
        key = (bus, ident, row["data"][:row["dlc"]].tobytes())
        waiting = self._echo_pending.get(key)
        if waiting:
            try:
                waiting.popleft()
            except IndexError:   # the watchdog's send evicted it from the ring just now
                waiting = None
            else:
                if not waiting:
                    self._echo_pending.pop(key, None)
                self.echoed_frames += 1
                return
        self.foreign_seen[(bus, ident)] = self.foreign_seen.get((bus, ident), 0) + 1
        if ident == GM6020_COMMAND_ID_HIGH:
            self.gm6020_buses.add(bus)
        slots = self._our_commands.get((bus, ident))
        if slots is not None and not self.foreign_command:
            self.foreign_command = (
                f"another host commands this run's ESCs: {self._frame_name(bus, ident)}, to "
                + ", ".join(f"cable {c + 1:02d}" for c in slots if c >= 0)
                + f", a frame this run did not send; {self.controller_hint(bus, ident)}")

    def _remember_sent(self, unsent: list[int]) -> None:
        """The command rows that went out, for :meth:`_command_frame` to know their echoes."""
        ring, pending = self._echo_ring, self._echo_pending
        payloads = self._sent["data"]
        for k, head in enumerate(self._sent_heads):
            if unsent and k in unsent:
                continue
            j = self._echo_next
            self._echo_next = (j + 1) % ECHO_RING
            old = ring[j]
            if old is not None:       # the oldest sent: its echo, if any, came long ago
                waiting = pending.get(old)
                if waiting and waiting[0] == j:
                    waiting.popleft()
                    if not waiting:
                        pending.pop(old, None)
            key = (*head, payloads[k].tobytes())
            ring[j] = key
            waiting = pending.get(key)
            if waiting is None:
                pending[key] = collections.deque((j,))
            else:
                waiting.append(j)

    def _frame_name(self, bus: int, ident: int) -> str:
        return f"0x{ident:03X} on bus {bus} ({self.busmap.channels[bus]})"

    def controller_hint(self, bus: int, ident: int) -> str:
        """What kind of controller sends ``ident`` on ``bus``, as far as its frames tell."""
        if bus in self.gm6020_buses:
            return (f"a GM6020 is on bus {bus} (its 0x2FF commands or its feedback 0x209–0x20B "
                    "were seen): GM6020 IDs 1–4 take their voltage on 0x1FF and report on "
                    "0x205–0x208, the IDs of C610s 5–8 (DESIGN §2)")
        if ident == COMMAND_ID_HIGH:
            return ("0x1FF carries C610 ESC IDs 5–8 and GM6020 IDs 1–4: another host "
                    "controlling C610s, or a GM6020's controller")
        if ident == GM6020_COMMAND_ID_HIGH:
            return "0x2FF is a GM6020's command (its IDs 5–7): a GM6020's controller"
        return ("0x200 carries C610/C620 ESC IDs 1–4: another controller of these ESCs (a "
                "second `cdmtool stream` on the same bus?)")

    def foreign_report(self) -> str:
        """Every foreign command frame seen, named (ID, bus, count, what sends it), or ""."""
        if not self.foreign_seen:
            return ""
        parts = [f"{self._frame_name(bus, ident)} ×{count}"
                 for (bus, ident), count in sorted(self.foreign_seen.items())]
        hints = dict.fromkeys(self.controller_hint(bus, ident)
                              for bus, ident in sorted(self.foreign_seen))
        return ("another host sends command frames on the bus (frames this host did not "
                "send): " + ", ".join(parts) + "; " + "; ".join(hints))

    def describe(self, c: int) -> str:
        """``cable 05 (bus 1 can1, ESC 1, feedback 0x201)`` for cable index c."""
        bus, esc = self.busmap.bus_of(c + 1), self.busmap.esc_of(c + 1)
        return (f"cable {c + 1:02d} (bus {bus} {self.busmap.channels[bus]}, ESC {esc}, "
                f"feedback 0x{c610.FEEDBACK_BASE + esc:03X})")

    def wait_for_feedback(self, timeout_s: float, poll_s: float = 1e-3) -> list[int]:
        """Poll until every motor has sent feedback and every cable a tension, or the timeout;
        returns the cables still silent (their feedback or their tension). A stop signal noted
        meanwhile ends the wait (:class:`~cdmtool.interrupts.Interrupted`)."""
        end = self.clock() + timeout_s
        while True:
            interrupts.check()
            self.poll()
            silent = [c for c in range(self.n)
                      if not (np.isfinite(self.received_at[c])
                              and np.isfinite(self.tension_received_at[c]))]
            if not silent or self.clock() >= end:
                return silent
            time.sleep(poll_s)

    def feedback_arrivals(self, seconds: float) -> list[float]:
        """Poll every bus for ``seconds`` as often as it can (giving the interpreter to other
        threads between polls); the clock times of the polls that found frames: when the
        feedback arrives (:func:`~cdmtool.runtime.realtime.tick_phase`); a stop signal noted
        meanwhile ends it (:class:`~cdmtool.interrupts.Interrupted`)."""
        clock = self.clock
        end = clock() + seconds
        found: list[float] = []
        note = interrupts.NOTE
        while clock() < end:
            if note.signal_name:
                interrupts.check()
            if self.poll():
                found.append(self._read_at.max())
            time.sleep(0)
        return found

    # -- sending -----------------------------------------------------------------------------
    def send_currents(self, counts: np.ndarray) -> None:
        """One int16 current per motor (C610 counts, 10000 = 10 A), in the frames the map
        needs (their payloads made by one compiled pass). Raises BusError when a bus refuses
        a frame (the buses after it are not sent to)."""
        with self.send_lock:
            self._command_payloads(counts, self._slots, self._sent, time.time())
            self._send_frames(every_bus=False)

    def send_zero(self, lock_timeout: float = -1) -> None:
        """Zero current to every motor (the screws self-lock: the safe state). Every bus is
        tried even when one fails; the first failure is raised after. ``lock_timeout`` (s):
        how long to wait for a send in progress on another thread (the watchdog's stop does
        not wait long for a loop that hangs inside a send; it sends anyway)."""
        locked = self.send_lock.acquire(timeout=lock_timeout)
        try:
            self._command_payloads(self._no_current, self._slots, self._sent, time.time())
            self._send_frames(every_bus=True)
        finally:
            if locked:
                self.send_lock.release()

    def _send_frames(self, every_bus: bool) -> None:
        """Send the command rows, each bus's in one call where it has ``send_rows``
        (cdmtool's socketcand client), else one python-can message a frame; hand what went
        out to ``on_frames``. After a bus fails the next are tried (``every_bus``) or not;
        the first failure is raised after."""
        failure: BusError | None = None
        unsent: list[int] = []       # rows that did not go out (a fault's path only)
        for bus, first, end in self._bus_rows:
            if failure is not None and not every_bus:
                unsent.extend(range(first, end))
                continue
            went_out, error = self._send_bus(bus, first, end)
            if error is not None:
                failure = failure or error
                unsent.extend(range(went_out, end))
        self.frames_out += len(self._sent) - len(unsent)
        self._remember_sent(unsent)
        if self.on_frames is not None:
            if not unsent:
                self.on_frames(self._sent)
            elif len(unsent) < len(self._sent):   # it may allocate: a fault's path
                self.on_frames(np.delete(self._sent, unsent))
        if failure is not None:
            raise failure

    def _send_bus(self, bus: int, first: int, end: int) -> tuple[int, BusError | None]:
        """The command rows ``first:end`` (bus ``bus``'s) onto their bus; returns the row
        before which they went out (``end``: all) and the failure, if one."""
        target = self.buses[bus]
        send_rows = self._send_rows[bus]
        k = first
        try:
            if send_rows is not None:
                send_rows(self._sent[first:end])
                return end, None
            for k in range(first, end):
                msg = self._messages[k]
                msg.data = bytearray(self._sent[k]["data"].tobytes())
                target.send(msg, timeout=0.005)
            return end, None
        except (can.CanError, OSError) as e:
            ids = ", ".join(f"0x{int(i):03X}" for i in self._sent["id"][k:end])
            return k, BusError(f"bus {bus} ({target.channel_info}): send of {ids} failed: {e}")
