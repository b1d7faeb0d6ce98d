"""Writing a run log (MCAP) off the control loop: in a process of its own.

The loop hands each tick to :meth:`RunLogWriter.tick` (many at once: :meth:`RunLogWriter.ticks`),
and each raw CAN frame it sends or receives to :meth:`RunLogWriter.frame` (many:
:meth:`RunLogWriter.frames`); they copy the values into a slot of a preallocated block and
return: no serialization, no disk. A sender thread passes the full blocks to the writer process,
everything queued in one ``writev`` of the blocks' own memory; the writer process turns them
into messages — ticks as JSON (one orjson call a tick over dicts built once,
:class:`TickEncoder`), frames as CDR ``can_msgs/msg/Frame`` on ``/can/tx`` and ``/can/rx``
(:mod:`cdmtool.io.can_msgs`) — and writes them: the work runs on another core and never
holds the loop's interpreter lock. It builds the MCAP chunks itself from whole blocks
(:class:`~cdmtool.io.mcap_records.McapFile`: the records of the ``mcap`` library's format,
written with its record classes but for the messages and their indexes, built with numpy), and
a thread of its own compresses them (zstd at level
:data:`~cdmtool.io.mcap_records.ZSTD_LEVEL`) while the next blocks are serialized. It closes the chunk in progress at least every ``flush_interval`` seconds of wall time, so that a
run killed with SIGKILL leaves everything up to that point readable
(:func:`cdmtool.runlog.reader.read_run_log` reads such a file and says it was cut); if the run's
process dies, the writer writes what it has received, leaves the file without its summary
(cut, as the run was) and ends. It ignores Ctrl-C and SIGTERM (a terminal's Ctrl-C reaches the
whole process group): the run decides when the log ends. It starts with both blocked, so that
none can kill it before it ignores them (a Ctrl-C just after the log file appears used to: a
traceback from its imports, a 0-byte log, "Broken pipe"). The file is written in place, not
through a temporary file, for that reason.
"""

from __future__ import annotations

import fcntl
import os
import pickle
import queue
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np
import orjson

from cdmtool import interrupts
from cdmtool.io.frames import (
    DIRECTION_OF_NAME,
    ERROR,
    EXTENDED,
    FRAME_ROW,
    MAX_DLC,
    MAX_EXTENDED_ID,
    MAX_STANDARD_ID,
    REMOTE,
    RX,
    bad_frames,
    frame_problem,
)
from cdmtool.errors import FileError
from cdmtool.io import can_msgs
from cdmtool.io.mcap_records import MESSAGE_HEAD_SIZE as _HEAD
from cdmtool.io.mcap_records import McapFile, message_heads
from cdmtool.runlog.schema import (
    END_POINT_FIELDS,
    END_POINT_SCHEMA,
    END_POINT_TOPIC,
    EVENT_KINDS,
    EVENT_SCHEMA,
    EVENTS_TOPIC,
    METADATA_NAME,
    PROFILE,
    TICK_CABLE_FIELDS,
    TICK_SCALAR_FIELDS,
    TICK_TOPIC,
    TIME_ZERO_KEY,
    schema_bytes,
    tick_schema,
)

_CABLE_FIELDS = tuple(TICK_CABLE_FIELDS)
_SCALAR_FIELDS = tuple(TICK_SCALAR_FIELDS)
#: ticks per block handed to the writer process
BLOCK_TICKS = 100
#: raw frames per block handed to the writer process (~50 ms of a 12-motor arm)
BLOCK_FRAMES = 1000
#: frames() of at most this many frames copies them one by one
_FEW_FRAMES = 32
#: the largest bus index a frame may carry (one byte in the block)
MAX_FRAME_BUS = 255

#: one frame in a block (a FRAME_ROW): time (s since the run's start), id, bus, direction (TX,
#: RX), dlc, flags (1 extended, 2 remote, 4 error) and 8 data bytes
_FRAME_PACK = struct.Struct("<dIBBBB8s")
assert _FRAME_PACK.size == FRAME_ROW.itemsize


class _Block:
    """``size`` ticks of values: per-cable fields (size, fields, n) and scalars (size, fields)."""

    def __init__(self, size: int, n_cables: int):
        self.cables = np.zeros((size, len(_CABLE_FIELDS), n_cables))
        self.scalars = np.zeros((size, len(_SCALAR_FIELDS)))
        self.cables.fill(0)    # faulted in now, not in the loop's tick
        self.scalars.fill(0)
        self.count = 0


