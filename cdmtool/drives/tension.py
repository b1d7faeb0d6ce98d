"""The cable tension sensors on CAN: the default layout of ``dbc/tension.dbc``, hot-path codec.

Frame ``TENSION_BASE + k`` (0x301, 0x302, 0x303) carries cables 4k+1 … 4k+4 as unsigned 16-bit
big-endian values, 0.01 N per count, in byte pairs [0:1] … [6:7]; it is sent at the feedback
rate on the bus of the first of its cables' motors (:func:`tension_frame_bus`). A lab whose
amplifiers send another layout replaces the DBC file; this codec is what the 1 kHz loop uses
for the shipped one (a test checks it agrees with cantools on that file, both ways).
"""

from __future__ import annotations

import re
import struct
from collections.abc import Sequence
from pathlib import Path

import numpy as np

#: arbitration ID of the first tension frame (cables 1–4)
TENSION_BASE = 0x301
CABLES_PER_FRAME = 4
#: newtons per count
N_PER_COUNT = 0.01
MAX_COUNTS = 0xFFFF

_FRAME = struct.Struct(">4H")
#: the kernels of this module (compiled by :func:`cdmtool.jit.compiled_module`)
KERNELS = ("tension_field",)


def n_tension_frames(n_cables: int) -> int:
    """Frames needed for ``n_cables`` sensors (3 for 12)."""
    return -(-int(n_cables) // CABLES_PER_FRAME)


def tension_frame_id(frame_index: int) -> int:
    return TENSION_BASE + int(frame_index)


def is_tension(arbitration_id: int, n_cables: int = 12) -> bool:
    return TENSION_BASE <= arbitration_id < TENSION_BASE + n_tension_frames(n_cables)


def tension_frame_bus(frame_index: int, cable_bus: Sequence[int]) -> int:
    """The bus a tension frame is sent on: that of the first cable it carries."""
    return int(cable_bus[CABLES_PER_FRAME * int(frame_index)])


def encode_tensions(tensions_n: Sequence[float]) -> bytes:
    """8 data bytes for up to 4 tensions (N): rounded to 0.01 N, clamped to 0…655.35 N (a
    missing cable is 0)."""
    counts = [0] * CABLES_PER_FRAME
    for i, f in enumerate(tensions_n):
        counts[i] = max(0, min(MAX_COUNTS, round(float(f) / N_PER_COUNT)))
    return _FRAME.pack(*counts)


def decode_tensions(data: bytes) -> tuple[float, float, float, float]:
    """The 4 tensions (N) of a tension frame."""
    return tuple(c * N_PER_COUNT for c in _FRAME.unpack(bytes(data[:8])))


def tension_field(data, slot: int) -> float:
    """The tension (N) in ``slot`` 0…3 of a tension frame's data bytes (kernel: what
    :class:`~cdmtool.drives.link.ArmLink`'s compiled receive decodes with)."""
    return (np.int64(data[2 * slot]) << 8 | np.int64(data[2 * slot + 1])) * N_PER_COUNT


_SIGNAL = re.compile(r"Cable(\d{2})_Tension")


class TensionDbc:
    """The tension sensors of a lab's own DBC file (``bus.tension_dbc``): each cable's tension
    is the signal ``CableNN_Tension`` (N, with the DBC's scale and offset) of some frame.
    :meth:`decode` gives (cable index, N) pairs of one frame, through cantools — slower than
    the shipped layout's codec, which is what an empty ``bus.tension_dbc`` uses."""

    def __init__(self, path: str | Path, n_cables: int = 12):
        import cantools

        from cdmtool.errors import ConfigError

        self.path = Path(path)
        try:
            db = cantools.database.load_file(str(self.path))
        except OSError as e:
            raise ConfigError(f"bus.tension_dbc: cannot read {self.path}: "
                              f"{e.strerror or e}") from None
        except Exception as e:  # noqa: BLE001 (cantools raises parse errors of many kinds)
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ConfigError(f"bus.tension_dbc: {self.path} does not parse as a DBC file: "
                              f"{first}") from None
        self.frames: dict[int, tuple[object, tuple[tuple[int, str], ...]]] = {}
        seen: dict[int, str] = {}
        for message in db.messages:
            signals = []
            for signal in message.signals:
                match = _SIGNAL.fullmatch(signal.name)
                if match is None or not 1 <= int(match[1]) <= n_cables:
                    continue
                cable = int(match[1])
                if cable in seen:
                    raise ConfigError(f"bus.tension_dbc: {self.path}: cable {cable:02d}'s "
                                      f"tension is in {seen[cable]} and in {message.name}")
                seen[cable] = message.name
                signals.append((cable - 1, signal.name))
            if signals:
                self.frames[message.frame_id] = (message, tuple(signals))
        missing = [c for c in range(1, n_cables + 1) if c not in seen]
        if missing:
            raise ConfigError(f"bus.tension_dbc: {self.path} has no tension signal "
                              f"(CableNN_Tension) for cable(s) "
                              + ", ".join(f"{c:02d}" for c in missing))

    def decode(self, arbitration_id: int, data: bytes) -> tuple[tuple[int, float], ...] | None:
        """(cable index, tension N) of each cable a frame carries, or None if it is not one
        of the DBC's tension frames or does not decode as one (too short for its signals)."""
        from cantools.database import DecodeError

        entry = self.frames.get(arbitration_id)
        if entry is None:
            return None
        message, signals = entry
        try:
            values = message.decode(bytes(data), decode_choices=False)
        except DecodeError:
            return None
        return tuple((c, float(values[name])) for c, name in signals)


def tension_dbc(path: str, n_cables: int = 12) -> TensionDbc | None:
    """The lab's tension DBC of ``bus.tension_dbc``, loaded and checked; None for the shipped
    layout (the fast codec of this module)."""
    return TensionDbc(path, n_cables) if str(path).strip() else None
