"""A fault campaign: `stream` against the emulated arm, one fault at a random moment per run.

    .venv/bin/python bench/bench_faults.py [--runs 200] [--seed 16] [--out bench/RESULTS-faults.md]

Seeded, not CI (issue 16 §10). Each run streams a short move (≈ 1 s with the tare and holds)
with ``configs/emulated-arm.toml``'s limits and, at a random tick of the loop, one fault:

* ``drop``      — the emulated arm's feedback on one bus dropped for 5–400 ms;
* ``delay``     — its frames on one bus held back for 5–400 ms, then delivered at once;
* ``garbage``   — 1–50 frames of random ID, length and payload on one bus (another host's
  command IDs 0x200/0x1FF among them, now and then);
* ``error``     — 1–50 CAN error frames on one bus;
* ``spike``     — one tension frame reading 600 N (above ``arm.max_tension``);
* ``silent``    — one motor stops sending feedback for good;
* ``emulator``  — the emulated arm killed (its thread ends: no frame in, none out);
* ``bus``       — one of the host's buses refuses every send for 1–100 ms;
* ``sigkill``   — the stream's own process killed with SIGKILL (``cdmtool stream`` in a child
  process against the emulated arm on a socketcand server in this one).

The emulated C610s zero their current when they hear no command for 3 ms
(``--on-command-loss zero``): what a C610 does is not documented (DESIGN §2), and after SIGKILL
nothing else can stop the motors, so this is the behaviour the SIGKILL runs measure.

Measured per run: how it ended (``done``, or the stop's reason); the ticks (1 ms) from the
stream's decision to stop (its first zero command after its last current command: the loop's
safe stop or the watchdog's) to a zero command frame from the stream on every bus (seen by a
listener on each bus); the emulated arm's own periods from then to zero current on every
motor (its C610s' timeout applied in the period it times out, also when its thread was late:
``EmulatedArm.zero_since``); and whether the run log reads back with a ``stop`` event naming
the reason (after SIGKILL: whether it reads back at all; a killed process writes no stop).
The goal's measure is the first (≤ 3 ticks); where a bus refused sends, the second: that
bus's C610s time out while the stream goes on sending the zero until the bus takes it; after
SIGKILL, the emulated C610s' own zeroing from the kill (≤ their 3 periods + the period the
kill may come after the last command). A fault the run rode through
("done": a drop or a delay shorter than ``stream.feedback_timeout_s``, garbage, error frames)
is counted as such, its zero measured from the end of the move.

It prints a table and writes it to ``--out``.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import can
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cdmtool.config import load_config  # noqa: E402
from cdmtool.drives.busmap import BusMap  # noqa: E402
from cdmtool.drives.c610 import FEEDBACK_BASE  # noqa: E402
from cdmtool.drives.emulator import DEFAULT_COMMAND_TIMEOUT_TICKS  # noqa: E402
from cdmtool.drives.link import ArmLink  # noqa: E402
from cdmtool.drives.tension import TENSION_BASE, encode_tensions  # noqa: E402
from cdmtool.errors import BusError, SafetyStop  # noqa: E402
from cdmtool.planning.convolution import convolution_profile  # noqa: E402
from cdmtool.runlog.reader import read_run_log  # noqa: E402
from cdmtool.runtime.emulated import emulated_arm  # noqa: E402
from cdmtool.runtime.stream import stream_run  # noqa: E402

KINDS = ("drop", "delay", "garbage", "error", "spike", "silent", "emulator", "bus", "sigkill")
CONFIG_PATH = ROOT / "configs" / "emulated-arm.toml"
PERIOD = 1e-3
DISPLACEMENTS = (0.2, -0.1, -0.1, 0.2, -0.1, -0.1, 0.2, -0.1, -0.1, 0.2, -0.1, -0.1)
#: what every run must meet: ticks from the stream's decision to stop to zero current on
#: every bus (the host's zero, or for a bus that refused it the emulated C610s' own timeout)
GOAL_TICKS = 3
#: after SIGKILL nothing but the C610s stops the motors: the emulated ones' rule (3 periods
#: without a command), counted from the kill, which comes up to a period after the last command
SIGKILL_GOAL_PERIODS = DEFAULT_COMMAND_TIMEOUT_TICKS + 1


@dataclasses.dataclass
class Outcome:
    kind: str
    detail: str
    stop: str
    ticks_to_zero: float
    log_ok: bool
    #: ticks to a zero command frame from the host on every bus (inf: not on every bus)
    host_ticks: float = math.nan
    #: the emulated arm's periods to zero current on every motor
    motor_periods: float = math.nan

    @property
    def goal(self) -> float:
        return SIGKILL_GOAL_PERIODS if self.kind == "sigkill" else GOAL_TICKS

    @property
    def met(self) -> bool:
        return self.ticks_to_zero <= self.goal


class PeriodClock:
    """The emulated arm's periods on the wall clock, from each of its ticks' due time and
    period index (recorded by wrapping its ``tick``). Between two ticks the periods are due
    a period apart; a loop held up longer than its catch-up drops periods, so an instant's
    period is counted from the last tick due before it."""

    def __init__(self, emulator) -> None:
        self.emulator = emulator
        self.ticks: collections.deque = collections.deque(maxlen=100_000)
        original = emulator.tick

        def tick(catch_up: int = 0, period: float = PERIOD, due: float | None = None):
            if due is not None:
                self.ticks.append((due, emulator.stats.ticks + catch_up))
            original(catch_up=catch_up, period=period, due=due)
        emulator.tick = tick

    def periods_to_zero(self, since_wall: float) -> float:
        """The emulated arm's periods from the one running at wall time ``since_wall`` to the
        first since which every motor's current is zero (``EmulatedArm.zero_since``: the
        C610s' timeout applied in the period it times out, even in a late tick's catch-up)."""
        zero = self.emulator.zero_since
        ticks = list(self.ticks)
        if zero < 0 or not ticks:
            return math.inf
        before = [t for t in ticks if t[0] <= since_wall]
        due, index = before[-1] if before else ticks[0]
        # 0: every motor was at zero already (at rest after the move, or timed out first)
        return max(0.0, float(zero - (index + math.floor((since_wall - due) / PERIOD))))


def _config():
    config = load_config(CONFIG_PATH)
    stream = dataclasses.replace(config.stream, tare_s=0.1, settle_s=0.1, phase_probe_s=0.05,
                                 listen_s=0.05)
    return dataclasses.replace(config, stream=stream)


def _copy(msg: can.Message) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       data=bytes(msg.data), timestamp=msg.timestamp, channel=msg.channel)


class Injector:
    """One fault, armed by the stream's ``tick_hook`` at tick ``at``."""

    def __init__(self, kind: str, rng: np.random.Generator, arm, link: ArmLink, n_buses: int):
        self.kind, self.rng, self.arm, self.link = kind, rng, arm, link
        self.bus = int(rng.integers(n_buses))
        self.length_s = float(rng.uniform(0.005, 0.4))
        self.count = int(rng.integers(1, 51))
        self.motor = int(rng.integers(1, 5))
        self.started: float | None = None
        self.detail = ""
        self._other: can.BusABC | None = None

    def fire(self) -> None:
        kind, rng, emulator = self.kind, self.rng, self.arm.emulator
        self.started = time.monotonic()
        if kind in ("drop", "delay", "silent", "spike"):
            target = emulator.buses[self.bus]
            original = target.send
            held: list[can.Message] = []
            end = self.started + (math.inf if kind == "silent" else self.length_s)
            feedback = FEEDBACK_BASE + self.motor
            spiked = [False]

            def send(msg, timeout=None):
                now = time.monotonic()
                if kind == "spike":
                    if not spiked[0] and msg.arbitration_id >= TENSION_BASE:
                        spiked[0] = True
                        msg = _copy(msg)
                        msg.data = bytearray(encode_tensions([600.0] * 4))
                    return original(msg, timeout)
                if now >= end:
                    while held:
                        original(held.pop(0), timeout)
                    return original(msg, timeout)
                if kind == "silent" and msg.arbitration_id != feedback:
                    return original(msg, timeout)
                if kind == "delay":
                    held.append(_copy(msg))
                return None
            target.send = send
            self.detail = {"drop": f"bus {self.bus} {self.length_s * 1e3:.0f} ms",
                           "delay": f"bus {self.bus} {self.length_s * 1e3:.0f} ms",
                           "silent": f"bus {self.bus} ESC {self.motor}",
                           "spike": f"bus {self.bus}"}[kind]
        elif kind in ("garbage", "error"):
            other = can.Bus(interface="virtual", channel=self.arm.buses[self.bus].channel_id)
            self._other = other
            for _ in range(self.count):
                if kind == "error":
                    other.send(can.Message(is_error_frame=True, data=bytes(8)))
                    continue
                dlc = int(rng.integers(0, 9))
                ident = int(rng.choice([0x200, 0x1FF])) if rng.random() < 0.05 else \
                    int(rng.integers(0, 0x800))
                other.send(can.Message(arbitration_id=ident, is_extended_id=False,
                                       data=bytes(rng.integers(0, 256, dlc).tolist())))
            self.detail = f"bus {self.bus} {self.count} frames"
        elif kind == "emulator":
            def dead(*args, **kwargs):
                raise SystemExit
            emulator.tick = dead
            self.detail = "thread ended"
        elif kind == "bus":
            target = self.link.buses[self.bus]
            original = target.send
            end = self.started + self.length_s * 0.25

            def refuse(msg, timeout=None):
                if time.monotonic() < end:
                    raise can.CanOperationError("bench: bus error")
                return original(msg, timeout)
            target.send = refuse
            self.detail = f"bus {self.bus} {self.length_s * 250:.0f} ms"

    def close(self) -> None:
        if self._other is not None:
            self._other.shutdown()


