"""Figures of the paper's experiments: Fig. 10, the load experiment, and Fig. 11, the dynamic
stiffness experiment (Section 5.3).

Fig. 10 (the paper's are photographs): per load a side view of the arm model, unloaded and
loaded. Fig. 11: (a) the end point's path in the vertical x–z plane for the three trajectories, (b) its height
over time, with the move's start and end, (c) error 1 and error 2 over time, the final
stationary state shaded and its errors stated.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from cdmtool.io.figures import check_figure_path, save_figure
from cdmtool.io.files import AtomicGroup

#: the three trajectories of Fig. 11: label and colour
TRAJECTORIES = (
    ("trajectory 1: unloaded", "tab:blue"),
    ("trajectory 2: loaded, no impedance control", "tab:red"),
    ("trajectory 3: loaded, impedance control", "tab:green"),
)


def draw_stiffness(result) -> Figure:
    """Fig. 11 of a :class:`~cdmtool.runtime.stiffness_experiment.StiffnessRuns`."""
    first = result.runs[0]
    trajectories = [(label, colour, run.time, run.end_point)
                    for run, (label, colour) in zip(result.runs, TRAJECTORIES)]
    errors = [(name, colour, result.error_time, error) for error, name, colour in
              ((result.error_1, "error 1", "tab:red"), (result.error_2, "error 2", "tab:green"))]
    return draw_trajectory_errors(
        trajectories, errors,
        f"dynamic stiffness, {result.load_g:g} g at the end (F = m·g = {result.force_n:.3f} N); "
        "the paper: 16.81 mm and 1.96 mm",
        (first.time[first.move_start], first.time[first.move_end]), "trajectory 1 − loaded")


def draw_trajectory_errors(trajectories, errors, title: str, marks=(),
                           error_label: str = "reference − loaded") -> Figure:
    """Fig. 11's three panels for any trajectories: (a) the end point in the x–z plane,
    (b) its height over time (dotted lines at the times ``marks``), (c) the vertical errors
    with the final stationary state shaded. ``trajectories``: (label, colour, time (n,),
    points (n, 3) mm); ``errors``: (label, colour, time, :class:`~cdmtool.analysis.stiffness.
    StiffnessResult`)."""
    fig, (ax_path, ax_time, ax_error) = plt.subplots(1, 3, figsize=(15.5, 4.8),
                                                     constrained_layout=True)
    for label, colour, time, p in trajectories:
        ax_path.plot(p[:, 0], p[:, 2], color=colour, label=label, linewidth=1.4)
        ax_path.plot(p[-1, 0], p[-1, 2], "o", color=colour, markersize=4)
        ax_time.plot(time, p[:, 2], color=colour, label=label, linewidth=1.4)
    ax_path.set_xlabel("x [mm]")
    ax_path.set_ylabel("z [mm]")
    ax_path.set_title("(a) end point in the x–z plane", loc="left", fontsize=10)
    ax_path.legend(fontsize=8)
    for tick in marks:
        ax_time.axvline(tick, color="0.5", linestyle=":", linewidth=0.9)
    ax_time.set_xlabel("time [s]")
    ax_time.set_ylabel("end point z [mm]")
    ax_time.set_title("(b) trajectories" + (" (move between the dotted lines)" if marks else ""),
                      loc="left", fontsize=10)
    for name, colour, time, error in errors:
        ax_error.plot(time, error.error_mm, color=colour, linewidth=1.4,
                      label=f"{name}: {error.final_error_mm:.2f} mm, "
                            f"K = {error.stiffness_n_m:.1f} N/m")
    if errors:
        start = max(error.stationary_from_s for *_, error in errors)
        end = max(float(time[-1]) for _, _, time, _ in errors)
        ax_error.axvspan(start, end, color="0.9", label="final stationary state")
    ax_error.set_xlabel("time [s]")
    ax_error.set_ylabel("vertical error [mm]")
    ax_error.set_title(f"(c) errors ({error_label})", loc="left", fontsize=10)
    ax_error.legend(fontsize=8)
    for ax in (ax_path, ax_time, ax_error):
        ax.grid(True, alpha=0.3)
    fig.suptitle(title, fontsize=10)
    return fig


def plot_stiffness(result, path: str | Path, group: AtomicGroup | None = None) -> Path:
    """Draw :func:`draw_stiffness` into ``path`` (format by suffix), on its own or in
    ``group``."""
    return save_figure(draw_stiffness(result), check_figure_path(path), group)


#: the arm's shapes in Fig. 10's panels: key, label, colour, line style
SHAPES = (
    ("unloaded", "unloaded", "0.55", "--"),
    ("loaded", "loaded, no impedance control", "tab:red", "-"),
    ("impedance", "loaded, impedance control (at rest)", "tab:green", "-"),
)


def draw_load(panels: list[dict]) -> Figure:
    """Fig. 10 of the model: per load a side view (x–z) of the arm, its joint centres and end
    point joined, unloaded and under the load without and with impedance control.

    Each panel: ``load_g``, ``holds`` and, per :data:`SHAPES` key, the (n, 3) points of that
    shape in mm (None where the model found no equilibrium)."""
    n = max(len(panels), 1)
    fig, axes = plt.subplots(1, n, figsize=(3.9 * n + 0.6, 4.2), squeeze=False,
                             constrained_layout=True)
    shapes = [panel[key] for panel in panels for key, *_ in SHAPES if panel.get(key) is not None]
    low = min((float(p[:, 2].min()) for p in shapes), default=0.0) - 20.0
    high = max((float(p[:, 2].max()) for p in shapes), default=0.0) + 20.0
    left = min((float(p[:, 0].min()) for p in shapes), default=0.0) - 20.0
    right = max((float(p[:, 0].max()) for p in shapes), default=0.0) + 20.0
    for ax, panel, letter in zip(axes[0], panels, "abcdefghijklmnopqrstuvwxyz"):
        for key, label, colour, style in SHAPES:
            points = panel.get(key)
            if points is None:
                continue
            ax.plot(points[:, 0], points[:, 2], style, color=colour, label=label,
                    linewidth=1.6, marker="o", markersize=3)
        verdict = "holds" if panel["holds"] else "does not hold"
        ax.set_title(f"({letter}) {panel['load_g']:g} g: {verdict}", loc="left", fontsize=10)
        ax.set_xlabel("x [mm]")
        ax.set_xlim(left, right)
        ax.set_ylim(low, high)
        ax.set_aspect("equal", adjustable="box")  # the arm's true shape
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("z [mm]")
    axes[0, 0].legend(fontsize=8, loc="lower left")
    fig.suptitle("load experiment (Fig. 10) on the arm model: side view of the arm under each "
                 "load", fontsize=10)
    return fig


def plot_load(panels: list[dict], path: str | Path) -> Path:
    """Draw :func:`draw_load` into ``path`` (format by suffix)."""
    return save_figure(draw_load(panels), check_figure_path(path))


#: colours of loaded trajectories in Fig. 11 (the reference is blue)
LOADED_COLOURS = ("tab:red", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:pink",
                  "tab:olive", "tab:cyan")


def stiffness_figure(reference: tuple[str, Any, Any], loaded, results, force_n: float):
    name, time, points = reference
    trajectories = [(f"reference: {name}", "tab:blue", time, points)]
    errors = []
    for i, ((label, t, p), (_, tr, r)) in enumerate(zip(loaded, results)):
        colour = LOADED_COLOURS[i % len(LOADED_COLOURS)]
        trajectories.append((f"loaded: {label}", colour, t, p))
        errors.append((label, colour, tr, r))
    return draw_trajectory_errors(trajectories, errors,
                                  f"stiffness K = F/ΔD (Eq. 38), F = {force_n:.4g} N")
