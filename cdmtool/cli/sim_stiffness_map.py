"""``cdmtool sim stiffness-map``: the arm's variable stiffness (:mod:`cdmtool.model.stiffness_map`)
— the map over poses, pretensions and β, and its inverse, the internal tension (a profile
`stream` plays) that sets a requested stiffness at a pose.

Registered into the ``sim`` group at the end of :mod:`cdmtool.cli.sim`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click
import numpy as np

from cdmtool import interrupts
from cdmtool.cli.common import OnceOnlyCommand, emit_json, format_table, note, pass_app
from cdmtool.cli.options import (
    JOINTS,
    FloatList,
    force_option,
    gravity_option,
    json_option,
    radians,
)

#: the default poses: straight, and the pitch joints 2 and 6 bent up together
DEFAULT_POSES_DEG = tuple((0.0, b, 0.0, 0.0, 0.0, b, 0.0, 0.0) for b in (0.0, 5.0, 10.0, 15.0))
DEFAULT_PRETENSIONS_N = (5.0, 10.0, 20.0, 30.0, 40.0)
#: the map's files in its -o folder
MAP_FILES = ("stiffness-map.json", "stiffness-map.png")


def _vector(x) -> list[float]:
    return [float(v) for v in np.ravel(x)]


def _finite_or_none(x) -> list[float | None]:
    return [float(v) if np.isfinite(v) else None for v in np.ravel(x)]


def _point_summary(point) -> dict[str, Any]:
    if isinstance(point, str):
        return {"holds": False, "reason": point}
    eig, vec = point.principal_stiffness
    k_x = point.cartesian_stiffness
    return {
        "holds": True,
        "along_direction_n_m": 1e3 * point.along_direction_n_per_mm,
        "eigenvalues_n_m": _finite_or_none(1e3 * eig),
        "eigenvectors": vec.T.tolist(),
        "cartesian_stiffness_n_m": None if k_x is None else (1e3 * k_x).tolist(),
        "compliance_mm_n": point.compliance.tolist(),
        "tensions_n": _vector(point.tensions),
        "slider_positions_mm": _vector(point.slider_positions),
    }


def _check_common(direction, gravity: float):
    from cdmtool.model.stiffness_map import unit_direction
    from cdmtool.params import check_number

    check_number("--gravity", gravity, "m/s²", minimum=0.0, exclusive=True)
    return unit_direction(direction)


@click.command("stiffness-map", cls=OnceOnlyCommand)
@click.option("--pose", "poses", multiple=True, nargs=8, type=float, metavar=JOINTS,
              help="A pose, degrees (repeat for several; default straight and joints 2 and 6 "
                   "bent up by 5, 10 and 15°). Each is held unloaded by the static map.")
@click.option("--pretensions-n", type=FloatList(), metavar="N[,N…]",
              help="Pretension levels [N] (arm.pretension: the cables' tension at X = 0, "
                   "straight; default 5,10,20,30,40).")
@click.option("--stiffening", type=FloatList(), metavar="B[,B…]",
              help="Impedance stiffenings β (each cable β times stiffer at rest; 1: impedance "
                   "off; default 1 and control.stiffening). With --target-n-m: one value "
                   "(default control.stiffening with control.impedance on, else 1).")
@click.option("--direction", nargs=3, type=float, default=(0.0, 0.0, -1.0), show_default=True,
              metavar="X Y Z", help="The direction the stiffness is given along (base frame; "
                                    "default down, as a hung load).")
@click.option("--target-n-m", type=float, metavar="N_M",
              help="The inverse: the internal tension that makes the stiffness along "
                   "--direction this value [N/m] at the one --pose.")
@click.option("--min-tension", type=float, default=2.0, show_default=True, metavar="N",
              help="With --target-n-m: no cable below this tension [N] (no slack cable).")
@click.option("--profile", "profile_path", type=click.Path(), metavar="OUT.csv",
              help="With --target-n-m: write the slider moves at rest that add the internal "
                   "tension, as a profile (CSV or .parquet, with its JSON sidecar) that "
                   "`stream` and `sim run` play from the pose.")
@click.option("-o", "--output-dir", type=click.Path(), metavar="DIR",
              help="Without --target-n-m: write stiffness-map.json and stiffness-map.png "
                   "(the figure) into DIR.")
@force_option
@gravity_option
@json_option
@pass_app
def stiffness_map_command(app, poses, pretensions_n, stiffening, direction, target_n_m,
                          min_tension: float, profile_path, output_dir, overwrite: bool,
                          gravity: float, as_json: bool) -> None:
    """The end point's stiffness over poses, pretensions and impedance β, and its inverse.

    The map: per pose (held unloaded by the static map), pretension and β, the Cartesian
    stiffness K_x = (J_p·K_q⁻¹·J_pᵀ)⁻¹ of the statics, its eigenvalues (principal
    stiffnesses) and its value along --direction, 1/(dᵀ·C·d): Eq. 38's K = F/ΔD for a small
    load along d. β makes each cable β times stiffer at rest (impedance control,
    K_d = k·β/(β − 1)); the pretension changes the geometric part of K_q.

    The inverse (--target-n-m): the internal tension — in the 4-dimensional null space of the
    12×8 cable Jacobian's transpose, so the arm does not move — that reaches the stiffness at
    the pose, every cable within --min-tension…arm.max_tension and its slider within its
    travel; the slider moves at rest that add it (--profile); out of reach is exit 3 with the
    reachable range.

    \b
    Examples:
      cdmtool sim stiffness-map -o out/stiffness-map
      cdmtool sim stiffness-map --pose 0 10 0 0 0 10 0 0 --pretensions-n 10,20 --json
      cdmtool sim stiffness-map --stiffening 1 --target-n-m 55 --profile set.csv
    """
    d = _check_common(direction, gravity)
    if target_n_m is None:
        given = click.get_current_context().get_parameter_source("min_tension")
        if profile_path is not None or given is click.core.ParameterSource.COMMANDLINE:
            raise click.UsageError("--profile and --min-tension apply only with --target-n-m")
        _map(app, poses, pretensions_n, stiffening, d, output_dir, gravity, as_json,
             overwrite)
    else:
        if output_dir is not None or pretensions_n is not None:
            raise click.UsageError("-o/--output-dir and --pretensions-n apply to the map, not "
                                   "with --target-n-m (the pose keeps arm.pretension)")
        _inverse(app, poses, stiffening, d, target_n_m, min_tension, profile_path, gravity,
                 as_json, overwrite)


def _poses(app, poses) -> np.ndarray:
    from cdmtool.model.kinematics import check_joints

    given = poses or DEFAULT_POSES_DEG
    return np.array([check_joints(radians(q), app.config.arm) for q in given])


def _config_stiffening(control, arm) -> float:
    """The config's β, refused (InputError) where the config gives K_d per cable instead
    (``control.stiffness``): the map takes one β, and would silently show another
    controller's stiffness."""
    if control.stiffness:
        from cdmtool.control.design import impedance_design
        from cdmtool.errors import InputError

        beta = impedance_design(control, arm).cable_stiffening
        raise InputError(f"control.stiffness gives K_d per cable (stiffening each cable "
                         f"{beta.min():.3g}–{beta.max():.3g} times), and the map takes one "
                         "β: give it with --stiffening")
    return control.stiffening


