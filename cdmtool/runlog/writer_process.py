"""The run log's writer process (started by :class:`cdmtool.runlog.writer.RunLogWriter`): MCAP
out of the blocks and items that come through its pipe; it ignores Ctrl-C and SIGTERM (the run
decides when the log ends) and, if the run's process dies, keeps what came, cut like the run.
:class:`LogFile` is the file it writes, the one piece of code that turns blocks and items into
the log's records."""

from __future__ import annotations

import pickle
import struct
import sys
import time
from multiprocessing.connection import Connection

import numpy as np
import orjson

from cdmtool import interrupts
from cdmtool.formats.frames import FRAME_ROW
from cdmtool.formats.mcap_records import McapFile
from cdmtool.runlog.blocks import BLOCK_TICKS, read_exactly
from cdmtool.runlog.messages import RunLogChannels, TickEncoder, write_frames, write_ticks
from cdmtool.runlog.schema import END_POINT_FIELDS, END_POINT_TOPIC, METADATA_NAME, PROFILE


def receive_batch(fd: int, log: LogFile) -> list:
    """Read one :func:`send_batch`: ticks are read into ``log``'s encoder and written at once;
    returns the other items, frames as ``("frames", n, rows)``."""
    encoder = log.encoder
    (size,) = struct.unpack("<Q", read_exactly(fd, 8))
    items = []
    for item in pickle.loads(read_exactly(fd, size)):
        if isinstance(item, tuple) and item[0] == "ticks":
            n = item[1]
            read_exactly(fd, encoder.cables[:n].nbytes, encoder.cables)
            read_exactly(fd, encoder.scalars[:n].nbytes, encoder.scalars)
            log.write_ticks(encoder.cables[:n], encoder.scalars[:n])
        elif isinstance(item, tuple) and item[0] == "frames":
            items.append(("frames", item[1], read_exactly(fd, item[1] * FRAME_ROW.itemsize)))
        else:
            items.append(item)
    return items


def child() -> None:
    """Entry point of the writer process: its two pipes' descriptors are its arguments; the
    first message holds what :func:`_serve` needs."""
    pipe = Connection(int(sys.argv[1]), writable=False)
    result = Connection(int(sys.argv[2]), readable=False)
    interrupts.unblock_ignored()   # blocked since its start (RunLogWriter.open)
    try:
        settings = pipe.recv()
    except EOFError:
        return
    serve(*settings, pipe, result)


class LogFile:
    """The MCAP of one run log as it is written: the header, the channels and the metadata
    record at once (flushed, so that a run cut at once leaves a readable file), then ticks,
    frames, end points, events and attachments as they come; :meth:`finish` writes the
    summary, :meth:`flush` closes the chunk in progress (a cut file reads up to there).
    ``ticks`` and ``frames`` count what was written."""

    def __init__(self, f, n_cables: int, metadata: dict[str, str], start_ns: int,
                 ticks_at_once: int = BLOCK_TICKS):
        self.mcap = McapFile(f)
        self.mcap.start(profile=PROFILE, library="cdmtool")
        self.channels = RunLogChannels(self.mcap, n_cables, start_ns)
        self.encoder = TickEncoder(n_cables, ticks_at_once)
        self.mcap.add_metadata(METADATA_NAME, metadata)
        self.mcap.flush()

    @property
    def ticks(self) -> int:
        return self.channels.ticks

    @property
    def frames(self) -> int:
        return int(self.channels.frames.sum())

    def write_ticks(self, cables: np.ndarray, scalars: np.ndarray) -> None:
        """Ticks as (n, fields, cables) and (n, scalars) values (:attr:`encoder`'s buffers,
        or any)."""
        write_ticks(self.mcap, self.channels, self.encoder, cables, scalars)

    def write_item(self, item: tuple) -> None:
        """Anything but ticks (:func:`write_item`)."""
        write_item(self.mcap, self.channels, item)

    def flush(self) -> None:
        self.mcap.flush()

    def finish(self) -> None:
        self.mcap.finish()


def serve(path: str, n_cables: int, metadata: dict[str, str], start_ns: int,
           flush_interval: float, pipe, result) -> None:
    """The writer process: MCAP out of what comes through ``pipe``; sends
    ``("ok", ticks, frames)`` or an error message through ``result`` at the end."""
    log = None
    fd = pipe.fileno()
    try:
        with open(path, "r+b") as f:
            log = LogFile(f, n_cables, metadata, start_ns)
            last_flush = time.monotonic()
            finished = False
            while True:
                try:
                    items = receive_batch(fd, log) if pipe.poll(flush_interval) else []
                except EOFError:  # the run's process died: keep what came, cut like the run
                    break
                if None in items:
                    finished = True
                for item in items:
                    if item is not None:
                        log.write_item(item)
                if finished:
                    break
                now = time.monotonic()
                if now - last_flush >= flush_interval:
                    log.flush()
                    last_flush = now
            if finished:
                log.finish()
            else:
                log.flush()
    except Exception as e:  # reported to the run, which raises it as a FileError
        report(result, f"{getattr(e, 'strerror', None) or e}")
        return
    report(result, ("ok", log.ticks, log.frames))


def report(result, message) -> None:
    """Send the run the outcome; a run that is gone (killed, or interrupted before it read
    it) is not an error of the writer's: nothing is printed."""
    try:
        result.send(message)
    except OSError:
        pass


def write_item(mcap: McapFile, channels: RunLogChannels, item: tuple) -> None:
    """Write one item from the pipe but ticks: the attachments, a block of frames, end points
    or an event."""
    if item[0] == "attachments":
        for name, media_type, data in item[1]:
            mcap.add_attachment(channels.start_ns, channels.start_ns, name, media_type, data)
        return
    if item[0] == "frames":
        write_frames(mcap, channels, np.frombuffer(item[2], dtype=FRAME_ROW, count=item[1]))
        return
    if item[0] == "end_points":
        channel = channels.ids[END_POINT_TOPIC]
        for t, point in zip(item[1].tolist(), item[2].tolist()):
            mcap.add_message(channel, channels.start_ns + round(t * 1e9), orjson.dumps(
                {"time_s": t, **dict(zip(END_POINT_FIELDS, point))}))
        return
    topic, time_s, message = item
    t = channels.start_ns + round(time_s * 1e9)  # as log_times: to the ns, half to even
    mcap.add_message(channels.ids[topic], t, orjson.dumps(message))
