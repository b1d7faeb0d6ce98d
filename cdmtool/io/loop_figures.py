"""The paper's Fig. 9 from a closed-loop run: the actual velocity and acceleration of the 12
cables, and the velocity error of each module with the paper's bands (±0.03 mm/s while
accelerating and decelerating, ±0.01 mm/s at constant velocity, Section 5.2) drawn where they
apply. Cables are styled as in the planner's figures (:func:`cdmtool.io.figures.cable_style`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from cdmtool.analysis.tracking import ERROR_NAMES, PAPER_BANDS_MM_S, PHASES, TRACKING_ERROR
from cdmtool.io.figures import LIMIT_STYLE, cable_style, check_figure_path, save_figure
from cdmtool.io.files import AtomicGroup
from cdmtool.model.parameters import CABLES_PER_MODULE

#: a line with more samples than this is drawn as the min and max of each of this many / 2
#: spans (every extreme kept, so an excursion out of a band stays visible)
MAX_POINTS = 4000


def envelope(time: np.ndarray, values: np.ndarray, max_points: int | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
    """``time``, ``values`` (n,) or (n, k) thinned for drawing: past ``max_points`` samples
    (default :data:`MAX_POINTS`), each of max_points/2 equal spans gives its min then its max
    at its middle time; the first and last samples are kept."""
    max_points = MAX_POINTS if max_points is None else max_points
    n = time.shape[0]
    if n <= max_points:
        return time, values
    spans = max_points // 2
    edges = np.linspace(0, n, spans + 1).astype(int)
    v = values.reshape(n, -1)
    lo = np.minimum.reduceat(v, edges[:-1], axis=0)
    hi = np.maximum.reduceat(v, edges[:-1], axis=0)
    t = np.repeat(0.5 * (time[edges[:-1]] + time[edges[1:] - 1]), 2)
    both = np.empty((2 * spans, v.shape[1]))
    both[0::2], both[1::2] = lo, hi
    t = np.concatenate([time[:1], t, time[-1:]])
    both = np.vstack([v[:1], both, v[-1:]])
    return t, both.reshape((t.size,) + values.shape[1:])


def phase_band(phases: np.ndarray) -> np.ndarray:
    """The paper's band (mm/s) at each tick of a module (phases (n, cables)): the tighter
    band of constant velocity while any of its cables cruises, else ±0.03 mm/s while any
    moves, NaN (none drawn) while all rest."""
    band = np.full(phases.shape[0], np.nan)
    for name in ("acceleration", "deceleration", "constant"):  # the tightest last
        band[(phases == PHASES.index(name)).any(axis=1)] = PAPER_BANDS_MM_S[name]
    return band


def draw_tracking(time: np.ndarray, v: np.ndarray, v_reference: np.ndarray, phases: np.ndarray,
                  title: str = "", judged: str = TRACKING_ERROR) -> Figure:
    """Velocity and acceleration (from the measured velocity, finite differences) of every
    cable, and one panel per module of the ``judged`` error (v − ``v_reference``: the
    tracking error against v_c, or the deviation from the plan against v_d; the panels say
    which) with its bands."""
    n, n_cables = v.shape
    n_modules = -(-n_cables // CABLES_PER_MODULE)
    module_rows = [[f"m{m}" for m in range(k, min(k + 2, n_modules))] for k in range(0, n_modules, 2)]
    module_rows = [row + row[-1:] * (2 - len(row)) for row in module_rows]
    fig, axes = plt.subplot_mosaic([["v", "v"], ["a", "a"], *module_rows],
                                   figsize=(11.0, 4.0 + 2.2 * (2 + len(module_rows))),
                                   constrained_layout=True)
    period = float(time[1] - time[0]) if n > 1 else 1.0
    a = np.diff(v, axis=0, prepend=v[:1]) / period
    for key, values, label in (("v", v, "velocity [mm/s]"), ("a", a, "acceleration [mm/s²]")):
        ax = axes[key]
        t_drawn, drawn = envelope(time, values)
        for c in range(n_cables):
            ax.plot(t_drawn, drawn[:, c], label=f"cable {c + 1:02d}", **cable_style(c + 1))
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes["v"].set_title("actual velocity of the cables", loc="left", fontsize=10)
    axes["a"].set_title("actual acceleration (finite differences of the measured velocity)",
                        loc="left", fontsize=10)
    error = v - v_reference
    name = ERROR_NAMES[judged]
    for m in range(n_modules):
        ax = axes[f"m{m}"]
        cables = range(m * CABLES_PER_MODULE, min((m + 1) * CABLES_PER_MODULE, n_cables))
        t_drawn, drawn = envelope(time, error[:, cables.start:cables.stop])
        for c in cables:
            ax.plot(t_drawn, drawn[:, c - cables.start], label=f"cable {c + 1:02d}",
                    **cable_style(c + 1))
        band = phase_band(phases[:, cables.start:cables.stop])
        same = np.isclose(band[1:], band[:-1]) | (np.isnan(band[1:]) & np.isnan(band[:-1]))
        steps = np.concatenate([[0], np.flatnonzero(~same) + 1, [n - 1]]) if n else []
        for sign in (1, -1):  # a step line through the changes only
            ax.plot(time[steps], sign * band[steps], drawstyle="steps-post", **LIMIT_STYLE,
                    label="paper's band" if sign > 0 else None)
        peak = float(np.abs(error[:, cables.start:cables.stop]).max()) if n else 0.0
        ax.set_title(f"module {m + 1}: {name} [mm/s]", loc="left", fontsize=10)
        ax.set_title(f"peak {peak:.3g} mm/s", loc="right", fontsize=8, color="0.3")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        ax.set_xlabel("time [s]")
    handles, labels = axes["v"].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right center", fontsize=8, title="cables",
               title_fontsize=9, handlelength=3)
    fig.suptitle((f"{title}\n" if title else "") + "bands: ±0.03 mm/s accelerating and "
                 "decelerating, ±0.01 mm/s at constant velocity (Section 5.2)", fontsize=10)
    return fig


def plot_tracking(path: str | Path, time: np.ndarray, v: np.ndarray, v_reference: np.ndarray,
                  phases: np.ndarray, title: str = "", group: AtomicGroup | None = None,
                  judged: str = TRACKING_ERROR) -> Path:
    """Draw :func:`draw_tracking` into ``path`` (format by suffix), atomically (on its own or
    within ``group``)."""
    path = check_figure_path(path)
    fig = draw_tracking(np.asarray(time), np.asarray(v), np.asarray(v_reference),
                        np.asarray(phases), title, judged)
    return save_figure(fig, path, group, dpi=110)


def velocity_figure(data, phases, summary: dict[str, Any], title: str = ""):
    from cdmtool.analysis.velocity import judged_reference

    return draw_tracking(data.time - data.time[0], data.v, judged_reference(data, summary),
                         phases, title or f"{data.path.name}: velocity tracking",
                         summary["judged_error"])
