"""The CAN bus map (the ``[bus]`` section of the config) and each bus's expected load.

Every cable's motor sits on one bus with one C610 ESC ID (1–8). The default is three buses of
four motors — cable c on bus (c−1)//4 with ESC ID (c−1)%4+1 — because 12 motors at 1 kHz
feedback do not fit on two 1 Mbit/s buses (DESIGN §2; :func:`bus_loads` computes it). Pure: no
python-can here (:mod:`cdmtool.drives.buses` opens the buses).
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from cdmtool.drives.c610 import COMMAND_ID_HIGH, COMMAND_ID_LOW, ESC_IDS, FEEDBACK_BASE, command_id
from cdmtool.drives.tension import (
    CABLES_PER_FRAME,
    n_tension_frames,
    tension_frame_bus,
    tension_frame_id,
)
from cdmtool.errors import ConfigError
from cdmtool.formats.frames import frame_problem
from cdmtool.model.parameters import N_CABLES
from cdmtool.params import check_integer, check_value, iter_params, param, positive

#: the channel of each bus, bus 0 first, where none is named (the prototype's SocketCAN names)
DEFAULT_CHANNELS = ("can0", "can1", "can2")

#: motors per bus in the default map
DEFAULT_MOTORS_PER_BUS = 4
#: a worst-case load above this fraction of the bitrate is warned about
LOAD_WARNING = 0.80
#: ... and above this one refused
LOAD_LIMIT = 1.00
#: the fix said when a bus is over its limit
LOAD_FIX = "use three buses of four motors, or lower bus.feedback_rate_hz"
#: ESC IDs per command frame (0x200: 1–4, 0x1FF: 5–8)
_SLOTS = 4


def _default_cable_bus() -> tuple[int, ...]:
    return tuple((c - 1) // DEFAULT_MOTORS_PER_BUS for c in range(1, N_CABLES + 1))


def _default_cable_esc_id() -> tuple[int, ...]:
    return tuple((c - 1) % DEFAULT_MOTORS_PER_BUS + 1 for c in range(1, N_CABLES + 1))


def _cables(cables: Sequence[int]) -> str:
    """``cable 3``, ``cables 3, 7`` or ``cables 9–12`` (consecutive runs joined)."""
    cs = sorted(cables)
    runs: list[list[int]] = []
    for c in cs:
        if runs and c == runs[-1][-1] + 1:
            runs[-1].append(c)
        else:
            runs.append([c])
    parts = [f"{r[0]}–{r[-1]}" if len(r) > 2 else ", ".join(map(str, r)) for r in runs]
    return ("cable " if len(cs) == 1 else "cables ") + ", ".join(parts)


@dataclasses.dataclass(frozen=True)
class BusSettings:
    """The CAN buses: which python-can interface and channels, and the bus and C610 ESC ID of
    every cable's motor (cables 1–12; buses numbered from 0 in the order of `channels`)."""

    interface: str = param("", "", "python-can interface (socketcan, pcan, kvaser, gs_usb, slcan, "
                           "socketcand, virtual, …); empty: python-can's own config (its config "
                           "file, CAN_INTERFACE)")
    channels: tuple[str, ...] = param(DEFAULT_CHANNELS, "", "python-can channel of each "
                                      "bus, bus 0 first (one per bus)")
    bitrate: int = param(1_000_000, "bit/s", "bitrate of every bus (the C610 runs at 1 Mbit/s)",
                         minimum=1, maximum=1_000_000)
    cable_bus: tuple[int, ...] = param(_default_cable_bus(), "", "bus index (0 = first channel) "
                                       "of each cable's motor, cables 1–12", length=N_CABLES)
    cable_esc_id: tuple[int, ...] = param(_default_cable_esc_id(), "", "C610 ESC ID (1–8) of "
                                          "each cable's motor on its bus, cables 1–12",
                                          length=N_CABLES)
    feedback_rate_hz: float = positive(1000.0, "Hz", "feedback frames each C610 sends (1 kHz by "
                                       "default; set on the ESC, used here for the bus load)")
    command_rate_hz: float = positive(1000.0, "Hz", "command frames per second of each command "
                                      "ID a bus uses (0x200 for ESC IDs 1–4, 0x1FF for 5–8)")
    tension_rate_hz: float = param(500.0, "Hz", "frames per second of each tension-sensor "
                                   "frame, each on the bus of its first cable (0 = the sensors "
                                   "are not on these buses); 500 Hz keeps a default bus below "
                                   "80 % in the worst case", minimum=0.0)
    tension_dbc: str = param("", "", "DBC file of the tension sensors, with one signal "
                             "CableNN_Tension (N) per cable (empty: the shipped dbc/tension.dbc, "
                             "frame 0x301+k carrying cables 4k+1…4k+4 at 0.01 N)")

    def __post_init__(self) -> None:
        for name, value, spec in iter_params(self, "bus."):
            if name != "bus.channels":          # strings: checked below
                check_value(name, value, spec)
        check_integer("bus.bitrate", self.bitrate, minimum=1)
        self._check_channels()
        for key in ("cable_bus", "cable_esc_id"):
            for c, x in enumerate(getattr(self, key), start=1):
                check_integer(f"bus.{key} (cable {c})", x)
        self._check_map()

    def _check_channels(self) -> None:
        if not self.channels:
            raise ConfigError("bus.channels must not be empty (one python-can channel per bus)")
        seen: dict[str, int] = {}
        for i, ch in enumerate(self.channels):
            if not isinstance(ch, str) or not ch.strip():
                raise ConfigError(f"bus.channels[{i}] must be a non-empty string (got {ch!r})")
            if ch in seen:
                raise ConfigError(f"bus.channels: {ch!r} is listed twice (buses {seen[ch]} and "
                                  f"{i}): each bus needs a channel of its own")
            seen[ch] = i

    def _check_map(self) -> None:
        n = len(self.channels)
        bad_ids = [c for c, e in enumerate(self.cable_esc_id, 1) if e not in ESC_IDS]
        if bad_ids:
            ids = ", ".join(str(self.cable_esc_id[c - 1]) for c in bad_ids)
            has = "has ESC ID" if len(bad_ids) == 1 else "have ESC IDs"
            raise ConfigError(f"bus.cable_esc_id: {_cables(bad_ids)} {has} {ids}; C610 ESC IDs "
                              f"are 1–8")
        by_bus: dict[int, list[int]] = {}
        for c, b in enumerate(self.cable_bus, 1):
            by_bus.setdefault(b, []).append(c)
        for b, cables in sorted(by_bus.items()):
            if not 0 <= b < n:
                verb = "is" if len(cables) == 1 else "are"
                have = "bus 0" if n == 1 else f"buses 0–{n - 1}"
                raise ConfigError(f"bus.cable_bus: {_cables(cables)} {verb} on bus {b}, which has "
                                  f"no channel (bus.channels has {n}: {have})")
        for b, cables in sorted(by_bus.items()):
            if len(cables) > len(ESC_IDS):
                raise ConfigError(f"bus.cable_bus: bus {b} ({self.channels[b]}) has "
                                  f"{len(cables)} ESCs ({_cables(cables)}); a C610 bus holds at "
                                  f"most {len(ESC_IDS)} (ESC IDs 1–8)")
            ids = Counter(self.cable_esc_id[c - 1] for c in cables)
            for esc, count in sorted(ids.items()):
                if count > 1:
                    same = [c for c in cables if self.cable_esc_id[c - 1] == esc]
                    both = "both" if len(same) == 2 else "all"
                    raise ConfigError(f"bus.cable_esc_id: {_cables(same)} {both} have ESC ID {esc} "
                                      f"on bus {b} ({self.channels[b]}); each ESC ID once per bus")
        empty = [b for b in range(n) if b not in by_bus]
        if empty:
            names = ", ".join(f"{b} ({self.channels[b]})" for b in empty)
            raise ConfigError(f"bus.channels: bus {names} has no motor in bus.cable_bus; "
                              f"remove its channel or move cables to it")


