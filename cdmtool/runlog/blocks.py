"""The blocks a run's loop fills (:class:`Block` of ticks, :class:`FrameBlock` of raw frames)
and how they travel to the writer process: one ``writev`` of the blocks' own memory behind a
pickled head (:func:`batch_buffers`, :func:`write_some`), read back with :func:`read_exactly`.
"""

from __future__ import annotations

import os
import pickle
import struct

import numpy as np

from cdmtool.formats.frames import FRAME_ROW
from cdmtool.runlog.schema import TICK_CABLE_FIELDS, TICK_SCALAR_FIELDS

CABLE_FIELDS = tuple(TICK_CABLE_FIELDS)
SCALAR_FIELDS = tuple(TICK_SCALAR_FIELDS)
#: ticks per block handed to the writer process
BLOCK_TICKS = 100
#: raw frames per block handed to the writer process (~50 ms of a 12-motor arm)
BLOCK_FRAMES = 1000


class Block:
    """``size`` ticks of values: per-cable fields (size, fields, n) and scalars (size, fields)."""

    def __init__(self, size: int, n_cables: int):
        self.cables = np.zeros((size, len(CABLE_FIELDS), n_cables))
        self.scalars = np.zeros((size, len(SCALAR_FIELDS)))
        self.cables.fill(0)    # faulted in now, not in the loop's tick
        self.scalars.fill(0)
        self.count = 0


class FrameBlock:
    """``size`` frames as :data:`FRAME_ROW` records in one buffer (and a numpy view of it)."""

    def __init__(self, size: int):
        self.buffer = bytearray(size * FRAME_ROW.itemsize)   # written: faulted in
        self.rows = np.frombuffer(self.buffer, dtype=FRAME_ROW)
        self.bytes = memoryview(self.buffer)
        self.times = self.rows["time_s"]
        self.count = 0


#: bytes the pipe to the writer process holds (Linux's default 64 kB is less than a block)
PIPE_SIZE = 1 << 20


def batch_buffers(items: list) -> list:
    """The buffers of one write to the writer process: the length of a pickled head (8 bytes),
    the head (a block is ``("ticks", n)`` or ``("frames", n)``, anything else itself), then the
    blocks' values as raw bytes (their own memory, not copied), in order."""
    head, buffers = [], []
    for item in items:
        if isinstance(item, Block):
            n = item.count
            head.append(("ticks", n))
            buffers += [memoryview(item.cables[:n]).cast("B"),
                        memoryview(item.scalars[:n]).cast("B")]
        elif isinstance(item, FrameBlock):
            head.append(("frames", item.count))
            buffers.append(memoryview(item.buffer)[:item.count * FRAME_ROW.itemsize])
        else:
            head.append(item)
    head_bytes = pickle.dumps(head, protocol=pickle.HIGHEST_PROTOCOL)
    return [struct.pack("<Q", len(head_bytes)) + head_bytes, *buffers]


def write_some(fd: int, entries: list, budget: int | None) -> tuple[list, list]:
    """Write ``entries`` (lists of buffers, and ``("done", item)`` markers) to ``fd`` until
    about ``budget`` bytes are written (None: all), the descriptor would block (non-blocking),
    or none are left; returns what is left and the items of the markers passed (all written
    before them: theirs to recycle)."""
    flat = []
    for entry in entries:
        if isinstance(entry, list):
            flat.extend(entry)
        else:
            flat.append(entry)
    done = []
    written_total = 0
    while flat:
        if isinstance(flat[0], tuple):
            done.append(flat.pop(0)[1])
            continue
        if budget is not None and written_total >= budget:
            break
        chunk = []
        for entry in flat:
            if isinstance(entry, tuple) or len(chunk) == IOV_MAX:
                break
            chunk.append(entry)
        try:
            written = os.writev(fd, chunk)
        except BlockingIOError:
            break
        written_total += written
        while flat and not isinstance(flat[0], tuple) and written >= len(flat[0]):
            written -= len(flat[0])
            flat.pop(0)
        if written:
            flat[0] = memoryview(flat[0])[written:]
    return flat, done


#: buffers in one writev (Linux's IOV_MAX)
IOV_MAX = 1024


def send_batch(fd: int, items: list) -> None:
    """Write queued items to the writer process (blocking): :func:`batch_buffers`."""
    write_some(fd, batch_buffers(items), None)


def read_exactly(fd: int, size: int, into: np.ndarray | None = None) -> bytearray | None:
    """``size`` bytes from the pipe (into the start of ``into``'s memory, if given);
    EOFError when the run's process is gone."""
    buffer = bytearray(size) if into is None else None
    view = memoryview(buffer if into is None else into).cast("B")
    got = 0
    while got < size:
        k = os.readv(fd, [view[got:size]])
        if k == 0:
            raise EOFError
        got += k
    return buffer

