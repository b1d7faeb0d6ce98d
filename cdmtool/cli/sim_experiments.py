"""``cdmtool sim load`` and ``cdmtool sim stiffness``: the paper's experiments (Section 5.3).

Registered into the ``sim`` group at the end of :mod:`cdmtool.cli.sim`. Imports stay light at
module level (click, numpy): ``cdmtool plan`` must not load numba through the sim group.
"""

from __future__ import annotations

import math
from typing import Any

import click
import numpy as np

from cdmtool.cli.common import OnceOnlyCommand, emit_json, format_table, note, pass_app
from cdmtool.cli.options import FloatList, gravity_option, joints_option, json_option, radians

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
@json_option
@pass_app
def load_command(app, loads_g: tuple[float, ...], joints, gravity: float, as_json: bool) -> None:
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
    from cdmtool.model.experiments import largest_load, load_case
    from cdmtool.params import check_nonnegative

    for g in loads_g:
        check_nonnegative("--loads-g", g, "g")
    arm = app.config.arm
    kd = np.asarray(app.config.control.stiffness, dtype=float)
    q, x = _held_pose(app, joints, gravity)
    cases = [(load_case(arm, x, g, gravity, q), load_case(arm, x, g, gravity, q, kd))
             for g in loads_g]
    largest = largest_load(arm, x, gravity, q)
    largest_imp = largest_load(arm, x, gravity, q, kd)
    out = {
        "gravity_m_s2": gravity,
        "joints_deg": _vector(np.degrees(q)),
        "slider_positions_mm": _vector(x),
        "unloaded_tensions_n": _vector(cases[0][0].stiffness.unloaded.tensions) if cases else None,
        "loads": [{"load_g": plain.load_g, "force_n": float(-plain.stiffness.force_n[2]),
                   **_case_summary(plain), "impedance": _case_summary(imp)}
                  for plain, imp in cases],
        "largest_load_g": largest,
        "largest_load_impedance_g": largest_imp,
        "paper_limit_load_g": PAPER_LIMIT_LOAD_G,
    }
    if as_json:
        emit_json(out)
        return
    rows = []
    for plain, imp in cases:
        t = plain.stiffness.loaded.tensions
        rows.append({"load_g": plain.load_g, "deflection": plain.stiffness.deflection_along_load_mm,
                     "impedance": imp.stiffness.deflection_along_load_mm,
                     "max_t": t.max(), "min_t": t.min(),
                     "slack": ",".join(f"{c:02d}" for c in plain.stiffness.loaded.slack_cables),
                     **plain.margins, "holds": "yes" if plain.holds else "no"})
    click.echo("load experiment (Fig. 10), margins to the limits without impedance control")
    click.echo(format_table(rows, LOAD_COLUMNS))
    click.echo(f"largest load held within the limits: {largest:g} g without impedance control, "
               f"{largest_imp:g} g with it (at rest); the paper's limit load: "
               f"{PAPER_LIMIT_LOAD_G:g} g")
    for plain, _ in cases:
        for why in plain.violations:
            note(f"{plain.load_g:g} g: {why}")
