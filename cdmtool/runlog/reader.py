"""Reading a run log (MCAP) into pandas DataFrames, whole or cut.

The records are read in order, not through the summary at the end, so a log whose writer was
killed reads up to its last complete chunk; :attr:`RunLog.complete` says whether the file closed
cleanly. Per-cable fields of ``/cdmtool/tick`` become one column per cable,
``cableNN_<field>`` (e.g. ``cable03_tension_n``), as in profile files. The raw CAN frames of
``/can/tx`` and ``/can/rx`` become :class:`LoggedFrames` (numpy arrays, in time order).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pandas as pd

from cdmtool.errors import FileError, InputError
from cdmtool.runlog.can_frames import RX_TOPIC, TX_TOPIC, bus_of, decode_frames
from cdmtool.runlog.schema import (
    END_POINT_TOPIC,
    EVENTS_TOPIC,
    METADATA_NAME,
    TICK_CABLE_FIELDS,
    TICK_SCALAR_FIELDS,
    TICK_TOPIC,
    TIME_ZERO_KEY,
)

#: the 8 bytes every MCAP file starts (and ends) with, from the MCAP specification
MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclasses.dataclass(frozen=True)
class LoggedFrames:
    """The raw CAN frames of a run log, sent and received, in time order (arrays of n)."""

    #: s since the run's time 0 (the ticks' clock; a log without it: since its first frame)
    time_s: np.ndarray
    #: header.stamp: ns since the Unix epoch
    stamp_ns: np.ndarray
    #: "tx" (sent by the host, /can/tx) or "rx" (received, /can/rx)
    direction: np.ndarray
    #: the bus index (header.frame_id; -1 where frame_id is not a number)
    bus: np.ndarray
    frame_id: np.ndarray
    id: np.ndarray
    dlc: np.ndarray
    #: (n, 8) uint8: the data bytes, zero beyond dlc
    data: np.ndarray
    is_extended: np.ndarray
    is_rtr: np.ndarray
    is_error: np.ndarray

    def __len__(self) -> int:
        return len(self.time_s)

    def to_frame(self) -> pd.DataFrame:
        """One row a frame: time_s, direction, bus, id, dlc, the flags, data0 … data7."""
        columns = {name: getattr(self, name) for name in (
            "time_s", "direction", "bus", "id", "dlc", "is_extended", "is_rtr", "is_error")}
        columns.update({f"data{i}": self.data[:, i] for i in range(8)})
        return pd.DataFrame(columns)


def _logged_frames(messages: list[bytes], directions: list[str],
                   time_zero_ns: int | None) -> LoggedFrames:
    try:
        decoded = decode_frames(messages)
    except ValueError as e:
        raise InputError(f"a raw CAN frame of the run log cannot be decoded: {e}") from None
    order = np.argsort(decoded.stamp_ns, kind="stable")
    stamp = decoded.stamp_ns[order]
    zero = time_zero_ns if time_zero_ns is not None else (int(stamp[0]) if len(stamp) else 0)
    return LoggedFrames(
        time_s=(stamp - zero) / 1e9, stamp_ns=stamp,
        direction=np.asarray(directions, dtype="<U2").reshape(-1)[order],
        bus=bus_of(decoded.frame_id)[order], frame_id=decoded.frame_id[order],
        id=decoded.id[order], dlc=decoded.dlc[order], data=decoded.data[order],
        is_extended=decoded.is_extended[order], is_rtr=decoded.is_rtr[order],
        is_error=decoded.is_error[order])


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
    from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata
    from mcap.stream_reader import StreamReader

    path = Path(path)
    try:
        stream = open(path, "rb")
    except OSError as e:
        raise FileError(f"cannot read run log {path}: {e.strerror or e}") from None
    channels: dict[int, str] = {}
    by_topic: dict[str, list[dict[str, Any]]] = {}
    counts: dict[str, int] = {}
    metadata: dict[str, str] = {}
    attachments: dict[str, bytes] = {}
    frame_topics: dict[int, str] = {}
    frames: list[bytes] = []
    directions: list[str] = []
    time_zero_ns: int | None = None
    header = complete = False
    with stream:
        magic = stream.read(len(MCAP_MAGIC))
        if magic != MCAP_MAGIC:
            what = "is empty" if not magic else "is not an MCAP file"
            raise InputError(f"run log {path} {what}")
        stream.seek(0)
        reader = StreamReader(stream, record_size_limit=1 << 30)
        try:
            for record in reader.records:
                if isinstance(record, Header):
                    header = True
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
                    if record.topic in (TX_TOPIC, RX_TOPIC):
                        frame_topics[record.id] = "tx" if record.topic == TX_TOPIC else "rx"
                        if (zero := record.metadata.get(TIME_ZERO_KEY, "")).isdecimal():
                            time_zero_ns = int(zero)
                elif isinstance(record, Message):
                    topic = channels.get(record.channel_id, "?")
                    counts[topic] = counts.get(topic, 0) + 1
                    if record.channel_id in frame_topics:
                        frames.append(record.data)
                        directions.append(frame_topics[record.channel_id])
                    elif topic in (TICK_TOPIC, END_POINT_TOPIC, EVENTS_TOPIC):
                        by_topic.setdefault(topic, []).append(orjson.loads(record.data))
                elif isinstance(record, Metadata) and record.name == METADATA_NAME:
                    metadata = dict(record.metadata)
                elif isinstance(record, Attachment):
                    attachments[record.name] = bytes(record.data)
                elif isinstance(record, Footer):
                    complete = True
        except Exception:  # a cut record: mcap's, struct's, zstandard's errors share no base
            pass
    if not header:
        raise InputError(f"run log {path} is cut inside its header")
    if TICK_TOPIC not in channels.values() and not metadata:
        raise InputError(f"{path} is an MCAP file but not a cdmtool run log (no {TICK_TOPIC} "
                         "channel)")
    return RunLog(
        path=path,
        metadata=metadata,
        ticks=_tick_frame(by_topic.get(TICK_TOPIC, [])),
        end_point=pd.DataFrame(by_topic.get(END_POINT_TOPIC, []),
                               columns=["time_s", "x_mm", "y_mm", "z_mm"]),
        events=pd.DataFrame(by_topic.get(EVENTS_TOPIC, []), columns=["time_s", "kind", "reason"]),
        attachments=attachments,
        counts=counts,
        complete=complete,
        frames=_logged_frames(frames, directions, time_zero_ns) if frame_topics else None,
    )
