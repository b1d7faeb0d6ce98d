"""``cdmtool sim load`` and ``cdmtool sim stiffness``: the paper's experiments (Section 5.3).

Registered into the ``sim`` group at the end of :mod:`cdmtool.cli.sim`. Imports stay light at
module level (click, numpy): ``cdmtool plan`` must not load numba through the sim group.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click
import numpy as np

from cdmtool.cli.common import OnceOnlyCommand, emit_json, format_table, note, pass_app
from cdmtool.cli import options
from cdmtool.cli.options import (
    FloatList,
    gravity_option,
    joints_option,
    json_option,
    plant_config_option,
    radians,
)

#: the paper's load experiment (Fig. 10) and its limit load
PAPER_LOADS_G = (100.0, 200.0, 300.0, 500.0)
PAPER_LIMIT_LOAD_G = 500.0


def _vector(x: np.ndarray) -> list[float]:
    return [float(v) for v in np.ravel(x)]


def _held_pose(app, joints, gravity: float):
    """The pose (rad) and the sliders (mm) that hold it unloaded (the static map)."""
    from cdmtool.model.kinematics import check_joints
    from cdmtool.model.parameters import check_slider_travel
    from cdmtool.model.poses import holding_slider_positions

    arm = app.config.arm
    q = check_joints(radians(joints) if joints else np.zeros(8), arm)
    return q, check_slider_travel(holding_slider_positions(arm, q, gravity=gravity), arm)


def _case_summary(case) -> dict[str, Any]:
    if isinstance(case, str):  # no equilibrium found
        return {"holds": False, "violations": [case]}
    loaded = case.stiffness.loaded
    return {
        "deflection_mm": _vector(case.stiffness.deflection_mm),
        "deflection_along_load_mm": case.stiffness.deflection_along_load_mm,
        "stiffness_n_m": case.stiffness.stiffness_n_per_m,
        "loaded_end_point_mm": _vector(loaded.end_point),
        "loaded_joints_deg": _vector(np.degrees(loaded.joints)),
        "tensions_n": _vector(loaded.tensions),
        "slider_positions_mm": _vector(case.slider_positions_mm),
        "slack_cables": list(loaded.slack_cables),
        "margins": dict(case.margins),
        "holds": case.holds,
        "violations": list(case.violations),
    }


def _arm_points(arm, q: np.ndarray) -> np.ndarray:
    """The joint centres and the end point of the arm at pose q (mm), (9, 3)."""
    from cdmtool.model.kinematics import forward_kinematics

    return forward_kinematics(q, arm)[:, :3, 3]


def _plot_load(arm, q: np.ndarray, loads_g, cases, path):
    from cdmtool.io.experiment_figures import plot_load

    panels = []
    for g, (plain, imp) in zip(loads_g, cases):
        shapes = {key: None if isinstance(case, str)
                  else _arm_points(arm, case.stiffness.loaded.joints)
                  for key, case in (("loaded", plain), ("impedance", imp))}
        panels.append({"load_g": g, "holds": not isinstance(plain, str) and plain.holds,
                       "unloaded": _arm_points(arm, q), **shapes})
    return plot_load(panels, path)


LOAD_COLUMNS = (
    ("load_g", "load [g]", "g"),
    ("deflection", "ΔD [mm]", ".3f"),
    ("impedance", "ΔD imp. [mm]", ".3f"),
    ("max_t", "T max [N]", ".1f"),
    ("min_t", "T min [N]", ".1f"),
    ("slack", "slack", ""),
    ("tension", "to T lim. [N]", ".1f"),
    ("joints", "to joint lim. [°]", ".2f"),
    ("slider_travel", "to travel [mm]", ".2f"),
    ("current", "to I lim. [A]", ".2f"),
    ("holds", "holds", ""),
)


@click.command("load", cls=OnceOnlyCommand)
@click.option("--loads-g", type=FloatList(), default=",".join(f"{g:g}" for g in PAPER_LOADS_G),
              show_default=True, metavar="G[,G…]",
              help="Masses hung at the end point, grams, separated by commas (the paper's "
                   "Fig. 10: 100, 200, 300 and 500 g).")
@joints_option(help="Pose the arm holds, degrees (default straight, as in the paper); the "
               "sliders are set to hold it unloaded (the static map).")
@gravity_option
@click.option("--plot", type=click.Path(), metavar="FIG.png",
              help="Draw Fig. 10: a side view of the arm under each load, unloaded and loaded "
                   "without and with impedance control.")
@json_option
@pass_app
def load_command(app, loads_g: tuple[float, ...], joints, gravity: float, plot: str | None,
                 as_json: bool) -> None:
    """The load experiment of Fig. 10 on the arm model (statics).

    Per load: the end point's deflection, the cable tensions, the slack cables and the margin
    to every limit (495 N per cable, the joint limits, the slider travel, the current that pulls
    the tightest cable in; the self-locking screws hold at zero current), without impedance
    control as in the paper's load experiment, with the deflection under impedance control at
    rest beside it (e = ΔF/K_d, the config's K_d). Then the largest load the arm holds within
    its limits, to 1 g, both ways, beside the paper's limit load of 500 g. A slack cable is
    listed but is not a limit.

    \b
    Examples:
      cdmtool sim load
      cdmtool sim load --loads-g 50,150,250 --json
    """
    from cdmtool.control.design import impedance_design
    from cdmtool.errors import ModelError
    from cdmtool.model.experiments import largest_load, load_case
    from cdmtool.model.statics import static_equilibrium
    from cdmtool.params import check_number

    for g in loads_g:
        check_number("--loads-g", g, "g", minimum=0.0, exclusive=True)
    check_number("--gravity", gravity, "m/s²", minimum=0.0, exclusive=True)
    if plot is not None:
        from cdmtool.io.figures import check_figure_path

        plot = check_figure_path(plot)
    arm = app.config.arm
    kd = impedance_design(app.config.control, arm).stiffness
    q, x = _held_pose(app, joints, gravity)

    def case(load: float, impedance):
        try:
            return load_case(arm, x, load, gravity, q, impedance)
        except ModelError as e:  # the model finds no equilibrium: the arm does not hold it
            return str(e)

    cases = [(case(g, None), case(g, kd)) for g in loads_g]
    largest = largest_load(arm, x, gravity, q)
    largest_imp = largest_load(arm, x, gravity, q, kd)
    out = {
        "gravity_m_s2": gravity,
        "joints_deg": _vector(np.degrees(q)),
        "slider_positions_mm": _vector(x),
        "unloaded_tensions_n": _vector(static_equilibrium(arm, x, 0.0, gravity,
                                                          q_start=q).tensions),
        "loads": [{"load_g": g, "force_n": g * 1e-3 * gravity,
                   **_case_summary(plain), "impedance": _case_summary(imp)}
                  for g, (plain, imp) in zip(loads_g, cases)],
        "largest_load_g": largest,
        "largest_load_impedance_g": largest_imp,
        "paper_limit_load_g": PAPER_LIMIT_LOAD_G,
    }
    if plot is not None:
        out["figure"] = str(_plot_load(arm, q, loads_g, cases, plot))
    if as_json:
        emit_json(out)
        return
    rows = []
    for g, (plain, imp) in zip(loads_g, cases):
        row: dict[str, Any] = {"load_g": g, "holds": "no"}
        if not isinstance(imp, str):
            row["impedance"] = imp.stiffness.deflection_along_load_mm
        if not isinstance(plain, str):
            t = plain.stiffness.loaded.tensions
            row.update(deflection=plain.stiffness.deflection_along_load_mm, max_t=t.max(),
                       min_t=t.min(), slack=",".join(f"{c:02d}" for c in
                                                      plain.stiffness.loaded.slack_cables),
                       holds="yes" if plain.holds else "no", **plain.margins)
        rows.append(row)
    click.echo("load experiment (Fig. 10), margins to the limits without impedance control")
    click.echo(format_table(rows, LOAD_COLUMNS))
    click.echo(f"largest load held within the limits: {largest:g} g without impedance control, "
               f"{largest_imp:g} g with it (at rest); the paper's limit load: "
               f"{PAPER_LIMIT_LOAD_G:g} g")
    if plot is not None:
        click.echo(f"figure: {plot}")
    for g, (plain, _) in zip(loads_g, cases):
        for why in _case_summary(plain)["violations"]:
            note(f"{g:g} g: {why}")


#: the paper's figures of Section 5.3 (100 g): errors (mm) and stiffness with F = 1 N (N/m)
PAPER_ERRORS_MM = (16.81, 1.96)
PAPER_STIFFNESS_N_M = (59.49, 510.20)
#: the run logs and the figure the experiment writes into its folder
STIFFNESS_FILES = ("1-unloaded.mcap", "2-loaded.mcap", "3-impedance.mcap", "fig11.png")


def _stiffness_targets(output_dir: str | None) -> tuple[Path, ...]:
    """The four files to write in the folder (default logs/YYYYMMDD-HHMMSS-stiffness), checked
    before any run: none may exist (a run log is never overwritten)."""
    import time as clock

    from cdmtool.errors import FileError
    from cdmtool.io.files import check_output_dir

    if output_dir is None:
        stem = Path("logs") / clock.strftime("%Y%m%d-%H%M%S-stiffness", clock.localtime())
        folder, k = stem, 2
        while folder.exists():
            folder, k = stem.with_name(f"{stem.name}_{k}"), k + 1
    else:
        folder = check_output_dir(output_dir, "-o/--output-dir folder")
    targets = tuple(folder / name for name in STIFFNESS_FILES)
    for target in targets:
        if target.exists() or target.is_symlink():
            raise FileError(f"{target} exists: the experiment never overwrites a run log or its "
                            "figure (give another -o/--output-dir)")
    return targets


def _stiffness_summary(result, logs, figure) -> dict[str, Any]:
    k1_paper, k2_paper = result.paper_stiffness_n_m
    return {
        "load_g": result.load_g,
        "gravity_m_s2": result.gravity,
        "force_n": result.force_n,
        "bend_deg": _vector(result.bend_deg),
        "error_1_mm": result.error_1.final_error_mm,
        "error_2_mm": result.error_2.final_error_mm,
        "stiffness_1_n_m": result.error_1.stiffness_n_m,
        "stiffness_2_n_m": result.error_2.stiffness_n_m,
        "stiffness_1_paper_convention_n_m": k1_paper,
        "stiffness_2_paper_convention_n_m": k2_paper,
        # each error from its own run's final stationary state, as `analyze stiffness` of
        # the same logs reports it; and the later of the two
        "stationary_from_1_s": result.error_1.stationary_from_s,
        "stationary_from_2_s": result.error_2.stationary_from_s,
        "stationary_from_s": max(result.error_1.stationary_from_s,
                                 result.error_2.stationary_from_s),
        "duration_s": float(result.runs[0].time[-1]),
        "paper": {"error_1_mm": PAPER_ERRORS_MM[0], "error_2_mm": PAPER_ERRORS_MM[1],
                  "stiffness_1_n_m": PAPER_STIFFNESS_N_M[0],
                  "stiffness_2_n_m": PAPER_STIFFNESS_N_M[1]},
        "logs": [str(p) for p in logs],
        "figure": str(figure),
    }


@click.command("stiffness", cls=OnceOnlyCommand)
@click.option("--load-g", type=float, default=100.0, show_default=True, metavar="GRAMS",
              help="Mass hung at the end point for runs 2 and 3 [g] (the paper: 100 g).")
@click.option("--move", nargs=8, type=float, metavar="Q1 … Q8",
              help="The pose the arm bends up to from straight and returns from, degrees "
                   "(default 0 4 0 0 0 4 0 0: pitch joints 2 and 6 by 4°).")
@click.option("-o", "--output-dir", type=click.Path(), metavar="DIR",
              help="Folder for the three run logs and fig11.png (default "
                   "logs/YYYYMMDD-HHMMSS-stiffness); existing files there are never "
                   "overwritten.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the simulated sensors' noise (the same for the three runs).")
@click.option("--settle-s", type=float, metavar="SECONDS",
              help="The rests before and after the move [s] (default 3): longer for an arm "
                   "whose loaded runs come to rest later (a slower impedance, more friction).")
@gravity_option
@plant_config_option
@json_option
@pass_app
def stiffness_command(app, load_g: float, move, output_dir: str | None, seed: int,
                      settle_s: float | None, gravity: float, plant_config: Path | None,
                      as_json: bool) -> None:
    """The dynamic stiffness experiment of Section 5.3 (Fig. 11) on the simulated closed loop.

    The arm bends upward from straight, holds 0.5 s and returns to straight, three times:
    (1) unloaded, (2) with the load at the end, impedance control off, (3) with the load,
    impedance control on. The load hangs from the start, before the move, as in the paper, so
    runs 2 and 3 take their desired tensions from run 1's log (the unloaded arm's), never from a
    tare with the load on, which would see no error. Error 1 = trajectory 1 − 2 and
    error 2 = 1 − 3 (vertical) at the final stationary state (from the last sample where the end
    point moves faster than 0.5 mm/s over 0.1 s, on both trajectories), and K = F/ΔD (Eq. 38)
    with F = m·g; the paper took F = 1 N for 100 g (59.49 and 510.20 N/m for its 16.81 and
    1.96 mm), shown beside it.

    \b
    Examples:
      cdmtool sim stiffness
      cdmtool sim stiffness --load-g 50 --move 0 3 0 0 0 0 0 0 -o out/stiffness --json
    """
    from cdmtool.cli.sim_run import _progress_bar
    from cdmtool.control.design import impedance_design
    from cdmtool.io.experiment_figures import plot_stiffness
    from cdmtool.io.files import atomic_group
    from cdmtool.model.kinematics import check_joints
    from cdmtool.params import check_integer, check_number
    from cdmtool.runtime.stiffness_experiment import SETTLE_S, run_stiffness_experiment

    check_number("--load-g", load_g, "g", minimum=0.0, exclusive=True)
    check_number("--gravity", gravity, "m/s²", minimum=0.0, exclusive=True)
    check_integer("--seed", seed, minimum=0)
    settle_s = SETTLE_S if settle_s is None else \
        check_number("--settle-s", settle_s, "s", minimum=0.0, exclusive=True, maximum=600.0)
    bend = None if move is None else check_joints(radians(move), app.config.arm)
    design = impedance_design(app.config.control, app.config.arm)
    design.check()  # run 3's impedance, before runs 1 and 2
    plant = options.plant_config(plant_config)
    targets = _stiffness_targets(output_dir)
    progress, close = _progress_bar()
    with atomic_group() as group:
        logs = [Path(group.temporary(t)) for t in targets[:3]]
        for log in logs:  # the run log writer creates its file itself (and refuses one)
            log.unlink()
        try:
            result = run_stiffness_experiment(app.config, load_g, bend, gravity, seed,
                                              tuple(logs), settle_s=settle_s,
                                              progress=progress, plant_config=plant)
        finally:
            close()
        plot_stiffness(result, targets[3], group)
    out = _stiffness_summary(result, targets[:3], targets[3])
    out["impedance"] = design.summary()
    if as_json:
        emit_json(out)
        return
    k1p, k2p = result.paper_stiffness_n_m
    click.echo(f"dynamic stiffness, {result.load_g:g} g at the end, F = m·g = "
               f"{result.force_n:.3f} N; ΔD from each run's final stationary state on")
    rows = [
        {"what": "error 1 (no impedance)", "mm": out["error_1_mm"],
         "k": out["stiffness_1_n_m"], "kp": k1p, "paper_mm": PAPER_ERRORS_MM[0],
         "paper_k": PAPER_STIFFNESS_N_M[0], "from": out["stationary_from_1_s"]},
        {"what": "error 2 (impedance)", "mm": out["error_2_mm"],
         "k": out["stiffness_2_n_m"], "kp": k2p, "paper_mm": PAPER_ERRORS_MM[1],
         "paper_k": PAPER_STIFFNESS_N_M[1], "from": out["stationary_from_2_s"]},
    ]
    click.echo(format_table(rows, [("what", "", ""), ("mm", "ΔD [mm]", ".2f"),
                                   ("k", "K=mg/ΔD [N/m]", ".2f"),
                                   ("kp", "K=1N/ΔD [N/m]", ".2f"),
                                   ("paper_mm", "paper ΔD [mm]", ".2f"),
                                   ("paper_k", "paper K [N/m]", ".2f"),
                                   ("from", "stationary from [s]", ".3f")]))
    click.echo(f"impedance (run 3): {design.describe()}")
    click.echo(f"logs: {', '.join(str(p) for p in targets[:3])}")
    click.echo(f"figure: {targets[3]}")
