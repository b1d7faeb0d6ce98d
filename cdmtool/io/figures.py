"""Figures of planned profiles: the paper's Fig. 5 (velocity, acceleration and jerk of every
cable, with the compared methods side by side)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cdmtool.errors import InputError  # noqa: E402
from cdmtool.io.files import atomic_output  # noqa: E402
from cdmtool.planning.profile import Profile  # noqa: E402

_ROWS = (
    ("velocity", "velocity [mm/s]"),
    ("acceleration", "acceleration [mm/s²]"),
    ("jerk", "jerk [mm/s³]"),
)

_TITLES = {
    "convolution": "convolutional dynamic-jerk planning",
    "ruckig": "ruckig (time-optimal)",
    "jacobian": "iterative Jacobian",
}


def _colours(n: int) -> list:
    cmap = plt.get_cmap("tab20" if n > 10 else "tab10")
    return [cmap(i % cmap.N) for i in range(n)]


def check_figure_path(path: str | Path) -> Path:
    """``path`` if matplotlib can write its format (by suffix), else InputError."""
    path = Path(path)
    supported = plt.figure().canvas.get_supported_filetypes()
    plt.close("all")
    if path.suffix.lstrip(".").lower() not in supported:
        raise InputError(f"cannot draw {path}: the figure's suffix must be one of "
                         f"{', '.join('.' + k for k in sorted(supported))}")
    return path


def plot_profiles(profiles: list[Profile], path: str | Path, title: str = "") -> Path:
    """One column per method, rows velocity / acceleration / jerk, one colour per cable.

    Rows share their y-axis across methods only where the ranges are comparable: the iterative
    Jacobian's acceleration spikes would flatten the others, so each panel scales itself and
    says its peak.
    """
    n_cols = len(profiles)
    fig, axes = plt.subplots(3, n_cols, figsize=(4.6 * n_cols + 1.6, 8.2), squeeze=False,
                             sharex="col", constrained_layout=True)
    colours = _colours(profiles[0].n_cables)
    for col, profile in enumerate(profiles):
        t = profile.time
        for row, (quantity, label) in enumerate(_ROWS):
            ax = axes[row, col]
            values = getattr(profile, quantity)
            for i in range(profile.n_cables):
                ax.plot(t, values[:, i], color=colours[i], lw=1.1, label=f"cable {i + 1:02d}")
            peak = float(np.abs(values).max()) if values.size else 0.0
            ax.text(0.99, 0.97, f"peak {peak:.4g}", transform=ax.transAxes, ha="right",
                    va="top", fontsize=8, color="0.3")
            ax.grid(True, alpha=0.3)
            if col == 0:
                ax.set_ylabel(label)
            if row == 0:
                head = _TITLES.get(profile.method, profile.method)
                ax.set_title(f"{head}\n{profile.duration:.3f} s at {profile.rate_hz:g} Hz",
                             fontsize=10)
            if row == len(_ROWS) - 1:
                ax.set_xlabel("time [s]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right center", fontsize=8,
               ncols=1 if len(labels) <= 12 else 2, title="cables", title_fontsize=9)
    if title:
        fig.suptitle(title)
    path = check_figure_path(path)
    with atomic_output(path, "wb") as f:
        fig.savefig(f, format=path.suffix.lstrip(".").lower(), dpi=120)
    plt.close(fig)
    return path