def _map(app, poses, pretensions_n, stiffening, d, output_dir, gravity, as_json,
         overwrite: bool) -> None:
    from cdmtool.model.stiffness_map import stiffness_map
    from cdmtool.params import check_number

    arm = app.config.arm
    q = _poses(app, poses)
    pretensions = pretensions_n or DEFAULT_PRETENSIONS_N
    for t in pretensions:
        check_number("--pretensions-n", t, "N", minimum=0.0)
    betas = stiffening or (1.0, _config_stiffening(app.config.control, arm))
    for b in betas:
        check_number("--stiffening", b, "", minimum=1.0)
    from cdmtool.io.files import check_output_dir, refuse_existing

    targets = None
    if output_dir is not None:
        folder = check_output_dir(output_dir, "-o/--output-dir folder")
        targets = tuple(folder / name for name in MAP_FILES)
    refuse_existing(targets or (), overwrite)
    points = stiffness_map(arm, q, pretensions, betas, d, gravity, checkpoint=interrupts.check)
    out = {
        "direction": _vector(d), "gravity_m_s2": gravity,
        "poses_deg": [_vector(np.degrees(p)) for p in q],
        "pretensions_n": [float(t) for t in pretensions],
        "stiffenings": [float(b) for b in betas],
        "points": [{"joints_deg": _vector(np.degrees(p)), "pretension_n": float(t),
                    "stiffening": float(b), **_point_summary(point)}
                   for (p, t, b), point in zip(((p, t, b) for p in q for t in pretensions
                                                for b in betas), points)],
    }
    if targets is not None:
        from cdmtool.io.files import atomic_group, write_json
        from cdmtool.io.stiffness_figures import plot_stiffness_map

        out["files"] = [str(t) for t in targets]
        with atomic_group() as group:
            plot_stiffness_map(out, targets[1], group)
            write_json(targets[0], out, group)
    if as_json:
        emit_json(out)
        return
    click.echo("end-point stiffness along (" + ", ".join(f"{x:.3g}" for x in d) + "), "
               "K = 1/(dᵀ·C·d), and the principal stiffnesses (eigenvalues of K_x)")
    rows = []
    for i, point in enumerate(out["points"]):
        row = {"pose": 1 + i // (len(pretensions) * len(betas)), "t": point["pretension_n"],
               "b": point["stiffening"]}
        if point["holds"]:
            eig = point["eigenvalues_n_m"]
            row.update(k=point["along_direction_n_m"],
                       eig=" ".join("inf" if e is None else f"{e:.4g}" for e in eig),
                       tmax=max(point["tensions_n"]))
        else:
            row["eig"] = "not held"
        rows.append(row)
    for i, p in enumerate(out["poses_deg"], start=1):
        click.echo(f"pose {i}: " + " ".join(f"{x:g}" for x in p) + " deg")
    click.echo(format_table(rows, [("pose", "pose", "d"), ("t", "T_pre [N]", "g"),
                                   ("b", "β", "g"), ("k", "K along [N/m]", ".2f"),
                                   ("tmax", "T max [N]", ".1f"),
                                   ("eig", "principal [N/m]", "")]))
    for reason in dict.fromkeys(p["reason"] for p in out["points"] if not p["holds"]):
        held = [f"pose {1 + i // (len(pretensions) * len(betas))} at {p['pretension_n']:g} N"
                for i, p in enumerate(out["points"]) if p.get("reason") == reason]
        note(f"not held ({', '.join(dict.fromkeys(held))}): {reason}")
    if targets is not None:
        note(f"wrote {targets[0]}, {targets[1]}")


