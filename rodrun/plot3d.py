"""The figures of spatial (3D) runs (``rodrun plot`` on runs whose ``RunInfo.kind`` is spatial).

``shapes``    per run, a 3D view and its x-y, x-z and y-z projections (rodrun.statics_plot's one
              drawing of a rod with projections): plant shapes at evenly spaced instants over the last
              reference period, light (earliest) to dark (latest) with a colour bar of the time, the
              observer's estimate dashed, the sensed plant nodes, the reference path over the same
              time (red), the base (black square); equal scales, m.
``tracking``  the output per axis against its reference (x, y, z; the first run's reference dashed
              black), and the tracking-error norm |y - r| on a log scale with the settle threshold.
``inputs``    one panel per input, labelled with its actuated link and body axis (or tendon), by
              :func:`rodrun.plot.plot_torques`.

Time panels shade the disturbance windows, one legend below the panels gives the runs' colours,
as for planar runs (rodrun.plot).
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.colors import Normalize

from .metrics import experiment_of, reference_period
from .plot_common import (COLORS, DPI, FALLBACK_PERIOD, SHADE, SNAPSHOTS, WIDTH, _get, _mark_disturbances,
                          _only, _run_legend, _snapshot_indices, _style, save_figure, time_colorbar)
from .statics_plot import draw_rod, frame_rod_axes, rod_axes

SHAPES_HEIGHT = 6.0  # in per run


def _nodes(run: Any, channel: str) -> np.ndarray | None:
    """(T, N+1, 3) node positions of /plant or /estimate, or None when the run lacks them."""
    x, y, z = (_get(run, channel, c) for c in "xyz")
    if x is None or y is None or z is None or z.shape[1] != x.shape[1]:
        return None
    return np.stack([x, y, z], axis=-1)


def plot_shapes(runs: Sequence[Any], labels: Sequence[str], path: Path, dpi: float = DPI) -> Path:
    from matplotlib.figure import Figure

    n = len(runs)
    fig = Figure(figsize=(WIDTH, SHAPES_HEIGHT * n), dpi=dpi, layout="constrained")
    subs = np.atleast_1d(fig.subfigures(n, 1))
    for sub, run, label in zip(subs, runs, labels):
        ax3, proj = rod_axes(sub, fontsize=7)
        t = _get(run, "/plant", "t")
        period = reference_period(experiment_of(run)) or FALLBACK_PERIOD
        plant, est = _nodes(run, "/plant"), _nodes(run, "/estimate")
        idx = _snapshot_indices(t, period) if t is not None and plant is not None else np.array([], int)
        drawn = []
        norm = None
        if len(idx):
            norm = Normalize(float(t[idx[0]]), float(t[idx[-1]]) if len(idx) > 1 else float(t[idx[0]]) + 1e-9)
        n_nodes = plant.shape[1] if plant is not None else 0
        sensed = [k for k in getattr(run.info, "sensed_nodes_plant", ()) if 0 <= k < n_nodes]
        for j, k in enumerate(idx):
            color = SHADE(norm(float(t[k])))
            draw_rod(ax3, proj, plant[k], "-", color=color, lw=1.6, label="plant" if j == 0 else None)
            draw_rod(ax3, proj, plant[k, -1:], "o", color=color, ms=3)
            if sensed:
                draw_rod(ax3, proj, plant[k, sensed], "D", mfc="none", mec="darkorange", ms=5, mew=1.0,
                         label="sensed node" if j == 0 else None)
            drawn.append(plant[k])
            if est is not None and k < est.shape[0]:
                draw_rod(ax3, proj, est[k], "--", color="0.55", lw=0.9, alpha=0.7,
                         label="estimate" if j == 0 else None)
                drawn.append(est[k])
        r, tr = _get(run, "/reference", "r"), _get(run, "/reference", "t")
        if r is not None and tr is not None and r.shape[1] >= 3 and len(idx):
            sel = tr >= t[idx[0]] - period / SNAPSHOTS
            draw_rod(ax3, proj, r[sel, :3], "-", color="red", lw=1.2, label="reference")
            drawn.append(r[sel, :3])
        base = np.asarray(getattr(run.info, "base", (0.0, 0.0, 0.0))[:3], float)
        draw_rod(ax3, proj, base, "ks", ms=5)
        drawn.append(base[None])
        frame_rod_axes(ax3, proj, np.concatenate([d.reshape(-1, 3) for d in drawn]))
        sub.suptitle(textwrap.fill(f"{label}: last {period:g} s", width=90), fontsize=8)
        handles, texts = _only(ax3, lambda lab: not lab.startswith("_"), unique=True)
        if handles:
            sub.legend(handles, texts, loc="outside lower center", fontsize=7, ncol=len(texts), frameon=False)
        if norm is not None:
            time_colorbar(sub, norm, proj, fontsize=7)
    return save_figure(fig, path)


def plot_tracking(runs: Sequence[Any], labels: Sequence[str], path: Path, dpi: float = DPI) -> Path:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(WIDTH, 6.2), dpi=dpi, layout="constrained")
    axes = fig.subplots(4, 1, sharex=True)
    for i, run in enumerate(runs):
        color = COLORS[i % len(COLORS)]
        t, y, err = _get(run, "/output", "t"), _get(run, "/output", "y_true"), _get(run, "/output", "error")
        if i == 0:
            tr, r = _get(run, "/reference", "t"), _get(run, "/reference", "r")
            if r is not None and tr is not None:
                for c in range(min(3, r.shape[1])):
                    axes[c].plot(tr, r[:, c], "k--", lw=1.0, label="reference")
        if t is None:
            continue
        if y is not None:
            for c in range(min(3, y.shape[1])):
                axes[c].plot(t, y[:, c], color=color, lw=1.2)
        if err is not None:
            norm = np.sqrt(np.sum(err[:, :3] ** 2, axis=1))
            axes[3].semilogy(t, np.where(norm > 0, norm, np.nan), color=color, lw=1.0)  # log scale: hide zeros
    thresholds = {float(getattr(getattr(experiment_of(r), "metrics", None), "settle_threshold", 1e-3)) for r in runs}
    for k, th in enumerate(sorted(thresholds)):
        axes[3].axhline(th, color="0.5", lw=0.8, ls=":", label=f"settle threshold {th * 1e3:g} mm" if k == 0 else None)
    _mark_disturbances(axes, runs)
    for c, name in enumerate("xyz"):
        _style(axes[c], "", f"tip {name} (m)")
    _style(axes[3], "time (s)", "|error| (m)")
    axes[3].set_yscale("log")
    axes[3].legend(*_only(axes[3], lambda lab: lab.startswith("settle threshold")), fontsize=7, loc="upper right")
    _run_legend(fig, axes[0], labels, extra=("reference",))
    return save_figure(fig, path)
