"""What the figures of logged runs share (rodrun.plot for both rod kinds, rodrun.plot3d for spatial runs):
sizes, colours, the channel accessor, snapshot instants, time-panel decorations and the run legend."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.colors import LinearSegmentedColormap
from matplotlib.figure import Figure

from .errors import RodrunError
from .geometry import as_2d
from .metrics import experiment_of
from .safeio import write_atomically

DPI = 150
WIDTH = 7.0  # in
SNAPSHOTS = 8  # shapes drawn over one period
FALLBACK_PERIOD = 0.2  # s, when the spec has no reference frequency
COLORS = ("C0", "C3", "C2", "C1", "C4", "C5", "C6", "C7")
FORMATS = ("png", "svg", "pdf")
SHADE = LinearSegmentedColormap.from_list("rodrun_time", [(0.72, 0.76, 0.9), (0.1, 0.2, 0.6)])


class PlotError(RodrunError, ValueError):
    """Bad plot request (no runs, label count mismatch, unknown format)."""

    exit_code = 2


def _get(run: Any, channel: str, fld: str) -> np.ndarray | None:
    ch = run.channels.get(channel)
    if ch is None or fld not in ch:
        return None
    a = np.asarray(ch[fld], dtype=float)
    return as_2d(a) if fld != "t" else a


def _style(ax, xlabel: str, ylabel: str) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)


def _new_figure(height: float, dpi: float = DPI) -> Figure:
    return Figure(figsize=(WIDTH, height), dpi=dpi, layout="constrained")


def _snapshot_indices(t: np.ndarray, period: float) -> np.ndarray:
    """Indices of SNAPSHOTS samples evenly spread over the last ``period`` of t."""
    finite = np.flatnonzero(np.isfinite(t))
    if finite.size == 0:
        return np.array([], dtype=int)
    t_end = t[finite[-1]]
    start = max(t[finite[0]], t_end - period)
    targets = np.linspace(start, t_end, SNAPSHOTS, endpoint=False) + (t_end - start) / SNAPSHOTS
    return np.unique(np.clip(np.searchsorted(t, targets), 0, finite[-1]))


def _view_start(run: Any) -> float:
    """Start of the metrics window recorded in the run's spec (default 0.3 s), capped to the run's end."""
    from .metrics import DEFAULT_WINDOW

    exp = experiment_of(run)
    t0 = exp.metrics.window[0] if exp is not None else DEFAULT_WINDOW[0]
    t = _get(run, "/control", "t")
    return min(t0, float(t[-1])) if t is not None and t.size else t0


def disturbance_windows(run: Any) -> list[tuple[float, float]]:
    """[t_start, t_end) s of each disturbance in the run's spec (empty without spec or disturbances)."""
    exp = experiment_of(run)
    return [(float(d.t_start), float(d.t_end)) for d in getattr(exp, "disturbances", ())] if exp is not None else []


def _mark_disturbances(axes: Sequence[Any], runs: Sequence[Any]) -> None:
    spans = sorted({w for run in runs for w in disturbance_windows(run)})
    for ax in axes:
        for i, (a, b) in enumerate(spans):
            ax.axvspan(a, b, color="orange", alpha=0.15, lw=0, label="disturbance" if i == 0 else None)


def _frame(ax, xs: list[np.ndarray], ys: list[np.ndarray], pad: float = 0.06) -> None:
    """Equal-aspect limits around the drawn points (the rod, the path), not a fixed box."""
    x = np.concatenate([np.ravel(a) for a in xs]) if xs else np.array([])
    y = np.concatenate([np.ravel(a) for a in ys]) if ys else np.array([])
    ok = np.isfinite(x) & np.isfinite(y)
    if not ok.any():
        return
    x, y = x[ok], y[ok]
    span = max(x.max() - x.min(), y.max() - y.min(), 1e-6)
    m = pad * span
    ax.set_xlim(x.min() - m, x.max() + m)
    ax.set_ylim(y.min() - m, y.max() + m)
    ax.set_aspect("equal", adjustable="box")


def _only(ax, keep, unique: bool = False) -> tuple[list, list]:
    """(handles, labels) of an axis' legend entries whose label passes ``keep``."""
    pairs = [(h, lab) for h, lab in zip(*ax.get_legend_handles_labels()) if keep(lab)]
    if unique:
        pairs = list({lab: (h, lab) for h, lab in pairs}.values())
    return [h for h, _ in pairs], [lab for _, lab in pairs]


def _run_legend(fig, ax, labels: Sequence[str], extra: tuple[str, ...] = ()) -> None:
    """One legend of the runs' colours (and ``extra`` entries of ``ax``) below the panels."""
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=COLORS[i % len(COLORS)], lw=1.5) for i in range(len(labels))]
    texts = list(labels)
    for h, lab in zip(*ax.get_legend_handles_labels()):
        if lab in extra and lab not in texts:
            handles.insert(0, h)
            texts.insert(0, lab)
    wide = max((len(t) for t in texts), default=0) > 40
    fig.legend(handles, texts, loc="outside lower center", fontsize=7, ncol=1 if wide else min(len(texts), 4),
               frameon=False)


def time_colorbar(fig, norm, axes: Sequence[Any], fontsize: float = 8) -> None:
    """The colour bar of the snapshots' times (SHADE over ``norm``) beside ``axes`` of ``fig`` (or a SubFigure)."""
    from matplotlib.cm import ScalarMappable

    bar = fig.colorbar(ScalarMappable(norm=norm, cmap=SHADE), ax=list(axes), shrink=0.8, pad=0.02)
    bar.set_label("time of the plant shape (s)", fontsize=fontsize)
    bar.ax.tick_params(labelsize=fontsize - 1)


def save_figure(fig, path: Path) -> Path:
    """Write ``fig`` to ``path`` atomically, the format from its suffix (``plot -o``)."""
    write_atomically(path, lambda tmp: fig.savefig(tmp, format=path.suffix[1:] or None), "plot -o")
    return path
