"""Make the CAN log fixtures of this folder with python-can's own writers (run from the repo
root: ``.venv/bin/python tests/files/can/make_fixtures.py``).

``run.<suffix>`` for .log, .asc, .blf, .csv, .trc, .db (python-can's SQLite) hold the same
frames, and ``run.<suffix>.gz`` the text formats and BLF gzip-compressed (with no time stamp in
the gzip header, so that the bytes are reproducible): 3 ms of the default
bus map (12 C610s on can0–can2, ESC IDs 1–4 on each) — per millisecond a command frame 0x200
on each bus, the 12 feedback frames and the 3 tension frames — with values known from
:func:`expected` (the tests compare against it). Cable 12's motor is silent (no feedback):
the "motor missing from the log" case. ``malformed.log`` is written by hand.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import can

from cdmtool.drives.c610 import encode_command, encode_feedback
from cdmtool.drives.tension import encode_tensions

HERE = Path(__file__).parent
START = 1765700000.0
TICKS = 3
SILENT = 12
#: the formats also written gzip-compressed
GZIPPED = (".log", ".asc", ".blf", ".csv", ".trc")


def expected(tick: int, cable: int) -> dict:
    """The values of cable 1…12 at millisecond ``tick``."""
    return {"angle": (1000 * cable + 37 * tick) % 8192, "rpm": 100 * cable - 600 + tick,
            "current": -50 * cable + tick, "command": 200 * cable - 1300 + tick,
            "tension_n": round(1.5 * cable + 0.01 * tick, 2)}


def messages() -> list[can.Message]:
    out = []
    for tick in range(TICKS):
        t = START + tick * 1e-3
        for bus in range(3):
            cables = range(4 * bus + 1, 4 * bus + 5)
            out.append(can.Message(timestamp=t + bus * 1e-5, arbitration_id=0x200,
                                   is_extended_id=False, channel=f"can{bus}", is_rx=False,
                                   data=encode_command([expected(tick, c)["command"]
                                                        for c in cables])))
        for cable in range(1, 13):
            if cable == SILENT:
                continue
            v = expected(tick, cable)
            bus, esc = (cable - 1) // 4, (cable - 1) % 4 + 1
            out.append(can.Message(timestamp=t + 1e-4 + cable * 2e-5,
                                   arbitration_id=0x200 + esc, is_extended_id=False,
                                   channel=f"can{bus}",
                                   data=encode_feedback(v["angle"], v["rpm"], v["current"])))
        for k in range(3):
            out.append(can.Message(timestamp=t + 5e-4 + k * 1e-5, arbitration_id=0x301 + k,
                                   is_extended_id=False, channel=f"can{k}",
                                   data=encode_tensions([expected(tick, c)["tension_n"]
                                                         for c in range(4 * k + 1, 4 * k + 5)])))
    # one extended frame of another device, to show it is kept and not decoded
    out.append(can.Message(timestamp=START + TICKS * 1e-3, arbitration_id=0x18FF50E5,
                           is_extended_id=True, channel="can1", data=b"\x01\x02\x03"))
    return out


def main() -> None:
    msgs = messages()
    for suffix in (".log", ".asc", ".blf", ".csv", ".trc", ".db"):
        path = HERE / f"run{suffix}"
        path.unlink(missing_ok=True)  # python-can's SQLite writer appends to a table
        with can.Logger(path) as writer:
            for m in msgs:
                writer.on_message_received(m)
        print(f"wrote {path}")
    for suffix in GZIPPED:
        path = HERE / f"run{suffix}.gz"
        path.write_bytes(gzip.compress((HERE / f"run{suffix}").read_bytes(), mtime=0))
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
