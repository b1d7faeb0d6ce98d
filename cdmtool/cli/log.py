"""``cdmtool log``: what a run log holds, its channels as tables, and raw CAN frames moved
between run logs, candump logs, python-can's formats and MCAP (``can_msgs/msg/Frame``)."""

from __future__ import annotations

from pathlib import Path

import click

from cdmtool.cli.common import (
    App,
    OnceOnlyGroup,
    emit_json,
    format_table,
    note,
    pass_app,
    progress_bar,
)
from cdmtool.cli.options import InputPath, force_option, json_option, split_fields

#: exported table per channel: file stem → RunLog attribute
_TABLES = {"tick": "ticks", "end_point": "end_point", "events": "events"}


@click.group("log", cls=OnceOnlyGroup)
def log_group() -> None:
    """Run logs (MCAP): inspect them, export their channels as tables and their CAN frames as
    a candump log; import raw CAN logs as MCAP."""


def _read(path: Path, fields: tuple[str, ...] | None = None):
    from cdmtool.runlog.reader import read_run_log

    return read_run_log(path, fields)


def _frames_only(path: Path) -> bool:
    """Whether ``path`` is an MCAP of raw CAN frames without ticks (what `log import` writes,
    or another tool's can_msgs/msg/Frame recording), not a run log."""
    from cdmtool.io.analysis_inputs import mcap_is_raw_can

    return path.suffix.lower() == ".mcap" and path.is_file() and mcap_is_raw_can(path)


def _frames_info(app: App, log: Path, as_json: bool) -> None:
    """`log info` of a frames-only MCAP: its frames per channel and bus, and its span."""
    from cdmtool.io.can_writers import summary

    channels = app.config.bus.channels
    frames = _read_frames(log, channels)
    held = summary(frames, channels)
    out = {
        "path": str(log),
        "complete": frames.complete,
        "duration_s": held["end_s"] - held["start_s"],
        "cables": None,
        "channels": {"/can/tx": held["tx_frames"], "/can/rx": held["rx_frames"]},
        "events": [],
        "metadata": {},
        "attachments": [],
        "frames": held["frames"],
        "buses": held["buses"],
        "direction": held["direction"],
        "skipped": held["skipped"],
    }
    if as_json:
        emit_json(out)
        return
    state = "closed cleanly" if frames.complete else "CUT: its writer did not close it (read " \
        "up to its last complete chunk)"
    click.echo(f"{log}: raw CAN frames only (no ticks: a log import or another tool's "
               f"recording), {out['duration_s']:.3f} s, {held['frames']:,} frames, {state}")
    rows = [{"channel": topic, "messages": count} for topic, count in out["channels"].items()]
    click.echo(format_table(rows, [("channel", "channel", ""), ("messages", "messages", "d")]))
    for bus, count in held["buses"].items():
        click.echo(f"bus {bus}: {count:,} frames")


@log_group.command("info")
@click.argument("log", type=click.Path(path_type=Path), metavar="RUN.mcap")
@json_option
@pass_app
def info(app: App, log: Path, as_json: bool) -> None:
    """What a run log holds: channels and message counts, duration, metadata, and whether it
    closed cleanly (a log whose run was killed reads up to its last second). Of an MCAP of
    raw CAN frames only (what log import writes): its frames per channel and bus.

    \b
    Examples:
      cdmtool log info logs/20261214-101500-sim.mcap
      cdmtool log info run.mcap --json
    """
    if _frames_only(log):
        _frames_info(app, log, as_json)
        return
    run = _read(log, fields=())   # the ticks' time, not their values
    time = run.ticks["time_s"].to_numpy()
    out = {
        "path": str(run.path),
        "complete": run.complete,
        # from the run's time 0 (the log's start) to its last tick; the ticks' own span is
        # what `analyze velocity` calls its duration_s
        "duration_s": run.duration_s,
        "ticks": int(time.size),
        "first_tick_s": float(time[0]) if time.size else None,
        "ticks_span_s": float(time[-1] - time[0]) if time.size else 0.0,
        "cables": run.n_cables,
        "channels": run.counts,
        "events": run.events.to_dict(orient="records"),
        "metadata": run.metadata,
        "attachments": sorted(run.attachments),
    }
    if as_json:
        emit_json(out)
        return
    state = "closed cleanly" if run.complete else "CUT: the run did not close it (read up to " \
        "its last complete chunk)"
    ticks = (f"{out['ticks']:,} ticks over {out['ticks_span_s']:.3f} s from "
             f"{out['first_tick_s']:.3f} s" if time.size else "no ticks")
    click.echo(f"{run.path}: {run.duration_s:.3f} s from the run's start to its last tick "
               f"({ticks}), {run.n_cables} cables, {state}")
    rows = [{"channel": topic, "messages": count} for topic, count in sorted(run.counts.items())]
    click.echo(format_table(rows, [("channel", "channel", ""), ("messages", "messages", "d")]))
    for key, value in sorted(run.metadata.items()):
        first = str(value).splitlines()[0] if str(value) else ""
        more = " …" if "\n" in str(value) else ""
        click.echo(f"{key}: {first}{more}")
    for name in sorted(run.attachments):
        click.echo(f"attachment: {name} ({len(run.attachments[name]):,} bytes)")


