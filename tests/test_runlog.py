"""Run logs: MCAP written off the loop's thread, read back whole or cut (issue 7's format)."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import orjson
import pytest
from hypothesis import given, strategies as st
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from cdmtool.errors import FileError, InputError
from cdmtool.formats.frames import DIRECTION_OF_NAME
from cdmtool.formats import mcap_records
from cdmtool.runlog import messages as runlog_messages
from cdmtool.formats.can_msgs import RX_TOPIC, SCHEMA_NAME, TX_TOPIC
from cdmtool.runlog.reader import read_run_log, tick_column
from cdmtool.runlog.schema import (
    END_POINT_TOPIC,
    EVENTS_TOPIC,
    TICK_CABLE_FIELDS,
    TICK_SCALAR_FIELDS,
    TICK_TOPIC,
)
from cdmtool.runlog.blocks import BLOCK_FRAMES
from cdmtool.runlog.messages import tick_messages
from cdmtool.runlog.writer import RunLogWriter


def _values(k: int, n: int = 12) -> dict[str, np.ndarray]:
    return {name: np.arange(n) + 100.0 * i + 0.001 * k for i, name in enumerate(TICK_CABLE_FIELDS)}


#: the two writers: a process of its own (stream), a thread of the run's process (simulation)
WRITERS = pytest.mark.parametrize("in_process", [False, True], ids=["process", "thread"])


@WRITERS
def test_round_trip_of_every_channel(tmp_path: Path, in_process):
    path = tmp_path / "run.mcap"
    meta = {"cdmtool_version": "0.1.0", "impedance": "on"}
    with RunLogWriter(path, metadata=meta, attachments=(("profile.csv", "text/csv", b"a,b\n"),),
                      start_ns=1_700_000_000_000_000_000, in_process=in_process) as log:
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
    assert log.ticks_written == 250


@WRITERS
@pytest.mark.parametrize("kept", [False, True])
def test_ticks_and_end_points_given_many_at_once_read_as_given(tmp_path: Path, in_process,
                                                               kept):
    """What a simulation hands over a second at a time: ticks (kept: the writer thread reads
    them where they are) between single ticks, and end points, in time order."""
    path = tmp_path / "run.mcap"
    rng = np.random.default_rng(2)
    cables = rng.normal(size=(2500, len(TICK_CABLE_FIELDS), 12))
    times = np.arange(2500) * 1e-3
    points = rng.normal(size=(2500, 3))
    with RunLogWriter(path, start_ns=10**18, in_process=in_process) as log:
        log.tick(0.0, {name: cables[0, i] for i, name in enumerate(TICK_CABLE_FIELDS)})
        for k in range(1, 2500, 1200):
            log.ticks(times[k:k + 1200], cables[k:k + 1200], compute_us=3.0, kept=kept)
            log.end_points(times[k:k + 1200:10], points[k:k + 1200:10])
        log.end_points(times[:0], points[:0])
    run = read_run_log(path)
    np.testing.assert_array_equal(run.ticks["time_s"], times)
    for i, name in enumerate(TICK_CABLE_FIELDS):
        np.testing.assert_array_equal(run.ticks[tick_column(3, name)], cables[:, i, 2])
    assert run.ticks["compute_us"].tolist() == [0.0] + [3.0] * 2499
    np.testing.assert_array_equal(run.end_point["time_s"], times[1:2500:10])
    np.testing.assert_array_equal(run.end_point[["x_mm", "y_mm", "z_mm"]], points[1:2500:10])
    assert log.ticks_written == 2500


def test_end_points_of_another_shape_are_refused(tmp_path: Path):
    log = RunLogWriter(tmp_path / "run.mcap")  # not opened: refused before any copy
    with pytest.raises(ValueError, match=r"end points of shape \(2, 2\), not \(2, 3\)"):
        log.end_points(np.zeros(2), np.zeros((2, 2)))


@WRITERS
def test_any_mcap_reader_opens_it_with_its_schemas(tmp_path: Path, in_process):
    """Another reader (mcap with mcap_ros2's decoder, as Foxglove) decodes the ticks from the
    log's own schema, every field by its name."""
    path = tmp_path / "run.mcap"
    with RunLogWriter(path, n_cables=3, start_ns=10**18, in_process=in_process) as log:
        for k in range(5):
            log.tick(k * 1e-3, _values(k, 3), compute_us=12.5, late_us=k)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.name: s.encoding for s in summary.schemas.values()}
        topics = {c.topic: c.message_encoding for c in summary.channels.values()}
        decoded = [(m, d) for _, _, m, d in reader.iter_decoded_messages(topics=[TICK_TOPIC])]
        end_point_schema = next(json.loads(s.data) for s in summary.schemas.values()
                                if s.name == "cdmtool end point")
    assert topics == {TICK_TOPIC: "cdr", END_POINT_TOPIC: "json", EVENTS_TOPIC: "json"}
    assert schemas["cdmtool/msg/Tick"] == "ros2msg"
    assert end_point_schema["required"] == ["time_s", "x_mm", "y_mm", "z_mm"]
    assert len(decoded) == 5
    first, tick = decoded[1]
    assert decoded[0][0].log_time == 10**18 and first.log_time == 10**18 + 10**6
    assert (tick.time_s, tick.compute_us, tick.late_us) == (1e-3, 12.5, 1.0)
    for name, values in _values(1, 3).items():
        assert list(getattr(tick, name)) == values.tolist()


