"""The figure of ``cdmtool sim stiffness-map``: the end point's stiffness over pretension, one
panel per pose, one curve per impedance stiffening β (and the principal stiffnesses beneath)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from cdmtool.io.figures import save_figure
from cdmtool.io.files import AtomicGroup


def _pose_label(joints_deg) -> str:
    bent = [f"θ{j + 1} = {q:g}°" for j, q in enumerate(joints_deg) if q]
    return ", ".join(bent) if bent else "straight"


def plot_stiffness_map(summary: dict, path: str | Path, group: AtomicGroup | None = None
                       ) -> Path:
    """Top row: the stiffness along the direction (N/m) against the pretension, one panel per
    pose, one curve per β; bottom row: the principal stiffnesses (K_x's finite eigenvalues) of
    the same points, dashed. ``summary``: the command's JSON object."""
    poses = summary["poses_deg"]
    betas = summary["stiffenings"]
    pretensions = np.asarray(summary["pretensions_n"], dtype=float)
    points = summary["points"]
    n = len(poses)
    fig, axes = plt.subplots(2, n, figsize=(3.6 * n + 1.0, 6.4), squeeze=False,
                             sharex=True, sharey="row", constrained_layout=True)
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.85, max(len(betas), 1)))
    d = ", ".join(f"{x:.3g}" for x in summary["direction"])
    for i, pose in enumerate(poses):
        top, bottom = axes[0, i], axes[1, i]
        for j, beta in enumerate(betas):
            rows = [points[(i * len(pretensions) + p) * len(betas) + j]
                    for p in range(len(pretensions))]
            along = [r["along_direction_n_m"] if r["holds"] else np.nan for r in rows]
            label = "impedance off" if beta == 1 else f"β = {beta:g}"
            top.plot(pretensions, along, "o-", color=colours[j], label=label, markersize=4)
            for r, t in zip(rows, pretensions):
                if not r["holds"]:
                    top.plot([t], [np.nan], "x", color=colours[j])
            for e in range(3):
                eig = [r["eigenvalues_n_m"][e] if r["holds"] and r["eigenvalues_n_m"][e]
                       is not None else np.nan for r in rows]
                bottom.plot(pretensions, eig, "--", color=colours[j], linewidth=1.0,
                            marker=".", label=label if e == 0 else None)
            failed = [t for r, t in zip(rows, pretensions) if not r["holds"]]
            if failed and j == 0:
                top.annotate(f"not held at {', '.join(f'{t:g}' for t in failed)} N",
                             (0.02, 0.02), xycoords="axes fraction", fontsize=7)
        top.set_title(_pose_label(pose), fontsize=10, loc="left")
        top.set_yscale("log")
        bottom.set_yscale("log")
        bottom.set_xlabel("pretension [N]")
        for ax in (top, bottom):
            ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].set_ylabel(f"stiffness along ({d}) [N/m]")
    axes[1, 0].set_ylabel("principal stiffnesses [N/m]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("end-point stiffness of the arm model: poses × pretension × impedance β "
                 "(K = 1/(dᵀ·C·d), C = J_p·K_q⁻¹·J_pᵀ)", fontsize=11)
    return save_figure(fig, Path(path), group)
