"""Writing raw CAN frames: candump logs (:func:`write_candump`) and MCAP files of
``can_msgs/msg/Frame`` (:func:`write_frames_mcap`), atomically; a candump log read and written
again is the same bytes, through MCAP too. :func:`summary` says what a set of frames holds, as
:func:`write_frames_mcap` files them."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from cdmtool import interrupts
from cdmtool.drives.c610 import COMMAND_ID_HIGH, COMMAND_ID_LOW
from cdmtool.errors import InputError
from cdmtool.io.canlogs import DEFAULT_CHANNELS
from cdmtool.formats.frames import RX, TX, UNKNOWN, CanFrames
from cdmtool.io.mcap_frames import CAN_LOG_METADATA

#: frames formatted at once by write_candump
_WRITE_CHUNK = 1 << 18
_HEX_CHARS = np.frombuffer(b"0123456789ABCDEF", np.uint8)
_DIRECTION_MARK = {RX: b" R", TX: b" T", UNKNOWN: b""}


def check_writable(frames: CanFrames, channels: Sequence[str], what: str) -> None:
    """InputError unless every frame can be written with ``channels``: a known bus among
    them, a time of 0 s or more; ``what`` names the output."""
    if not len(frames):
        raise InputError(f"no CAN frames to write to the {what}")
    bus = frames.bus
    if bus.min() < 0:
        raise InputError(f"{int((bus < 0).sum()):,} frames are on no known bus (the log "
                         f"does not name their channel): the {what} needs the bus of every "
                         "frame; a log of one bus reads as that bus given one channel "
                         "(--channels NAME)")
    if bus.max() >= len(channels):
        raise InputError(f"frames on bus {int(bus.max())}, but the bus map names only "
                         f"{len(channels)} channels ({', '.join(channels)})")
    if frames.time_s.min() < 0 or not np.isfinite(frames.time_s).all():
        raise InputError(f"the {what} needs times of 0 s or more")


def format_candump(frames: CanFrames, channels: Sequence[str] = DEFAULT_CHANNELS) -> bytes:
    """The lines of a candump log (``candump -l`` format, upper-case hex, microseconds),
    with python-can's `` R``/`` T`` marker where the direction is known. All at once with
    numpy: the lines are grouped by their layout (digits of the seconds, channel, ID length,
    data length, marker), each group filled column by column."""
    names = [str(c).encode() for c in channels]
    micros = np.round(frames.time_s * 1e6).astype(np.int64)
    sec, usec = np.divmod(micros, 1_000_000)
    sec_digits = np.maximum(1, np.searchsorted(10 ** np.arange(19, dtype=np.int64), sec,
                                               side="right"))
    key = ((((sec_digits * 1024 + frames.bus) * 2 + frames.is_extended) * 2
            + frames.is_remote) * 16 + frames.dlc) * 3 + (frames.direction + 1)
    groups, inverse = np.unique(key, return_inverse=True)
    inverse = inverse.reshape(-1)
    layouts = []
    lengths = np.zeros(len(groups), dtype=np.int64)
    for g, k in enumerate(groups.tolist()):
        k, direction = divmod(k, 3)
        k, code = divmod(k, 16)
        k, remote = divmod(k, 2)
        k, ext = divmod(k, 2)
        digits, bus = divmod(k, 1024)
        code = min(code, 8)  # a DLC of 9–15 still means 8 bytes (candump writes no more)
        payload = 1 + (code > 0) if remote else 2 * code
        mark = _DIRECTION_MARK[direction - 1]
        head = 1 + digits + 1 + 6 + 2 + len(names[bus]) + 1
        id_len = 8 if ext else 3
        layouts.append((digits, names[bus], id_len, remote, code, payload, mark, head))
        lengths[g] = head + id_len + 1 + payload + len(mark) + 1
    line_len = lengths[inverse]
    # each line in a row of a table as wide as the longest, kept up to its length at the end
    table = np.empty((len(frames), int(lengths.max(initial=1))), dtype=np.uint8)
    order = np.argsort(inverse, kind="stable")
    bounds = np.searchsorted(inverse[order], np.arange(len(groups) + 1))
    for g, (digits, name, id_len, remote, code, payload, mark, head) in enumerate(layouts):
        rows = order[bounds[g]:bounds[g + 1]]
        m = np.empty((len(rows), int(lengths[g])), dtype=np.uint8)
        m[:, 0] = ord("(")
        s = sec[rows]
        for j in range(digits):
            m[:, 1 + j] = 48 + (s // 10 ** (digits - 1 - j)) % 10
        m[:, 1 + digits] = ord(".")
        u = usec[rows]
        for j in range(6):
            m[:, 2 + digits + j] = 48 + (u // 10 ** (5 - j)) % 10
        c = 8 + digits
        m[:, c:c + 2] = np.frombuffer(b") ", np.uint8)
        m[:, c + 2:c + 2 + len(name)] = np.frombuffer(name, np.uint8)
        m[:, head - 1] = ord(" ")
        ident = frames.arbitration_id[rows].astype(np.int64)
        for j in range(id_len):
            m[:, head + j] = _HEX_CHARS[(ident >> (4 * (id_len - 1 - j))) & 15]
        p = head + id_len
        m[:, p] = ord("#")
        if remote:
            m[:, p + 1] = ord("R")
            if code:
                m[:, p + 2] = 48 + code
        elif payload:
            d = frames.data[rows, :payload // 2]
            m[:, p + 1:p + 1 + payload:2] = _HEX_CHARS[d >> 4]
            m[:, p + 2:p + 2 + payload:2] = _HEX_CHARS[d & 15]
        q = p + 1 + payload
        if mark:
            m[:, q:q + 2] = np.frombuffer(mark, np.uint8)
        m[:, -1] = 10
        table[rows, :m.shape[1]] = m
    return table[np.arange(table.shape[1]) < line_len[:, None]].tobytes()


def write_candump(path: str | Path, frames: CanFrames,
                  channels: Sequence[str] = DEFAULT_CHANNELS) -> Path:
    """Write ``frames`` as a candump log (:func:`format_candump`), atomically: the file is
    complete or not there. Bus b is written as ``channels[b]``."""
    from cdmtool.io.files import atomic_output

    channels = tuple(channels)
    check_writable(frames, channels, "candump log")
    with atomic_output(path, "wb") as f:
        for start in range(0, len(frames), _WRITE_CHUNK):
            interrupts.check()   # between chunks: the temporary file is then discarded
            part = frames.take(slice(start, start + _WRITE_CHUNK))
            f.write(format_candump(part, channels))
    return Path(path)


def _stamp_ns(time_s: np.ndarray) -> np.ndarray:
    """Times in s as int64 ns: whole seconds apart from the fraction, so that no
    nanosecond is lost to float64's 2^53 (1.7e18 ns does not fit it exactly)."""
    sec = np.floor(time_s)
    return sec.astype(np.int64) * 1_000_000_000 + np.round((time_s - sec) * 1e9).astype(np.int64)


