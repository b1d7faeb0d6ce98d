"""The run log's channels: one MCAP file per run.

Every run — simulated or on the arm — writes the same channels, so that every later command
(analysis, export) reads one format, and Foxglove plots every field as it is:

- ``/cdmtool/tick``: one message per control tick, ``time_s`` and per cable (arrays of 12) the
  desired, commanded and measured slider position and velocity, the tension, the desired tension,
  the tension error ΔF after the filter, the compensation e (Eq. 34) and the current; and the
  tick's ``compute_us`` and ``late_us``. A ROS 2 message (schema ``ros2msg``
  :data:`TICK_SCHEMA_NAME`, :func:`tick_msg_definition`; messages ``cdr``): every field a
  float64, the scalars then per field its cables (``float64[12]``), so a message is the
  encapsulation header and one row of float64s, what a one-hour log's 3.6 M ticks need to be
  read within a minute (bench/bench_runlog.py). Logs written before hold JSON ticks (the same
  fields by name); the reader reads both;
- ``/cdmtool/end_point`` (JSON): the end point (``x_mm``, ``y_mm``, ``z_mm``) where it is known;
- ``/cdmtool/events`` (JSON): start, tare, fault, warning, stopping (a soft stop begins),
  stop — each with a reason;
- ``/can/tx`` and ``/can/rx`` (runs on a CAN bus): every raw frame sent and received, as ROS 2
  ``can_msgs/msg/Frame`` in CDR (:mod:`cdmtool.formats.can_msgs`; ``header.frame_id`` is the
  bus index), log time = the frame's time; the channels' metadata ``time_zero_ns`` is the
  wall-clock time of the run's time 0;
- the metadata record ``cdmtool`` (version, config, profile and its SHA-256, …) and attachments
  (the profile and the config).
"""

from __future__ import annotations

import json

import numpy as np

TICK_TOPIC = "/cdmtool/tick"
END_POINT_TOPIC = "/cdmtool/end_point"
EVENTS_TOPIC = "/cdmtool/events"
METADATA_NAME = "cdmtool"
#: metadata key of the /can/tx and /can/rx channels: the wall-clock time (ns since the Unix
#: epoch) of the run's time 0, so that frames get the ticks' time_s
TIME_ZERO_KEY = "time_zero_ns"
#: the MCAP profile field of our files (not "ros2": the events and end point are JSON)
PROFILE = ""

#: per-cable fields of a tick (arrays of 12) → (unit, meaning)
TICK_CABLE_FIELDS: dict[str, tuple[str, str]] = {
    "x_desired_mm": ("mm", "planned slider position X_d"),
    "v_desired_mm_s": ("mm/s", "planned slider velocity v_d"),
    "x_command_mm": ("mm", "commanded position X_c = X_d + e (Eq. 34)"),
    "v_command_mm_s": ("mm/s", "commanded velocity v_c = v_d + ė (Eq. 37)"),
    "x_mm": ("mm", "measured slider position (rotor angle, Eq. 35)"),
    "v_mm_s": ("mm/s", "measured slider velocity (rotor speed, Eq. 36)"),
    "tension_n": ("N", "measured cable tension F_e"),
    "tension_desired_n": ("N", "desired tension F_d"),
    "tension_error_n": ("N", "ΔF = F_e − F_d after the tension filter"),
    "compensation_mm": ("mm", "impedance compensation e (Eqs. 31–33)"),
    "current_a": ("A", "current sent to the C610"),
}
#: scalar fields of a tick → (unit, meaning)
TICK_SCALAR_FIELDS: dict[str, tuple[str, str]] = {
    "time_s": ("s", "time since the start of the run"),
    "compute_us": ("µs", "time the controller took for this tick"),
    "late_us": ("µs", "how late the tick started against its deadline"),
}
END_POINT_FIELDS = ("x_mm", "y_mm", "z_mm")
EVENT_KINDS = ("start", "tare", "fault", "warning", "stopping", "stop")


#: the ROS 2 message of /cdmtool/tick (a package-less name would not parse in ROS tools)
TICK_SCHEMA_NAME = "cdmtool/msg/Tick"
TICK_SCHEMA_ENCODING = "ros2msg"
TICK_MESSAGE_ENCODING = "cdr"


def tick_msg_definition(n_cables: int) -> str:
    """The ``ros2msg`` text of /cdmtool/tick for ``n_cables`` cables: every field float64, the
    scalars, then per field its cables as ``float64[n]``; each with its meaning and unit."""
    lines = [f"# one control tick of cdmtool, {n_cables} cables (cdmtool.runlog.schema)"]
    lines += [f"float64 {name}  # {doc} [{unit}]"
              for name, (unit, doc) in TICK_SCALAR_FIELDS.items()]
    lines += [f"float64[{n_cables}] {name}  # {doc}, cables 1-{n_cables} [{unit}]"
              for name, (unit, doc) in TICK_CABLE_FIELDS.items()]
    return "\n".join(lines) + "\n"


def tick_values(n_cables: int) -> int:
    """How many float64s a tick message holds (after its 4-byte encapsulation header)."""
    return len(TICK_SCALAR_FIELDS) + len(TICK_CABLE_FIELDS) * n_cables


def tick_message(n_cables: int, byteorder: str = "<") -> np.dtype:
    """One CDR /cdmtool/tick message as numpy sees it: ``encapsulation`` (4 bytes), then
    ``values``, its float64s in :func:`tick_msg_definition`'s order (``byteorder`` "<": what
    we write; ">": a big-endian writer's); no padding (8-byte fields from offset 0 of the
    body)."""
    return np.dtype([("encapsulation", "V4"),
                     ("values", f"{byteorder}f8", (tick_values(n_cables),))])


def _number(unit: str, doc: str) -> dict:
    return {"type": "number", "description": f"{doc} [{unit}]"}


END_POINT_SCHEMA = {
    "title": "cdmtool end point", "type": "object",
    "properties": {"time_s": _number("s", "time since the start of the run"),
                   **{k: _number("mm", f"end point {k[0]}, base frame") for k in END_POINT_FIELDS}},
    "required": ["time_s", *END_POINT_FIELDS],
}

EVENT_SCHEMA = {
    "title": "cdmtool event", "type": "object",
    "properties": {"time_s": _number("s", "time since the start of the run"),
                   "kind": {"type": "string", "enum": list(EVENT_KINDS)},
                   "reason": {"type": "string"}},
    "required": ["time_s", "kind", "reason"],
}


def schema_bytes(schema: dict) -> bytes:
    return json.dumps(schema, ensure_ascii=False).encode()
