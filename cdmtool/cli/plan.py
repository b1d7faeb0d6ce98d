"""``cdmtool plan``: cable velocity profiles by convolutional dynamic-jerk planning."""

from __future__ import annotations

import contextlib
import csv
import io
import sys
from pathlib import Path
from typing import Any

import click

from cdmtool.cli.common import (
    App,
    OnceOnlyGroup,
    emit_json,
    format_table,
    named_as_options,
    note,
    pass_app,
    progress_bar,
)
from cdmtool.cli.options import (
    FloatList,
    InputPath,
    NameList,
    OnceOnlyCommand,
    force_option,
    gravity_option,
    joints_option,
    json_option,
    limit_options,
    map_option,
    one_target,
    radians,
)
from cdmtool.planning.methods import METHODS

#: parameter name → the option that sets it (so errors name what the user typed)
OPTION_NAMES = {
    "v_max": "--vmax", "a_max": "--amax", "j_max": "--jmax", "k_a": "--ka", "k_j": "--kj",
    "rate": "--rate", "suppress_hz": "--suppress-hz", "sync": "--sync", "gravity": "--gravity",
}

#: every `plan move` parameter that describes the move → its job-file key (io/jobs.py), so that
#: a job file can say everything the command line can; a test keeps this complete
JOB_KEYS = {
    "displacements": "displacements", "vmax": "v_max", "amax": "a_max", "jmax": "j_max",
    "ka": "k_a", "kj": "k_j", "rate": "rate_hz", "sync": "sync", "suppress_hz": "suppress_hz",
    "method": "method", "compare": "compare", "to_joints": "to_joints_deg",
    "from_joints": "from_joints_deg", "to_point": "to_point_mm", "mapping": "slider_map",
    "gravity": "gravity",
}
#: `plan move` parameters about its outputs, not the move (`plan batch` has its own)
OUTPUT_PARAMS = ("output", "plot", "overwrite", "as_json")

CABLE_COLUMNS = (
    ("cable", "cable", "02d"),
    ("displacement_mm", "D [mm]", ".4f"),
    ("case", "case", ""),
    ("duration_s", "duration [s]", ".3f"),
    ("peak_velocity_mm_s", "peak v [mm/s]", ".4f"),
    ("peak_acceleration_mm_s2", "peak a [mm/s²]", ".4g"),
    ("peak_jerk_mm_s3", "peak j [mm/s³]", ".4g"),
    ("final_position_error_mm", "end error [mm]", ".2e"),
)




def build_request(app: App, displacements: list[float], vmax: float | None, amax: float | None,
                  jmax: float | None, ka: float | None, kj: float | None, rate: float | None,
                  sync: str | None, suppress_hz: float | None):
    """The move request from the options, the config filling what they leave out (the same
    rules as a job file's move: cdmtool.io.jobs.move_request)."""
    from cdmtool.io.jobs import move_request

    given = {"v_max": vmax, "a_max": amax, "j_max": jmax, "k_a": ka, "k_j": kj}
    with named_as_options(OPTION_NAMES):
        return move_request(app.config, displacements,
                            {k: v for k, v in given.items() if v is not None}, rate, sync,
                            suppress_hz)


def move_summary(main, others) -> dict[str, Any]:
    """The main profile's summary; with a comparison (planning.methods.Comparison), one entry
    per compared method in the order asked: its summary, or ``{method, error}`` if it failed
    (the message as the CLI prints errors, config keys in full)."""
    from cdmtool.config import full_config_keys

    summary = main.summary()
    outcomes = getattr(others, "outcomes", others)
    if outcomes:
        summary["comparison"] = {
            name: {"method": name, "error": full_config_keys(o)} if isinstance(o, str)
            else o.summary()
            for name, o in outcomes.items()}
    return summary


def _headline(summary: dict[str, Any]) -> str:
    if "error" in summary:
        return f"{summary['method']}: failed: {summary['error']}"
    text = f"{summary['method']}: {summary['duration_s']:.3f} s at {summary['rate_hz']:g} Hz"
    if summary.get("continuous_duration_s") is not None:
        text += f" (continuous {summary['continuous_duration_s']:.6f} s)"
    if "sync" in summary:
        text += f", {summary['sync']} sync"
    sup = summary.get("suppression")
    if sup:
        text += (f"\nsuppressing {sup['frequency_hz']:g} Hz with the {sup['box']} box "
                 f"(notch {sup['notch_hz']:.4g} Hz, {sup['attenuation_db']:.1f} dB, "
                 f"costs {sup['duration_cost_s']:.3f} s)")
    for text_note in summary.get("notes", []):
        text += f"\nnote: {text_note}"
    return text


