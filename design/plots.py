"""The Pareto-front figure of a sweep."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_pareto(rows: list[dict[str, Any]], eps: tuple[float, ...], path: Path) -> None:
    """Pairwise criteria (N_p, N_c, D_e): every design faint, Pareto designs marked, one colour per ε."""
    pairs = [("N_p", "N_c"), ("N_p", "D_e"), ("N_c", "D_e")]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), constrained_layout=True)
    colours = plt.get_cmap("tab10")
    for k, e in enumerate(eps):
        sel = [r for r in rows if r["eps"] == e]
        par = [r for r in sel if r["pareto"]]
        for ax, (a, b) in zip(axes, pairs):
            ax.scatter([r[a] for r in sel], [r[b] for r in sel], s=8, color=colours(k), alpha=0.18, linewidths=0)
            size = 70 * 0.6**k  # later ε drawn smaller, so every set stays visible
            ax.scatter([r[a] for r in par], [r[b] for r in par], s=size, color=colours(k), edgecolors="k",
                       linewidths=0.6, label=f"ε = {e:g} m³: {len(par)} Pareto of {len(sel)}")
    labels = {"N_p": "N_p (reachable positions)", "N_c": "N_c (orientations per position)", "D_e": "D_e (mean |det E|, m³)"}
    for ax, (a, b) in zip(axes, pairs):
        ax.set_xlabel(labels[a])
        ax.set_ylabel(labels[b])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Design sweep: Pareto-optimal designs (outlined) for each ε")
    fig.savefig(path, format="png", dpi=110)
    plt.close(fig)
