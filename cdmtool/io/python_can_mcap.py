"""MCAP of ``can_msgs/msg/Frame`` as a python-can log format: :class:`McapReader` and
:class:`McapWriter` are registered under the ``.mcap`` suffix with python-can's plug-in entry
points (``can.io.message_reader``, ``can.io.message_writer``; pyproject.toml), so that
``python -m can.player run.mcap`` replays a run log's or an imported log's frames and
``python -m can.logger -f x.mcap`` records a bus into the file cdmtool reads.

A frame's ``header.frame_id`` is its channel: the writer numbers the channels it sees from 0
in the order they come (the names in the ``cdmtool.can_log`` metadata record's ``channels``),
as :func:`cdmtool.io.can_writers.write_frames_mcap` writes bus indexes; the reader gives a
decimal frame_id back as an int channel, any other as its string. Received frames go on
``/can/rx``, sent ones on ``/can/tx``. CAN FD frames do not fit ``can_msgs/msg/Frame``: the
writer skips and counts them (``skipped_fd`` in the metadata).
"""

from __future__ import annotations

import os
from typing import Any

import can
import numpy as np
from can.io.generic import BinaryIOMessageReader, BinaryIOMessageWriter

from cdmtool.errors import InputError
from cdmtool.formats.mcap_records import MAGIC, CanChannelReader, read_records


class McapReader(BinaryIOMessageReader):
    """The ``/can/tx`` and ``/can/rx`` frames of an MCAP file as :class:`can.Message`, in time
    order (a cut file up to its last complete chunk)."""

    def __init__(self, file: Any, **kwargs: Any) -> None:
        super().__init__(file, mode="rb")

    def __iter__(self):
        self.file.seek(0)
        if self.file.read(len(MAGIC)) != MAGIC:
            raise InputError(f"{getattr(self.file, 'name', 'the file')} is not an MCAP file")
        self.file.seek(0, os.SEEK_END)
        size = self.file.tell()
        self.file.seek(len(MAGIC))
        sink = CanChannelReader("a CAN frame message cannot be decoded")
        read_records(self.file, size, sink)
        decoded, directions = sink.frame_table()
        order = np.argsort(decoded.stamp_ns, kind="stable")
        sec, ns = np.divmod(decoded.stamp_ns.astype(np.int64), 1_000_000_000)
        time_s = sec + ns / 1e9  # as read_can_log: no nanosecond lost to float64
        for i in order.tolist():
            frame_id = str(decoded.frame_id[i])
            dlc = int(decoded.dlc[i])
            yield can.Message(
                timestamp=float(time_s[i]),
                arbitration_id=int(decoded.id[i]),
                is_extended_id=bool(decoded.is_extended[i]),
                is_remote_frame=bool(decoded.is_rtr[i]),
                is_error_frame=bool(decoded.is_error[i]),
                channel=int(frame_id) if frame_id.isdecimal() else frame_id,
                dlc=dlc, data=bytes(decoded.data[i, :min(dlc, 8)]) if not decoded.is_rtr[i]
                else None,
                is_rx=bool(directions[i] == 1), check=False)


class McapWriter(BinaryIOMessageWriter):
    """A bus recorded as MCAP of ``can_msgs/msg/Frame`` (zstd chunks, indexed), what
    ``cdmtool log import`` writes and every cdmtool reader of raw logs reads."""

    def __init__(self, file: Any, **kwargs: Any) -> None:
        from mcap.writer import CompressionType, Writer

        from cdmtool.formats import can_msgs
        from cdmtool.formats.frames import RX, TX

        super().__init__(file, mode="wb")
        self._writer = Writer(self.file, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="cdmtool")
        schema = self._writer.register_schema(can_msgs.SCHEMA_NAME, can_msgs.SCHEMA_ENCODING,
                                              can_msgs.SCHEMA)
        self._topic = {TX: self._writer.register_channel(can_msgs.TX_TOPIC,
                                                         can_msgs.MESSAGE_ENCODING, schema),
                       RX: self._writer.register_channel(can_msgs.RX_TOPIC,
                                                         can_msgs.MESSAGE_ENCODING, schema)}
        self._rx, self._tx = RX, TX
        self._bus: dict[Any, int] = {}
        self._sequence = 0
        self._skipped_fd = 0
        self._finished = False

    def on_message_received(self, msg: can.Message) -> None:
        from cdmtool.formats.can_msgs import encode_frame

        if msg.is_fd:
            self._skipped_fd += 1
            return
        bus = self._bus.setdefault(msg.channel, len(self._bus))
        stamp = round(msg.timestamp * 1e9)
        data = b"" if msg.is_remote_frame else bytes(msg.data[:8])
        dlc = min(msg.dlc, 8) if msg.is_remote_frame else len(data)
        message = encode_frame(stamp, bus, msg.arbitration_id, data,
                               is_extended=msg.is_extended_id, is_rtr=msg.is_remote_frame,
                               is_error=msg.is_error_frame, dlc=dlc)
        self._writer.add_message(self._topic[self._rx if msg.is_rx else self._tx], stamp,
                                 message, stamp, self._sequence)
        self._sequence += 1

    def stop(self) -> None:
        from cdmtool.io.mcap_frames import CAN_LOG_METADATA

        if not self._finished:
            self._finished = True
            names = ",".join("" if c is None else str(c) for c in self._bus)
            self._writer.add_metadata(CAN_LOG_METADATA, {
                "channels": names, "direction": "logged", "source": "python-can",
                "skipped_fd": str(self._skipped_fd)})
            self._writer.finish()
        super().stop()

