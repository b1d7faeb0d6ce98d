"""The writer process's messages, a block at a time, as Message records of an
:class:`~cdmtool.formats.mcap_records.McapFile` built with numpy: ticks as CDR
``cdmtool/msg/Tick`` (:class:`TickEncoder`), frames as CDR ``can_msgs/msg/Frame`` on
``/can/tx`` and ``/can/rx`` (:mod:`cdmtool.formats.can_msgs`)."""

from __future__ import annotations

import numpy as np

from cdmtool.formats import can_msgs
from cdmtool.formats.frames import ERROR, EXTENDED, REMOTE, RX
from cdmtool.formats.mcap_records import MESSAGE_HEAD_SIZE as _HEAD
from cdmtool.formats.mcap_records import McapFile, message_heads
from cdmtool.runlog.blocks import BLOCK_TICKS, CABLE_FIELDS, SCALAR_FIELDS
from cdmtool.runlog.schema import (
    END_POINT_SCHEMA,
    END_POINT_TOPIC,
    EVENT_SCHEMA,
    EVENTS_TOPIC,
    TICK_MESSAGE_ENCODING,
    TICK_SCHEMA_ENCODING,
    TICK_SCHEMA_NAME,
    TICK_TOPIC,
    TIME_ZERO_KEY,
    schema_bytes,
    tick_message,
    tick_msg_definition,
)


class TickEncoder:
    """The CDR of ticks a block at a time: the values are read into :attr:`cables` (ticks,
    fields, cables) and :attr:`scalars` (ticks, fields); a tick's message is the encapsulation
    header and its float64s, the scalars then per field its cables (:func:`tick_message`)."""

    def __init__(self, n_cables: int, size: int = BLOCK_TICKS):
        self.cables = np.zeros((size, len(CABLE_FIELDS), n_cables))
        self.scalars = np.zeros((size, len(SCALAR_FIELDS)))
        self._messages = np.zeros(size, dtype=tick_message(n_cables))
        self._messages["encapsulation"] = np.void(can_msgs.CDR_LE)

    def messages(self, n: int) -> np.ndarray:
        """The messages of the first ``n`` ticks of its buffers: (n, bytes a message) uint8."""
        return self.encode(self.cables[:n], self.scalars[:n])

    def encode(self, cables: np.ndarray, scalars: np.ndarray) -> np.ndarray:
        """The messages of n ≤ ``size`` ticks given as (n, fields, cables) and (n, scalars)
        values: (n, bytes a message) uint8, valid until the next call."""
        n = len(scalars)
        messages = self._messages[:n]
        values = messages["values"]
        values[:, :len(SCALAR_FIELDS)] = scalars
        values[:, len(SCALAR_FIELDS):] = cables.reshape(n, -1)
        return messages.view(np.uint8).reshape(n, -1)


def tick_messages(cables: np.ndarray, scalars: np.ndarray) -> list[bytes]:
    """The CDR messages of n ticks: (n, fields, cables) and (n, scalars) values."""
    encoder = TickEncoder(cables.shape[2], len(scalars))
    encoder.cables[:] = cables
    encoder.scalars[:] = scalars
    return [row.tobytes() for row in encoder.messages(len(scalars))]


class RunLogChannels:
    """The writer process's channels and sequence numbers; the frames' channels are registered
    when the first frames come."""

    def __init__(self, mcap: McapFile, n_cables: int, start_ns: int):
        self.mcap = mcap
        self.start_ns = start_ns
        tick = mcap.register_schema(TICK_SCHEMA_NAME, TICK_SCHEMA_ENCODING,
                                    tick_msg_definition(n_cables).encode())
        self.ids: dict[str, int] = {
            TICK_TOPIC: mcap.register_channel(TICK_TOPIC, TICK_MESSAGE_ENCODING, tick)}
        for topic, schema in ((END_POINT_TOPIC, END_POINT_SCHEMA),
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


def log_times(start_ns: int, time_s: np.ndarray) -> np.ndarray:
    """Log times (ns since the epoch) of times since the run's start, rounded to the ns."""
    return start_ns + np.rint(np.asarray(time_s) * 1e9).astype(np.int64)


def write_ticks(mcap: McapFile, channels: RunLogChannels, encoder: TickEncoder,
                cables: np.ndarray, scalars: np.ndarray) -> None:
    """Ticks given as (n, fields, cables) and (n, scalars) values (``encoder``'s buffers, or
    any) as /cdmtool/tick messages, ``encoder``'s size at a time."""
    channel = channels.ids[TICK_TOPIC]
    size = len(encoder.scalars)
    for i in range(0, len(scalars), size):
        part = scalars[i:i + size]
        n = len(part)
        _add_messages(mcap, channel, channels.ticks + np.arange(n),
                      log_times(channels.start_ns, part[:, 0]),
                      encoder.encode(cables[i:i + size], part))
        channels.ticks += n


def _add_messages(mcap: McapFile, channel: np.ndarray | int, sequence: np.ndarray,
                  log_time: np.ndarray, payload: np.ndarray) -> None:
    """Messages of one size, ``payload`` (n, bytes) uint8, as Message records (sequence
    numbers modulo 2³², publish time = log time)."""
    n, size = payload.shape
    heads = message_heads(channel, sequence % 2**32, log_time, size)
    records = np.concatenate([heads.view(np.uint8).reshape(n, _HEAD), payload], axis=1)
    mcap.add_records(records.tobytes(), channel, log_time, _HEAD + size)


def write_frames(mcap: McapFile, channels: RunLogChannels, rows: np.ndarray) -> None:
    """Frames (:data:`FRAME_ROW` rows) as /can/tx and /can/rx messages, log time = stamp."""
    n = len(rows)
    tx, rx = channels.frame_channels()
    stamp = log_times(channels.start_ns, rows["time_s"])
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
    _add_messages(mcap, np.where(rx_rows, rx, tx), sequence, stamp, payload)

