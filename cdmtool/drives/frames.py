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


def frame_rows(n: int) -> np.ndarray:
    """``n`` zeroed rows, every page written now, not on first use in the loop."""
    rows = np.zeros(n, dtype=FRAME_ROW)
    rows.fill(0)
    return rows