class _FrameBlock:
    """``size`` frames as :data:`FRAME_ROW` records in one buffer (and a numpy view of it)."""

    def __init__(self, size: int):
        self.buffer = bytearray(size * FRAME_ROW.itemsize)   # written: faulted in
        self.rows = np.frombuffer(self.buffer, dtype=FRAME_ROW)
        self.bytes = memoryview(self.buffer)
        self.times = self.rows["time_s"]
        self.count = 0


def _frame_problem(direction: str, bus: int, arbitration_id: int, n_data: int,
                   is_extended: bool, dlc: int | None) -> str:
    """Why a frame cannot be logged."""
    if direction not in DIRECTION_OF_NAME:
        return f"frame direction must be 'tx' or 'rx', not {direction!r}"
    if n_data <= 8 and not 0 <= bus <= MAX_FRAME_BUS:
        return f"bus index {bus} is outside 0…{MAX_FRAME_BUS}"
    return frame_problem(arbitration_id, is_extended, n_data, dlc)


def _per_frame(values, k: int) -> list:
    """Per-frame values (k of them, or one for all) as k Python numbers."""
    values = np.asarray(values)
    return values.reshape(-1).tolist() if values.ndim else [values.item()] * k


class RunLogWriter:
    """One run's MCAP log: ``with RunLogWriter(path, metadata=…) as log: log.tick(…)``.

    ``metadata``: the ``cdmtool`` metadata record (string values); ``attachments``:
    (name, media type, bytes) — the profile and the config; ``start_ns``: the wall-clock time of
    the run's time 0 (default now), so that message log times are real times.
    """

    def __init__(self, path: str | Path, n_cables: int = 12, *,
                 metadata: Mapping[str, str] | None = None,
                 attachments: tuple[tuple[str, str, bytes], ...] = (),
                 start_ns: int | None = None, flush_interval: float = 0.5,
                 sender_thread: bool = True):
        self.path = Path(path)
        #: False: no sender thread; the loop calls :meth:`pump` in its spare time
        self.sender_thread = bool(sender_thread)
        self._outbox: list = []       # pump's buffers not yet written, and blocks to recycle
        self._open = False            # without a sender thread: open, pump() may write
        self.n_cables = n_cables
        self.metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        self.attachments = attachments
        self.start_ns = time.time_ns() if start_ns is None else int(start_ns)
        self.flush_interval = float(flush_interval)
        self.ticks_written = 0
        self.frames_written = 0
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._free: queue.SimpleQueue = queue.SimpleQueue()
        self._free_frames: queue.SimpleQueue = queue.SimpleQueue()
        self._block: _Block | None = None
        self._frames: _FrameBlock | None = None
        self._sender: threading.Thread | None = None
        self._process = None
        self._pipe = None
        self._result = None
        self._error: str | None = None

    # -- the loop's side -------------------------------------------------------------------
    def open(self) -> RunLogWriter:
        """Create the file (never over an existing one), start the writer process, which
        writes the header, schemas and metadata, and the sender thread (the attachments go
        first through it)."""
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "xb"):
                pass
        except FileExistsError:
            raise FileError(f"run log {self.path} already exists; choose another name") from None
        except OSError as e:
            raise FileError(f"cannot write run log {self.path}: {e.strerror or e}") from None
        # a fresh interpreter that imports only this module (not the caller's __main__, as
        # multiprocessing's spawn would), talking through two pipes
        to_child, from_parent = os.pipe()
        to_parent, from_child = os.pipe()
        try:  # a larger pipe: the sender's write returns while the writer works
            fcntl.fcntl(from_parent, fcntl.F_SETPIPE_SZ, _PIPE_SIZE)
        except (AttributeError, OSError):  # not Linux, or above /proc/sys/fs/pipe-max-size
            pass
        try:
            with interrupts.blocked_for_children():   # until _child ignores them
                self._process = subprocess.Popen(
                    [sys.executable, "-c", "from cdmtool.runlog.writer import _child; _child()",
                     str(to_child), str(from_child)], pass_fds=(to_child, from_child))
        except OSError as e:
            for fd in (to_child, from_parent, to_parent, from_child):
                os.close(fd)
            raise FileError(f"cannot start the run log's writer: {e.strerror or e}") from None
        os.close(to_child)
        os.close(from_child)
        self._pipe = Connection(from_parent, readable=False)
        self._result = Connection(to_parent, writable=False)
        try:
            self._pipe.send((str(self.path), self.n_cables, self.metadata, self.start_ns,
                             self.flush_interval))
        except OSError:  # the writer died before reading its settings
            self._process.kill()
            self._process.wait()
            self._pipe.close()
            self._result.close()
            raise FileError(f"cannot write run log {self.path}: its writer process did not "
                            "start") from None
        # the attachments (a profile of megabytes) go first through the sender, so that the
        # run does not wait for the writer process to start and read them
        if self.attachments:
            self._queue.put(("attachments", tuple(self.attachments)))
        if self.sender_thread:
            self._sender = threading.Thread(target=self._send, name="cdmtool-runlog-send",
                                            daemon=True)
            self._sender.start()
        else:
            os.set_blocking(self._pipe.fileno(), False)
            self._open = True
            for _ in range(_SPARE_BLOCKS):   # the loop's blocks, faulted in before it
                self._free.put(_Block(BLOCK_TICKS, self.n_cables))
                self._free_frames.put(_FrameBlock(BLOCK_FRAMES))
        return self

    def __enter__(self) -> RunLogWriter:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def tick(self, time_s: float, values: Mapping[str, np.ndarray], compute_us: float = 0.0,
             late_us: float = 0.0) -> None:
        """Record one tick: ``values`` maps every per-cable field of the schema to its (n,)
        array. Copies and returns; the writer process does the rest."""
        block = self._block
        if block is None:
            block = self._take_block()
        row = block.count
        cables = block.cables[row]
        for i, name in enumerate(_CABLE_FIELDS):
            cables[i] = values[name]
        block.scalars[row] = (time_s, compute_us, late_us)
        block.count = row + 1
        if block.count == BLOCK_TICKS:
            self._queue.put(block)
            self._block = None

    def ticks(self, time_s: np.ndarray, cables: np.ndarray, compute_us: np.ndarray | float = 0.0,
              late_us: np.ndarray | float = 0.0) -> None:
        """Record k ticks at once: ``cables`` (k, fields, n) with the per-cable fields in the
        schema's order (``TICK_CABLE_FIELDS``), ``time_s`` (k,), ``compute_us`` and
        ``late_us`` (k,) or one value for all. A few block copies instead of k calls of
        :meth:`tick` (what a simulation that runs a second of ticks at a time wants)."""
        time_s = np.asarray(time_s, dtype=float).reshape(-1)
        k = len(time_s)
        cables = np.asarray(cables, dtype=float)
        if cables.shape != (k, len(_CABLE_FIELDS), self.n_cables):
            raise ValueError(f"ticks: cables of shape {cables.shape}, not "
                             f"({k}, {len(_CABLE_FIELDS)}, {self.n_cables})")
        scalars = np.empty((k, len(_SCALAR_FIELDS)))
        scalars[:, 0] = time_s
        scalars[:, 1] = compute_us
        scalars[:, 2] = late_us
        done = 0
        while done < k:
            block = self._block if self._block is not None else self._take_block()
            m = min(k - done, BLOCK_TICKS - block.count)
            block.cables[block.count:block.count + m] = cables[done:done + m]
            block.scalars[block.count:block.count + m] = scalars[done:done + m]
            block.count += m
            done += m
            if block.count == BLOCK_TICKS:
                self._queue.put(block)
                self._block = None

    def frame(self, direction: str, time_s: float, bus: int, arbitration_id: int,
              data: bytes, *, is_extended: bool = False, is_rtr: bool = False,
              is_error: bool = False, dlc: int | None = None) -> None:
        """Record one raw CAN frame sent (``direction`` ``"tx"``) or received (``"rx"``) on
        bus ``bus`` (0…255) at ``time_s`` (s since the run's start, the ticks' clock):
        ``/can/tx`` or ``/can/rx``, log time = the frame's time. ``dlc`` defaults to
        ``len(data)``. Copies and returns (about a microsecond); ValueError for a frame CAN
        cannot carry."""
        d = DIRECTION_OF_NAME.get(direction)
        n = len(data)
        if (d is None or n > 8 or not 0 <= bus <= MAX_FRAME_BUS
                or not 0 <= arbitration_id <= (MAX_EXTENDED_ID if is_extended
                                               else MAX_STANDARD_ID)
                or (dlc is not None and not 0 <= dlc <= MAX_DLC)):
            raise ValueError(_frame_problem(direction, bus, arbitration_id, n, is_extended, dlc))
        block = self._frames
        if block is None:
            block = self._take_frames()
        row = block.count
        _FRAME_PACK.pack_into(block.buffer, row * 24, time_s, arbitration_id, bus, d,
                              n if dlc is None else dlc,
                              is_extended | is_rtr << 1 | is_error << 2, data)
        block.count = row + 1
        if row + 1 == BLOCK_FRAMES:
            self._queue.put(block)
            self._frames = None

    def frames(self, direction: str, time_s: np.ndarray, bus: np.ndarray | int,
               arbitration_id: np.ndarray, data: np.ndarray, *, dlc: np.ndarray | int | None = None,
               is_extended: np.ndarray | bool = False, is_rtr: np.ndarray | bool = False,
               is_error: np.ndarray | bool = False) -> None:
        """Record k frames of one direction at once: ``time_s``, ``arbitration_id`` (k,),
        ``bus`` (k,) or one bus, ``data`` (k, ≤ 8) uint8; ``dlc`` defaults to data's width.
        A few frames go one by one through :meth:`frame` (numpy's calls cost more), many
        through numpy."""
        time_s = np.asarray(time_s, dtype=float).reshape(-1)
        k = len(time_s)
        data = np.asarray(data, dtype=np.uint8).reshape(k, -1)
        width = data.shape[1]
        if k <= _FEW_FRAMES:
            frame = self.frame
            for t, b, a, payload, e, r, x, n in zip(
                    time_s.tolist(), _per_frame(bus, k), _per_frame(arbitration_id, k),
                    [bytes(row) for row in data], _per_frame(is_extended, k),
                    _per_frame(is_rtr, k), _per_frame(is_error, k),
                    _per_frame(width if dlc is None else dlc, k)):
                frame(direction, t, b, a, payload, is_extended=e, is_rtr=r, is_error=x, dlc=n)
            return
        bus = np.broadcast_to(np.asarray(bus, dtype=np.int64), (k,))
        ids = np.broadcast_to(np.asarray(arbitration_id, dtype=np.int64), (k,))
        ext = np.broadcast_to(np.asarray(is_extended, dtype=bool), (k,))
        dlc = np.broadcast_to(np.asarray(width if dlc is None else dlc, dtype=np.int64), (k,))
        bad = (bus < 0) | (bus > MAX_FRAME_BUS) | bad_frames(ids, ext, dlc)
        if direction not in DIRECTION_OF_NAME or width > 8 or bad.any():
            i = int(np.argmax(bad)) if bad.any() else 0
            raise ValueError(_frame_problem(direction, int(bus[i]) if k else 0,
                                            int(ids[i]) if k else 0, width, bool(ext[i])
                                            if k else False, int(dlc[i]) if k else None))
        rows = np.zeros(k, dtype=FRAME_ROW)
        rows["time_s"] = time_s
        rows["id"] = ids
        rows["bus"] = bus
        rows["direction"] = DIRECTION_OF_NAME[direction]
        rows["dlc"] = dlc
        rows["flags"] = (ext.astype(np.uint8)
                         | np.asarray(is_rtr, dtype=np.uint8) << 1
                         | np.asarray(is_error, dtype=np.uint8) << 2)
        rows["data"][:, :width] = data
        self.frame_rows(rows)

    def frame_rows(self, rows: np.ndarray, since: float = 0.0) -> None:
        """Record frames given as :data:`~cdmtool.io.frames.FRAME_ROW` rows as they are
        (what :class:`~cdmtool.drives.link.ArmLink` hands its ``on_frames``), their
        ``time_s`` less ``since`` (s since the run's start). The rows are trusted: made by
        the link or :meth:`frames`, which check what CAN can carry."""
        k = len(rows)
        size = FRAME_ROW.itemsize
        raw = rows.view(np.uint8)    # copied as bytes: a third of numpy's record copy
        done = 0
        while done < k:
            block = self._frames if self._frames is not None else self._take_frames()
            row = block.count
            m = min(k - done, BLOCK_FRAMES - row)
            block.bytes[row * size:(row + m) * size] = raw[done * size:(done + m) * size]
            if since:
                block.times[row:row + m] -= since
            block.count += m
            done += m
            if block.count == BLOCK_FRAMES:
                self._queue.put(block)
                self._frames = None

    def end_point(self, time_s: float, point_mm: np.ndarray) -> None:
        self._flush_blocks()
        self._queue.put((END_POINT_TOPIC, time_s, {"time_s": float(time_s), **{
            k: float(v) for k, v in zip(END_POINT_FIELDS, point_mm)}}))

    def event(self, time_s: float, kind: str, reason: str) -> None:
        """A start, tare, fault, warning or stop, with its reason."""
        if kind not in EVENT_KINDS:
            raise ValueError(f"unknown event kind {kind!r}")
        self._flush_blocks()
        self._queue.put((EVENTS_TOPIC, time_s, {"time_s": float(time_s), "kind": kind,
                                                "reason": str(reason)}))

    def pump(self, budget: int = 1 << 18) -> None:
        """Without a sender thread: pass what is queued to the writer process, at most about
        ``budget`` bytes, never blocking (what the pipe does not take now goes on the next
        call). A loop calls it after its tick's work, instead of a thread that would take the
        interpreter lock from it."""
        if not self._open or self._error is not None:
            return
        items = self._take_queued()
        if items:
            self._outbox.append(_batch_buffers(items))
            self._outbox.extend(("done", item) for item in items)
        if not self._outbox:
            return
        try:
            self._outbox, written = _write_some(self._pipe.fileno(), self._outbox, budget)
        except OSError as e:   # the writer process is gone: its reason comes back at close
            self._error = f"the writer process stopped ({e})"
            self._outbox, written = [], []
        for item in written:
            self._recycle(item)

    def _take_queued(self, most: int | None = None) -> list:
        """What is queued now (at most ``most`` items), without waiting; the queue has one
        reader (the sender thread, or the loop that pumps)."""
        items = []
        q = self._queue
        while not q.empty() and (most is None or len(items) < most):
            items.append(q.get_nowait())
        return items

    def _recycle(self, item) -> None:
        if isinstance(item, _Block):
            self._free.put(item)
        elif isinstance(item, _FrameBlock):
            self._free_frames.put(item)

    def close(self) -> None:
        """Write what is queued, the summary and the footer; raises FileError if writing failed."""
        if self._open:
            self._open = False
            self._flush_blocks()
            try:
                os.set_blocking(self._pipe.fileno(), True)
                items = self._take_queued()
                if items:
                    self._outbox.append(_batch_buffers(items))
                if self._error is None:
                    _write_some(self._pipe.fileno(), self._outbox, None)
                    _send_batch(self._pipe.fileno(), [None])
            except OSError as e:
                self._error = self._error or f"the writer process stopped ({e})"
            finally:
                self._outbox = []
                self._pipe.close()
            self._finish()
            return
        if self._sender is None:
            return
        self._flush_blocks()
        self._queue.put(None)
        self._sender.join()
        self._sender = None
        self._finish()

    def _finish(self) -> None:
        """The writer process's outcome: its counts, or a FileError."""
        try:
            message = self._result.recv()
        except EOFError:
            message = self._error or "the writer process ended unexpectedly"
        self._process.wait()
        self._result.close()
        if isinstance(message, tuple):
            self.ticks_written, self.frames_written = message[1], message[2]
            return
        raise FileError(f"cannot write run log {self.path}: {message}")

    def _take_block(self) -> _Block:
        try:
            block = self._free.get_nowait()
        except queue.Empty:
            block = _Block(BLOCK_TICKS, self.n_cables)
        block.count = 0
        self._block = block
        return block

    def _take_frames(self) -> _FrameBlock:
        try:
            block = self._free_frames.get_nowait()
        except queue.Empty:
            block = _FrameBlock(BLOCK_FRAMES)
        block.count = 0
        self._frames = block
        return block

    def _flush_blocks(self) -> None:
        """Hand over partly filled blocks, keeping the channels in time order."""
        if self._block is not None and self._block.count:
            self._queue.put(self._block)
            self._block = None
        if self._frames is not None and self._frames.count:
            self._queue.put(self._frames)
            self._frames = None

    # -- the sender thread -----------------------------------------------------------------
    def _send(self) -> None:
        """Pass the queued blocks and messages to the writer process, then tell it to finish.

        Everything queued goes in one ``writev`` (:func:`_send_batch`): a pipe write releases
        the interpreter lock, and while the loop computes, taking it back waits for the loop's
        switch interval (5 ms), so a write a block would cap the log at a block per 5 ms
        (20,000 ticks/s); the blocks' memory is written as it is, never copied under the lock."""
        pipe = self._pipe
        try:
            done = False
            while not done:
                items = [self._queue.get()]
                items += self._take_queued(_BATCH_ITEMS - 1)
                if None in items:
                    done = True
                    items = items[:items.index(None)]
                if self._error is None:
                    _send_batch(pipe.fileno(), items)
                for item in items:
                    self._recycle(item)
            _send_batch(pipe.fileno(), [None])
        except (OSError, EOFError) as e:  # the writer process is gone: its reason comes back
            self._error = self._error or f"the writer process stopped ({e})"
        finally:
            pipe.close()