def _in_process_run(kind: str, rng: np.random.Generator, config, profile, busmap,
                    folder: Path, index: int) -> Outcome:
    log = folder / f"run{index:03d}.mcap"
    with emulated_arm(config, busmap, on_command_loss="zero",
                      seed=int(rng.integers(1 << 30))) as arm:
        clock = PeriodClock(arm.emulator)
        listeners = [can.Bus(interface="virtual", channel=b.channel_id) for b in arm.buses]
        link = ArmLink(arm.buses, busmap)
        injector = Injector(kind, rng, arm, link, busmap.n_buses)
        n_ticks = profile.n_samples + 2 * round(config.stream.settle_s / PERIOD)
        at = int(rng.integers(0, n_ticks))
        last = [0.0, 0.0]

        def hook(k: int) -> None:
            last[0], last[1] = time.monotonic(), time.time()
            if k == at:
                injector.fire()
        # the stop's decision: the first zero command after the last current command (the
        # loop's safe stop, or the watchdog's own)
        sends: list[tuple[str, float]] = []   # (which send, its wall-clock time)
        for name in ("send_currents", "send_zero"):
            def spy(*args, _name=name, _f=getattr(link, name), **kwargs):
                sends.append((_name, time.time()))
                return _f(*args, **kwargs)
            setattr(link, name, spy)
        stop = "done"
        try:
            stream_run(profile, config, link, log_path=log, realtime=False,
                       settings=config.stream, tick_hook=hook)
        except (SafetyStop, BusError) as e:
            stop = str(e)
        except BaseException as e:  # noqa: BLE001 (a bench: every outcome is counted)
            stop = f"{type(e).__name__}: {e}"
        wall_ended = time.time()
        time.sleep(0.02)
        injector.close()
        frames = []
        for b, listener in enumerate(listeners):
            while (msg := listener.recv(0)) is not None:
                frames.append((b, msg))
            listener.shutdown()
    last_current = max((i for i, (name, _) in enumerate(sends) if name == "send_currents"),
                       default=-1)
    stops = [w for name, w in sends[last_current + 1:] if name == "send_zero"]
    wall_detected = stops[0] if stops else wall_ended
    if injector.started is None:
        injector.detail = "not fired: the run stopped first"
    # the host's zero: a zero command frame on every bus after the stopping tick began
    first: dict[int, float] = {}
    for b, msg in frames:
        if msg.arbitration_id in (0x200, 0x1FF) and not any(msg.data) and b not in first \
                and msg.timestamp >= wall_detected:
            first[b] = msg.timestamp
    host = (max(first.values()) - wall_detected) / PERIOD \
        if len(first) == busmap.n_buses else math.inf
    motors = clock.periods_to_zero(wall_detected)
    # the host's zero on every bus; for a bus that refuses sends, zero current at every motor:
    # the refusing bus's C610s time out (the host's zero reaches them only when it recovers)
    # while the others hear the host's zero
    ticks = motors if kind == "bus" or not (math.isfinite(host) or kind == "emulator") \
        else host
    return Outcome(kind, injector.detail, stop, max(ticks, 0.0), _log_ok(log, stop),
                   max(host, 0.0), motors)


