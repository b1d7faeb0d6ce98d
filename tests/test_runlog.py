"""Run logs: MCAP written off the loop's thread, read back whole or cut (issue 7's format)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from cdmtool.errors import FileError, InputError
from cdmtool.runlog.reader import read_run_log, tick_column
from cdmtool.runlog.schema import END_POINT_TOPIC, EVENTS_TOPIC, TICK_CABLE_FIELDS, TICK_TOPIC
from cdmtool.runlog.writer import RunLogWriter


def _values(k: int, n: int = 12) -> dict[str, np.ndarray]:
    return {name: np.arange(n) + 100.0 * i + 0.001 * k for i, name in enumerate(TICK_CABLE_FIELDS)}


def test_round_trip_of_every_channel(tmp_path: Path):
    path = tmp_path / "run.mcap"
    meta = {"cdmtool_version": "0.1.0", "impedance": "on"}
    with RunLogWriter(path, metadata=meta, attachments=(("profile.csv", "text/csv", b"a,b\n"),),
                      start_ns=1_700_000_000_000_000_000) as log:
        log.event(0.0, "start", "sim run")
        for k in range(250):
            log.tick(k * 1e-3, _values(k), compute_us=12.5, late_us=0.25)
            if k % 100 == 0:
                log.end_point(k * 1e-3, np.array([400.0, 0.0, -k * 0.01]))
        log.event(0.249, "stop", "profile done")
    run = read_run_log(path)
    assert run.complete and run.metadata == meta
    assert run.attachments == {"profile.csv": b"a,b\n"}
    assert run.counts == {EVENTS_TOPIC: 2, TICK_TOPIC: 250, END_POINT_TOPIC: 3}
    assert len(run.ticks) == 250 and run.n_cables == 12
    np.testing.assert_array_equal(run.ticks["time_s"], np.arange(250) * 1e-3)
    for i, name in enumerate(TICK_CABLE_FIELDS):
        for c in (1, 12):
            np.testing.assert_array_equal(run.ticks[tick_column(c, name)],
                                          c - 1 + 100.0 * i + 0.001 * np.arange(250))
    assert run.ticks["compute_us"].eq(12.5).all()
    assert run.end_point["z_mm"].tolist() == [0.0, -1.0, -2.0]
    assert run.events[["kind", "reason"]].values.tolist() == [["start", "sim run"],
                                                              ["stop", "profile done"]]


def test_any_mcap_reader_opens_it_with_its_schemas(tmp_path: Path):
    path = tmp_path / "run.mcap"
    with RunLogWriter(path, n_cables=3, start_ns=10**18) as log:
        for k in range(5):
            log.tick(k * 1e-3, _values(k, 3))
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.name: (s.encoding, json.loads(s.data)) for s in summary.schemas.values()}
        topics = {c.topic: c.message_encoding for c in summary.channels.values()}
        messages = list(reader.iter_messages(topics=[TICK_TOPIC]))
    assert topics == {TICK_TOPIC: "json", END_POINT_TOPIC: "json", EVENTS_TOPIC: "json"}
    encoding, tick = schemas["cdmtool tick"]
    assert encoding == "jsonschema" and tick["properties"]["tension_n"]["maxItems"] == 3
    assert len(messages) == 5
    _, _, first = messages[0]
    assert first.log_time == 10**18
    assert json.loads(first.data)["x_mm"] == [400.0, 401.0, 402.0]


_KILLED_WRITER = """
import sys, time, numpy as np
from cdmtool.runlog.writer import RunLogWriter
from cdmtool.runlog.schema import TICK_CABLE_FIELDS
log = RunLogWriter(sys.argv[1], flush_interval=0.2).open()
values = {name: np.zeros(12) for name in TICK_CABLE_FIELDS}
k = 0
while True:
    log.tick(k * 1e-3, values)
    k += 1
    if k % 100 == 0:
        print(k, flush=True)
        time.sleep(0.01)
"""


def test_a_log_killed_with_sigkill_reads_up_to_its_last_flush(tmp_path: Path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path)],
                            stdout=subprocess.PIPE, text=True)
    try:
        written = 0
        deadline = time.monotonic() + 60
        while written < 3000 and time.monotonic() < deadline:
            written = int(proc.stdout.readline())
        time.sleep(0.6)  # at least two flush intervals after those ticks
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    run = read_run_log(path)
    assert not run.complete
    assert len(run.ticks) >= 3000
    np.testing.assert_allclose(np.diff(run.ticks["time_s"]), 1e-3)


def test_an_existing_log_is_not_overwritten(tmp_path: Path):
    path = tmp_path / "run.mcap"
    path.write_bytes(b"keep")
    with pytest.raises(FileError, match="already exists"):
        RunLogWriter(path).open()
    assert path.read_bytes() == b"keep"


@pytest.mark.parametrize("content, message", [
    (b"", "is empty"),
    (b"hello, this is not mcap at all", "is not an MCAP file"),
    (b"\x89MCAP0\r\n\x01\x20", "is cut inside its header"),
])
def test_not_mcap_or_cut_in_the_header_is_a_clear_error(tmp_path: Path, content, message):
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(InputError, match=message):
        read_run_log(path)


def test_a_missing_log_is_a_file_error(tmp_path: Path):
    with pytest.raises(FileError, match="cannot read run log"):
        read_run_log(tmp_path / "nope.mcap")


def test_a_writer_process_that_dies_is_a_file_error_at_close_not_a_hang(tmp_path: Path):
    log = RunLogWriter(tmp_path / "run.mcap").open()
    for k in range(150):
        log.tick(k * 1e-3, _values(k))
    log._process.kill()
    for k in range(150, 400):  # the loop goes on: ticks are queued, never waited for
        log.tick(k * 1e-3, _values(k))
    with pytest.raises(FileError, match="cannot write run log"):
        log.close()


def test_ctrl_c_to_the_process_group_does_not_cut_the_log(tmp_path: Path):
    """A terminal's Ctrl-C reaches every process of its group: the writer ignores it, the
    run decides when the log ends."""
    log = RunLogWriter(tmp_path / "run.mcap").open()
    for k in range(50):
        log.tick(k * 1e-3, _values(k))
    time.sleep(0.5)  # the writer is up and has installed its handlers
    os.kill(log._process.pid, signal.SIGINT)
    os.kill(log._process.pid, signal.SIGTERM)
    for k in range(50, 120):
        log.tick(k * 1e-3, _values(k))
    log.event(0.12, "stop", "done")
    log.close()
    run = read_run_log(tmp_path / "run.mcap")
    assert run.complete and len(run.ticks) == 120