_KILLED_WRITER = """
import sys, time, numpy as np
from cdmtool.runlog.writer import RunLogWriter
from cdmtool.runlog.schema import TICK_CABLE_FIELDS
log = RunLogWriter(sys.argv[1], flush_interval=0.2, in_process=sys.argv[2] == "1").open()
values = {name: np.zeros(12) for name in TICK_CABLE_FIELDS}
k = 0
while True:
    log.tick(k * 1e-3, values)
    log.frame("rx", k * 1e-3, 1, 0x201, b"\\x01\\x02")
    k += 1
    if k % 100 == 0:
        print(k, flush=True)
        time.sleep(0.01)
"""


def _ticks_on_disk(path: Path) -> int:
    try:
        return len(read_run_log(path).ticks)
    except Exception:  # noqa: BLE001 (a file being written: no whole chunk yet)
        return 0


@WRITERS
def test_a_log_killed_with_sigkill_reads_up_to_its_last_flush(tmp_path: Path, in_process):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path), str(int(in_process))],
                            stdout=subprocess.PIPE, text=True)
    try:
        written = 0
        deadline = time.monotonic() + 60
        while written < 3000 and time.monotonic() < deadline:
            written = int(proc.stdout.readline())
        # until a flush has put those ticks on disk (the file as a reader sees it then)
        while time.monotonic() < deadline and _ticks_on_disk(path) < 3000:
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    run = read_run_log(path)
    assert not run.complete
    assert len(run.ticks) >= 3000
    np.testing.assert_allclose(np.diff(run.ticks["time_s"]), 1e-3)
    assert len(run.frames) >= 2000 and (run.frames.id == 0x201).all()
    np.testing.assert_allclose(np.diff(run.frames.time_s), 1e-3)


@WRITERS
def test_an_existing_log_is_not_overwritten(tmp_path: Path, in_process):
    path = tmp_path / "run.mcap"
    path.write_bytes(b"keep")
    with pytest.raises(FileError, match="already exists"):
        RunLogWriter(path, in_process=in_process).open()
    assert path.read_bytes() == b"keep"


