"""One model of a CAN frame: the direction enum, the validator, the 24-byte row and the table.

Every package that handles raw CAN frames takes them from here (drives/, runlog/ and io/
import it downward; it imports nothing of cdmtool's):

- :class:`Direction` (``TX`` sent by the host, ``RX`` received, ``UNKNOWN`` where a log does
  not say) and the names ``"tx"`` / ``"rx"`` (the run log's ``/can/tx`` and ``/can/rx``);
- :func:`frame_problem` / :func:`bad_frames`: what classic CAN (CAN 2.0) can carry — at most 8
  data bytes, a DLC of 0…15, an 11-bit standard or 29-bit extended ID;
- :data:`FRAME_ROW`: one frame as a fixed 24-byte record, many to an array. The host's 1 kHz
  loop handles a tick's frames as rows of one preallocated array, not as one Python object
  each: cdmtool's socketcand client parses what it reads straight into rows,
  :class:`~cdmtool.drives.link.ArmLink` decodes and files a batch of rows in one compiled pass,
  and the run log copies them into its ``/can/rx`` blocks as they are. A row: ``time_s`` (the
  frame's timestamp, s), ``id`` (arbitration ID), ``bus`` (the bus index), ``direction``
  (:data:`TX` or :data:`RX`), ``dlc``, ``flags`` (:data:`EXTENDED`, :data:`REMOTE`,
  :data:`ERROR` bits) and ``data`` (8 bytes, zero beyond the dlc);
- :class:`CanFrames`: the frames of a log as a table of columns (one numpy array a field), what
  every raw-log reader returns; :class:`LoggedFrames` is the same table read from a run log,
  with the run-log fields beside it.
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Sequence

import numpy as np


class Direction(enum.IntEnum):
    """Which way a frame went, as the host sees it."""

    UNKNOWN = -1
    TX = 0
    RX = 1


#: ``direction`` codes as plain ints (what the compiled kernels and the arrays hold)
TX, RX, UNKNOWN = int(Direction.TX), int(Direction.RX), int(Direction.UNKNOWN)
#: the name of each known direction (the run log's ``/can/<name>`` channels)
DIRECTION_NAMES = {TX: "tx", RX: "rx"}
#: a direction's code by its name
DIRECTION_OF_NAME = {name: code for code, name in DIRECTION_NAMES.items()}

FRAME_ROW = np.dtype([("time_s", "<f8"), ("id", "<u4"), ("bus", "u1"), ("direction", "u1"),
                      ("dlc", "u1"), ("flags", "u1"), ("data", "u1", (8,))])
#: ``flags`` bits
EXTENDED, REMOTE, ERROR = 1, 2, 4
#: the largest standard (11-bit) and extended (29-bit) arbitration IDs
MAX_STANDARD_ID, MAX_EXTENDED_ID = 0x7FF, 0x1FFFFFFF
#: the largest data length code a classic frame's 4 bits hold (9–15 still mean 8 bytes)
MAX_DLC = 15
#: (no padding, …, 8 bytes of it) for data of 8, 7, … bytes
_PADDING = [(0,) * k for k in range(9)]


# --- the validator -------------------------------------------------------------------------

def frame_problem(arbitration_id: int, is_extended: bool, n_data: int = 0,
                  dlc: int | None = None) -> str:
    """"" when classic CAN can carry the frame, else why not: more than 8 data bytes, a dlc
    outside 0…15, an ID beyond its frame's."""
    if n_data > 8:
        return f"a CAN 2.0 frame carries at most 8 data bytes (got {n_data})"
    if dlc is not None and not 0 <= dlc <= MAX_DLC:
        return f"dlc {dlc} is outside 0…{MAX_DLC}"
    largest = MAX_EXTENDED_ID if is_extended else MAX_STANDARD_ID
    if not 0 <= arbitration_id <= largest:
        return (f"ID 0x{arbitration_id:X} does not fit a{'n extended' if is_extended else ' standard'}"
                f" frame (at most 0x{largest:X})")
    return ""


def bad_frames(arbitration_id: np.ndarray, is_extended: np.ndarray,
               dlc: np.ndarray | None = None) -> np.ndarray:
    """:func:`frame_problem` for many frames at once (their data known to fit): a mask of
    those classic CAN cannot carry."""
    ids = np.asarray(arbitration_id, dtype=np.int64)
    limit = np.where(is_extended, MAX_EXTENDED_ID, MAX_STANDARD_ID)
    bad = (ids < 0) | (ids > limit)
    if dlc is not None:
        dlc = np.asarray(dlc, dtype=np.int64)
        bad |= (dlc < 0) | (dlc > MAX_DLC)
    return bad


def first_problem(bad: np.ndarray, arbitration_id: np.ndarray, is_extended: np.ndarray,
                  dlc: np.ndarray | None = None) -> str:
    """:func:`frame_problem` of the first frame of the mask ``bad`` (one that is set)."""
    i = int(np.argmax(bad))
    return frame_problem(int(np.asarray(arbitration_id)[i]), bool(np.asarray(is_extended)[i]),
                         0, None if dlc is None else int(np.asarray(dlc)[i]))


# --- rows ----------------------------------------------------------------------------------

def frame_rows(n: int) -> np.ndarray:
    """``n`` zeroed rows, every page written now, not on first use in the loop."""
    rows = np.zeros(n, dtype=FRAME_ROW)
    rows.fill(0)
    return rows


