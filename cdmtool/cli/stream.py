"""``cdmtool stream``: a planned move on the RM2006/C610 motors over CAN, at 1 kHz, with the
impedance controller — or on the emulated arm (``--sim``), which needs no hardware."""

from __future__ import annotations

import contextlib
import math
import threading
from pathlib import Path
from typing import Any

import click
import numpy as np

from cdmtool.cli.common import (
    OnceOnlyCommand,
    emit_json,
    note,
    pass_app,
    stderr_is_terminal,
)
from cdmtool.cli.options import gravity_option, json_option
from cdmtool.cli.sim_run import move_options

#: the interfaces that take a server's --host and --port: python-can's and cdmtool's client
SOCKETCAND_INTERFACES = ("socketcand", "cdmtool_socketcand")

OPTION_NAMES = {"load": "--load-g", "seed": "--seed", "gravity": "--gravity",
                "desired tension": "--desired-tension", "from_joints": "--from-joints"}


def _split_channels(value: tuple[str, ...]) -> list[str] | None:
    """``--channel can0,can1 --channel can2`` → [can0, can1, can2]; blanks refused."""
    from cdmtool.errors import InputError

    if not value:
        return None
    channels = []
    for item in value:
        for part in item.split(","):
            name = part.strip()
            if not name:
                raise InputError(f"--channel {item!r}: an empty channel name")
            channels.append(name)
    return channels


def _check_options(sim: bool, load_g: float | None, seed: int | None, interface, channels,
                   bitrate, host, port, effective_interface) -> None:
    from cdmtool.errors import InputError

    if not sim:
        for name, value in (("--load-g", load_g), ("--seed", seed)):
            if value is not None:
                raise InputError(f"{name} applies only with --sim (it sets the emulated arm)")
    else:
        for name, value in (("--interface", interface), ("--channel", channels),
                            ("--bitrate", bitrate), ("--host", host), ("--port", port)):
            if value:
                raise InputError(f"{name} does not apply with --sim (the emulated arm is on "
                                 "buses of its own)")
    if (host is not None or port is not None) and not sim \
            and effective_interface not in SOCKETCAND_INTERFACES:
        raise InputError("--host and --port apply to a socketcand interface only (--interface "
                         "socketcand or cdmtool_socketcand)")
    if load_g is not None and (not math.isfinite(load_g) or load_g < 0):
        raise InputError(f"--load-g must be a finite mass ≥ 0 g (got {load_g:g})")
    if seed is not None and seed < 0:
        raise InputError(f"--seed must be ≥ 0 (got {seed})")


class _StatusLine:
    """The live line on stderr (at a terminal only): time left, the worst tracking error and
    the largest tension of the last 0.1 s. The loop only hands it the numbers; a thread of its
    own, started here before the loop (starting a thread takes the loop's core for a while),
    writes the line, so that no terminal I/O happens in the tick."""

    def __init__(self) -> None:
        self.shown = stderr_is_terminal()
        self.used = False
        self._latest: dict[str, Any] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if self.shown:
            self._thread = threading.Thread(target=self._show, name="cdmtool-status",
                                            daemon=True)
            self._thread.start()

    def __call__(self, status: dict[str, Any]) -> None:
        if self.shown:
            self._latest = status

    def _show(self) -> None:
        while not self._stop.wait(0.1):
            status, self._latest = self._latest, None
            if status is None:
                continue
            self.used = True
            click.echo(f"\rstream: {status['time_left_s']:6.2f} s left   |v − v_c| "
                       f"{status['max_velocity_error_mm_s']:.4f} mm/s   T max "
                       f"{status['max_tension_n']:7.2f} N ", nl=False, err=True)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
            self._thread = None
        if self.used:
            click.echo("", err=True)
            self.used = False


def _soft_stop_note(result, times: dict[str, float]) -> str:
    """How a soft stop ended: every cable brought to rest by the loop, or its last ticks
    unplayed (the loop held past their deadlines: the zero current stopped the rest)."""
    took = times["stop"] - times["stopping"]
    if not result.unplayed_end_ticks:
        return f"; every cable brought to rest first, in {took:.2f} s (the soft stop)"
    return (f"; every cable decelerated for {took:.2f} s (the soft stop), its last "
            f"{result.unplayed_end_ticks} ticks unplayed: the loop was held past them")


def _summary(app, result, impedance: bool, sim: bool, load_g: float, buses: str) -> dict:
    from cdmtool.analysis.tracking import error_bands, motion_phases

    phases = motion_phases(result.v_desired, result.a_desired, app.config.planner.limits)
    bands = error_bands(result.time, result.v_desired, result.v_command, result.v, phases,
                        result.compensation)
    out = result.summary(phases != 0)
    out.update({"judged_error": bands["judged_error"], "errors": bands["errors"],
                "cables": bands["cables"], "modules": bands["modules"],
                "impedance": impedance, "desired_tension_source": result.desired_source,
                "sim": sim, "load_g": load_g if sim else None, "buses": buses,
                "notes": list(result.notes),
                "events": [{"time_s": t, "kind": k, "reason": r} for t, k, r in result.events]})
    return out


