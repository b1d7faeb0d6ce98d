"""Writing a run log (MCAP) off the control loop's thread.

The loop hands each tick to :meth:`RunLogWriter.tick`, which copies the values into a slot of a
preallocated block and returns: no serialization, no disk. A writer thread turns full blocks into
JSON messages and writes them; it closes the MCAP chunk in progress at least every
``flush_interval`` seconds of wall time, so that a run killed with SIGKILL leaves everything up
to that point readable (:func:`cdmtool.runlog.reader.read_run_log` reads such a file and says it
was cut). The file is written in place, not through a temporary file, for that reason.
"""

from __future__ import annotations

import orjson
import queue
import threading
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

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
#: ticks per block handed to the writer thread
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
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._file = None
        self._mcap = None

    # -- the loop's side -------------------------------------------------------------------
    def open(self) -> RunLogWriter:
        """Create the file, write the header, schemas, metadata and attachments, start the
        writer thread."""
        from mcap.writer import CompressionType, Writer

        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "xb")
        except FileExistsError:
            raise FileError(f"run log {self.path} already exists; choose another name") from None
        except OSError as e:
            raise FileError(f"cannot write run log {self.path}: {e.strerror or e}") from None
        self._mcap = Writer(self._file, compression=CompressionType.ZSTD)
        self._mcap.start(profile=PROFILE, library="cdmtool")
        self._channels = {}
        for topic, schema in ((TICK_TOPIC, tick_schema(self.n_cables)),
                              (END_POINT_TOPIC, END_POINT_SCHEMA), (EVENTS_TOPIC, EVENT_SCHEMA)):
            sid = self._mcap.register_schema(schema["title"], "jsonschema", schema_bytes(schema))
            self._channels[topic] = self._mcap.register_channel(topic, "json", sid)
        self._mcap.add_metadata(METADATA_NAME, self.metadata)
        for name, media_type, data in self.attachments:
            self._mcap.add_attachment(self.start_ns, self.start_ns, name, media_type, data)
        self._mcap.flush()
        self._file.flush()
        self._thread = threading.Thread(target=self._run, name="cdmtool-runlog", daemon=True)
        self._thread.start()
        return self

    def __enter__(self) -> RunLogWriter:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def tick(self, time_s: float, values: Mapping[str, np.ndarray], compute_us: float = 0.0,
             late_us: float = 0.0) -> None:
        """Record one tick: ``values`` maps every per-cable field of the schema to its (n,)
        array. Copies and returns; the writer thread does the rest."""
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
        if self._thread is None:
            return
        self._flush_ticks()
        self._queue.put(None)
        self._thread.join()
        self._thread = None
        try:
            if self._error is None:
                self._mcap.finish()
        except OSError as e:
            self._error = e
        finally:
            self._file.close()
        if self._error is not None:
            e = self._error
            raise FileError(f"cannot write run log {self.path}: "
                            f"{getattr(e, 'strerror', None) or e}") from None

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

    # -- the writer thread -----------------------------------------------------------------
    def _run(self) -> None:
        last_flush = time.monotonic()
        while True:
            try:
                item = self._queue.get(timeout=self.flush_interval)
            except queue.Empty:
                item = ()
            if item is None:
                return
            if self._error is None and item != ():
                try:
                    self._write(item)
                except Exception as e:  # kept for close(), which raises it in the loop
                    self._error = e
            now = time.monotonic()
            if self._error is None and now - last_flush >= self.flush_interval:
                try:
                    self._mcap.flush()
                    self._file.flush()
                except Exception as e:
                    self._error = e
                last_flush = now

    def _log_time(self, time_s: float) -> int:
        return self.start_ns + int(round(time_s * 1e9))

    def _write(self, item: _Block | tuple) -> None:
        if isinstance(item, _Block):
            channel = self._channels[TICK_TOPIC]
            n = item.count
            cables = item.cables[:n].tolist()
            scalars = item.scalars[:n].tolist()
            for row in range(n):
                message = dict(zip(_SCALAR_FIELDS, scalars[row]))
                message.update(zip(_CABLE_FIELDS, cables[row]))
                t = self._log_time(scalars[row][0])
                self._mcap.add_message(channel, t, orjson.dumps(message), t,
                                       self.ticks_written)
                self.ticks_written += 1
            self._free.put(item)
            return
        topic, time_s, message = item
        t = self._log_time(time_s)
        self._mcap.add_message(self._channels[topic], t, orjson.dumps(message), t)
