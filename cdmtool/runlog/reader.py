"""Reading a run log (MCAP) into pandas DataFrames, whole or cut.

The records are read in order, not through the summary at the end, so a log whose writer was
killed reads up to its last complete chunk; :attr:`RunLog.complete` says whether the file closed
cleanly. Per-cable fields of ``/cdmtool/tick`` become one column per cable,
``cableNN_<field>`` (e.g. ``cable03_tension_n``), as in profile files. The raw CAN frames of
``/can/tx`` and ``/can/rx`` become :class:`~cdmtool.io.frames.LoggedFrames` (the frame table,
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
from cdmtool.io.can_msgs import Frames, bus_of
from cdmtool.io.frames import LoggedFrames
from cdmtool.io.mcap_records import (
    MAGIC,
    BrokenRecord,
    CanChannelReader,
    check_not_corrupt,
    read_records,
)
from cdmtool.runlog.schema import (
    END_POINT_TOPIC,
    EVENTS_TOPIC,
    METADATA_NAME,
    TICK_CABLE_FIELDS,
    TICK_SCALAR_FIELDS,
    TICK_TOPIC,
    TIME_ZERO_KEY,
)


def _logged_frames(decoded: Frames, directions: np.ndarray,
                   time_zero_ns: int | None) -> LoggedFrames:
    order = np.argsort(decoded.stamp_ns, kind="stable")
    stamp = decoded.stamp_ns[order].astype(np.int64)
    zero = time_zero_ns if time_zero_ns is not None else (int(stamp[0]) if len(stamp) else 0)
    return LoggedFrames(
        time_s=(stamp - zero) / 1e9, stamp_ns=stamp, direction=directions[order],
        bus=bus_of(decoded.frame_id)[order], frame_id=decoded.frame_id[order],
        arbitration_id=decoded.id[order], dlc=decoded.dlc[order], data=decoded.data[order],
        is_extended=decoded.is_extended[order].astype(bool),
        is_remote=decoded.is_rtr[order].astype(bool),
        is_error=decoded.is_error[order].astype(bool))


class _Collector(CanChannelReader):
    """What the records of a run log hold, as they come (:func:`read_records`): the frames
    gathered by :class:`~cdmtool.io.mcap_records.CanChannelReader`, the ticks, end point,
    events, metadata and attachments here."""

    def __init__(self) -> None:
        super().__init__("a raw CAN frame of the run log cannot be decoded")
        self.by_topic: dict[str, list[dict[str, Any]]] = {}
        #: the ticks, as columns a batch at a time (not a dict per tick: a one-hour log)
        self.ticks = _TickTable()
        self.metadata: dict[str, str] = {}
        self.attachments: dict[str, bytes] = {}
        self.time_zero_ns: int | None = None

    def channel(self, record) -> None:
        super().channel(record)
        if record.id in self.frame_topics:
            if (zero := record.metadata.get(TIME_ZERO_KEY, "")).isdecimal():
                self.time_zero_ns = int(zero)

    def message(self, channel_id: int, data) -> None:
        """A message outside the frame channels (those are gathered by :meth:`chunk`)."""
        super().message(channel_id, data)
        topic = self.channels.get(channel_id, "?")
        if topic == TICK_TOPIC:
            self.ticks.add(bytes(data))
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

    @property
    def n_cables(self) -> int:
        return sum(1 for c in self.ticks.columns if c.endswith("_x_mm"))

    @property
    def duration_s(self) -> float:
        return float(self.ticks["time_s"].iloc[-1]) if len(self.ticks) else 0.0


def tick_column(cable: int, field: str) -> str:
    """The DataFrame column of a per-cable tick field, e.g. ``cable03_tension_n``."""
    return f"cable{cable:02d}_{field}"


class _TickTable:
    """The ticks as one (n, columns) float64 table, filled :data:`BATCH` messages at a time
    (parsed with orjson, their dicts dropped once copied: not a dict per tick of the whole
    log) and grown by doubling; the columns are the scalars, then per field its cables
    (``cableNN_<field>``); a ``null`` (NaN or ±inf) is NaN."""

    BATCH = 4096

    def __init__(self) -> None:
        self.batch: list[bytes] = []
        self.table: np.ndarray | None = None
        self.n = 0
        self.n_cables = 0

    def add(self, message: bytes) -> None:
        self.batch.append(message)
        if len(self.batch) >= self.BATCH:
            self._flush()

    def _flush(self) -> None:
        batch, self.batch = self.batch, []
        if not batch:
            return
        if self.table is None:
            first = self._parsed(batch[0])
            self.n_cables = len(first["x_mm"])
            self.table = np.empty((max(len(batch), 1024), len(TICK_SCALAR_FIELDS)
                                   + len(TICK_CABLE_FIELDS) * self.n_cables))
        k = len(batch)
        if self.n + k > len(self.table):
            grown = np.empty((max(2 * len(self.table), self.n + k), self.table.shape[1]))
            grown[:self.n] = self.table[:self.n]
            self.table = grown
        rows = self.table[self.n:self.n + k]
        self._one_by_one(batch, rows)
        self.n += k

    def _one_by_one(self, batch: list[bytes], rows: np.ndarray) -> None:
        messages = [self._parsed(m) for m in batch]
        k, n, scalars = len(batch), self.n_cables, len(TICK_SCALAR_FIELDS)
        rows[:, :scalars] = [[m[name] for name in TICK_SCALAR_FIELDS] for m in messages]
        for j, field in enumerate(TICK_CABLE_FIELDS):
            values = np.array([m[field] for m in messages], dtype=float).reshape(k, n)
            rows[:, scalars + j * n:scalars + (j + 1) * n] = values

    @staticmethod
    def _parsed(message: bytes) -> dict[str, Any]:
        try:
            return orjson.loads(message)
        except orjson.JSONDecodeError as e:
            raise BrokenRecord(f"a {TICK_TOPIC} message is not JSON ({e})") from None

    def frame(self) -> pd.DataFrame:
        """The ticks as a DataFrame over the table (no copy)."""
        self._flush()
        columns = list(TICK_SCALAR_FIELDS) + [tick_column(c + 1, field)
                                               for field in TICK_CABLE_FIELDS
                                               for c in range(self.n_cables)]
        table = self.table[:self.n] if self.table is not None else np.empty((0, len(columns)))
        return pd.DataFrame(table, columns=columns, copy=False)


def read_run_log(path: str | Path) -> RunLog:
    """Read a run log; a cut file reads up to its last complete chunk."""
    path = Path(path)
    try:
        stream = open(path, "rb")
    except OSError as e:
        raise FileError(f"cannot read run log {path}: {e.strerror or e}") from None
    log = _Collector()
    with stream:
        magic = stream.read(len(MAGIC))
        if magic != MAGIC:
            what = "is empty" if not magic else "is not an MCAP file"
            raise InputError(f"run log {path} {what}")
        size = os.fstat(stream.fileno()).st_size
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
    return RunLog(
        path=path,
        metadata=log.metadata,
        ticks=log.ticks.frame(),
        end_point=pd.DataFrame(by_topic.get(END_POINT_TOPIC, []),
                               columns=["time_s", "x_mm", "y_mm", "z_mm"]),
        events=pd.DataFrame(by_topic.get(EVENTS_TOPIC, []), columns=["time_s", "kind", "reason"]),
        attachments=log.attachments,
        counts=log.topic_counts(),
        complete=log.complete,
        frames=_logged_frames(*log.frame_table(), log.time_zero_ns) if log.frame_topics else None,
    )
