"""The emulated arm for ``cdmtool stream``, two ways.

* :func:`served_arm` (:func:`starting_arm` to prepare while it starts): ``cdmtool sim serve``
  in a child process, reached over python-can's
  socketcand interface exactly as another process or tool would — what ``stream --sim`` uses
  (measured in bench/bench_stream.py: the loop then shares no interpreter lock with the
  emulator, and the emulator runs at its own priority).
* :func:`emulated_arm`: :class:`~cdmtool.drives.emulator.EmulatedArm` in this process on
  python-can ``virtual`` buses, ticking in a thread, with the host's end of every bus: what the
  safety tests drive ``stream_run`` through (their faults are injected into these buses). The
  channel names are unique to each call, so that two arms in one process never share a bus.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import os
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING

from cdmtool import interrupts
from cdmtool.errors import BusError
from cdmtool.model.parameters import GRAVITY_M_S2

if TYPE_CHECKING:  # imported where they are used: the child starts before python-can loads
    import can
    import numpy as np

    from cdmtool.config import Config
    from cdmtool.drives.busmap import BusMap
    from cdmtool.drives.emulator import EmulatedArm
    from cdmtool.runtime.plant import SimulatedArm

_COUNTER = itertools.count()


@dataclasses.dataclass
class EmulatedBuses:
    """The host's buses (bus 0 first) and the emulated arm behind them."""

    buses: list[can.BusABC]
    emulator: EmulatedArm
    plant: SimulatedArm
    thread: threading.Thread


@contextlib.contextmanager
def emulated_arm(config: Config, busmap: BusMap, *, load_g: float = 0.0,
                 gravity: float = GRAVITY_M_S2, seed: int = 0, from_joints: np.ndarray | None = None,
                 on_command_loss: str | None = None, period: float = 1e-3
                 ) -> Iterator[EmulatedBuses]:
    """The emulated arm ticking in real time in a thread; yields the host's buses. On exit the
    emulator stops and every bus is shut down."""
    import can

    from cdmtool.drives.buses import shutdown_buses
    from cdmtool.drives.emulator import EmulatedArm, tension_every_ticks
    from cdmtool.model.poses import holding_slider_positions
    from cdmtool.runtime.plant import SimulatedArm

    plant = SimulatedArm(config.arm, config.sim, period, load_g=load_g, gravity=gravity,
                         seed=seed)
    plant.reset(None if from_joints is None else
                holding_slider_positions(config.arm, from_joints, gravity=gravity))
    tag = f"cdmtool-{os.getpid()}-{next(_COUNTER)}"
    channels = [f"{tag}-{name}" for name in busmap.channels]
    # the arm's end keeps the stamps its frames carry (when due, a C610's timer): a virtual
    # bus otherwise restamps a frame when it is sent, and a late tick's catch-up frames,
    # sent at once, would reach the host a gap and then no time apart, which the unwrapper
    # reads as the rotor turning for the whole gap at the speed each frame reports
    arm_side = [can.Bus(channel=c, interface="virtual", preserve_timestamps=True)
                for c in channels]
    host_side: list[can.BusABC] = []
    stop = threading.Event()
    thread = None
    try:
        host_side = [can.Bus(channel=c, interface="virtual") for c in channels]
        cable_bus = [busmap.bus_of(c) for c in range(1, busmap.n_cables + 1)]
        cable_esc = [busmap.esc_of(c) for c in range(1, busmap.n_cables + 1)]
        emulator = EmulatedArm(plant, arm_side, cable_bus, cable_esc,
                               on_command_loss=on_command_loss or config.sim.on_command_loss,
                               tension_every_ticks=tension_every_ticks(
                                   config.bus.tension_rate_hz))
        thread = threading.Thread(target=emulator.run, args=(stop, period),
                                  name="cdmtool-emulated-arm", daemon=True)
        thread.start()
        yield EmulatedBuses(host_side, emulator, plant, thread)
    finally:
        stop.set()
        if thread is not None:
            thread.join(2.0)
        shutdown_buses(host_side)
        shutdown_buses(arm_side)


#: how long ``served_arm`` waits for ``sim serve`` to listen (s)
SERVE_START_TIMEOUT_S = 30.0


@dataclasses.dataclass
class ServedArm:
    """``cdmtool sim serve`` running in a child process: where to connect."""

    host: str
    port: int
    process: subprocess.Popen
    lines: list[str]


