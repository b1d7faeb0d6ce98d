"""The registry of raw-log formats by suffix, and MCAP as a python-can log format (its plug-in
entry points: ``can.LogReader``/``can.Logger`` and ``python -m can.player`` read and write
``.mcap``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from cdmtool.errors import InputError
from cdmtool.io.can_writers import write_candump, write_frames_mcap
from cdmtool.io.canlogs import LOG_FORMATS, log_format, read_can_log

FILES = Path(__file__).parent / "files" / "can"


def test_the_longest_registered_suffix_chooses_the_format():
    assert log_format("a/run.asc.gz").suffix == ".asc.gz"
    assert log_format("run.2026.12.14.log").suffix == ".log"
    assert log_format("RUN.MCAP").suffix == ".mcap"
    assert log_format("run.txt") is None and log_format("run.db.gz") is None
    # what python-can reads, plus candump and MCAP; writers where cdmtool has one
    assert {".asc", ".blf", ".csv", ".log", ".trc", ".mf4", ".db", ".mcap", ".log.gz",
            ".asc.gz", ".blf.gz", ".csv.gz", ".trc.gz"} <= set(LOG_FORMATS)
    assert {s for s, f in LOG_FORMATS.items() if f.write} == {".log", ".mcap"}


def test_a_compressed_log_reads_as_its_plain_self():
    for fmt in ("log", "asc", "blf", "csv", "trc"):
        plain, packed = read_can_log(FILES / f"run.{fmt}"), read_can_log(FILES / f"run.{fmt}.gz")
        assert np.array_equal(plain.data, packed.data)
        assert np.array_equal(plain.time_s, packed.time_s)
        assert np.array_equal(plain.bus, packed.bus)


def test_an_unregistered_suffix_names_the_ones_read(tmp_path):
    path = tmp_path / "run.db.gz"
    path.write_bytes(b"x")
    with pytest.raises(InputError, match=r"must end in one of .*\.mf4.*\(got \.db\.gz\)"):
        read_can_log(path)


def test_mf4_without_asammdf_says_what_to_install(tmp_path):
    from can.io import mf4

    if mf4.asammdf is not None:
        pytest.skip("asammdf is installed: MF4 is read through python-can")
    path = tmp_path / "run.mf4"
    path.write_bytes(b"MDF     4.10    ")
    with pytest.raises(InputError, match="unavailable: install asammdf"):
        read_can_log(path)


def test_a_corrupt_gzip_is_an_input_error(tmp_path):
    data = (FILES / "run.log.gz").read_bytes()
    path = tmp_path / "run.log.gz"
    path.write_bytes(data[:len(data) // 2])
    with pytest.raises(InputError, match="cut or corrupt gzip"):
        read_can_log(path)


def test_python_can_reads_an_mcap_through_the_entry_point(tmp_path):
    """can.LogReader gives the frames of a frames-only MCAP (log import's) as read_can_log does."""
    frames = read_can_log(FILES / "run.log")
    path = write_frames_mcap(tmp_path / "run.mcap", frames)
    with can.LogReader(path) as reader:
        messages = list(reader)
    assert len(messages) == len(frames)
    for i, m in enumerate(messages):
        assert m.timestamp == pytest.approx(frames.time_s[i], abs=1e-9)
        assert m.arbitration_id == frames.arbitration_id[i] and m.channel == frames.bus[i]
        assert bytes(m.data) == bytes(frames.data[i, :frames.dlc[i]])
        assert m.is_rx == (frames.direction[i] == 1)


def test_python_can_writes_an_mcap_cdmtool_reads(tmp_path):
    """can.Logger("x.mcap") (what ``python -m can.logger -f x.mcap`` opens) writes the frames
    of a recorded bus; cdmtool reads them back with channels in the order they came."""
    with can.LogReader(FILES / "run.asc") as reader:
        messages = list(reader)
    path = tmp_path / "bus.mcap"
    with can.Logger(path) as logger:
        for m in messages:
            logger.on_message_received(m)
    frames = read_can_log(path, channels=("can0", "can1", "can2"))
    ref = read_can_log(FILES / "run.asc")
    assert np.array_equal(frames.data, ref.data)
    assert np.array_equal(frames.bus, ref.bus)
    assert np.array_equal(frames.direction, ref.direction)
    assert np.allclose(frames.time_s, ref.time_s, atol=1e-9)


def test_can_player_replays_an_mcap(tmp_path):
    """``python -m can.player`` on a run's MCAP: every frame sent on a (virtual) bus."""
    frames = read_can_log(FILES / "run.log")
    candump = write_candump(tmp_path / "a.log", frames)
    path = write_frames_mcap(tmp_path / "run.mcap", read_can_log(candump))
    done = subprocess.run([sys.executable, "-m", "can.player", "-i", "virtual", "-c", "x",
                           "--ignore-timestamps", "-v", str(path)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("ID:") == len(frames)
