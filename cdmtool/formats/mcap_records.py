"""MCAP's records as cdmtool reads and writes them: the one place for the format's constants
and primitives (the MCAP specification, https://mcap.dev/spec), used by the run log's reader
and writer (:mod:`cdmtool.runlog`) and the raw-log reader and writer (:mod:`cdmtool.io.mcap_frames`,
:mod:`cdmtool.io.can_writers`).

- :data:`MAGIC` and the opcodes (``mcap``'s :class:`~mcap.opcode.Opcode`, as plain ints);
- :data:`RECORD_HEAD` (opcode, length), :data:`MESSAGE_HEAD` (the 31 bytes before a message's
  data) and :func:`message_heads` to build many at once;
- :func:`records`: a file's records in order, up to its footer or where it is cut;
  :func:`decompress`: a chunk's records;
- :class:`McapFile`: a chunked, indexed MCAP file written from whole blocks of Message records;
- :func:`read_records` and :class:`CanChannelReader`: the one reader of the ``/can/tx`` and
  ``/can/rx`` channels, which the run log's reader extends with its other channels.
"""

from __future__ import annotations

import dataclasses
import io
import queue
import struct
import threading
import zlib
from collections.abc import Callable
from typing import BinaryIO

import numpy as np
from mcap.exceptions import McapError
from mcap.opcode import Opcode

from cdmtool import interrupts
from cdmtool.errors import InputError
from cdmtool.formats.can_msgs import RX_TOPIC, TX_TOPIC, Frames, decode_frame_rows, decode_frames
from cdmtool.formats.frames import RX, TX

#: the 8 bytes every MCAP file starts (and ends) with, from the MCAP specification
MAGIC = b"\x89MCAP0\r\n"
HEADER, FOOTER, SCHEMA, CHANNEL = (int(Opcode.HEADER), int(Opcode.FOOTER), int(Opcode.SCHEMA),
                                   int(Opcode.CHANNEL))
MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = (int(Opcode.MESSAGE), int(Opcode.CHUNK),
                                              int(Opcode.MESSAGE_INDEX), int(Opcode.CHUNK_INDEX))
ATTACHMENT, ATTACHMENT_INDEX, STATISTICS = (int(Opcode.ATTACHMENT), int(Opcode.ATTACHMENT_INDEX),
                                            int(Opcode.STATISTICS))
METADATA, METADATA_INDEX, SUMMARY_OFFSET = (int(Opcode.METADATA), int(Opcode.METADATA_INDEX),
                                            int(Opcode.SUMMARY_OFFSET))
#: every record: opcode, length of its body
RECORD_HEAD = struct.Struct("<BQ")
#: a Message record's body starts with its channel id
CHANNEL_ID = struct.Struct("<H")
#: a chunk is closed when its records reach this size (and every flush_interval)
CHUNK_SIZE = 1 << 20
#: zstd level of the chunks: 1 compresses a tick in a third of the time of the library's
#: default 3, and no worse (bench/bench_control.py prints both)
ZSTD_LEVEL = 1

#: the head of an MCAP Message record (opcode, record length, channel id, sequence, log time,
#: publish time), followed by the message's data
MESSAGE_HEAD = np.dtype([("opcode", "u1"), ("length", "<u8"), ("channel", "<u2"),
                          ("sequence", "<u4"), ("log_time", "<u8"), ("publish_time", "<u8")])
MESSAGE_HEAD_SIZE = MESSAGE_HEAD.itemsize  # 31
MESSAGE_PACK = struct.Struct("<BQHIQQ")
assert MESSAGE_PACK.size == MESSAGE_HEAD_SIZE


def message_heads(channel: np.ndarray | int, sequence: np.ndarray, log_time: np.ndarray,
                   data_size: np.ndarray | int) -> np.ndarray:
    """Message record heads, (n,) of :data:`MESSAGE_HEAD`, publish time = log time."""
    heads = np.empty(len(log_time), dtype=MESSAGE_HEAD)
    heads["opcode"] = MESSAGE
    heads["length"] = MESSAGE_HEAD_SIZE - 9 + np.asarray(data_size)
    heads["channel"] = channel
    heads["sequence"] = sequence
    heads["log_time"] = log_time
    heads["publish_time"] = log_time
    return heads