def print_summary(summary: dict) -> None:
    from cdmtool.cli.band_tables import band_tables, bands_heading, other_error_table

    ticks = summary["ticks"]
    if ticks:
        click.echo(bands_heading(summary))
        click.echo(band_tables(summary))
        click.echo("")
        other = other_error_table(summary)
        if other:
            click.echo(other)
            click.echo("")
    misses = summary["deadline_misses"]
    held = (f"; {summary['held_misses']} of them woken late while waiting on time: the OS "
            "or the machine held the loop" if misses else "")
    click.echo(f"{ticks} ticks on {summary['buses']}; {misses} deadline misses of "
               f"{summary['deadlines']} ({summary['late_ticks']} late, "
               f"{summary['skipped_ticks']} skipped: "
               f"{100.0 * summary['deadline_miss_rate']:.2f} %{held}"
               + (f"; and the run's last {summary['unplayed_end_ticks']} held past, unplayed"
                  if summary.get("unplayed_end_ticks") else "") + "); "
               "tick compute median "
               f"{summary['compute_us_median']:.0f} µs, p99 {summary['compute_us_p99']:.0f} µs, "
               f"worst {summary['compute_us_worst']:.0f} µs; wake-up lateness p99 "
               f"{summary['late_us_p99']:.0f} µs")
    click.echo(f"while moving: max tracking error |v − v_c| "
               f"{summary['max_tracking_error_mm_s']:.4f} mm/s, max deviation from the plan "
               f"|v − v_d| {summary['max_deviation_mm_s']:.4f} mm/s; max tension "
               f"{summary['max_tension_n']:.2f} N, feedback frames lost in the loop "
               f"{summary['lost_frames']}, "
               + (f"crowded {summary['crowded_frames']} (see the note), "
                  if summary.get("crowded_frames") else "")
               + (f"motor-ticks without a new frame {summary['stale_feedback']}, "
                  if summary.get("stale_feedback") else "") +
               f"unknown frames {summary['unknown_frames']}, error frames "
               f"{summary['error_frames']}; impedance "
               f"{'on' if summary['impedance'] else 'off'}, F_d from "
               f"{summary['desired_tension_source']}"
               + ("; DRY RUN: zero current was sent" if summary["dry_run"] else ""))
    click.echo(f"log: {summary['log']}")


@click.command("stream", cls=OnceOnlyCommand)
@move_options("stream", "the tensions at rest before the move, measured after the pre-flight: "
              "with a load already hanging, a tare hides it")
@click.option("-o", "--log", "log", type=click.Path(), metavar="RUN.mcap",
              help="The run log to write (default logs/YYYYMMDD-HHMMSS-stream.mcap); an "
                   "existing file is never overwritten.")
@click.option("--sim", is_flag=True,
              help="Run on the emulated arm (12 emulated C610s and tension sensors on the real "
                   "protocol: `cdmtool sim serve` in a child process, over socketcand): no "
                   "hardware needed. Its limits stream.feedback_timeout_s and "
                   "stream.watchdog_s are 0.2 s unless the config sets them (the emulated arm "
                   "shares the machine; the defaults for the motors are unchanged).")
@click.option("--load-g", type=float, default=None, metavar="GRAMS",
              help="With --sim: the mass hanging at the emulated arm's end point [g].")
@click.option("--seed", type=int, default=None,
              help="With --sim: seed of the emulated sensors' noise (default 0).")
@gravity_option
@click.option("--dry-run", is_flag=True,
              help="Everything (pre-flight, tare, the loop, the log) but every command frame "
                   "carries zero current.")
@click.option("--interface", metavar="NAME",
              help="python-can interface (socketcan, pcan, kvaser, gs_usb, slcan, socketcand, "
                   "virtual, …; default bus.interface, else python-can's config / "
                   "CAN_INTERFACE).")
@click.option("--channel", "channels", multiple=True, metavar="CH[,CH…]",
              help="python-can channel of each bus, bus 0 first (default bus.channels).")
@click.option("--bitrate", type=int, default=None, metavar="BIT_S",
              help="Bitrate of every bus (default bus.bitrate, 1 Mbit/s).")
@click.option("--host", metavar="HOST", help="socketcand server (with --interface "
              "socketcand; e.g. `cdmtool sim serve`'s 127.0.0.1).")
@click.option("--port", type=int, default=None, metavar="PORT",
              help="socketcand server's port (with --interface socketcand).")
