"""A stop signal at any moment (issue 16 §1): SIGINT (a terminal's Ctrl-C, to the whole process
group) and SIGTERM (``kill PID``) swept across a real `stream --sim` and a real `sim run` —
start-up, pre-flight, the log's opening, tare, move, hold and close.

Each moment is taken from an event the test observes (the process catching both signals, its
emulated arm catching them, the log file appearing, the summary's first line), plus a seeded
random delay: the sweep lands in the same phases on a busy machine as on an idle one. For every
moment: exit 130, or the command's own result if it had finished; never death by a signal; no
traceback; no log, or a complete one whose stop event names the signal; a summary of the run
so far; and for the stream, zero current last on every bus (its log's /can/tx channel).

``-m "not sweep"`` leaves it out; the normal suite runs it (about a minute and a half).
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time
import warnings
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cdmtool.cli.main import cli
from cdmtool.drives.c610 import COMMAND_ID_HIGH, COMMAND_ID_LOW
from cdmtool.runlog.reader import read_run_log

pytestmark = pytest.mark.sweep

ROOT = Path(__file__).parent.parent
EMULATED = str(ROOT / "configs" / "emulated-arm.toml")
CDM = [sys.executable, "-c", "from cdmtool.cli.main import main; main()"]
#: moments per command and signal
MOMENTS = 12
#: runs at once (threads here, each waiting on its own process)
PARALLEL = 3
#: runs aimed at the run's middle once more, at most, when none of the sweep landed there
EXTRA_MIDDLE_RUNS = 6
#: how long any one run may take before the test calls it hung (s)
RUN_TIMEOUT_S = 90.0


def _plan(folder: Path, *args: str) -> Path:
    path = folder / "move.csv"
    result = CliRunner().invoke(cli, ["plan", "move", *args, "-o", str(path)])
    assert result.exit_code == 0, result.output
    return path


@pytest.fixture(scope="module")
def moves(tmp_path_factory) -> dict[str, Path]:
    """The stream's move (about 0.5 s, in real time) and sim run's (100 s of simulated time, a
    second or two of wall time: its log grows while it runs, and its 1 s chunks, where it acts
    on a signal, end inside the move)."""
    return {"stream": _plan(tmp_path_factory.mktemp("stream"), "-d", "0.4,-0.2,-0.2"),
            "sim run": _plan(tmp_path_factory.mktemp("sim"), "-d", "2,-1,-1", "--vmax", "0.02")}


def _catches_stop_signals(pid: int) -> bool:
    """Whether the process has handlers for SIGINT and SIGTERM (/proc/PID/status SigCgt)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            caught = next(int(line.split()[1], 16) for line in f if line.startswith("SigCgt"))
    except (OSError, StopIteration):
        return False
    return all(caught >> (s - 1) & 1 for s in (signal.SIGINT, signal.SIGTERM))


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(p) for p in f.read().split()]
    except OSError:
        return []


def _wait_for(condition, proc: subprocess.Popen, timeout: float = RUN_TIMEOUT_S) -> bool:
    """Poll ``condition()`` every 2 ms until true (True) or the process ended (False)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.002)
    raise AssertionError("the awaited moment never came")


class _Lines:
    """A stream's lines read in a thread of its own; ``first`` is set at the first one."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self.first = threading.Event()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line)
            self.first.set()
        self.first.set()

    def text(self) -> str:
        self._thread.join(10)
        return "".join(self.lines)


#: (name of the moment, what it waits for, the extra random delay's range in s); the log grows
#: when the writer flushes (every 0.5 s) what the run sent it: the tare's frames on
STREAM_MOMENTS = (
    ("start-up", "handlers", (0.0, 0.3)),              # imports, the profile, the bus map
    ("pre-flight", "emulator", (0.0, 2.0)),            # the emulated arm starts; pre-flight
    ("log opening", "log", (0.0, 0.03)),               # the writer process starts
    ("tare and move", "log grows", (0.0, 1.2)),        # tare, hold, move, hold
    ("close", "stdout", (0.0, 0.01)),                  # the summary is being printed
)
SIM_MOMENTS = (
    ("start-up", "handlers", (0.0, 0.6)),              # imports, planning, the kernels
    ("log opening", "log", (0.0, 0.03)),
    ("run", "log grows", (0.0, 1.0)),                 # its ticks reach the log: the move
    ("close", "stdout", (0.0, 0.01)),
)


