"""``cdmtool log info`` and ``log export`` on run logs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from cdmtool.cli.main import cli
from cdmtool.formats.frames import RX, TX
from cdmtool.runlog.schema import TICK_CABLE_FIELDS
from cdmtool.runlog.writer import RunLogWriter


def run(*args: str):
    return CliRunner().invoke(cli, list(args))


@pytest.fixture
def log_path(tmp_path: Path) -> Path:
    path = tmp_path / "run.mcap"
    values = {name: np.full(12, float(i)) for i, name in enumerate(TICK_CABLE_FIELDS)}
    with RunLogWriter(path, metadata={"impedance": "on", "config": "a = 1\nb = 2"},
                      attachments=(("profile.csv", "text/csv", b"time_s\n0\n"),)) as log:
        log.event(0.0, "start", "test")
        for k in range(20):
            log.tick(k * 1e-3, values)
        log.end_point(0.019, np.array([400.0, 0.0, -1.0]))
        log.event(0.019, "stop", "done")
    return path


def test_info_says_what_the_log_holds(log_path: Path):
    r = run("log", "info", str(log_path), "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["complete"] and out["cables"] == 12 and out["duration_s"] == pytest.approx(0.019)
    assert out["channels"] == {"/cdmtool/events": 2, "/cdmtool/tick": 20,
                               "/cdmtool/end_point": 1}
    assert out["metadata"]["impedance"] == "on" and out["attachments"] == ["profile.csv"]
    text = run("log", "info", str(log_path))
    assert "closed cleanly" in text.stdout and "config: a = 1 …" in text.stdout
    # the durations say what they span: the run's, and its ticks' (analyze's duration_s)
    assert (out["ticks"], out["first_tick_s"], out["ticks_span_s"]) == (20, 0.0, 0.019)
    assert ("run.mcap: 0.019 s from the run's start to its last tick (20 ticks over 0.019 s "
            "from 0.000 s), 12 cables, closed cleanly") in text.stdout


def test_export_writes_every_channel_as_a_table(log_path: Path, tmp_path: Path):
    out = tmp_path / "tables"
    r = run("log", "export", str(log_path), "-o", str(out))
    assert r.exit_code == 0, r.output
    ticks = pd.read_csv(out / "tick.csv")
    assert len(ticks) == 20 and ticks["cable12_current_a"].eq(10.0).all()
    assert pd.read_csv(out / "events.csv")["kind"].tolist() == ["start", "stop"]
    assert pd.read_csv(out / "end_point.csv")["z_mm"].tolist() == [-1.0]


def test_export_of_a_log_with_no_end_point_writes_no_empty_table(tmp_path: Path):
    """A run on the arm (stream) measures no end point: no header-only end_point.csv."""
    path = tmp_path / "stream.mcap"
    values = {name: np.zeros(12) for name in TICK_CABLE_FIELDS}
    with RunLogWriter(path, metadata={}) as log:
        for k in range(5):
            log.tick(k * 1e-3, values)
    out = tmp_path / "tables"
    r = run("log", "export", str(path), "-o", str(out))
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in out.iterdir()) == ["events.csv", "tick.csv"]
    assert "no end_point.csv: the log has no end-point samples" in r.stderr


def test_a_file_that_is_not_a_run_log_is_one_error_line(tmp_path: Path):
    bad = tmp_path / "bad.mcap"
    bad.write_text("nope")
    r = run("log", "info", str(bad))
    assert r.exit_code == 3
    assert r.stderr.strip().splitlines()[-1].startswith("error: run log")
    r = run("log", "info", str(tmp_path / "missing.mcap"))
    assert r.exit_code == 5


# --- raw CAN frames: log import, log export --candump ----------------------------------------

CAN_FILES = Path(__file__).parent / "files" / "can"


def _run_log_with_frames(path: Path) -> Path:
    """An MCAP like a run log's CAN channels: the tx frames written as one batch, then the rx
    frames (so the file is not in time order)."""
    from mcap.writer import Writer

    from cdmtool.io.canlogs import read_can_log
    from cdmtool.formats import can_msgs as cf

    frames = read_can_log(CAN_FILES / "run.log")
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema(cf.SCHEMA_NAME, cf.SCHEMA_ENCODING, cf.SCHEMA)
        ids = {TX: w.register_channel(cf.TX_TOPIC, cf.MESSAGE_ENCODING, schema),
               RX: w.register_channel(cf.RX_TOPIC, cf.MESSAGE_ENCODING, schema)}
        for direction in (TX, RX):
            for i in np.flatnonzero(frames.direction == direction):
                stamp = round(float(frames.time_s[i]) * 1e6) * 1000
                msg = cf.encode_frame(stamp, int(frames.bus[i]), int(frames.arbitration_id[i]),
                                      bytes(frames.data[i, :frames.dlc[i]]),
                                      is_extended=bool(frames.is_extended[i]))
                w.add_message(ids[direction], stamp, msg, stamp)
        w.finish()
    return path


def test_export_candump_writes_the_frames_in_time_order(tmp_path: Path):
    mcap = _run_log_with_frames(tmp_path / "run.mcap")
    out = tmp_path / "out" / "frames.log"
    r = run("log", "export", str(mcap), "--candump", str(out))
    assert r.exit_code == 0, r.output
    assert out.read_bytes() == (CAN_FILES / "run.log").read_bytes()
    assert "wrote" in r.stderr and "52 frames" in r.stderr


def test_import_then_export_keeps_every_frame_and_timestamp(tmp_path: Path):
    r = run("log", "import", str(CAN_FILES / "run.blf"), "-o", str(tmp_path / "b.mcap"),
            "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["frames"] == 52 and out["tx_frames"] == 9 and out["direction"] == "logged"
    assert out["buses"] == {"can0": 18, "can1": 19, "can2": 15}
    assert out["missing_motors"] == [12]
    r = run("log", "export", str(tmp_path / "b.mcap"), "--candump", str(tmp_path / "b.log"))
    assert r.exit_code == 0, r.output
    assert (tmp_path / "b.log").read_bytes() == (CAN_FILES / "run.log").read_bytes()
    text = run("log", "import", str(CAN_FILES / "run.log"), "-o", str(tmp_path / "c.mcap"))
    assert "52 frames" in text.stdout and "can2       2      15" in text.stdout
    assert "no C610 feedback from cable 12 (bus 2, ESC ID 4)" in text.stderr


def test_import_with_other_channel_names(tmp_path: Path):
    log = tmp_path / "v.log"
    log.write_text((CAN_FILES / "run.log").read_text().replace(" can", " vcan"))
    r = run("log", "import", str(log), "-o", str(tmp_path / "v.mcap"))
    assert r.exit_code == 3
    assert "channel 'vcan0', which the bus map does not name" in r.stderr
    r = run("log", "import", str(log), "-o", str(tmp_path / "v.mcap"),
            "--channels", "vcan0, vcan1,vcan2", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["buses"] == {"vcan0": 18, "vcan1": 19, "vcan2": 15}
    r = run("log", "import", str(log), "-o", str(tmp_path / "v.mcap"), "--channels", "a,a")
    assert r.exit_code == 2 and "names a channel twice" in r.stderr


def test_log_bad_input_is_one_error_line(tmp_path: Path, log_path: Path):
    cases = [
        (("log", "export", str(log_path)), 3, "give -o DIR"),
        (("log", "export", str(log_path), "--candump", str(tmp_path / "x.log")), 3,
         "no /can/tx or /can/rx channel"),
        (("log", "export", str(log_path), "--candump", str(tmp_path / "x.txt")), 3,
         "must end in .log"),
        (("log", "import", str(CAN_FILES / "malformed.log"), "-o", str(tmp_path / "m.mcap")),
         3, "malformed.log:5: not a candump line"),
        (("log", "import", str(CAN_FILES / "run.log"), "-o", str(tmp_path / "m.csv")), 3,
         "must end in .mcap"),
        (("log", "import", str(tmp_path / "missing.log"), "-o", str(tmp_path / "m.mcap")), 5,
         "cannot read"),
        (("log", "import", str(CAN_FILES / "make_fixtures.py"), "-o", str(tmp_path / "m.mcap")),
         3, "must end in one of .log, .asc, .blf, .csv, .trc, .db, .mf4, .mcap"),
    ]
    for args, code, message in cases:
        r = run(*args)
        assert r.exit_code == code, (args, r.output)
        last = r.stderr.strip().splitlines()[-1]
        assert last.startswith("error: ") and message in last, (args, last)
    assert not (tmp_path / "x.log").exists() and not (tmp_path / "m.mcap").exists()
    # the tables are not written either when the frames cannot be
    r = run("log", "export", str(log_path), "-o", str(tmp_path / "t"), "--candump",
            str(tmp_path / "x.log"))
    assert r.exit_code == 3 and not (tmp_path / "t" / "tick.csv").exists()


def test_export_candump_of_a_run_log_is_its_frames(tmp_path: Path):
    """A run log as a run writes it (ticks and frames in the same chunks, tx and rx from
    their own blocks): every frame, in time order, at its header.stamp."""
    from cdmtool.runlog.reader import read_run_log

    path = tmp_path / "run.mcap"
    values = {name: np.zeros(12) for name in TICK_CABLE_FIELDS}
    rng = np.random.default_rng(2)
    with RunLogWriter(path, start_ns=1_765_700_000_000_000_000) as log:
        for k in range(300):
            t = k * 1e-3
            log.tick(t, values)
            log.frames("tx", np.full(3, t), np.arange(3), np.full(3, 0x200),
                       rng.integers(0, 256, (3, 8)))
            log.frames("rx", t + 1e-4 * np.arange(1, 13), np.arange(12) // 4,
                       0x201 + np.arange(12) % 4, rng.integers(0, 256, (12, 8)))
    out = tmp_path / "frames.log"
    r = run("log", "export", str(path), "--candump", str(out))
    assert r.exit_code == 0, r.output
    lines = out.read_text().splitlines()
    logged = read_run_log(path).frames
    assert len(lines) == len(logged) == 300 * 15
    stamps = [int(line[1:11]) * 10**6 + int(line[12:18]) for line in lines]
    assert stamps == sorted(stamps)
    assert stamps == [round(s / 1000) for s in logged.stamp_ns.tolist()]
    assert lines[0].endswith(" T") and lines[3].startswith("(1765700000.000100) can0 201#")
    assert [line.split()[2].split("#")[1] for line in lines] == \
        [bytes(d).hex().upper() for d in logged.data]


def test_a_folder_where_a_file_goes_is_a_file_or_input_error_not_a_usage_error(tmp_path):
    """As everywhere in cdmtool: a folder given as an input is exit 5, as an output exit 3
    (the name must end in its suffix), never click's usage error 2."""
    from click.testing import CliRunner

    from cdmtool.cli.main import cli

    example = Path(__file__).parent.parent / "logs"
    runner = CliRunner()
    for args, code in ((["log", "info", str(tmp_path)], 5),
                       (["log", "export", str(tmp_path), "-o", str(tmp_path / "t")], 5),
                       (["log", "export", str(example / "example-stream.mcap"), "--candump",
                         str(tmp_path)], 3),
                       (["log", "import", str(example / "example-stream.log"), "-o",
                         str(tmp_path)], 3)):
        result = runner.invoke(cli, args)
        assert result.exit_code == code, (args, result.output)
        assert result.output.startswith("error: ")


def test_a_profile_given_to_log_import_is_named_as_what_it_is(tmp_path: Path):
    """A cdmtool profile is a CSV file but not python-can's CSV log: one line says so, with no
    parser exception in it, and nothing is written."""
    profile = Path(__file__).parent / "files" / "profiles" / "small.csv"
    r = run("log", "import", str(profile), "-o", str(tmp_path / "x.mcap"))
    assert r.exit_code == 3
    line = r.stderr.strip().splitlines()[-1]
    assert "is not a python-can CSV log: its header is 'time_s,cable01_position_mm," in line
    assert "(a cdmtool profile: play it with sim run or stream)" in line
    assert "ValueError" not in line and not (tmp_path / "x.mcap").exists()
