"""The ``/can/tx`` and ``/can/rx`` frames of an MCAP file (a run log, a file of
:func:`cdmtool.io.can_writers.write_frames_mcap`, another tool's ``can_msgs/msg/Frame``
recording) as :class:`~cdmtool.formats.frames.CanFrames`, through the one reader of those channels
(:mod:`cdmtool.formats.mcap_records`)."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cdmtool.errors import InputError, UnknownChannel
from cdmtool.formats.frames import UNKNOWN, CanFrames, concat_frames, empty_frames
from cdmtool.formats.mcap_records import MAGIC, CanChannelReader, check_not_corrupt, read_records
from cdmtool.io.candump import open_log as _open


def _frame_bus(frame_ids: np.ndarray, channels: tuple[str, ...], path: Path) -> np.ndarray:
    """Bus indexes of ``header.frame_id`` values: our decimal bus indexes, or channel names
    of the map (what another tool may write); InputError naming any other."""
    from cdmtool.formats.can_msgs import bus_of

    bus = bus_of(frame_ids)
    names = np.asarray(frame_ids, dtype=str)
    for index, name in enumerate(channels):
        bus[(bus < 0) & (names == name)] = index
    bad = (bus < 0) | (bus >= len(channels))
    if bad.any():
        name = str(names[bad][0])
        raise UnknownChannel(f"{path}: frames with frame_id {name!r}, which is neither a bus "
                             f"of the bus map (0–{len(channels) - 1}) nor one of its channels "
                             f"({', '.join(channels)}); give the log's channel names in bus "
                             "order")
    return bus.astype(np.int16)


#: MCAP metadata record of a file written by write_frames_mcap
CAN_LOG_METADATA = "cdmtool.can_log"


class _McapFrames(CanChannelReader):
    """The ``/can/*`` frames of an MCAP file (:class:`~cdmtool.formats.mcap_records.CanChannelReader`)
    as CanFrames a chunk at a time (error frames skipped and counted, the bus of each frame_id
    in the bus map), and whether :func:`write_frames_mcap` wrote the file, with directions it
    inferred."""

    def __init__(self, path: Path, channels: tuple[str, ...]):
        super().__init__(f"{path}: a CAN frame message cannot be decoded")
        self.path = path
        self.bus_channels = channels
        self.parts: list[CanFrames] = []
        self.ours = self.inferred = False

    def metadata_record(self, record) -> None:
        if record.name == CAN_LOG_METADATA:
            self.ours = True
            self.inferred = record.metadata.get("direction") == "inferred"

    def keep(self, decoded, directions: np.ndarray) -> None:
        keep = ~decoded.is_error
        part = empty_frames(int(keep.sum()))
        sec, ns = np.divmod(decoded.stamp_ns[keep], 1_000_000_000)
        part.time_s[:] = sec + ns / 1e9
        part.bus[:] = _frame_bus(decoded.frame_id[keep], self.bus_channels, self.path)
        part.arbitration_id[:] = decoded.id[keep]
        part.is_extended[:] = decoded.is_extended[keep]
        part.is_remote[:] = decoded.is_rtr[keep]
        part.dlc[:] = decoded.dlc[keep]
        part.data[:] = decoded.data[keep]
        part.direction[:] = directions[keep]
        part.skipped["error"] = int((~keep).sum())
        self.parts.append(part)


def read_mcap_frames(path: Path, channels: tuple[str, ...],
               progress: Callable[[int], None] | None) -> CanFrames:
    """The ``/can/tx`` and ``/can/rx`` frames of an MCAP file in time order (a file of
    :func:`write_frames_mcap`: in the order of the log it was made from, so that a round trip
    keeps it); a file cut short (its writer killed) reads up to its last complete chunk
    (:attr:`CanFrames.complete` is False). Error frames are skipped and counted."""
    from cdmtool.formats.can_msgs import RX_TOPIC, TX_TOPIC

    sink = _McapFrames(path, channels)
    with _open(path) as stream:
        magic = stream.read(len(MAGIC))
        if magic != MAGIC:
            raise InputError(f"{path} {'is empty' if not magic else 'is not an MCAP file'}")
        size = os.fstat(stream.fileno()).st_size
        done = read_records(stream, size, sink, progress)
        check_not_corrupt(stream, size, sink, str(path))
    if not sink.header:
        raise InputError(f"{path} is truncated inside its MCAP header (it ends at byte "
                         f"{size:,})")
    if progress is not None:
        progress(max(0, size - done))
    if not sink.frame_topics:
        raise InputError(f"{path} holds no CAN frames: it has no {TX_TOPIC} or {RX_TOPIC} "
                         "channel")
    frames = concat_frames(sink.parts)
    if not sink.ours:  # a run log writes its tx and rx frames in batches of their own
        frames = frames.sorted_by_time()
    if sink.inferred:  # the log the file was made from did not say: neither do we
        frames.direction[:] = UNKNOWN
    return dataclasses.replace(frames, complete=sink.complete)