#: blocks of each kind made at open for a loop that pumps (pump() recycles them)
_SPARE_BLOCKS = 4
#: most items in one write to the writer process (each block is two or one buffers)
_BATCH_ITEMS = 64
#: bytes the pipe to the writer process holds (Linux's default 64 kB is less than a block)
_PIPE_SIZE = 1 << 20


def _batch_buffers(items: list) -> list:
    """The buffers of one write to the writer process: the length of a pickled head (8 bytes),
    the head (a block is ``("ticks", n)`` or ``("frames", n)``, anything else itself), then the
    blocks' values as raw bytes (their own memory, not copied), in order."""
    head, buffers = [], []
    for item in items:
        if isinstance(item, _Block):
            n = item.count
            head.append(("ticks", n))
            buffers += [memoryview(item.cables[:n]).cast("B"),
                        memoryview(item.scalars[:n]).cast("B")]
        elif isinstance(item, _FrameBlock):
            head.append(("frames", item.count))
            buffers.append(memoryview(item.buffer)[:item.count * FRAME_ROW.itemsize])
        else:
            head.append(item)
    head_bytes = pickle.dumps(head, protocol=pickle.HIGHEST_PROTOCOL)
    return [struct.pack("<Q", len(head_bytes)) + head_bytes, *buffers]