@pytest.mark.parametrize("content, message", [
    (b"", "is empty"),
    (b"hello, this is not mcap at all", "is not an MCAP file"),
    (b"\x89MCAP0\r\n\x01\x20", "is truncated inside its header"),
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


def test_a_writer_thread_that_fails_is_a_file_error_at_close_not_a_hang(tmp_path: Path,
                                                                       monkeypatch):
    """A disk that fills under the in-process writer: the loop goes on queueing (the thread
    keeps taking what comes, so nothing waits and nothing piles up), close raises."""
    from cdmtool.runlog import writer_process

    def full(self, cables, scalars):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(writer_process.LogFile, "write_ticks", full)
    log = RunLogWriter(tmp_path / "run.mcap", in_process=True).open()
    for k in range(1000):
        log.tick(k * 1e-3, _values(k))
    with pytest.raises(FileError, match="cannot write run log .*No space left on device"):
        log.close()
    assert log._queue.empty()


def test_a_writer_thread_that_fails_at_the_summary_is_a_file_error_not_a_hang(tmp_path: Path,
                                                                             monkeypatch):
    from cdmtool.runlog import writer_process

    def full(self):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(writer_process.LogFile, "finish", full)
    log = RunLogWriter(tmp_path / "run.mcap", in_process=True).open()
    log.tick(0.0, _values(0))
    with pytest.raises(FileError, match="No space left on device"):
        log.close()


def test_ctrl_c_to_the_process_group_does_not_cut_the_log(tmp_path: Path):
    """A terminal's Ctrl-C reaches every process of its group: the writer ignores it, the
    run decides when the log ends — also at once, while the writer's interpreter still starts
    (it starts with both signals blocked: no 0-byte log, no "Broken pipe")."""
    log = RunLogWriter(tmp_path / "run.mcap").open()
    os.kill(log._process.pid, signal.SIGINT)
    os.kill(log._process.pid, signal.SIGTERM)
    for k in range(50):
        log.tick(k * 1e-3, _values(k))
    os.kill(log._process.pid, signal.SIGINT)
    os.kill(log._process.pid, signal.SIGTERM)
    for k in range(50, 120):
        log.tick(k * 1e-3, _values(k))
    log.event(0.12, "stop", "done")
    log.close()
    run = read_run_log(tmp_path / "run.mcap")
    assert run.complete and len(run.ticks) == 120


# -- raw CAN frames ------------------------------------------------------------------------------

def _frames_log(path: Path, n: int, metadata: dict[str, str] | None = None,
                in_process: bool = False) -> dict[str, np.ndarray]:
    """A log with ticks and n frames a direction (frame() and, for a third, frames())."""
    rng = np.random.default_rng(5)
    sent = {"time_s": np.arange(2 * n) * 2.5e-4, "direction": np.tile(["tx", "rx"], n),
            "bus": rng.integers(0, 3, 2 * n), "id": 0x200 + rng.integers(0, 9, 2 * n),
            "dlc": rng.integers(0, 9, 2 * n)}
    sent["data"] = rng.integers(0, 256, (2 * n, 8)).astype(np.uint8)
    sent["data"][np.arange(8) >= sent["dlc"][:, None]] = 0
    batch = slice(2 * n - 2 * n // 3, 2 * n)
    with RunLogWriter(path, start_ns=1_700_000_000 * 10**9, metadata=metadata,
                      in_process=in_process) as log:
        log.event(0.0, "start", "test")
        for i in range(batch.start):
            if i % 4 == 0:
                log.tick(sent["time_s"][i], _values(i))
            log.frame(sent["direction"][i], sent["time_s"][i], int(sent["bus"][i]),
                      int(sent["id"][i]), bytes(sent["data"][i, :sent["dlc"][i]]))
        for d in ("tx", "rx"):
            rows = np.flatnonzero(sent["direction"] == d)
            rows = rows[rows >= batch.start]
            log.frames(d, sent["time_s"][rows], sent["bus"][rows], sent["id"][rows],
                       sent["data"][rows], dlc=sent["dlc"][rows])
        log.event(sent["time_s"][-1], "stop", "done")
    assert log.frames_written == 2 * n
    return sent


@WRITERS
def test_frames_round_trip_with_their_direction_bus_and_time(tmp_path: Path, in_process):
    path = tmp_path / "run.mcap"
    n = BLOCK_FRAMES + 700  # frames in more than one block, and a block split by frames()
    sent = _frames_log(path, n, in_process=in_process)
    run = read_run_log(path)
    assert run.counts[TX_TOPIC] == run.counts[RX_TOPIC] == n
    assert run.counts[TICK_TOPIC] == len(run.ticks) > 0
    got = run.frames
    order = np.argsort(sent["time_s"], kind="stable")
    np.testing.assert_allclose(got.time_s, sent["time_s"][order], rtol=0, atol=1e-9)
    assert got.direction.tolist() == [DIRECTION_OF_NAME[d] for d in sent["direction"][order]]
    for name in ("bus", "id", "dlc", "data"):
        np.testing.assert_array_equal(getattr(got, name), sent[name][order])
    assert not got.is_extended.any() and not got.is_rtr.any()
    np.testing.assert_array_equal(got.stamp_ns, 1_700_000_000 * 10**9
                                  + np.rint(sent["time_s"][order] * 1e9).astype(np.int64))
    table = got.to_frame()
    assert list(table.columns[:5]) == ["time_s", "direction", "bus", "id", "dlc"]
    assert len(table) == 2 * n


def test_every_mcap_reader_opens_the_frames_as_ros2_messages(tmp_path: Path):
    path = tmp_path / "run.mcap"
    sent = _frames_log(path, 300)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        topics = {c.topic: (c.message_encoding, summary.schemas[c.schema_id].name,
                            summary.schemas[c.schema_id].encoding)
                  for c in summary.channels.values()}
        assert topics[TX_TOPIC] == topics[RX_TOPIC] == ("cdr", SCHEMA_NAME, "ros2msg")
        stats = summary.statistics
        assert stats.message_count == 600 + 2 + len(range(0, 400, 4))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            decoded = list(reader.iter_decoded_messages(topics=[TX_TOPIC, RX_TOPIC]))
    assert len(decoded) == 600
    times = [m.log_time for _, _, m, _ in decoded]
    assert times == sorted(times)
    order = np.argsort(sent["time_s"], kind="stable")
    for k, (_, channel, message, frame) in enumerate(decoded):
        i = order[k]
        assert channel.topic == (TX_TOPIC if sent["direction"][i] == "tx" else RX_TOPIC)
        stamp = frame.header.stamp.sec * 10**9 + frame.header.stamp.nanosec
        assert stamp == message.log_time == 1_700_000_000 * 10**9 + round(
            sent["time_s"][i] * 1e9)
        assert frame.header.frame_id == str(sent["bus"][i]) and frame.id == sent["id"][i]
        assert frame.dlc == sent["dlc"][i] and bytes(frame.data) == bytes(sent["data"][i])


def test_a_run_without_frames_has_no_frame_channels(tmp_path: Path):
    path = tmp_path / "run.mcap"
    with RunLogWriter(path) as log:
        log.tick(0.0, _values(0))
    run = read_run_log(path)
    assert run.frames is None and set(run.counts) == {TICK_TOPIC}


@pytest.mark.parametrize("args, kwargs, message", [
    (("up", 0.0, 0, 0x200, b""), {}, "direction must be 'tx' or 'rx'"),
    (("tx", 0.0, 0, 0x200, bytes(9)), {}, "at most 8 data bytes"),
    (("tx", 0.0, 256, 0x200, b""), {}, "bus index 256"),
    (("tx", 0.0, 0, 0x800, b""), {}, "does not fit"),
    (("tx", 0.0, 0, 0x20000000, b""), {"is_extended": True}, "does not fit"),
    (("tx", 0.0, 0, 0x200, b""), {"dlc": 16}, "dlc 16"),
])
def test_a_frame_can_cannot_carry_is_refused_in_the_loop(tmp_path: Path, args, kwargs,
                                                         message):
    log = RunLogWriter(tmp_path / "run.mcap")  # not opened: refused before any copy
    with pytest.raises(ValueError, match=message):
        log.frame(*args, **kwargs)
    direction, t, bus, ident, data = args
    width = len(data)
    with pytest.raises(ValueError, match=message):
        log.frames(direction, [t], [bus], [ident], np.zeros((1, width), np.uint8), **kwargs)
    many = 40  # many frames go through numpy, not frame(): the same refusal
    with pytest.raises(ValueError, match=message):
        log.frames(direction, [t] * many, [0] * (many - 1) + [bus],
                   [0x200] * (many - 1) + [ident], np.zeros((many, width), np.uint8), **kwargs)


def test_extended_remote_and_error_frames_keep_their_flags(tmp_path: Path):
    path = tmp_path / "run.mcap"
    with RunLogWriter(path) as log:
        log.frame("rx", 0.001, 2, 0x18FF50E5, b"\x01", is_extended=True)
        log.frame("tx", 0.002, 0, 0x123, b"", is_rtr=True, dlc=8)
        log.frame("rx", 0.003, 1, 0x20, b"\x00" * 8, is_error=True)
    f = read_run_log(path).frames
    assert f.is_extended.tolist() == [True, False, False]
    assert f.is_rtr.tolist() == [False, True, False]
    assert f.is_error.tolist() == [False, False, True]
    assert f.dlc.tolist() == [1, 8, 8] and f.id[0] == 0x18FF50E5


# -- the writer process's serialization -------------------------------------------------------

finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=64)


@given(st.integers(1, 30), st.integers(1, 12), st.data())
def test_tick_cdr_is_what_mcap_ros2_decodes_bit_for_bit(n, n_cables, data):
    """The block-at-a-time CDR of ticks decodes, with mcap_ros2 and the schema the log
    carries, to exactly the values (NaN and ±inf too) in the schema's field order."""
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    from cdmtool.runlog.schema import tick_msg_definition

    cables = np.array(data.draw(st.lists(finite_or_not, min_size=n * len(TICK_CABLE_FIELDS)
                                         * n_cables, max_size=n * len(TICK_CABLE_FIELDS)
                                         * n_cables))).reshape(n, len(TICK_CABLE_FIELDS),
                                                               n_cables)
    scalars = np.array(data.draw(st.lists(finite_or_not, min_size=3 * n, max_size=3 * n)))
    scalars = scalars.reshape(n, 3)
    messages = tick_messages(cables, scalars)
    schema = Schema(id=1, name="cdmtool/msg/Tick", encoding="ros2msg",
                    data=tick_msg_definition(n_cables).encode())
    decode = DecoderFactory().decoder_for("cdr", schema)
    assert len(messages) == n
    for k in range(n):
        tick = decode(messages[k])
        got = [getattr(tick, name) for name in TICK_SCALAR_FIELDS]
        got += [v for name in TICK_CABLE_FIELDS for v in getattr(tick, name)]
        want = np.concatenate([scalars[k], cables[k].reshape(-1)])
        np.testing.assert_array_equal(np.array(got), want)
        assert np.signbit(got).tolist() == np.signbit(want).tolist()


def test_only_the_fields_asked_for_are_read_and_they_are_the_same(tmp_path: Path):
    path = tmp_path / "run.mcap"
    with RunLogWriter(path, n_cables=4) as log:
        for k in range(300):
            log.tick(k * 1e-3, _values(k, 4), compute_us=float(k))
    whole = read_run_log(path)
    some = read_run_log(path, ("v_mm_s", "x_mm"))
    none = read_run_log(path, ())
    assert some.n_cables == none.n_cables == whole.n_cables == 4
    assert list(none.ticks.columns) == list(TICK_SCALAR_FIELDS)
    assert some.ticks.equals(whole.ticks[list(some.ticks.columns)])
    np.testing.assert_array_equal(some.cable_values("x_mm"),
                                  whole.ticks[[tick_column(c, "x_mm") for c in range(1, 5)]])
    assert none.duration_s == whole.duration_s == 0.299
    with pytest.raises(KeyError):
        some.cable_values("tension_n")
    with pytest.raises(ValueError, match="no tick field 'x'"):
        read_run_log(path, ("x",))


def test_big_endian_cdr_ticks_read_the_same(tmp_path: Path):
    """CDR of a big-endian writer (encapsulation 00 00 00 00): the same values."""
    from mcap.writer import Writer

    from cdmtool.formats.can_msgs import CDR_BE
    from cdmtool.runlog.schema import tick_message, tick_msg_definition

    values = np.arange(4 * 36, dtype=float).reshape(4, 36) / 7
    messages = np.zeros(4, dtype=tick_message(3, ">"))
    messages["encapsulation"] = np.void(CDR_BE)
    messages["values"] = values
    path = tmp_path / "big.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="test")
        tick = writer.register_channel(TICK_TOPIC, "cdr", writer.register_schema(
            "cdmtool/msg/Tick", "ros2msg", tick_msg_definition(3).encode()))
        for k, m in enumerate(messages):
            writer.add_message(tick, 10**18 + k * 10**6, m.tobytes(), 0)
        writer.finish()
    run = read_run_log(path)
    assert run.n_cables == 3
    np.testing.assert_array_equal(run.ticks.to_numpy(), values)


@pytest.mark.parametrize("damage, message", [
    (lambda m: m[:-8], "message of 284 bytes, not 292 .a tick of 3 cables"),
    (lambda m: b"\x00\x07\x00\x00" + m[4:], "not CDR .its encapsulation header is 00 07 00 00"),
])
def test_a_tick_message_that_is_not_one_makes_the_log_corrupt(tmp_path: Path, damage,
                                                               message):
    """A tick of the wrong length or encapsulation is a broken record (the log is corrupt
    there), never a shifted table."""
    from mcap.writer import Writer

    from cdmtool.runlog.schema import tick_msg_definition

    path = tmp_path / "other.mcap"
    good = tick_messages(np.zeros((3, len(TICK_CABLE_FIELDS), 3)), np.zeros((3, 3)))
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="test")
        tick = writer.register_channel(TICK_TOPIC, "cdr", writer.register_schema(
            "cdmtool/msg/Tick", "ros2msg", tick_msg_definition(3).encode()))
        for k, m in enumerate([good[0], good[1], damage(good[2])]):
            writer.add_message(tick, 10**18 + k * 10**6, m, 0)
        writer.finish()
    with pytest.raises(InputError, match=f"corrupt: .*{message}"):
        read_run_log(path)


class _FailingStream(io.BytesIO):
    def __init__(self, after: int):
        super().__init__()
        self.after = after

    def write(self, data) -> int:
        if self.tell() + len(data) > self.after:
            raise OSError(28, "No space left on device")
        return super().write(data)


def test_a_chunk_that_cannot_be_written_is_an_error_at_the_next_flush():
    mcap = mcap_records.McapFile(_FailingStream(after=4096))
    mcap.start(profile="", library="test")
    channels = runlog_messages.RunLogChannels(mcap, 12, 10**18)
    encoder = runlog_messages.TickEncoder(12)
    encoder.cables[:] = np.random.default_rng(0).normal(size=encoder.cables.shape)
    encoder.scalars[:, 0] = np.arange(len(encoder.scalars)) * 1e-3
    runlog_messages.write_ticks(mcap, channels, encoder, encoder.cables, encoder.scalars)
    with pytest.raises(OSError, match="No space left"):
        mcap.flush()


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_a_log_written_by_the_mcap_library_reads_the_same(tmp_path: Path, compression):
    """Channels inside chunks, lz4 or no compression, messages out of time order: what other
    writers do (the reader parses chunks itself). Its ticks are JSON, as cdmtool wrote them
    before they were CDR: such logs still read."""
    from mcap.writer import CompressionType, Writer

    from cdmtool.formats.can_msgs import (
        MESSAGE_ENCODING,
        SCHEMA,
        SCHEMA_ENCODING,
        encode_frame,
    )

    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType[compression.upper()], chunk_size=4096)
        writer.start(profile="", library="test")
        tick = writer.register_channel(TICK_TOPIC, "json",
                                       writer.register_schema("t", "jsonschema", b"{}"))
        sid = writer.register_schema(SCHEMA_NAME, SCHEMA_ENCODING, SCHEMA)
        rx = writer.register_channel(RX_TOPIC, MESSAGE_ENCODING, sid)
        for k in range(40):
            message = {"time_s": k * 1e-3, "compute_us": 1.0, "late_us": 0.0,
                       **{name: [float(k)] * 2 for name in TICK_CABLE_FIELDS}}
            writer.add_message(tick, 10**18 + k * 10**6, orjson.dumps(message), 0)
        for k in reversed(range(30)):
            stamp = 10**18 + k * 10**6
            writer.add_message(rx, stamp, encode_frame(stamp, k % 3, 0x201, bytes([k])), stamp)
        writer.finish()
    run = read_run_log(path)
    assert run.complete and run.counts == {TICK_TOPIC: 40, RX_TOPIC: 30}
    assert run.n_cables == 2 and run.ticks["time_s"].tolist() == [k * 1e-3 for k in range(40)]
    some = read_run_log(path, ("v_mm_s",))   # JSON ticks, only the fields asked for
    assert some.ticks.equals(run.ticks[list(some.ticks.columns)]) and some.n_cables == 2
    assert list(some.ticks.columns)[3:] == ["cable01_v_mm_s", "cable02_v_mm_s"]
    np.testing.assert_allclose(run.frames.time_s, np.arange(30) * 1e-3)  # since the first
    assert run.frames.data[:, 0].tolist() == list(range(30))
    assert run.frames.bus.tolist() == [k % 3 for k in range(30)]