class CommandFrame(NamedTuple):
    """One command frame a bus needs each tick: its ID and the cable in each of its 4 slots
    (slot i carries ESC ID i+1 in 0x200, i+5 in 0x1FF; 0 = no motor, send zero)."""

    arbitration_id: int
    cables: tuple[int, int, int, int]


class TensionFrame(NamedTuple):
    """One tension-sensor frame expected on a bus: its ID, index k and its cables 4k+1…4k+4
    (0 past the last cable)."""

    arbitration_id: int
    index: int
    cables: tuple[int, int, int, int]


class BusMap:
    """Which cable is where: the lookups the loop needs, from a validated :class:`BusSettings`.

    Cables are numbered 1–12, buses from 0. ``table[bus, esc_id]`` (an int array, shape
    ``(n_buses, 9)``) is the cable of that ESC, 0 where there is none; since a feedback frame's
    ID is ``FEEDBACK_BASE + esc_id``, ``table[bus, arbitration_id - FEEDBACK_BASE]`` finds the
    cable of a feedback frame.
    """

    def __init__(self, settings: BusSettings) -> None:
        self.channels: tuple[str, ...] = settings.channels
        self.n_buses = len(settings.channels)
        self.n_cables = len(settings.cable_bus)
        self._bus = tuple(int(b) for b in settings.cable_bus)
        self._esc = tuple(int(e) for e in settings.cable_esc_id)
        rows = [[0] * (max(ESC_IDS) + 1) for _ in range(self.n_buses)]
        for c in range(1, self.n_cables + 1):
            rows[self._bus[c - 1]][self._esc[c - 1]] = c
        #: cable at [bus][esc_id] as nested tuples (the fastest scalar lookup in Python)
        self.rows: tuple[tuple[int, ...], ...] = tuple(tuple(r) for r in rows)
        self.table = np.array(rows, dtype=np.int64)
        self.table.setflags(write=False)
        self._commands = tuple(self._command_frames(b) for b in range(self.n_buses))
        self._tensions = tuple(
            tuple(TensionFrame(tension_frame_id(k), k, self._tension_cables(k))
                  for k in range(n_tension_frames(self.n_cables))
                  if tension_frame_bus(k, self._bus) == b)
            for b in range(self.n_buses))

    def __repr__(self) -> str:
        return f"BusMap({self.n_buses} buses, {self.n_cables} cables: {self.channels})"

    def _check_cable(self, cable: int) -> int:
        if not 1 <= cable <= self.n_cables:
            raise ValueError(f"cables are 1–{self.n_cables} (got {cable})")
        return cable - 1

    def bus_of(self, cable: int) -> int:
        """The bus index of ``cable``'s motor."""
        return self._bus[self._check_cable(cable)]

    def esc_of(self, cable: int) -> int:
        """The C610 ESC ID (1–8) of ``cable``'s motor."""
        return self._esc[self._check_cable(cable)]

    def cable_at(self, bus: int, esc_id: int) -> int | None:
        """The cable whose motor is ESC ``esc_id`` on ``bus``, or None."""
        if not (0 <= bus < self.n_buses and esc_id in ESC_IDS):
            return None
        return self.rows[bus][esc_id] or None

    def motors_on(self, bus: int) -> list[tuple[int, int]]:
        """(cable, ESC ID) of every motor on ``bus``, by ESC ID."""
        return [(c, e) for e, c in enumerate(self.rows[bus]) if c]

    def feedback_ids(self, bus: int) -> list[int]:
        """The feedback frame IDs (0x201…0x208) the motors on ``bus`` send."""
        return [FEEDBACK_BASE + e for _, e in self.motors_on(bus)]

    def command_frames(self, bus: int) -> tuple[CommandFrame, ...]:
        """The command frames ``bus`` needs each tick: 0x200 if it has an ESC ID 1–4, 0x1FF if
        it has one of 5–8."""
        return self._commands[bus]

    def tension_frames(self, bus: int) -> tuple[TensionFrame, ...]:
        """The tension frames sent on ``bus`` (each on the bus of its first cable)."""
        return self._tensions[bus]

    def _command_frames(self, bus: int) -> tuple[CommandFrame, ...]:
        frames = []
        for frame_id, first in ((COMMAND_ID_LOW, 1), (COMMAND_ID_HIGH, 1 + _SLOTS)):
            slots = tuple(self.rows[bus][e] for e in range(first, first + _SLOTS))
            if any(slots):
                assert command_id(first) == frame_id
                frames.append(CommandFrame(frame_id, slots))
        return tuple(frames)

    def _tension_cables(self, k: int) -> tuple[int, int, int, int]:
        first = CABLES_PER_FRAME * k + 1
        return tuple(c if c <= self.n_cables else 0 for c in range(first, first + CABLES_PER_FRAME))