def _write_some(fd: int, entries: list, budget: int | None) -> tuple[list, list]:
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
            if isinstance(entry, tuple) or len(chunk) == _IOV_MAX:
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
_IOV_MAX = 1024


def _send_batch(fd: int, items: list) -> None:
    """Write queued items to the writer process (blocking): :func:`_batch_buffers`."""
    _write_some(fd, _batch_buffers(items), None)


def _read_exactly(fd: int, size: int, into: np.ndarray | None = None) -> bytearray | None:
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


def _receive_batch(fd: int, encoder: TickEncoder, mcap: McapFile,
                   channels: _Channels) -> list:
    """Read one :func:`_send_batch`: ticks are read into ``encoder`` and written at once;
    returns the other items, frames as ``("frames", n, rows)``."""
    (size,) = struct.unpack("<Q", _read_exactly(fd, 8))
    items = []
    for item in pickle.loads(_read_exactly(fd, size)):
        if isinstance(item, tuple) and item[0] == "ticks":
            n = item[1]
            _read_exactly(fd, encoder.cables[:n].nbytes, encoder.cables)
            _read_exactly(fd, encoder.scalars[:n].nbytes, encoder.scalars)
            write_ticks(mcap, channels, encoder, n)
        elif isinstance(item, tuple) and item[0] == "frames":
            items.append(("frames", item[1], _read_exactly(fd, item[1] * FRAME_ROW.itemsize)))
        else:
            items.append(item)
    return items


