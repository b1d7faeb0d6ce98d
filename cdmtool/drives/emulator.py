"""The emulated arm: 12 C610s and the tension sensors behind the real protocol, on python-can buses.

:class:`EmulatedArm` puts a :class:`~cdmtool.runtime.plant.SimulatedArm` behind any python-can
buses (``virtual`` ones in-process, the socketcand server's for other processes). One
:meth:`~EmulatedArm.tick` is one 1 ms period of the hardware:

1. every frame received on every bus is drained without blocking; command frames 0x200 (ESC
   IDs 1–4) and 0x1FF (5–8) set the current of each (bus, ESC) slot that has a cable, the
   latest frame winning; any other frame is counted as unknown and ignored;
2. a motor that has heard no command for ``command_timeout_ticks`` ticks keeps its last current
   (``"keep"``, what a C610 may do: the host's watchdog must cover it) or zeroes it
   (``"zero"``) — per motor, as a C610 that stops hearing its frame;
3. the plant advances one period with the 12 currents (counts, 10000 = 10 A);
4. every motor's feedback frame (0x200 + ESC ID: rotor angle, rpm, current) and, every
   ``tension_every_ticks`` ticks, the tension frames (on the bus of their first cable) are
   sent with what the plant measures after the step.

A tick that comes late (the emulator's process waited for a core) first runs the periods it
missed and sends their frames, stamped when they were due: the host receives every period's
frames, some late, as from a USB adapter that buffers; none is lost. The command timeout of
step 2 runs through those periods too (a C610's own timer does not wait for the emulator's
thread): a motor zeroed by it is zeroed in the period it timed out, recorded in
:attr:`EmulatedArm.lost_at`.

The buses themselves add no period: a command computed from the feedback of period *n* and
received before period *n* + 1's step 1 is applied from period *n* + 1 + ``delay_ticks`` (the
plant's own), exactly as ``sim run`` steps its plant; a command received after that step 1
(a host late with it) waits one period more.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Sequence

import can
import numpy as np

from cdmtool.drives.c610 import (
    COMMAND_ID_HIGH,
    COMMAND_ID_LOW,
    COMMAND_LOSS_MODES,
    ESC_IDS,
    FEEDBACK_BASE,
    decode_command,
    encode_feedback,
)
from cdmtool.drives.tension import (
    CABLES_PER_FRAME,
    encode_tensions,
    n_tension_frames,
    tension_frame_bus,
    tension_frame_id,
)
from cdmtool.errors import InputError
from cdmtool.params import check_integer

#: the emulated drives' period (s): feedback at 1 kHz per motor
PERIOD_S = 1e-3
#: the most periods a late tick makes up for in the plant (0.1 s)
MAX_CATCH_UP = 100
#: a motor that has heard no command for this many ticks has lost its commands
DEFAULT_COMMAND_TIMEOUT_TICKS = 3


def tension_every_ticks(tension_rate_hz: float, period: float = PERIOD_S) -> int:
    """The emulator's tension period in ticks for ``bus.tension_rate_hz`` (0 Hz: never)."""
    return 0 if tension_rate_hz <= 0 else max(1, round(1.0 / (tension_rate_hz * period)))


