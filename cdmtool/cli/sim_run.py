"""``cdmtool sim run``: the impedance controller against the simulated arm (closed loop, 1 kHz
in simulated time), its run log, the velocity-error bands of Section 5.2 and Fig. 9.

Registered into the ``sim`` group at the end of :mod:`cdmtool.cli.sim`. Imports stay light at
module level (click, numpy): ``cdmtool plan`` must not load numba through the sim group.
"""

from __future__ import annotations

import math
import time as clock
from pathlib import Path
from typing import Any

import click
import numpy as np

from cdmtool.cli.common import (
    OnceOnlyCommand,
    emit_json,
    note,
    pass_app,
    progress_bar,
)
from cdmtool.cli import options
from cdmtool.cli.options import (
    InputPath,
    gravity_option,
    joints_option,
    json_option,
    one_target,
    plant_config_option,
    radians,
)

#: the control rate (Hz) a run plays its profile at
#: where run logs go by default, and the form of their names (local time, sorts by time)
LOG_FOLDER = Path("logs")
LOG_NAME = "%Y%m%d-%H%M%S-{kind}"
#: a run expected to take longer than this (s, wall clock) shows a progress bar on stderr
PROGRESS_AFTER_S = 1.0

OPTION_NAMES = {"load": "--load-g", "seed": "--seed", "gravity": "--gravity",
                "desired tension": "--desired-tension", "from_joints": "--from-joints",
                "settle time": "--settle-s"}



class DesiredTension(click.ParamType):
    """``model``, ``tare``, a tension in N (every cable) or an unloaded run log RUN.mcap."""

    name = "model|tare|N|RUN.mcap"

    def convert(self, value: Any, param: Any, ctx: Any) -> str | float | Path:
        if isinstance(value, (float, Path)) or value in ("auto", "model", "tare"):
            return value
        text = str(value).strip()
        if text.lower().endswith(".mcap"):
            return Path(text)
        try:
            return float(text)
        except ValueError:
            self.fail(f"{value!r} is not model, tare, a tension in N or a run log ending in "
                      f".mcap", param, ctx)

    def shell_complete(self, ctx: Any, param: Any, incomplete: str) -> list:
        from click.shell_completion import CompletionItem

        words = [CompletionItem(w) for w in ("model", "tare") if w.startswith(incomplete)]
        return words + [CompletionItem(incomplete, type="file")]


def default_log_path(now: float | None = None, folder: Path = LOG_FOLDER,
                     kind: str = "sim") -> Path:
    """``logs/YYYYMMDD-HHMMSS-sim.mcap`` (local time; ``kind`` "stream" for runs on the
    motors); a name already taken in the same second gets ``_2``, ``_3``… after the kind (so
    the names still sort by time)."""
    stem = clock.strftime(LOG_NAME.format(kind=kind), clock.localtime(now))
    path = folder / f"{stem}.mcap"
    k = 2
    while path.exists():
        path = folder / f"{stem}_{k}.mcap"
        k += 1
    return path


def _check_targets(profile_path: Path | None, to_joints, to_point) -> None:
    """One move: a PROFILE file, --to-joints or --to-point."""
    one_target((("PROFILE", profile_path), ("--to-joints", to_joints), ("--to-point", to_point)),
               "give the move: a PROFILE file (from `cdmtool plan move -o`), or a pose with "
               "--to-joints or --to-point")


def _check_outputs(log: str | None, plot: str | None, desired, kind: str = "sim"
                   ) -> tuple[Path, Path | None]:
    """The run log's and the figure's paths, checked before the run (an existing log is
    never overwritten)."""
    from cdmtool.errors import FileError, InputError
    from cdmtool.io.files import check_output_path

    log_path = default_log_path(kind=kind) if log is None else \
        check_output_path(log, (".mcap",), "run log")
    if log_path.exists():
        raise FileError(f"run log {log_path} already exists; choose another name")
    if log is None:
        from cdmtool.io.files import check_can_create_in

        check_can_create_in(log_path.parent, log_path)
    plot_path = None
    if plot is not None:
        from cdmtool.io.figures import check_figure_path

        plot_path = check_figure_path(plot)  # never a .mcap: it cannot be the log
    if isinstance(desired, Path) and desired.resolve() == log_path.resolve():
        raise InputError(f"--desired-tension {desired} is the run log this run writes")
    return log_path, plot_path


