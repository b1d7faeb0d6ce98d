"""``cdmtool analyze``: velocity-error bands (Fig. 9) and stiffness (Fig. 11, Eq. 38) of
recorded runs, and HTML reports of them (issue 9).

Reading is in :mod:`cdmtool.io.analysis_inputs`, the analysis in :mod:`cdmtool.analysis`
(pure), the figures in :mod:`cdmtool.io.loop_figures` and :mod:`cdmtool.io.experiment_figures`,
the report's parts and page in :mod:`cdmtool.io.report_assembly`; this module parses, calls
and prints.
"""

from __future__ import annotations

import csv
import io
import os
import signal
from pathlib import Path
from typing import Any

import click

from cdmtool.cli.common import App, OnceOnlyGroup, emit_json, format_table, note, pass_app
from cdmtool.cli.options import InputPath, force_option, json_option

#: the files `analyze velocity -o DIR` writes
VELOCITY_FILES = ("fig9.png", "velocity_cables.csv", "velocity_modules.csv", "velocity.json")
#: the files `analyze stiffness -o DIR` writes
STIFFNESS_FILES = ("fig11.png", "stiffness_errors.csv", "stiffness.json")
PHASE_FIELDS = ("min_mm_s", "max_mm_s", "rms_mm_s", "samples")


@click.group("analyze", cls=OnceOnlyGroup)
def analyze_group() -> None:
    """Analyse recorded runs: velocity tracking (Fig. 9), stiffness (Fig. 11), reports."""


def _output_dir(output_dir: str | None, names: tuple[str, ...], overwrite: bool
                ) -> Path | None:
    """The -o folder, checked before any work: a folder files can be written into, where none
    of ``names`` exists yet unless ``overwrite`` (--force)."""
    from cdmtool.io.files import check_output_dir, refuse_existing

    if output_dir is None:
        refuse_existing((), overwrite)
        return None

    folder = check_output_dir(output_dir, "-o/--output-dir folder")
    refuse_existing([folder / name for name in names], overwrite)
    return folder


# --- velocity -------------------------------------------------------------------------------





#: a raw log at least this big shows a progress bar while it is read (at a terminal)
PROGRESS_BYTES = 16 << 20


class _ReadingBar:
    """A progress bar over a file's bytes for ``read_can_log``'s ``progress`` callback, shown
    at a terminal for files of :data:`PROGRESS_BYTES` or more."""

    def __init__(self, path: Path, label: str = "reading"):
        from cdmtool.cli.common import progress_bar

        try:
            size = path.stat().st_size
        except OSError:
            size = 0
        self.bar = progress_bar(size, f"{label} {path.name}") if size >= PROGRESS_BYTES \
            else None

    def __enter__(self):
        if self.bar is not None:
            self.bar.__enter__()
        return None if self.bar is None else self.bar.update

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.__exit__(*exc)












#: the CSVs' column prefixes of the two errors (cdmtool.analysis.tracking's keys)
ERROR_PREFIXES = (("tracking_error", "tracking"), ("deviation_from_plan", "deviation"))
#: the CSVs' columns of the compensation (per phase)
COMPENSATION_FIELDS = (("rate_max_abs_mm_s", "compensation_rate_{}_max_abs_mm_s"),
                       ("max_abs_mm", "compensation_{}_max_abs_mm"))


def _phase_csv(entries: list[dict[str, Any]], key: str, extra: tuple[str, ...],
               judged: str) -> str:
    """One row per cable or module: ``judged`` (the error the bands judge), then per phase
    the statistics of the tracking error v − v_c (``tracking_…``, empty for a raw log) and
    of the deviation from the plan v − v_d (``deviation_…``), and for cables the largest
    |ė| and |e| of the compensation."""
    from cdmtool.analysis.tracking import MOVING_PHASES

    def cell(x):
        return "" if x is None else repr(x) if isinstance(x, float) else x

    cables = key == "cable"
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    header = [key, *extra, "judged_error"]
    header += [f"{prefix}_{p}_{f}" for _, prefix in ERROR_PREFIXES for p in MOVING_PHASES
               for f in PHASE_FIELDS]
    if cables:
        header += [name.format(p) for _, name in COMPENSATION_FIELDS for p in MOVING_PHASES]
    writer.writerow(header)
    for e in entries:
        values = [e[key], *(" ".join(map(str, e[x])) if isinstance(e[x], list) else e[x]
                            for x in extra), judged]
        for kind, _ in ERROR_PREFIXES:
            values += [cell(None if e[kind] is None else e[kind][p][f])
                       for p in MOVING_PHASES for f in PHASE_FIELDS]
        if cables:
            comp = e.get("compensation")
            values += [cell(None if comp is None else comp[p][field])
                       for field, _ in COMPENSATION_FIELDS for p in MOVING_PHASES]
        writer.writerow(values)
    return out.getvalue()


