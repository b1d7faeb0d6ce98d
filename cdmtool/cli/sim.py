"""``cdmtool sim``: the tendon-arm model without a controller (kinematics, cables, statics)."""

from __future__ import annotations

import math
from typing import Any

import click
import numpy as np

from cdmtool.cli.common import App, OnceOnlyGroup, emit_json, format_table, pass_app
from cdmtool.cli.options import (
    gravity_option,
    joints_option,
    json_option,
    map_option,
    radians,
)

CABLE_COLUMNS = (
    ("cable", "cable", "02d"),
    ("module", "module", "d"),
    ("length_mm", "length [mm]", ".4f"),
    ("change_mm", "change [mm]", ".4f"),
)










def _vector(x: np.ndarray) -> list[float]:
    return [float(v) for v in np.ravel(x)]


def _point(x: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in x) + ")"


def _joints_line(q: np.ndarray) -> str:
    return " ".join(f"{math.degrees(v):.3f}" for v in q)


@click.group("sim", cls=OnceOnlyGroup)
def sim_group() -> None:
    """The tendon-arm model: kinematics, cable lengths, inverse kinematics, statics.

    Angles on the command line are in degrees; lengths in mm; forces in N. Frames: the base
    frame's origin is at universal joint 1, +x along the straight arm, +z up (docs/arm-model.md).
    """


@sim_group.command("fk")
@joints_option(required=True)
@json_option
@pass_app
def fk(app: App, joints: tuple[float, ...], as_json: bool) -> None:
    """End point and D-H frames of a pose (Eqs. 1–2).

    \b
    Examples:
      cdmtool sim fk --joints 0 0 0 0 0 0 0 0
      cdmtool sim fk --joints 10 20 0 -15 0 5 0 0 --json
    """
    from cdmtool.model.kinematics import check_joints, forward_kinematics

    arm = app.config.arm
    q = check_joints(radians(joints), arm)
    frames = forward_kinematics(q, arm)
    out = {
        "joints_deg": list(joints),
        "end_point_mm": _vector(frames[-1, :3, 3]),
        "frames": [{"frame": i, "origin_mm": _vector(f[:3, 3]),
                    "rotation": [_vector(row) for row in f[:3, :3]]}
                   for i, f in enumerate(frames)],
    }
    if as_json:
        emit_json(out)
        return
    click.echo(f"end point: {_point(frames[-1, :3, 3])} mm")
    rows = [{"frame": i, "x": f[0, 3], "y": f[1, 3], "z": f[2, 3]} for i, f in enumerate(frames)]
    click.echo(format_table(rows, [("frame", "D-H frame", "d"), ("x", "x [mm]", ".3f"),
                                   ("y", "y [mm]", ".3f"), ("z", "z [mm]", ".3f")]))


@sim_group.command("cables")
@joints_option(required=True)
@json_option
@pass_app
def cables(app: App, joints: tuple[float, ...], as_json: bool) -> None:
    """Cable lengths, their change from the straight arm, and the 12×8 cable Jacobian.

    The length of a cable is the sum of its straight hole-to-hole segments across every joint
    it crosses, plus its fixed run from the slider; the Jacobian is ∂l/∂q in mm per radian.

    \b
    Examples:
      cdmtool sim cables --joints 10 0 0 0 0 0 0 0
      cdmtool sim cables --joints 10 20 0 -15 0 5 0 0 --json
    """
    from cdmtool.model.cables import cable_lengths_and_jacobian, straight_cable_lengths
    from cdmtool.model.kinematics import check_joints
    from cdmtool.model.parameters import cable_module

    arm = app.config.arm
    q = check_joints(radians(joints), arm)
    lengths, jac = cable_lengths_and_jacobian(q, arm)
    change = lengths - straight_cable_lengths(arm)
    out = {
        "joints_deg": list(joints),
        "cable_lengths_mm": _vector(lengths),
        "length_change_mm": _vector(change),
        "jacobian_mm_per_rad": [_vector(row) for row in jac],
    }
    if as_json:
        emit_json(out)
        return
    rows = [{"cable": c + 1, "module": cable_module(c + 1), "length_mm": lengths[c],
             "change_mm": change[c], **{f"j{j + 1}": jac[c, j] for j in range(jac.shape[1])}}
            for c in range(lengths.size)]
    columns = list(CABLE_COLUMNS) + [(f"j{j + 1}", f"dl/dq{j + 1}", ".3f")
                                     for j in range(jac.shape[1])]
    click.echo("cable lengths and Jacobian (dl/dq in mm/rad)")
    click.echo(format_table(rows, columns))