def _sidecar_joints(sidecar: dict[str, Any], key: str, shown: Path) -> np.ndarray | None:
    """A pose (rad) the profile's sidecar records (``pose.from_joints_deg`` or
    ``pose.to_joints_deg``), None if it records no pose."""
    from cdmtool.errors import InputError
    from cdmtool.params import check_finite

    pose = sidecar.get("pose")
    if pose is None:
        return None
    where = f"{shown.with_suffix('.json')}: pose.{key}"
    q = pose.get(key) if isinstance(pose, dict) else None
    if not isinstance(q, list) or len(q) != 8 \
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in q):
        raise InputError(f"{where} must be 8 numbers (degrees)")
    check_finite(q, lambda i: f"{where}[{i[0]}]")
    return radians(tuple(q))


def _profile_move(app, profile_path: Path, from_joints, known=None):
    """The profile of a file, the start pose and the target pose (rad, or None: straight with
    the sliders at 0): the sidecar's when it records them; --from-joints only where it agrees
    with it. ``known``: (start, sidecar) from :func:`_move_start`, if the caller asked first."""
    from cdmtool.io.profiles import read_profile
    from cdmtool.runtime.session import CONTROL_RATE_HZ

    start, sidecar = _move_start(app, profile_path, from_joints) if known is None else known
    profile, sidecar = read_profile(profile_path, app.config.arm, CONTROL_RATE_HZ, sidecar)
    return profile, start, _sidecar_joints(sidecar, "to_joints_deg", profile_path)


def _move_start(app, profile_path: Path | None, from_joints):
    """The pose a move starts from (rad), known before its profile is read or planned, and the
    profile's sidecar it came from (None for a pose move): a profile file's, as its sidecar
    records it (None: straight with the sliders at 0; --from-joints only where it agrees with
    it); a pose move's, --from-joints or straight (:func:`~cdmtool.model.poses.start_pose`)."""
    from cdmtool.errors import InputError

    if profile_path is None:
        from cdmtool.model.poses import start_pose

        return start_pose(app.config.arm, radians(from_joints)), None
    from cdmtool.io.profiles import read_sidecar

    sidecar = read_sidecar(profile_path)
    start = _sidecar_joints(sidecar, "from_joints_deg", profile_path)
    if from_joints is not None:
        if start is None:
            raise InputError(f"--from-joints does not apply to {profile_path}: its sidecar "
                             "records no pose, so its displacements are from the straight arm")
        if not np.allclose(radians(from_joints), start, rtol=0.0, atol=1e-9):
            raise InputError(f"--from-joints differs from the start pose {profile_path} was "
                             f"planned from ({' '.join(f'{math.degrees(q):g}' for q in start)} "
                             "deg): leave it out")
    return start, sidecar


def _check_travel(app, profile, start, gravity: float, shown: Path) -> None:
    """Every desired slider position of a profile file, from where the run starts (the sliders
    that hold the start pose, or 0), within ±arm.slider_travel: refused before the run (the
    run would stop on it as a fault)."""
    from cdmtool.model.parameters import check_slider_travel
    from cdmtool.model.poses import holding_slider_positions

    arm = app.config.arm
    x0 = np.zeros(profile.n_cables) if start is None else \
        holding_slider_positions(arm, start, gravity=gravity)[:profile.n_cables]
    check_slider_travel(x0 + profile.position, arm, f"{shown}: desired slider position")


def _pose_profile(app, to_joints, to_point, from_joints, gravity: float):
    """The move between poses, planned in-process as `plan move` plans it (convolution, the
    config's limits and sync, at the control rate); its start and target poses (rad)."""
    from cdmtool.cli.common import named_as_options
    from cdmtool.cli.plan import OPTION_NAMES as PLAN_OPTIONS, _pose_move, build_request
    from cdmtool.planning.methods import profile_by_method
    from cdmtool.runtime.session import CONTROL_RATE_HZ

    pose = _pose_move(app, [], to_joints, from_joints, to_point, "static", gravity)
    request = build_request(app, pose.displacements.tolist(), None, None, None, None, None,
                            CONTROL_RATE_HZ, None, None)
    with named_as_options(PLAN_OPTIONS):
        profile = profile_by_method("convolution", request)
    return profile, pose.from_joints, pose.to_joints