def _write_velocity(folder: Path, data, phases, summary: dict[str, Any]) -> list[Path]:
    from cdmtool.analysis.velocity import judged_reference
    from cdmtool.io.files import atomic_group, write_json, write_text
    from cdmtool.io.loop_figures import plot_tracking

    targets = [folder / name for name in VELOCITY_FILES]
    with atomic_group() as group:
        plot_tracking(targets[0], data.time - data.time[0], data.v,
                      judged_reference(data, summary), phases,
                      f"{data.path.name}: velocity tracking", group, summary["judged_error"])
        judged = summary["judged_error"]
        write_text(targets[1], _phase_csv(summary["cables"], "cable",
                                          ("lost_frames", "late_frames"), judged), group)
        write_text(targets[2], _phase_csv(summary["modules"], "module", ("cables",), judged),
                   group)
        write_json(targets[3], summary, group)
    return targets




def print_velocity(summary: dict[str, Any]) -> None:
    from cdmtool.cli.band_tables import band_tables, bands_heading, other_error_table
    from cdmtool.io.report_assembly import alignment_text, counts_text

    click.echo(bands_heading(summary))
    # each cable's feedback frames lost and late, where the log has CAN frames to count
    frames = summary["lost_frames"] is not None
    click.echo(band_tables(summary, (("lost", "lost_frames", "lost", "d"),
                                     ("late", "late_frames", "late", "d")) if frames else ()))
    click.echo("")
    other = other_error_table(summary)
    if other:
        click.echo(other)
        click.echo("")
    click.echo(counts_text(summary))
    if "alignment" in summary:
        click.echo(alignment_text(summary["alignment"]))
    for line in summary.get("notes", []):
        note(f"note: {line}")


@analyze_group.command("velocity", short_help="Velocity error per phase of each cable and module (Fig. 9).")
@click.argument("log", type=InputPath(), metavar="LOG")
@click.option("--profile", "profile", type=InputPath(), metavar="PROFILE.csv",
              help="The desired profile of a raw CAN log (CSV or Parquet, as `plan move -o` "
                   "writes it); a run log holds its own.")
@click.option("--offset", type=float, metavar="SECONDS",
              help="Raw CAN log: the profile's time 0, in s from the log's first frame, "
                   "negative if before it (default: the offset that best fits the measured "
                   "velocities to the profile).")
@click.option("--bus-channel", "bus_channels", metavar="NAME[,NAME…]",
              help="Raw CAN log: the channel names of the buses in the log, in the bus map's "
                   "order (default the config's bus.channels).")
@click.option("-o", "--output-dir", type=click.Path(), metavar="DIR",
              help="Also write fig9.png (Fig. 9), velocity_cables.csv, velocity_modules.csv "
                   "and velocity.json into DIR.")
@click.option("--max-error-accel", type=float, metavar="MM_S",
              help="Exit 1 if a cable's judged error (see --judge) leaves ±MM_S while "
                   "accelerating or decelerating (the paper: 0.03).")
@click.option("--max-error-constant", type=float, metavar="MM_S",
              help="Exit 1 if a cable's judged error (see --judge) leaves ±MM_S at constant "
                   "velocity (the paper: 0.01).")
@click.option("--judge", type=click.Choice(["tracking", "deviation"]), default=None,
              help="The error the bands and --max-error-* judge: tracking (v − v_c, what the "
                   "drive did with what it was told; the default for a run log) or deviation "
                   "(v − v_d, from the plan; the only one a raw CAN log holds).")
