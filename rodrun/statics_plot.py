"""The figure of ``rodrun statics -o FIG``: the equilibrium shape (planar: x-y; spatial: a 3D view and its
three projections), written through rodrun.safeio.write_atomically (matplotlib, Agg canvas)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .safeio import write_atomically


def statics_figure(path: str | Path, nodes: np.ndarray, title: str) -> Path:
    """Draw the (N+1, 2 | 3) node positions to path (format from its suffix); returns path."""
    from matplotlib.figure import Figure

    path = Path(path)
    nodes = np.asarray(nodes, float)
    if nodes.shape[1] == 2:
        fig = Figure(figsize=(4.5, 4.5), dpi=120, layout="constrained")
        ax = fig.add_subplot()
        ax.plot(nodes[:, 0], nodes[:, 1], "-o", ms=2, lw=1.5)
        ax.plot(*nodes[0], "ks", ms=5)
        ax.set(xlabel="x (m)", ylabel="y (m)", aspect="equal")
        ax.grid(alpha=0.3)
    else:
        fig = Figure(figsize=(8.0, 7.0), dpi=120, layout="constrained")
        ax3 = fig.add_subplot(2, 2, 1, projection="3d")
        ax3.plot(nodes[:, 0], nodes[:, 1], nodes[:, 2], "-o", ms=2, lw=1.5)
        ax3.scatter(*nodes[0], color="k", marker="s")
        ax3.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
        span = max(float(np.ptp(nodes, axis=0).max()), 1e-9)
        mid = 0.5 * (nodes.max(axis=0) + nodes.min(axis=0))
        ax3.set(xlim=(mid[0] - span / 2, mid[0] + span / 2), ylim=(mid[1] - span / 2, mid[1] + span / 2),
                zlim=(mid[2] - span / 2, mid[2] + span / 2))
        for k, (i, j) in enumerate(((0, 1), (0, 2), (1, 2)), start=2):
            ax = fig.add_subplot(2, 2, k)
            ax.plot(nodes[:, i], nodes[:, j], "-o", ms=2, lw=1.5)
            ax.plot(nodes[0, i], nodes[0, j], "ks", ms=5)
            ax.set(xlabel=f"{'xyz'[i]} (m)", ylabel=f"{'xyz'[j]} (m)", aspect="equal", title=f"{'xyz'[i]}-{'xyz'[j]}",
                   xlim=(mid[i] - 0.55 * span, mid[i] + 0.55 * span), ylim=(mid[j] - 0.55 * span, mid[j] + 0.55 * span))
            ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    write_atomically(path, lambda tmp: fig.savefig(tmp, format=path.suffix[1:] or None), "statics -o")
    return path