# -- the writer process: messages of a block at a time ----------------------------------------

class TickEncoder:
    """The JSON of ticks a block at a time: one dict a tick, built once, whose per-cable
    values are numpy views of :attr:`cables`, so that a block costs its scalars and one
    ``orjson.dumps`` a tick — the bytes ``orjson.dumps`` makes of the tick's dict of floats
    (scalars, then per-cable arrays; numpy floats are written as Python's)."""

    def __init__(self, n_cables: int, size: int = BLOCK_TICKS):
        self.cables = np.zeros((size, len(_CABLE_FIELDS), n_cables))
        self.scalars = np.zeros((size, len(_SCALAR_FIELDS)))
        self._dicts = [dict.fromkeys(_SCALAR_FIELDS, 0.0)
                       | {name: self.cables[k, j] for j, name in enumerate(_CABLE_FIELDS)}
                       for k in range(size)]

    def messages(self, n: int) -> list[bytes]:
        """The JSON of the first ``n`` ticks of :attr:`cables` and :attr:`scalars`."""
        dicts = self._dicts[:n]
        for message, row in zip(dicts, self.scalars[:n].tolist()):
            message.update(zip(_SCALAR_FIELDS, row))
        dumps, option = orjson.dumps, orjson.OPT_SERIALIZE_NUMPY
        return [dumps(message, option=option) for message in dicts]