def test_ticks_written_by_mcap_ros2_from_the_logs_schema_read_the_same(tmp_path: Path):
    """CDR ticks that another writer (mcap_ros2, from a dict a tick) made from our schema."""
    from mcap_ros2.writer import Writer as Ros2Writer

    from cdmtool.runlog.schema import tick_msg_definition

    path = tmp_path / "ros2.mcap"
    with open(path, "wb") as f:
        writer = Ros2Writer(f)
        schema = writer.register_msgdef("cdmtool/msg/Tick", tick_msg_definition(3))
        for k in range(20):
            message = {"time_s": k * 1e-3, "compute_us": 2.0, "late_us": 0.5,
                       **{name: v.tolist() for name, v in _values(k, 3).items()}}
            writer.write_message(TICK_TOPIC, schema, message, log_time=10**18 + k * 10**6)
        writer.finish()
    run = read_run_log(path)
    assert run.complete and run.counts == {TICK_TOPIC: 20} and run.n_cables == 3
    assert run.ticks["time_s"].tolist() == [k * 1e-3 for k in range(20)]
    for name in TICK_CABLE_FIELDS:
        np.testing.assert_array_equal(run.cable_values(name),
                                      [_values(k, 3)[name] for k in range(20)])


def test_ticks_at_once_read_back_as_one_at_a_time(tmp_path: Path):
    one, many = tmp_path / "one.mcap", tmp_path / "many.mcap"
    k = 250
    cables = np.stack([np.stack([_values(i)[name] for name in TICK_CABLE_FIELDS])
                       for i in range(k)])
    times = np.arange(k) * 1e-3
    with RunLogWriter(one, start_ns=10**18) as log:
        for i in range(k):
            log.tick(times[i], _values(i), compute_us=float(i), late_us=0.5)
    with RunLogWriter(many, start_ns=10**18) as log:
        log.tick(times[0], _values(0), compute_us=0.0, late_us=0.5)
        log.ticks(times[1:], cables[1:], compute_us=np.arange(1.0, k), late_us=0.5)
        with pytest.raises(ValueError, match="cables of shape"):
            log.ticks(times[:2], cables[:2, :, :3])
    a, b = read_run_log(one), read_run_log(many)
    assert a.counts == b.counts == {TICK_TOPIC: k}
    assert a.ticks.equals(b.ticks)


