"""``cdmtool log info`` and ``log export`` on run logs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from cdmtool.cli.main import cli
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


def test_export_writes_every_channel_as_a_table(log_path: Path, tmp_path: Path):
    out = tmp_path / "tables"
    r = run("log", "export", str(log_path), "-o", str(out))
    assert r.exit_code == 0, r.output
    ticks = pd.read_csv(out / "tick.csv")
    assert len(ticks) == 20 and ticks["cable12_current_a"].eq(10.0).all()
    assert pd.read_csv(out / "events.csv")["kind"].tolist() == ["start", "stop"]
    assert pd.read_csv(out / "end_point.csv")["z_mm"].tolist() == [-1.0]


def test_a_file_that_is_not_a_run_log_is_one_error_line(tmp_path: Path):
    bad = tmp_path / "bad.mcap"
    bad.write_text("nope")
    r = run("log", "info", str(bad))
    assert r.exit_code == 3
    assert r.stderr.strip().splitlines()[-1].startswith("error: run log")
    r = run("log", "info", str(tmp_path / "missing.mcap"))
    assert r.exit_code == 5
