"""What `plan move -o` and `plan batch` write, as a careless user meets it: bad output paths
refused before planning, all-or-nothing writes, interrupted batches, parallel batches."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

import cdmtool.planning.methods as planners
from cdmtool.cli.main import cli

FILES = Path(__file__).parent / "files"


def run(*args, **kw):
    return CliRunner().invoke(cli, [str(a) for a in args], **kw)


def last_error(r) -> str:
    return r.stderr.strip().splitlines()[-1]


def write_job(path: Path, displacements, extra=None) -> Path:
    """A job of moves m00, m01, … with these displacements; extra: index → more keys."""
    extra = extra or {}
    lines = []
    for i, d in enumerate(displacements):
        lines += ["[[move]]", f'name = "m{i:02d}"', f"displacements = [{d}]"]
        lines += [f"{k} = {v}" for k, v in extra.get(i, {}).items()]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def no_planning(monkeypatch):
    """Planning fails the test: the outputs must be refused before it."""
    def forbidden(*a, **k):
        raise AssertionError("planned before checking the outputs")

    monkeypatch.setattr(planners, "plan_with_comparison", forbidden)


@pytest.mark.parametrize("output,code,message", [
    ("", 3, "needs a file name ending in .csv or .parquet (got no name)"),
    (".csv", 3, "has no name before its suffix"),
    ("/proc/p.csv", 5, "no file can be created in /proc"),
])
def test_move_refuses_bad_outputs_before_planning(output, code, message, no_planning, tmp_path,
                                                  monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run("plan", "move", "-d", "1", "-o", output)
    assert r.exit_code == code, r.output
    assert last_error(r).startswith("error: ") and message in last_error(r)
    assert list(tmp_path.iterdir()) == []


def test_move_with_its_sidecar_a_folder_keeps_the_old_profile(tmp_path):
    out = tmp_path / "p.csv"
    assert run("plan", "move", "-d", "5", "-o", out).exit_code == 0
    before = out.read_bytes()
    (tmp_path / "p.json").unlink()
    (tmp_path / "p.json").mkdir()
    r = run("plan", "move", "-d", "6", "-o", out)
    assert r.exit_code == 5 and "p.json: it is a folder" in last_error(r)
    assert out.read_bytes() == before


def test_move_writes_the_profile_and_figure_as_one(tmp_path, monkeypatch):
    """A figure that fails leaves neither a new profile nor a temporary."""
    import cdmtool.io.figures as figures

    out = tmp_path / "p.csv"
    assert run("plan", "move", "-d", "5", "-o", out).exit_code == 0
    before = out.read_bytes()

    def broken(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(figures.Figure, "savefig", broken)
    r = run("plan", "move", "-d", "6", "-o", out, "--plot", tmp_path / "f.png")
    assert r.exit_code == 5, r.output
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.csv", "p.json"]


def test_move_writes_parquet(tmp_path):
    r = run("plan", "move", "-d", "3,-1", "-o", tmp_path / "p.parquet")
    assert r.exit_code == 0, r.output
    frame = pd.read_parquet(tmp_path / "p.parquet")
    assert frame["cable02_position_mm"].iloc[-1] == pytest.approx(-1.0, abs=1e-12)
    assert (tmp_path / "p.json").exists()


def test_batch_refuses_an_empty_output_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    job = write_job(tmp_path / "job.toml", [1.0])
    r = run("plan", "batch", job, "-o", "")
    assert r.exit_code == 3 and "is empty" in last_error(r)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["job.toml"]


def test_a_batch_that_fails_in_planning_writes_nothing(tmp_path):
    """The second move passes the job checks but cannot be planned (2.5e10 samples)."""
    job = write_job(tmp_path / "job.toml", [5.0, 25.0], {1: {"v_max": 1e-6}})
    r = run("plan", "batch", job, "-o", tmp_path / "out", "-j", "1")
    assert r.exit_code == 3, r.output
    assert "move 'm01'" in last_error(r)
    assert not (tmp_path / "out").exists()


def test_a_batch_into_an_existing_folder_that_fails_leaves_it_as_it_was(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "m00.csv").write_text("old")
    job = write_job(tmp_path / "job.toml", [5.0, 25.0], {1: {"v_max": 1e-6}})
    assert run("plan", "batch", job, "-o", out, "-j", "2", "--force").exit_code == 3
    assert [p.name for p in out.iterdir()] == ["m00.csv"]
    assert (out / "m00.csv").read_text() == "old"


def test_a_batch_replaces_nothing_without_force(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "m01.json").write_text("old")
    job = write_job(tmp_path / "job.toml", [5.0, 2.0])
    r = run("plan", "batch", job, "-o", out)
    assert r.exit_code == 5 and "m01.json already exists; give --force" in last_error(r)
    assert [p.name for p in out.iterdir()] == ["m01.json"]   # nothing planned or written
    assert run("plan", "batch", job, "-o", out, "--force").exit_code == 0
    assert (out / "m01.json").read_text() != "old" and (out / "m00.csv").exists()


def test_many_moves_print_their_tables_too(tmp_path):
    job = write_job(tmp_path / "job.toml", [i + 1.0 for i in range(12)])
    r = run("plan", "batch", job, "-o", tmp_path / "out")
    assert r.exit_code == 0, r.output
    heads = [line for line in r.stdout.splitlines() if line.startswith("[m")]
    assert [h.split("]")[0] for h in heads] == [f"[m{i:02d}" for i in range(12)]


def test_parallel_and_serial_batches_write_the_same(tmp_path):
    job = write_job(tmp_path / "job.toml", [(-1) ** i * (i + 0.5) for i in range(14)])
    for jobs in (1, 2):
        r = run("plan", "batch", job, "-o", tmp_path / f"j{jobs}", "-j", jobs, "--json")
        assert r.exit_code == 0, r.output
        assert [m["name"] for m in json.loads(r.stdout)["moves"]] == \
            [f"m{i:02d}" for i in range(14)]
    one, two = sorted(os.listdir(tmp_path / "j1")), sorted(os.listdir(tmp_path / "j2"))
    assert one == two and len(one) == 2 * 14 + 1
    for name in one:
        if not name.endswith(".json"):
            assert (tmp_path / "j1" / name).read_bytes() == (tmp_path / "j2" / name).read_bytes()
    moves = [row["move"] for row in csv.DictReader((tmp_path / "j2" / "summary.csv").open())]
    assert moves == sorted(moves)


def test_batch_format_parquet(tmp_path):
    r = run("plan", "batch", FILES / "jobs" / "good.toml", "-o", tmp_path, "--format",
            "parquet")
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "one-cable.json", "one-cable.parquet", "summary.csv", "three-cables.json",
        "three-cables.parquet"]


def test_an_interrupted_batch_keeps_the_finished_moves_with_their_summary(tmp_path,
                                                                          monkeypatch):
    real = planners.plan_with_comparison
    calls = []

    def interrupted_at_the_fifth(*a, **k):
        calls.append(1)
        if len(calls) == 5:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(planners, "plan_with_comparison", interrupted_at_the_fifth)
    job = write_job(tmp_path / "job.toml", [i + 1.0 for i in range(12)])
    out = tmp_path / "out"
    r = run("plan", "batch", job, "-o", out, "-j", "1")
    assert r.exit_code == 130
    assert "interrupted after 4 of 12 moves" in r.stderr
    assert last_error(r) == "error: interrupted"
    rows = list(csv.DictReader((out / "summary.csv").open()))
    assert [row["move"] for row in rows] == ["m00", "m01", "m02", "m03"]
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [f"m{i:02d}.{s}" for i in range(4) for s in ("csv", "json")] + ["summary.csv"])


@pytest.mark.parametrize("stop,whole_group", [
    (signal.SIGTERM, False), (signal.SIGTERM, True), (signal.SIGINT, True)],
    ids=["SIGTERM to the main process", "SIGTERM to the group", "Ctrl-C"])
def test_sigterm_to_a_parallel_batch_keeps_a_consistent_folder(stop, whole_group, tmp_path):
    """A real process: stopped half way through 400 moves in 2 workers, by SIGTERM to the main
    process or to all of them (as a service manager does), or by Ctrl-C at a terminal (SIGINT
    to the whole group)."""
    job = write_job(tmp_path / "job.toml", [1.0 + (i % 20) for i in range(400)])
    out = tmp_path / "out"
    process = subprocess.Popen([sys.executable, "-m", "cdmtool", "plan", "batch", str(job),
                                "-o", str(out), "-j", "2"], stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        staged = [p for p in out.glob(".cdmtool-batch.*/*.csv")] if out.exists() else []
        if len(staged) >= 40:
            break
        time.sleep(0.01)
    assert process.poll() is None, "the batch ended before the signal"
    if whole_group:
        os.killpg(process.pid, stop)
    else:
        os.kill(process.pid, stop)
    stderr = process.communicate(timeout=60)[1]
    assert process.returncode == 130, stderr
    assert "interrupted after" in stderr and "Traceback" not in stderr
    names = sorted(p.name for p in out.iterdir())
    moves = [row["move"] for row in csv.DictReader((out / "summary.csv").open())]
    assert 0 < len(moves) < 400  # the chunks finished before the signal
    assert names == sorted([f"{m}.{s}" for m in moves for s in ("csv", "json")]
                           + ["summary.csv"])  # no staging folder, no .part


def test_a_batch_interrupted_before_any_move_writes_nothing(tmp_path, monkeypatch):
    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(planners, "plan_with_comparison", interrupted)
    job = write_job(tmp_path / "job.toml", [1.0, 2.0])
    r = run("plan", "batch", job, "-o", tmp_path / "new" / "out", "-j", "1", "--json")
    assert r.exit_code == 130
    assert json.loads(r.stdout) == {"job": str(job), "output_dir": str(tmp_path / "new" / "out"),
                                    "summary_csv": None, "interrupted": True, "moves": []}
    assert "interrupted after 0 of 2 moves: wrote nothing" in r.stderr
    assert not (tmp_path / "new").exists()
