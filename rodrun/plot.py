"""Paper-style figures of logged runs (cf. the paper's Figs. 4-7), with matplotlib.

:func:`plot_runs` takes runs read back from their MCAP logs
(``rodrun.log.read_run``; anything with ``.info``, ``.channels`` in the
:mod:`rodrun.channels` layout works, e.g. a ``SimResult``) and writes three
figures (``fmt`` png, svg or pdf) -- for planar runs; spatial runs get ``shapes``, ``tracking`` and
``inputs`` of :mod:`rodrun.plot3d` (3D views with projections, per-axis tracking):

``shapes``    one panel per run: plant shapes (and, dashed, the observer's
              estimate) at evenly spaced instants over the last reference period
              of the run, shaded light (earliest) to dark (latest) with a colour
              bar of the time, sensed plant nodes marked, the reference path; equal
              axes framed on the rod and the path, m (paper Figs. 4-5); the figure is as
              wide as its panels need (up to 7 in), the legend below them.
``tracking``  reference vs output x(t) and y(t), the tip-error norm on a log
              scale (paper Figs. 6-7, top), and, when a run's output is
              ``tip_pose``, its tip angle against the reference angle, rad.
``torques``   one panel per actuator: control torque u_j(t), N m (paper Figs.
              6-7, bottom), the actuated link in the y-label (or, when the runs
              differ, each run's link in a legend in the run's colour); the y
              range covers the torques from the metrics window's start on, a
              larger start-up peak is clipped (and its size printed in the panel).

Time panels shade each run's disturbance windows ``[t_start, t_end)``; one
legend below the panels gives the runs' colours. Runs
are labelled by their name plus the spec fields that differ between the plotted
runs (``circle controller.outer.alpha=30``), or by ``labels``. Figures are built
on :class:`matplotlib.figure.Figure` directly (Agg canvas, no pyplot, no
window), 7 in wide at 150 dpi by default: readable at README size.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.colors import Normalize

from .metrics import experiment_of, reference_period
from .plot_common import (COLORS, DPI, FALLBACK_PERIOD, FORMATS, SHADE, SNAPSHOTS, WIDTH, PlotError,  # noqa: F401
                          _frame, _get, _mark_disturbances, _new_figure, _only, _run_legend, _snapshot_indices,
                          _style, _view_start, disturbance_windows, save_figure, time_colorbar)
from .safeio import check_output_target

LABEL_CHARS = 80  # longest automatic label
SHAPE_PANEL_HEIGHT = 2.9  # in: the drawing height of a shapes panel (4 in figure minus title and legend)
SHAPES_MARGIN = 0.75  # in per shapes panel: its y-axis label and ticks
SHAPES_BAR = 1.0  # in: the colour bar of the shapes figure and its label
MIN_SHAPES_WIDTH = 3.0  # in

__all__ = ["FORMATS", "PlotError", "plot_runs", "reference_period", "run_labels", "split_labels"]


def split_labels(labels: Sequence[str] | None) -> list[str] | None:
    """--label values, each possibly 'a,b,c', -> one flat list (None/empty -> None)."""
    if not labels:
        return None
    return [part.strip() for item in labels for part in str(item).split(",")]


def _flat_spec(run: Any) -> dict[str, Any]:
    """Dotted path -> value of a run's resolved spec ({} when it has none)."""
    import yaml

    from .runs import _flatten

    text = getattr(run.info, "spec_yaml", "") or getattr(run, "spec_yaml", "") or ""
    try:
        data = yaml.safe_load(text) if text else None
    except yaml.YAMLError:
        return {}
    return _flatten(data) if isinstance(data, dict) else {}


def run_labels(runs: Sequence[Any]) -> list[str]:
    """Default labels: each run's name, plus the spec fields whose values differ between the runs.

    One run: its name. Runs with equal names and equal specs get ``#1``, ``#2``.
    """
    from .sweep import yaml_value

    names = [str(getattr(r.info, "name", "") or f"run {i + 1}") for i, r in enumerate(runs)]
    if len(runs) < 2:
        return names
    flats = [_flat_spec(r) for r in runs]
    # fields every run's spec has (a log from an older rodrun may lack a newer field: not a difference)
    keys = [k for k in flats[0] if k != "name" and all(k in f for f in flats[1:])]
    differing = [k for k in keys if len({repr(f[k]) for f in flats}) > 1]
    labels = []
    for name, flat in zip(names, flats):
        parts = [f"{k}={flat[k] if isinstance(flat[k], str) else yaml_value(flat[k])}" for k in differing]
        text = " ".join([name, *parts])
        labels.append(text if len(text) <= LABEL_CHARS else text[: LABEL_CHARS - 1] + "…")
    if len(set(labels)) < len(labels):
        labels = [f"{lab} #{i + 1}" for i, lab in enumerate(labels)]
    return labels


