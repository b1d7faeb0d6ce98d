"""Whole-process start-up: how long a user waits for single-shot commands, medians of many runs.

    .venv/bin/python bench/bench_startup.py [--runs N]

Each command is started as its own process (the installed ``cdmtool`` next to this Python),
from process start to exit, output discarded; one warm-up run first (it fills the OS file
cache). The goals are the issue's: ``sim fk --json`` ≤ 0.5 s, ``sim statics --json`` ≤ 0.8 s,
``plan move -d 10 --json`` ≤ 0.3 s. The next line times what the 1 kHz dynamics pay once per
process: importing numba and loading the compiled kernels from the on-disk cache.

Then ``stream``'s first tick (the tare's first deadline, on the loop's clock as its run log's
metadata places it) after the command's launch, medians of ``--stream-runs`` runs of a short
move: ``stream --sim`` (goal ≤ 1.5 s) and the hardware path, against a ``sim serve`` already
listening as motors on a bus already are (goal ≤ 0.8 s); with the phases each run's log
stamps (launch to the first feedback frame, the pre-flight to the log's time 0 and the phase
probe in it, the lead to the first tick) and those timed on their own: the ``sim serve``
child until it listens, importing what ``stream`` imports, loading numba and the stream's
compiled kernels.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import timing  # noqa: F401 (first: the commands it starts run with their bytecode cached)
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
        done = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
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


def stream_phases(log: Path, launched_ns: int) -> dict[str, float]:
    """From a run log: seconds from ``launched_ns`` (wall clock) to the stream's first tick —
    the tare's first deadline, on the loop's clock from the log's metadata (``move_start_s``
    less ``tare_s`` and ``settle_s``; the tare's ticks are not logged as ticks) — and the
    phases on the way, each from the log's own stamps: launch to the first feedback frame (the
    interpreter, imports, numba and the kernels; with ``--sim`` the emulated arm's start), the
    pre-flight (that frame to the log's time 0, its ``start`` event), split where every CAN ID
    it received on each bus (the motors' feedback, the tension sensors) had been heard once,
    before the start check and the 0.2 s phase probe; the lead (time 0 to the tare's first
    deadline); and, for a check, the first tick logged (the settle's first, ``tare_s`` after
    the first)."""
    from cdmtool.formats.frames import RX
    from cdmtool.runlog.reader import read_run_log

    run = read_run_log(log)
    frames, meta = run.frames, run.metadata
    if run.ticks.empty or not len(frames.stamp_ns):
        raise SystemExit(f"{log}: no tick")
    first_frame = int(frames.stamp_ns[0])
    zero = first_frame - round(float(frames.time_s[0]) * 1e9)   # the log's time 0, in ns
    before = (frames.direction == RX) & (frames.time_s < 0.0)
    # one key per (bus, ID), extended 29-bit IDs too
    sources = (frames.bus[before].astype(np.int64) << 29) + frames.arbitration_id[before]
    _, first_of_each = np.unique(sources, return_index=True)
    heard = int(frames.stamp_ns[before][first_of_each].max())
    lead_s = float(meta["move_start_s"]) - float(meta["tare_s"]) - float(meta["settle_s"])
    tare = zero + round(lead_s * 1e9)
    first_logged = zero + round(float(run.ticks["time_s"].iloc[0]) * 1e9)
    return {"first tick": (tare - launched_ns) * 1e-9,
            "launch to the first feedback frame": (first_frame - launched_ns) * 1e-9,
            "pre-flight (to the log's time 0)": (zero - first_frame) * 1e-9,
            "  of it, every motor and sensor heard": (heard - first_frame) * 1e-9,
            "  of it, the start check and the phase probe": (zero - heard) * 1e-9,
            "lead (time 0 to the tare's first deadline)": lead_s,
            "the first tick logged (after the tare)": (first_logged - launched_ns) * 1e-9}


def stream_first_ticks(prefix: list[str], runs: int) -> dict[str, list]:
    """First tick after launch of ``stream --sim`` and of ``stream`` on a listening server,
    with their phases (:func:`stream_phases`); ``sim serve`` from launch to listening."""
    import tempfile

    out: dict[str, list] = {"sim": [], "hardware path": [], "sim serve listening": []}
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
                out["sim"].append(stream_phases(log, launched))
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
                    out["hardware path"].append(stream_phases(log, launched))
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
        line(f"cdmtool {label}", wall_times(prefix + argv, runs), goal)
    line("ArmDynamics(...).step (numba + cached kernels)", wall_times(DYNAMICS, runs))
    stream_section(prefix, args.stream_runs)


def stream_section(prefix: list[str], runs: int) -> None:
    first = stream_first_ticks(prefix, runs)
    for name, label, goal in (("sim", "stream --sim", 1.5),
                              ("hardware path", "stream (hardware path)", 0.8)):
        line(f"{label}: first tick after launch", [r["first tick"] for r in first[name]], goal)
        for phase in list(first[name][0])[1:]:
            line(f"  {phase}", [r[phase] for r in first[name]])
    line("  phase: sim serve child, launch to listening", first["sim serve listening"])
    for label, argv in PHASES:
        line(f"  phase: {label} (whole process)", wall_times(argv, runs))


if __name__ == "__main__":
    from timing import record_results

    record_results(main)