def print_summary(summary: dict[str, Any]) -> None:
    click.echo(_headline(summary))
    click.echo(format_table(summary["cables"], CABLE_COLUMNS))
    for other in summary.get("comparison", {}).values():
        click.echo("")
        click.echo(_headline(other))
        if "cables" in other:
            click.echo(format_table(other["cables"], CABLE_COLUMNS))


def _write_outputs(main, others: dict, limits, output: Path | None, plot: Path | None,
                   title: str, summary: dict[str, Any]) -> list[Path]:
    """The profile, its sidecar (``summary``: the move's, see :func:`move_summary`) and the
    figure, written as one group: all or none of them."""
    from cdmtool.io.files import atomic_group

    written: list[Path] = []
    with atomic_group() as group:
        if output is not None:
            from cdmtool.io.profiles import profile_metadata, write_profile

            written += write_profile(main, output, profile_metadata(main, limits, summary),
                                     group)
        if plot is not None:
            from cdmtool.io.figures import plot_profiles

            suppression = main.details.get("suppression") or {}
            written.append(plot_profiles([main, *others.values()], plot, limits, title,
                                         suppression.get("frequency_hz"), group))
    return written


def _pose_move(app: App, cables: list[float], to_joints, from_joints, to_point, mapping: str,
               gravity: float):
    """The move between poses from the arm model (PoseMove), or None when -d gives the cables."""
    if cables:
        return None
    from cdmtool.model.poses import pose_move

    with named_as_options(OPTION_NAMES):
        return pose_move(app.config.arm, radians(to_joints), to_point,
                         radians(from_joints), mapping, gravity)


def _check_move_options(ctx: click.Context, cables: list[float], to_joints, to_point,
                        mapping: str, method: str, compare: tuple[str, ...]) -> None:
    """One target (-d, --to-joints or --to-point), and no option given that does not apply to
    the move (the rules of a job file's move: cdmtool.io.jobs.check_applicable)."""
    from cdmtool.io.jobs import check_applicable

    one_target((("-d/--displacement", cables), ("--to-joints", to_joints),
                ("--to-point", to_point)),
               "give the cable displacements with -d/--displacement D[,D…] (mm), or a pose with "
               "--to-joints or --to-point")
    typed = (click.core.ParameterSource.COMMANDLINE, click.core.ParameterSource.ENVIRONMENT)
    given = {JOB_KEYS[p] for p in JOB_KEYS if ctx.get_parameter_source(p) in typed}
    option = {JOB_KEYS[p.name]: "/".join(p.opts) for p in ctx.command.params
              if p.name in JOB_KEYS}
    check_applicable(given, pose=not cables, mapping=mapping, method=method, compare=compare,
                     name=option.__getitem__)


def _check_outputs(output: Path | None, plot: Path | None, overwrite: bool) -> None:
    """Refuse bad output names and places before planning (cdmtool.io.files.
    check_output_path), and files already there unless ``overwrite``, so that no work is done for
    files that cannot or must not be written."""
    from cdmtool.io.files import refuse_existing

    targets = []
    if output is not None:
        from cdmtool.io.profiles import check_profile_path, sidecar_path

        check_profile_path(output)
        if plot is not None and Path(plot) in (Path(output), sidecar_path(output)):
            from cdmtool.errors import InputError

            raise InputError(f"--plot {plot} would overwrite the profile or its sidecar")
        targets += [Path(output), sidecar_path(output)]
    if plot is not None:
        from cdmtool.io.figures import check_figure_path

        check_figure_path(plot)
        targets.append(Path(plot))
    refuse_existing(targets, overwrite)


@click.group("plan", cls=OnceOnlyGroup)
def plan_group() -> None:
    """Plan jerk-limited cable velocity profiles (convolutional dynamic-jerk planning)."""


@plan_group.command("move", cls=OnceOnlyCommand)
@click.option("-d", "--displacement", "displacements", type=FloatList(), multiple=True,
              metavar="D[,D…]",
              help="Cable displacements in mm, one per cable, either sign; comma-separated, "
                   "and the option may be repeated (cables 01, 02, … in order).")