def _progress_bar():
    """A callback for simulate_run: after :data:`PROGRESS_AFTER_S` of wall time, a bar on
    stderr when it is a terminal (:func:`cdmtool.cli.common.progress_bar`); returns
    (callback, close)."""
    started = clock.monotonic()
    state: dict[str, Any] = {"bar": None, "done": 0}

    def progress(k: int, n: int) -> None:
        bar = state["bar"]
        if bar is None:
            if clock.monotonic() - started < PROGRESS_AFTER_S or k >= n or state["done"] < 0:
                return
            bar = state["bar"] = progress_bar(n, "simulating")
            if bar is None:  # not a terminal: no bar at all
                state["done"] = -1
                return
            bar.__enter__()
        bar.update(k - state["done"])
        state["done"] = k

    def close() -> None:
        if state["bar"] is not None:
            state["bar"].__exit__(None, None, None)

    return progress, close


def _target_end_point(app, run, goal: np.ndarray | None, gravity: float
                      ) -> np.ndarray | None:
    """Where the end point should be after the move: the unloaded arm's equilibrium at the
    final desired slider positions, found from ``goal`` (rad: the move's target pose where it
    is known, else straight); None if there is none (no error is then reported)."""
    from cdmtool.model.statics import static_equilibrium

    q0 = np.zeros(8) if goal is None else goal
    result = static_equilibrium(app.config.arm, run.x_desired[-1], 0.0, gravity, q_start=q0,
                                strict=False)
    return result.end_point if result.converged else None


def run_summary(run, bands: dict[str, Any], target: np.ndarray | None, load_g: float,
                impedance: bool) -> dict[str, Any]:
    """The `--json` object (docs/commands.md, `cdmtool sim run`)."""
    from cdmtool.analysis.tracking import paper_bands_note

    peak_t = np.abs(run.tension).max(axis=0)
    peak_i = np.abs(run.current).max(axis=0)
    cables = [{**c, "peak_tension_n": float(peak_t[i]), "peak_current_a": float(peak_i[i])}
              for i, c in enumerate(bands["cables"])]
    end = run.end_point[-1]
    return {
        "judged_error": bands["judged_error"],
        "errors": bands["errors"],
        "max_tracking_error_mm_s": bands["max_tracking_error_mm_s"],
        "max_deviation_mm_s": bands["max_deviation_mm_s"],
        "cables": cables,
        "modules": bands["modules"],
        "end_point_error_mm": None if target is None else float(np.linalg.norm(end - target)),
        "end_point_mm": end.tolist(),
        "target_end_point_mm": None if target is None else target.tolist(),
        "peak_tension_n": float(peak_t.max()),
        "peak_current_a": float(peak_i.max()),
        "log": None if run.log_path is None else str(run.log_path),
        "desired_tension_source": run.desired_source,
        "impedance": impedance,
        "load_g": load_g,
        "duration_s": float(run.time[-1]) if len(run.time) else 0.0,
        "stop_reason": run.stop_reason,
        "events": [{"time_s": t, "kind": k, "reason": r} for t, k, r in run.events],
        "notes": list(filter(None, [paper_bands_note(bands)])),
    }


def print_run(summary: dict[str, Any]) -> None:
    from cdmtool.cli.band_tables import band_tables, bands_heading, other_error_table

    click.echo(bands_heading(summary))
    click.echo(band_tables(summary, (("peak_t", "peak_tension_n", "T peak [N]", ".2f"),
                                     ("peak_i", "peak_current_a", "I peak [A]", ".3f"))))
    click.echo("")
    other = other_error_table(summary)
    if other:
        click.echo(other)
        click.echo("")
    click.echo(f"while moving: max tracking error |v − v_c| "
               f"{summary['max_tracking_error_mm_s']:.4f} mm/s, max deviation from the plan "
               f"|v − v_d| {summary['max_deviation_mm_s']:.4f} mm/s")
    end, target = summary["end_point_mm"], summary["target_end_point_mm"]
    point = "(" + ", ".join(f"{x:.3f}" for x in end) + ") mm"
    if target is None:
        click.echo(f"end point {point}; no end-point error: the unloaded arm has no "
                   "equilibrium on the final desired sliders")
    else:
        click.echo(f"end-point error {summary['end_point_error_mm']:.3f} mm (end {point}, "
                   "target (" + ", ".join(f"{x:.3f}" for x in target) + ") mm)")
    click.echo(f"peak tension {summary['peak_tension_n']:.2f} N, peak current "
               f"{summary['peak_current_a']:.3f} A; load {summary['load_g']:g} g, impedance "
               f"{'on' if summary['impedance'] else 'off'}, F_d from "
               f"{summary['desired_tension_source']}")
    click.echo(f"log: {summary['log']}")
    for line in summary["notes"]:
        note(f"note: {line}")
    for e in summary["events"]:
        if e["kind"] in ("fault", "warning"):
            note(f"warning: at {e['time_s']:.3f} s: {e['reason']}")


