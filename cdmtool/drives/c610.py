"""The DJI C610 protocol on CAN 2.0A: the hot-path codec of ``dbc/c610.dbc``.

- Commands: ID 0x200 carries ESC IDs 1–4, ID 0x1FF ESC IDs 5–8, each a signed 16-bit
  big-endian current in byte pairs [0:1] … [6:7], −10000…10000 = −10…10 A.
- Feedback: ID 0x200 + ESC ID (0x201…0x208): [0:1] rotor angle 0…8191 (unsigned), [2:3] rotor
  speed in rpm (signed), [4:5] torque current on the command's scale (signed; public drivers
  disagree on whether the C610 reports it reliably: it is decoded and logged, never controlled
  on), [6:7] unused.

The DBC file (``C610_DBC``) is the documentation and what cantools, SavvyCAN or a logger read;
this module encodes and decodes the same bits with :mod:`struct` for the 1 kHz loop (a test
checks the two agree on random frames, both ways).
"""

from __future__ import annotations

import struct
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import numpy as np

#: command frame IDs: ESC IDs 1–4 and 5–8
COMMAND_ID_LOW = 0x200
COMMAND_ID_HIGH = 0x1FF
#: feedback frame of ESC ID k is FEEDBACK_BASE + k
FEEDBACK_BASE = 0x200
#: another controller's frames that share these buses (DESIGN §2): a GM6020 takes voltage
#: commands on 0x1FF (its IDs 1–4, colliding with C610 IDs 5–8) and 0x2FF (IDs 5–7), and
#: reports on 0x204 + its ID (0x205–0x20B: 0x205–0x208 collide with C610 IDs 5–8)
GM6020_COMMAND_ID_HIGH = 0x2FF
#: feedback IDs only a GM6020 sends (its IDs 5–7): no C610 has them
GM6020_ONLY_FEEDBACK = (0x209, 0x20A, 0x20B)
ESC_IDS = range(1, 9)
MAX_COMMAND = 10000
#: what a C610 does when the host's commands stop (not documented, DESIGN §2): keeps its last
#: current or zeroes it (the emulated arm's ``on_command_loss``, ``sim.on_command_loss``)
COMMAND_LOSS_MODES = ("keep", "zero")

_COMMAND = struct.Struct(">4h")
#: the kernels of this module (compiled by :func:`cdmtool.jit.compiled_module`)
KERNELS = ("feedback_fields", "command_payloads")
_FEEDBACK = struct.Struct(">Hhh2x")


def dbc_path(name: str = "c610.dbc") -> Path:
    """Path of a DBC file shipped with cdmtool (``c610.dbc``, ``tension.dbc``)."""
    return Path(str(resources.files("cdmtool.drives") / "dbc" / name))


C610_DBC = dbc_path()


class Feedback(NamedTuple):
    """One decoded feedback frame."""

    esc_id: int
    #: rotor angle within one rotor turn, 0…8191
    angle: int
    #: rotor speed, rpm
    rpm: int
    #: torque current in command counts (1000 per A)
    current: int


def command_id(esc_id: int) -> int:
    """The command frame that carries ESC ID 1–8."""
    if esc_id not in ESC_IDS:
        raise ValueError(f"C610 ESC IDs are 1–8 (got {esc_id})")
    return COMMAND_ID_LOW if esc_id <= 4 else COMMAND_ID_HIGH


_pack_command = _COMMAND.pack
_unpack_feedback = _FEEDBACK.unpack_from
#: exactly 8 bytes: ``unpack`` parses no offset argument, 5 % faster than ``unpack_from``
_unpack_feedback_8 = _FEEDBACK.unpack


def _clamp(c: int) -> int:
    return MAX_COMMAND if c > MAX_COMMAND else -MAX_COMMAND if c < -MAX_COMMAND else int(c)


def encode_command(counts: tuple[int, int, int, int] | list[int]) -> bytes:
    """8 data bytes of a command frame: four currents in counts, each clamped to ±10000."""
    a, b, c, d = counts
    return _pack_command(_clamp(a), _clamp(b), _clamp(c), _clamp(d))


def command_payloads(counts, slots, rows, stamp) -> None:
    """Each command frame's 8 data bytes into ``rows[k]["data"]`` (kernel, the 1 kHz loop's
    :func:`encode_command`): the currents ``counts[slots[k, i]]`` of its four slots (a slot
    of −1 carries none: 0), each clamped to ±:data:`MAX_COMMAND`, big-endian int16; every
    row's ``time_s`` = ``stamp``."""
    for k in range(slots.shape[0]):
        data = rows[k]["data"]
        for i in range(4):
            c = slots[k, i]
            v = np.int64(0) if c < 0 else np.int64(counts[c])
            v = min(max(v, -MAX_COMMAND), MAX_COMMAND) & 0xFFFF
            data[2 * i] = v >> 8
            data[2 * i + 1] = v & 0xFF
        rows[k]["time_s"] = stamp


def decode_command(data: bytes) -> tuple[int, int, int, int]:
    return _COMMAND.unpack(bytes(data[:8]))


def is_feedback(arbitration_id: int) -> bool:
    return FEEDBACK_BASE + 1 <= arbitration_id <= FEEDBACK_BASE + 8


def decode_feedback(arbitration_id: int, data: bytes) -> Feedback:
    """A feedback frame (ID 0x201…0x208, 8 bytes)."""
    angle, rpm, current = _unpack_feedback(data)
    return Feedback(arbitration_id - FEEDBACK_BASE, angle, rpm, current)


def feedback_fields(data) -> tuple[int, int, int]:
    """(angle, rpm, current) of a feedback frame's data bytes (kernel: what
    :class:`~cdmtool.drives.link.ArmLink`'s compiled receive decodes with; any indexable of
    byte values in Python)."""
    angle = np.int64(data[0]) << 8 | np.int64(data[1])   # signed: numba's int(uint8) is not
    rpm = np.int64(data[2]) << 8 | np.int64(data[3])
    current = np.int64(data[4]) << 8 | np.int64(data[5])
    return angle, rpm - (rpm >> 15 << 16), current - (current >> 15 << 16)


#: (angle, rpm, current) of a feedback frame's 8 bytes (exactly 8: a C610's frames are): the
#: loop's hot path — the struct's own ``unpack``, with no Python call around it (a wrapper
#: costs half as much again)
unpack_feedback = _unpack_feedback_8


def decode_feedback_array(data) -> tuple:
    """(angle uint16, rpm int16, current int16) arrays of n feedback frames' data bytes at
    once, ``data`` (n, ≥ 6) uint8: the batch path, for logs (big-endian views, no loop)."""
    words = np.ascontiguousarray(np.asarray(data, dtype=np.uint8)[:, :6]).view(">u2")
    return (words[:, 0].astype(np.uint16), words[:, 1].astype(np.int16),
            words[:, 2].astype(np.int16))


def encode_feedback(angle: int, rpm: int, current: int) -> bytes:
    """8 data bytes of a feedback frame (what the emulated C610 sends); bytes 6–7 are zero."""
    return _FEEDBACK.pack(int(angle) % 8192, _int16(rpm), _int16(current))


def _int16(x: int) -> int:
    return max(-32768, min(32767, int(x)))
