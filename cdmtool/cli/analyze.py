"""``cdmtool analyze``: velocity-error bands (Fig. 9) and stiffness (Fig. 11, Eq. 38) of
recorded runs, and HTML reports of them (issue 9).

Reading is in :mod:`cdmtool.io.analysis_inputs`, the analysis in :mod:`cdmtool.analysis`
(pure), the page in :mod:`cdmtool.io.report`; this module parses, calls and prints.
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
#: colours of loaded trajectories in Fig. 11 (the reference is blue)
LOADED_COLOURS = ("tab:red", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:pink",
                  "tab:olive", "tab:cyan")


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

def load_velocity(path: Path, config, profile: Path | None = None, offset: float | None = None,
                  bus_channels: tuple[str, ...] | None = None, progress=None,
                  figure: bool = True):
    """The :class:`~cdmtool.io.analysis_inputs.VelocityInput` of a run log (MCAP written by
    cdmtool) or a raw CAN log (with its ``profile``; ``progress(bytes)`` as it is read)."""
    from cdmtool.errors import FileError, InputError, UnknownChannel
    from cdmtool.io.analysis_inputs import RUN_LOG_VELOCITY_FIELDS, run_log_velocity

    if path.is_dir():
        raise FileError(f"cannot read {path}: it is a folder")
    if not path.exists():
        raise FileError(f"cannot read {path}: no such file")
    if path.suffix.lower() == ".mcap" and _is_run_log(path):
        for name, value in (("--profile", profile), ("--offset", offset),
                            ("--bus-channel", bus_channels)):
            if value is not None:
                raise InputError(f"{name} does not apply to run log {path}: its ticks hold the "
                                 "desired and the measured velocity")
        from cdmtool.runlog.reader import read_run_log

        return run_log_velocity(read_run_log(path, RUN_LOG_VELOCITY_FIELDS), config)
    from cdmtool.io.analysis_inputs import raw_log_velocity

    try:
        return raw_log_velocity(path, config, profile, offset, bus_channels, progress, figure)
    except UnknownChannel as e:
        raise e.with_option("--bus-channel") from None


def is_raw_log(path: Path) -> bool:
    """Whether ``path`` is read as a raw CAN log (not a cdmtool run log)."""
    return path.suffix.lower() != ".mcap" or not _is_run_log(path)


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


def _is_raw_log(path: Path) -> bool:
    """Whether ``path`` is a raw CAN log (a folder or a missing file is not: its own error
    says what it is)."""
    if not path.is_file():
        return False
    return path.suffix.lower() != ".mcap" or not _is_run_log(path)


def _is_run_log(path: Path) -> bool:
    """Whether an MCAP file is a cdmtool run log (its first records name /cdmtool/ topics or
    the cdmtool metadata), not a raw CAN recording; unreadable files count as run logs, so
    that the run-log reader reports what is wrong with them."""
    from cdmtool.io.analysis_inputs import mcap_is_raw_can

    return not mcap_is_raw_can(path)


def velocity_analysis(data, judged: str | None = None) -> tuple[dict[str, Any], Any]:
    """The summary (the `--json` object) and phases of a VelocityInput; ``judged``: the
    error the phase keys hold and the bands judge (default the tracking error where the
    input has v_c, else the deviation from the plan)."""
    from cdmtool.analysis.tracking import DEVIATION, TRACKING_ERROR
    from cdmtool.analysis.velocity import series_summary, tracking_summary
    from cdmtool.errors import InputError

    source = f"{data.source}: {data.path}"
    if judged == TRACKING_ERROR and data.v_command is None:
        raise InputError(f"--judge tracking: {data.path} holds no commanded velocity v_c "
                         f"({data.source}: currents, not v_c); its run log has it")
    if data.series is not None:
        summary = series_summary(list(data.series), data.lost, data.late, source,
                                 data.duration_s)
        phases = data.phases
    else:
        summary, phases = tracking_summary(
            data.time, data.v_desired, data.a_desired, data.v, data.limits, data.lost,
            data.late, source, data.v_command, data.compensation,
            TRACKING_ERROR if judged is None and data.v_command is not None
            else judged or DEVIATION)
    for entry, extra in zip(summary["cables"], data.cable_extra):
        entry.update(extra)
    if data.alignment is not None:
        summary["alignment"] = data.alignment
    summary["notes"] = list(data.notes)
    return summary, phases


def _judged_reference(data, summary: dict[str, Any]):
    """The velocity the judged error is measured against: v_c or v_d."""
    from cdmtool.analysis.tracking import TRACKING_ERROR

    return data.v_command if summary["judged_error"] == TRACKING_ERROR else data.v_desired


def velocity_figure(data, phases, summary: dict[str, Any], title: str = ""):
    from cdmtool.io.loop_figures import draw_tracking

    return draw_tracking(data.time - data.time[0], data.v, _judged_reference(data, summary),
                         phases, title or f"{data.path.name}: velocity tracking",
                         summary["judged_error"])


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
    from cdmtool.io.files import atomic_group, write_json, write_text
    from cdmtool.io.loop_figures import plot_tracking

    targets = [folder / name for name in VELOCITY_FILES]
    with atomic_group() as group:
        plot_tracking(targets[0], data.time - data.time[0], data.v,
                      _judged_reference(data, summary), phases,
                      f"{data.path.name}: velocity tracking", group, summary["judged_error"])
        judged = summary["judged_error"]
        write_text(targets[1], _phase_csv(summary["cables"], "cable",
                                          ("lost_frames", "late_frames"), judged), group)
        write_text(targets[2], _phase_csv(summary["modules"], "module", ("cables",), judged),
                   group)
        write_json(targets[3], summary, group)
    return targets


def alignment_text(a: dict[str, Any]) -> str:
    """A raw log's alignment (its summary's ``alignment``) in one line."""
    fit = "-" if a["fit"] is None else f"{a['fit']:.3f}"
    return (f"profile's time 0 at {a['offset_s']:+.4f} s from the log's first frame "
            f"({a['method']}); fit: RMS {a['rms_mm_s']:.4f} mm/s against the profile's "
            f"{a['moving_rms_mm_s']:.4f} mm/s over {a['moving_frames']} frames (ratio {fit}"
            f"{', POOR' if a['poor'] else ''})")


def print_velocity(summary: dict[str, Any]) -> None:
    from cdmtool.cli.band_tables import band_tables, bands_heading, other_error_table

    click.echo(bands_heading(summary))
    click.echo(band_tables(summary, (("lost", "lost_frames", "lost", "d"),
                                     ("late", "late_frames", "late", "d"))))
    click.echo("")
    other = other_error_table(summary)
    if other:
        click.echo(other)
        click.echo("")
    click.echo(f"{summary['duration_s']:.3f} s; frames lost {summary['lost_frames']}, late "
               f"{summary['late_frames']}; source: {summary['source']}")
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
    from cdmtool.analysis.velocity import exceeded, threshold_bands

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

def stiffness_results(reference: tuple[Any, Any], loaded: list[tuple[str, Any, Any]],
                      force_n: float, at: float | None) -> list[tuple[str, Any, Any]]:
    """(name, time, StiffnessResult) of each loaded trajectory (name, time, points) against
    ``reference`` (time, points)."""
    from cdmtool.analysis.trajectories import common_samples, stiffness_between
    from cdmtool.errors import InputError

    out = []
    for name, time, points in loaded:
        t, ref, moved = common_samples(*reference, time, points, f"loaded trajectory {name}")
        try:
            out.append((name, t, stiffness_between(t, ref, moved, force_n, at)))
        except InputError as e:
            raise InputError(f"loaded trajectory {name}: {e}") from None
    return out


STATIONARY_RULE = ("the final stationary state starts at the first sample after which both "
                   "end points stay within 0.1 mm of their mean over the last 0.2 s")


def stiffness_summary(reference: str, results, force_n: float, at: float | None
                      ) -> dict[str, Any]:
    return {
        "reference": reference,
        "force_n": force_n,
        "stationary": (f"from --at {at:g} s" if at is not None else STATIONARY_RULE),
        "loaded": [{"loaded": name, "delta_d_mm": r.final_error_mm, "force_n": r.force_n,
                    "stiffness_n_m": r.stiffness_n_m, "stationary_from_s": r.stationary_from_s}
                   for name, _, r in results],
    }


def stiffness_figure(reference: tuple[str, Any, Any], loaded, results, force_n: float):
    from cdmtool.io.experiment_figures import draw_trajectory_errors

    name, time, points = reference
    trajectories = [(f"reference: {name}", "tab:blue", time, points)]
    errors = []
    for i, ((label, t, p), (_, tr, r)) in enumerate(zip(loaded, results)):
        colour = LOADED_COLOURS[i % len(LOADED_COLOURS)]
        trajectories.append((f"loaded: {label}", colour, t, p))
        errors.append((label, colour, tr, r))
    return draw_trajectory_errors(trajectories, errors,
                                  f"stiffness K = F/ΔD (Eq. 38), F = {force_n:.4g} N")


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
    from cdmtool.io.analysis_inputs import force_of, read_trajectory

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

def analyse_for_report(path: str, config, raw_options: tuple = (None, None, None)
                       ) -> dict[str, Any]:
    """One log's part of a report (run in a worker process): its metadata, its velocity
    analysis and Fig. 9 as PNG, its end-point trajectory; ``error`` instead of what could not
    be read or analysed. ``raw_options``: (profile, offset, bus channels) for raw CAN logs."""
    from cdmtool.errors import CdmError
    from cdmtool.io.report import figure_png

    out: dict[str, Any] = {"path": path, "metadata": {}, "velocity": None, "figure": None,
                           "trajectory": None, "error": None}
    try:
        log = Path(path)
        raw = log.exists() and not log.is_dir() and is_raw_log(log)
        data = load_velocity(log, config, *(raw_options if raw else ()))
        out["metadata"] = data.metadata
        summary, phases = velocity_analysis(data)
        out["velocity"] = summary
        out["figure"] = figure_png(velocity_figure(data, phases, summary))
        if not raw:
            from cdmtool.io.analysis_inputs import read_trajectory

            try:
                out["trajectory"] = read_trajectory(log)
            except CdmError:
                pass  # no end point: no stiffness for this log
    except CdmError as e:
        out["error"] = str(e)
    return out


def _number(metadata: dict[str, str], key: str) -> float | None:
    try:
        return float(metadata[key])
    except (KeyError, ValueError):
        return None


def report_stiffness(parts: list[dict[str, Any]]
                     ) -> tuple[list[tuple[dict[str, Any], bytes | None]], list[str]]:
    """Stiffness between the logs of a report, where it applies: each loaded run (metadata
    load_g > 0) against the unloaded run (load_g = 0) of the same profile (profile_sha256),
    F = load_g·g of the loaded run's metadata. One (summary, Fig. 11 PNG) per unloaded run
    that has loaded ones, and the loaded runs without an unloaded one of their profile."""
    from cdmtool.errors import CdmError
    from cdmtool.io.report import figure_png
    from cdmtool.model.parameters import GRAVITY_M_S2

    analysed = [p for p in parts if p["error"] is None]
    usable = [p for p in analysed if p["trajectory"] is not None]
    refs = [p for p in usable if _number(p["metadata"], "load_g") == 0.0]
    loaded = [p for p in usable if (_number(p["metadata"], "load_g") or 0.0) > 0.0]
    # a loaded run without an end-point trajectory (a run on the arm) has no stiffness either
    loaded_all = [p for p in analysed if (_number(p["metadata"], "load_g") or 0.0) > 0.0]
    groups, matched = [], set()
    for ref in refs:
        sha = ref["metadata"].get("profile_sha256")
        same = [p for p in loaded if sha and p["path"] not in matched
                and p["metadata"].get("profile_sha256") == sha]
        if not same:
            continue
        matched |= {p["path"] for p in same}
        entries, figures_input, results = [], [], []
        force = None
        for p in same:
            f = _number(p["metadata"], "load_g") * 1e-3 * \
                (_number(p["metadata"], "gravity") or GRAVITY_M_S2)
            try:
                (_, t, r), = stiffness_results(ref["trajectory"],
                                               [(p["path"], *p["trajectory"])], f, None)
            except CdmError as e:
                entries.append({"loaded": p["path"], "error": str(e)})
                continue
            force = f if force is None else force
            impedance = {"true": "on", "false": "off"}.get(p["metadata"].get("impedance", ""),
                                                          "?")
            label = f"{Path(p['path']).name} (impedance {impedance})"
            results.append((label, t, r))
            figures_input.append((label, *p["trajectory"]))
            entries.append({"loaded": p["path"], "delta_d_mm": r.final_error_mm, "force_n": f,
                            "stiffness_n_m": r.stiffness_n_m,
                            "stationary_from_s": r.stationary_from_s})
        summary = {"reference": ref["path"], "stationary": STATIONARY_RULE, "loaded": entries}
        png = None
        if results:
            png = figure_png(stiffness_figure((Path(ref["path"]).name, *ref["trajectory"]),
                                              figures_input, results, force))
        groups.append((summary, png))
    return groups, [p["path"] for p in loaded_all if p["path"] not in matched]


def _velocity_html(part: dict[str, Any]) -> list[str]:
    from cdmtool.analysis.tracking import ERROR_NAMES, MOVING_PHASES
    from cdmtool.cli.band_tables import BAND_COLUMNS, band_rows
    from cdmtool.io.report import image, paragraph, table

    s = part["velocity"]
    judged = ERROR_NAMES[s["judged_error"]]
    out = [paragraph(f"{s['duration_s']:.3f} s; frames lost {s['lost_frames']}, late "
                     f"{s['late_frames']}; source: {s['source']}")]
    if "alignment" in s:
        out.append(paragraph(alignment_text(s["alignment"]),
                             "note" if s["alignment"]["poor"] else ""))
    out += [paragraph(meaning) for meaning in s.get("errors", {}).values()]
    out += [paragraph(f"note: {n}", "note") for n in s.get("notes", [])]
    out.append(image(part["figure"], f"Fig. 9 of {Path(part['path']).name}"))
    from cdmtool.analysis.tracking import PAPER_BANDS_MM_S

    def outside(entry):
        return any(entry[p]["samples"] and max(-entry[p]["min_mm_s"], entry[p]["max_mm_s"])
                   > PAPER_BANDS_MM_S[p] for p in MOVING_PHASES)

    out.append(table(band_rows(s["cables"], "cable", {"lost": "lost_frames",
                                                       "late": "late_frames"}),
                     [("cable", "cable", "02d"), *BAND_COLUMNS, ("lost", "lost", "d"),
                      ("late", "late", "d")],
                     f"{judged} [mm/s] per cable (shaded: outside the paper's bands, "
                     "±0.03 accelerating and decelerating, ±0.01 at constant velocity)",
                     [outside(c) for c in s["cables"]]))
    out.append(table(band_rows(s["modules"], "module"), [("module", "module", "d"),
                                                         *BAND_COLUMNS],
                     f"{judged} [mm/s] per module", [outside(m) for m in s["modules"]]))
    other = [k for k, v in s.get("errors", {}).items() if k != s["judged_error"]]
    for key in other:   # the error not judged, beside it
        view = [{"cable": c["cable"], **c[key]} for c in s["cables"]]
        out.append(table(band_rows(view, "cable"), [("cable", "cable", "02d"), *BAND_COLUMNS],
                         f"{ERROR_NAMES[key]} [mm/s] per cable (not judged)"))
    return out


def report_document(parts: list[dict[str, Any]], stiffness, unmatched: list[str]) -> str:
    """The page: the stiffness groups of :func:`report_stiffness`, then each log."""
    from cdmtool.io.report import heading, image, metadata_list, page, paragraph, table

    body = [paragraph(f"{len(parts)} log{'s' if len(parts) != 1 else ''}: "
                      + ", ".join(Path(p["path"]).name for p in parts))]
    if stiffness or unmatched:
        body.append(heading("Stiffness (Fig. 11, Eq. 38)", 2, "stiffness"))
    for summary, png in stiffness:
        body.append(paragraph(f"reference: {summary['reference']}; {summary['stationary']}"))
        if png is not None:
            body.append(image(png, "Fig. 11: trajectories and errors"))
        body.append(table(summary["loaded"],
                          [("loaded", "loaded", ""), ("delta_d_mm", "ΔD [mm]", ".3f"),
                           ("force_n", "F [N]", ".4g"), ("stiffness_n_m", "K [N/m]", ".2f"),
                           ("stationary_from_s", "stationary from [s]", ".3f"),
                           ("error", "error", "")], "stiffness of each loaded run"))
    without_trajectory = {p["path"] for p in parts if p["trajectory"] is None}
    for path in unmatched:
        why = "it holds no end-point trajectory (on the arm nothing measures the end point)" \
            if path in without_trajectory else "no unloaded log of its profile (metadata " \
            "load_g = 0, the same profile_sha256) in the report"
        body.append(paragraph(f"no stiffness for {path}: {why}", "note"))
    for i, part in enumerate(parts, start=1):
        body.append(heading(f"{Path(part['path']).name}", 2, f"log{i}"))
        if part["error"] is not None:
            body.append(paragraph(f"not analysed: {part['error']}", "error"))
            continue
        body.append(heading("Velocity tracking (Fig. 9)", 3))
        body += _velocity_html(part)
        if part["metadata"]:
            body.append(heading("Metadata", 3))
            body.append(metadata_list(part["metadata"]))
    return page("cdmtool report", body)


def _report_summary(parts, stiffness, unmatched: list[str]) -> dict[str, Any]:
    return {"logs": [{"path": p["path"], "error": p["error"], "velocity": p["velocity"],
                      "metadata": {k: v for k, v in p["metadata"].items() if k != "config"}}
                     for p in parts],
            "stiffness": [summary for summary, _ in stiffness],
            "stiffness_unmatched": unmatched}


def _analyse_all(paths: list[str], config, jobs: int, raw_options: tuple
                 ) -> list[dict[str, Any]]:
    """:func:`analyse_for_report` of every log, in ``jobs`` worker processes; a progress bar
    over the logs at a terminal."""
    from cdmtool.cli.common import progress_bar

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
    from cdmtool.io.report import write_report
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
    if raw_options and not any(_is_raw_log(Path(p)) for p in paths):
        raise InputError(f"{raw_options[0]} applies to raw CAN logs, and LOG… are all run logs "
                         "(each holds its own profile and timing)")
    parts = _analyse_all(paths, app.config, jobs, (profile, offset, channels))
    failed = [p for p in parts if p["error"] is not None]
    if len(failed) == len(parts):
        from cdmtool.errors import InputError

        first = failed[0]["error"]
        raise InputError(first if len(parts) == 1 else f"no log could be analysed: {first}")
    stiffness, unmatched = report_stiffness(parts)
    summary = _report_summary(parts, stiffness, unmatched)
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