def impedance_preflight(app, impedance: bool | None):
    """M_d, B_d, K_d for the arm in use (:func:`~cdmtool.control.design.impedance_design`):
    with impedance on, checked (an unstable loop or a margin below control.min_margin is
    exit 3, before any run) and shown on stderr — β, the margin K_d/k − 1, the poles."""
    from cdmtool.control.design import impedance_design

    on = app.config.control.impedance if impedance is None else impedance
    design = impedance_design(app.config.control, app.config.arm)
    if on:
        design.check()
        note(f"impedance: {design.describe()}")
    return design


def move_options(verb: str, tare_help: str):
    """The options of a closed-loop run's move, shared by `sim run` and `stream`: PROFILE or
    --to-joints / --to-point, --from-joints, --impedance, --desired-tension (``verb``: what
    the command then does with the move; ``tare_help``: what a tare is for it)."""
    decorators = [
        click.argument("profile_path", metavar="[PROFILE.csv]", type=InputPath(),
                       required=False),
        joints_option("--to-joints", help="Plan the move to this pose (degrees) as `plan "
                      f"move` does, then {verb} it."),
        click.option("--to-point", nargs=3, type=float, metavar="X Y Z",
                     help="Plan the move that puts the end point here (mm, base frame; by "
                          "IK)."),
        joints_option("--from-joints", help="The pose the arm starts from (degrees; default "
                      "straight). With a PROFILE only the pose its sidecar records."),
        click.option("--impedance/--no-impedance", default=None,
                     help="Impedance control on or off (default: the config's "
                          "control.impedance)."),
        click.option("--desired-tension", "desired", type=DesiredTension(), default="auto",
                     metavar="model|tare|N|RUN.mcap",
                     show_default="model for a pose, else tare",
                     help="F_d: model (the unloaded arm's static tensions along the move), "
                          f"tare ({tare_help}), a constant in N, or the tensions of an "
                          "unloaded run log RUN.mcap."),
    ]

    def apply(f):
        for decorator in reversed(decorators):
            f = decorator(f)
        return f
    return apply


@click.command("run", cls=OnceOnlyCommand)
@move_options("run", "the tensions at rest before the move: taken with the load on, a tare "
              "hides the load, so the paper's loaded experiment needs model or a log")
@click.option("--load-g", type=float, default=0.0, show_default=True, metavar="GRAMS",
              help="Mass hung at the end point from the start, before the move [g] (the "
                   "paper's experiment: 100 g).")
@gravity_option
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the simulated sensors' noise.")
@click.option("-o", "--log", "log", type=click.Path(), metavar="RUN.mcap",
              help="The run log to write (default logs/YYYYMMDD-HHMMSS-sim.mcap); an existing "
                   "file is never overwritten.")
@click.option("--plot", type=click.Path(), metavar="FIG.png",
              help="Draw the paper's Fig. 9: velocity and acceleration of the 12 cables and "
                   "each module's velocity error with the paper's bands.")
@click.option("--settle-s", type=float, default=0.5, show_default=True, metavar="SECONDS",
              help="Rest before the move and after it [s] (a calibration run's rests: 3).")
