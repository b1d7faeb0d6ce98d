"""``cdmtool sim serve``: the emulated arm on a socketcand server, for other processes.

Registered into the ``sim`` group at the end of :mod:`cdmtool.cli.sim`. Imports stay light at
module level: the plant, python-can and the server load when the command runs.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import click
import numpy as np

from cdmtool import interrupts
from cdmtool.cli.common import OnceOnlyCommand, note, pass_app
from cdmtool.cli.options import gravity_option, joints_option, radians

DEFAULT_PORT = 29536  # cdmtool.drives.socketcand.DEFAULT_PORT (a test checks they agree)
DEFAULT_COMMAND_TIMEOUT_MS = 3  # cdmtool.drives.emulator.DEFAULT_COMMAND_TIMEOUT_TICKS at 1 kHz
OPTION_NAMES = {"load": "--load-g", "gravity": "--gravity"}
#: SCHED_FIFO priorities of the emulator's and the server's threads: below `cdmtool stream`'s
#: loop (10), so that on one machine the host's loop wins
EMULATOR_PRIORITY = 5
SERVER_PRIORITY = 4
SWITCH_INTERVAL_S = 5e-4


def _cables(cable_bus: list[int], bus: int) -> str:
    cables = [c + 1 for c, b in enumerate(cable_bus) if b == bus]
    if cables == list(range(cables[0], cables[-1] + 1)):
        return f"cables {cables[0]:02d}–{cables[-1]:02d}"
    return "cables " + ", ".join(f"{c:02d}" for c in cables)


def listening_lines(port: int, channels: tuple[str, ...], cable_bus: list[int]) -> list[str]:
    """What `sim serve` says when it is ready: where it listens, the channels, how to connect."""
    chans = ", ".join(f"{name} ({_cables(cable_bus, b)})" for b, name in enumerate(channels))
    kwargs = f"--bus-kwargs host=127.0.0.1 port={port}"
    return [
        f"listening on 127.0.0.1:{port} (loopback only): socketcand channels {chans}",
        (f"connect with python-can's socketcand interface, host=127.0.0.1 port={port} "
         f"channel={'|'.join(channels)}, e.g."),
        f"  cdmtool stream PROFILE.csv --interface socketcand --host 127.0.0.1 --port {port}",
        f"  python -m can.logger -i socketcand -c {channels[0]} {kwargs}",
        f"  python -m can.viewer -i socketcand -c {channels[0]} {kwargs}",
        "Ctrl-C or SIGTERM stops it.",
    ]


def summary_lines(seconds: float, emulator: dict[str, int], server: dict[str, int]) -> list[str]:
    """What `sim serve` prints when it stops: frame counts and overruns."""
    e, s = emulator, server
    return [
        (f"served {seconds:.3f} s: {e['ticks']} ticks, {e['overruns']} overruns "
         f"({e['skipped_ticks']} deadlines skipped; its worst tick "
         f"{e['worst_late_ms']:.1f} ms late"
         + (f"; {e['unlived_periods']} periods past the catch-up not lived by the plant, its "
            "frames' clock behind the wall clock by them" if e.get("unlived_periods")
            else "") + ")"),
        (f"emulated arm: {e['frames_sent']} frames sent, {e['frames_received']} received "
         f"({e['commands_received']} commands, {e['frames_unknown']} unknown), "
         f"{e['command_losses']} motor-ticks without a command"),
        (f"server: {s['clients_connected']} clients, {s['frames_to_clients']} frames to "
         f"clients, {s['frames_from_clients']} from clients, {s['bad_commands']} bad commands, "
         f"{s['refused_clients']} refused, {s['dropped_clients']} dropped for not reading"),
    ]


@click.command("serve", cls=OnceOnlyCommand)
@click.option("--port", type=int, default=DEFAULT_PORT, show_default=True, metavar="PORT",
              help="TCP port on 127.0.0.1 (0: any free port, printed when it listens).")
@click.option("--load-g", type=float, default=0.0, show_default=True, metavar="GRAMS",
              help="Mass hung at the end point from the start [g].")
@gravity_option
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the simulated tension sensors' noise.")
@click.option("--on-command-loss", type=click.Choice(["keep", "zero"]), default=None,
              help="What a C610 does when its commands stop: keep the last current (the "
                   "unsafe case, so the host's watchdog is what is tested) or zero it "
                   "(default: the config's sim.on_command_loss).")
@click.option("--command-timeout-ms", type=int, default=DEFAULT_COMMAND_TIMEOUT_MS,
              show_default=True, metavar="MS",
              help="A motor that has heard no command for this long has lost its commands "
                   "(with --on-command-loss zero it then zeroes its current).")
@joints_option("--from-joints", help="The pose the arm starts from (degrees; default "
               "straight): the sliders hold it unloaded, then the load hangs on them.")
@click.option("--reset-on-connect", is_flag=True,
              help="A client that connects while no other is finds the arm reset: at rest in "
                   "its start pose (straight, or --from-joints), every current zero, as if "
                   "just powered (default: as the last client left it).")
@click.option("--until-stdin-closes", is_flag=True,
              help="Also stop (as on SIGTERM) when standard input reaches its end: for a "
                   "parent process that runs it (`stream --sim`), so that it never outlives "
                   "that process.")
@pass_app
def serve_command(app, port: int, load_g: float, gravity: float, seed: int,
                  on_command_loss: str | None, command_timeout_ms: int, from_joints,
                  reset_on_connect: bool, until_stdin_closes: bool) -> None:
    """Serve the emulated arm on the real C610 protocol to other processes (socketcand).

    12 emulated C610s (feedback 0x201… at 1 kHz per motor, current commands 0x200/0x1FF) and
    the tension sensors (0x301–0x303), driven by the simulated arm of `sim run`, on one
    socketcand channel per bus of the config's bus map (default can0, can1, can2: cable c
    on bus (c−1)//4, ESC ID (c−1)%4+1).
    python-can's socketcand interface is the client: `cdmtool stream`, `python -m
    can.logger`, `python -m can.viewer` connect to it as to hardware, several at once. It
    listens on 127.0.0.1 only, runs until Ctrl-C or SIGTERM and then prints the frame counts
    and overruns. When a client connects it says the arm's state (joints, motor speeds and
    currents); with --reset-on-connect the arm is first reset to its start. When commands
    stop with the motors' currents kept (--on-command-loss keep), it says so. A command that
    arrives before the next period begins acts sim.delay_ticks periods later, as in `sim
    run`; one that arrives after it waits one period more (a host late with its command).

    Exit codes: 130 on Ctrl-C or SIGTERM (its normal end), 3 for a bad value, 7 when the port
    is in use (before anything starts).

    \b
    Examples:
      cdmtool sim serve
      cdmtool sim serve --port 29600 --load-g 100 --on-command-loss zero
      cdmtool sim serve --from-joints 0 20 0 0 0 15 0 0 --seed 3
      cdmtool sim serve --reset-on-connect
    """
    import dataclasses

    from cdmtool.cli.common import named_as_options
    from cdmtool.drives.busmap import BusMap
    from cdmtool.drives.emulator import EmulatedArm, tension_every_ticks
    from cdmtool.drives.socketcand import SocketcandServer
    from cdmtool.errors import InputError
    from cdmtool.params import check_integer, check_nonnegative

    with named_as_options(OPTION_NAMES):
        check_nonnegative("load", load_g, "g")
        check_nonnegative("gravity", gravity, "m/s²")
    if not 0 <= port <= 65535:
        raise InputError(f"--port must be 0–65535 (got {port})")
    check_integer("--seed", seed, minimum=0)
    check_integer("--command-timeout-ms", command_timeout_ms, minimum=1)
    config = app.config
    mode = on_command_loss or config.sim.on_command_loss
    # the buses add no period: a command computed from one period's feedback and received
    # before the next period's drain acts in it, as `sim run` steps (delay 0), then the
    # config's sim.delay_ticks; a host late with it adds one (measured: issue 17)
    sim = dataclasses.replace(config.sim, on_command_loss=mode)
    if until_stdin_closes:
        _stop_at_end_of_stdin()
    busmap = BusMap(config.bus)
    # in use: exit 7, nothing started
    server = SocketcandServer(tuple(config.bus.channels), port)
    try:
        plant, start = _plant(config.arm, sim, load_g, gravity, seed, from_joints)
        cable_bus = [busmap.bus_of(c) for c in range(1, busmap.n_cables + 1)]
        cable_esc = [busmap.esc_of(c) for c in range(1, busmap.n_cables + 1)]
        emulator = EmulatedArm(plant, server.buses, cable_bus, cable_esc,
                               on_command_loss=mode, command_timeout_ticks=command_timeout_ms,
                               tension_every_ticks=tension_every_ticks(
                                   config.bus.tension_rate_hz))
        if reset_on_connect:
            def reset(connected: int) -> None:   # the first of a client's buses
                if connected == 1:
                    emulator.request_reset(start)
            server.on_connect = reset
        try:
            _serve(server, emulator, cable_bus, mode, load_g, reset_on_connect)
        except interrupts.Interrupted as stop:
            # Ctrl-C or SIGTERM is how the emulated arm is stopped: exit 130, and no "error:"
            note(f"sim serve: stopped by {stop.signal_name}")
            raise click.exceptions.Exit(130) from None
    finally:
        server.close()


def _stop_at_end_of_stdin() -> None:
    """A thread that reads standard input to its end, then notes SIGTERM, as if it had come
    (the main thread acts on it: :mod:`cdmtool.interrupts`)."""
    import os
    import signal

    from cdmtool import interrupts

    def watch() -> None:
        # the raw descriptor, not sys.stdin: a daemon thread blocked inside the buffered
        # reader holds its lock, and the interpreter then cannot exit (a fatal error at
        # shutdown, after waiting for the parent to close the pipe)
        try:
            while os.read(0, 4096):
                pass
        except OSError:
            pass
        interrupts.NOTE.note(signal.SIGTERM)

    threading.Thread(target=watch, name="stdin-watch", daemon=True).start()


def _plant(arm, sim, load_g: float, gravity: float, seed: int, from_joints):
    """The simulated arm at rest: straight with the sliders at 0, or holding ``from_joints``;
    and those slider positions (None: 0), the start a reset returns to."""
    from cdmtool.runtime.plant import SimulatedArm

    from cdmtool.model.parameters import N_CABLES
    from cdmtool.model.statics import check_load_held, static_equilibrium

    start, q = None, None
    if from_joints is not None:
        from cdmtool.model.kinematics import check_joints
        from cdmtool.model.poses import holding_slider_positions

        q = check_joints(radians(from_joints), arm)
        start = holding_slider_positions(arm, q, gravity=gravity)
    if load_g > 0.0:   # a load the arm cannot hold is the user's input, not a model failure
        x = np.zeros(N_CABLES) if start is None else start
        check_load_held(static_equilibrium(arm, x, load_g, gravity, q_start=q, strict=False),
                        arm, load_g, "nothing is served")
    plant = SimulatedArm(arm, sim, 1e-3, load_g=load_g, gravity=gravity, seed=seed)
    if start is not None:
        plant.reset(start)
    return plant, start


def state_line(emulator, reset: bool) -> str:
    """What `sim serve` says when a client connects: the arm's state now (the plant's truth,
    read from the emulator's thread's latest step)."""
    state = emulator.plant.state
    rpm = np.abs(emulator.plant.readings.rotor_rpm) / emulator.plant.arm.motor.gear_ratio
    amps = np.abs(emulator.command) / 1000.0
    moving = "moving" if rpm.max() >= 1.0 else "at rest"
    return (f"a client connected{' (the arm reset to its start)' if reset else ''}: the arm "
            f"{moving}, joints (" + " ".join(f"{np.degrees(q):.1f}" for q in state.joints)
            + f") deg, motors up to {rpm.max():.0f} rpm at the output, commanded currents up "
            f"to {amps.max():.2f} A")


def loss_line(emulator) -> str:
    """What `sim serve` says when commands stop reaching motors that keep a current
    (``--on-command-loss keep``; with ``zero`` they carry none after the timeout)."""
    rpm = np.abs(emulator.plant.readings.rotor_rpm) / emulator.plant.arm.motor.gear_ratio
    amps = np.abs(emulator.command) / 1000.0
    return (f"commands lost (no command for the --command-timeout-ms) and the motors KEEP "
            f"their last currents (--on-command-loss keep): up to {amps.max():.2f} A, "
            f"{rpm.max():.0f} rpm at the output; the arm moves until a host commands it "
            "(restart with --on-command-loss zero, or --reset-on-connect for the next client)")


def _serve(server, emulator, cable_bus: list[int], mode: str, load_g: float,
           reset_on_connect: bool = False) -> None:
    """Run the emulator at 1 kHz and the server until interrupted, then print the counts (and
    let the interrupt through: exit 130)."""
    import gc
    import sys

    from cdmtool import interrupts

    stop = threading.Event()
    failure: list[BaseException] = []
    notes: list[str] = []
    ready = threading.Event()

    def run() -> None:
        try:
            notes.extend(_realtime_thread(0, EMULATOR_PRIORITY, "emulated arm"))
            ready.set()
            emulator.run(stop)
        except Exception as e:  # noqa: BLE001 (the main thread re-raises it)
            failure.append(e)

    from cdmtool.runtime.realtime import keep_off_loop_core

    kept_off = keep_off_loop_core()   # before its threads start: they inherit it
    if kept_off:
        notes.append(f"sim serve {kept_off}")
    # what exists now is never scanned again: shorter collections on the tick. No full
    # collection first: it would scan every object (70 ms with numba loaded) before listening
    gc.freeze()
    # the server's thread hands the interpreter back within 0.5 ms (default 5 ms) when the
    # emulator's tick is due
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    thread = threading.Thread(target=run, name="emulated-arm", daemon=True)
    started = time.monotonic()
    try:
        server.start()
        notes.extend(_realtime_thread(server.thread_id, SERVER_PRIORITY, "socketcand server"))
        thread.start()
        ready.wait(5)
        note(f"sim serve: the emulated arm, 12 C610s at 1 kHz and the tension sensors; "
             f"load {load_g:g} g, on command loss {mode}")
        for line in listening_lines(server.port, server.channels, cable_bus):
            note(line)
        for line in notes:
            note(f"note: {line}")
        connected = 0
        losing = False
        while thread.is_alive() and server.running:
            interrupts.wait(0.2)   # Ctrl-C, SIGTERM, or the end of stdin: its normal end
            if server.stats.clients_connected > connected:
                connected = server.stats.clients_connected
                note(state_line(emulator, reset_on_connect and emulator.resets > 0))
            # commands lost while some motor carries a current: said once per loss
            keeping = emulator.keeping_lost_current
            if keeping and not losing:
                note(f"note: {loss_line(emulator)}")
            losing = keeping
    finally:
        stop.set()
        if thread.is_alive():
            thread.join(5)
        server.close()
        _print_summary(time.monotonic() - started, emulator, server)
    if failure:
        raise failure[0]
    if server.error is not None:
        raise server.error


def _realtime_thread(thread_id: int, priority: int, name: str) -> list[str]:
    """The thread ``thread_id`` (0: the calling one) to SCHED_FIFO ``priority`` where the OS
    allows; what could not be done. The emulator's and the server's threads share the
    interpreter lock, so both are raised (else the server, preempted while holding it, would
    hold up the emulator's tick). On this 2-core machine, beside a client at 1 kHz, the deadlines
    skipped in 10 s went from ~200–300 (normal priority) to ~100 (emulator only) to ~70."""
    import os

    if not hasattr(os, "sched_setscheduler"):
        return [f"this OS has no SCHED_FIFO: the {name} runs at normal priority"]
    try:
        os.sched_setscheduler(thread_id, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as e:
        return [(f"could not raise the {name}'s priority to SCHED_FIFO {priority} "
                 f"({e.strerror or e}); it runs at normal priority and may miss more "
                 "deadlines")]
    return []


def _print_summary(seconds: float, emulator, server) -> None:
    stats: Any = emulator.stats
    for line in summary_lines(seconds, stats.as_dict(), server.stats.as_dict()):
        click.echo(line)
