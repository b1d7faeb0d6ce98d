"""Writing a run log (MCAP) off the control loop: in a process of its own.

The loop hands each tick to :meth:`RunLogWriter.tick` (many at once: :meth:`RunLogWriter.ticks`),
and each raw CAN frame it sends or receives to :meth:`RunLogWriter.frame` (many:
:meth:`RunLogWriter.frames`); they copy the values into a slot of a preallocated block and
return: no serialization, no disk. A sender thread passes the full blocks to the writer process,
everything queued in one ``writev`` of the blocks' own memory; the writer process turns them
into messages — ticks as CDR ``cdmtool/msg/Tick`` (a block's values copied into its messages
at once, :class:`~cdmtool.runlog.messages.TickEncoder`), frames as CDR ``can_msgs/msg/Frame``
on ``/can/tx`` and ``/can/rx`` (:mod:`cdmtool.formats.can_msgs`) — and writes them: the work runs on another core and never
holds the loop's interpreter lock. It builds the MCAP chunks itself from whole blocks
(:class:`~cdmtool.formats.mcap_records.McapFile`: the records of the ``mcap`` library's format,
written with its record classes but for the messages and their indexes, built with numpy), and
a thread of its own compresses them (zstd at level
:data:`~cdmtool.formats.mcap_records.ZSTD_LEVEL`) while the next blocks are serialized. It closes the chunk in progress at least every ``flush_interval`` seconds of wall time, so that a
run killed with SIGKILL leaves everything up to that point readable
(:func:`cdmtool.runlog.reader.read_run_log` reads such a file and says it was cut); if the run's
process dies, the writer writes what it has received, leaves the file without its summary
(cut, as the run was) and ends. It ignores Ctrl-C and SIGTERM (a terminal's Ctrl-C reaches the
whole process group): the run decides when the log ends. It starts with both blocked, so that
none can kill it before it ignores them (a Ctrl-C just after the log file appears used to: a
traceback from its imports, a 0-byte log, "Broken pipe"). The file is written in place, not
through a temporary file, for that reason.

A simulation, not bound to real time, opens it ``in_process``: a thread of its own process
writes the same records (:class:`~cdmtool.runlog.writer_process.LogFile`) while the compiled
chunks run without the interpreter lock, and ticks handed over ``kept`` are read where they are.

The blocks and their transport are :mod:`cdmtool.runlog.blocks`', the messages
:mod:`cdmtool.runlog.messages`', the writer process :mod:`cdmtool.runlog.writer_process`'.
"""

from __future__ import annotations

import fcntl
import os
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

from cdmtool import interrupts
from cdmtool.errors import FileError
from cdmtool.formats.frames import (
    DIRECTION_OF_NAME,
    FRAME_ROW,
    MAX_DLC,
    MAX_EXTENDED_ID,
    MAX_STANDARD_ID,
    bad_frames,
    frame_problem,
)
from cdmtool.runlog.blocks import (
    BLOCK_FRAMES,
    BLOCK_TICKS,
    CABLE_FIELDS,
    PIPE_SIZE,
    SCALAR_FIELDS,
    Block,
    FrameBlock,
    batch_buffers,
    send_batch,
    write_some,
)
from cdmtool.runlog.schema import (
    END_POINT_FIELDS,
    EVENT_KINDS,
    EVENTS_TOPIC,
)

#: frames() of at most this many frames copies them one by one
_FEW_FRAMES = 32
#: the largest bus index a frame may carry (one byte in the block)
MAX_FRAME_BUS = 255