def infer_direction(frames: CanFrames) -> np.ndarray:
    """Directions, with the unknown ones taken from the C610 protocol: the host sends the
    command frames (0x200, 0x1FF), everything else is received."""
    ident = frames.arbitration_id
    command = ~frames.is_extended & ((ident == COMMAND_ID_LOW) | (ident == COMMAND_ID_HIGH))
    return np.where(frames.direction == UNKNOWN, np.where(command, TX, RX),
                    frames.direction).astype(np.int8)


def summary(frames: CanFrames, channels: Sequence[str] = DEFAULT_CHANNELS) -> dict:
    """What a set of frames holds, as plain values: ``frames``, ``tx_frames`` and
    ``rx_frames`` (as :func:`write_frames_mcap` files them), ``direction`` (``logged`` or
    ``inferred``), ``buses`` (frames per channel name), ``skipped``, ``start_s``, ``end_s``,
    ``complete``."""
    tx = int((infer_direction(frames) == TX).sum())
    buses, counts = np.unique(frames.bus, return_counts=True)
    return {
        "frames": len(frames),
        "tx_frames": tx,
        "rx_frames": len(frames) - tx,
        "direction": "inferred" if (frames.direction == UNKNOWN).any() else "logged",
        "buses": {(channels[b] if 0 <= b < len(channels) else "unknown"): int(n)
                  for b, n in zip(buses.tolist(), counts.tolist())},
        "skipped": {k: int(v) for k, v in frames.skipped.items()},
        "start_s": float(frames.time_s.min()) if len(frames) else None,
        "end_s": float(frames.time_s.max()) if len(frames) else None,
        "complete": frames.complete,
    }


def write_frames_mcap(path: str | Path, frames: CanFrames,
                      channels: Sequence[str] = DEFAULT_CHANNELS,
                      metadata: dict[str, str] | None = None) -> Path:
    """Write ``frames`` as an MCAP file of ``can_msgs/msg/Frame`` (ROS 2 profile): sent frames
    on ``/can/tx``, received ones on ``/can/rx``, ``header.frame_id`` the bus index;
    atomically. Frames of unknown direction go where the C610 protocol puts them
    (:func:`infer_direction`), and the metadata record ``cdmtool.can_log`` says
    ``direction = inferred`` so that reading the file gives them back as unknown. Its other
    keys: ``channels`` (comma-separated) and ``metadata``'s."""
    from mcap.writer import CompressionType, Writer

    from cdmtool.io.files import atomic_output
    from cdmtool.formats.can_msgs import (
        MESSAGE_ENCODING,
        MESSAGE_SIZE,
        RX_TOPIC,
        SCHEMA,
        SCHEMA_ENCODING,
        SCHEMA_NAME,
        TX_TOPIC,
        encode_frames,
    )

    channels = tuple(channels)
    check_writable(frames, channels, "MCAP file")
    inferred = bool((frames.direction == UNKNOWN).any())
    direction = infer_direction(frames)
    record = {"channels": ",".join(channels),
              "direction": "inferred" if inferred else "logged", **(metadata or {})}
    with atomic_output(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="cdmtool")
        schema = writer.register_schema(SCHEMA_NAME, SCHEMA_ENCODING, SCHEMA)
        topic_id = {TX: writer.register_channel(TX_TOPIC, MESSAGE_ENCODING, schema),
                    RX: writer.register_channel(RX_TOPIC, MESSAGE_ENCODING, schema)}
        writer.add_metadata(CAN_LOG_METADATA, {str(k): str(v) for k, v in record.items()})
        for start in range(0, len(frames), _WRITE_CHUNK):
            interrupts.check()   # between chunks: the temporary file is then discarded
            part = frames.take(slice(start, start + _WRITE_CHUNK))
            stamps = _stamp_ns(part.time_s)
            blob = encode_frames(stamps, part.bus, part.arbitration_id, part.dlc, part.data,
                                 is_extended=part.is_extended, is_rtr=part.is_remote).tobytes()
            ids = np.where(direction[start:start + _WRITE_CHUNK] == TX, topic_id[TX],
                           topic_id[RX]).tolist()
            add = writer.add_message
            for i, (cid, stamp) in enumerate(zip(ids, stamps.tolist())):
                add(cid, stamp, blob[i * MESSAGE_SIZE:(i + 1) * MESSAGE_SIZE], stamp)
        writer.finish()
    return Path(path)