@sim_group.command("ik")
@click.option("--target", nargs=3, type=float, required=True, metavar="X Y Z",
              help="End point to reach, mm in the base frame.")
@joints_option("--from-joints", help="Start pose in degrees (default straight); the solution "
               "stays near it, and the cable displacements are from it.")
@map_option
@gravity_option
@json_option
@pass_app
def ik(app: App, target: tuple[float, float, float], from_joints, mapping: str, gravity: float,
       as_json: bool) -> None:
    """Joint angles that put the end point on a target, and the cable displacements.

    The arm is redundant (8 joints for 3 coordinates): damped least squares within the joint
    limits, pulled toward the start pose. A target out of reach is an error (exit 6).

    \b
    Examples:
      cdmtool sim ik --target 380 0 60
      cdmtool sim ik --target 350 80 40 --from-joints 5 5 0 0 0 0 0 0 --json
    """
    from cdmtool.errors import InputError
    from cdmtool.model.poses import pose_move

    given = click.get_current_context().get_parameter_source("gravity")
    if mapping == "kinematic" and given == click.core.ParameterSource.COMMANDLINE:
        raise InputError("--gravity applies only to --map static (the kinematic map ignores "
                         "the arm's weight)")
    move = pose_move(app.config.arm, to_point=target, from_joints=radians(from_joints),
                     mapping=mapping, gravity=gravity)
    result = move.ik
    out = {
        "target_mm": list(target),
        "joints_deg": _vector(np.degrees(result.joints)),
        "end_point_mm": _vector(result.end_point),
        "residual_mm": result.residual,
        "iterations": result.iterations,
        "slider_map": mapping,
        "cable_displacements_mm": _vector(move.displacements),
    }
    if as_json:
        emit_json(out)
        return
    click.echo(f"joints [deg]: {_joints_line(result.joints)}")
    click.echo(f"end point: {_point(result.end_point)} mm (residual {result.residual:.2e} mm, "
               f"{result.iterations} iterations)")
    click.echo(f"cable displacements [mm] ({mapping} map): "
               + " ".join(f"{x:.4f}" for x in move.displacements))


def _statics_summary(result, arm) -> dict[str, Any]:
    from cdmtool.errors import ModelError
    from cdmtool.model.statics import cartesian_stiffness

    try:
        k_xyz = [_vector(row * 1000.0) for row in cartesian_stiffness(result.unloaded, arm)]
    except ModelError:
        k_xyz = None
    loaded = result.loaded
    return {
        "joints_deg": _vector(np.degrees(result.unloaded.joints)),
        "loaded_joints_deg": _vector(np.degrees(loaded.joints)),
        "end_point_mm": _vector(result.unloaded.end_point),
        "loaded_end_point_mm": _vector(loaded.end_point),
        "force_n": _vector(result.force_n),
        "deflection_mm": _vector(result.deflection_mm),
        "deflection_along_load_mm": result.deflection_along_load_mm,
        "stiffness_n_m": result.stiffness_n_per_m,
        "cartesian_stiffness_n_m": k_xyz,
        "tensions_n": _vector(loaded.tensions),
        "unloaded_tensions_n": _vector(result.unloaded.tensions),
        "slack_cables": list(loaded.slack_cables),
        "warnings": list(result.unloaded.warnings) + list(loaded.warnings)
        + [f"cable {c:02d} is slack under the load" for c in loaded.slack_cables],
    }