#: records a reader of the data in order skips: the summary's indexes and its own records
_SKIPPED = {CHUNK_INDEX, ATTACHMENT_INDEX, STATISTICS, METADATA_INDEX, SUMMARY_OFFSET}


class BrokenRecord(Exception):
    """A record that the MCAP format cannot hold: what is wrong with it (the reader says where)."""


#: what parsing a broken record raises: mcap's record classes (struct, utf-8, their own),
#: zstandard's; a bug of ours (a TypeError, …) is none of these and is not caught
FORMAT_ERRORS: tuple[type[BaseException], ...] = (BrokenRecord, struct.error,
                                                    UnicodeDecodeError, McapError)


def records(stream, size: int):
    """(offset, opcode, body) of the file's records in order, from after the magic, skipping
    the summary's indexes; ends at the footer or where the file is cut. (mcap's StreamReader
    parses each Message Index entry in Python: most of a read; here a chunk's indexes are
    read with numpy.)"""
    pos = len(MAGIC)
    while pos + 9 <= size:
        stream.seek(pos)
        offset = pos
        opcode, length = RECORD_HEAD.unpack(stream.read(9))
        pos += 9 + length
        if pos > size:
            return  # cut inside this record (or a broken length: see ends_closed)
        if opcode not in _SKIPPED:
            yield offset, opcode, stream.read(length)
        if opcode == FOOTER:
            return


def ends_closed(stream, size: int) -> bool:
    """Whether the file ends with MCAP's closing magic: a writer that finished it (a file cut
    by a killed writer does not), so that records broken before the footer are corruption."""
    if size < 2 * len(MAGIC):
        return False
    stream.seek(size - len(MAGIC))
    return stream.read(len(MAGIC)) == MAGIC