def test_a_chunk_cut_before_its_indexes_reads_the_same_record_by_record(tmp_path: Path):
    """The reader takes a chunk's messages from its Message Index records when they cover
    it, else record by record: cut after the chunk or after its indexes, the same reads."""
    path = tmp_path / "run.mcap"
    _frames_log(path, 300)
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    chunk = chunks[0]
    after_chunk = chunk.chunk_start_offset + chunk.chunk_length
    after_indexes = after_chunk + chunk.message_index_length
    full = path.read_bytes()
    runs = []
    for name, cut in (("chunk.mcap", after_chunk), ("indexes.mcap", after_indexes)):
        (tmp_path / name).write_bytes(full[:cut])
        runs.append(read_run_log(tmp_path / name))
    a, b = runs
    assert not a.complete and not b.complete
    assert a.counts == b.counts and sum(a.counts.values()) > 0
    assert a.ticks.equals(b.ticks) and a.events.equals(b.events)
    for name in ("time_s", "direction", "bus", "id", "dlc", "data"):
        np.testing.assert_array_equal(getattr(a.frames, name), getattr(b.frames, name))
    # an index that does not match its chunk is not trusted either
    broken = bytearray(full[:after_indexes])
    broken[after_indexes - 1] ^= 0xFF  # the last entry's offset
    (tmp_path / "broken.mcap").write_bytes(bytes(broken))
    assert read_run_log(tmp_path / "broken.mcap").counts == a.counts


