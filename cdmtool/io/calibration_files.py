"""What ``cdmtool analyze calibrate`` reads and writes: the measured signals of run logs, the
calibrated config overlay (TOML that ``--config`` takes as it is) and the figure of measured
against model (docs/calibration.md)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from cdmtool.analysis.calibration import Calibration, RunSignals
from cdmtool.config import Config, mapping_toml, to_dict
from cdmtool.errors import FileError, InputError
from cdmtool.model.parameters import N_CABLES

#: the tick fields calibration reads: what was measured, and the current that was sent
MEASURED_FIELDS = {"x": "x_mm", "v": "v_mm_s", "tension": "tension_n", "current": "current_a"}


def read_run_signals(path: Path) -> RunSignals:
    """The measured signals of a run log (its ticks; never its metadata)."""
    from cdmtool.runlog.reader import read_run_log

    if path.is_dir():
        raise FileError(f"cannot read {path}: it is a folder")
    if not path.exists():
        raise FileError(f"cannot read {path}: no such file")
    log = read_run_log(path, tuple(MEASURED_FIELDS.values()))
    ticks = log.ticks
    if log.n_cables != N_CABLES:
        raise InputError(f"run log {path} has {'no ticks' if not len(ticks) else f'{log.n_cables} cables'}"
                         f": calibration needs the ticks of all {N_CABLES} cables")
    arrays = {name: log.cable_values(field) for name, field in MEASURED_FIELDS.items()}
    return RunSignals(str(path), ticks["time_s"].to_numpy(float), **arrays)


def _changed(value: Any, default: Any) -> Any:
    """The parts of a plain config mapping that differ from the defaults' (None: none)."""
    if isinstance(value, dict):
        out = {k: c for k in value if (c := _changed(value[k], default.get(k))) is not None}
        return out or None
    return None if value == default else value


def overlay_values(prior: Config, calibrated: Config) -> dict[str, Any]:
    """The overlay: every key of the calibrated config that differs from the built-in
    defaults (the prior config's own settings and the calibrated values), as a nested mapping."""
    return _changed(to_dict(calibrated), to_dict(Config())) or {}


def _fmt(x: float) -> str:
    return "∞" if not math.isfinite(x) else f"{x:.6g}"


def estimate_rows(calibration: Calibration) -> list[dict[str, Any]]:
    """One row per parameter: key, value, prior, 95 % interval, identified, residual."""
    return [{"parameter": e.key, "unit": e.unit, "value": e.value, "prior": e.prior,
             "ci95_low": e.interval[0] if e.identified else None,
             "ci95_high": e.interval[1] if e.identified else None,
             "identified": e.identified, "residual_rms": e.residual,
             "residual_unit": e.residual_unit} for e in calibration.estimates]


def overlay_text(prior: Config, calibrated: Config, calibration: Calibration,
                 logs: list[str]) -> str:
    """The overlay as TOML, headed by comments: the logs, each parameter's value, interval and
    residual, and what the logs did not identify (left at the prior)."""
    head = ["# cdmtool analyze calibrate: the arm identified from the measured signals of",
            *(f"#   {p}" for p in logs),
            "# Use it as it is: cdmtool --config THIS.toml … (the prior config's own settings",
            "# are kept in it). Per parameter: value [95 % interval] (prior), residual RMS."]
    for e in calibration.estimates:
        if e.identified:
            low, high = e.interval
            head.append(f"#   {e.key}: {_fmt(e.value)} {e.unit} [{_fmt(low)}, {_fmt(high)}] "
                        f"(prior {_fmt(e.prior)}), residual {e.residual:.3g} {e.residual_unit}")
    loose = [e.key for e in calibration.estimates if not e.identified]
    if loose:
        head.append("# Not identified by these logs (left at the prior): " + ", ".join(loose))
    for n in calibration.notes:
        head.append(f"# {n}")
    return "\n".join(head) + "\n\n" + mapping_toml(overlay_values(prior, calibrated)) + "\n"


def calibration_figure(calibration: Calibration):
    """Measured against model: the rests' tensions (the calibrated and the prior model) and a
    cable's speed, tick by tick, against the drive model's."""
    from cdmtool.io.figures import plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    ax = axes[0]
    s = calibration.statics
    if s is not None:
        measured = np.array([r.tension for r in s.rests])
        lo, hi = float(measured.min()), float(measured.max())
        ax.plot([lo, hi], [lo, hi], color="0.6", lw=1)
        ax.plot(measured.ravel(), s.prior_tension.ravel(), "x", color="tab:red",
                label="prior model")
        ax.plot(measured.ravel(), s.model_tension.ravel(), "o", mfc="none", color="tab:blue",
                label=f"calibrated model (RMS {s.rms_n:.3g} N)")
        ax.legend()
    ax.set(xlabel="measured tension at rest [N]", ylabel="model tension [N]",
           title="statics: every cable at every rest")
    ax = axes[1]
    d = calibration.drive
    if d is not None:
        t, cable, measured_w, model_w, prior_w = d.trace
        ax.plot(t, prior_w - measured_w, ".", ms=2, color="tab:red",
                label="prior friction")
        ax.plot(t, model_w - measured_w, ".", ms=2, color="tab:blue",
                label=f"calibrated, delay {d.delay_ticks} ticks (RMS {d.rms_nm:.3g} N·m)")
        ax.axhline(0.0, color="0.6", lw=1)
        ax.legend()
        ax.set_title(f"drive of cable {cable + 1:02d}: model − measured speed, one tick on")
    ax.set(xlabel="time [s]", ylabel="motor output speed error [rad/s]")
    fig.tight_layout()
    return fig


def calibrated_config(prior: Config, calibration: Calibration) -> Config:
    """``prior`` with the calibrated arm and the identified delay and offsets."""
    from cdmtool.analysis.calibration import calibrated_arm

    sim = prior.sim
    for e in calibration.estimates:
        if e.identified and e.key == "sim.delay_ticks":
            sim = dataclasses.replace(sim, delay_ticks=int(round(e.value)))
    offsets = [e for e in calibration.estimates if e.key.startswith("sim.tension_offset[")]
    if any(e.identified for e in offsets):
        sim = dataclasses.replace(sim, tension_offset=tuple(
            round(e.value, 4) if e.identified else e.prior for e in offsets))
    return dataclasses.replace(prior, arm=calibrated_arm(prior.arm, calibration), sim=sim)