class StartingArm:
    """``cdmtool sim serve`` started in a child process and not yet waited for: the caller
    does its own preparation meanwhile (the child's start-up, about a second, overlaps it),
    then :meth:`listening` waits for the child's port."""

    def __init__(self, process: subprocess.Popen, timeout_s: float):
        self.process = process
        self.lines: list[str] = []
        self._found: list[int] = []
        self._done = threading.Event()
        self._timeout_s = timeout_s
        self._started = time.monotonic()
        #: :meth:`listening` found it listening
        self.served = False
        threading.Thread(target=self._read, name="sim-serve-stderr", daemon=True).start()

    def _read(self) -> None:
        for line in self.process.stderr:
            self.lines.append(line.rstrip("\n"))
            match = _LISTENING.search(line)
            if match and not self._found:
                self._found.append(int(match[1]))
                self._done.set()
        self._done.set()

    def ended(self) -> bool:
        """The child has ended (it could not start)."""
        return self.process.poll() is not None

    def listening(self) -> ServedArm:
        """Wait (within the timeout, counted from the child's start) for the child's
        ``listening on 127.0.0.1:PORT`` line; BusError if it ends or does not listen."""
        end = self._started + self._timeout_s
        try:
            while not self._done.is_set() and time.monotonic() < end:
                interrupts.wait(0.05)   # a stop signal meanwhile ends the wait
        except interrupts.Interrupted:
            self.process.kill()   # not serving yet: nothing of its own to end, no start-up
            raise
        if not self._done.is_set() or not self._found:
            self.process.kill()
            lines = self.lines
            last = next((x for x in reversed(lines) if x.startswith("error: ")), None) or \
                next((x for x in reversed(lines) if x.strip()), "no output")
            if self.process.wait() != -9:   # it ended by itself: its own error, not a timeout
                raise BusError(f"the emulated arm (sim serve) could not start: "
                               f"{last.removeprefix('error: ')}")
            raise BusError(f"the emulated arm (sim serve) did not start within "
                           f"{self._timeout_s:g} s: {last}")
        self.served = True
        return ServedArm("127.0.0.1", self._found[0], self.process, self.lines)


@contextlib.contextmanager
def starting_arm(*, config_path: str | None = None, load_g: float = 0.0, gravity: float = GRAVITY_M_S2,
                 seed: int = 0, from_joints_deg: Sequence[float] | None = None,
                 timeout_s: float = SERVE_START_TIMEOUT_S, reset_on_connect: bool = False
                 ) -> Iterator[StartingArm]:
    """The emulated arm in a process of its own (``cdmtool sim serve`` on a free port of
    127.0.0.1, the config's bus map): no interpreter lock shared with the caller's loop.
    Yields as soon as the child is started (see :class:`StartingArm`).

    The child is in a session of its own, so that a terminal's Ctrl-C reaches only the caller
    (whose safe stop must still reach the emulated motors); it stops when its standard input
    closes — when the caller ends, however it ends — or on exit from this block.
    ``reset_on_connect``: ``sim serve --reset-on-connect``."""
    args = [sys.executable, "-c", "from cdmtool.cli.main import main; main()"]
    if config_path:
        args += ["--config", str(config_path)]
    args += ["sim", "serve", "--port", "0", "--until-stdin-closes", "--load-g", repr(load_g),
             "--gravity", repr(gravity), "--seed", str(seed)]
    if from_joints_deg is not None:
        args += ["--from-joints", *(repr(float(q)) for q in from_joints_deg)]
    if reset_on_connect:
        args.append("--reset-on-connect")
    try:
        process = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.PIPE, text=True, start_new_session=True)
    except OSError as e:
        raise BusError(f"cannot start the emulated arm (sim serve): {e.strerror or e}") from None
    starting = StartingArm(process, timeout_s)
    try:
        yield starting
    except BaseException:
        if not starting.served:   # not serving yet (a bad move, Ctrl-C while it starts):
            process.kill()        # nothing of its own to end; don't wait out its start-up
        raise
    finally:
        with contextlib.suppress(OSError):
            process.stdin.close()
        try:
            process.wait(5.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        with contextlib.suppress(OSError):
            process.stderr.close()


@contextlib.contextmanager
def served_arm(**kw) -> Iterator[ServedArm]:
    """:func:`starting_arm` (same arguments), waited for: yields once the child listens."""
    with starting_arm(**kw) as starting:
        yield starting.listening()


_LISTENING = re.compile(r"listening on 127\.0\.0\.1:(\d+)")
