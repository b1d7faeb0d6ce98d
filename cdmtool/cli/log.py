"""``cdmtool log``: what a run log holds, and its channels as tables."""

from __future__ import annotations

from pathlib import Path

import click

from cdmtool.cli.common import App, OnceOnlyGroup, emit_json, format_table, note, pass_app
from cdmtool.cli.options import json_option

#: exported table per channel: file stem → RunLog attribute
_TABLES = {"tick": "ticks", "end_point": "end_point", "events": "events"}


@click.group("log", cls=OnceOnlyGroup)
def log_group() -> None:
    """Run logs (MCAP): inspect them and export their channels as tables."""


def _read(path: Path):
    from cdmtool.runlog.reader import read_run_log

    return read_run_log(path)


@log_group.command("info")
@click.argument("log", type=click.Path(dir_okay=False, path_type=Path), metavar="RUN.mcap")
@json_option
@pass_app
def info(app: App, log: Path, as_json: bool) -> None:
    """What a run log holds: channels and message counts, duration, metadata, and whether it
    closed cleanly (a log whose run was killed reads up to its last second).

    \b
    Examples:
      cdmtool log info logs/20261214-101500-sim.mcap
      cdmtool log info run.mcap --json
    """
    run = _read(log)
    out = {
        "path": str(run.path),
        "complete": run.complete,
        "duration_s": run.duration_s,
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
    click.echo(f"{run.path}: {run.duration_s:.3f} s, {run.n_cables} cables, {state}")
    rows = [{"channel": topic, "messages": count} for topic, count in sorted(run.counts.items())]
    click.echo(format_table(rows, [("channel", "channel", ""), ("messages", "messages", "d")]))
    for key, value in sorted(run.metadata.items()):
        first = str(value).splitlines()[0] if str(value) else ""
        more = " …" if "\n" in str(value) else ""
        click.echo(f"{key}: {first}{more}")
    for name in sorted(run.attachments):
        click.echo(f"attachment: {name} ({len(run.attachments[name]):,} bytes)")


@log_group.command("export")
@click.argument("log", type=click.Path(dir_okay=False, path_type=Path), metavar="RUN.mcap")
@click.option("-o", "--output-dir", type=click.Path(file_okay=False, path_type=Path),
              required=True, metavar="DIR", help="Folder for the tables (created if missing).")
@click.option("--format", "fmt", type=click.Choice(("csv", "parquet")), default="csv",
              show_default=True, help="Table format.")
@pass_app
def export(app: App, log: Path, output_dir: Path, fmt: str) -> None:
    """Write each channel of a run log as a table: tick, end_point, events.

    Per-cable fields become one column per cable, e.g. cable03_tension_n.

    \b
    Examples:
      cdmtool log export run.mcap -o out/run
      cdmtool log export run.mcap -o out/run --format parquet
    """
    from cdmtool.io.files import atomic_output

    run = _read(log)
    written = []
    for stem, attr in _TABLES.items():
        frame = getattr(run, attr)
        path = output_dir / f"{stem}.{fmt}"
        with atomic_output(path, "w" if fmt == "csv" else "wb") as f:
            if fmt == "csv":
                frame.to_csv(f, index=False, float_format="%.15g", lineterminator="\n")
            else:
                frame.to_parquet(f, index=False)
        written.append(path)
    for path in written:
        note(f"wrote {path}")