def tick_messages(cables: np.ndarray, scalars: np.ndarray) -> list[bytes]:
    """The JSON of n ticks: (n, fields, cables) and (n, scalars) values."""
    encoder = TickEncoder(cables.shape[2], len(scalars))
    encoder.cables[:] = cables
    encoder.scalars[:] = scalars
    return encoder.messages(len(scalars))


class _Channels:
    """The writer process's channels and sequence numbers; the frames' channels are registered
    when the first frames come."""

    def __init__(self, mcap: McapFile, n_cables: int, start_ns: int):
        self.mcap = mcap
        self.start_ns = start_ns
        self.ids: dict[str, int] = {}
        for topic, schema in ((TICK_TOPIC, tick_schema(n_cables)),
                              (END_POINT_TOPIC, END_POINT_SCHEMA),
                              (EVENTS_TOPIC, EVENT_SCHEMA)):
            sid = mcap.register_schema(schema["title"], "jsonschema", schema_bytes(schema))
            self.ids[topic] = mcap.register_channel(topic, "json", sid)
        self.ticks = 0
        #: frames written per direction (TX, RX): their sequence numbers
        self.frames = np.zeros(2, dtype=np.int64)

    def frame_channels(self) -> tuple[int, int]:
        if can_msgs.TX_TOPIC not in self.ids:
            sid = self.mcap.register_schema(can_msgs.SCHEMA_NAME, can_msgs.SCHEMA_ENCODING,
                                            can_msgs.SCHEMA)
            meta = {TIME_ZERO_KEY: str(self.start_ns), "frame_id": "bus index"}
            for topic in (can_msgs.TX_TOPIC, can_msgs.RX_TOPIC):
                self.ids[topic] = self.mcap.register_channel(
                    topic, can_msgs.MESSAGE_ENCODING, sid, meta)
        return self.ids[can_msgs.TX_TOPIC], self.ids[can_msgs.RX_TOPIC]


