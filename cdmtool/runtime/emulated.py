"""The emulated arm in this process: :class:`~cdmtool.drives.emulator.EmulatedArm` on python-can
``virtual`` buses, ticking in a thread of its own, with the host's end of every bus.

``cdmtool stream --sim`` uses it (the built-in default that needs no hardware and nothing else
running); the tests drive ``stream`` through it. The buses' channel names are unique to each
call, so that two emulated arms in one process never share a bus.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import os
import threading
from collections.abc import Iterator

import can
import numpy as np

from cdmtool.drives.busmap import BusMap
from cdmtool.drives.buses import shutdown_buses
from cdmtool.drives.emulator import EmulatedArm
from cdmtool.io.config import Config
from cdmtool.model.poses import holding_slider_positions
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
                 gravity: float = 9.81, seed: int = 0, from_joints: np.ndarray | None = None,
                 on_command_loss: str | None = None, period: float = 1e-3
                 ) -> Iterator[EmulatedBuses]:
    """The emulated arm ticking in real time in a thread; yields the host's buses. On exit the
    emulator stops and every bus is shut down."""
    plant = SimulatedArm(config.arm, config.sim, period, load_g=load_g, gravity=gravity,
                         seed=seed)
    plant.reset(None if from_joints is None else
                holding_slider_positions(config.arm, from_joints, gravity=gravity))
    tag = f"cdmtool-{os.getpid()}-{next(_COUNTER)}"
    channels = [f"{tag}-{name}" for name in busmap.channels]
    arm_side = [can.Bus(channel=c, interface="virtual") for c in channels]
    host_side: list[can.BusABC] = []
    stop = threading.Event()
    thread = None
    try:
        host_side = [can.Bus(channel=c, interface="virtual") for c in channels]
        cable_bus = [busmap.bus_of(c) for c in range(1, busmap.n_cables + 1)]
        cable_esc = [busmap.esc_of(c) for c in range(1, busmap.n_cables + 1)]
        emulator = EmulatedArm(plant, arm_side, cable_bus, cable_esc,
                               on_command_loss=on_command_loss or config.sim.on_command_loss)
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