@plant_config_option
@json_option
@pass_app
def run_command(app, profile_path: Path | None, to_joints, to_point, from_joints, load_g: float,
                gravity: float, impedance: bool | None, desired, seed: int, log: str | None,
                plot: str | None, settle_s: float, plant_config: Path | None,
                as_json: bool) -> None:
    """Run a move in closed loop on the simulated arm and report how it tracked.

    The impedance controller (Eqs. 28–37) drives the model of the arm at 1 kHz in simulated
    time, seeing only what the hardware gives (rotor counts, integer rpm, noisy tensions).
    The move is a PROFILE (CSV or Parquet from `cdmtool plan move -o`, at 1 kHz) or a pose,
    planned here as `plan move` plans it. The load hangs from the start, as in the paper;
    note that a tare (--desired-tension tare) taken with the load on sees no error, so it
    hides the load. Reports per cable and module the min, max and RMS velocity error in each
    phase (acceleration, constant, deceleration), the end-point error, the peak tension and
    current, and writes the run log (MCAP; `cdmtool log info`).

    \b
    Examples:
      cdmtool sim run move.csv
      cdmtool sim run --to-joints 0 20 0 0 0 15 0 0 --plot fig9.png
      cdmtool sim run --to-point 380 0 60 --load-g 100 --json -o loaded.mcap
    """
    from cdmtool.cli.common import named_as_options
    from cdmtool.params import check_nonnegative

    _check_targets(profile_path, to_joints, to_point)
    with named_as_options(OPTION_NAMES):
        check_nonnegative("load", load_g, "g")
        check_nonnegative("gravity", gravity, "m/s²")
        if isinstance(desired, float):
            check_nonnegative("desired tension", desired, "N")
        if seed < 0:
            from cdmtool.errors import InputError

            raise InputError(f"--seed must be ≥ 0 (got {seed})")
    log_path, plot_path = _check_outputs(log, plot, desired)
    plant = options.plant_config(plant_config)
    if profile_path is not None:
        profile, start, goal = _profile_move(app, profile_path, from_joints)
        _check_travel(app, profile, start, gravity, profile_path)
    else:
        profile, start, goal = _pose_profile(app, to_joints, to_point, from_joints, gravity)
    design = impedance_preflight(app, impedance)
    impedance = app.config.control.impedance if impedance is None else impedance
    from cdmtool.interrupts import Interrupted

    try:
        run = _simulate(app, profile, profile_path, start, load_g, gravity, impedance, desired,
                        seed, log_path, plant, settle_s)
    except Interrupted as stop:   # what it did until the signal, then exit 130
        run = getattr(stop, "result", None)
        if run is None or not len(run.time):
            note(f"sim run: {stop} before its first tick; nothing was simulated"
                 + (f" (its log: {log_path})" if run is not None and log_path.exists() else ""))
        else:
            _print_summary(_report(app, run, goal, gravity, load_g, impedance, design), as_json)
            note(f"sim run: {stop} at {run.time[-1]:.3f} s of the run (the summary above is "
                 f"of the ticks until then); zero current sent; wrote {log_path}")
        raise
    summary = _report(app, run, goal, gravity, load_g, impedance, design)
    _print_summary(summary, as_json)
    note(f"wrote {log_path}")
    if plot_path is not None:   # after the summary: a stop signal here leaves it printed
        _plot(run, plot_path, app, load_g, impedance)
        note(f"wrote {plot_path}")
    if summary["stop_reason"] != "done":
        from cdmtool.errors import SafetyStop

        # the checks and the reason of `stream` (cdmtool.runtime.faults): the same exit 8
        raise SafetyStop(f"the run stopped: {summary['stop_reason']} (zero current sent to "
                         f"every motor; its log: {log_path})")


def _print_summary(summary: dict[str, Any], as_json: bool) -> None:
    if as_json:
        emit_json(summary)
    else:
        print_run(summary)


def _simulate(app, profile, profile_path, start, load_g, gravity, impedance, desired, seed,
              log_path, plant=None, settle_s=0.5):
    """simulate_run with the progress bar (``plant``: a hidden arm's config for the plant;
    ``settle_s``: the rests before and after the move); Ctrl-C or SIGTERM stops it at the next
    chunk (the run ends safely, its log is closed, :class:`~cdmtool.interrupts.Interrupted`
    with the run so far)."""
    from cdmtool.cli.common import named_as_options
    from cdmtool.runtime.simulate import simulate_run

    progress, close = _progress_bar()
    try:
        with named_as_options(OPTION_NAMES):
            return simulate_run(profile, app.config, load_g=load_g, gravity=gravity,
                                impedance=impedance, desired_tension=desired,
                                from_joints=start, seed=seed, log_path=log_path,
                                profile_path=profile_path, progress=progress,
                                plant_config=plant, settle_s=settle_s)
    finally:
        close()


def _report(app, run, goal, gravity: float, load_g: float, impedance: bool, design):
    from cdmtool.analysis.tracking import error_bands, largest_errors, motion_phases

    limits = app.config.planner.limits
    phases = motion_phases(run.v_desired, run.a_desired, limits)
    bands = error_bands(run.time, run.v_desired, run.v_command, run.v, phases,
                        run.compensation)
    bands.update(largest_errors(run.v_desired, run.v_command, run.v, phases != 0))
    summary = run_summary(run, bands, _target_end_point(app, run, goal, gravity), load_g,
                          impedance)
    summary["impedance_design"] = design.summary() if impedance else None
    return summary


def _plot(run, plot_path: Path, app, load_g: float, impedance: bool) -> None:
    from cdmtool.analysis.tracking import motion_phases
    from cdmtool.io.loop_figures import plot_tracking

    phases = motion_phases(run.v_desired, run.a_desired, app.config.planner.limits)
    plot_tracking(plot_path, run.time, run.v, run.v_command, phases,
                  f"sim run: load {load_g:g} g, impedance {'on' if impedance else 'off'}")