LOG_ERRORS: list[str] = []


def _log_ok(log: Path, stop: str, killed: bool = False) -> bool:
    try:
        run = read_run_log(log)
    except Exception as e:  # noqa: BLE001
        LOG_ERRORS.append(f"{log.name}: {type(e).__name__}: {e}"[:200])
        return False
    if killed:
        return True
    if not run.complete or not len(run.events):
        return False
    last = run.events.iloc[-1]
    reason = str(last["reason"])
    # a stop that raised its bus's error (the zero could not reach that bus) keeps the
    # run's own reason in the log
    return last["kind"] == "stop" and (reason == "done") == (stop == "done") and bool(reason)


def _sigkill_run(rng: np.random.Generator, config, move_csv: Path, folder: Path,
                 index: int) -> Outcome:
    """`cdmtool stream` in a child process against the emulated arm served from this one
    (socketcand), killed with SIGKILL mid-move; the emulated C610s' command-loss zeroing."""
    from cdmtool.cli.sim_serve import _plant
    from cdmtool.drives.emulator import EmulatedArm, tension_every_ticks
    from cdmtool.drives.socketcand import SocketcandServer

    busmap = BusMap(config.bus)
    server = SocketcandServer(tuple(config.bus.channels), 0)
    sim = dataclasses.replace(config.sim, on_command_loss="zero", delay_ticks=0)
    plant, _ = _plant(config.arm, sim, 0.0, 9.81, int(rng.integers(1 << 30)), None)
    emulator = EmulatedArm(plant, server.buses,
                           [busmap.bus_of(c) for c in range(1, 13)],
                           [busmap.esc_of(c) for c in range(1, 13)], on_command_loss="zero",
                           tension_every_ticks=tension_every_ticks(config.bus.tension_rate_hz))
    clock = PeriodClock(emulator)
    stop = threading.Event()
    thread = threading.Thread(target=emulator.run, args=(stop,), daemon=True)
    log = folder / f"run{index:03d}.mcap"
    server.start()
    thread.start()
    child = subprocess.Popen(
        [sys.executable, "-c", "from cdmtool.cli.main import main; main()", "--config",
         str(CONFIG_PATH), "stream", str(move_csv), "--interface", "cdmtool_socketcand",
         "--host", "127.0.0.1", "--port", str(server.port), "-o", str(log), "--no-realtime"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    outcome_stop, ticks = "killed (SIGKILL)", math.inf
    try:
        deadline = time.monotonic() + 60.0
        while child.poll() is None and not emulator.command.any() and \
                time.monotonic() < deadline:
            time.sleep(1e-3)
        if child.poll() is not None:
            outcome_stop = f"ended before the kill (exit {child.returncode}): " + \
                child.stderr.read().decode(errors="replace").strip().splitlines()[-1:][0] \
                if child.returncode else "ended before the kill"
        else:
            time.sleep(float(rng.uniform(0.0, 0.3)))
            killed = time.time()
            os.kill(child.pid, signal.SIGKILL)
            child.wait()
            time.sleep(0.05)
            ticks = clock.periods_to_zero(killed)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        child.stderr.close()
        stop.set()
        thread.join(2.0)
        server.close()
    # the log's writer is a process of its own, which outlives the stream: it finishes the
    # file when its pipe closes; give it a few seconds on a busy machine
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and not (log.exists() and log.stat().st_size):
        time.sleep(0.05)
    time.sleep(0.2)
    return Outcome("sigkill", "mid-move", outcome_stop, max(ticks, 0.0),
                   log.exists() and _log_ok(log, outcome_stop, killed=True),
                   motor_periods=max(ticks, 0.0))


def _reason_class(stop: str) -> str:
    if stop == "done":
        return "done"
    for key in ("feedback lost", "not received", "above arm.max_tension", "slack",
                "another host", "bus error", "send of", "watchdog", "killed", "pre-flight",
                "no answer", "ended before"):
        if key in stop:
            return key
    return stop[:40]


def report(outcomes: list[Outcome], runs: int, seed: int, seconds: float) -> str:
    lines = [f"# Fault campaign (bench/bench_faults.py --runs {runs} --seed {seed})", "",
             f"{len(outcomes)} runs in {seconds:.0f} s on this machine ({os.cpu_count()} cores, "
             f"load average {os.getloadavg()[0]:.1f} at the end). Ticks to zero (the goal's "
             "measure): from the stream's decision to stop to a zero command frame from the "
             "stream on every bus; where a bus refused sends, to zero current at every motor "
             "(that bus's emulated C610s time out; the stream goes on sending the zero until "
             "it recovers) and after SIGKILL, the emulated C610s' own zeroing, in their "
             "periods. Goal: ≤ "
             f"{GOAL_TICKS} ticks for every run (SIGKILL: ≤ {SIGKILL_GOAL_PERIODS} periods "
             "from the kill, the emulated C610s' rule of "
             f"{DEFAULT_COMMAND_TIMEOUT_TICKS} periods without a command, the kill coming up "
             "to a period after the last), and a readable log with the reason.", "",
             "The host's zero: the worst ticks to a zero command frame from the stream on "
             "every bus (a bus that refuses sends gets none while it does; SIGKILL: none "
             "sent).", "",
             "The emulated motors: the worst count of the emulated arm's own periods from "
             "the stop (SIGKILL: the kill) to zero current on every motor, its C610s' "
             "timeout applied in the period it times out (also in a late tick's catch-up: "
             "their timer does not wait for the emulator's thread); a host's zero counts in "
             "the period the emulator's thread received it.", "",
             "| fault | runs | stopped | rode through (done) | worst ticks to zero (the goal's "
             "measure) | worst ticks to the host's zero on every bus | worst emulated periods "
             f"to zero at the motors | within {GOAL_TICKS} ticks | logs readable with the reason "
             "| how they ended |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for kind in KINDS:
        mine = [o for o in outcomes if o.kind == kind]
        if not mine:
            continue
        classes = collections.Counter(_reason_class(o.stop) for o in mine)
        worst = max(o.ticks_to_zero for o in mine)
        within = sum(o.met for o in mine)
        host = [o.host_ticks for o in mine if not math.isnan(o.host_ticks)]
        host_text = "-" if not host else (f"{max(h for h in host if math.isfinite(h)):.1f}"
                                          if any(map(math.isfinite, host)) else "none") + (
            f" ({sum(not math.isfinite(h) for h in host)} runs without)"
            if not all(map(math.isfinite, host)) else "")
        motors = [o.motor_periods for o in mine if not math.isnan(o.motor_periods)]
        motor_text = f"{max(motors):.0f}" if motors else "-"
        lines.append(f"| {kind} | {len(mine)} | {sum(o.stop != 'done' for o in mine)} | "
                     f"{sum(o.stop == 'done' for o in mine)} | {worst:.1f} | {host_text} | "
                     f"{motor_text} | {within} | "
                     f"{sum(o.log_ok for o in mine)} | "
                     + ", ".join(f"{k} {v}" for k, v in classes.most_common()) + " |")
    worst = max((o.ticks_to_zero for o in outcomes), default=0.0)
    lines += ["", f"Worst ticks to zero over all runs: {worst:.1f}; runs within {GOAL_TICKS} "
              f"ticks (SIGKILL: {SIGKILL_GOAL_PERIODS} periods): "
              f"{sum(o.met for o in outcomes)} of "
              f"{len(outcomes)}; logs readable with the reason: "
              f"{sum(o.log_ok for o in outcomes)} of {len(outcomes)}."]
    bad = [o for o in outcomes if not o.met or not o.log_ok]
    if bad:
        lines += ["", "Runs that missed a goal:", ""]
        lines += [f"- {o.kind} ({o.detail}): {o.ticks_to_zero:.1f} ticks, log "
                  f"{'ok' if o.log_ok else 'NOT readable with the reason'}; {o.stop[:160]}"
                  for o in bad[:20]]
    if LOG_ERRORS:
        lines += ["", "Logs that did not read back:", ""] + [f"- {e}" for e in LOG_ERRORS[:10]]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--seed", type=int, default=16)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "RESULTS-faults.md")
    parser.add_argument("--kinds", default=",".join(KINDS),
                        help="the faults to draw from, comma-separated (default: all)")
    args = parser.parse_args()
    kinds = [k for k in args.kinds.split(",") if k]
    unknown = sorted(set(kinds) - set(KINDS))
    if unknown:
        parser.error(f"unknown fault kinds: {', '.join(unknown)}")
    rng = np.random.default_rng(args.seed)
    config = _config()
    busmap = BusMap(config.bus)
    profile = convolution_profile(np.array(DISPLACEMENTS), config.planner.limits, 1000.0,
                                  "phase", None)
    started = time.monotonic()
    outcomes: list[Outcome] = []
    with tempfile.TemporaryDirectory(prefix="cdmtool-faults-") as tmp:
        folder = Path(tmp)
        move_csv = folder / "move.csv"
        from cdmtool.io.profiles import profile_metadata, write_profile

        write_profile(profile, move_csv, profile_metadata(profile, config.planner.limits))
        for i in range(args.runs):
            kind = kinds[int(rng.integers(len(kinds)))]
            if kind == "sigkill":
                outcome = _sigkill_run(rng, config, move_csv, folder, i)
            else:
                outcome = _in_process_run(kind, rng, config, profile, busmap, folder, i)
            outcomes.append(outcome)
            print(f"{i + 1:3d}/{args.runs} {kind:8s} {outcome.detail:22s} "
                  f"{outcome.ticks_to_zero:6.1f} ticks  log {'ok' if outcome.log_ok else 'BAD'}"
                  f"  {outcome.stop[:90]}", flush=True)
    text = report(outcomes, args.runs, args.seed, time.monotonic() - started)
    print()
    print(text)
    args.out.write_text(text)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
