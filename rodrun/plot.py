"""Paper-style figures of logged runs (cf. the paper's Figs. 4-7), with matplotlib.

:func:`plot_runs` takes runs read back from their MCAP logs
(``rodrun.log.read_run``; anything with ``.info``, ``.channels`` in the
:mod:`rodrun.channels` layout works, e.g. a ``SimResult``) and writes three
PNGs:

``shapes.png``    one panel per run: plant shapes (and, lighter, the observer's
                  estimate) at evenly spaced instants over the last reference
                  period of the run, with the reference path; equal axes, m
                  (paper Figs. 4-5).
``tracking.png``  reference vs output x(t) and y(t), and the tip-error norm on a
                  log scale (paper Figs. 6-7, top).
``torques.png``   one panel per actuator: control torque u_j(t), N m
                  (paper Figs. 6-7, bottom); the y range covers the torques from
                  the metrics window's start on, a larger start-up peak is clipped
                  (and its size printed in the panel).

Several runs are overlaid (tracking, torques) with a legend. Figures are
built on :class:`matplotlib.figure.Figure` directly (Agg canvas, no pyplot, no
window), 7 in wide at 150 dpi: readable at README size.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.figure import Figure

from .errors import RodrunError
from .metrics import experiment_of

DPI = 150
WIDTH = 7.0  # in
SNAPSHOTS = 8  # shapes drawn over one period
FALLBACK_PERIOD = 0.2  # s, when the spec has no reference frequency
COLORS = ("C0", "C3", "C2", "C1", "C4", "C5", "C6", "C7")


class PlotError(RodrunError, ValueError):
    """Bad plot request (no runs, label count mismatch)."""

    exit_code = 2


def reference_period(exp: Any) -> float | None:
    """Period (s) of an experiment's reference: 1 / its lowest positive frequency, or None (not periodic)."""
    freq = getattr(exp.reference, "frequency", None) if exp is not None else None
    if freq is None:
        return None
    freqs = np.ravel(np.asarray(freq, dtype=float))
    freqs = freqs[np.isfinite(freqs) & (freqs > 0)]
    return float(1.0 / freqs.min()) if freqs.size else None


def _get(run: Any, channel: str, fld: str) -> np.ndarray | None:
    ch = run.channels.get(channel)
    if ch is None or fld not in ch:
        return None
    a = np.asarray(ch[fld], dtype=float)
    return a.reshape(a.shape[0], -1) if fld != "t" else a


def _style(ax, xlabel: str, ylabel: str) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)


def _new_figure(height: float) -> Figure:
    fig = Figure(figsize=(WIDTH, height), dpi=DPI, layout="constrained")
    return fig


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
    from .metrics import DEFAULT_WINDOW, experiment_of

    exp = experiment_of(run)
    t0 = exp.metrics.window[0] if exp is not None else DEFAULT_WINDOW[0]
    t = _get(run, "/control", "t")
    return min(t0, float(t[-1])) if t is not None and t.size else t0


def plot_shapes(runs: Sequence[Any], labels: Sequence[str], path: Path) -> Path:
    n = len(runs)
    fig = _new_figure(4.0)
    axes = fig.subplots(1, n, squeeze=False)[0]
    for ax, run, label in zip(axes, runs, labels):
        t = _get(run, "/plant", "t")
        period = reference_period(experiment_of(run)) or FALLBACK_PERIOD
        px, py = _get(run, "/plant", "x"), _get(run, "/plant", "y")
        ex, ey = _get(run, "/estimate", "x"), _get(run, "/estimate", "y")
        idx = _snapshot_indices(t, period) if t is not None and px is not None else np.array([], int)
        shades = np.linspace(0.35, 1.0, max(len(idx), 1))
        for j, k in enumerate(idx):
            ax.plot(px[k], py[k], "-", color=(0.1, 0.2, 0.6, shades[j]), lw=1.6,
                    label="plant" if j == 0 else None)
            ax.plot(px[k, -1], py[k, -1], "o", color=(0.1, 0.2, 0.6, shades[j]), ms=3)
            if ex is not None and ey is not None and k < ex.shape[0]:
                ax.plot(ex[k], ey[k], "--", color="0.55", lw=0.9, alpha=0.7,
                        label="estimate" if j == 0 else None)
        r, tr = _get(run, "/reference", "r"), _get(run, "/reference", "t")
        if r is not None and tr is not None and len(idx):
            t0 = t[idx[0]] - period / SNAPSHOTS
            sel = tr >= t0
            ax.plot(r[sel, 0], r[sel, 1], "-", color="red", lw=1.2, label="reference")
        base = getattr(run.info, "base", (0.0, 0.0, 0.0))
        ax.plot(base[0], base[1], "ks", ms=5)
        ax.set_aspect("equal", adjustable="datalim")
        _style(ax, "x (m)", "y (m)")
        ax.set_title(f"{label}: last {period:g} s", fontsize=9)
        ax.legend(fontsize=7, loc="lower right")
    fig.savefig(path)
    return path