def frame_bits(data_bytes: int = 8) -> tuple[int, int]:
    """Bits on the wire of a CAN 2.0A data frame (11-bit ID), with no stuff bit and with the
    most stuff bits, including the 3-bit interframe space.

    Fields: SOF 1, identifier 11, RTR 1, IDE 1, r0 1, DLC 4, data 8·n, CRC 15 — the 34 + 8n
    bits that are bit-stuffed — then CRC delimiter 1, ACK slot 1, ACK delimiter 1, EOF 7 and
    IFS 3 (17 bits, never stuffed). For n = 8: 98 + 17 = 111 bits. A stuff bit follows every
    5 equal bits and itself starts the next run, so the worst case over the stuffed part is
    ⌊(34 + 8n − 1)/4⌋ = 24 more bits: 135. At 1 Mbit/s an 8-byte frame takes 111–135 µs.
    """
    n = check_integer("data_bytes", data_bytes, minimum=0)
    if problem := frame_problem(0, False, n):
        raise ValueError(problem)
    stuffed = 34 + 8 * n
    fixed = stuffed + 1 + 1 + 1 + 7 + 3
    return fixed, fixed + (stuffed - 1) // 4


@dataclasses.dataclass(frozen=True)
class BusLoad:
    """The expected traffic on one bus, and its load as fractions of the bitrate."""

    index: int
    channel: str
    motors: int
    feedback_per_s: float
    command_per_s: float
    tension_per_s: float
    bitrate: int
    bits_min: int
    bits_max: int

    @property
    def frames_per_s(self) -> float:
        return self.feedback_per_s + self.command_per_s + self.tension_per_s

    @property
    def load_min(self) -> float:
        """Load with no stuff bit (every frame 8 bytes)."""
        return self.frames_per_s * self.bits_min / self.bitrate

    @property
    def load_max(self) -> float:
        """Load with worst-case stuffing."""
        return self.frames_per_s * self.bits_max / self.bitrate

    def describe(self) -> str:
        """``bus 0 (can0): 4 motors, 6000 frames/s, 67–81 % of 1 Mbit/s``"""
        motors = f"{self.motors} motor" + ("" if self.motors == 1 else "s")
        return (f"bus {self.index} ({self.channel}): {motors}, "
                f"{self.frames_per_s:.0f} frames/s, {100 * self.load_min:.0f}–"
                f"{100 * self.load_max:.0f} % of {_rate(self.bitrate)}")


