"""Raw CAN frames as fixed 24-byte records (:data:`FRAME_ROW`), many to an array.

The host's 1 kHz loop handles a tick's frames as rows of one preallocated array, not as one
Python object each: cdmtool's socketcand client parses what it reads straight into rows,
:class:`~cdmtool.drives.link.ArmLink` decodes and files a batch of rows in one compiled pass,
and the run log copies them into its ``/can/rx`` blocks as they are.

A row: ``time_s`` (the frame's timestamp, s), ``id`` (arbitration ID), ``bus`` (the bus
index), ``direction`` (:data:`TX` or :data:`RX`), ``dlc``, ``flags`` (:data:`EXTENDED`,
:data:`REMOTE`, :data:`ERROR` bits) and ``data`` (8 bytes, zero beyond the dlc).
"""

from __future__ import annotations

import numpy as np

FRAME_ROW = np.dtype([("time_s", "<f8"), ("id", "<u4"), ("bus", "u1"), ("direction", "u1"),
                      ("dlc", "u1"), ("flags", "u1"), ("data", "u1", (8,))])
#: ``direction``: sent, received
TX, RX = 0, 1
#: ``flags`` bits
EXTENDED, REMOTE, ERROR = 1, 2, 4
#: the largest standard (11-bit) and extended (29-bit) arbitration IDs
MAX_STANDARD_ID, MAX_EXTENDED_ID = 0x7FF, 0x1FFFFFFF
#: (no padding, …, 8 bytes of it) for data of 8, 7, … bytes
_PADDING = [(0,) * k for k in range(9)]


def frame_rows(n: int) -> np.ndarray:
    """``n`` zeroed rows, every page written now, not on first use in the loop."""
    rows = np.zeros(n, dtype=FRAME_ROW)
    rows.fill(0)
    return rows


def put_message(rows: np.ndarray, r: int, bus: int, direction: int, stamp: float,
                arbitration_id: int, extended: bool, remote: bool, error: bool, data) -> str:
    """A frame given as python-can's message fields into ``rows[r]``; "" when done, else why
    a CAN 2.0 frame cannot carry it (and the row is left as it was): more than 8 data bytes,
    an ID beyond its frame's. An error frame's ID is its error class, the low 29 bits
    (python-can may keep SocketCAN's error flag in it)."""
    n = len(data)
    if n > 8:
        return f"a CAN 2.0 frame carries at most 8 data bytes (got {n})"
    if error:
        arbitration_id &= MAX_EXTENDED_ID
    largest = MAX_EXTENDED_ID if extended else MAX_STANDARD_ID
    if not 0 <= arbitration_id <= largest:
        return (f"ID 0x{arbitration_id:X} does not fit a{'n extended' if extended else ' standard'}"
                f" frame (at most 0x{largest:X})")
    rows[r] = (stamp, arbitration_id, bus, direction, n,
               EXTENDED * bool(extended) | REMOTE * bool(remote) | ERROR * bool(error),
               tuple(data) + _PADDING[8 - n])
    return ""