#: one frame in a block (a FRAME_ROW): time (s since the run's start), id, bus, direction (TX,
#: RX), dlc, flags (1 extended, 2 remote, 4 error) and 8 data bytes
_FRAME_PACK = struct.Struct("<dIBBBB8s")
assert _FRAME_PACK.size == FRAME_ROW.itemsize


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

    ``in_process``: the records are written by a thread of this process instead (what a
    simulation that is not bound to real time wants: no process to start, no pipe, and its
    compiled chunks release the interpreter lock to the thread). The file is the same; what
    differs is a crash: a process killed with SIGKILL leaves the log up to its last flush
    (``flush_interval`` of wall time), not up to its last block.
    """

    def __init__(self, path: str | Path, n_cables: int = 12, *,
                 metadata: Mapping[str, str] | None = None,
                 attachments: tuple[tuple[str, str, bytes], ...] = (),
                 start_ns: int | None = None, flush_interval: float = 0.5,
                 sender_thread: bool = True, in_process: bool = False):
        self.path = Path(path)
        #: False: no sender thread; the loop calls :meth:`pump` in its spare time
        self.sender_thread = bool(sender_thread)
        #: True: the log is written by a thread of this process, not by a writer process
        self.in_process = bool(in_process)
        self._writer: threading.Thread | None = None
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
        self._block: Block | None = None
        self._frames: FrameBlock | None = None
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
        if self.in_process:
            if self.attachments:
                self._queue.put(("attachments", tuple(self.attachments)))
            self._writer = threading.Thread(target=self._write_here, name="cdmtool-runlog-write",
                                            daemon=True)
            self._writer.start()
            return self
        # a fresh interpreter that imports only the writer process's modules (not the
        # caller's __main__, as multiprocessing's spawn would), talking through two pipes
        to_child, from_parent = os.pipe()
        to_parent, from_child = os.pipe()
        try:  # a larger pipe: the sender's write returns while the writer works
            fcntl.fcntl(from_parent, fcntl.F_SETPIPE_SZ, PIPE_SIZE)
        except (AttributeError, OSError):  # not Linux, or above /proc/sys/fs/pipe-max-size
            pass
        try:
            with interrupts.blocked_for_children():   # until _child ignores them
                self._process = subprocess.Popen(
                    [sys.executable, "-c",
                     "from cdmtool.runlog.writer_process import child; child()",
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
                self._free.put(Block(BLOCK_TICKS, self.n_cables))
                self._free_frames.put(FrameBlock(BLOCK_FRAMES))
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
        for i, name in enumerate(CABLE_FIELDS):
            cables[i] = values[name]
        block.scalars[row] = (time_s, compute_us, late_us)
        block.count = row + 1
        if block.count == BLOCK_TICKS:
            self._queue.put(block)
            self._block = None

    def ticks(self, time_s: np.ndarray, cables: np.ndarray, compute_us: np.ndarray | float = 0.0,
              late_us: np.ndarray | float = 0.0, *, kept: bool = False) -> None:
        """Record k ticks at once: ``cables`` (k, fields, n) with the per-cable fields in the
        schema's order (``TICK_CABLE_FIELDS``), ``time_s`` (k,), ``compute_us`` and
        ``late_us`` (k,) or one value for all. A few block copies instead of k calls of
        :meth:`tick` (what a simulation that runs a second of ticks at a time wants).
        ``kept``: the caller leaves ``cables`` as they are until the log is closed, so that a
        writer in this process (``in_process``) reads them where they are, not copied."""
        time_s = np.asarray(time_s, dtype=float).reshape(-1)
        k = len(time_s)
        cables = np.asarray(cables, dtype=float)
        if cables.shape != (k, len(CABLE_FIELDS), self.n_cables):
            raise ValueError(f"ticks: cables of shape {cables.shape}, not "
                             f"({k}, {len(CABLE_FIELDS)}, {self.n_cables})")
        scalars = np.empty((k, len(SCALAR_FIELDS)))
        scalars[:, 0] = time_s
        scalars[:, 1] = compute_us
        scalars[:, 2] = late_us
        if kept and self.in_process:
            if k:
                self._flush_blocks()
                self._queue.put(("tick_rows", scalars, cables))
            return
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
        """Record frames given as :data:`~cdmtool.formats.frames.FRAME_ROW` rows as they are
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
        """The end point (mm, base frame) at ``time_s``."""
        self.end_points(np.array([time_s]), np.reshape(point_mm, (1, -1)))

    def end_points(self, time_s: np.ndarray, points_mm: np.ndarray) -> None:
        """k end points at once: ``time_s`` (k,), ``points_mm`` (k, 3) — one item for the
        writer, which makes their messages (what a simulation that logs a second of ticks at a
        time wants)."""
        time_s = np.array(time_s, dtype=float).reshape(-1)
        points_mm = np.array(points_mm, dtype=float)
        if points_mm.shape != (len(time_s), len(END_POINT_FIELDS)):
            raise ValueError(f"end points of shape {points_mm.shape}, not ({len(time_s)}, "
                             f"{len(END_POINT_FIELDS)})")
        if len(time_s):
            self._flush_blocks()
            self._queue.put(("end_points", time_s, points_mm))

    def event(self, time_s: float, kind: str, reason: str) -> None:
        """A start, tare, fault, warning, stopping (a soft stop begins) or stop, with its
        reason."""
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
            self._outbox.append(batch_buffers(items))
            self._outbox.extend(("done", item) for item in items)
        if not self._outbox:
            return
        try:
            self._outbox, written = write_some(self._pipe.fileno(), self._outbox, budget)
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
        if isinstance(item, Block):
            self._free.put(item)
        elif isinstance(item, FrameBlock):
            self._free_frames.put(item)

    def close(self) -> None:
        """Write what is queued, the summary and the footer; raises FileError if writing failed."""
        if self._writer is not None:
            self._flush_blocks()
            self._queue.put(None)
            self._writer.join()
            self._writer = None
            if self._error is not None:
                raise FileError(f"cannot write run log {self.path}: {self._error}")
            return
        if self._open:
            self._open = False
            self._flush_blocks()
            try:
                os.set_blocking(self._pipe.fileno(), True)
                items = self._take_queued()
                if items:
                    self._outbox.append(batch_buffers(items))
                if self._error is None:
                    write_some(self._pipe.fileno(), self._outbox, None)
                    send_batch(self._pipe.fileno(), [None])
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

    def _take_block(self) -> Block:
        try:
            block = self._free.get_nowait()
        except queue.Empty:
            block = Block(BLOCK_TICKS, self.n_cables)
        block.count = 0
        self._block = block
        return block

    def _take_frames(self) -> FrameBlock:
        try:
            block = self._free_frames.get_nowait()
        except queue.Empty:
            block = FrameBlock(BLOCK_FRAMES)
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

        Everything queued goes in one ``writev`` (:func:`send_batch`): a pipe write releases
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
                    send_batch(pipe.fileno(), items)
                for item in items:
                    self._recycle(item)
            send_batch(pipe.fileno(), [None])
        except (OSError, EOFError) as e:  # the writer process is gone: its reason comes back
            self._error = self._error or f"the writer process stopped ({e})"
        finally:
            pipe.close()


    # -- the writer thread (in_process) --------------------------------------------------
    def _write_here(self) -> None:
        """Write the queued blocks and messages into the file, as the writer process does,
        closing the chunk in progress every ``flush_interval`` s, until told to finish (None).
        After a failure it goes on taking what is queued, so that the loop neither waits nor
        fills the memory; :meth:`close` raises the failure."""
        from cdmtool.runlog.writer_process import LogFile

        log = None
        finishing = False
        try:
            with open(self.path, "r+b") as f:
                log = LogFile(f, self.n_cables, self.metadata, self.start_ns,
                              ticks_at_once=_THREAD_TICKS)
                last_flush = time.monotonic()
                while True:
                    wait = self.flush_interval - (time.monotonic() - last_flush)
                    try:
                        item = self._queue.get(timeout=max(wait, 0.0))
                    except queue.Empty:
                        item = ()
                    if item is None:
                        finishing = True
                        log.finish()
                        break
                    if isinstance(item, Block):
                        log.write_ticks(item.cables[:item.count], item.scalars[:item.count])
                        self._recycle(item)
                    elif isinstance(item, FrameBlock):
                        log.write_item(("frames", item.count,
                                        item.bytes[:item.count * FRAME_ROW.itemsize]))
                        self._recycle(item)
                    elif item and item[0] == "tick_rows":   # ticks(kept=True): not copied
                        log.write_ticks(item[2], item[1])
                    elif item:
                        log.write_item(item)
                    if time.monotonic() - last_flush >= self.flush_interval:
                        log.flush()
                        last_flush = time.monotonic()
        except Exception as e:  # raised by close, as the writer process's failure is
            self._error = f"{getattr(e, 'strerror', None) or e}"
            while not finishing and self._queue.get() is not None:
                pass
            return
        self.ticks_written, self.frames_written = log.ticks, log.frames


#: ticks the writer thread (in_process) encodes at once: about one chunk (CHUNK_SIZE)
_THREAD_TICKS = 1000
#: blocks of each kind made at open for a loop that pumps (pump() recycles them)
_SPARE_BLOCKS = 4
#: most items in one write to the writer process (each block is two or one buffers)
_BATCH_ITEMS = 64
