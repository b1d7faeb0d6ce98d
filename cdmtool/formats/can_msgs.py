"""Raw CAN frames as ROS 2 ``can_msgs/msg/Frame`` messages (CDR), one or many at a time.

The run log's ``/can/tx`` and ``/can/rx`` channels hold every frame sent and received, in the
message type ROS 2 and Foxglove users expect (ros-industrial ``ros_canopen`` / ``ros2_canopen``):
``std_msgs/Header header``, ``uint32 id``, ``bool is_rtr``, ``bool is_extended``,
``bool is_error``, ``uint8 dlc``, ``uint8[8] data``. The schema is ``ros2msg`` text with its
dependencies appended as ROS 2 tools write them; messages are ``cdr``: an encapsulation header
(``00 01 00 00``, little-endian XCDR1) and the fields, each aligned to its own size from the
start of the body.

``header.stamp`` is the frame's time (ns since the Unix epoch, as the MCAP log time);
``header.frame_id`` is the **bus index** as a decimal string (``"0"``, ``"1"``, ``"2"``: the bus
of the bus map). Bytes of ``data`` beyond ``dlc`` are zero.

:func:`encode_frame` / :func:`decode_frame` handle one message; :func:`encode_frames` and
:func:`decode_frames` handle many with numpy (the run log gets ~19,000 frames a second).
"""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Sequence

import numpy as np

from cdmtool.formats.frames import MAX_STANDARD_ID, bad_frames, first_problem, frame_problem

TX_TOPIC = "/can/tx"
RX_TOPIC = "/can/rx"
SCHEMA_NAME = "can_msgs/msg/Frame"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"