@click.option("--realtime/--no-realtime", default=True, show_default=True,
              help="Raise the loop's scheduling priority (SCHED_FIFO) and pin it to a core "
                   "where the OS allows it.")
@json_option
@pass_app
def stream_command(app, profile_path: Path | None, to_joints, to_point, from_joints,
                   impedance: bool | None, desired, log: str | None, sim: bool,
                   load_g: float | None, seed: int | None, gravity: float, dry_run: bool,
                   interface: str | None, channels: tuple[str, ...], bitrate: int | None,
                   host: str | None, port: int | None, realtime: bool, as_json: bool) -> None:
    """Stream a move to the 12 motors over CAN at 1 kHz with impedance control.

    In this order: pre-flight (the profile within the limits, the bus load of the bus map,
    all 12 motors answering on their ESC IDs, every tension in range), a tare at rest with
    zero current, the 1 kHz loop (the controller of `sim run`, on a monotonic clock, with a
    watchdog thread), and a summary. Every way a run can end — done, a fault, lost feedback,
    a limit, a bus error, Ctrl-C, SIGTERM, the loop stalling — ends with zero current to
    every motor (the lead screws self-lock), the reason in the log and on stderr; a stop
    that is not the end of the move exits 8. Ctrl-C or SIGTERM while the cables move first
    brings every cable to rest within the planner's deceleration and jerk (0.3–0.5 s from the demo's move;
    a second one cuts the current at once), then exits 130. The run log (MCAP) holds every tick and every
    raw CAN frame (`cdmtool log info`).

    \b
    Examples:
      cdmtool stream move.csv --sim
      cdmtool stream move.csv --sim --load-g 100 --json -o loaded.mcap
      cdmtool stream move.csv --interface socketcan --channel can0,can1,can2
      cdmtool stream move.csv --interface socketcand --host 127.0.0.1 --port 29536
      cdmtool stream --to-joints 0 12 0 0 0 10 8 0 --sim --dry-run
    """
    from cdmtool.cli.common import named_as_options
    from cdmtool.cli.sim_run import (
        _check_outputs,
        _check_targets,
        _check_travel,
        _pose_profile,
        _move_start,
        _profile_move,
        impedance_preflight,
    )
    from cdmtool.params import check_nonnegative

    if sim:   # the emulated arm's limits, under whatever the config file sets
        import dataclasses

        from cdmtool.config import Config
        from cdmtool.config.stream import with_emulated_arm_limits

        base = Config()
        app.use_base(dataclasses.replace(base, stream=with_emulated_arm_limits(base.stream)))
    channel_list = _split_channels(channels)
    _check_options(sim, load_g, seed, interface, channel_list, bitrate, host, port,
                   interface or app.config.bus.interface or None)
    _check_targets(profile_path, to_joints, to_point)
    with named_as_options(OPTION_NAMES):
        check_nonnegative("gravity", gravity, "m/s²")
        if isinstance(desired, float):
            check_nonnegative("desired tension", desired, "N")
    log_path, _ = _check_outputs(log, None, desired, kind="stream")
    impedance_preflight(app, impedance)  # before the emulated arm or any bus
    with contextlib.ExitStack() as stack:
        starting, known = None, None
        if sim:  # first: its start-up (0.5–0.8 s) overlaps reading or planning the move, the
            # checks and this process's kernel loading; it needs only the start pose (a
            # failure before it listens kills it: it has nothing of its own to end)
            from cdmtool.runtime.emulated import starting_arm

            known = _move_start(app, profile_path, from_joints)
            starting = stack.enter_context(starting_arm(
                config_path=app.config_path, load_g=load_g or 0.0, gravity=gravity,
                seed=seed or 0,
                from_joints_deg=None if known[0] is None else np.degrees(known[0])))
        if profile_path is not None:
            profile, start, _goal = _profile_move(app, profile_path, from_joints, known)
            _check_travel(app, profile, start, gravity, profile_path)
        else:
            profile, start, _goal = _pose_profile(app, to_joints, to_point, from_joints, gravity)
        _stream(app, profile, profile_path, start, starting, sim, load_g, seed, gravity,
                impedance, desired, dry_run, log_path, interface, channel_list, bitrate, host,
                port, realtime, as_json)