def test_the_loops_recording_is_in_the_logs_field_order():
    """simulate_run hands the recording's block to RunLogWriter.ticks as it is."""
    from cdmtool.runtime.loop import LOG_FIELDS

    assert LOG_FIELDS == tuple(TICK_CABLE_FIELDS)


def test_a_pumped_log_never_blocks_the_loop_and_loses_nothing(tmp_path: Path):
    """Without a sender thread (what ``stream`` uses) the loop pumps the log: a writer process
    that does not read (stopped) fills the pipe, and pump() still returns at once, keeping the
    rest; when the writer reads again, close() writes it all."""
    path = tmp_path / "run.mcap"
    log = RunLogWriter(path, metadata={"x": "1"}, sender_thread=False,
                       attachments=(("profile.csv", "text/csv", b"a,b\n" * 1000),)).open()
    log.pump(budget=None)
    os.kill(log._process.pid, signal.SIGSTOP)
    try:
        slowest = 0.0
        for k in range(6000):              # ~6 MB of ticks, more than the pipe holds
            log.tick(k * 1e-3, _values(k))
            log.frame("rx", k * 1e-3, k % 3, 0x201, bytes([k % 256] * 8))
            started = time.perf_counter()
            log.pump()
            slowest = max(slowest, time.perf_counter() - started)
        assert log._outbox                 # the pipe is full: the rest waits in the outbox
        assert slowest < 0.5               # and pump() did not wait for the reader
    finally:
        os.kill(log._process.pid, signal.SIGCONT)
    log.event(6.0, "stop", "done")
    log.close()
    run = read_run_log(path)
    assert run.complete and len(run.ticks) == 6000 and run.counts[RX_TOPIC] == 6000
    np.testing.assert_array_equal(run.ticks["time_s"], np.arange(6000) * 1e-3)
    assert run.attachments == {"profile.csv": b"a,b\n" * 1000}
    assert log.ticks_written == 6000 and log.frames_written == 6000