def _log_times(start_ns: int, time_s: np.ndarray) -> np.ndarray:
    """Log times (ns since the epoch) of times since the run's start, rounded to the ns."""
    return start_ns + np.rint(np.asarray(time_s) * 1e9).astype(np.int64)


def write_ticks(mcap: McapFile, channels: _Channels, encoder: TickEncoder, n: int) -> None:
    """The first n ticks of ``encoder``'s buffers as /cdmtool/tick messages."""
    messages = encoder.messages(n)
    sizes = np.fromiter(map(len, messages), dtype=np.int64, count=n)
    log_time = _log_times(channels.start_ns, encoder.scalars[:n, 0])
    heads = message_heads(channels.ids[TICK_TOPIC], channels.ticks + np.arange(n), log_time,
                           sizes).tobytes()
    pieces: list[bytes] = [b""] * (2 * n)
    pieces[0::2] = [heads[i:i + _HEAD] for i in range(0, n * _HEAD, _HEAD)]
    pieces[1::2] = messages
    mcap.add_records(b"".join(pieces), channels.ids[TICK_TOPIC], log_time, _HEAD + sizes)
    channels.ticks += n


def write_frames(mcap: McapFile, channels: _Channels, rows: np.ndarray) -> None:
    """Frames (:data:`FRAME_ROW` rows) as /can/tx and /can/rx messages, log time = stamp."""
    n = len(rows)
    tx, rx = channels.frame_channels()
    stamp = _log_times(channels.start_ns, rows["time_s"])
    flags = rows["flags"]
    payload = can_msgs.encode_frames(stamp, rows["bus"], rows["id"], rows["dlc"],
                                       rows["data"], is_extended=(flags & EXTENDED) > 0,
                                       is_rtr=(flags & REMOTE) > 0,
                                       is_error=(flags & ERROR) > 0)
    rx_rows = rows["direction"] == RX
    sequence = np.empty(n, dtype=np.int64)
    for d, mask in enumerate((~rx_rows, rx_rows)):
        k = int(mask.sum())
        sequence[mask] = channels.frames[d] + np.arange(k)
        channels.frames[d] += k
    heads = message_heads(np.where(rx_rows, rx, tx), sequence % 2**32, stamp,
                           can_msgs.MESSAGE_SIZE)
    records = np.concatenate([heads.view(np.uint8).reshape(n, _HEAD), payload], axis=1)
    mcap.add_records(records.tobytes(), np.where(rx_rows, rx, tx), stamp,
                     _HEAD + can_msgs.MESSAGE_SIZE)