def _run_once(command: str, move: Path, folder: Path, signum: int, moment: tuple,
              seed: int) -> dict:
    name, anchor, (low, high) = moment
    rng = random.Random(seed)
    log = folder / f"{command}-{signal.Signals(signum).name}-{seed}.mcap"
    if command == "stream":
        args = ["--config", EMULATED, "stream", str(move), "--sim", "--no-realtime",
                "-o", str(log)]
    else:
        args = ["sim", "run", str(move), "-o", str(log)]
    proc = subprocess.Popen(CDM + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    out, err = _Lines(proc.stdout), _Lines(proc.stderr)
    try:
        if anchor == "handlers":
            came = _wait_for(lambda: _catches_stop_signals(proc.pid), proc)
        elif anchor == "emulator":
            came = _wait_for(lambda: any(_catches_stop_signals(c)
                                         for c in _children(proc.pid)), proc)
        elif anchor == "log":
            came = _wait_for(log.exists, proc)
        elif anchor == "log grows":   # its first flush, then one with the run's frames
            came = _wait_for(lambda: log.exists() and log.stat().st_size > 0, proc)
            first = log.stat().st_size if came else 0
            came = came and _wait_for(lambda: log.stat().st_size > first, proc)
        else:
            came = _wait_for(out.first.is_set, proc)
        time.sleep(rng.uniform(low, high))
        sent_at = time.monotonic()
        if proc.poll() is None:
            if signum == signal.SIGINT:
                os.killpg(proc.pid, signum)   # a terminal's Ctrl-C: the whole group
            else:
                proc.send_signal(signum)
        code = proc.wait(RUN_TIMEOUT_S)
        ended_in = time.monotonic() - sent_at
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return {"command": command, "moment": name, "came": came, "signal": signum,
            "code": code, "stdout": out.text(), "stderr": err.text(), "log": log,
            "ended_in_s": ended_in}


def _phase(run) -> str:
    """Where in the run it stopped, by the ticks it logged (a busy machine can take seconds
    to start the log's writer: the log's clock says little)."""
    ticks = len(run.ticks)
    start = int(run.metadata["move_start_tick"])
    moving = round((float(run.metadata["move_end_s"]) - float(run.metadata["move_start_s"]))
                   * 1000) + 1
    if ticks == 0:
        return "log opening or tare" if run.metadata.get("simulated") == "false" else \
            "log opening"
    if ticks <= start:
        return "hold before"
    return "move" if ticks <= start + moving else "hold after"


def _check(result: dict) -> str:
    """The requirements for one moment; the phase it landed in."""
    name = signal.Signals(result["signal"]).name
    code, out, err, log = result["code"], result["stdout"], result["stderr"], result["log"]
    where = f"{result['command']} {name} at {result['moment']}: exit {code}\n{err}"
    assert code >= 0, f"died by a signal: {where}"
    assert "Traceback" not in err and "Exception ignored" not in err, where
    assert code in (0, 130, 8), where   # 8: a safety stop of its own before the signal
    if code == 130:
        assert err.rstrip().splitlines()[-1] == f"error: interrupted by {name}", where
    if not log.exists():
        assert code == 130, where
        return "before the log"
    assert log.stat().st_size > 0, f"a 0-byte log: {where}"
    run = read_run_log(log)
    assert run.complete, where
    stop = run.events.iloc[-1]
    assert stop["kind"] == "stop", where
    if code == 130:
        assert stop["reason"] == f"interrupted by {name}", (stop["reason"], where)
        assert out.strip() or "before its first tick" in err, f"no summary: {where}"
    elif code == 0:
        assert stop["reason"] == "done", where
        assert out.strip(), where
    else:
        assert not stop["reason"].startswith("interrupted"), where
    if result["command"] == "stream":
        frames = run.frames
        tx = (frames.direction == "tx") & np.isin(frames.id, (COMMAND_ID_LOW, COMMAND_ID_HIGH))
        for bus in np.unique(frames.bus[tx]):
            on_bus = np.flatnonzero(tx & (frames.bus == bus))
            assert not frames.data[on_bus[-1]].any(), f"bus {bus} not left at zero: {where}"
    return "close" if code == 0 else _phase(run) if code == 130 else "own stop"


@pytest.mark.parametrize("command", ["stream", "sim run"])
def test_a_stop_signal_at_any_moment_ends_cleanly(command, moves, tmp_path):
    move = moves[command]
    moments = STREAM_MOMENTS if command == "stream" else SIM_MOMENTS
    jobs = [(signum, moments[i % len(moments)], 1000 * signum + i)
            for signum in (signal.SIGINT, signal.SIGTERM) for i in range(MOMENTS)]
    with ThreadPoolExecutor(PARALLEL) as pool:
        results = list(pool.map(lambda job: _run_once(command, move, tmp_path, *job), jobs))
    phases = Counter()
    for result in results:
        phases[(result["moment"], _check(result))] += 1
    # a busy machine can stretch the time from the anchor to the move past the random delay:
    # then the runs aimed at the run's middle all landed after it (measured: their phases).
    # Aim more runs there, each checked as the others, until one lands in it (logged)
    middle = moments[-2]
    for extra in range(EXTRA_MIDDLE_RUNS):
        if {phase for _, phase in phases} & {"move", "hold before", "hold after"}:
            break
        warnings.warn(f"signal sweep of {command}: no stop landed in the move or its holds "
                      f"({dict(phases)}); run {extra + 1} of at most {EXTRA_MIDDLE_RUNS} more "
                      f"aimed at {middle[0]}", stacklevel=1)
        result = _run_once(command, move, tmp_path, (signal.SIGINT, signal.SIGTERM)[extra % 2],
                           middle, 50_000 + extra)
        results.append(result)
        phases[(result["moment"], _check(result))] += 1
    print(f"\n{command}: (moment aimed at, phase the stop landed in): runs")
    for key, count in sorted(phases.items()):
        print(f"  {key}: {count}")
    landed = {phase for _, phase in phases}
    codes = Counter(r["code"] for r in results)
    print(f"  exit codes {dict(codes)}; worst time from the signal to the exit "
          f"{max(r['ended_in_s'] for r in results):.2f} s")
    # the sweep reached the phases it aims at, not only one of them
    assert "before the log" in landed and "close" in landed, phases
    assert landed & {"move", "hold before", "hold after"}, phases
    assert codes[130] >= len(results) // 2, codes