@log_group.command("export")
@click.argument("log", type=click.Path(path_type=Path), metavar="RUN.mcap")
@click.option("-o", "--output-dir", type=click.Path(file_okay=False, path_type=Path),
              metavar="DIR", help="Folder for the tables (created if missing).")
@click.option("--format", "fmt", type=click.Choice(("csv", "parquet")), default="csv",
              show_default=True, help="Table format.")
@click.option("--candump", type=click.Path(path_type=Path), metavar="OUT.log",
              help="Also (or only) write the log's CAN frames (/can/tx and /can/rx) as a "
                   "candump log, in time order.")
@force_option
@pass_app
def export(app: App, log: Path, output_dir: Path | None, fmt: str,
           candump: Path | None, overwrite: bool) -> None:
    """Write each channel of a run log as a table: tick, end_point, events; and with
    --candump, its CAN frames as a candump log (bus b named as the config's
    bus.channels[b]).

    Per-cable fields become one column per cable, e.g. cable03_tension_n.

    \b
    Examples:
      cdmtool log export run.mcap -o out/run
      cdmtool log export run.mcap -o out/run --format parquet
      cdmtool log export run.mcap --candump out/run.log
    """
    from cdmtool.errors import InputError
    from cdmtool.io.files import (
        atomic_output,
        check_output_dir,
        check_output_path,
        refuse_existing,
    )

    if output_dir is None and candump is None:
        raise InputError("give -o DIR for the tables, --candump OUT.log for the CAN frames, "
                         "or both")
    targets = []
    if candump is not None:
        check_output_path(candump, (".log",), "candump log")
        targets.append(candump)
    if output_dir is not None:
        if _frames_only(log):
            raise InputError(f"{log} holds raw CAN frames only (what log import writes): it "
                             "has no tick, end_point or events tables; export its frames with "
                             "--candump OUT.log")
        check_output_dir(output_dir)
        targets += [output_dir / f"{stem}.{fmt}" for stem in _TABLES]
    refuse_existing(targets, overwrite)
    written = []
    if candump is not None:  # first: a log whose frames cannot be written writes nothing
        from cdmtool.io.can_writers import check_writable

        channels = app.config.bus.channels
        frames = _read_frames(log, channels)
        check_writable(frames, channels, "candump log")
    if output_dir is not None:
        run = _read(log)
        for stem, attr in _TABLES.items():
            frame = getattr(run, attr)
            if stem == "end_point" and frame.empty:  # a run on the arm: nothing measures it
                note(f"no {stem}.{fmt}: the log has no end-point samples (only a simulated "
                     "run knows where the end point was)")
                continue
            path = output_dir / f"{stem}.{fmt}"
            with atomic_output(path, "w" if fmt == "csv" else "wb") as f:
                if fmt == "csv":
                    frame.to_csv(f, index=False, float_format="%.15g", lineterminator="\n")
                else:
                    frame.to_parquet(f, index=False)
            written.append(path)
    if candump is not None:
        from cdmtool.io.can_writers import write_candump

        write_candump(candump, frames, channels)
        written.append(f"{candump} ({len(frames):,} frames)")
    for path in written:
        note(f"wrote {path}")


def _read_frames(path: Path, channels, option: str = "bus.channels in the config"):
    """A CAN log's frames, with a progress bar at a terminal; says when the file was cut."""
    import os

    from cdmtool.errors import UnknownChannel
    from cdmtool.io.canlogs import read_can_log

    try:
        size = os.path.getsize(path)
    except OSError:
        size = 0
    bar = progress_bar(size, f"reading {path.name}") if size > 50_000_000 else None
    try:
        if bar is None:
            frames = read_can_log(path, channels)
        else:
            with bar:
                frames = read_can_log(path, channels, progress=bar.update)
    except UnknownChannel as e:
        raise e.with_option(option) from None
    if not frames.complete:
        note(f"{path} was cut short (its writer did not close it): read up to the cut")
    return frames