def _child() -> None:
    """Entry point of the writer process: its two pipes' descriptors are its arguments; the
    first message holds what :func:`_serve` needs."""
    pipe = Connection(int(sys.argv[1]), writable=False)
    result = Connection(int(sys.argv[2]), readable=False)
    interrupts.unblock_ignored()   # blocked since its start (RunLogWriter.open)
    try:
        settings = pipe.recv()
    except EOFError:
        return
    _serve(*settings, pipe, result)


def _serve(path: str, n_cables: int, metadata: dict[str, str], start_ns: int,
           flush_interval: float, pipe, result) -> None:
    """The writer process: MCAP out of what comes through ``pipe``; sends
    ``("ok", ticks, frames)`` or an error message through ``result`` at the end."""
    channels = None
    fd = pipe.fileno()
    try:
        with open(path, "r+b") as f:
            mcap = McapFile(f)
            mcap.start(profile=PROFILE, library="cdmtool")
            channels = _Channels(mcap, n_cables, start_ns)
            encoder = TickEncoder(n_cables)
            mcap.add_metadata(METADATA_NAME, metadata)
            mcap.flush()
            last_flush = time.monotonic()
            finished = False
            while True:
                try:
                    items = _receive_batch(fd, encoder, mcap, channels) if pipe.poll(
                        flush_interval) else []
                except EOFError:  # the run's process died: keep what came, cut like the run
                    break
                if None in items:
                    finished = True
                for item in items:
                    if item is not None:
                        _write(mcap, channels, item)
                if finished:
                    break
                now = time.monotonic()
                if now - last_flush >= flush_interval:
                    mcap.flush()
                    last_flush = now
            if finished:
                mcap.finish()
            else:
                mcap.flush()
    except Exception as e:  # reported to the run, which raises it as a FileError
        _report(result, f"{getattr(e, 'strerror', None) or e}")
        return
    _report(result, ("ok", channels.ticks, int(channels.frames.sum())))


def _report(result, message) -> None:
    """Send the run the outcome; a run that is gone (killed, or interrupted before it read
    it) is not an error of the writer's: nothing is printed."""
    try:
        result.send(message)
    except OSError:
        pass


def _write(mcap: McapFile, channels: _Channels, item: tuple) -> None:
    """Write one item from the pipe but ticks: the attachments, a block of frames, an end
    point or an event."""
    if item[0] == "attachments":
        for name, media_type, data in item[1]:
            mcap.add_attachment(channels.start_ns, channels.start_ns, name, media_type, data)
        return
    if item[0] == "frames":
        write_frames(mcap, channels, np.frombuffer(item[2], dtype=FRAME_ROW, count=item[1]))
        return
    topic, time_s, message = item
    t = channels.start_ns + round(time_s * 1e9)  # as _log_times: to the ns, half to even
    mcap.add_message(channels.ids[topic], t, orjson.dumps(message))
