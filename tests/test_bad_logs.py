"""Bad and odd logs (issue 15 §5): a corrupt MCAP is corrupt (named where), not "cut"; a log
truncated in its header is truncated; the readers catch only format and I/O errors (a bug in
a chunk's reading raises); the unknown-channel error names the option of the command; `log
info` and `log export` take the frames-only MCAP `log import` writes."""

from __future__ import annotations

import json
from pathlib import Path

import can
import numpy as np
import pytest
from test_analyze_logs import error_line, invoke

from cdmtool.errors import InputError
from cdmtool.formats import mcap_records
from cdmtool.io.can_writers import write_frames_mcap
from cdmtool.io.canlogs import read_can_log
from cdmtool.runlog.reader import read_run_log
from cdmtool.runlog.schema import TICK_CABLE_FIELDS
from cdmtool.runlog.writer import RunLogWriter

CAN_FILES = Path(__file__).parent / "files" / "can"


@pytest.fixture(scope="module")
def run_log(tmp_path_factory) -> Path:
    """A closed run log of several chunks (ticks and frames)."""
    path = tmp_path_factory.mktemp("bad") / "run.mcap"
    rng = np.random.default_rng(2)
    with RunLogWriter(path) as log:
        log.event(0.0, "start", "test")
        for k in range(2500):
            log.tick(k * 1e-3, {name: rng.normal(size=12) for name in TICK_CABLE_FIELDS})
            log.frame("rx", k * 1e-3, 0, 0x201, bytes(rng.integers(0, 256, 8, dtype=np.uint8)))
        log.event(2.5, "stop", "done")
    return path


def _flipped(source: Path, target: Path, at: float, n: int = 2000) -> Path:
    data = bytearray(source.read_bytes())
    start = int(len(data) * at)
    data[start:start + n] = bytes(b ^ 0xFF for b in data[start:start + n])
    target.write_bytes(bytes(data))
    return target


def test_a_corrupt_run_log_is_corrupt_and_says_where(run_log, tmp_path):
    assert len(read_run_log(run_log).ticks) == 2500
    bad = _flipped(run_log, tmp_path / "flipped.mcap", 1 / 3)
    with pytest.raises(InputError, match=r"is corrupt: .* at byte [\d,]+.*not a cut log"):
        read_run_log(bad)
    result = invoke("log", "info", bad)
    assert result.exit_code == 3 and "corrupt" in error_line(result)
    assert "CUT" not in result.output