def _inverse(app, poses, stiffening, d, target_n_m, min_tension, profile_path, gravity,
             as_json, overwrite: bool) -> None:
    from cdmtool.model.stiffness_map import internal_tension_for_stiffness
    from cdmtool.params import check_number

    arm, control = app.config.arm, app.config.control
    if len(poses) > 1:
        raise click.UsageError("--target-n-m sets the stiffness at one --pose (got "
                               f"{len(poses)})")
    q = _poses(app, poses or ((0.0,) * 8,))[0]
    if stiffening is not None and len(stiffening) != 1:
        raise click.UsageError("--target-n-m takes one --stiffening value")
    beta = stiffening[0] if stiffening else \
        (_config_stiffening(control, arm) if control.impedance else 1.0)
    check_number("--stiffening", beta, "", minimum=1.0)
    target = check_number("--target-n-m", target_n_m, "N/m", minimum=0.0, exclusive=True)
    check_number("--min-tension", min_tension, "N", minimum=0.0, exclusive=True)
    from cdmtool.io.files import refuse_existing

    path = None
    if profile_path is not None:
        from cdmtool.io.profiles import check_profile_path, sidecar_path

        path = check_profile_path(profile_path)
    refuse_existing(() if path is None else (path, sidecar_path(path)), overwrite)
    found = internal_tension_for_stiffness(arm, q, target / 1e3, d, beta, gravity, min_tension)
    out = {
        "joints_deg": _vector(np.degrees(q)), "direction": _vector(d), "stiffening": beta,
        "gravity_m_s2": gravity, "min_tension_n": min_tension,
        "target_n_m": target, "stiffness_n_m": 1e3 * found.stiffness,
        "base_stiffness_n_m": 1e3 * found.base_stiffness,
        "reachable_n_m": [1e3 * found.reachable[0], 1e3 * found.reachable[1]],
        "base_tensions_n": _vector(found.base_tensions), "tensions_n": _vector(found.tensions),
        "internal_tension_n": _vector(found.tensions - found.base_tensions),
        "null_space": found.null_space.T.tolist(),
        "base_slider_positions_mm": _vector(found.base_sliders),
        "slider_moves_mm": _vector(found.slider_moves),
    }
    if path is not None:
        out["profile"] = [str(p) for p in _write_profile(app, found, path)]
    if as_json:
        emit_json(out)
        return
    click.echo(f"stiffness along ({', '.join(f'{x:.3g}' for x in d)}) at the pose "
               f"({' '.join(f'{x:g}' for x in out['joints_deg'])} deg), β = {beta:g}: "
               f"{out['base_stiffness_n_m']:.2f} N/m → {out['stiffness_n_m']:.2f} N/m "
               f"(reachable {out['reachable_n_m'][0]:.2f}–{out['reachable_n_m'][1]:.2f} N/m)")
    rows = [{"cable": c + 1, "t0": found.base_tensions[c], "t": found.tensions[c],
             "x0": found.base_sliders[c], "dx": found.slider_moves[c]} for c in range(12)]
    click.echo(format_table(rows, [("cable", "cable", "02d"), ("t0", "T held [N]", ".2f"),
                                   ("t", "T set [N]", ".2f"), ("x0", "X held [mm]", ".3f"),
                                   ("dx", "ΔX at rest [mm]", ".3f")]))
    if path is not None:
        note(f"wrote {out['profile'][0]}, {out['profile'][1]}")