def put_message(rows: np.ndarray, r: int, bus: int, direction: int, stamp: float,
                arbitration_id: int, extended: bool, remote: bool, error: bool, data) -> str:
    """A frame given as python-can's message fields into ``rows[r]``; "" when done, else why
    a CAN 2.0 frame cannot carry it (:func:`frame_problem`; the row is left as it was). An
    error frame's ID is its error class, the low 29 bits (python-can may keep SocketCAN's
    error flag in it)."""
    n = len(data)
    if error:
        arbitration_id &= MAX_EXTENDED_ID
    problem = frame_problem(arbitration_id, extended, n)
    if problem:
        return problem
    rows[r] = (stamp, arbitration_id, bus, direction, n,
               EXTENDED * bool(extended) | REMOTE * bool(remote) | ERROR * bool(error),
               tuple(data) + _PADDING[8 - n])
    return ""


# --- the table -----------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class CanFrames:
    """CAN frames as arrays, one row per frame, in the log's order.

    ``time_s``: absolute time as the log has it (candump: seconds since the epoch); ``bus``:
    index into the channels (−1 unknown); ``direction``: :class:`Direction` codes (−1 unknown:
    candump logs say it only with python-can's ``R``/``T`` markers); ``data``: 8 bytes per
    frame, zero beyond ``dlc``. ``skipped``: frames not kept, by kind (``fd``, ``error``).
    """

    time_s: np.ndarray
    bus: np.ndarray
    arbitration_id: np.ndarray
    is_extended: np.ndarray
    is_remote: np.ndarray
    dlc: np.ndarray
    data: np.ndarray
    direction: np.ndarray
    skipped: dict[str, int] = dataclasses.field(default_factory=dict)
    #: False when the file ends before its end (an MCAP whose writer was killed)
    complete: bool = True

    def __len__(self) -> int:
        return len(self.time_s)

    def take(self, index: np.ndarray) -> CanFrames:
        """The frames at ``index`` (an index array or a boolean mask), same ``skipped``."""
        return CanFrames(*(getattr(self, f)[index] for f in FRAME_FIELDS),
                         skipped=dict(self.skipped), complete=self.complete)

    def sorted_by_time(self) -> CanFrames:
        """The frames in time order (stable: frames at the same time keep their order)."""
        order = np.argsort(self.time_s, kind="stable")
        return self.take(order)


#: CanFrames' array fields and their dtypes (data is (n, 8))
FRAME_DTYPES = {"time_s": np.float64, "bus": np.int16, "arbitration_id": np.uint32,
                "is_extended": np.bool_, "is_remote": np.bool_, "dlc": np.uint8,
                "data": np.uint8, "direction": np.int8}
FRAME_FIELDS = tuple(FRAME_DTYPES)


def empty_frames(n: int = 0) -> CanFrames:
    """``n`` zeroed frames (bus and direction −1 would be a choice: they are 0)."""
    return CanFrames(*(np.zeros((n, 8) if f == "data" else n, dtype=t)
                       for f, t in FRAME_DTYPES.items()))


def add_skipped(total: dict[str, int], more: dict[str, int]) -> None:
    """Add the skipped counts ``more`` into ``total``."""
    for kind, n in more.items():
        total[kind] = total.get(kind, 0) + n


def concat_frames(parts: Sequence[CanFrames]) -> CanFrames:
    """One CanFrames of ``parts`` in order, the skipped counts added. Given a list, it is
    emptied: each field is joined and its parts released in turn, so that the peak memory is
    the result plus one field (a one-hour log is ~43 million frames, ~1.1 GB)."""
    skipped: dict[str, int] = {}
    for p in parts:
        add_skipped(skipped, p.skipped)
    if not parts:
        return empty_frames()
    complete = all(p.complete for p in parts)
    pieces = {f: [getattr(p, f) for p in parts] for f in FRAME_FIELDS}
    if isinstance(parts, list):
        parts.clear()
    columns = {}
    for f in FRAME_FIELDS:
        columns[f] = np.concatenate(pieces.pop(f))
    return CanFrames(**columns, skipped=skipped, complete=complete)


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True)
class LoggedFrames(CanFrames):
    """The raw CAN frames of a run log, sent and received, in time order: a :class:`CanFrames`
    whose ``time_s`` is s since the run's time 0 (the ticks' clock; a log without it: since
    its first frame), error frames kept (``is_error``), with the messages' own fields."""

    #: header.stamp: ns since the Unix epoch
    stamp_ns: np.ndarray
    #: header.frame_id (``bus`` is its bus index, -1 where it is not a number)
    frame_id: np.ndarray
    is_error: np.ndarray

    @property
    def id(self) -> np.ndarray:
        """The arbitration IDs (``can_msgs/msg/Frame``'s name)."""
        return self.arbitration_id

    @property
    def is_rtr(self) -> np.ndarray:
        """Remote frames (``can_msgs/msg/Frame``'s name)."""
        return self.is_remote

    def to_frame(self):
        """One row a frame: time_s, direction ("tx" or "rx"), bus, id, dlc, the flags,
        data0 … data7."""
        import pandas as pd

        names = np.array([DIRECTION_NAMES[TX], DIRECTION_NAMES[RX], ""], dtype=object)  # -1: ""
        columns = {"time_s": self.time_s, "direction": names[self.direction],
                   "bus": self.bus, "id": self.id, "dlc": self.dlc,
                   "is_extended": self.is_extended, "is_rtr": self.is_rtr,
                   "is_error": self.is_error}
        columns.update({f"data{i}": self.data[:, i] for i in range(8)})
        return pd.DataFrame(columns)