@sim_group.command("statics")
@joints_option(help="Pose in degrees (default straight): the sliders are set to hold it "
               "unloaded, then the load is hung at the end.")
@click.option("--sliders", nargs=12, type=float, metavar="X1 … X12",
              help="Slider positions in mm instead of --joints (0 = straight and pretensioned).")
@click.option("--load-g", type=float, default=100.0, show_default=True, metavar="GRAMS",
              help="Mass hung at the end point [g] (the paper's experiment used 100 g).")
@gravity_option
@json_option
@pass_app
def statics(app: App, joints, sliders, load_g: float, gravity: float, as_json: bool) -> None:
    """End deflection, cable tensions and stiffness K = F/ΔD under a load (Eq. 38).

    The deflection is the loaded minus the unloaded equilibrium at the same slider positions;
    the links weigh in both. Cables are elastic and pretensioned and carry no compression: a
    slack cable is reported. The paper measured 16.81 mm under 100 g without impedance
    control and quotes 59.49 N/m, taking F = 1 N for 100 g (use --gravity 10 for that force);
    the model is calibrated to 16.81 mm at g = 9.81.

    \b
    Examples:
      cdmtool sim statics --load-g 100
      cdmtool sim statics --joints 0 15 0 0 0 10 0 0 --load-g 200 --json
      cdmtool sim statics --sliders 0 0 0 0 0 0 0 0 0 0 0 0 --load-g 100 --gravity 10
    """
    from cdmtool.errors import InputError
    from cdmtool.model.kinematics import check_joints
    from cdmtool.model.parameters import check_slider_travel
    from cdmtool.model.poses import holding_slider_positions
    from cdmtool.model.statics import check_load_held, end_stiffness

    arm = app.config.arm
    if joints is not None and sliders is not None:
        raise InputError("give either --joints or --sliders, not both")
    if sliders is not None:
        x, start = check_slider_travel(sliders, arm), None
    else:
        start = check_joints(radians(joints) if joints else np.zeros(8), arm)
        x = holding_slider_positions(arm, start, gravity=gravity)
    result = end_stiffness(arm, x, load_g, gravity, q_start=start)
    check_load_held(result.loaded, arm, load_g, "no stiffness is computed there")
    out = {"load_g": load_g, "gravity_m_s2": gravity, "slider_positions_mm": _vector(x),
           **_statics_summary(result, arm)}
    if as_json:
        emit_json(out)
        return
    click.echo(f"load {load_g:g} g → force {_point(result.force_n)} N")
    click.echo(f"end point {_point(result.unloaded.end_point)} mm → "
               f"{_point(result.loaded.end_point)} mm")
    click.echo(f"deflection {_point(result.deflection_mm)} mm, "
               f"{result.deflection_along_load_mm:.3f} mm along the load")
    k = result.stiffness_n_per_m
    click.echo(f"stiffness K = F/ΔD = {k:.2f} N/m (Eq. 38)" if k is not None else
               "stiffness K = F/ΔD undefined: the end did not give way along the load")
    rows = [{"cable": c + 1, "unloaded": result.unloaded.tensions[c],
             "loaded": result.loaded.tensions[c],
             "state": "slack" if result.loaded.slack[c] else ""}
            for c in range(result.loaded.tensions.size)]
    click.echo(format_table(rows, [("cable", "cable", "02d"), ("unloaded", "T unloaded [N]", ".3f"),
                                   ("loaded", "T loaded [N]", ".3f"), ("state", "", "")]))
    for warning in out["warnings"]:
        click.echo(f"warning: {warning}", err=True)


from cdmtool.cli.sim_experiments import load_command, stiffness_command

sim_group.add_command(load_command)
sim_group.add_command(stiffness_command)
from cdmtool.cli.sim_run import run_command; sim_group.add_command(run_command)  # noqa: I001
from cdmtool.cli.sim_stiffness_map import stiffness_map_command  # noqa: E402, I001
sim_group.add_command(stiffness_map_command)
from cdmtool.cli.sim_serve import serve_command; sim_group.add_command(serve_command)  # noqa: I001
