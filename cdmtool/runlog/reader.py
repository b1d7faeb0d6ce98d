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
        if topic in (TICK_TOPIC, END_POINT_TOPIC, EVENTS_TOPIC):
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


def _tick_frame(messages: list[dict[str, Any]]) -> pd.DataFrame:
    data: dict[str, Any] = {name: np.array([m[name] for m in messages], dtype=float)
                            for name in TICK_SCALAR_FIELDS}
    n = len(messages[0]["x_mm"]) if messages else 0
    for field in TICK_CABLE_FIELDS:
        values = np.array([m[field] for m in messages], dtype=float).reshape(len(messages), n)
        for c in range(n):
            data[tick_column(c + 1, field)] = values[:, c]
    return pd.DataFrame(data)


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
        ticks=_tick_frame(by_topic.get(TICK_TOPIC, [])),
        end_point=pd.DataFrame(by_topic.get(END_POINT_TOPIC, []),
                               columns=["time_s", "x_mm", "y_mm", "z_mm"]),
        events=pd.DataFrame(by_topic.get(EVENTS_TOPIC, []), columns=["time_s", "kind", "reason"]),
        attachments=log.attachments,
        counts=log.topic_counts(),
        complete=log.complete,
        frames=_logged_frames(*log.frame_table(), log.time_zero_ns) if log.frame_topics else None,
    )