def summary_counts(stream, size: int) -> dict[str, int]:
    """Messages per topic as a closed file's summary states them (its Statistics record, its
    channels named by the summary's Channel records): what a reader may size its tables by
    before reading. Empty for a file without a footer or whose summary holds no statistics,
    or cannot be read (a hint only: the records themselves are what is read)."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Footer, Statistics

    footer_at = size - len(MAGIC) - 9 - 20
    if not ends_closed(stream, size) or footer_at < len(MAGIC):
        return {}
    try:
        stream.seek(footer_at)
        opcode, length = RECORD_HEAD.unpack(stream.read(9))
        if opcode != FOOTER or length != 20:
            return {}
        footer = Footer.read(ReadDataStream(io.BytesIO(stream.read(20))))
        start, end = footer.summary_start, footer.summary_offset_start or footer_at
        if not len(MAGIC) <= start <= end <= footer_at:
            return {}
        stream.seek(start)
        summary = stream.read(end - start)
        topics: dict[int, str] = {}
        counts: dict[int, int] = {}
        pos = 0
        while pos + 9 <= len(summary):
            opcode, length = RECORD_HEAD.unpack_from(summary, pos)
            body = summary[pos + 9:pos + 9 + length]
            pos += 9 + length
            if opcode == CHANNEL:
                channel = Channel.read(ReadDataStream(io.BytesIO(body)))
                topics[channel.id] = channel.topic
            elif opcode == STATISTICS:
                counts = Statistics.read(ReadDataStream(io.BytesIO(body))).channel_message_counts
    except (*FORMAT_ERRORS, OSError, ValueError):
        return {}
    return {topics[i]: n for i, n in counts.items() if i in topics}


def decompress(chunk) -> bytes:
    """The records of a Chunk (mcap's record), decompressed and checked against its CRC
    (when it has one); BrokenRecord if they cannot be."""
    if chunk.compression == "zstd":
        import zstandard

        try:
            data = zstandard.ZstdDecompressor().decompress(
                chunk.data, max_output_size=chunk.uncompressed_size)
        except zstandard.ZstdError as e:
            raise BrokenRecord(f"its zstd data cannot be decompressed: {e}") from None
    elif chunk.compression == "lz4":
        import lz4.frame

        try:
            data = lz4.frame.decompress(chunk.data)
        except RuntimeError as e:  # lz4.frame's error for bad data
            raise BrokenRecord(f"its lz4 data cannot be decompressed: {e}") from None
    elif chunk.compression == "":
        data = bytes(chunk.data)
    else:
        raise InputError(f"a chunk compressed with {chunk.compression!r}, which cdmtool "
                         "does not read")
    if len(data) != chunk.uncompressed_size:
        raise BrokenRecord(f"it decompresses to {len(data):,} bytes, not the "
                           f"{chunk.uncompressed_size:,} it says")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise BrokenRecord("its records do not match its CRC")
    return data


class McapFile:
    """A chunked, indexed MCAP file written from whole blocks of Message records.

    What the ``mcap`` library's Writer writes, with its record classes for everything but the
    blocks: header; schemas, channels, metadata and attachments in the data section; chunks
    (zstd, with the CRC of their records) each followed by a Message Index per channel; and at
    :meth:`finish` the summary (schemas, channels, statistics, chunk, attachment and metadata
    indexes, summary offsets) and the footer with its CRC. Messages in a chunk need not be in
    log-time order (MCAP allows it; readers sort by the indexes)."""

    def __init__(self, stream: BinaryIO, level: int = ZSTD_LEVEL):
        import zstandard

        self.stream = stream
        self.compressor = zstandard.ZstdCompressor(level=level)
        self.schemas: list = []
        self.channels: list = []
        self.chunk_indexes: list = []
        self.attachment_indexes: list = []
        self.metadata_indexes: list = []
        self.counts: dict[int, int] = {}
        self.message_start: int | None = None
        self.message_end = 0
        self._parts: list[bytes] = []
        self._size = 0
        #: per channel: (log times, offsets) of blocks (arrays) and of single messages (ints)
        self._index: dict[int, list[tuple[np.ndarray | int, np.ndarray | int]]] = {}
        self._chunk_start: int | None = None
        self._chunk_end = 0
        # chunks are compressed and written by a thread of their own: zstd and the CRC release
        # the interpreter lock, so that they overlap the next block's serialization
        self._chunks: queue.Queue = queue.Queue(maxsize=2)
        self._failure: BaseException | None = None
        self._thread = threading.Thread(target=self._write_chunks, name="cdmtool-runlog-zstd",
                                        daemon=True)
        self._thread.start()

    def _write_chunks(self) -> None:
        while True:
            job = self._chunks.get()
            try:
                if self._failure is None:
                    self._write_chunk(*job)
            except Exception as e:  # handed to the writer's thread at its next call
                self._failure = e
            finally:
                self._chunks.task_done()

    def _drain(self) -> None:
        """Wait until every chunk handed over is written; raise what writing one raised."""
        self._chunks.join()
        if self._failure is not None:
            raise self._failure

    def _write(self, record) -> tuple[int, int]:
        """Write one record of the mcap library (after the chunks before it); its offset and
        length."""
        from mcap.data_stream import RecordBuilder

        self._drain()
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        offset = self.stream.tell()
        self.stream.write(data)
        return offset, len(data)

    def start(self, profile: str, library: str) -> None:
        from mcap.records import Header
        self.stream.write(MAGIC)
        self._write(Header(profile=profile, library=library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        from mcap.records import Schema

        schema = Schema(id=len(self.schemas) + 1, data=data, encoding=encoding, name=name)
        self.schemas.append(schema)
        self._write(schema)
        return schema.id

    def register_channel(self, topic: str, encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        from mcap.records import Channel

        channel = Channel(id=len(self.channels), topic=topic, message_encoding=encoding,
                          metadata=metadata or {}, schema_id=schema_id)
        self.channels.append(channel)
        self._write(channel)
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        from mcap.records import Metadata, MetadataIndex

        offset, length = self._write(Metadata(name=name, metadata=data))
        self.metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str,
                       data: bytes) -> None:
        from mcap.records import Attachment, AttachmentIndex

        offset, length = self._write(Attachment(create_time=create_time, log_time=log_time,
                                                name=name, media_type=media_type, data=data))
        self.attachment_indexes.append(AttachmentIndex(
            offset=offset, length=length, log_time=log_time, create_time=create_time,
            data_size=len(data), name=name, media_type=media_type))

    def add_records(self, records: bytes, channel: np.ndarray | int, log_time: np.ndarray,
                    record_size: np.ndarray | int) -> None:
        """Add Message records (``records``, one after the other) to the chunk in progress:
        their channels, log times and sizes index them."""
        n = len(log_time)
        if not n:
            return
        sizes = np.broadcast_to(np.asarray(record_size, dtype=np.int64), (n,))
        offsets = self._size + np.concatenate([[0], np.cumsum(sizes[:-1])])
        for c in (np.unique(channel) if np.ndim(channel) else (channel,)):
            mask = slice(None) if not np.ndim(channel) else np.asarray(channel) == c
            times, where = log_time[mask], offsets[mask]
            self._index.setdefault(int(c), []).append((times, where))
            self.counts[int(c)] = self.counts.get(int(c), 0) + len(times)
        low, high = int(log_time.min()), int(log_time.max())
        self._chunk_start = low if self._chunk_start is None else min(self._chunk_start, low)
        self._chunk_end = max(self._chunk_end, high)
        self._parts.append(records)
        self._size += len(records)
        if self._size >= CHUNK_SIZE:
            self.close_chunk()

    def add_message(self, channel: int, log_time: int, data: bytes, sequence: int = 0) -> None:
        """One message (an end point, an event): no numpy, a few of them a tick."""
        record = MESSAGE_PACK.pack(MESSAGE, MESSAGE_HEAD_SIZE - 9 + len(data), channel, sequence,
                                    log_time, log_time) + data
        self._index.setdefault(channel, []).append((log_time, self._size))
        self.counts[channel] = self.counts.get(channel, 0) + 1
        self._chunk_start = log_time if self._chunk_start is None else min(self._chunk_start,
                                                                           log_time)
        self._chunk_end = max(self._chunk_end, log_time)
        self._parts.append(record)
        self._size += len(record)
        if self._size >= CHUNK_SIZE:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Hand the chunk in progress to the thread that compresses and writes it."""
        if self._failure is not None:
            raise self._failure
        if not self._parts:
            return
        index = {}
        for c in sorted(self._index):  # blocks' arrays, and single messages' numbers
            parts = self._index[c]
            entries = np.empty((sum(np.size(t) for t, _ in parts), 2), dtype="<u8")
            entries[:, 0] = np.concatenate([np.atleast_1d(t) for t, _ in parts])
            entries[:, 1] = np.concatenate([np.atleast_1d(w) for _, w in parts])
            index[c] = entries
        self._chunks.put((b"".join(self._parts), index, self._chunk_start, self._chunk_end))
        self.message_start = self._chunk_start if self.message_start is None else min(
            self.message_start, self._chunk_start)
        self.message_end = max(self.message_end, self._chunk_end)
        self._parts, self._size, self._index = [], 0, {}
        self._chunk_start, self._chunk_end = None, 0

    def _write_chunk(self, data: bytes, index: dict[int, np.ndarray], start: int,
                     end: int) -> None:
        """Compress and write one chunk and its message indexes (in the chunks' thread)."""
        from mcap.data_stream import RecordBuilder
        from mcap.records import Chunk, ChunkIndex

        compressed = self.compressor.compress(data)
        builder = RecordBuilder()
        Chunk(compression="zstd", data=compressed, message_start_time=start,
              message_end_time=end, uncompressed_crc=zlib.crc32(data),
              uncompressed_size=len(data)).write(builder)
        record = builder.end()
        offset = self.stream.tell()
        self.stream.write(record)
        index_offsets: dict[int, int] = {}
        for c, entries in index.items():
            index_offsets[c] = self.stream.tell()
            self.stream.write(struct.pack("<BQHI", MESSAGE_INDEX, 6 + entries.nbytes, c,
                                          entries.nbytes))
            self.stream.write(entries.tobytes())
        self.chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=offset,
            chunk_length=len(record), message_index_offsets=index_offsets,
            message_index_length=self.stream.tell() - offset - len(record),
            compression="zstd", compressed_size=len(compressed), uncompressed_size=len(data)))

    def flush(self) -> None:
        """Close the chunk in progress and flush the file (a cut file reads up to here)."""
        self.close_chunk()
        self._drain()
        self.stream.flush()

    def finish(self) -> None:
        """The last chunk, the summary and the footer."""
        from mcap.data_stream import RecordBuilder
        from mcap.records import DataEnd, Footer, Statistics, SummaryOffset

        self.close_chunk()
        self._write(DataEnd(data_section_crc=0))  # after the last chunk
        summary_start = self.stream.tell()
        builder = RecordBuilder()
        offsets = []
        groups = ((Opcode.SCHEMA, self.schemas), (Opcode.CHANNEL, self.channels),
                  (Opcode.STATISTICS, [Statistics(
                      attachment_count=len(self.attachment_indexes),
                      channel_count=len(self.channels),
                      channel_message_counts=dict(self.counts),
                      chunk_count=len(self.chunk_indexes),
                      message_count=sum(self.counts.values()),
                      message_end_time=self.message_end,
                      message_start_time=self.message_start or 0,
                      metadata_count=len(self.metadata_indexes),
                      schema_count=len(self.schemas))]),
                  (Opcode.CHUNK_INDEX, self.chunk_indexes),
                  (Opcode.ATTACHMENT_INDEX, self.attachment_indexes),
                  (Opcode.METADATA_INDEX, self.metadata_indexes))
        for opcode, records in groups:
            start = builder.count
            for record in records:
                record.write(builder)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=builder.count - start))
        offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary = builder.end()
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start),
                         zlib.crc32(summary))
        self.stream.write(summary)
        self._write(Footer(summary_start=summary_start, summary_offset_start=offset_start,
                           summary_crc=crc))
        self.stream.write(MAGIC)
        self.stream.flush()