@limit_options
@click.option("--method", type=click.Choice(METHODS), default="convolution", show_default=True,
              help="Planner of the profile written with -o.")
@click.option("--compare", type=NameList(METHODS), multiple=True, metavar="METHOD[,METHOD…]",
              help="Also plan with these methods (ruckig, jacobian) and report them beside it; "
                   "comma-separated, and the option may be repeated.")
@click.option("-o", "--output", type=click.Path(),
              metavar="PROFILE.csv", help="Write the profile (CSV, or Parquet for .parquet) and its JSON "
                   "sidecar PROFILE.json.")
@click.option("--plot", type=click.Path(), metavar="FIG.png",
              help="Draw velocity, acceleration and jerk of every cable (the paper's Fig. 5).")
@joints_option("--to-joints", help="Plan the 12 cables from the arm model: the pose to reach, "
               "joint angles in degrees.")
@joints_option("--from-joints", help="The pose the arm starts from (degrees; default straight).")
@click.option("--to-point", nargs=3, type=float, metavar="X Y Z",
              help="Plan the 12 cables to put the end point here (mm, base frame; by IK).")
@map_option
@gravity_option
@force_option
@json_option
@pass_app
def move(app: App, displacements: tuple[tuple[float, ...], ...], vmax, amax, jmax, ka, kj,
         rate, sync, suppress_hz, method: str, compare: tuple[tuple[str, ...], ...],
         output: str | None, plot: str | None, to_joints, from_joints, to_point, mapping: str,
         gravity: float, overwrite: bool, as_json: bool) -> None:
    """Plan one move of one or more cables.

    Give the cable displacements (-d), or a pose (--to-joints) or an end point (--to-point):
    then the arm model gives the 12 displacements from the start pose (--from-joints, default
    straight). The four displacement cases of the paper (ultra-long, long, medium, short)
    follow from the displacement and the limits; limits left out come from the config
    (`cdmtool config show`).

    \b
    Examples:
      cdmtool plan move -d 10
      cdmtool plan move -d 10,-5,2.5 --ka 2 --compare ruckig,jacobian --plot fig5.png
      cdmtool plan move -d 3,-1.5,-1.5 -d 0,0,0 --sync time -o move.csv --json
      cdmtool plan move --to-joints 0 20 0 0 0 15 0 0 --plot bend.png
      cdmtool plan move --to-point 380 0 60 --from-joints 0 -5 0 0 0 0 0 0 --json
    """
    from cdmtool.planning.methods import plan_with_comparison

    cables = [x for group in displacements for x in group]
    methods = tuple(dict.fromkeys(name for group in compare for name in group))
    _check_move_options(click.get_current_context(), cables, to_joints, to_point, mapping,
                        method, methods)
    pose = _pose_move(app, cables, to_joints, from_joints, to_point, mapping, gravity)
    if pose is not None:
        cables = pose.displacements.tolist()
    _check_outputs(output, plot, overwrite)  # on the paths as typed: '' and 'dir/' are not Path('.'), 'dir'
    output, plot = (None if p is None else Path(p) for p in (output, plot))
    request = build_request(app, cables, vmax, amax, jmax, ka, kj, rate, sync, suppress_hz)
    with named_as_options(OPTION_NAMES):
        main, others = plan_with_comparison(method, methods, request)
    summary = move_summary(main, others)
    if pose is not None:
        summary["pose"] = pose.summary()
    written = _write_outputs(main, others, request.limits, output, plot,
                             f"{len(cables)}-cable move", summary)
    if as_json:
        emit_json(summary)
    else:
        print_summary(summary)
    for path in written:
        note(f"wrote {path}")


SUMMARY_FIELDS = ("move", "method", "cable", "displacement_mm", "case", "duration_s",
                  "peak_velocity_mm_s", "peak_acceleration_mm_s2", "peak_jerk_mm_s3",
                  "final_position_error_mm")


