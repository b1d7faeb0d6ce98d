"""Whole-process start-up: how long a user waits for single-shot commands, medians of many runs.

    .venv/bin/python bench/bench_startup.py [--runs N]

Each command is started as its own process (the installed ``cdmtool`` next to this Python),
from process start to exit, output discarded; one warm-up run first (it fills the OS file
cache). The goals are the issue's: ``sim fk --json`` ≤ 0.5 s, ``sim statics --json`` ≤ 0.8 s,
``plan move -d 10 --json`` ≤ 0.3 s. The next line times what the 1 kHz dynamics pay once per
process: importing numba and loading the compiled kernels from the on-disk cache.

Then ``stream``'s first tick (the first tick of the tare, as its run log stamps it) after the
command's launch, medians of ``--stream-runs`` runs of a short move: ``stream --sim``
(goal ≤ 1.5 s) and the hardware path, against a ``sim serve`` already listening as motors on a
bus already are (goal ≤ 0.8 s); with the phases they are made of, each timed on its own:
importing what ``stream`` imports, loading numba and the stream's compiled kernels, the
``sim serve`` child until it listens.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from cdmtool.errors import SafetyStop

BIN = Path(sys.executable).parent
CDMTOOL = str(BIN / "cdmtool") if (BIN / "cdmtool").exists() else None

COMMANDS = [
    ("sim fk --joints 0 … 0 --json", ["sim", "fk", "--joints", *["0"] * 8, "--json"], 0.5),
    ("sim statics --json", ["sim", "statics", "--json"], 0.8),
    ("sim ik --target 380 0 60 --json", ["sim", "ik", "--target", "380", "0", "60", "--json"],
     None),
    ("plan move -d 10 --json", ["plan", "move", "-d", "10", "--json"], 0.3),
    ("plan move --to-joints 0 12 0 0 0 10 8 0 --json",
     ["plan", "move", "--to-joints", "0", "12", "0", "0", "0", "10", "8", "0", "--json"], None),
]

DYNAMICS = [sys.executable, "-c",
            "from cdmtool.model.dynamics import ArmDynamics\n"
            "from cdmtool.model.parameters import ArmParameters\n"
            "ArmDynamics(ArmParameters()).step([0.0] * 12)"]


def wall_times(argv: list[str], runs: int) -> list[float]:
    """Wall-clock seconds of ``runs`` runs of argv (after one warm-up run)."""
    times = []
    for i in range(runs + 1):
        t = time.perf_counter()
        done = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              env=dict(os.environ, PYTHONDONTWRITEBYTECODE="0"))
        elapsed = time.perf_counter() - t
        if done.returncode != 0:
            raise SystemExit(f"{' '.join(argv)} failed: {done.stderr.decode().strip()}")
        if i:
            times.append(elapsed)
    return times


CONFIG = Path(__file__).resolve().parent.parent / "configs" / "emulated-arm.toml"
PHASES = [
    ("imports of `stream`", [sys.executable, "-c",
                             "import cdmtool.cli.main, cdmtool.cli.stream, cdmtool.runtime.stream, "
                             "cdmtool.runtime.emulated, cdmtool.drives.buses, "
                             "cdmtool.drives.link"]),
    ("numba + the stream's compiled kernels", [sys.executable, "-c",
                                               "from cdmtool.runtime.stream import warm_up\n"
                                               "warm_up()"]),
]


#: a run that a busy machine made stop (lost feedback, the watchdog) still started: its first
#: tick counts
STOPPED = SafetyStop.exit_code


def first_tick_s(log: Path, launched_ns: int) -> float:
    """Seconds from ``launched_ns`` (wall clock) to the first tick the run log stamps."""
    from mcap.reader import make_reader

    from cdmtool.runlog.schema import TICK_TOPIC

    with open(log, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=[TICK_TOPIC]):
            return (message.log_time - launched_ns) * 1e-9
    raise SystemExit(f"{log}: no tick")


def stream_first_ticks(prefix: list[str], runs: int) -> dict[str, list[float]]:
    """First tick after launch of ``stream --sim`` and of ``stream`` on a listening server."""
    import tempfile

    out: dict[str, list[float]] = {"sim": [], "hardware path": [], "sim serve listening": []}
    with tempfile.TemporaryDirectory() as tmp:
        move = Path(tmp) / "move.csv"
        subprocess.run(prefix + ["plan", "move", "--to-joints", "0", "2", *["0"] * 6, "-o",
                                 str(move)],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        config = ["--config", str(CONFIG)]
        for i in range(runs + 1):
            log = Path(tmp) / f"sim-{i}.mcap"
            launched = time.time_ns()
            done = subprocess.run(prefix + config + ["stream", str(move), "--sim", "-o",
                                                     str(log)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            if done.returncode not in (0, STOPPED):
                raise SystemExit(f"stream --sim failed: {done.stderr.strip()}")
            if i:
                out["sim"].append(first_tick_s(log, launched))
            started = time.perf_counter()
            server = subprocess.Popen(prefix + config + ["sim", "serve", "--port", "0",
                                                         "--until-stdin-closes"],
                                      stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.PIPE, text=True)
            try:
                port = None
                for line in server.stderr:
                    if "listening on 127.0.0.1:" in line:
                        port = line.split("127.0.0.1:")[1].split()[0]
                        break
                if port is None:
                    raise SystemExit("sim serve did not start")
                if i:
                    out["sim serve listening"].append(time.perf_counter() - started)
                log = Path(tmp) / f"hw-{i}.mcap"
                launched = time.time_ns()
                done = subprocess.run(prefix + config + [
                    "stream", str(move), "--interface", "cdmtool_socketcand", "--host",
                    "127.0.0.1", "--port", port, "-o", str(log)],
                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                if done.returncode not in (0, STOPPED):
                    raise SystemExit(f"stream failed: {done.stderr.strip()}")
                if i:
                    out["hardware path"].append(first_tick_s(log, launched))
            finally:
                server.stdin.close()
                server.wait(10)
                server.stderr.close()
    return out


def line(label: str, t: list[float], goal: float | None = None) -> None:
    verdict = "" if goal is None else f"≤ {goal:.1f} s  " + (
        "met" if statistics.median(t) <= goal else "NOT met")
    print(f"{label:50s} {statistics.median(t):7.3f}s {min(t):6.3f}s {max(t):6.3f}s   {verdict}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=15, help="runs per command (default 15)")
    parser.add_argument("--stream-runs", type=int, default=5,
                        help="runs of each stream (default 5)")
    parser.add_argument("--stream-only", action="store_true",
                        help="only the stream's first tick and its phases")
    args = parser.parse_args()
    runs = args.runs
    prefix = [CDMTOOL] if CDMTOOL else [sys.executable, "-m", "cdmtool"]
    print(f"{'command':50s} {'median':>8s} {'min':>7s} {'max':>7s}   goal")
    if args.stream_only:
        return stream_section(prefix, args.stream_runs)
    for label, argv, goal in COMMANDS:
        t = wall_times(prefix + argv, runs)
        verdict = "" if goal is None else f"≤ {goal:.1f} s  " + (
            "met" if statistics.median(t) <= goal else "NOT met")
        print(f"cdmtool {label:42s} {statistics.median(t):7.3f}s {min(t):6.3f}s {max(t):6.3f}s"
              f"   {verdict}")
    t = wall_times(DYNAMICS, runs)
    print(f"{'ArmDynamics(...).step (numba + cached kernels)':50s} {statistics.median(t):7.3f}s "
          f"{min(t):6.3f}s {max(t):6.3f}s")
    stream_section(prefix, args.stream_runs)


def stream_section(prefix: list[str], runs: int) -> None:
    first = stream_first_ticks(prefix, runs)
    line("stream --sim: first tick after launch", first["sim"], 1.5)
    line("stream (hardware path): first tick after launch", first["hardware path"], 0.8)
    line("  phase: sim serve child, launch to listening", first["sim serve listening"])
    for label, argv in PHASES:
        line(f"  phase: {label} (whole process)", wall_times(argv, runs))


if __name__ == "__main__":
    from timing import record_results

    record_results(main)
