"""Reading a run log (MCAP) into pandas DataFrames, whole or cut.

The records are read in order, not through the summary at the end, so a log whose writer was
killed reads up to its last complete chunk; :attr:`RunLog.complete` says whether the file closed
cleanly. Per-cable fields of ``/cdmtool/tick`` become one column per cable,
``cableNN_<field>`` (e.g. ``cable03_tension_n``), as in profile files. The raw CAN frames of
``/can/tx`` and ``/can/rx`` become :class:`~cdmtool.formats.frames.LoggedFrames` (the frame table,
in time order).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pandas as pd

from cdmtool.errors import FileError, InputError
from cdmtool.formats.can_msgs import CDR_BE, CDR_LE, Frames
from cdmtool.formats.frames import RX, TX, CanFrames, LoggedFrames
from cdmtool.formats.mcap_records import (
    MAGIC,
    BrokenRecord,
    CanChannelReader,
    check_not_corrupt,
    read_records,
    summary_counts,
)
from cdmtool.runlog.schema import (
    END_POINT_TOPIC,
    EVENTS_TOPIC,
    METADATA_NAME,
    TICK_CABLE_FIELDS,
    TICK_MESSAGE_ENCODING,
    TICK_SCALAR_FIELDS,
    TICK_TOPIC,
    TIME_ZERO_KEY,
    tick_message,
    tick_values,
)


def _logged_frames(decoded: Frames, directions: np.ndarray,
                   time_zero_ns: int | None) -> LoggedFrames:
    order = np.argsort(decoded.stamp_ns, kind="stable")
    stamp = decoded.stamp_ns[order].astype(np.int64)
    zero = time_zero_ns if time_zero_ns is not None else (int(stamp[0]) if len(stamp) else 0)
    return LoggedFrames(
        time_s=(stamp - zero) / 1e9, stamp_ns=stamp, direction=directions[order],
        bus=decoded.bus[order], frame_id=decoded.frame_id[order],
        arbitration_id=decoded.id[order], dlc=decoded.dlc[order], data=decoded.data[order],
        is_extended=decoded.is_extended[order].astype(bool),
        is_remote=decoded.is_rtr[order].astype(bool),
        is_error=decoded.is_error[order].astype(bool))


class _Collector(CanChannelReader):
    """What the records of a run log hold, as they come (:func:`read_records`): the frames
    gathered by :class:`~cdmtool.formats.mcap_records.CanChannelReader`, the ticks, end point,
    events, metadata and attachments here."""

    def __init__(self, fields: tuple[str, ...] | None = None, reductions: tuple = (),
                 keep_frames: bool = True) -> None:
        super().__init__("a raw CAN frame of the run log cannot be decoded")
        #: the reductions of frames (``add_frames``), given each batch as it is decoded
        self.frame_reductions = [r for r in reductions if hasattr(r, "add_frames")]
        reductions = tuple(r for r in reductions if not hasattr(r, "add_frames"))
        self.keep_frames = self.frame_ids = keep_frames
        #: the directions of the frames decoded when they are not kept: those the frame
        #: reductions take (``frame_directions``, default both)
        self.decoded_directions = sorted({d for r in self.frame_reductions
                                          for d in getattr(r, "frame_directions", (TX, RX))})
        self._batch_zero_ns: int | None = None
        self.by_topic: dict[str, list[dict[str, Any]]] = {}
        #: the ticks, as columns a batch at a time (not a dict per tick: a one-hour log)
        self.ticks = _TickTable(fields, reductions)
        self.metadata: dict[str, str] = {}
        self.attachments: dict[str, bytes] = {}
        self.time_zero_ns: int | None = None
        self.in_chunk = False

    def channel(self, record) -> None:
        super().channel(record)
        if record.topic == TICK_TOPIC:
            if record.message_encoding not in (TICK_MESSAGE_ENCODING, "json"):
                raise BrokenRecord(f"its {TICK_TOPIC} channel's messages are "
                                   f"{record.message_encoding!r}, not CDR or JSON")
            self.ticks.encoding = record.message_encoding
            self.bulk[record.id] = self.ticks.add_many
        if record.id in self.frame_topics:
            if (zero := record.metadata.get(TIME_ZERO_KEY, "")).isdecimal():
                self.time_zero_ns = int(zero)

    def add_frames(self, buffer: bytes, starts, sizes, directions) -> None:
        """As :meth:`CanChannelReader.add_frames`; frames not kept are decoded only in the
        directions the frame reductions take (a stream's feedback: 12 of its 15 a tick)."""
        if not self.keep_frames:
            wanted = np.isin(np.asarray(directions), self.decoded_directions)
            if not wanted.all():
                starts, sizes = np.asarray(starts)[wanted], np.asarray(sizes)[wanted]
                directions = np.asarray(directions)[wanted]
        super().add_frames(buffer, starts, sizes, directions)

    def keep(self, decoded, directions) -> None:
        """A batch of decoded frames: to the frame reductions (on the run's time axis), and
        kept unless not asked to."""
        if self.frame_reductions and len(decoded.stamp_ns):
            zero = self.time_zero_ns
            if zero is None:   # a log without it: since the first frame, for every batch
                if self._batch_zero_ns is None:
                    self._batch_zero_ns = int(decoded.stamp_ns.min())
                zero = self._batch_zero_ns
            # as they come (a reduction sorts what it needs), not sorted as a RunLog's are
            batch = CanFrames(time_s=(decoded.stamp_ns - zero) / 1e9, bus=decoded.bus,
                              arbitration_id=decoded.id, is_extended=decoded.is_extended,
                              is_remote=decoded.is_rtr, dlc=decoded.dlc, data=decoded.data,
                              direction=directions)
            for reduction in self.frame_reductions:
                reduction.add_frames(batch, self.metadata)
        if self.keep_frames:
            super().keep(decoded, directions)

    def chunk(self, chunk, indexes: list[bytes], decompressed=None) -> None:
        """A chunk's records; its ticks are put in the table before the next chunk, so that a
        tick that is not one is found in its chunk (the log is corrupt or cut there)."""
        self.in_chunk = True
        try:
            super().chunk(chunk, indexes, decompressed)
            self.ticks.flush()
        finally:
            self.in_chunk = False

    def message(self, channel_id: int, data) -> None:
        """A message outside the frame channels (those are gathered by :meth:`chunk`)."""
        super().message(channel_id, data)
        topic = self.channels.get(channel_id, "?")
        if topic == TICK_TOPIC:
            self.ticks.add(bytes(data))
            if not self.in_chunk:   # a message outside any chunk: its record's own error
                self.ticks.flush()
        elif topic in (END_POINT_TOPIC, EVENTS_TOPIC):
            try:
                message = orjson.loads(data)
            except orjson.JSONDecodeError as e:
                raise BrokenRecord(f"a {topic} message is not JSON ({e})") from None
            self.by_topic.setdefault(topic, []).append(message)

    def metadata_record(self, record) -> None:
        if record.name == METADATA_NAME:
            self.metadata = dict(record.metadata)

    def attachment(self, record) -> None:
        self.attachments[record.name] = bytes(record.data)


@dataclasses.dataclass(frozen=True)
class RunLog:
    """What a run log holds."""

    path: Path
    #: the ``cdmtool`` metadata record
    metadata: dict[str, str]
    #: one row per tick: time_s, compute_us, late_us, cableNN_<field> per cable
    ticks: pd.DataFrame
    end_point: pd.DataFrame
    events: pd.DataFrame
    #: attachment name → content
    attachments: dict[str, bytes]
    #: messages per topic (every topic in the file, also those cdmtool does not read)
    counts: dict[str, int]
    #: False when the file ends before its footer (the writer was killed)
    complete: bool
    #: the raw CAN frames of /can/tx and /can/rx (none for a simulated run)
    frames: LoggedFrames | None = None
    #: cables of a tick (also when no per-cable field was read)
    n_cables: int = 0
    #: the ``reductions`` :func:`read_run_log` gave the ticks to, done
    reductions: tuple = ()

    def cable_values(self, field: str) -> np.ndarray:
        """A per-cable field of the ticks as a (ticks, cables) array: a view of the table
        when it is one (no copy of a one-hour log's column block). KeyError if the field was
        not read."""
        columns = [self.ticks.columns.get_loc(tick_column(c + 1, field))
                   for c in range(self.n_cables)]
        table = self.ticks.to_numpy()
        if columns and columns == list(range(columns[0], columns[0] + len(columns))):
            return table[:, columns[0]:columns[-1] + 1]
        return table[:, columns]

    @property
    def duration_s(self) -> float:
        return float(self.ticks["time_s"].iloc[-1]) if len(self.ticks) else 0.0


def tick_column(cable: int, field: str) -> str:
    """The DataFrame column of a per-cable tick field, e.g. ``cable03_tension_n``."""
    return f"cable{cable:02d}_{field}"


class _TickTable:
    """The ticks as one (n, columns) float64 table: the scalars, then per kept field its
    cables (``cableNN_<field>``), filled :data:`BATCH` messages at a time and grown in place
    (``ndarray.resize``: a realloc, which moves the pages of a large table instead of copying
    them). CDR messages (:func:`~cdmtool.runlog.schema.tick_message`, what cdmtool writes) are
    a batch's one ``np.frombuffer``; JSON messages (logs written before) are parsed with orjson
    one by one, their dicts dropped once copied, a ``null`` (NaN or ±inf) read as NaN.
    ``fields``: the per-cable fields kept (None: all of them). ``reductions``: each given
    every batch added to the table, in order, as ``add(time_s, *its fields)``: (k,) and
    (k, cables) arrays (:func:`read_run_log`)."""

    BATCH = 4096

    def __init__(self, fields: tuple[str, ...] | None = None, reductions: tuple = ()) -> None:
        self.fields = tuple(TICK_CABLE_FIELDS) if fields is None else fields
        self.reductions = tuple(reductions)
        unknown = [f for f in (*self.fields, *(f for r in self.reductions for f in r.fields))
                   if f not in TICK_CABLE_FIELDS]
        if unknown:
            raise ValueError(f"no tick field {unknown[0]!r}")
        #: the tick channel's message encoding ("cdr" or "json")
        self.encoding = TICK_MESSAGE_ENCODING
        self.batch: list[bytes] = []
        self.table: np.ndarray | None = None
        self.n = 0
        self.n_cables = 0
        #: the ticks the file's summary states (0: unknown): the table's first size, so that
        #: a closed one-hour log's is allocated once, not grown (``resize`` zero-fills what
        #: it adds: a doubling would touch twice the table's memory)
        self.expected = 0

    def add(self, message: bytes) -> None:
        self.batch.append(message)
        if len(self.batch) >= self.BATCH:
            self.flush()

    def add_many(self, buffer: bytes, starts: list[int], ends: list[int]) -> None:
        """The messages at ``buffer[start:end]`` (views of it, kept until the flush)."""
        view = memoryview(buffer)
        self.batch.extend([view[a:b] for a, b in zip(starts, ends)])
        if len(self.batch) >= self.BATCH:
            self.flush()

    def flush(self) -> None:
        batch, self.batch = self.batch, []
        if not batch:
            return
        values = self._cdr(batch) if self.encoding == TICK_MESSAGE_ENCODING else None
        if self.table is None:
            if values is None:
                self.n_cables = len(self._parsed(batch[0])["x_mm"])
            columns = len(TICK_SCALAR_FIELDS) + len(self.fields) * self.n_cables
            try:
                self.table = np.empty((max(len(batch), 1024, self.expected), columns))
            except MemoryError:   # a summary stating more ticks than memory holds: grow
                self.table = np.empty((max(len(batch), 1024), columns))
        k = len(batch)
        if self.n + k > len(self.table):
            self.table.resize((max(2 * len(self.table), self.n + k), self.table.shape[1]),
                              refcheck=False)
        rows = self.table[self.n:self.n + k]
        if values is None:
            messages = self._one_by_one(batch, rows)
        else:
            self._kept(values, rows)
        self.n += k
        n, scalars = self.n_cables, len(TICK_SCALAR_FIELDS)
        for reduction in self.reductions:
            if values is None:
                columns = [np.array([m[f] for m in messages], dtype=float).reshape(k, n)
                           for f in reduction.fields]
            else:
                columns = [values[:, scalars + _FIELD_INDEX[f] * n:
                                  scalars + (_FIELD_INDEX[f] + 1) * n] for f in reduction.fields]
            reduction.add(rows[:, 0], *columns)   # rows[:, 0]: time_s, the first scalar

    def _cdr(self, batch: list[bytes]) -> np.ndarray:
        """The float64s of CDR messages, (k, values), in the file's byte order; the first
        batch sets :attr:`n_cables` (from the messages' length)."""
        size = 4 + 8 * tick_values(self.n_cables) if self.n_cables else len(batch[0])
        joined = b"".join(batch)
        n_cables, rest = divmod((size - 4) // 8 - len(TICK_SCALAR_FIELDS),
                                len(TICK_CABLE_FIELDS))
        if (size - 4) % 8 or rest or n_cables < 1:
            raise BrokenRecord(f"a {TICK_TOPIC} message of {size} bytes is not a tick (4 + 8 × "
                               f"({len(TICK_SCALAR_FIELDS)} + {len(TICK_CABLE_FIELDS)} × "
                               "cables) bytes)")
        if len(joined) != size * len(batch):
            odd = next(len(m) for m in batch if len(m) != size)
            raise BrokenRecord(f"a {TICK_TOPIC} message of {odd} bytes, not {size} (a tick of "
                               f"{n_cables} cables)")
        head = bytes(batch[0][:4])
        order = {CDR_LE: "<", CDR_BE: ">"}.get(head)
        messages = np.frombuffer(joined, dtype=tick_message(n_cables, order or "<"))
        if order is None or (messages["encapsulation"] != np.void(head)).any():
            bad = head if order is None else next(bytes(m[:4]) for m in batch
                                                  if bytes(m[:4]) != head)
            raise BrokenRecord(f"a {TICK_TOPIC} message is not CDR (its encapsulation header "
                               f"is {bad.hex(' ')})")
        self.n_cables = n_cables
        return messages["values"]

    def _kept(self, values: np.ndarray, rows: np.ndarray) -> None:
        """The kept columns of CDR ``values`` into ``rows``."""
        n, scalars = self.n_cables, len(TICK_SCALAR_FIELDS)
        if len(self.fields) == len(TICK_CABLE_FIELDS):
            rows[:] = values
            return
        rows[:, :scalars] = values[:, :scalars]
        for j, field in enumerate(self.fields):
            at = scalars + _FIELD_INDEX[field] * n
            rows[:, scalars + j * n:scalars + (j + 1) * n] = values[:, at:at + n]

    def _one_by_one(self, batch: list[bytes], rows: np.ndarray) -> list[dict[str, Any]]:
        """The kept columns of JSON messages into ``rows``; the messages, parsed."""
        messages = [self._parsed(m) for m in batch]
        k, n, scalars = len(batch), self.n_cables, len(TICK_SCALAR_FIELDS)
        rows[:, :scalars] = [[m[name] for name in TICK_SCALAR_FIELDS] for m in messages]
        for j, field in enumerate(self.fields):
            values = np.array([m[field] for m in messages], dtype=float).reshape(k, n)
            rows[:, scalars + j * n:scalars + (j + 1) * n] = values
        return messages

    @staticmethod
    def _parsed(message: bytes) -> dict[str, Any]:
        try:
            return orjson.loads(message)
        except orjson.JSONDecodeError as e:
            raise BrokenRecord(f"a {TICK_TOPIC} message is not JSON ({e})") from None

    def frame(self) -> pd.DataFrame:
        """The ticks as a DataFrame over the table (no copy; the table trimmed to its ticks)."""
        self.flush()
        columns = list(TICK_SCALAR_FIELDS) + [tick_column(c + 1, field)
                                               for field in self.fields
                                               for c in range(self.n_cables)]
        if self.table is None:
            return pd.DataFrame(np.empty((0, len(columns))), columns=columns)
        if len(self.table) != self.n:   # no view of the table is held yet
            self.table.resize((self.n, self.table.shape[1]), refcheck=False)
        return pd.DataFrame(self.table, columns=columns, copy=False)


#: a per-cable field → its place among the fields of a tick
_FIELD_INDEX = {field: j for j, field in enumerate(TICK_CABLE_FIELDS)}


def read_run_log(path: str | Path, fields: tuple[str, ...] | None = None,
                 reductions: tuple = (), frames: bool = True) -> RunLog:
    """Read a run log; a cut file reads up to its last complete chunk. ``fields``: the
    per-cable tick fields to keep (None: all; the scalars always), what a one-hour log's
    analysis needs of its 3.6 M ticks. ``reductions``: objects with ``fields`` (per-cable
    tick fields, kept or not) and ``add(time_s, *values)``, given the ticks a batch at a
    time as they are read, in the table's order (what an analysis reduces instead of keeping;
    e.g. :class:`cdmtool.analysis.velocity.PositionVelocityCheck`); they are the RunLog's
    ``reductions``. A reduction with ``add_frames(frames, metadata)`` is given the raw frames
    instead, a decoded batch at a time (a :class:`~cdmtool.formats.frames.CanFrames` in file
    order, ``time_s`` on the run's axis; ``metadata``: the log's, as far as read).
    ``frames`` False: the frames are not kept (RunLog's ``frames`` None; ``counts`` still has
    their topics)."""
    path = Path(path)
    try:
        stream = open(path, "rb")
    except OSError as e:
        raise FileError(f"cannot read run log {path}: {e.strerror or e}") from None
    log = _Collector(fields, reductions, frames)
    with stream:
        magic = stream.read(len(MAGIC))
        if magic != MAGIC:
            what = "is empty" if not magic else "is not an MCAP file"
            raise InputError(f"run log {path} {what}")
        size = os.fstat(stream.fileno()).st_size
        expected = summary_counts(stream, size).get(TICK_TOPIC, 0)
        # a hint, believed only as far as the file could hold it: each message has 16 bytes
        # of its chunk's Message Index, whatever the compression
        log.ticks.expected = expected if expected <= size // 16 else 0
        stream.seek(len(MAGIC))
        read_records(stream, size, log)
        check_not_corrupt(stream, size, log, f"run log {path}")
    if not log.header:
        raise InputError(f"run log {path} is truncated inside its header (it ends at byte "
                         f"{size:,})")
    if TICK_TOPIC not in log.channels.values() and not log.metadata:
        if not log.complete:  # cut before its channels and metadata: what it is, unknown
            raise InputError(f"run log {path} is truncated: it ends at byte {size:,}, "
                             f"before its {TICK_TOPIC} channel and its metadata (the "
                             "writer was killed as it started?)")
        raise InputError(f"{path} is an MCAP file but not a cdmtool run log (no {TICK_TOPIC} "
                         "channel)")
    by_topic = log.by_topic
    ticks = log.ticks.frame()
    return RunLog(
        path=path,
        metadata=log.metadata,
        ticks=ticks,
        end_point=pd.DataFrame(by_topic.get(END_POINT_TOPIC, []),
                               columns=["time_s", "x_mm", "y_mm", "z_mm"]),
        events=pd.DataFrame(by_topic.get(EVENTS_TOPIC, []), columns=["time_s", "kind", "reason"]),
        attachments=log.attachments,
        counts=log.topic_counts(),
        complete=log.complete,
        frames=_logged_frames(*log.frame_table(), log.time_zero_ns)
        if log.frame_topics and frames else None,
        n_cables=log.ticks.n_cables,
        reductions=tuple(reductions),
    )