@force_option
@json_option
@pass_app
@click.pass_context
def velocity_command(ctx: click.Context, app: App, log: Path, profile: Path | None,
                     offset: float | None, bus_channels: str | None, output_dir: str | None,
                     max_error_accel: float | None, max_error_constant: float | None,
                     judge: str | None, overwrite: bool, as_json: bool) -> None:
    """How well each cable tracked its profile: the velocity error per phase (Fig. 9).

    LOG is a run log (MCAP, from `sim run` or `stream`) or a raw CAN log (candump .log,
    .asc, .blf, .csv, .trc, or MCAP of can_msgs/msg/Frame) with its --profile. Per cable and
    per module (cables 3m−2 … 3m): min, max and RMS of measured − desired velocity and the
    samples in each phase (acceleration, constant, deceleration) of the tracking error
    v − v_c and of the deviation from the plan v − v_d (a raw log: v − v_d only), and the
    frames lost or late. With --max-error-accel or --max-error-constant the exit code is 1
    when a band of the judged error (--judge) is exceeded.

    \b
    Examples:
      cdmtool analyze velocity logs/run.mcap
      cdmtool analyze velocity run.mcap --max-error-accel 0.03 --max-error-constant 0.01
      cdmtool analyze velocity can.log --profile move.csv -o out/velocity --json
    """
    from cdmtool.analysis.velocity import exceeded, threshold_bands, velocity_analysis
    from cdmtool.io.analysis_inputs import load_velocity

    bands = threshold_bands(max_error_accel, max_error_constant)
    folder = _output_dir(output_dir, VELOCITY_FILES, overwrite)
    channels = None if bus_channels is None else _channel_list(bus_channels)
    with _ReadingBar(log) as progress:
        data = load_velocity(log, app.config, profile, offset, channels, progress,
                             figure=folder is not None)
    from cdmtool.analysis.tracking import DEVIATION, TRACKING_ERROR, paper_bands_note

    summary, phases = velocity_analysis(
        data, {"tracking": TRACKING_ERROR, "deviation": DEVIATION, None: None}[judge])
    if bands:
        summary["thresholds_mm_s"] = bands
        summary["exceeded"] = exceeded(summary, bands) + [
            f"cable {c:02d}: no feedback" for c in summary.get("missing_cables", [])]
    else:   # the text and the JSON say it alike
        summary["notes"] += filter(None, [paper_bands_note(summary)])
    if folder is not None:
        written = _write_velocity(folder, data, phases, summary)
    if as_json:
        emit_json(summary)
    else:
        print_velocity(summary)
    if folder is not None:
        for path in written:
            note(f"wrote {path}")
    if bands and summary["exceeded"]:
        lines = summary["exceeded"]
        for line in lines[:5]:
            note(f"exceeded: {line}")
        more = f" ({len(lines) - 5} more)" if len(lines) > 5 else ""
        note(f"{len(lines)} cable phases outside the bands given{more}: exit 1")
        ctx.exit(1)


def _channel_list(text: str) -> tuple[str, ...]:
    from cdmtool.errors import InputError

    names = tuple(n.strip() for n in text.split(","))
    if not all(names):
        raise InputError(f"--bus-channel {text!r}: give channel names separated by commas "
                         "(e.g. can0,can1,can2)")
    return names


# --- stiffness ------------------------------------------------------------------------------









def _errors_csv(results) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["loaded", "time_s", "error_x_mm", "error_y_mm", "error_z_mm"])
    for name, t, r in results:
        for k in range(t.size):
            writer.writerow([name, repr(float(t[k])), *(repr(float(x)) for x in r.error_xyz_mm[k])])
    return out.getvalue()


@analyze_group.command("stiffness", short_help="Stiffness K = F/ΔD of loaded trajectories (Eq. 38, Fig. 11).")
@click.option("--reference", type=InputPath(), required=True, metavar="REF",
              help="The unloaded trajectory: a run log (its /cdmtool/end_point) or a CSV file "
                   "time_s,x_mm,y_mm,z_mm.")
@click.option("--loaded", type=InputPath(), multiple=True, required=True, metavar="LOADED",
              help="A loaded trajectory (same forms); repeat for several.")
@click.option("--mass-g", type=float, metavar="GRAMS", help="The load's mass [g]: F = m·g.")
@click.option("--g", "gravity", type=float, metavar="M_S2",
              help="g for --mass-g [m/s²; default 9.81] (the paper's figures take F = 1 N for "
                   "100 g: 10); with --force-n it does not apply, and is refused.")
@click.option("--force-n", type=float, metavar="NEWTONS", help="The load's force F [N].")
@click.option("--at", type=float, metavar="SECONDS",
              help="Take ΔD from this time on (s, the reference's clock) instead of the "
                   "detected final stationary state.")
@click.option("-o", "--output-dir", type=click.Path(), metavar="DIR",
              help="Also write fig11.png (Fig. 11), stiffness_errors.csv and stiffness.json "
                   "into DIR.")
