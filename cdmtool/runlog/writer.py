"""Writing a run log (MCAP) off the control loop: in a process of its own.

The loop hands each tick to :meth:`RunLogWriter.tick`, which copies the values into a slot of a
preallocated block and returns: no serialization, no disk. A sender thread passes full blocks
through a pipe to the writer process, which turns them into JSON messages and writes them: the
work runs on another core and never holds the loop's interpreter lock. The writer closes the
MCAP chunk in progress at least every ``flush_interval`` seconds of wall time, so that a run
killed with SIGKILL leaves everything up to that point readable
(:func:`cdmtool.runlog.reader.read_run_log` reads such a file and says it was cut); if the run's
process dies, the writer writes what it has received, leaves the file without its summary
(cut, as the run was) and ends. It ignores Ctrl-C and SIGTERM (a terminal's Ctrl-C reaches the
whole process group): the run decides when the log ends. The file is written in place, not
through a temporary file, for that reason.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np
import orjson

from cdmtool.errors import FileError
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
    schema_bytes,
    tick_schema,
)

_CABLE_FIELDS = tuple(TICK_CABLE_FIELDS)
_SCALAR_FIELDS = tuple(TICK_SCALAR_FIELDS)
#: ticks per block handed to the writer process
BLOCK_TICKS = 100


class _Block:
    """``size`` ticks of values: per-cable fields (size, fields, n) and scalars (size, fields)."""

    def __init__(self, size: int, n_cables: int):
        self.cables = np.zeros((size, len(_CABLE_FIELDS), n_cables))
        self.scalars = np.zeros((size, len(_SCALAR_FIELDS)))
        self.count = 0


class RunLogWriter:
    """One run's MCAP log: ``with RunLogWriter(path, metadata=…) as log: log.tick(…)``.

    ``metadata``: the ``cdmtool`` metadata record (string values); ``attachments``:
    (name, media type, bytes) — the profile and the config; ``start_ns``: the wall-clock time of
    the run's time 0 (default now), so that message log times are real times.
    """

    def __init__(self, path: str | Path, n_cables: int = 12, *,
                 metadata: Mapping[str, str] | None = None,
                 attachments: tuple[tuple[str, str, bytes], ...] = (),
                 start_ns: int | None = None, flush_interval: float = 0.5):
        self.path = Path(path)
        self.n_cables = n_cables
        self.metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        self.attachments = attachments
        self.start_ns = time.time_ns() if start_ns is None else int(start_ns)
        self.flush_interval = float(flush_interval)
        self.ticks_written = 0
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._free: queue.SimpleQueue = queue.SimpleQueue()
        self._block: _Block | None = None
        self._sender: threading.Thread | None = None
        self._process = None
        self._pipe = None
        self._result = None
        self._error: str | None = None

    # -- the loop's side -------------------------------------------------------------------
    def open(self) -> RunLogWriter:
        """Create the file (never over an existing one), start the writer process, which
        writes the header, schemas, metadata and attachments, and the sender thread."""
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
        try:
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
            self._pipe.send((str(self.path), self.n_cables, self.metadata, self.attachments,
                             self.start_ns, self.flush_interval))
        except OSError:  # the writer died before reading its settings
            self._process.kill()
            self._process.wait()
            self._pipe.close()
            self._result.close()
            raise FileError(f"cannot write run log {self.path}: its writer process did not "
                            "start") from None
        self._sender = threading.Thread(target=self._send, name="cdmtool-runlog-send",
                                        daemon=True)
        self._sender.start()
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

    def end_point(self, time_s: float, point_mm: np.ndarray) -> None:
        self._flush_ticks()
        self._queue.put((END_POINT_TOPIC, time_s, {"time_s": float(time_s), **{
            k: float(v) for k, v in zip(END_POINT_FIELDS, point_mm)}}))

    def event(self, time_s: float, kind: str, reason: str) -> None:
        """A start, tare, fault, warning or stop, with its reason."""
        if kind not in EVENT_KINDS:
            raise ValueError(f"unknown event kind {kind!r}")
        self._flush_ticks()
        self._queue.put((EVENTS_TOPIC, time_s, {"time_s": float(time_s), "kind": kind,
                                                "reason": str(reason)}))

    def close(self) -> None:
        """Write what is queued, the summary and the footer; raises FileError if writing failed."""
        if self._sender is None:
            return
        self._flush_ticks()
        self._queue.put(None)
        self._sender.join()
        self._sender = None
        try:
            message = self._result.recv()
        except EOFError:
            message = self._error or "the writer process ended unexpectedly"
        self._process.wait()
        self._result.close()
        if isinstance(message, tuple):
            self.ticks_written = message[1]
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

    def _flush_ticks(self) -> None:
        """Hand over a partly filled block, keeping the channels in time order."""
        if self._block is not None and self._block.count:
            self._queue.put(self._block)
            self._block = None

    # -- the sender thread -----------------------------------------------------------------
    def _send(self) -> None:
        """Pass the queued blocks and messages to the writer process (blocking in the pipe's
        write, which releases the interpreter lock), then tell it to finish."""
        pipe = self._pipe
        try:
            while True:
                item = self._queue.get()
                if item is None:
                    pipe.send(None)
                    return
                if self._error is not None:
                    continue
                if isinstance(item, _Block):
                    n = item.count
                    pipe.send(("ticks", n, item.cables[:n].tobytes(), item.scalars[:n].tobytes()))
                    self._free.put(item)
                else:
                    pipe.send(item)
        except (OSError, EOFError) as e:  # the writer process is gone: its reason comes back
            self._error = f"the writer process stopped ({e})"
        finally:
            pipe.close()


# -- the writer process ------------------------------------------------------------------------

def _child() -> None:
    """Entry point of the writer process: its two pipes' descriptors are its arguments; the
    first message holds what :func:`_serve` needs."""
    pipe = Connection(int(sys.argv[1]), writable=False)
    result = Connection(int(sys.argv[2]), readable=False)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        settings = pipe.recv()
    except EOFError:
        return
    _serve(*settings, pipe, result)


def _serve(path: str, n_cables: int, metadata: dict[str, str],
           attachments: tuple[tuple[str, str, bytes], ...], start_ns: int,
           flush_interval: float, pipe, result) -> None:
    """The writer process: MCAP out of what comes through ``pipe``; sends ``("ok", ticks)`` or
    an error message through ``result`` at the end."""
    from mcap.writer import CompressionType, Writer

    ticks = 0
    try:
        with open(path, "r+b") as f:
            mcap = Writer(f, compression=CompressionType.ZSTD)
            mcap.start(profile=PROFILE, library="cdmtool")
            channels = {}
            for topic, schema in ((TICK_TOPIC, tick_schema(n_cables)),
                                  (END_POINT_TOPIC, END_POINT_SCHEMA),
                                  (EVENTS_TOPIC, EVENT_SCHEMA)):
                sid = mcap.register_schema(schema["title"], "jsonschema", schema_bytes(schema))
                channels[topic] = mcap.register_channel(topic, "json", sid)
            mcap.add_metadata(METADATA_NAME, metadata)
            for name, media_type, data in attachments:
                mcap.add_attachment(start_ns, start_ns, name, media_type, data)
            mcap.flush()
            f.flush()
            last_flush = time.monotonic()
            finished = False
            while True:
                try:
                    item = pipe.recv() if pipe.poll(flush_interval) else ()
                except EOFError:  # the run's process died: keep what came, cut like the run
                    break
                if item is None:
                    finished = True
                    break
                if item != ():
                    ticks = _write(mcap, channels, item, start_ns, n_cables, ticks)
                now = time.monotonic()
                if now - last_flush >= flush_interval:
                    mcap.flush()
                    f.flush()
                    last_flush = now
            if finished:
                mcap.finish()
            else:
                mcap.flush()
    except Exception as e:  # reported to the run, which raises it as a FileError
        result.send(f"{getattr(e, 'strerror', None) or e}")
        return
    result.send(("ok", ticks))


def _write(mcap, channels: dict[str, int], item: tuple, start_ns: int, n_cables: int,
           ticks: int) -> int:
    """Write one item from the pipe; returns the ticks written so far."""
    def log_time(time_s: float) -> int:
        return start_ns + int(round(time_s * 1e9))

    if item[0] == "ticks":
        _, n, cable_bytes, scalar_bytes = item
        cables = np.frombuffer(cable_bytes).reshape(n, len(_CABLE_FIELDS), n_cables).tolist()
        scalars = np.frombuffer(scalar_bytes).reshape(n, len(_SCALAR_FIELDS)).tolist()
        channel = channels[TICK_TOPIC]
        for row in range(n):
            message = dict(zip(_SCALAR_FIELDS, scalars[row]))
            message.update(zip(_CABLE_FIELDS, cables[row]))
            t = log_time(scalars[row][0])
            mcap.add_message(channel, t, orjson.dumps(message), t, ticks)
            ticks += 1
        return ticks
    topic, time_s, message = item
    t = log_time(time_s)
    mcap.add_message(channels[topic], t, orjson.dumps(message), t)
    return ticks