#: the separator line between concatenated message definitions (80 ``=``, as rosbag2 writes)
_SEPARATOR = "=" * 80
#: the ``ros2msg`` schema of ``can_msgs/msg/Frame`` with std_msgs/Header and
#: builtin_interfaces/Time appended
SCHEMA_TEXT = f"""\
std_msgs/Header header
uint32 id
bool is_rtr
bool is_extended
bool is_error
uint8 dlc
uint8[8] data
{_SEPARATOR}
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
{_SEPARATOR}
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
SCHEMA = SCHEMA_TEXT.encode()

#: XCDR1 encapsulation headers: little-endian (what we write) and big-endian (every CDR
#: message of the run log begins with one)
CDR_LE = b"\x00\x01\x00\x00"
CDR_BE = b"\x00\x00\x00\x00"
#: largest bus index whose frame_id (≤ 3 digits) keeps every message 36 bytes long
MAX_BUS = 999
#: length of one message of ours: header 4 + stamp 8 + frame_id length 4 + up to 4 bytes of
#: string and padding + id 4 + 3 bools and dlc 4 + data 8
MESSAGE_SIZE = 36

#: the record of one of our messages, as numpy sees it (little-endian, no gaps)
_RECORD = np.dtype([
    ("encapsulation", "V4"), ("sec", "<i4"), ("nanosec", "<u4"), ("frame_id_length", "<u4"),
    ("frame_id", "S4"), ("id", "<u4"), ("is_rtr", "u1"), ("is_extended", "u1"),
    ("is_error", "u1"), ("dlc", "u1"), ("data", "u1", (8,)),
])
assert _RECORD.itemsize == MESSAGE_SIZE


@dataclasses.dataclass(frozen=True)
class Frame:
    """One decoded ``can_msgs/msg/Frame``."""

    stamp_ns: int
    frame_id: str
    id: int
    is_rtr: bool
    is_extended: bool
    is_error: bool
    dlc: int
    #: the 8 bytes of ``data`` (those beyond ``dlc`` included)
    data: bytes

    @property
    def payload(self) -> bytes:
        """The first ``dlc`` bytes of data."""
        return self.data[:min(self.dlc, 8)]


@dataclasses.dataclass(frozen=True)
class Frames:
    """Many decoded frames, one array each (length n; ``data`` is (n, 8) uint8)."""

    stamp_ns: np.ndarray
    #: header.frame_id, objects (str); None where only the bus was asked for
    frame_id: np.ndarray | None
    id: np.ndarray
    is_rtr: np.ndarray
    is_extended: np.ndarray
    is_error: np.ndarray
    dlc: np.ndarray
    data: np.ndarray
    #: the bus index of each frame_id (:func:`bus_of`, found once per distinct frame_id)
    bus: np.ndarray

    def __len__(self) -> int:
        return len(self.id)


def _stamp(stamp_ns: int) -> tuple[int, int]:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    if not -2**31 <= sec < 2**31:
        raise ValueError(f"stamp {stamp_ns} ns is outside builtin_interfaces/Time")
    return sec, nanosec


def _frame_id(bus: int) -> bytes:
    if not 0 <= int(bus) <= MAX_BUS:
        raise ValueError(f"bus index {bus} is outside 0…{MAX_BUS}")
    return str(int(bus)).encode()


def encode_frame(stamp_ns: int, bus: int, arbitration_id: int, data: bytes = b"", *,
                 is_extended: bool | None = None, is_rtr: bool = False,
                 is_error: bool = False, dlc: int | None = None) -> bytes:
    """One frame as a CDR ``can_msgs/msg/Frame``; ``is_extended`` defaults to the id needing
    29 bits, ``dlc`` to ``len(data)`` (at most 8 bytes: classic CAN)."""
    data = bytes(data)
    arbitration_id = int(arbitration_id)
    if is_extended is None:
        is_extended = arbitration_id > MAX_STANDARD_ID
    dlc = len(data) if dlc is None else int(dlc)
    if problem := frame_problem(arbitration_id, is_extended, len(data), dlc):
        raise ValueError(problem)
    sec, nanosec = _stamp(stamp_ns)
    name = _frame_id(bus)
    head = CDR_LE + struct.pack("<iII", sec, nanosec, len(name) + 1) + name + b"\x00"
    head += b"\x00" * (-(len(head) - 4) % 4)  # align the id to 4 from the body's start
    return head + struct.pack("<I4B8s", arbitration_id, bool(is_rtr), bool(is_extended),
                              bool(is_error), dlc, data)


def _layout(message: bytes) -> tuple[str, int]:
    """The byte order of a message and the length of its frame_id string (with its NUL)."""
    if len(message) < 20:
        raise ValueError(f"a can_msgs/msg/Frame message is at least 20 bytes, not "
                         f"{len(message)}")
    head = bytes(message[:4])
    if head == CDR_LE:
        order = "<"
    elif head == CDR_BE:
        order = ">"
    else:
        raise ValueError(f"not plain CDR (encapsulation {head.hex(' ')})")
    (length,) = struct.unpack_from(order + "I", message, 12)
    end = 16 + length + (-(12 + length) % 4) + 16  # string, its padding, id … data
    if length < 1 or len(message) < end:
        raise ValueError(f"cut can_msgs/msg/Frame message ({len(message)} bytes)")
    return order, length


def decode_frame(message: bytes) -> Frame:
    """One CDR ``can_msgs/msg/Frame`` (either byte order, any frame_id)."""
    order, length = _layout(message)
    sec, nanosec = struct.unpack_from(order + "iI", message, 4)
    name = bytes(message[16:16 + length]).rstrip(b"\x00").decode("utf-8", "replace")
    start = 16 + length
    start += -(start - 4) % 4
    arbitration_id, rtr, ext, err, dlc = struct.unpack_from(order + "I4B", message, start)
    data = bytes(message[start + 8:start + 16])
    return Frame(sec * 1_000_000_000 + nanosec, name, arbitration_id, bool(rtr), bool(ext),
                 bool(err), dlc, data)


def encode_frames(stamp_ns: np.ndarray, bus: np.ndarray, arbitration_id: np.ndarray,
                  dlc: np.ndarray, data: np.ndarray, *, is_extended: np.ndarray | bool = False,
                  is_rtr: np.ndarray | bool = False,
                  is_error: np.ndarray | bool = False) -> np.ndarray:
    """Many frames as CDR messages: an (n, 36) uint8 array, one message a row
    (``bytes(row)`` or a 36-byte slice of ``.tobytes()``). ``data`` is (n, 8) uint8; bytes
    beyond each ``dlc`` are written as zero. Checks ids, buses and dlc like
    :func:`encode_frame`."""
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    n = len(stamp_ns)
    bus = np.broadcast_to(np.asarray(bus, dtype=np.int64), (n,))
    ids = np.broadcast_to(np.asarray(arbitration_id, dtype=np.int64), (n,))
    dlc = np.broadcast_to(np.asarray(dlc, dtype=np.int64), (n,))
    ext = np.broadcast_to(np.asarray(is_extended, dtype=bool), (n,))
    data = np.asarray(data, dtype=np.uint8).reshape(n, 8)
    if n and (bus.min() < 0 or bus.max() > MAX_BUS):
        raise ValueError(f"bus index outside 0…{MAX_BUS}")
    bad = bad_frames(ids, ext, dlc)
    if bad.any():
        raise ValueError(first_problem(bad, ids, ext, dlc))
    sec, nanosec = np.divmod(stamp_ns, 1_000_000_000)
    if n and (sec.min() < -2**31 or sec.max() >= 2**31):
        raise ValueError("stamp outside builtin_interfaces/Time")
    out = np.zeros(n, dtype=_RECORD)
    out["encapsulation"] = np.void(CDR_LE)
    out["sec"] = sec
    out["nanosec"] = nanosec
    digits = np.where(bus >= 100, 3, np.where(bus >= 10, 2, 1))
    out["frame_id_length"] = digits + 1
    out["frame_id"] = bus.astype("S3")  # numpy pads the S4 field with NULs
    out["id"] = ids
    out["is_rtr"] = np.broadcast_to(np.asarray(is_rtr, dtype=bool), (n,))
    out["is_extended"] = ext
    out["is_error"] = np.broadcast_to(np.asarray(is_error, dtype=bool), (n,))
    out["dlc"] = dlc
    keep = np.arange(8) < np.minimum(dlc, 8)[:, None]
    out["data"] = np.where(keep, data, 0)
    return out.view(np.uint8).reshape(n, MESSAGE_SIZE)


def decode_frames(messages: Sequence[bytes]) -> Frames:
    """Many CDR ``can_msgs/msg/Frame`` messages (ours or another tool's: any frame_id, either
    byte order): messages of one length and byte order are decoded together with numpy."""
    n = len(messages)
    out = _FrameArrays(n, frame_ids=True)
    sizes = np.fromiter(map(len, messages), dtype=np.int64, count=n)
    joined = np.frombuffer(b"".join(messages), dtype=np.uint8)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]) if n else sizes
    if n and sizes.min() < 20:
        raise ValueError(f"a can_msgs/msg/Frame message is at least 20 bytes, not "
                         f"{sizes.min()}")
    for size in np.unique(sizes):
        size = int(size)
        in_size = np.flatnonzero(sizes == size)
        out.decode_rows(joined[starts[in_size, None] + np.arange(size)], in_size)
    return out.frames()


def decode_frame_rows(rows: np.ndarray, frame_ids: bool = True) -> Frames:
    """Many CDR ``can_msgs/msg/Frame`` messages of one length, as the rows of an (n, length)
    uint8 array (e.g. gathered from a chunk): as :func:`decode_frames`, without the bytes.
    ``frame_ids=False`` leaves :attr:`Frames.frame_id` None (only its bus is found): a one-hour
    log's 43 M frames counted, not kept."""
    rows = np.asarray(rows, dtype=np.uint8)
    n, size = rows.shape
    if n and size < 20:
        raise ValueError(f"a can_msgs/msg/Frame message is at least 20 bytes, not {size}")
    out = _FrameArrays(n, frame_ids)
    if n:
        out.decode_rows(rows, np.arange(n))
    return out.frames()


