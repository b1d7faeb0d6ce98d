"""The cable tension sensors on CAN: the default layout of ``dbc/tension.dbc``, hot-path codec.

Frame ``TENSION_BASE + k`` (0x301, 0x302, 0x303) carries cables 4k+1 … 4k+4 as unsigned 16-bit
big-endian values, 0.01 N per count, in byte pairs [0:1] … [6:7]; it is sent at the feedback
rate on the bus of the first of its cables' motors (:func:`tension_frame_bus`). A lab whose
amplifiers send another layout replaces the DBC file; this codec is what the 1 kHz loop uses
for the shipped one (a test checks it agrees with cantools on that file, both ways).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

#: arbitration ID of the first tension frame (cables 1–4)
TENSION_BASE = 0x301
CABLES_PER_FRAME = 4
#: newtons per count
N_PER_COUNT = 0.01
MAX_COUNTS = 0xFFFF

_FRAME = struct.Struct(">4H")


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