def _rows_at(raw: np.ndarray, starts: np.ndarray, size: int) -> np.ndarray:
    """The (n, size) bytes of ``raw`` at ``starts``: rows taken from a sliding-window view
    (one index a row, not an (n, size) index array)."""
    return np.lib.stride_tricks.sliding_window_view(raw, size)[np.asarray(starts)]


def _le_at(rows: np.ndarray, offset: int, kind: str) -> np.ndarray:
    """The ``kind`` word (a little-endian numpy type) at byte ``offset`` of each row."""
    size = np.dtype(kind).itemsize
    return np.ascontiguousarray(rows[:, offset:offset + size]).view(kind)[:, 0]


def _member(channel: np.ndarray, ids) -> np.ndarray:
    """Whether each of ``channel`` (MCAP channel ids, uint16) is one of ``ids``: a lookup
    table, not a sort (``np.isin``)."""
    table = np.zeros(1 << 16, dtype=bool)
    table[list(ids)] = True
    return table[channel]


class CanChannelReader:
    """The ``/can/tx`` and ``/can/rx`` messages of an MCAP file as :func:`read_records` hands
    its records over: top-level records, and chunks parsed here (a message is a few struct
    reads, its frames gathered with numpy a chunk at a time), in file order
    (:meth:`frame_table`). Every message is counted per channel; a subclass keeps the other
    messages (:meth:`message`), the metadata and the attachments it wants.
    ``decode_error`` begins the InputError of a frame message that cannot be decoded."""

    def __init__(self, decode_error: str) -> None:
        self.decode_error = decode_error
        self.channels: dict[int, str] = {}
        self.counts: dict[int, int] = {}
        #: channel id → TX or RX, for the frame channels
        self.frame_topics: dict[int, int] = {}
        self.frames: list[tuple[Frames, np.ndarray]] = []
        #: channel id → a handler of many of its messages at once, ``(buffer, starts, ends)``
        #: (the byte ranges of each message's data in ``buffer``), instead of :meth:`message`
        #: one by one: what a one-hour log's 3.6 M ticks need
        self.bulk: dict[int, Callable[[bytes, list[int], list[int]], None]] = {}
        #: decode each frame's ``header.frame_id`` (False: only its bus, as frames counted and
        #: not kept need)
        self.frame_ids = True
        self.header = self.complete = False
        #: where read_records stopped short of the footer (a record's offset), and why (None:
        #: the file's bytes ran out)
        self.stopped_at: int | None = None
        self.broken: str | None = None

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

    def message(self, channel_id: int, data) -> None:
        """A message outside the frame channels (those are gathered by :meth:`add_frames`)."""
        self.counts[channel_id] = self.counts.get(channel_id, 0) + 1

    def metadata_record(self, record) -> None:
        """A Metadata record (mcap's)."""

    def attachment(self, record) -> None:
        """An Attachment record (mcap's)."""

    def keep(self, decoded: Frames, directions: np.ndarray) -> None:
        """Keep the frames of one chunk (or one message), decoded, and their directions."""
        self.frames.append((decoded, directions))

    def frame_table(self) -> tuple[Frames, np.ndarray]:
        """Every frame message read, decoded, in file order, and its direction (TX or RX)."""
        parts = self.frames or [(decode_frames([]), np.zeros(0, dtype=np.int8))]
        decoded = Frames(*(np.concatenate([getattr(f, field.name) for f, _ in parts])
                           for field in dataclasses.fields(Frames)))
        return decoded, np.concatenate([d for _, d in parts])

    def add_frames(self, buffer: bytes, starts, sizes, directions) -> None:
        """Frame messages at ``starts`` (``sizes`` bytes) of ``buffer``."""
        if not len(starts):
            return
        raw = np.frombuffer(buffer, dtype=np.uint8)
        first, sizes = np.asarray(starts), np.asarray(sizes)
        size = int(sizes[0])
        try:
            if (sizes == size).all():
                decoded = decode_frame_rows(_rows_at(raw, first, size), self.frame_ids)
            else:
                decoded = decode_frames([buffer[a:a + k] for a, k in zip(first.tolist(),
                                                                          sizes.tolist())])
        except ValueError as e:
            raise InputError(f"{self.decode_error}: {e}") from None
        self.keep(decoded, np.asarray(directions, dtype=np.int8))

    def chunk(self, chunk, indexes: list[bytes], decompressed=None) -> None:
        """The records of one chunk, through its Message Index records (``indexes``: their
        bodies) when they account for every record of it, else record by record;
        ``decompressed``: a future of its :func:`decompress` (made on another thread)."""
        data = decompress(chunk) if decompressed is None else decompressed.result()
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
        head = _rows_at(raw, offset, 11)   # opcode, length (u8), channel id (u2)
        length = _le_at(head, 1, "<u8").astype(np.int64)
        end = offset + 9 + length
        if ((head[:, 0] != MESSAGE).any() or end[-1] != len(raw)
                or (offset[1:] != end[:-1]).any()
                or (_le_at(head, 9, "<u2") != channel).any()):
            return False
        is_frame = _member(channel, self.frame_topics)
        is_bulk = _member(channel, self.bulk)
        one_by_one = ~is_frame & ~is_bulk
        view = memoryview(data)
        for o, e, c in zip(offset[one_by_one].tolist(), end[one_by_one].tolist(),
                           channel[one_by_one].tolist()):
            self.message(c, view[o + 31:e])
        for c, handle in self.bulk.items():
            mine = channel == c
            if k := int(np.count_nonzero(mine)):
                self.counts[c] = self.counts.get(c, 0) + k
                handle(data, (offset[mine] + 31).tolist(), end[mine].tolist())
        if is_frame.any():
            frame_channel = channel[is_frame]
            for c, k in zip(*np.unique(frame_channel, return_counts=True)):
                self.counts[int(c)] = self.counts.get(int(c), 0) + int(k)
            rx = _member(frame_channel, [c for c, d in self.frame_topics.items() if d == RX])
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