@force_option
@json_option
@pass_app
def stiffness_command(app: App, reference: Path, loaded: tuple[Path, ...], mass_g: float | None,
                      gravity: float | None, force_n: float | None, at: float | None,
                      output_dir: str | None, overwrite: bool, as_json: bool) -> None:
    """Stiffness K = F/ΔD (Eq. 38) of loaded trajectories against an unloaded one (Fig. 11).

    The error is reference − loaded, over time; ΔD its vertical component (positive when the
    loaded end is lower) averaged over the final stationary state: from the first sample
    after which both end points stay within 0.1 mm of their mean over the last 0.2 s (or
    from --at). Trajectories are compared on the reference's samples within the time both
    cover (the loaded one interpolated onto them).

    \b
    Examples:
      cdmtool analyze stiffness --reference 1-unloaded.mcap --loaded 2-loaded.mcap --mass-g 100
      cdmtool analyze stiffness --reference ref.csv --loaded a.csv --loaded b.csv --force-n 1 --json
    """
    from cdmtool.analysis.trajectories import stiffness_results, stiffness_summary
    from cdmtool.io.analysis_inputs import force_of, read_trajectory
    from cdmtool.io.experiment_figures import stiffness_figure

    force = force_of(mass_g, force_n, gravity)
    if at is not None:
        from cdmtool.params import check_number

        check_number("--at", at, "s")
    folder = _output_dir(output_dir, STIFFNESS_FILES, overwrite)
    ref = (str(reference), *read_trajectory(reference))
    trajectories = [(str(p), *read_trajectory(p)) for p in loaded]
    results = stiffness_results(ref[1:], trajectories, force, at)
    summary = stiffness_summary(str(reference), results, force, at)
    written = []
    if folder is not None:
        from cdmtool.io.figures import save_figure
        from cdmtool.io.files import atomic_group, write_json, write_text

        targets = [folder / name for name in STIFFNESS_FILES]
        with atomic_group() as group:
            save_figure(stiffness_figure(ref, trajectories, results, force), targets[0], group)
            write_text(targets[1], _errors_csv(results), group)
            write_json(targets[2], summary, group)
        written = targets
    if as_json:
        emit_json(summary)
    else:
        click.echo(f"stiffness against {reference}, F = {force:.4g} N; {summary['stationary']}")
        rows = [{"loaded": e["loaded"], "d": e["delta_d_mm"], "k": e["stiffness_n_m"],
                 "from": e["stationary_from_s"]} for e in summary["loaded"]]
        click.echo(format_table(rows, [("loaded", "loaded", ""), ("d", "ΔD [mm]", ".3f"),
                                       ("k", "K [N/m]", ".2f"),
                                       ("from", "stationary from [s]", ".3f")]))
    for path in written:
        note(f"wrote {path}")


# --- report ---------------------------------------------------------------------------------













def _analyse_all(paths: list[str], config, jobs: int, raw_options: tuple
                 ) -> list[dict[str, Any]]:
    """:func:`analyse_for_report` of every log, in ``jobs`` worker processes; a progress bar
    over the logs at a terminal."""
    from cdmtool.cli.common import progress_bar
    from cdmtool.io.report_assembly import analyse_for_report

    bar = progress_bar(len(paths), "analysing") if len(paths) > 1 else None
    if bar is not None:
        bar.__enter__()
    try:
        if jobs <= 1 or len(paths) == 1:
            from cdmtool import interrupts

            parts = []
            for p in paths:
                interrupts.check()   # between logs: a stop signal's safe point
                parts.append(analyse_for_report(p, config, raw_options))
                if bar is not None:
                    bar.update(1)
            return parts
        import concurrent.futures as cf
        import multiprocessing

        from cdmtool import interrupts

        results: dict[int, dict[str, Any]] = {}
        # the workers start with Ctrl-C and SIGTERM blocked, then ignore them: a terminal's
        # Ctrl-C reaches the whole process group, and the stop is this process's to make
        from cdmtool.cli.common import WorkerPool

        workers = WorkerPool(min(jobs, len(paths)), multiprocessing.get_context("spawn"),
                             interrupts.unblock_ignored)
        with workers.executor as pool:
            with interrupts.blocked_for_children():
                futures = {pool.submit(analyse_for_report, p, config, raw_options): i
                           for i, p in enumerate(paths)}
            try:
                pending = set(futures)
                while pending:
                    interrupts.check()   # the safe point of a stop signal
                    done, pending = cf.wait(pending, timeout=0.05,
                                            return_when=cf.FIRST_COMPLETED)
                    for future in done:
                        results[futures[future]] = future.result()
                        if bar is not None:
                            bar.update(1)
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                workers.stop(signal.SIGKILL)   # they only compute: nothing of theirs is lost
                raise
        return [results[i] for i in range(len(paths))]
    finally:
        if bar is not None:
            bar.__exit__(None, None, None)