def _write_profile(app, found, path: Path) -> tuple[Path, Path]:
    """The slider moves at rest as a convolution move with the config's limits, the cables
    in phase sync (every cable at the same fraction of its move at every sample: the tensions
    stay in the null space, so the arm stays still), from and to the pose."""
    from cdmtool.cli.common import named_as_options
    from cdmtool.cli.plan import OPTION_NAMES as PLAN_OPTIONS
    from cdmtool.io.jobs import move_request
    from cdmtool.io.profiles import profile_metadata, write_profile
    from cdmtool.planning.methods import profile_by_method
    from cdmtool.runtime.session import CONTROL_RATE_HZ

    request = move_request(app.config, found.slider_moves, {}, rate_hz=CONTROL_RATE_HZ,
                           sync="phase")
    with named_as_options(PLAN_OPTIONS):
        profile = profile_by_method("convolution", request)
    q_deg = _vector(np.degrees(found.joints))
    summary = {**profile.summary(),
               "pose": {"from_joints_deg": q_deg, "to_joints_deg": q_deg, "target_mm": None,
                        "slider_map": "static"},
               "internal_tension": {"direction": _vector(found.direction),
                                    "stiffening": found.stiffening,
                                    "stiffness_n_m": 1e3 * found.stiffness,
                                    "tensions_n": _vector(found.tensions)}}
    return write_profile(profile, path, profile_metadata(profile, request.limits, summary))