def _summary_rows(name: str, summary: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for s in [summary, *summary.get("comparison", {}).values()]:
        # a compared method that failed has no cables (its error is in the JSON)
        rows += [{"move": name, "method": s["method"], **c} for c in s.get("cables", ())]
    return rows


#: the profile formats of `plan batch --format`
BATCH_FORMATS = ("csv", "parquet")


def _plan_and_write(entry, folder: Path, fmt: str, plot: bool) -> tuple[dict[str, Any], list[str]]:
    """Plan one move of a job and write its files into ``folder``; its summary and file names.

    Errors name the move."""
    from cdmtool.errors import CdmError
    from cdmtool.planning.methods import plan_with_comparison

    try:
        main, others = plan_with_comparison(entry.method, entry.compare, entry.request)
        summary = move_summary(main, others)
        if entry.pose is not None:
            summary["pose"] = entry.pose.summary()
        written = _write_outputs(main, others, entry.request.limits,
                                 folder / f"{entry.name}.{fmt}",
                                 folder / f"{entry.name}.png" if plot else None, entry.name,
                                 summary)
    except CdmError as e:
        raise type(e)(f"move {entry.name!r}: {e}") from None
    return summary, [p.name for p in written]


def _plan_chunk(chunk: list[tuple[int, Any]], folder: str, fmt: str, plot: bool) -> list:
    """A worker's task: (index, summary, file names) of each move of ``chunk``."""
    return [(index, *_plan_and_write(entry, Path(folder), fmt, plot)) for index, entry in chunk]


def _end_worker(signum, frame) -> None:
    import os

    os._exit(128 + signum)  # the main process removes what the worker was writing


def _init_worker() -> None:
    """Workers leave Ctrl-C to the main process, end at once on its SIGTERM (not through the
    note-only handlers they inherit from it: they have no safe point of their own), and keep
    freed memory."""
    import signal

    from cdmtool import interrupts
    from cdmtool.runtime.memory import keep_freed_memory

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _end_worker)
    interrupts.NOTE.clear()   # one the main process noted before the fork is its to act on
    keep_freed_memory()