class ChannelList(click.ParamType):
    """Comma-separated channel names, bus 0 first, e.g. ``can0,can1,can2``."""

    name = "NAME[,NAME…]"

    def convert(self, value, param, ctx) -> tuple[str, ...]:
        import re

        if isinstance(value, tuple):
            return value
        try:
            names = tuple(split_fields(str(value), re.compile(r"[^\s,]+"), "a channel name"))
        except ValueError as e:
            self.fail(f"{e} (give the channel names of the buses in order, e.g. "
                      "can0,can1,can2)", param, ctx)
        if len(set(names)) != len(names):
            self.fail(f"{value!r} names a channel twice", param, ctx)
        return names


@log_group.command("import")
@click.argument("source", type=InputPath(), metavar="IN.(log|asc|blf|csv|trc|db|mf4|mcap)[.gz]")
@click.option("-o", "--output", type=click.Path(path_type=Path),
              required=True, metavar="OUT.mcap", help="The MCAP file to write.")
@click.option("--channels", type=ChannelList(), metavar="NAME[,NAME…]",
              help="The log's channel names of bus 0, 1, … [default: the config's "
                   "bus.channels].")
@force_option
@json_option
@pass_app
def import_(app: App, source: Path, output: Path, channels: tuple[str, ...] | None,
            overwrite: bool, as_json: bool) -> None:
    """Write the frames of a raw CAN log as MCAP: can_msgs/msg/Frame (ROS 2) on /can/tx and
    /can/rx, header.frame_id the bus index — what a run log holds, for Foxglove, ROS and
    `cdmtool log export --candump`.

    Reads candump logs (.log), python-can's .asc, .blf, .csv, .trc, .db and .mf4
    (MF4 needs asammdf), these gzip-compressed (.asc.gz …, not .db), and MCAP. A log with no
    direction (candump without R/T markers) is written by the C610 protocol — 0x200 and 0x1FF
    on /can/tx, the rest on /can/rx — and reads back as it was. CAN FD and error frames are
    skipped and counted.

    \b
    Examples:
      cdmtool log import candump-2026-12-14.log -o run-frames.mcap
      cdmtool log import bench.blf -o bench.mcap --channels can0,can1,can2
    """
    from cdmtool.io.can_decode import missing_cables, motor_feedback
    from cdmtool.io.can_writers import summary, write_frames_mcap
    from cdmtool.io.canlogs import SKIPPED_NAMES
    from cdmtool.io.files import check_output_path, refuse_existing

    check_output_path(output, (".mcap",), "MCAP file")
    refuse_existing([output], overwrite)
    channels = channels or app.config.bus.channels
    frames = _read_frames(source, channels, "--channels")
    write_frames_mcap(output, frames, channels, metadata={"source": source.name})
    bus = app.config.bus
    out = {"source": str(source), "output": str(output), **summary(frames, channels),
           "missing_motors": missing_cables(motor_feedback(frames, bus.cable_bus,
                                                            bus.cable_esc_id))}
    if as_json:
        emit_json(out)
        return
    skipped = ", ".join(f"{n:,} {SKIPPED_NAMES[kind]}" for kind, n in out["skipped"].items()
                        if n)
    how = ", directions by the C610 protocol" if out["direction"] == "inferred" else ""
    click.echo(f"{output}: {out['frames']:,} frames from {source} ({out['tx_frames']:,} on "
               f"/can/tx, {out['rx_frames']:,} on /can/rx{how})"
               f"{'; skipped: ' + skipped if skipped else ''}")
    rows = [{"channel": name, "bus": channels.index(name), "frames": n}
            for name, n in out["buses"].items()]
    click.echo(format_table(rows, [("channel", "channel", ""), ("bus", "bus", "d"),
                                   ("frames", "frames", "d")]))
    missing = out["missing_motors"]
    if len(missing) == len(bus.cable_bus):
        note("no C610 feedback frame of any motor of the bus map (bus.cable_bus, "
             "bus.cable_esc_id) in the log")
    elif missing:
        where = ", ".join(f"{c} (bus {bus.cable_bus[c - 1]}, ESC ID {bus.cable_esc_id[c - 1]})"
                          for c in missing)
        note(f"no C610 feedback from cable{'s' if len(missing) > 1 else ''} {where}")