def _rate(bitrate: int) -> str:
    for scale, unit in ((1_000_000, "Mbit/s"), (1000, "kbit/s")):
        if bitrate >= scale:
            return f"{bitrate / scale:g} {unit}"
    return f"{bitrate} bit/s"


def bus_loads(busmap: BusMap, settings: BusSettings) -> list[BusLoad]:
    """The expected load of every bus: each motor's feedback frames, each command ID the bus
    uses at the command rate, and the tension frames sent on it, all 8-byte frames
    (:func:`frame_bits`). ``settings`` gives the rates and the bitrate."""
    lo, hi = frame_bits(8)
    return [BusLoad(index=b, channel=busmap.channels[b], motors=len(busmap.motors_on(b)),
                    feedback_per_s=len(busmap.motors_on(b)) * settings.feedback_rate_hz,
                    command_per_s=len(busmap.command_frames(b)) * settings.command_rate_hz,
                    tension_per_s=len(busmap.tension_frames(b)) * settings.tension_rate_hz,
                    bitrate=settings.bitrate, bits_min=lo, bits_max=hi)
            for b in range(busmap.n_buses)]


def check_bus_loads(loads: Sequence[BusLoad]) -> list[str]:
    """Warnings for buses whose worst-case load is above 80 %; :class:`ConfigError` naming the
    bus, its load and the fix if one is above 100 % (frames would queue and the loop fall
    behind)."""
    over = [load for load in loads if load.load_max > LOAD_LIMIT]
    if over:
        raise ConfigError("; ".join(f"{load.describe()}: over 100 %" for load in over)
                          + f": {LOAD_FIX}")
    return [f"{load.describe()}: above {100 * LOAD_WARNING:.0f} % in the worst case"
            for load in loads if load.load_max > LOAD_WARNING]