def test_a_pumped_log_whose_writer_died_is_a_clear_error_at_close(tmp_path: Path):
    log = RunLogWriter(tmp_path / "run.mcap", sender_thread=False).open()
    log._process.kill()
    log._process.wait()
    for k in range(3000):
        log.tick(k * 1e-3, _values(k))
        log.pump()                          # no exception in the loop
    with pytest.raises(FileError, match="cannot write run log"):
        log.close()


class _Gathered:
    """A reduction that keeps every batch it is given."""

    def __init__(self, *fields: str) -> None:
        self.fields = fields
        self.batches: list[tuple[np.ndarray, ...]] = []

    def add(self, time_s, *values) -> None:
        self.batches.append((np.array(time_s), *(np.array(v) for v in values)))

    def joined(self) -> list[np.ndarray]:
        return [np.concatenate(parts) for parts in zip(*self.batches)]


def test_a_reduction_is_given_every_tick_the_table_holds_in_its_order(tmp_path: Path):
    """What an analysis reduces as the log is read (fields kept or not) is the ticks of the
    table, in its order, in several batches; of a cut log, those up to the cut."""
    path = tmp_path / "run.mcap"
    with RunLogWriter(path) as log:
        for k in range(5000):   # several chunks, more ticks than a batch
            log.tick(k * 1e-3, _values(k), compute_us=float(k))
    whole = read_run_log(path)
    gathered = _Gathered("x_mm", "v_mm_s")
    run = read_run_log(path, ("v_mm_s",), (gathered,))
    assert run.reductions == (gathered,) and len(gathered.batches) > 1
    time, x, v = gathered.joined()
    np.testing.assert_array_equal(time, whole.ticks["time_s"])
    np.testing.assert_array_equal(x, whole.cable_values("x_mm"))
    np.testing.assert_array_equal(v, run.cable_values("v_mm_s"))
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:path.stat().st_size // 2])
    gathered = _Gathered("tension_n")
    run = read_run_log(cut, (), (gathered,))
    assert not run.complete and 0 < len(run.ticks) < 5000
    time, tension = gathered.joined()
    np.testing.assert_array_equal(time, run.ticks["time_s"])
    np.testing.assert_array_equal(tension, whole.cable_values("tension_n")[:len(time)])
    with pytest.raises(ValueError, match="no tick field 'x'"):
        read_run_log(path, (), (_Gathered("x"),))


