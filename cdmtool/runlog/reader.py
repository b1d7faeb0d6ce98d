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
import io
import os
import struct
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pandas as pd

from cdmtool.errors import FileError, InputError
from cdmtool.io.frames import RX, TX, LoggedFrames
from cdmtool.io.mcap_records import (
    ATTACHMENT,
    CHANNEL,
    CHANNEL_ID,
    CHUNK,
    FOOTER,
    HEADER,
    MAGIC,
    MESSAGE,
    MESSAGE_INDEX,
    METADATA,
    RECORD_HEAD,
    decompress,
    records,
)
from cdmtool.io.can_msgs import (
    RX_TOPIC,
    TX_TOPIC,
    Frames,
    bus_of,
    decode_frame_rows,
    decode_frames,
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



def _logged_frames(parts: list[tuple[Frames, np.ndarray]],
                   time_zero_ns: int | None) -> LoggedFrames:
    parts = parts or [(decode_frames([]), np.zeros(0, dtype=np.int8))]
    decoded = Frames(*(np.concatenate([getattr(f, field.name) for f, _ in parts])
                       for field in dataclasses.fields(Frames)))
    directions = np.concatenate([d for _, d in parts])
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




class _Collector:
    """What the records of a run log hold, as they come: top-level records, and chunks parsed
    here (a message is a few struct reads, its frames gathered with numpy a chunk at a time)."""

    def __init__(self) -> None:
        self.channels: dict[int, str] = {}
        self.by_topic: dict[str, list[dict[str, Any]]] = {}
        self.counts: dict[int, int] = {}
        self.metadata: dict[str, str] = {}
        self.attachments: dict[str, bytes] = {}
        self.frame_topics: dict[int, str] = {}
        self.frames: list[tuple[Frames, np.ndarray]] = []
        self.time_zero_ns: int | None = None
        self.header = self.complete = False

    def topic_counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for channel_id, k in self.counts.items():
            topic = self.channels.get(channel_id, "?")
            counts[topic] = counts.get(topic, 0) + k
        return counts

    def channel(self, record) -> None:
        self.channels[record.id] = record.topic
        if record.topic in (TX_TOPIC, RX_TOPIC):
            self.frame_topics[record.id] = TX if record.topic == TX_TOPIC else RX
            if (zero := record.metadata.get(TIME_ZERO_KEY, "")).isdecimal():
                self.time_zero_ns = int(zero)

    def message(self, channel_id: int, data) -> None:
        """A message outside the frame channels (those are gathered by :meth:`chunk`)."""
        self.counts[channel_id] = self.counts.get(channel_id, 0) + 1
        topic = self.channels.get(channel_id, "?")
        if topic in (TICK_TOPIC, END_POINT_TOPIC, EVENTS_TOPIC):
            self.by_topic.setdefault(topic, []).append(orjson.loads(data))

    def add_frames(self, buffer: bytes, starts, sizes, directions) -> None:
        """Frame messages at ``starts`` (``sizes`` bytes) of ``buffer``."""
        if not len(starts):
            return
        raw = np.frombuffer(buffer, dtype=np.uint8)
        first, sizes = np.asarray(starts), np.asarray(sizes)
        size = int(sizes[0])
        try:
            if (sizes == size).all():
                decoded = decode_frame_rows(raw[first[:, None] + np.arange(size)])
            else:
                decoded = decode_frames([buffer[a:a + k] for a, k in zip(first.tolist(),
                                                                          sizes.tolist())])
        except ValueError as e:
            raise InputError(f"a raw CAN frame of the run log cannot be decoded: {e}") from None
        self.frames.append((decoded, np.asarray(directions, dtype=np.int8)))

    def chunk(self, chunk, indexes: list[bytes]) -> None:
        """The records of one chunk, through its Message Index records (``indexes``: their
        bodies) when they account for every record of it, else record by record."""
        data = decompress(chunk)
        if not (indexes and self._indexed(data, indexes)):
            self._scan(data)

    def _indexed(self, data: bytes, indexes: list[bytes]) -> bool:
        """Read a chunk whose records are all messages, every one in ``indexes``: the frames
        gathered with numpy, the other messages one by one in file order. False (nothing
        read) when the indexes do not cover the chunk exactly."""
        channels, offsets = [], []
        for body in indexes:
            if len(body) < 6:
                return False
            (channel_id,) = CHANNEL_ID.unpack_from(body, 0)
            (size,) = struct.unpack_from("<I", body, 2)
            if 6 + size > len(body) or size % 16:
                return False
            entries = np.frombuffer(body, dtype="<u8", offset=6, count=size // 8)
            offsets.append(entries[1::2].astype(np.int64))
            channels.append(np.full(size // 16, channel_id, dtype=np.int64))
        offset = np.concatenate(offsets)
        order = np.argsort(offset, kind="stable")
        offset, channel = offset[order], np.concatenate(channels)[order]
        raw = np.frombuffer(data, dtype=np.uint8)
        if not len(offset) or offset[0] != 0 or offset[-1] + 31 > len(raw):
            return False
        head = raw[offset[:, None] + np.arange(11)]
        length = head[:, 1:9].copy().view("<u8")[:, 0].astype(np.int64)
        end = offset + 9 + length
        if ((head[:, 0] != MESSAGE).any() or end[-1] != len(raw)
                or (offset[1:] != end[:-1]).any()
                or (head[:, 9:11].copy().view("<u2")[:, 0] != channel).any()):
            return False
        is_frame = np.isin(channel, list(self.frame_topics))
        view = memoryview(data)
        for o, e, c in zip(offset[~is_frame].tolist(), end[~is_frame].tolist(),
                           channel[~is_frame].tolist()):
            self.message(c, view[o + 31:e])
        if is_frame.any():
            frame_channel = channel[is_frame]
            for c, k in zip(*np.unique(frame_channel, return_counts=True)):
                self.counts[int(c)] = self.counts.get(int(c), 0) + int(k)
            rx = np.isin(frame_channel, [c for c, d in self.frame_topics.items() if d == RX])
            self.add_frames(data, offset[is_frame] + 31, length[is_frame] - 22,
                            np.where(rx, RX, TX))
        return True

    def _scan(self, data: bytes) -> None:
        """A chunk's records one by one (a chunk without complete indexes, or with other
        records than messages: another writer's channels)."""
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel

        view = memoryview(data)
        frame_topics, counts = self.frame_topics, self.counts
        starts: list[int] = []
        sizes: list[int] = []
        directions: list[int] = []
        pos, end = 0, len(data)
        while pos + 9 <= end:
            opcode, length = RECORD_HEAD.unpack_from(data, pos)
            body = pos + 9
            pos = body + length
            if pos > end:
                break  # a chunk's records never run past it; a broken one ends here
            if opcode == MESSAGE:
                (channel_id,) = CHANNEL_ID.unpack_from(data, body)
                direction = frame_topics.get(channel_id)
                if direction is None:
                    self.message(channel_id, view[body + 22:pos])
                else:
                    counts[channel_id] = counts.get(channel_id, 0) + 1
                    starts.append(body + 22)
                    sizes.append(length - 22)
                    directions.append(direction)
            elif opcode == CHANNEL:
                self.add_frames(data, starts, sizes, directions)
                starts, sizes, directions = [], [], []
                self.channel(Channel.read(ReadDataStream(io.BytesIO(data[body:pos]))))
        self.add_frames(data, starts, sizes, directions)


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
    from mcap.data_stream import ReadDataStream
    from mcap.records import Attachment, Channel, Chunk, Message, Metadata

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
        pending: list = []  # the chunk before its message indexes: (chunk, index bodies)
        try:
            for opcode, body in records(stream, size):
                if opcode == MESSAGE_INDEX:
                    if pending:
                        pending[0][1].append(body)
                    continue
                if pending:
                    log.chunk(*pending.pop())
                if opcode == CHUNK:
                    pending.append((Chunk.read(ReadDataStream(io.BytesIO(body))), []))
                elif opcode == HEADER:
                    log.header = True
                elif opcode == CHANNEL:
                    log.channel(Channel.read(ReadDataStream(io.BytesIO(body))))
                elif opcode == MESSAGE:
                    record = Message.read(ReadDataStream(io.BytesIO(body)), len(body))
                    if record.channel_id in log.frame_topics:
                        log.counts[record.channel_id] = log.counts.get(record.channel_id, 0) + 1
                        log.add_frames(record.data, [0], [len(record.data)],
                                       [log.frame_topics[record.channel_id]])
                    else:
                        log.message(record.channel_id, record.data)
                elif opcode == METADATA:
                    record = Metadata.read(ReadDataStream(io.BytesIO(body)))
                    if record.name == METADATA_NAME:
                        log.metadata = dict(record.metadata)
                elif opcode == ATTACHMENT:
                    record = Attachment.read(ReadDataStream(io.BytesIO(body)))
                    log.attachments[record.name] = bytes(record.data)
                elif opcode == FOOTER:
                    log.complete = True
        except InputError:
            raise
        except Exception:  # a broken record: mcap's, struct's, zstandard's errors share no base
            pass
        try:  # a last chunk whose indexes were cut (or not written)
            if pending:
                log.chunk(*pending.pop())
        except InputError:
            raise
        except Exception:  # broken: the file is read up to the chunk before
            pass
    if not log.header:
        raise InputError(f"run log {path} is cut inside its header")
    if TICK_TOPIC not in log.channels.values() and not log.metadata:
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
        frames=_logged_frames(log.frames, log.time_zero_ns) if log.frame_topics else None,
    )
