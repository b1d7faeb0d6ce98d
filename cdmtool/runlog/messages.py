"""The writer process's messages, a block at a time: ticks as JSON (one orjson call a tick
over dicts built once, :class:`TickEncoder`), frames as CDR ``can_msgs/msg/Frame`` on
``/can/tx`` and ``/can/rx`` (:mod:`cdmtool.io.can_msgs`), as Message records of an
:class:`~cdmtool.io.mcap_records.McapFile` built with numpy."""

from __future__ import annotations

import numpy as np
import orjson

from cdmtool.io import can_msgs
from cdmtool.io.frames import ERROR, EXTENDED, REMOTE, RX
from cdmtool.io.mcap_records import MESSAGE_HEAD_SIZE as _HEAD
from cdmtool.io.mcap_records import McapFile, message_heads
from cdmtool.runlog.blocks import BLOCK_TICKS, CABLE_FIELDS, SCALAR_FIELDS
from cdmtool.runlog.schema import (
    END_POINT_SCHEMA,
    END_POINT_TOPIC,
    EVENT_SCHEMA,
    EVENTS_TOPIC,
    TICK_TOPIC,
    TIME_ZERO_KEY,
    schema_bytes,
    tick_schema,
)


class TickEncoder:
    """The JSON of ticks a block at a time: one dict a tick, built once, whose per-cable
    values are numpy views of :attr:`cables`, so that a block costs its scalars and one
    ``orjson.dumps`` a tick — the bytes ``orjson.dumps`` makes of the tick's dict of floats
    (scalars, then per-cable arrays; numpy floats are written as Python's)."""

    def __init__(self, n_cables: int, size: int = BLOCK_TICKS):
        self.cables = np.zeros((size, len(CABLE_FIELDS), n_cables))
        self.scalars = np.zeros((size, len(SCALAR_FIELDS)))
        self._dicts = [dict.fromkeys(SCALAR_FIELDS, 0.0)
                       | {name: self.cables[k, j] for j, name in enumerate(CABLE_FIELDS)}
                       for k in range(size)]

    def messages(self, n: int) -> list[bytes]:
        """The JSON of the first ``n`` ticks of :attr:`cables` and :attr:`scalars`."""
        dicts = self._dicts[:n]
        for message, row in zip(dicts, self.scalars[:n].tolist()):
            message.update(zip(SCALAR_FIELDS, row))
        dumps, option = orjson.dumps, orjson.OPT_SERIALIZE_NUMPY
        return [dumps(message, option=option) for message in dicts]


def tick_messages(cables: np.ndarray, scalars: np.ndarray) -> list[bytes]:
    """The JSON of n ticks: (n, fields, cables) and (n, scalars) values."""
    encoder = TickEncoder(cables.shape[2], len(scalars))
    encoder.cables[:] = cables
    encoder.scalars[:] = scalars
    return encoder.messages(len(scalars))


class RunLogChannels:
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


def log_times(start_ns: int, time_s: np.ndarray) -> np.ndarray:
    """Log times (ns since the epoch) of times since the run's start, rounded to the ns."""
    return start_ns + np.rint(np.asarray(time_s) * 1e9).astype(np.int64)


def write_ticks(mcap: McapFile, channels: RunLogChannels, encoder: TickEncoder, n: int) -> None:
    """The first n ticks of ``encoder``'s buffers as /cdmtool/tick messages."""
    messages = encoder.messages(n)
    sizes = np.fromiter(map(len, messages), dtype=np.int64, count=n)
    log_time = log_times(channels.start_ns, encoder.scalars[:n, 0])
    heads = message_heads(channels.ids[TICK_TOPIC], channels.ticks + np.arange(n), log_time,
                           sizes).tobytes()
    pieces: list[bytes] = [b""] * (2 * n)
    pieces[0::2] = [heads[i:i + _HEAD] for i in range(0, n * _HEAD, _HEAD)]
    pieces[1::2] = messages
    mcap.add_records(b"".join(pieces), channels.ids[TICK_TOPIC], log_time, _HEAD + sizes)
    channels.ticks += n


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
    heads = message_heads(np.where(rx_rows, rx, tx), sequence % 2**32, stamp,
                           can_msgs.MESSAGE_SIZE)
    records = np.concatenate([heads.view(np.uint8).reshape(n, _HEAD), payload], axis=1)
    mcap.add_records(records.tobytes(), np.where(rx_rows, rx, tx), stamp,
                     _HEAD + can_msgs.MESSAGE_SIZE)