@analyze_group.command("report", short_help="One self-contained HTML report of many logs, and its JSON.")
@click.argument("logs", type=InputPath(), nargs=-1, required=True, metavar="LOG…")
@click.option("-o", "--output-dir", type=click.Path(), required=True, metavar="DIR",
              help="Folder for report.html and report.json.")
@click.option("-j", "--jobs", type=int, metavar="N",
              help="Worker processes (default: every core).")
@click.option("--profile", "profile", type=InputPath(), metavar="PROFILE.csv",
              help="The desired profile of the raw CAN logs among LOG… (run logs hold theirs).")
@click.option("--offset", type=float, metavar="SECONDS",
              help="Raw CAN logs: the profile's time 0, in s from each log's first frame "
                   "(default: each log's best fit).")
@click.option("--bus-channel", "bus_channels", metavar="NAME[,NAME…]",
              help="Raw CAN logs: their channel names in the bus map's order.")
@force_option
@json_option
@pass_app
def report_command(app: App, logs: tuple[Path, ...], output_dir: str, jobs: int | None,
                   profile: Path | None, offset: float | None, bus_channels: str | None,
                   overwrite: bool, as_json: bool) -> None:
    """One self-contained HTML page of run logs: velocity tracking (Fig. 9) of each, the
    stiffness (Fig. 11) of loaded runs against an unloaded one, the metadata.

    LOG… are run logs, or raw CAN logs with --profile. The page embeds its figures and opens
    with no network; report.json beside it holds the numbers. Several logs are analysed at
    once, one per core. The stiffness applies to logs
    of the same profile: each with a load (metadata load_g > 0) against the one without,
    F = m·g of its metadata (the three logs of `sim stiffness`).

    \b
    Examples:
      cdmtool analyze report logs/run.mcap -o out/report
      cdmtool analyze report logs/stiffness/*.mcap -o out/stiffness-report --json
    """
    from cdmtool.errors import InputError
    from cdmtool.io.analysis_inputs import is_raw_log_file
    from cdmtool.io.report import write_report
    from cdmtool.io.report_assembly import report_document, report_stiffness, report_summary
    from cdmtool.params import check_integer

    jobs = (os.cpu_count() or 1) if jobs is None else check_integer("--jobs", jobs, minimum=1)
    folder = _output_dir(output_dir, ("report.html", "report.json"), overwrite)
    paths = [str(p) for p in logs]
    if len(set(paths)) != len(paths):
        twice = next(p for i, p in enumerate(paths) if p in paths[:i])
        raise InputError(f"{twice} is given twice")
    channels = None if bus_channels is None else _channel_list(bus_channels)
    raw_options = [name for name, value in (("--profile", profile), ("--offset", offset),
                                            ("--bus-channel", bus_channels)) if value is not None]
    if raw_options and not any(is_raw_log_file(Path(p)) for p in paths):
        raise InputError(f"{raw_options[0]} applies to raw CAN logs, and LOG… are all run logs "
                         "(each holds its own profile and timing)")
    parts = _analyse_all(paths, app.config, jobs, (profile, offset, channels))
    failed = [p for p in parts if p["error"] is not None]
    if len(failed) == len(parts):
        from cdmtool.errors import InputError

        first = failed[0]["error"]
        raise InputError(first if len(parts) == 1 else f"no log could be analysed: {first}")
    stiffness, unmatched = report_stiffness(parts)
    summary = report_summary(parts, stiffness, unmatched)
    html_path, json_path = write_report(folder, report_document(parts, stiffness, unmatched),
                                        summary)
    if as_json:
        emit_json(summary)
    else:
        click.echo(f"report of {len(parts)} log{'s' if len(parts) != 1 else ''}: {html_path}")
    for p in failed:
        note(f"warning: {p['path']} not analysed: {p['error']}")
    note(f"wrote {html_path}")
    note(f"wrote {json_path}")


from cdmtool.cli.calibrate import calibrate_command  # noqa: E402  (its options in its module)

analyze_group.add_command(calibrate_command)
