"""``cdmtool analyze calibrate``: the lab's arm identified from its run logs (issue 17 §1).

The fits are in :mod:`cdmtool.analysis.calibration` (pure), reading and writing in
:mod:`cdmtool.io.calibration_files`; this module parses, calls and prints.
"""

from __future__ import annotations

from pathlib import Path

import click

from cdmtool.cli.common import App, emit_json, format_table, note, pass_app
from cdmtool.cli.options import InputPath, force_option, gravity_option, json_option


@click.command("calibrate", short_help="Identify EA, friction, delay and sensor offsets from "
               "run logs.")
@click.argument("logs", nargs=-1, required=True, type=InputPath(), metavar="LOG…")
@click.option("-o", "--output", type=click.Path(), metavar="CALIBRATED.toml",
              help="Write the calibrated config overlay (TOML that --config takes as it is).")
@click.option("--plot", type=click.Path(), metavar="FIG.png",
              help="Write the figure of measured against model (PNG, SVG or PDF).")
@gravity_option
@force_option
@json_option
@pass_app
def calibrate_command(app: App, logs: tuple[Path, ...], output: str | None, plot: str | None,
                      gravity: float, overwrite: bool, as_json: bool) -> None:
    """Identify the arm from the measured signals of run logs of `stream` or `sim run`.

    Only what was measured is used — slider positions and speeds, tensions, the currents sent
    — never a log's metadata (what the host assumed). At every rest (all sliders still for
    0.2 s or more) the statics are fitted to the tensions: the cables' EA (one, per module or
    per cable: the simplest the rests cannot tell apart), the tension sensors' offsets and
    each run's load. Where sliders slide, the drive's equation is fitted for the viscous,
    Coulomb and screw (load-dependent) friction, for every delay of 0–5 ticks: the delay is
    the one of least residual. Each value gets a 95 % interval from the fit's Jacobian; a
    parameter the logs do not excite is reported as not identified and left at the prior
    (the --config in use). The overlay holds the prior config's own settings and the
    calibrated values. docs/calibration.md designs the calibration run.

    Exit codes: 3 when the logs identify nothing (no rest and no sliding), 5 for an unreadable
    log or output, or an output that exists (without --force).

    \b
    Examples:
      cdmtool analyze calibrate unloaded.mcap loaded.mcap -o calibrated.toml
      cdmtool analyze calibrate out/stiffness/*.mcap -o cal.toml --plot cal.png --json
    """
    from cdmtool.analysis.calibration import calibrate
    from cdmtool.errors import InputError
    from cdmtool.io.calibration_files import (
        calibrated_config,
        estimate_rows,
        overlay_text,
        read_run_signals,
    )
    from cdmtool.io.files import check_output_path, refuse_existing
    from cdmtool.params import check_number

    check_number("--gravity", gravity, "m/s²", minimum=0.0, exclusive=True)
    paths = [str(p) for p in logs]
    if len(set(paths)) != len(paths):
        twice = next(p for i, p in enumerate(paths) if p in paths[:i])
        raise InputError(f"{twice} is given twice")
    from cdmtool import interrupts
    from cdmtool.io.figures import check_figure_path

    target = None if output is None else check_output_path(output, (".toml",), "-o/--output")
    figure = None if plot is None else check_figure_path(plot)
    refuse_existing([p for p in (target, figure) if p is not None], overwrite)
    prior = app.config
    runs = []
    for p in paths:
        interrupts.check()   # between logs: each is seconds to read
        runs.append(read_run_signals(Path(p)))
    calibration = calibrate(prior.arm, runs, gravity, prior.sim.tension_offset,
                            prior.sim.delay_ticks, checkpoint=interrupts.check)
    calibrated = calibrated_config(prior, calibration)
    rows = estimate_rows(calibration)
    written = [p for p in (target, figure) if p is not None]
    if written:   # the overlay and its figure as one: both or neither
        from cdmtool.io.calibration_files import calibration_figure
        from cdmtool.io.figures import save_figure
        from cdmtool.io.files import atomic_group, write_text

        with atomic_group() as group:
            if target is not None:
                write_text(target, overlay_text(prior, calibrated, calibration, paths), group)
            if figure is not None:
                save_figure(calibration_figure(calibration), figure, group)
    if as_json:
        s, d = calibration.statics, calibration.drive
        emit_json({
            "logs": paths, "parameters": rows, "notes": list(calibration.notes),
            "ea_grouping": None if s is None else s.grouping,
            "ea_grouping_tests": [] if s is None else
            [{"grouping": g, "chi2": c, "bound_99": b} for g, c, b in s.grouping_tests],
            "rests": 0 if s is None else len(s.rests),
            "statics_rms_n": None if s is None else s.rms_n,
            "sliding_ticks": 0 if d is None else d.n_ticks,
            "drive_rms_nm": None if d is None else d.rms_nm,
            "delay_residuals_nm": [] if d is None else list(d.delay_residuals),
            "cable_rigidity_n": calibrated.arm.cable_rigidity,
            "output": None if target is None else str(target),
            "figure": None if figure is None else str(figure)})
    else:
        s, d = calibration.statics, calibration.drive
        if s is not None:
            click.echo(f"statics: {len(s.rests)} rests, EA per {s.grouping}, residual "
                       f"{s.rms_n:.3g} N RMS")
        if d is not None:
            click.echo(f"drives: {d.n_ticks} sliding ticks, delay {d.delay_ticks} ticks, "
                       f"residual {d.rms_nm:.3g} N·m RMS")
        table = [{**r, "ci": "not identified" if not r["identified"] else
                  f"[{r['ci95_low']:.5g}, {r['ci95_high']:.5g}]"} for r in rows]
        click.echo(format_table(table, [("parameter", "parameter", ""), ("value", "value", ".5g"),
                                        ("unit", "unit", ""), ("ci", "95 % interval", ""),
                                        ("prior", "prior", ".5g")]))
        for n in calibration.notes:
            note(f"note: {n}")
    for path in written:
        note(f"wrote {path}")