def _stream(app, profile, profile_path, start, starting, sim: bool, load_g, seed, gravity,
            impedance, desired, dry_run: bool, log_path, interface, channel_list, bitrate,
            host, port, realtime: bool, as_json: bool) -> None:
    """The buses, the status line and the run (``starting``: the emulated arm's child, started
    already with --sim)."""
    from cdmtool.drives.buses import bus_description, with_overrides
    from cdmtool.drives.busmap import BusMap, bus_loads, check_bus_loads

    settings = with_overrides(app.config.bus, interface=interface, channels=channel_list,
                              bitrate=bitrate)
    busmap = BusMap(settings)
    from cdmtool.drives.tension import tension_dbc

    sensors = tension_dbc(settings.tension_dbc, busmap.n_cables)  # parsed before any bus
    for warning in check_bus_loads(bus_loads(busmap, settings)):
        note(f"warning: {warning}")
    kwargs = {k: v for k, v in (("host", host), ("port", port)) if v is not None}
    impedance_on = app.config.control.impedance if impedance is None else impedance
    where = "the emulated arm (sim serve)" if sim else \
        bus_description(settings, interface=interface, **kwargs)
    status = _StatusLine()

    def report(result, where: str) -> None:
        """The summary, on stdout (a table or --json), whether the run ended or was stopped."""
        status.close()
        summary = _summary(app, result, impedance_on, sim, load_g or 0.0, where)
        if as_json:
            emit_json(summary)
        else:
            print_summary(summary)
        for text in result.notes:
            note(f"note: {text}")
        limit = app.config.stream.deadline_miss_warn_rate
        if summary["deadline_miss_rate"] > limit:
            note(f"warning: {summary['deadline_misses']} of {summary['deadlines']} deadlines "
                 f"missed ({100.0 * summary['deadline_miss_rate']:.2f} %), more than "
                 f"stream.deadline_miss_warn_rate {100.0 * limit:g} %: the loop was late "
                 "often; check the machine's load (the held misses say how many were the OS's)")
        if result.log_path is not None:
            note(f"wrote {result.log_path}")

    try:
        _run(app, profile, profile_path, starting, busmap, settings, sim, load_g or 0.0,
             seed or 0, gravity, impedance, desired, dry_run, log_path, interface, kwargs,
             realtime, status, where, report, sensors, start)
    finally:
        status.close()


def _run(app, profile, profile_path, starting, busmap, settings, sim: bool, load_g: float,
         seed: int, gravity: float, impedance, desired, dry_run: bool, log_path: Path,
         interface, kwargs, realtime: bool, status, where: str, report, sensors=None,
         start=None) -> None:
    """Wait for the emulated arm (``--sim``: ``starting``) or not, open the buses, stream,
    ``report`` the result — also that of a safety stop, before it exits 8 — and shut
    everything down."""
    from cdmtool import interrupts
    from cdmtool.cli.common import named_as_options
    from cdmtool.drives.buses import buses_open
    from cdmtool.drives.link import ArmLink
    from cdmtool.errors import SafetyStop
    from cdmtool.interrupts import Interrupted
    from cdmtool.runtime.stream import load_kernels, stream_run

    metadata = {"buses": where, "bus_map": repr([(busmap.bus_of(c), busmap.esc_of(c))
                                                 for c in range(1, busmap.n_cables + 1)]),
                "emulated": str(sim).lower(), "load_g": repr(float(load_g)) if sim else "",
                "seed": str(seed)}
    with named_as_options(OPTION_NAMES), contextlib.ExitStack() as stack:
        with interrupts.held():   # numba's cache loading calls back through ctypes
            # with --sim, while the emulated arm starts (one that cannot start is said at once)
            load_kernels(given_up=starting.ended if starting is not None else lambda: False)
        if starting is not None:
            served = starting.listening()
            # cdmtool's socketcand client: a tick's frames in one read (python-can's
            # `socketcand` interface works too: --interface socketcand against `sim serve`)
            interface, kwargs = "cdmtool_socketcand", {"host": served.host,
                                                       "port": served.port}
            metadata["buses"] = where = (f"the emulated arm (sim serve, socketcand on "
                                         f"{served.host}:{served.port})")
        buses = stack.enter_context(buses_open(settings, interface=interface, **kwargs))
        link = ArmLink(buses, busmap, tension_dbc=sensors)
        try:
            result = stream_run(profile, app.config, link, impedance=impedance,
                                desired_tension=desired, from_joints=start, gravity=gravity,
                                dry_run=dry_run, log_path=log_path, profile_path=profile_path,
                                realtime=realtime, status=status, metadata=metadata,
                                settings=app.config.stream,
                                known_load_g=load_g if sim else None)
        except (SafetyStop, Interrupted) as stop:
            result = getattr(stop, "result", None)
            if result is not None:
                report(result, where)
            if isinstance(stop, Interrupted):
                refused = getattr(stop, "zero_refused", None)
                times = {kind: t for t, kind, _ in (result.events if result is not None
                                                     else ())}
                note(f"stream: {stop}" + (
                    f" after {result.ticks} ticks" if result is not None else
                    " in the pre-flight") + (
                    _soft_stop_note(result, times) if {"stopping", "stop"} <= times.keys()
                    else "")
                    + ("; zero current sent to every motor"
                                             if refused is None else f"; {refused}")
                    + (f"; its log: {result.log_path}" if result is not None
                       and result.log_path is not None else ""))
            raise
        report(result, where)