def read_records(stream, size: int, sink: CanChannelReader,
                 progress: Callable[[int], None] | None = None) -> int:
    """Hand the records of an MCAP file (``stream``, after its magic; ``size`` bytes) to
    ``sink`` in order, up to the footer or where the file is cut or broken (a record the
    format cannot hold: :data:`FORMAT_ERRORS`; any other exception is raised); a chunk with
    its Message Index records. Where the reading stopped short of the footer is
    ``sink.stopped_at`` (the record's offset) and why ``sink.broken`` (None: the bytes ran
    out); :func:`check_not_corrupt` tells a cut file from a corrupt one. ``progress``: called
    with the bytes read since its last call after each chunk; returns the bytes it was told
    (the rest of the file is the caller's to tell)."""
    from concurrent.futures import ThreadPoolExecutor

    from mcap.data_stream import ReadDataStream
    from mcap.records import Attachment, Channel, Chunk, Message, Metadata

    done = 0
    where = len(MAGIC)

    def chunk(pending: list) -> None:
        """The oldest pending chunk to the sink."""
        nonlocal done
        offset, record, indexes, decompressed = pending.pop(0)
        try:
            sink.chunk(record, indexes, decompressed)
        except FORMAT_ERRORS as e:
            raise _Stop(offset, f"the chunk at byte {offset:,}: {_why(e)}") from None
        if progress is not None:
            progress(stream.tell() - done)
            done = stream.tell()

    def record(offset: int, opcode: int, body: bytes) -> None:
        try:
            _record(sink, opcode, body, offset, pending, ReadDataStream, Chunk, Channel,
                    Message, Metadata, Attachment, unpack)
        except FORMAT_ERRORS as e:
            raise _Stop(offset, f"the record at byte {offset:,}: {_why(e)}") from None

    # the chunks before their message indexes: (offset, chunk, index bodies, its decompress
    # on the other thread); a chunk's next one decompresses while it is read (the zstd of a
    # stream's one-hour log is a sixth of its reading)
    pending: list = []
    with ThreadPoolExecutor(1, thread_name_prefix="cdmtool-decompress") as unpack:
        try:
            for offset, opcode, body in records(stream, size):
                where = offset
                if opcode == MESSAGE_INDEX:
                    if pending:
                        pending[-1][2].append(body)
                    continue
                if opcode == CHUNK and pending:
                    try:
                        record(offset, opcode, body)   # the next chunk, started
                    except _Stop:
                        chunk(pending)   # the one before comes first (its own error too)
                        raise
                    chunk(pending)
                    interrupts.check()   # between chunks: a stop signal's safe point
                    continue
                while pending:
                    chunk(pending)
                    interrupts.check()
                record(offset, opcode, body)
            while pending:  # the last chunk (its indexes maybe cut, or not written)
                chunk(pending)
            if not sink.complete:
                sink.stopped_at = where
        except _Stop as stop:
            sink.stopped_at, sink.broken = stop.args
        finally:
            for *_, decompressed in pending:   # not read: not decompressed either
                decompressed.cancel()
    return done