def test_a_reduction_of_json_ticks_is_given_the_same(tmp_path: Path):
    """Logs written before the ticks were CDR: the reduction parses its fields too."""
    from mcap.writer import Writer

    path = tmp_path / "json.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=4096)
        writer.start(profile="", library="test")
        tick = writer.register_channel(TICK_TOPIC, "json",
                                       writer.register_schema("t", "jsonschema", b"{}"))
        for k in range(50):
            message = {"time_s": k * 1e-3, "compute_us": 1.0, "late_us": 0.0,
                       **{name: v.tolist() for name, v in _values(k, 2).items()}}
            writer.add_message(tick, 10**18 + k * 10**6, orjson.dumps(message), 0)
        writer.finish()
    gathered = _Gathered("x_mm")
    run = read_run_log(path, ("v_mm_s",), (gathered,))
    time, x = gathered.joined()
    np.testing.assert_array_equal(time, run.ticks["time_s"])
    np.testing.assert_array_equal(x, [_values(k, 2)["x_mm"] for k in range(50)])


def test_a_closed_logs_summary_states_its_ticks_and_a_wrong_count_is_only_a_hint(
        tmp_path: Path, monkeypatch):
    """The table of a closed log is sized by its summary's tick count (a one-hour log's
    is allocated once); a count that is wrong, or none (a cut log), reads the same."""
    import cdmtool.runlog.reader as reader

    path = tmp_path / "run.mcap"
    with RunLogWriter(path, n_cables=3) as log:
        log.event(0.0, "start", "test")
        for k in range(3000):
            log.tick(k * 1e-3, _values(k, 3))
    size = path.stat().st_size
    with open(path, "rb") as f:
        assert mcap_records.summary_counts(f, size) == {TICK_TOPIC: 3000, EVENTS_TOPIC: 1}
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-100])
    with open(cut, "rb") as f:
        assert mcap_records.summary_counts(f, size - 100) == {}
    truth = read_run_log(path)
    for stated in (10, 3000, 2999, 10**6, 10**15):
        monkeypatch.setattr(reader, "summary_counts", lambda *a, n=stated: {TICK_TOPIC: n})
        assert read_run_log(path).ticks.equals(truth.ticks), stated


class _FramesGathered:
    """A frame reduction that keeps every batch it is given."""

    def __init__(self) -> None:
        self.batches = []

    def add_frames(self, frames, metadata) -> None:
        self.batches.append((frames.time_s.copy(), frames.data.copy(), dict(metadata)))


def test_a_frame_reduction_is_given_every_frame_and_frames_false_keeps_none(tmp_path: Path):
    """A stream's one-hour log holds 47 M frames: what analyze reduces of them it is given a
    batch at a time, and the frames need not be kept."""
    path = tmp_path / "run.mcap"
    n = 30_000   # several chunks of frames
    _frames_log(path, n, metadata={"bus_map": "[(0, 1)]", "profile_sha256": "ab12"})
    whole = read_run_log(path)
    gathered = _FramesGathered()
    run = read_run_log(path, (), (gathered,), frames=False)
    assert run.frames is None and run.counts == whole.counts and run.reductions == (gathered,)
    assert len(gathered.batches) > 1
    time = np.concatenate([b[0] for b in gathered.batches])
    data = np.concatenate([b[1] for b in gathered.batches])
    order = np.argsort(time, kind="stable")
    np.testing.assert_allclose(time[order], whole.frames.time_s, rtol=0, atol=1e-9)
    assert sorted(map(bytes, data)) == sorted(map(bytes, whole.frames.data))
    # the log's metadata, read before the frames: every batch is given it whole
    assert whole.metadata["profile_sha256"] == "ab12"
    assert all(b[2] == whole.metadata for b in gathered.batches)


@given(st.integers(1, 40), st.lists(st.integers(0, 400), max_size=60),
       st.integers(0, 2**32 - 1))
def test_message_rows_are_the_bytes_at_their_starts(size, starts, seed):
    """The frame messages of a chunk are taken as rows of a sliding-window view: the same
    bytes as gathered one by one."""
    raw = np.random.default_rng(seed).integers(0, 256, 440, dtype=np.uint8)
    starts = np.array(starts, dtype=np.int64)
    rows = mcap_records._rows_at(raw, starts, size)
    assert rows.shape == (len(starts), size)
    for row, start in zip(rows, starts):
        assert bytes(row) == bytes(raw[start:start + size])