def test_a_cut_run_log_still_reads_up_to_its_cut(run_log, tmp_path):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(run_log.read_bytes()[:2 * run_log.stat().st_size // 3])
    run = read_run_log(cut)
    assert not run.complete and 0 < len(run.ticks) < 2500


def test_a_log_truncated_in_its_header_is_called_truncated(run_log, tmp_path):
    for size in (12, 200):  # inside the header record; after it, before the channels
        cut = tmp_path / f"cut{size}.mcap"
        cut.write_bytes(run_log.read_bytes()[:size])
        with pytest.raises(InputError, match="truncated"):
            read_run_log(cut)
        result = invoke("log", "info", cut)
        assert result.exit_code == 3 and "truncated" in error_line(result)
        assert "not a cdmtool run log" not in result.output


def test_a_corrupt_frames_mcap_is_corrupt(tmp_path):
    frames = read_can_log(CAN_FILES / "run.log")
    big = frames.take(np.tile(np.arange(len(frames)), 2000))
    big.data[:] = np.random.default_rng(3).integers(0, 256, big.data.shape)  # chunks of MB
    path = write_frames_mcap(tmp_path / "frames.mcap", big)
    bad = _flipped(path, tmp_path / "bad.mcap", 1 / 3)
    with pytest.raises(InputError, match="is corrupt"):
        read_can_log(bad)


def test_a_bug_in_a_chunks_reading_raises(run_log, tmp_path, monkeypatch):
    """Only the format's errors are a broken file: a TypeError is a bug and is raised, not
    taken for a cut file."""
    frames_mcap = write_frames_mcap(tmp_path / "f.mcap", read_can_log(CAN_FILES / "run.log"))

    def broken(self, chunk, indexes, decompressed=None):
        raise TypeError("injected")

    monkeypatch.setattr(mcap_records.CanChannelReader, "chunk", broken)
    with pytest.raises(TypeError, match="injected"):
        read_run_log(run_log)
    with pytest.raises(TypeError, match="injected"):
        read_can_log(frames_mcap)


def test_a_bug_in_python_cans_reading_raises(monkeypatch):
    class Broken(can.io.ASCReader):
        def __iter__(self):
            raise TypeError("injected")
            yield

    monkeypatch.setattr(can, "LogReader", Broken)
    with pytest.raises(TypeError, match="injected"):
        read_can_log(CAN_FILES / "run.asc")


def test_a_corrupt_blf_is_still_an_input_error(tmp_path):
    data = bytearray((CAN_FILES / "run.blf").read_bytes())
    data[0:4] = b"GGOL"  # not BLF's signature
    path = tmp_path / "bad.blf"
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="not a readable .blf log"):
        read_can_log(path)


def test_the_unknown_channel_error_names_the_commands_option(tmp_path):
    path = tmp_path / "run.log"
    path.write_bytes((CAN_FILES / "run.log").read_bytes())
    result = invoke("log", "import", path, "-o", tmp_path / "x.mcap", "--channels",
                    "vcan0,vcan1,vcan2")
    assert result.exit_code == 3 and error_line(result).endswith("(--channels)")
    profile = Path(__file__).parents[1] / "logs" / "example-profile.csv"
    result = invoke("analyze", "velocity", path, "--profile", profile, "--bus-channel",
                    "vcan0,vcan1,vcan2")
    assert result.exit_code == 3 and "does not name" in error_line(result)
    assert "--bus-channel" in error_line(result) and "--channels" not in error_line(result)


def test_log_info_and_export_take_what_log_import_writes(tmp_path):
    source = CAN_FILES / "run.log"
    imported = tmp_path / "run.mcap"
    assert invoke("log", "import", source, "-o", imported).exit_code == 0
    result = invoke("log", "info", imported, "--json")
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    frames = read_can_log(source)
    assert out["frames"] == len(frames) and out["complete"] and out["events"] == []
    assert out["channels"]["/can/tx"] + out["channels"]["/can/rx"] == len(frames)
    assert out["duration_s"] == pytest.approx(frames.time_s.max() - frames.time_s.min())
    text = invoke("log", "info", imported)
    assert text.exit_code == 0 and "raw CAN frames only" in text.output
    back = tmp_path / "back.log"
    assert invoke("log", "export", imported, "--candump", back).exit_code == 0
    assert back.read_bytes() == source.read_bytes()
    result = invoke("log", "export", imported, "-o", tmp_path / "tables")
    assert result.exit_code == 3 and "--candump" in error_line(result)
    assert not (tmp_path / "tables").exists()


def test_analyze_of_a_candump_cut_mid_line_reads_up_to_the_cut(tmp_path):
    """The README's example stream log, its writer killed mid-line: analysed, with a note."""
    logs = Path(__file__).parents[1] / "logs"
    data = (logs / "example-stream.log").read_bytes()
    cut = tmp_path / "cut.log"
    cut.write_bytes(data[:len(data) - len(data.splitlines()[-1]) // 2 - 1])
    result = invoke("analyze", "velocity", cut, "--profile", logs / "example-profile.csv")
    assert result.exit_code in (0, 1), result.output  # 1: a band exceeded, not an error
    assert "error:" not in result.output and "cut" in result.output


@pytest.mark.parametrize("ident, extended, words", [
    ("FFF", False, "ID 0xFFF does not fit a standard frame (at most 0x7FF)"),
    ("3FFFFFFFx", True, "ID 0x3FFFFFFF does not fit an extended frame"),
    ("1FFFFFFFFFx", True, "ID 0x1FFFFFFFFF does not fit an extended frame"),
])
def test_a_frame_classic_can_cannot_carry_is_one_error_line_in_every_format(
        tmp_path, ident, extended, words):
    """A python-can format's frame with an ID beyond its frame's: exit 3 naming it, as the
    candump parser does (it ended in OverflowError or ValueError tracebacks), and
    nothing written."""
    source = (Path(__file__).parent / "files" / "can" / "run.asc").read_text().splitlines()
    line = next(i for i, s in enumerate(source) if " 201 " in s)
    source[line] = source[line].replace(" 201 ", f" {ident} ", 1)
    asc = tmp_path / "bad.asc"
    asc.write_text("\n".join(source) + "\n")
    result = invoke("log", "import", asc, "-o", tmp_path / "bad.mcap")
    assert result.exit_code == 3, result.output
    assert words in error_line(result) and "Traceback" not in result.output
    assert not (tmp_path / "bad.mcap").exists()


@pytest.mark.parametrize("args", [
    ("analyze", "velocity", "logs/example-stream.log", "--profile", "logs/example-profile.csv"),
    ("analyze", "velocity", "logs/example-stream.mcap"),
    ("log", "import", "logs/example-stream.log", "-o", "{tmp}/x.mcap"),
    ("log", "export", "logs/example-stream.mcap", "--candump", "{tmp}/x.log"),
])
def test_reading_and_writing_a_log_reach_a_stop_signals_safe_point(tmp_path, monkeypatch,
                                                                   args):
    """A stop signal is acted on while a log is read or written (the handlers only note it):
    the command ends with 130 naming it, and writes nothing."""
    from cdmtool import interrupts

    def stop():
        raise interrupts.Interrupted("SIGTERM")

    monkeypatch.setattr(interrupts, "check", stop)
    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)
    result = invoke(*[a.format(tmp=tmp_path) for a in args])
    assert result.exit_code == 130, result.output
    assert "interrupted by SIGTERM" in result.output
    assert list(tmp_path.iterdir()) == []
