"""Raw CAN logs: every format read like python-can reads it, decoded like cantools decodes it,
candump and MCAP written back frame for frame, and bad logs refused in one line."""

from __future__ import annotations

import shutil
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cdmtool.drives.c610 import C610_DBC, dbc_path
from cdmtool.errors import FileError, InputError
from cdmtool.formats.frames import RX, TX, UNKNOWN, CanFrames, empty_frames
from cdmtool.io import candump, canlogs, python_can_logs
from cdmtool.io.can_decode import missing_cables, motor_commands, motor_feedback, tensions
from cdmtool.io.can_writers import format_candump, write_candump, write_frames_mcap
from cdmtool.io.canlogs import read_can_log

FILES = Path(__file__).parent / "files" / "can"
CABLE_BUS = [(c - 1) // 4 for c in range(1, 13)]
CABLE_ESC = [(c - 1) % 4 + 1 for c in range(1, 13)]
FORMATS = ("log", "asc", "blf", "trc")

import sys

sys.path.insert(0, str(FILES))
from make_fixtures import SILENT, TICKS, expected


def python_can(path: Path) -> list[can.Message]:
    with can.LogReader(path) as reader:
        return list(reader)


@pytest.mark.parametrize("fmt", FORMATS + ("csv", "db") + tuple(f"{f}.gz" for f in FORMATS)
                         + ("csv.gz",))
def test_every_format_reads_the_frames_python_can_reads(fmt):
    path = FILES / f"run.{fmt}"
    frames = read_can_log(path)
    ref = python_can(path)
    assert len(frames) == len(ref) == 52
    for i, m in enumerate(ref):
        assert frames.time_s[i] == pytest.approx(m.timestamp, abs=1e-9)
        assert frames.arbitration_id[i] == m.arbitration_id
        assert frames.is_extended[i] == m.is_extended_id and frames.dlc[i] == m.dlc
        assert bytes(frames.data[i, :m.dlc]) == bytes(m.data)
        assert not frames.data[i, m.dlc:].any()
    if fmt.split(".")[0] in ("csv", "db"):  # no channel and no direction in CSV and SQLite
        assert (frames.bus == -1).all() and (frames.direction == -1).all()
        assert (read_can_log(path, channels=("can0",)).bus == 0).all()
    else:
        assert frames.bus[:3].tolist() == [0, 1, 2]
        assert frames.direction.tolist() == [RX if m.is_rx else TX for m in ref]


@pytest.mark.parametrize("fmt", FORMATS)
def test_decoding_gives_the_known_values_and_names_the_silent_motor(fmt):
    frames = read_can_log(FILES / f"run.{fmt}")
    feedback = motor_feedback(frames, CABLE_BUS, CABLE_ESC)
    assert missing_cables(feedback) == [SILENT]
    for fb in feedback[:SILENT - 1]:
        want = [expected(t, fb.cable) for t in range(TICKS)]
        assert fb.angle.tolist() == [w["angle"] for w in want]
        assert fb.rpm.tolist() == [w["rpm"] for w in want]
        assert fb.current.tolist() == [w["current"] for w in want]
        assert np.all(np.diff(fb.time_s) > 0)
    commands = motor_commands(frames, CABLE_BUS, CABLE_ESC)
    assert missing_cables(commands) == []
    for cmd in commands:
        assert cmd.current.tolist() == [expected(t, cmd.cable)["command"] for t in range(TICKS)]
    tension = tensions(frames, CABLE_BUS)
    assert [t.cable for t in tension] == list(range(1, 13))
    for t in tension:
        assert t.tension_n == pytest.approx([expected(k, t.cable)["tension_n"]
                                             for k in range(TICKS)])


def random_frames(rng: np.random.Generator, n: int, ids=None) -> CanFrames:
    frames = empty_frames(n)
    frames.time_s[:] = 1765700000 + np.sort(rng.integers(0, 10**9, n)) / 1e6
    frames.bus[:] = rng.integers(0, 3, n)
    frames.arbitration_id[:] = rng.choice(ids, n) if ids is not None else rng.integers(0, 0x800, n)
    frames.dlc[:] = 8
    frames.data[:] = rng.integers(0, 256, (n, 8))
    return frames


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_decoding_agrees_with_cantools_on_the_shipped_dbcs(seed):
    rng = np.random.default_rng(seed)
    ids = [0x200, 0x1FF, *range(0x201, 0x209), 0x301, 0x302, 0x303]
    frames = random_frames(rng, 200, ids)
    # a map with ESC IDs 5–8 too, so that 0x1FF is used
    esc = [1, 2, 5, 8, 3, 4, 6, 7, 1, 5, 2, 6]
    bus = [0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2]
    c610 = cantools.database.load_file(str(C610_DBC))
    sensors = cantools.database.load_file(str(dbc_path("tension.dbc")))
    fb, cmd, ten = (motor_feedback(frames, bus, esc), motor_commands(frames, bus, esc),
                    tensions(frames, bus))
    for c in range(12):
        rows = [i for i in range(200) if frames.bus[i] == bus[c]]
        mine = [i for i in rows if frames.arbitration_id[i] == 0x200 + esc[c]]
        ref = [c610.decode_message(0x200 + esc[c], bytes(frames.data[i]), scaling=False)
               for i in mine]
        assert fb[c].angle.tolist() == [r["Rotor_Angle"] for r in ref]
        assert fb[c].rpm.tolist() == [r["Rotor_Speed"] for r in ref]
        assert fb[c].current.tolist() == [r["Torque_Current"] for r in ref]
        assert fb[c].time_s.tolist() == frames.time_s[mine].tolist()
        cid = 0x200 if esc[c] <= 4 else 0x1FF
        mine = [i for i in rows if frames.arbitration_id[i] == cid]
        ref = [c610.decode_message(cid, bytes(frames.data[i]), scaling=False)
               [f"ESC{esc[c]}_Current"] for i in mine]
        assert cmd[c].current.tolist() == ref
        k = c // 4
        mine = [i for i in range(200) if frames.bus[i] == bus[4 * k]
                and frames.arbitration_id[i] == 0x301 + k]
        ref = [sensors.decode_message(0x301 + k, bytes(frames.data[i]))[
            f"Cable{c + 1:02d}_Tension"] for i in mine]
        assert ten[c].tension_n == pytest.approx(ref)


def test_candump_round_trip_through_mcap_is_byte_identical(tmp_path):
    source = FILES / "run.log"
    frames = read_can_log(source)
    write_frames_mcap(tmp_path / "run.mcap", frames)
    back = read_can_log(tmp_path / "run.mcap")
    write_candump(tmp_path / "back.log", back)
    assert (tmp_path / "back.log").read_bytes() == source.read_bytes()


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_any_frames_round_trip_candump_and_mcap(seed, with_direction):
    """Random frames (extended, remote, every DLC, times of any width) → candump →
    frames → MCAP → frames → candump: the same bytes, and python-can reads the same."""
    rng = np.random.default_rng(seed)
    n = 300
    frames = empty_frames(n)
    frames.time_s[:] = rng.integers(0, 2 * 10**15, n) / 1e6
    frames.bus[:] = rng.integers(0, 3, n)
    ext = rng.random(n) < 0.3
    frames.is_extended[:] = ext
    frames.arbitration_id[:] = np.where(ext, rng.integers(0, 0x20000000, n),
                                        rng.integers(0, 0x800, n))
    frames.dlc[:] = rng.integers(0, 9, n)
    frames.is_remote[:] = rng.random(n) < 0.05
    data = rng.integers(0, 256, (n, 8)).astype(np.uint8)
    data[np.arange(8) >= frames.dlc[:, None]] = 0
    data[frames.is_remote] = 0
    frames.data[:] = data
    frames.direction[:] = rng.integers(0, 2, n) if with_direction else -1
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        first = Path(tmp) / "a.log"
        write_candump(first, frames)
        read = read_can_log(first)
        assert read.time_s.tolist() == pytest.approx(frames.time_s.tolist(), abs=5e-7)
        for f in ("bus", "arbitration_id", "is_extended", "is_remote", "dlc", "data",
                  "direction"):
            assert np.array_equal(getattr(read, f), getattr(frames, f)), f
        assert [m.arbitration_id for m in python_can(first)] == frames.arbitration_id.tolist()
        write_frames_mcap(Path(tmp) / "a.mcap", read)
        write_candump(Path(tmp) / "b.log", read_can_log(Path(tmp) / "a.mcap"))
        assert (Path(tmp) / "b.log").read_bytes() == first.read_bytes()


def test_the_passes_agree_on_one_log(tmp_path, monkeypatch):
    """The table pass, the searched pass and the line-by-line pass read the same frames."""
    rng = np.random.default_rng(3)
    frames = random_frames(rng, 500)
    frames.dlc[::7] = 3
    frames.data[::7, 3:] = 0
    text = format_candump(frames)
    path = tmp_path / "a.log"
    path.write_bytes(text)
    fast = read_can_log(path)
    monkeypatch.setattr(candump, "_TEMPLATE_MIN_LINES", 10**9)  # no tables
    searched = read_can_log(path)
    monkeypatch.setattr(candump._CandumpParser, "_searched", lambda *a: None)
    slow = read_can_log(path)
    monkeypatch.setattr(candump, "CHUNK_BYTES", 1000)  # lines cut across chunks
    chunked = read_can_log(path)
    for f in ("time_s", "bus", "arbitration_id", "dlc", "data", "direction"):
        for other in (searched, slow, chunked):
            assert np.array_equal(getattr(fast, f), getattr(other, f)), f


def test_candump_variants_python_can_and_can_utils_write(tmp_path):
    path = tmp_path / "v.log"
    path.write_bytes(b"(1.5) can0 123#R\r\n"
                     b"(0000000001.000001) can1 12345678#11 t\n"
                     b"(2.000000)  can2  7ff#r3\n"
                     b"(3.000000) can0 123##1001122\n"
                     b"(4.000000) can0 20000080#0000000000000000\n"
                     b"(5.000000) can2 1AB#deadbeef")
    frames = read_can_log(path)
    assert frames.skipped == {"fd": 1, "error": 1}
    assert frames.time_s.tolist() == [1.5, 1.000001, 2.0, 5.0]
    assert frames.is_remote.tolist() == [True, False, True, False]
    assert frames.dlc.tolist() == [0, 1, 3, 4]
    assert frames.is_extended.tolist() == [False, True, False, False]
    assert frames.direction.tolist() == [UNKNOWN, TX, UNKNOWN, UNKNOWN]
    assert bytes(frames.data[3, :4]) == bytes.fromhex("deadbeef")
    assert frames.bus.tolist() == [0, 1, 2, 2]


def test_a_malformed_line_is_named_and_shown():
    with pytest.raises(InputError, match=r"malformed\.log:5: not a candump line.*0BB8FED4FF6'"):
        read_can_log(FILES / "malformed.log")


@pytest.mark.parametrize("line, why", [
    (b"(1.000000) can0 1234#00", "3 or 8 hex"),
    (b"(1.000000) can0 123#0", "hex digit pairs"),
    (b"(1.000000) can0 123#R9", "one digit"),
    (b"1.000000 can0 123#00", "not a candump line"),
    (b"(1.000000) can0 FFF#00", "out of range"),
    (b"(1.000000) can0 123#00\xff", "not ASCII"),
])
def test_each_kind_of_bad_line(tmp_path, line, why):
    path = tmp_path / "bad.log"
    path.write_bytes(b"(0.000000) can0 123#00\n" + line + b"\n")
    with pytest.raises(InputError, match=rf"bad\.log:2: .*{why}"):
        read_can_log(path)


def test_a_log_cut_mid_line_reads_up_to_the_cut(tmp_path):
    """A candump log whose writer was killed mid-line: every whole line, and complete False
    (analyze says it is cut); a bad line with its newline is still an error."""
    whole = read_can_log(FILES / "run.log")
    path = tmp_path / "cut.log"
    path.write_bytes((FILES / "run.log").read_bytes()[:-20])
    cut = read_can_log(path)
    assert not cut.complete and len(cut) == len(whole) - 1
    assert np.array_equal(cut.data, whole.data[:-1])
    path.write_bytes((FILES / "run.log").read_bytes()[:-20] + b"\n")
    with pytest.raises(InputError, match=r"cut\.log:52: not a candump line"):
        read_can_log(path)


def test_a_channel_the_bus_map_does_not_name_is_refused_by_name(tmp_path):
    with pytest.raises(InputError, match=r"run\.log:1: frames on channel 'can0'.*vcan0, vcan1"):
        read_can_log(FILES / "run.log", channels=("vcan0", "vcan1"))
    with pytest.raises(InputError, match=r"channel 3, but the bus map has 2 buses"):
        read_can_log(FILES / "run.asc", channels=("can0", "can1"))
    with pytest.raises(InputError, match="distinct"):
        read_can_log(FILES / "run.log", channels=("can0", "can0"))


def test_empty_missing_unknown_and_corrupt_files(tmp_path):
    (tmp_path / "e.log").write_text("\n\n")
    with pytest.raises(InputError, match="holds no classic CAN frames"):
        read_can_log(tmp_path / "e.log")
    (tmp_path / "fd.log").write_text("(1.000000) can0 123##100\n")
    with pytest.raises(InputError, match=r"empty \(skipped: 1 CAN FD frames\)"):
        read_can_log(tmp_path / "fd.log")
    with pytest.raises(FileError, match="cannot read"):
        read_can_log(tmp_path / "missing.log")
    with pytest.raises(FileError, match="cannot read"):
        read_can_log(tmp_path / "missing.blf")
    with pytest.raises(InputError, match=r"one of \.log, \.asc, \.blf"):
        read_can_log(tmp_path / "x.txt")
    (tmp_path / "bad.blf").write_bytes(b"LOGG" + bytes(200))
    with pytest.raises(InputError, match=r"bad\.blf is not a readable \.blf log"):
        read_can_log(tmp_path / "bad.blf")
    (tmp_path / "e.blf").write_bytes(b"")
    with pytest.raises(InputError, match=r"e\.blf is empty"):
        read_can_log(tmp_path / "e.blf")
    (tmp_path / "x.mcap").write_text("nope")
    with pytest.raises(InputError, match="not an MCAP file"):
        read_can_log(tmp_path / "x.mcap")


def test_a_cut_mcap_reads_up_to_its_last_chunk(tmp_path):
    rng = np.random.default_rng(5)
    frames = random_frames(rng, 50_000)
    write_frames_mcap(tmp_path / "a.mcap", frames)
    data = (tmp_path / "a.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[:len(data) // 2])
    cut = read_can_log(tmp_path / "cut.mcap")
    assert not cut.complete and 0 < len(cut) < len(frames)
    assert np.array_equal(cut.data, frames.data[:len(cut)])
    assert read_can_log(tmp_path / "a.mcap").complete
    (tmp_path / "head.mcap").write_bytes(data[:12])
    with pytest.raises(InputError, match="truncated inside its MCAP header"):
        read_can_log(tmp_path / "head.mcap")


def test_an_mcap_without_can_channels_is_refused(tmp_path):
    from cdmtool.runlog.writer import RunLogWriter

    with RunLogWriter(tmp_path / "run.mcap") as log:
        log.event(0.0, "start", "test")
    with pytest.raises(InputError, match="no /can/tx or /can/rx channel"):
        read_can_log(tmp_path / "run.mcap")


def test_mcap_is_what_mcap_ros2_decodes(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    frames = read_can_log(FILES / "run.log")
    write_frames_mcap(tmp_path / "a.mcap", frames)
    with open(tmp_path / "a.mcap", "rb") as f:
        seen = [(ch.topic, msg) for _, ch, _, msg in
                make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert len(seen) == len(frames)
    topic, first = seen[0]
    assert topic == "/can/tx" and first.id == 0x200 and first.header.frame_id == "0"
    assert seen[3][0] == "/can/rx" and list(seen[3][1].data) == frames.data[3].tolist()


def test_writers_refuse_frames_on_no_known_bus(tmp_path):
    frames = read_can_log(FILES / "run.csv")
    with pytest.raises(InputError, match="no known bus"):
        write_candump(tmp_path / "a.log", frames)
    frames = read_can_log(FILES / "run.log")
    with pytest.raises(InputError, match="names only 2 channels"):
        write_frames_mcap(tmp_path / "a.mcap", frames, channels=("can0", "can1"))
    assert not list(tmp_path.iterdir())


def test_a_bad_bus_map_is_refused():
    frames = read_can_log(FILES / "run.log")
    with pytest.raises(InputError, match="one bus and one ESC ID per cable"):
        motor_feedback(frames, CABLE_BUS, CABLE_ESC[:11])
    with pytest.raises(InputError, match="ESC IDs 1–8"):
        motor_commands(frames, CABLE_BUS, [9] * 12)


def test_fixtures_are_what_the_script_makes(tmp_path):
    """The committed fixtures are reproducible: the script run again writes the same frames."""
    copy = tmp_path / "can"
    shutil.copytree(FILES, copy)
    import make_fixtures

    old = make_fixtures.HERE
    make_fixtures.HERE = copy
    try:
        make_fixtures.main()
    finally:
        make_fixtures.HERE = old
    assert (copy / "run.log").read_bytes() == (FILES / "run.log").read_bytes()
    for fmt in FORMATS + ("db",) + tuple(f"{f}.gz" for f in FORMATS):
        a, b = read_can_log(copy / f"run.{fmt}"), read_can_log(FILES / f"run.{fmt}")
        assert np.array_equal(a.data, b.data) and np.allclose(a.time_s, b.time_s)


@pytest.mark.parametrize("chunked", [True, False])
def test_mcap_frames_among_other_messages_and_unchunked(tmp_path, chunked):
    """A run log's chunks mix tick messages and frames: read record by record (the uniform
    fast path does not apply), and files without chunks read too; out of time order in the
    file, the frames come back in time order."""
    from mcap.writer import Writer

    from cdmtool.formats import can_msgs as cf

    frames = read_can_log(FILES / "run.log")
    path = tmp_path / "mixed.mcap"
    with open(path, "wb") as f:
        w = Writer(f, use_chunking=chunked)
        w.start()
        schema = w.register_schema(cf.SCHEMA_NAME, cf.SCHEMA_ENCODING, cf.SCHEMA)
        tx = w.register_channel(cf.TX_TOPIC, cf.MESSAGE_ENCODING, schema)
        rx = w.register_channel(cf.RX_TOPIC, cf.MESSAGE_ENCODING, schema)
        other = w.register_channel("/cdmtool/tick", "json", 0)
        for i in reversed(range(len(frames))):
            stamp = round(float(frames.time_s[i]) * 1e6) * 1000
            w.add_message(other, stamp, b'{"time_s": %d}' % i, stamp)
            msg = cf.encode_frame(stamp, int(frames.bus[i]), int(frames.arbitration_id[i]),
                                  bytes(frames.data[i, :frames.dlc[i]]),
                                  is_extended=bool(frames.is_extended[i]))
            w.add_message(tx if frames.direction[i] == TX else rx, stamp, msg, stamp)
        w.finish()
    back = read_can_log(path)
    for f in ("bus", "arbitration_id", "dlc", "data", "direction"):
        assert np.array_equal(getattr(back, f), getattr(frames, f)), f
    assert back.time_s == pytest.approx(frames.time_s, abs=1e-6)


def test_decode_can_log_part_by_part_is_the_whole_decode(tmp_path, monkeypatch):
    from cdmtool.io.can_decode import decode_can_log

    rng = np.random.default_rng(11)
    ids = [0x200, *range(0x201, 0x205), 0x301, 0x302, 0x303]
    frames = random_frames(rng, 20_000, ids)
    write_candump(tmp_path / "a.log", frames)
    monkeypatch.setattr(candump, "CHUNK_BYTES", 50_000)  # ~20 parts
    whole = read_can_log(tmp_path / "a.log")
    decoded = decode_can_log(tmp_path / "a.log", CABLE_BUS, CABLE_ESC)
    assert decoded.frames == len(frames) and decoded.complete
    assert decoded.start_s == frames.time_s[0]
    for got, want in zip(decoded.feedback, motor_feedback(whole, CABLE_BUS, CABLE_ESC)):
        assert np.array_equal(got.time_s, want.time_s) and np.array_equal(got.rpm, want.rpm)
        assert np.array_equal(got.angle, want.angle) and len(got) > 0
    for got, want in zip(decoded.commands, motor_commands(whole, CABLE_BUS, CABLE_ESC)):
        assert np.array_equal(got.current, want.current)
    for got, want in zip(decoded.tensions, tensions(whole, CABLE_BUS)):
        assert np.array_equal(got.tension_n, want.tension_n)
    only = decode_can_log(FILES / "run.blf", CABLE_BUS, CABLE_ESC, kinds=("feedback",))
    assert only.missing_motors == [SILENT] and only.commands == [] and only.tensions == []
    with pytest.raises(InputError, match="the kinds are feedback, commands, tensions"):
        decode_can_log(FILES / "run.log", CABLE_BUS, CABLE_ESC, kinds=("rpm",))
    (tmp_path / "e.log").write_text("")
    with pytest.raises(InputError, match="holds no classic CAN frames"):
        decode_can_log(tmp_path / "e.log", CABLE_BUS, CABLE_ESC)


@pytest.mark.parametrize("fmt", ["log", "blf", "mcap"])
def test_progress_adds_up_to_the_file_size(tmp_path, monkeypatch, fmt):
    """Parts of every size: the candump chunks, python-can's batches (and the arrays they fill
    grown past their first estimate), the MCAP chunks; progress reports every byte once."""
    rng = np.random.default_rng(4)
    frames = random_frames(rng, 5000)
    path = tmp_path / f"a.{fmt}"
    if fmt == "log":
        write_candump(path, frames)
        monkeypatch.setattr(candump, "CHUNK_BYTES", 10_000)
    elif fmt == "mcap":
        write_frames_mcap(path, frames)
    else:
        with can.Logger(path) as w:
            for i in range(len(frames)):
                w.on_message_received(can.Message(
                    timestamp=float(frames.time_s[i]), arbitration_id=int(frames.arbitration_id[i]),
                    is_extended_id=False, data=bytes(frames.data[i]),
                    channel=int(frames.bus[i]), is_rx=False))
        monkeypatch.setattr(python_can_logs, "_PYTHON_CAN_PART", 700)
    done = []
    read = read_can_log(path, progress=done.append)
    assert sum(done) == path.stat().st_size and len(done) >= (1 if fmt == "blf" else 2)
    assert np.array_equal(read.data, frames.data)
    assert np.array_equal(read.bus, frames.bus)
    assert read.time_s == pytest.approx(frames.time_s, abs=1e-6)
    source = canlogs.log_source(path, canlogs.DEFAULT_CHANNELS)
    parts = [part for part, _ in canlogs.can_log_parts(*source, None)]
    assert sum(len(p) for p in parts) == len(frames) and (len(parts) > 1) == (fmt != "mcap")