def default_cable_map(n_cables: int = 12) -> tuple[list[int], list[int]]:
    """The default bus map: cable c on bus (c−1)//4 with ESC ID (c−1)%4+1 (0-based buses)."""
    return [c // 4 for c in range(n_cables)], [c % 4 + 1 for c in range(n_cables)]


@dataclasses.dataclass
class EmulatorStats:
    """What the emulated arm counted since it was made."""

    ticks: int = 0
    frames_sent: int = 0
    frames_received: int = 0
    #: received frames that are no command of a known slot layout (ignored)
    frames_unknown: int = 0
    #: command frames received
    commands_received: int = 0
    #: motor-ticks in which a motor had heard no command for the timeout
    command_losses: int = 0
    #: ticks of :meth:`EmulatedArm.run` that ended after their deadline
    overruns: int = 0
    #: deadlines :meth:`EmulatedArm.run` skipped to catch up (the plant ran that much slower)
    skipped_ticks: int = 0
    #: the most a tick of :meth:`EmulatedArm.run` ended after its deadline (ms): the longest
    #: the arm's frames were held (a host sees none in that time, then all at once)
    worst_late_ms: float = 0.0
    #: skipped deadlines beyond :data:`MAX_CATCH_UP` that a late tick did not make up: the
    #: plant did not live those periods, and its frames' clock is behind the wall clock by them
    unlived_periods: int = 0
    #: frames a bus refused to send (python-can errors)
    send_errors: int = 0

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


def _check_map(cable_bus: Sequence[int], cable_esc_id: Sequence[int], n_buses: int,
               n_cables: int) -> tuple[list[int], list[int]]:
    buses = [check_integer(f"cable {c + 1:02d}'s bus", b, minimum=0)
             for c, b in enumerate(cable_bus)]
    escs = [check_integer(f"cable {c + 1:02d}'s ESC ID", e, minimum=1)
            for c, e in enumerate(cable_esc_id)]
    if len(buses) != n_cables or len(escs) != n_cables:
        raise InputError(f"the bus map needs a bus and an ESC ID for each of the {n_cables} "
                         f"cables (got {len(buses)} and {len(escs)})")
    seen: dict[tuple[int, int], int] = {}
    for c, (b, e) in enumerate(zip(buses, escs)):
        if b >= n_buses:
            raise InputError(f"cable {c + 1:02d} is on bus {b}, but {n_buses} buses are given")
        if e not in ESC_IDS:
            raise InputError(f"cable {c + 1:02d}'s ESC ID must be 1–8 (got {e})")
        if (b, e) in seen:
            raise InputError(f"cables {seen[(b, e)] + 1:02d} and {c + 1:02d} both have ESC ID "
                             f"{e} on bus {b}")
        seen[(b, e)] = c
    return buses, escs


class EmulatedArm:
    """The C610s and tension sensors of the arm, on ``buses`` (one python-can bus per bus
    index), driven by ``plant`` (a :class:`~cdmtool.runtime.plant.SimulatedArm`).

    ``cable_bus`` and ``cable_esc_id`` give each cable's bus index and ESC ID 1–8 (default
    :func:`default_cable_map`). ``on_command_loss``: ``"keep"`` (default, the unsafe case) or
    ``"zero"``. Call :meth:`tick` in lock-step (tests) or :meth:`run` in a thread (real time).
    ``plant.state`` is the model's truth, for the owner and tests, never sent on a bus.
    """

    def __init__(self, plant, buses: Sequence[can.BusABC],
                 cable_bus: Sequence[int] | None = None,
                 cable_esc_id: Sequence[int] | None = None, *,
                 on_command_loss: str = "keep",
                 command_timeout_ticks: int = DEFAULT_COMMAND_TIMEOUT_TICKS,
                 tension_every_ticks: int = 1):
        if on_command_loss not in COMMAND_LOSS_MODES:
            raise InputError(f"on_command_loss must be one of {', '.join(COMMAND_LOSS_MODES)} "
                             f"(got {on_command_loss!r})")
        self.command_timeout_ticks = check_integer("command timeout", command_timeout_ticks,
                                                   minimum=1)
        #: the tension frames go out every this many ticks (0: never; 2 = 500 Hz, the
        #: default bus.tension_rate_hz)
        self.tension_every_ticks = check_integer("tension period", tension_every_ticks,
                                                 minimum=0)
        self.plant = plant
        self.buses = list(buses)
        n = int(np.size(plant.readings.rotor_angle))  # not measure(): it draws sensor noise
        default_bus, default_esc = default_cable_map(n)
        self.cable_bus, self.cable_esc_id = _check_map(
            default_bus if cable_bus is None else cable_bus,
            default_esc if cable_esc_id is None else cable_esc_id, len(self.buses), n)
        self.on_command_loss = on_command_loss
        self.n_cables = n
        self.stats = EmulatorStats()
        #: the current command of every motor (counts) and the tick it last heard one
        self.command = np.zeros(n)
        self._heard = np.full(n, -(1 << 40), dtype=np.int64)
        self._zero = on_command_loss == "zero"
        #: per motor, the period (its tick count) in which the command timeout last zeroed a
        #: current it carried (``"zero"``; -1: never): what a fault campaign measures after
        #: the host died
        self.lost_at = np.full(n, -1, dtype=np.int64)
        #: the first period (tick count) since which every motor's current is zero (-1: some
        #: motor carries one now)
        self.zero_since = 0
        # per bus: command frame ID → the cable index (or -1) of each of its 4 slots
        self._slots: list[dict[int, tuple[int, ...]]] = []
        for b in range(len(self.buses)):
            table = {}
            for frame_id, first in ((COMMAND_ID_LOW, 1), (COMMAND_ID_HIGH, 5)):
                table[frame_id] = tuple(self._cable_at(b, first + k) for k in range(4))
            self._slots.append(table)
        # the frames sent every tick, made once and refilled in place
        self._feedback = [can.Message(arbitration_id=FEEDBACK_BASE + e, is_extended_id=False,
                                      data=bytes(8), channel=b)
                          for b, e in zip(self.cable_bus, self.cable_esc_id)]
        n_frames = n_tension_frames(n)
        self._tension = [can.Message(arbitration_id=tension_frame_id(k), is_extended_id=False,
                                     data=bytes(8), channel=tension_frame_bus(k, self.cable_bus))
                         for k in range(n_frames)]
        self._tension_bus = [tension_frame_bus(k, self.cable_bus) for k in range(n_frames)]
        flushes = [getattr(bus, "flush", None) for bus in self.buses]
        self._flushes = [f for f in flushes if callable(f)]
        #: whether some motor kept a current in the last tick with no command heard for the
        #: timeout (``"keep"``: the arm moves with no host commanding it)
        self.keeping_lost_current = False
        self._reset_to: list = []      # a reset asked for by another thread (request_reset)
        #: resets done (:meth:`request_reset`)
        self.resets = 0

    def request_reset(self, slider_positions=None) -> None:
        """Reset the arm at the start of the next tick (from any thread): at rest in the
        equilibrium of ``slider_positions`` (mm, default 0), every command zero and not heard
        (as a C610 just powered)."""
        self._reset_to.append(slider_positions)

    def _reset(self) -> None:
        self.plant.reset(self._reset_to.pop())
        self._reset_to.clear()
        self.command[:] = 0.0
        self._heard[:] = -(1 << 40)
        self.lost_at[:] = -1
        self.zero_since = self.stats.ticks
        self.resets += 1

    def _cable_at(self, bus: int, esc_id: int) -> int:
        for c, (b, e) in enumerate(zip(self.cable_bus, self.cable_esc_id)):
            if b == bus and e == esc_id:
                return c
        return -1

    @property
    def state(self):
        """The plant's truth (end point, joints, tensions…): for the owner and tests."""
        return self.plant.state

    def _receive(self, tick: int) -> None:
        stats, command, heard = self.stats, self.command, self._heard
        for bus, slots in zip(self.buses, self._slots):
            while True:
                msg = bus.recv(0)
                if msg is None:
                    break
                stats.frames_received += 1
                cables = None if msg.is_extended_id or msg.is_error_frame \
                    or msg.is_remote_frame or msg.dlc != 8 else slots.get(msg.arbitration_id)
                if cables is None:
                    stats.frames_unknown += 1
                    continue
                stats.commands_received += 1
                for c, value in zip(cables, decode_command(msg.data)):
                    if c >= 0:
                        command[c] = value
                        heard[c] = tick

    def _send(self, bus: can.BusABC, msg: can.Message) -> None:
        try:
            bus.send(msg)
        except can.CanError:
            self.stats.send_errors += 1
        else:
            self.stats.frames_sent += 1

    def tick(self, catch_up: int = 0, period: float = PERIOD_S, due: float | None = None
             ) -> None:
        """One period of the hardware: commands in, the plant one step, feedback out.
        ``catch_up``: periods that passed before this one without a tick (the emulator was
        late): the plant runs them too, with the commands it had — the arm's physics does not
        pause — and their frames are sent now, each with what the plant measured in its period
        and stamped ``period`` apart, when it was due: a C610's own timer sent them, a slow
        adapter delivers them late. The host sees them late, not lost. ``due``: the wall-clock
        time this period was due (its frames' stamp; default now)."""
        stats = self.stats
        if self._reset_to:
            self._reset()
        tick = stats.ticks + catch_up
        now = time.time() if due is None else due
        for i in range(catch_up):
            self._time_out(tick - catch_up + i)
            self.plant.step(self.command)
            self._send_measured(tick - catch_up + i, now - (catch_up - i) * period)
        self._receive(tick)
        self._time_out(tick)
        self.plant.step(self.command)
        self._send_measured(tick, now)
        for flush in self._flushes:
            flush()
        stats.ticks = tick + 1

    def _time_out(self, tick: int) -> None:
        """Step 2 of period ``tick``: the motors that heard no command for the timeout."""
        stale = tick - self._heard >= self.command_timeout_ticks
        lost = int(np.count_nonzero(stale))
        if lost:
            self.stats.command_losses += lost
            if self._zero:
                self.lost_at[stale & (self.command != 0.0)] = tick
                self.command[stale] = 0.0
        self.keeping_lost_current = bool(lost) and bool(np.any(self.command[stale]))
        if self.command.any():
            self.zero_since = -1
        elif self.zero_since < 0:
            self.zero_since = tick

    def _send_measured(self, tick: int, stamp: float) -> None:
        """What the plant measures now, as period ``tick``'s frames stamped ``stamp``: every
        motor's feedback, and the tension frames when ``tick`` is one of theirs."""
        r = self.plant.measure()
        angle, rpm, current = r.rotor_angle.tolist(), r.rotor_rpm.tolist(), \
            r.current_counts.tolist()
        buses = self.buses
        for c, msg in enumerate(self._feedback):
            msg.data[:] = encode_feedback(angle[c], rpm[c], current[c])
            msg.timestamp = stamp
            self._send(buses[self.cable_bus[c]], msg)
        every = self.tension_every_ticks
        if every and tick % every == 0:
            tensions = r.tension.tolist()
            for k, msg in enumerate(self._tension):
                msg.data[:] = encode_tensions(
                    tensions[CABLES_PER_FRAME * k:CABLES_PER_FRAME * (k + 1)])
                msg.timestamp = stamp
                self._send(buses[self._tension_bus[k]], msg)

    def run(self, stop: threading.Event, period: float = PERIOD_S) -> None:
        """Tick every ``period`` on the monotonic clock until ``stop`` is set. It sleeps to the
        next deadline and never accumulates lateness: a tick that ends past its deadline is an
        overrun, and the deadlines already past are not ticked one by one: the next tick runs
        their periods in the plant and sends their frames (``catch_up``, at most
        :data:`MAX_CATCH_UP` of them; counted in ``stats.skipped_ticks``), so that the arm's
        motion keeps to the wall clock and the host receives every period's frames, late.
        Periods beyond that the plant does not live (``stats.unlived_periods``): its frames'
        clock falls behind by them, so that their stamps stay a period apart and say no more
        time than the plant moved in (a gap would be unwrapped as motion at the reported
        speed)."""
        clock = time.monotonic
        deadline = clock()
        wall_minus_clock = time.time() - deadline
        behind = 0
        while not stop.is_set():
            # the frames are stamped when due, a period apart (a C610's timer), not when sent
            self.tick(catch_up=behind, period=period, due=deadline + wall_minus_clock)
            behind = 0
            deadline += period
            now = clock()
            if now > deadline:
                self.stats.overruns += 1
                self.stats.worst_late_ms = max(self.stats.worst_late_ms,
                                               (now - deadline) * 1e3)
                skipped = int((now - deadline) / period) + 1
                self.stats.skipped_ticks += skipped
                deadline += skipped * period
                behind = min(skipped, MAX_CATCH_UP)
                self.stats.unlived_periods += skipped - behind
                wall_minus_clock -= (skipped - behind) * period
            time.sleep(max(0.0, deadline - clock()))