def plot_shapes(runs: Sequence[Any], labels: Sequence[str], path: Path, dpi: float = DPI) -> Path:
    n = len(runs)
    fig = _new_figure(4.0, dpi)
    axes = fig.subplots(1, n, squeeze=False)[0]
    last_norm = None
    for ax, run, label in zip(axes, runs, labels):
        t = _get(run, "/plant", "t")
        period = reference_period(experiment_of(run)) or FALLBACK_PERIOD
        px, py = _get(run, "/plant", "x"), _get(run, "/plant", "y")
        ex, ey = _get(run, "/estimate", "x"), _get(run, "/estimate", "y")
        idx = _snapshot_indices(t, period) if t is not None and px is not None else np.array([], int)
        xs, ys = [], []
        if len(idx):
            norm = Normalize(float(t[idx[0]]), float(t[idx[-1]]) if len(idx) > 1 else float(t[idx[0]]) + 1e-9)
            last_norm = norm
        sensed = [k for k in getattr(run.info, "sensed_nodes_plant", ()) if px is not None and 0 <= k < px.shape[1]]
        for j, k in enumerate(idx):
            color = SHADE(norm(float(t[k])))
            ax.plot(px[k], py[k], "-", color=color, lw=1.6, label="plant" if j == 0 else None)
            ax.plot(px[k, -1], py[k, -1], "o", color=color, ms=3)
            if sensed:
                ax.plot(px[k, sensed], py[k, sensed], "D", mfc="none", mec="darkorange", ms=5, mew=1.0,
                        label="sensed node" if j == 0 else None)
            xs.append(px[k])
            ys.append(py[k])
            if ex is not None and ey is not None and k < ex.shape[0]:
                ax.plot(ex[k], ey[k], "--", color="0.55", lw=0.9, alpha=0.7,
                        label="estimate" if j == 0 else None)
                xs.append(ex[k])
                ys.append(ey[k])
        r, tr = _get(run, "/reference", "r"), _get(run, "/reference", "t")
        if r is not None and tr is not None and len(idx):
            t0 = t[idx[0]] - period / SNAPSHOTS
            sel = tr >= t0
            ax.plot(r[sel, 0], r[sel, 1], "-", color="red", lw=1.2, label="reference")
            xs.append(r[sel, 0])
            ys.append(r[sel, 1])
        base = getattr(run.info, "base", (0.0, 0.0, 0.0))
        ax.plot(base[0], base[1], "ks", ms=5)
        xs.append(np.array([base[0]]))
        ys.append(np.array([base[1]]))
        _frame(ax, xs, ys)
        _style(ax, "x (m)", "y (m)")
        import textwrap

        ax.set_title(textwrap.fill(f"{label}: last {period:g} s", width=max(24, 70 // n)), fontsize=8)
    # one legend below the panels (it never covers the base or the rod), entries in first-drawn order
    handles, texts = _only(axes[0], lambda lab: not lab.startswith("_"), unique=True)
    if handles:
        fig.legend(handles, texts, loc="outside lower center", fontsize=7, ncol=min(len(texts), 2 * n), frameon=False)
    # the figure as wide as its equal-aspect panels need (a tall rod leaves no empty half), at most WIDTH
    spans = [(np.ptp(ax.get_xlim()), np.ptp(ax.get_ylim())) for ax in axes]
    panels = sum(SHAPE_PANEL_HEIGHT * w / h for w, h in spans if h > 0)
    fig.set_size_inches(min(WIDTH, max(MIN_SHAPES_WIDTH, panels + SHAPES_MARGIN * n + SHAPES_BAR)), 4.0)
    if last_norm is not None:
        time_colorbar(fig, last_norm, axes)
    return save_figure(fig, path)


def _has_angle(run: Any) -> bool:
    err = _get(run, "/output", "error")
    return err is not None and err.shape[1] >= 3


def plot_tracking(runs: Sequence[Any], labels: Sequence[str], path: Path, dpi: float = DPI) -> Path:
    angle = any(_has_angle(r) for r in runs)
    fig = _new_figure(6.2 if angle else 5.0, dpi)
    axes = fig.subplots(4 if angle else 3, 1, sharex=True)
    ax_x, ax_y, ax_e = axes[:3]
    ax_a = axes[3] if angle else None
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
        if ax_a is not None and _has_angle(run):
            tr, r = _get(run, "/reference", "t"), _get(run, "/reference", "r")
            if r is not None and tr is not None and r.shape[1] >= 3:
                ax_a.plot(tr, r[:, 2], "--", color=color, lw=0.9, alpha=0.7, label="reference angle (dashed)")
            if t is not None and y is not None:
                ax_a.plot(t, y[:, 2], color=color, lw=1.2, label=label)
        if t is None:
            continue
        if y is not None:
            ax_x.plot(t, y[:, 0], color=color, lw=1.2, label=label)
            ax_y.plot(t, y[:, 1], color=color, lw=1.2, label=label)
        if err is not None:
            norm = np.sqrt(np.sum(err[:, :2] ** 2, axis=1))
            norm = np.where(norm > 0, norm, np.nan)  # log scale: hide exact zeros
            ax_e.semilogy(t, norm, color=color, lw=1.0, label=label)
    thresholds = {float(getattr(getattr(experiment_of(r), "metrics", None), "settle_threshold", 1e-3)) for r in runs}
    for k, th in enumerate(sorted(thresholds)):
        ax_e.axhline(th, color="0.5", lw=0.8, ls=":", label=f"settle threshold {th * 1e3:g} mm" if k == 0 else None)
    _mark_disturbances(axes, runs)
    _style(ax_x, "", "tip x (m)")
    _style(ax_y, "", "tip y (m)")
    _style(ax_e, "" if angle else "time (s)", "|error| (m)")
    ax_e.set_yscale("log")
    if ax_a is not None:
        _style(ax_a, "time (s)", "tip angle (rad)")
        ax_a.legend(*_only(ax_a, lambda lab: lab.startswith("reference angle"), unique=True), fontsize=7,
                    loc="upper right")
    ax_e.legend(*_only(ax_e, lambda lab: lab.startswith("settle threshold")), fontsize=7, loc="upper right")
    _run_legend(fig, ax_x, labels, extra=("reference",))
    return save_figure(fig, path)


def plot_torques(runs: Sequence[Any], labels: Sequence[str], path: Path, dpi: float = DPI, *,
                 inputs: tuple[Sequence[str], str] | None = None) -> Path:
    """One panel per input u_j. inputs: (the panels' labels, unit) when the runs say what their inputs
    are (spatial runs: rodrun.viz3d.input_labels); None: planar torques on the runs' actuated links."""
    m = max((_get(r, "/control", "u").shape[1] for r in runs if _get(r, "/control", "u") is not None),
            default=1)
    unit = inputs[1] if inputs is not None else "N m"
    fig = _new_figure(max(4.0, 1.4 * m), dpi)
    axes = fig.subplots(m, 1, sharex=True, squeeze=False)[:, 0]
    links: list[list[int | None]] = [[] for _ in range(m)]  # per axis: each run's actuator link
    for i, (run, label) in enumerate(zip(runs, labels)):
        t, u = _get(run, "/control", "t"), _get(run, "/control", "u")
        acts = tuple(getattr(run.info, "actuators_plant", ()))
        for j in range(m):
            links[j].append(acts[j] if j < len(acts) else None)
        if t is None or u is None:
            continue
        for j in range(u.shape[1]):
            link = f"link {acts[j]}" if j < len(acts) else "link ?"
            axes[j].plot(t, u[:, j], color=COLORS[i % len(COLORS)], lw=1.0, label=link)
    for j, ax in enumerate(axes):
        if inputs is not None:
            name, _, where = (inputs[0][j] if j < len(inputs[0]) else f"u{j}").partition(" ")
            ax.set_ylabel(f"{name} ({unit})" + (f"\n{where}" if where else ""), fontsize=7)
            continue
        known = {k for k in links[j] if k is not None}
        same = len(known) == 1 and None not in links[j]
        ax.set_ylabel(f"$\\tau_{j + 1}$" + (f" (link {next(iter(known))})" if same else "") + " (N m)", fontsize=8)
        if not same and ax.get_legend_handles_labels()[0]:  # each run's own link, in the run's colour
            ax.legend(fontsize=7, loc="upper right", ncol=min(len(runs), 4), title="actuated link",
                      title_fontsize=7)
    # the start-up transient can peak 100x above the steady torques: scale the axes to the
    # post-transient part (t >= the metrics window start) and say what was clipped
    t_view = min(_view_start(r) for r in runs)
    for j, ax in enumerate(axes):
        ax.grid(True, alpha=0.3)
        steady, peak, n_all = [], 0.0, 0
        for run in runs:
            t, u = _get(run, "/control", "t"), _get(run, "/control", "u")
            if t is None or u is None or j >= u.shape[1]:
                continue
            uj = u[:, j][np.isfinite(u[:, j])]
            tj = t[np.isfinite(u[:, j])]
            if uj.size:
                peak = max(peak, float(np.max(np.abs(uj))))
                steady.append(uj[tj >= t_view])
                n_all += uj.size
        steady = np.concatenate(steady) if steady else np.array([])
        # a start-up peak is a short part of a run: a run that ends before the metrics window has no steady part
        if steady.size >= max(2, 0.1 * n_all):
            lo, hi = float(steady.min()), float(steady.max())
            pad = 0.15 * max(hi - lo, 1e-9)
            if peak > max(abs(lo), abs(hi)) + 2 * pad:
                ax.set_ylim(lo - pad, hi + pad)
                ax.text(0.01, 0.03, f"start-up peak {peak:.3g} {unit} clipped", transform=ax.transAxes,
                        fontsize=7, va="bottom", color="0.35",
                        bbox=dict(facecolor="white", edgecolor="none", alpha=0.8, pad=1.0))
    _mark_disturbances(axes, runs)
    axes[-1].set_xlabel("time (s)")
    _run_legend(fig, axes[0], labels)
    return save_figure(fig, path)


def plot_runs(runs: Sequence[Any], labels: Sequence[str] | None, out_dir: str | Path, *,
              fmt: str = "png", dpi: float | None = None) -> list[Path]:
    """Write shapes.FMT, tracking.FMT and torques.FMT for one or several runs into out_dir; spatial runs
    (RunInfo.kind): shapes.FMT, tracking.FMT and inputs.FMT (rodrun.plot3d).

    labels: one per run (None -> :func:`run_labels`: the name plus the differing spec
    fields). fmt: png, svg or pdf; dpi: resolution (PNG; default 150). Returns the paths.
    Planar and spatial runs are not overlaid (PlotError).
    """
    runs = list(runs)
    if not runs:
        raise PlotError("plot: no runs given")
    kinds = [getattr(r.info, "kind", "planar") for r in runs]
    if len(set(kinds)) > 1:
        raise PlotError("plot: cannot overlay planar and spatial runs ("
                        + ", ".join(f"{getattr(r.info, 'name', '?')}: {k}" for r, k in zip(runs, kinds)) + ")")
    spatial = kinds[0] == "spatial"
    names = ("shapes", "tracking", "inputs" if spatial else "torques")
    fmt = str(fmt).lower().lstrip(".")
    if fmt not in FORMATS:
        raise PlotError(f"plot: --format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if dpi is None:
        dpi = DPI
    if not (isinstance(dpi, (int, float)) and np.isfinite(dpi) and 10 <= dpi <= 1200):
        raise PlotError(f"plot: --dpi must be a number in [10, 1200], got {dpi!r}")
    if labels is None or len(labels) == 0:
        labels = run_labels(runs)
    if len(labels) != len(runs):
        raise PlotError(f"plot: {len(labels)} labels for {len(runs)} runs (give one --label per run, or a,b,...)")
    out = Path(out_dir)
    blocker = next((p for p in (out, *out.parents) if p.exists()), None)
    if blocker is not None and not blocker.is_dir():
        raise PlotError(f"plot: output directory {out} cannot be created: {blocker} is a file")
    out.mkdir(parents=True, exist_ok=True)
    for name in names:  # all three refused before any is drawn
        check_output_target(out / f"{name}.{fmt}", "plot -o")
    if spatial:
        from . import plot3d
        from .viz3d import input_labels

        return [
            plot3d.plot_shapes(runs, labels, out / f"shapes.{fmt}", dpi),
            plot3d.plot_tracking(runs, labels, out / f"tracking.{fmt}", dpi),
            plot_torques(runs, labels, out / f"inputs.{fmt}", dpi, inputs=input_labels(runs[0].info)),
        ]
    return [
        plot_shapes(runs, labels, out / f"shapes.{fmt}", dpi),
        plot_tracking(runs, labels, out / f"tracking.{fmt}", dpi),
        plot_torques(runs, labels, out / f"torques.{fmt}", dpi),
    ]