class _FrameArrays:
    """The arrays of n decoded frames, filled a block of one length and byte order at a time
    (:meth:`decode_rows`)."""

    def __init__(self, n: int, frame_ids: bool) -> None:
        self.stamp = np.zeros(n, dtype=np.int64)
        self.frame_id = np.empty(n, dtype=object) if frame_ids else None
        self.ids = np.zeros(n, dtype=np.uint32)
        self.flags = np.zeros((n, 4), dtype=np.uint8)
        self.data = np.zeros((n, 8), dtype=np.uint8)
        self.bus = np.full(n, -1, dtype=np.int64)

    def frames(self) -> Frames:
        flags = self.flags
        return Frames(stamp_ns=self.stamp, frame_id=self.frame_id, id=self.ids,
                      is_rtr=flags[:, 0].astype(bool), is_extended=flags[:, 1].astype(bool),
                      is_error=flags[:, 2].astype(bool), dlc=flags[:, 3].copy(),
                      data=self.data, bus=self.bus)

    def decode_rows(self, block: np.ndarray, index: np.ndarray) -> None:
        """Messages of one length (rows of ``block``) into the arrays at ``index``."""
        block = np.ascontiguousarray(block)
        heads = block[:, :4].copy().view("<u4")[:, 0]
        little = heads == _CDR_LE_WORD
        big = heads == _CDR_BE_WORD
        if not (little | big).all():
            head = bytes(block[~(little | big)][0, :4])
            raise ValueError(f"not plain CDR (encapsulation {head.hex(' ')})")
        for order, rows in (("<", little), (">", big)):
            if rows.all():
                self._decode_block(order, block, index)
            elif rows.any():
                self._decode_block(order, block[rows], index[rows])

    def _decode_block(self, order: str, block: np.ndarray, index: np.ndarray) -> None:
        """Messages of one length and byte order (rows of ``block``) into the arrays at
        ``index``: the id, flags and data are the last 16 bytes whatever the frame_id's
        length. A message's length is a multiple of 4 (CDR pads the frame_id), so its
        words are a view of the block."""
        size = block.shape[1]
        if size % 4:
            raise ValueError(f"cut or inconsistent can_msgs/msg/Frame messages ({size} bytes)")
        words = block.view(order + "u4")   # (n, size / 4), no copy
        lengths = words[:, 3].astype(np.int64)
        if ((16 + lengths + (-(12 + lengths) % 4) + 16) != size).any() or (lengths < 1).any():
            raise ValueError(f"cut or inconsistent can_msgs/msg/Frame messages ({size} bytes)")
        self.stamp[index] = (words[:, 1].view(order + "i4").astype(np.int64) * 1_000_000_000
                             + words[:, 2])
        self.ids[index] = words[:, (size - 16) // 4]
        self.flags[index] = block[:, size - 12:size - 8]
        self.data[index] = block[:, size - 8:]
        first, inverse = _distinct_rows(block[:, 16:size - 16])
        strings = block[first, 16:size - 16]
        names = np.array([bytes(u).split(b"\x00", 1)[0].decode("utf-8", "replace")
                          for u in strings], dtype=object)
        if self.frame_id is not None:
            self.frame_id[index] = names[inverse]
        self.bus[index] = bus_of(names)[inverse]   # once per distinct frame_id


#: the encapsulation headers as one little-endian word each
_CDR_LE_WORD = np.frombuffer(CDR_LE, "<u4")[0]
_CDR_BE_WORD = np.frombuffer(CDR_BE, "<u4")[0]
#: distinct frame_ids found by one compare each, before a sort is the cheaper way
_FEW_DISTINCT = 8


def _distinct_rows(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The first row of each distinct row of the (n, k) uint8 ``raw`` (k a multiple of 4),
    and each row's index into them. A run log's frame_ids are its few bus indexes: a compare
    per distinct one, in the order they first appear, instead of a sort of n keys."""
    n, k = raw.shape
    if k == 4:
        keys = raw.view("<u4")[:, 0]
    elif k == 8:
        keys = raw.view("<u8")[:, 0]
    else:
        keys = np.ascontiguousarray(raw).view(f"S{k}")[:, 0]
    inverse = np.full(n, -1, dtype=np.intp)
    first: list[int] = []
    todo = 0
    while n and len(first) < _FEW_DISTINCT:
        inverse[keys == keys[todo]] = len(first)
        first.append(todo)
        free = inverse < 0
        todo = int(free.argmax())
        if not free[todo]:
            return np.array(first, dtype=np.intp), inverse
    if not n:
        return np.zeros(0, dtype=np.intp), inverse
    _, first_of, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return first_of, inverse.reshape(-1)


def bus_of(frame_id: np.ndarray) -> np.ndarray:
    """The bus index of each frame_id (our decimal strings); -1 where it is not one."""
    out = np.full(len(frame_id), -1, dtype=np.int64)
    uniques, inverse = np.unique(np.asarray(frame_id, dtype=str), return_inverse=True)
    values = np.array([int(u) if u.isdecimal() and u.isascii() else -1 for u in uniques],
                      dtype=np.int64)
    if len(uniques):
        out[:] = values[inverse.reshape(-1)]
    return out