def _plan_moves(moves: list, folder: Path, fmt: str, plot: bool, workers: int):
    """Plan and write every move into ``folder``, yielding (index, summary, files) as each is
    done (in any order): in this process, or in ``workers`` processes (forked) that get
    the moves in chunks. Closing the generator early stops the workers."""
    from cdmtool import interrupts

    indexed = list(enumerate(moves))
    if workers <= 1:
        for index, entry in indexed:
            interrupts.check()   # between moves: the safe point of a stop signal
            yield (index, *_plan_and_write(entry, folder, fmt, plot))
        return
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    # fork: the workers start at once with everything loaded (forkserver costs 1.3 s here);
    # safe because this process has started no threads of its own: pyarrow and matplotlib
    # are loaded by the workers only
    context = multiprocessing.get_context("fork" if sys.platform == "linux" else None)
    size = max(1, min(64, len(indexed) // (workers * 16)))
    chunks = [indexed[i:i + size] for i in range(0, len(indexed), size)]
    from cdmtool.cli.common import WorkerPool

    pool = WorkerPool(workers, context, _init_worker)
    executor = pool.executor
    finished = False
    try:
        pending = {executor.submit(_plan_chunk, chunk, str(folder), fmt, plot)
                   for chunk in chunks}
        while pending:
            interrupts.check()   # between chunks of moves: the safe point of a stop signal
            done, pending = wait(pending, timeout=0.05, return_when=FIRST_COMPLETED)
            for future in done:
                try:
                    results = future.result()
                except BrokenProcessPool:  # a worker was killed: as if interrupted
                    note("a worker process was killed")
                    raise KeyboardInterrupt from None
                yield from results
        finished = True
    finally:
        if not finished:   # stop the workers now (SIGTERM: they end at once, _init_worker)
            pool.stop()
        executor.shutdown(wait=True, cancel_futures=True)


def _summary_table(rows: list[dict[str, Any]]) -> str:
    table = io.StringIO()
    writer = csv.DictWriter(table, fieldnames=SUMMARY_FIELDS, extrasaction="ignore",
                            lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return table.getvalue()


def _plan_batch(moves: list, out: Path, fmt: str, plot: bool, workers: int,
                summary_path: Path) -> tuple[dict[int, tuple[dict[str, Any], list[str]]], bool]:
    """Plan and write every move into a staging folder of ``out``, then move the finished ones
    into ``out`` and write their summary (all of it, or on Ctrl-C / SIGTERM what is done);
    the moves done by index (summary, file names) and whether the batch was interrupted."""
    from cdmtool import interrupts
    from cdmtool.io.files import StagingDir, write_text

    done: dict[int, tuple[dict[str, Any], list[str]]] = {}
    interrupted = False
    staging = StagingDir(out)
    try:
        bar = progress_bar(len(moves), f"planning {len(moves)} moves") \
            if len(moves) >= 10 else None
        with bar if bar is not None else contextlib.nullcontext(), \
                contextlib.closing(_plan_moves(moves, staging.path, fmt, plot,
                                               workers)) as results:
            try:
                for index, summary, files in results:
                    done[index] = (summary, files)
                    if bar is not None:
                        bar.update(1)
            except KeyboardInterrupt:
                interrupted = True
        order = sorted(done)
        if order:   # what is done, even after a stop signal: published whole
            with interrupts.held():
                staging.publish([name for i in order for name in done[i][1]])
                rows = [row for i in order
                        for row in _summary_rows(moves[i].name, done[i][0])]
                write_text(summary_path, _summary_table(rows))
    finally:
        staging.discard()
    return done, interrupted


@plan_group.command("batch")
@click.argument("job", type=InputPath(), metavar="JOB.toml")
@click.option("-o", "--output-dir", type=click.Path(file_okay=False), metavar="DIR",
              help="Where the profiles go (default: out/<job name>).")
@click.option("--format", "fmt", type=click.Choice(BATCH_FORMATS), default="csv",
              show_default=True, help="Profile format: plain CSV, or Parquet with the same "
              "columns (smaller and faster for large batches).")
@click.option("-j", "--jobs", "workers", type=click.IntRange(min=1), metavar="N",
              help="Plan and write in N processes (default: one per core).")
@click.option("--plot", is_flag=True, help="Also draw a figure per move (DIR/<move>.png).")
@force_option
@json_option
@pass_app
def batch(app: App, job: Path, output_dir: str | None, fmt: str, workers: int | None,
          plot: bool, overwrite: bool, as_json: bool) -> None:
    """Plan every move of a job file: one profile per move and a summary CSV.

    The job file is TOML: optional [defaults], then one [[move]] table per move with a name,
    its displacements (mm) and optional limits and options (see profiles/*.toml and
    docs/log-formats.md). The whole job is checked, then planned and written into a hidden
    folder of DIR; the files appear in DIR only when every move is done, summary.csv last.
    Ctrl-C (or SIGTERM) keeps the moves already done, with a summary of them.

    \b
    Examples:
      cdmtool plan batch profiles/cases.toml -o out/cases --plot
      cdmtool plan batch many.toml --format parquet -j 4
      cdmtool plan batch jobs.toml --json > report.json
    """
    import os

    from cdmtool.io.files import check_output_dir, refuse_existing
    from cdmtool.io.jobs import load_job

    moves = load_job(job, app.config)
    out = check_output_dir(Path("out") / job.stem if output_dir is None else output_dir,
                           "output folder (-o/--output-dir)")
    suffixes = (f".{fmt}", ".json") + ((".png",) if plot else ())
    summary_path = out / "summary.csv"
    targets = [out / f"{m.name}{s}" for m in moves for s in suffixes] + [summary_path]
    refuse_existing(targets, overwrite)
    workers = min(workers or os.cpu_count() or 1, len(moves))
    done, interrupted = _plan_batch(moves, out, fmt, plot, workers, summary_path)
    order = sorted(done)
    reports = [{"name": moves[i].name, "files": [str(out / f) for f in done[i][1]],
                **done[i][0]} for i in order]
    if as_json:
        emit_json({"job": str(job), "output_dir": str(out),
                   "summary_csv": str(summary_path) if order else None,
                   "interrupted": interrupted, "moves": reports})
    else:
        for report in reports:
            click.echo(f"[{report['name']}] " + _headline(report))
            click.echo(format_table(report["cables"], CABLE_COLUMNS) + "\n")
    if interrupted:
        note(f"interrupted after {len(order)} of {len(moves)} moves: "
             + (f"wrote those and {summary_path}" if order else "wrote nothing"))
        from cdmtool import interrupts

        interrupts.check()   # names the signal, if one stopped it
        raise KeyboardInterrupt
    note(f"wrote {len(moves)} profile{'s' if len(moves) != 1 else ''} and {summary_path}")