class _Stop(Exception):
    """Where and why read_records stopped at a broken record."""


def _why(e: BaseException) -> str:
    return str(e) if isinstance(e, BrokenRecord) else f"{type(e).__name__}: {e}"


def _record(sink, opcode: int, body: bytes, offset: int, pending: list, ReadDataStream, Chunk,
            Channel, Message, Metadata, Attachment, unpack) -> None:
    """One top-level record handed to ``sink`` (a chunk kept in ``pending`` for its
    indexes, its decompression submitted to ``unpack``)."""
    if opcode == CHUNK:
        parsed = Chunk.read(ReadDataStream(io.BytesIO(body)))
        pending.append((offset, parsed, [], unpack.submit(decompress, parsed)))
    elif opcode == HEADER:
        sink.header = True
    elif opcode == CHANNEL:
        sink.channel(Channel.read(ReadDataStream(io.BytesIO(body))))
    elif opcode == MESSAGE:
        record = Message.read(ReadDataStream(io.BytesIO(body)), len(body))
        if record.channel_id in sink.frame_topics:
            sink.counts[record.channel_id] = sink.counts.get(record.channel_id, 0) + 1
            sink.add_frames(record.data, [0], [len(record.data)],
                            [sink.frame_topics[record.channel_id]])
        else:
            sink.message(record.channel_id, record.data)
    elif opcode == METADATA:
        sink.metadata_record(Metadata.read(ReadDataStream(io.BytesIO(body))))
    elif opcode == ATTACHMENT:
        sink.attachment(Attachment.read(ReadDataStream(io.BytesIO(body))))
    elif opcode == FOOTER:
        sink.complete = True


def check_not_corrupt(stream, size: int, sink: CanChannelReader, what: str) -> None:
    """InputError if :func:`read_records` stopped before the footer of a file that its writer
    closed (:func:`ends_closed`): not cut, but corrupt, where it says; ``what`` names the file
    (``run log x.mcap``)."""
    if sink.complete or sink.stopped_at is None or not ends_closed(stream, size):
        return
    why = sink.broken or (f"the record at byte {sink.stopped_at:,} runs past the end of the "
                          "file")
    raise InputError(f"{what} is corrupt: {why} (of {size:,} bytes; the file was closed by "
                     "its writer, so this is not a cut log)")
