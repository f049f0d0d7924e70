"""Drawing a 3D rod with its projections (one description, used by ``rodrun statics -o FIG`` and by the
shapes figure of spatial runs, rodrun.plot3d), and the figure of ``rodrun statics -o FIG``: the
equilibrium shape (planar: x-y; spatial: a 3D view and its three projections), written through
rodrun.safeio.write_atomically (matplotlib, Agg canvas)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from .safeio import write_atomically

#: the projections drawn beside the 3D view: (horizontal, vertical) coordinate indices
PROJECTIONS = ((0, 1), (0, 2), (1, 2))
AXIS_NAMES = "xyz"


def rod_axes(fig, fontsize: float | None = None) -> tuple:
    """A 2 x 2 grid on ``fig`` (a Figure or SubFigure): the 3D view top left, then the x-y, x-z and y-z
    projections. Returns (3D axes, [the three projection axes])."""
    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    ax3.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    proj = []
    for k, (i, j) in enumerate(PROJECTIONS, start=2):
        ax = fig.add_subplot(2, 2, k)
        ax.set_xlabel(f"{AXIS_NAMES[i]} (m)", fontsize=fontsize)
        ax.set_ylabel(f"{AXIS_NAMES[j]} (m)", fontsize=fontsize)
        ax.set_title(f"{AXIS_NAMES[i]}-{AXIS_NAMES[j]}", fontsize=fontsize)
        ax.grid(alpha=0.3)
        proj.append(ax)
    if fontsize is not None:
        for ax in (ax3, *proj):
            ax.tick_params(labelsize=fontsize * 0.85)
        for axis in (ax3.xaxis, ax3.yaxis, ax3.zaxis):
            axis.label.set_size(fontsize)
    return ax3, proj


def draw_rod(ax3, proj: Sequence, points: np.ndarray, fmt: str = "-", **style) -> None:
    """Draw (n, 3) points (a rod's nodes, a path, one marker) in the 3D view and in each projection,
    with the same matplotlib ``fmt`` and ``style``."""
    p = np.asarray(points, float).reshape(-1, 3)
    ax3.plot(p[:, 0], p[:, 1], p[:, 2], fmt, **style)
    style.pop("label", None)  # one legend entry: the 3D view's
    for ax, (i, j) in zip(proj, PROJECTIONS):
        ax.plot(p[:, i], p[:, j], fmt, **style)


def frame_rod_axes(ax3, proj: Sequence, points: np.ndarray, pad: float = 0.55) -> None:
    """Equal scales around (n, 3) points: a cube in the 3D view; in each projection an equal-aspect square
    window on that projection's own extent (at least a quarter of the largest 3D extent, so that a rod seen
    end-on is not magnified to nothing), plus ``pad - 0.5`` of it on each side."""
    p = np.asarray(points, float).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    if not len(p):
        return
    extent = np.ptp(p, axis=0)
    span = max(float(extent.max()), 1e-9)
    mid = 0.5 * (p.max(axis=0) + p.min(axis=0))
    ax3.set(xlim=(mid[0] - span / 2, mid[0] + span / 2), ylim=(mid[1] - span / 2, mid[1] + span / 2),
            zlim=(mid[2] - span / 2, mid[2] + span / 2))
    for ax, (i, j) in zip(proj, PROJECTIONS):
        own = max(float(extent[i]), float(extent[j]), 0.25 * span)
        ax.set(aspect="equal", xlim=(mid[i] - pad * own, mid[i] + pad * own),
               ylim=(mid[j] - pad * own, mid[j] + pad * own))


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
        ax3, proj = rod_axes(fig)
        draw_rod(ax3, proj, nodes, "-o", ms=2, lw=1.5)
        draw_rod(ax3, proj, nodes[:1], "ks", ms=5)
        frame_rod_axes(ax3, proj, nodes)
    fig.suptitle(title, fontsize=9)
    write_atomically(path, lambda tmp: fig.savefig(tmp, format=path.suffix[1:] or None), "statics -o")
    return path
