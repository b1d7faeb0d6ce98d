"""Figures of planned profiles: the paper's Fig. 5 (velocity, acceleration and jerk of every
cable, with the compared methods side by side).

Cable c belongs to module m = ⌈c/3⌉: each module has one hue, its three cables three shades
of it and three line styles (solid, dash-dot, dotted), so cables with equal values stay
visible; the limits (v_max, a_max and a_max/K_a, j_max and j_max/K_j, Eqs. 11–14) are grey
dashed lines; each panel states its peak, with units, above the plot.
"""

from __future__ import annotations

import contextlib
import functools
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import to_rgb  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from cdmtool.io.files import AtomicGroup, atomic_group, check_output_path  # noqa: E402
from cdmtool.model.parameters import CABLES_PER_MODULE  # noqa: E402
from cdmtool.planning.limits import MoveLimits  # noqa: E402
from cdmtool.planning.profile import Profile  # noqa: E402

#: (quantity, axis label, unit)
_ROWS = (
    ("velocity", "velocity [mm/s]", "mm/s"),
    ("acceleration", "acceleration [mm/s²]", "mm/s²"),
    ("jerk", "jerk [mm/s³]", "mm/s³"),
)

_TITLES = {
    "convolution": "convolutional dynamic-jerk planning",
    "ruckig": "ruckig (time-optimal)",
    "jacobian": "iterative Jacobian",
}

#: one hue per module (modules past the sixth reuse them)
_MODULE_HUES = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
#: the shade of each cable within its module: how far its hue is mixed toward white
_SHADES = (0.0, 0.35, 0.6)
#: the line style and width of each cable within its module (dashes are for the limits)
_STYLES = (("-", 1.4), ("-.", 1.3), (":", 1.6))
#: lines of earlier modules are this much wider per module, so that a later module's line on
#: the same values leaves them visible as a border
_WIDER_PER_MODULE = 0.8
_MODULES = 4
LIMIT_STYLE = {"color": "0.35", "linestyle": "--", "linewidth": 0.9}



def cable_style(cable: int) -> dict[str, Any]:
    """Colour, line style and width of cable ``cable`` (from 1): its module's hue, a shade
    and a line style per cable within the module, wider lines for earlier modules."""
    module, k = divmod(cable - 1, CABLES_PER_MODULE)
    hue = np.array(to_rgb(_MODULE_HUES[module % len(_MODULE_HUES)]))
    style, width = _STYLES[k]
    width += _WIDER_PER_MODULE * (_MODULES - 1 - module % _MODULES)
    return {"color": tuple(hue + (1.0 - hue) * _SHADES[k]), "linestyle": style,
            "linewidth": width}


def _limit_lines(limits: MoveLimits) -> dict[str, list[tuple[float, str]]]:
    """Per quantity the limit values drawn (both signs) and their names."""
    lines = {
        "velocity": [(limits.v_max, "v_max")],
        "acceleration": [(limits.a_max, "a_max")],
        "jerk": [(limits.j_max, "j_max")],
    }
    if limits.a_dec != limits.a_max:
        lines["acceleration"].append((limits.a_dec, "a_max/K_a"))
    if limits.j_dec != limits.j_max:
        lines["jerk"].append((limits.j_dec, "j_max/K_j"))
    return lines


def describe_limits(limits: MoveLimits, suppress_hz: float | None = None) -> str:
    """The limits as the figure's title states them."""
    text = (f"v_max {limits.v_max:g} mm/s, a_max {limits.a_max:g} mm/s², "
            f"j_max {limits.j_max:g} mm/s³, K_a {limits.k_a:g}, K_j {limits.k_j:g}")
    text += f", suppressing {suppress_hz:g} Hz" if suppress_hz else ", no vibration suppression"
    return text


@functools.cache
def figure_suffixes() -> tuple[str, ...]:
    """The figure formats matplotlib can write, as suffixes."""
    supported = Figure().canvas.get_supported_filetypes()
    return tuple(sorted("." + k for k in supported))


def check_figure_path(path: str | Path) -> Path:
    """``path`` if matplotlib can write its format (by suffix) there, checked before planning."""
    return check_output_path(path, figure_suffixes(), "figure", "draw")


def draw_profiles(profiles: list[Profile], limits: MoveLimits, title: str = "",
                  suppress_hz: float | None = None) -> Figure:
    """One column per method, rows velocity / acceleration / jerk, a style per cable.

    Each panel scales itself (the iterative Jacobian's acceleration spikes would flatten the
    others) and states its peak above the plot.
    """
    n_cols = len(profiles)
    fig, axes = plt.subplots(3, n_cols, figsize=(4.8 * n_cols + 1.8, 8.6), squeeze=False,
                             sharex="col", constrained_layout=True)
    bounds = _limit_lines(limits)
    for col, profile in enumerate(profiles):
        t = profile.time
        for row, (quantity, label, unit) in enumerate(_ROWS):
            ax = axes[row, col]
            values = getattr(profile, quantity)
            for i in range(profile.n_cables):
                ax.plot(t, values[:, i], label=f"cable {i + 1:02d}", **cable_style(i + 1))
            for value, name in bounds[quantity]:
                for sign in (1, -1):
                    ax.axhline(sign * value, **LIMIT_STYLE, label="limits")
            peak = float(np.abs(values).max()) if values.size else 0.0
            ax.set_title(f"peak {peak:.4g} {unit}", loc="right", fontsize=8, color="0.3")
            ax.grid(True, alpha=0.3)
            if col == 0:
                ax.set_ylabel(label)
            if row == 0:
                head = _TITLES.get(profile.method, profile.method)
                ax.set_title(f"{head}\n{profile.duration:.3f} s at {profile.rate_hz:g} Hz",
                             loc="left", fontsize=10)
            if row == len(_ROWS) - 1:
                ax.set_xlabel("time [s]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    n_cables = profiles[0].n_cables
    keep = list(range(n_cables)) + [n_cables]  # the cables, then one entry for the limits
    fig.legend([handles[i] for i in keep], [labels[i] for i in keep],
               loc="outside right center", fontsize=8, ncols=1 if n_cables <= 12 else 2,
               title="cables", title_fontsize=9, handlelength=3)
    head = f"{title}\n" if title else ""
    fig.suptitle(head + describe_limits(limits, suppress_hz), fontsize=10)
    return fig


def plot_profiles(profiles: list[Profile], path: str | Path, limits: MoveLimits,
                  title: str = "", suppress_hz: float | None = None,
                  group: AtomicGroup | None = None) -> Path:
    """Draw :func:`draw_profiles` into ``path`` (format by suffix), on its own or within
    ``group`` (written with the profile it shows)."""
    path = check_figure_path(path)
    return save_figure(draw_profiles(profiles, limits, title, suppress_hz), path, group)


def save_figure(fig, path: Path, group: AtomicGroup | None = None, dpi: int = 120) -> Path:
    """Write ``fig`` to ``path`` (format by suffix) through a temporary file, on its own or
    within ``group``, and close it."""
    try:
        with atomic_group() if group is None else contextlib.nullcontext(group) as g, \
                g.open(path, "wb") as f:
            fig.savefig(f, format=path.suffix.lstrip(".").lower(), dpi=dpi)
    finally:
        plt.close(fig)
    return path