def plot_tracking(runs: Sequence[Any], labels: Sequence[str], path: Path) -> Path:
    fig = _new_figure(5.0)
    ax_x, ax_y, ax_e = fig.subplots(3, 1, sharex=True)
    for i, (run, label) in enumerate(zip(runs, labels)):
        color = COLORS[i % len(COLORS)]
        t = _get(run, "/output", "t")
        y = _get(run, "/output", "y_true")
        err = _get(run, "/output", "error")
        if i == 0:
            tr, r = _get(run, "/reference", "t"), _get(run, "/reference", "r")
            if r is not None and tr is not None:
                ax_x.plot(tr, r[:, 0], "k--", lw=1.0, label="reference")
                ax_y.plot(tr, r[:, 1], "k--", lw=1.0, label="reference")
        if t is None:
            continue
        if y is not None:
            ax_x.plot(t, y[:, 0], color=color, lw=1.2, label=label)
            ax_y.plot(t, y[:, 1], color=color, lw=1.2, label=label)
        if err is not None:
            norm = np.sqrt(np.sum(err[:, :2] ** 2, axis=1))
            norm = np.where(norm > 0, norm, np.nan)  # log scale: hide exact zeros
            ax_e.semilogy(t, norm, color=color, lw=1.0, label=label)
    ax_e.axhline(1e-3, color="0.5", lw=0.8, ls=":", label="1 mm")
    _style(ax_x, "", "tip x (m)")
    _style(ax_y, "", "tip y (m)")
    _style(ax_e, "time (s)", "|error| (m)")
    ax_e.set_yscale("log")
    ax_x.legend(fontsize=7, loc="upper right", ncol=min(len(runs) + 1, 4))
    ax_e.legend(fontsize=7, loc="upper right", ncol=min(len(runs) + 1, 4))
    fig.savefig(path)
    return path


def plot_torques(runs: Sequence[Any], labels: Sequence[str], path: Path) -> Path:
    m = max((_get(r, "/control", "u").shape[1] for r in runs if _get(r, "/control", "u") is not None),
            default=1)
    fig = _new_figure(4.0)
    axes = fig.subplots(m, 1, sharex=True, squeeze=False)[:, 0]
    for i, (run, label) in enumerate(zip(runs, labels)):
        t, u = _get(run, "/control", "t"), _get(run, "/control", "u")
        if t is None or u is None:
            continue
        acts = getattr(run.info, "actuators_plant", ())
        for j in range(u.shape[1]):
            axes[j].plot(t, u[:, j], color=COLORS[i % len(COLORS)], lw=1.0, label=label)
            link = f" (link {acts[j]})" if j < len(acts) else ""
            axes[j].set_ylabel(f"$\\tau_{j + 1}${link} (N m)", fontsize=8)
    # the start-up transient can peak 100x above the steady torques: scale the axes to the
    # post-transient part (t >= the metrics window start) and say what was clipped
    t_view = min(_view_start(r) for r in runs)
    for j, ax in enumerate(axes):
        ax.grid(True, alpha=0.3)
        steady, peak = [], 0.0
        for run in runs:
            t, u = _get(run, "/control", "t"), _get(run, "/control", "u")
            if t is None or u is None or j >= u.shape[1]:
                continue
            uj = u[:, j][np.isfinite(u[:, j])]
            tj = t[np.isfinite(u[:, j])]
            if uj.size:
                peak = max(peak, float(np.max(np.abs(uj))))
                steady.append(uj[tj >= t_view])
        steady = np.concatenate(steady) if steady else np.array([])
        if steady.size:
            lo, hi = float(steady.min()), float(steady.max())
            pad = 0.15 * max(hi - lo, 1e-9)
            if peak > max(abs(lo), abs(hi)) + 2 * pad:
                ax.set_ylim(lo - pad, hi + pad)
                ax.text(0.01, 0.97, f"start-up peak {peak:.3g} N m clipped", transform=ax.transAxes,
                        fontsize=7, va="top", color="0.35",
                        bbox=dict(facecolor="white", edgecolor="none", alpha=0.8, pad=1.0))
    axes[-1].set_xlabel("time (s)")
    axes[0].legend(fontsize=7, loc="upper right", ncol=min(len(runs), 4))
    fig.savefig(path)
    return path


def plot_runs(runs: Sequence[Any], labels: Sequence[str] | None, out_dir: str | Path) -> list[Path]:
    """Write shapes.png, tracking.png and torques.png for one or several runs into out_dir.

    labels: one per run (None -> each run's ``info.name``). Returns the written paths.
    """
    runs = list(runs)
    if not runs:
        raise PlotError("plot: no runs given")
    if labels is None or len(labels) == 0:
        labels = [getattr(r.info, "name", f"run {i + 1}") for i, r in enumerate(runs)]
    if len(labels) != len(runs):
        raise PlotError(f"plot: {len(labels)} labels for {len(runs)} runs (give one --label per run)")
    out = Path(out_dir)
    blocker = next((p for p in (out, *out.parents) if p.exists()), None)
    if blocker is not None and not blocker.is_dir():
        raise PlotError(f"plot: output directory {out} cannot be created: {blocker} is a file")
    out.mkdir(parents=True, exist_ok=True)
    return [
        plot_shapes(runs, labels, out / "shapes.png"),
        plot_tracking(runs, labels, out / "tracking.png"),
        plot_torques(runs, labels, out / "torques.png"),
    ]
