"""Figures of a sweep directory (``rodrun plot SWEEP_DIR [--metric NAME] [--format png|svg|pdf]``).

Reads ``DIR/sweep.json`` (the axes) and ``DIR/summary.parquet`` (one row per point) and picks
the figure from the axes that vary:

``<metric>_heatmap``  two numeric axes (grid axes, or a zip group counted once by its first
                      path): one panel per value of the categorical axes (e.g.
                      ``controller.outer.kind``); log colour scale; the median over repeats
                      per cell; points that did not complete (or have no value) are grey with
                      an ``x``; for tip errors the 1 mm contour is drawn.
``<metric>_lines``    one numeric axis: the metric against it, one line per categorical value
                      (median over repeats, min-max band), failed points as ``x`` on the top edge.
``<metric>_box``      repeats or no numeric axis: box plots of the repeats / samples per value of
                      the swept axes, one colour per categorical value.
``<metric>_scatter``  random axes: the metric against each sampled field.

With perturbations (``perturb`` in the sweep file) the figures show the nominal points and mark
the cells whose outcome or shape branch changes under the perturbation (the summary's
``sensitive``): hatched in heatmaps, a black ring in line and scatter plots, ``~`` over a box.

Axes with a log-spaced range (all values > 0, max/min >= 20) get a log scale. Lengths in m are
shown in mm. Built on :class:`matplotlib.figure.Figure` (Agg, no pyplot), like :mod:`rodrun.plot`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from .plot import DPI, WIDTH, PlotError
from .safeio import write_atomically
from .sweep_summary import TRACKING_THRESHOLD  # tip-error heatmaps outline the cells that track

FORMATS = ("png", "svg", "pdf")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _text(v: Any) -> str:
    if isinstance(v, float):
        return format(v, ".4g")
    if isinstance(v, dict):
        return str(v.get("kind", json.dumps(v)))
    return str(v)


class _Axis:
    """A varying swept quantity: its column in the summary and its distinct values in order."""

    def __init__(self, column: str, label: str, values: Sequence[Any], kind: str) -> None:
        self.column, self.label, self.kind = column, label, kind
        distinct: list[Any] = []
        for v in values:
            if v not in distinct:
                distinct.append(v)
        self.values = distinct
        self.numeric = all(_is_number(v) for v in distinct)
        self.log = self.numeric and all(v > 0 for v in distinct) and max(distinct) / min(distinct) >= 20


def _load(sweep_dir: Path) -> tuple[dict, list[dict]]:
    from .sweep_summary import read_meta, read_summary

    meta = read_meta(sweep_dir)
    if not isinstance(meta.get("axes", []), list) or not all(isinstance(a, dict) and isinstance(a.get("path"), str)
                                                             for a in meta.get("axes", [])):
        raise PlotError(f"{sweep_dir / 'sweep.json'}: not a sweep description (axes)")
    return meta, read_summary(sweep_dir)


def _sensitive(row: dict) -> bool:
    return row.get("sensitive") is True


def _axes(meta: dict, rows: list[dict]) -> tuple[list[_Axis], list[_Axis], list[_Axis]]:
    """(numeric axes, categorical axes, random axes) that vary over the rows."""
    numeric, categorical, random = [], [], []
    zip_paths = [a["path"] for a in meta.get("axes", []) if a.get("kind") == "zip"]
    for a in meta.get("axes", []):
        path = a["path"]
        if a.get("kind") == "zip" and path != zip_paths[0]:
            continue  # a zip group varies together: its first path stands for it
        label = (f"{path} (zipped with {', '.join(zip_paths[1:])})" if a.get("kind") == "zip" and len(zip_paths) > 1
                 else path)
        ax = _Axis(path, label, [r.get(path) for r in rows], a.get("kind", "grid"))
        if len(ax.values) < 2:
            continue
        (random if ax.kind == "random" else numeric if ax.numeric else categorical).append(ax)
    return numeric, categorical, random


def _scale(metric: str) -> tuple[float, str]:
    from .metrics import UNITS

    unit = UNITS.get(metric, "")
    return (1e3, "mm") if unit == "m" else (1.0, unit)


def _value(row: dict, metric: str) -> float | None:
    v = row.get(metric)
    return float(v) if row.get("status") == "completed" and _is_number(v) else None


def _edges(values: Sequence[float], log: bool) -> np.ndarray:
    v = np.log10(values) if log else np.asarray(values, dtype=float)
    if v.size == 1:
        e = np.array([v[0] - 0.5, v[0] + 0.5])
    else:
        mid = (v[1:] + v[:-1]) / 2
        e = np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])
    return 10**e if log else e


def _group_key(row: dict, cats: Sequence[_Axis]) -> tuple:
    return tuple(json.dumps(row.get(c.column), sort_keys=True, default=str) for c in cats)


def _group_label(key: tuple, cats: Sequence[_Axis]) -> str:
    return ", ".join(f"{c.column.split('.')[-1]} = {_text(json.loads(k))}" for k, c in zip(key, cats)) or "all points"


def _groups(rows: list[dict], cats: Sequence[_Axis]) -> list[tuple[tuple, list[dict]]]:
    out: dict[tuple, list[dict]] = {}
    for r in rows:
        out.setdefault(_group_key(r, cats), []).append(r)
    return list(out.items())


def _norm(values: list[float]):
    positive = [v for v in values if v > 0]
    if positive and len(positive) == len(values) and max(positive) > min(positive):
        return LogNorm(vmin=min(positive), vmax=max(positive))
    if values:
        lo, hi = min(values), max(values)
        return Normalize(vmin=lo, vmax=hi if hi > lo else lo + 1)
    return Normalize(0, 1)


def plot_heatmap(rows, metric, x: _Axis, y: _Axis, cats, path: Path, title: str, dpi: float = DPI) -> Path:
    factor, unit = _scale(metric)
    groups = _groups(rows, cats)
    n = len(groups)
    fig = Figure(figsize=(WIDTH if n == 1 else min(4.2 * n, 14), 4.6), dpi=DPI, layout="constrained")
    panels = fig.subplots(1, n, squeeze=False)[0]
    cells = []
    for _, members in groups:
        grid = np.full((len(y.values), len(x.values)), np.nan)
        failed = np.zeros_like(grid, dtype=bool)
        touchy = np.zeros_like(grid, dtype=bool)
        for i, yv in enumerate(y.values):
            for j, xv in enumerate(x.values):
                here = [r for r in members if r.get(x.column) == xv and r.get(y.column) == yv]
                vals = [v for v in (_value(r, metric) for r in here) if v is not None]
                if vals:
                    grid[i, j] = float(np.median(vals)) * factor
                failed[i, j] = bool(here) and len(vals) < len(here)
                touchy[i, j] = any(_sensitive(r) for r in here)
        cells.append((grid, failed, touchy))
    finite = [float(v) for g, _, _ in cells for v in g[np.isfinite(g)]]
    norm = _norm(finite)
    mesh = None
    xe, ye = _edges(x.values, x.log), _edges(y.values, y.log)
    for ax, (key, _), (grid, failed, touchy) in zip(panels, groups, cells):
        ax.set_facecolor("0.8")  # cells without a value (not completed) show grey
        mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(grid), norm=norm, cmap="viridis", shading="flat")
        xc = np.asarray(x.values, dtype=float)
        yc = np.asarray(y.values, dtype=float)
        for i in range(len(yc)):
            for j in range(len(xc)):
                if failed[i, j]:
                    ax.plot(xc[j], yc[i], "x", color="C3", ms=8, mew=2)
                elif np.isfinite(grid[i, j]) and grid.size <= 144:
                    light = norm(grid[i, j]) < 0.5
                    ax.text(xc[j], yc[i], f"{grid[i, j]:.2g}", ha="center", va="center", fontsize=6,
                            color="white" if light else "black")
        if metric.startswith("tip_error") and unit == "mm":  # outline the cells that track within 1 mm
            level = TRACKING_THRESHOLD * factor
            for i, j in zip(*np.nonzero(np.nan_to_num(grid, nan=np.inf) <= level)):
                ax.add_patch(Rectangle((xe[j], ye[i]), xe[j + 1] - xe[j], ye[i + 1] - ye[i], fill=False,
                                       edgecolor="white", lw=1.6))
        for i, j in zip(*np.nonzero(touchy)):
            ax.add_patch(Rectangle((xe[j], ye[i]), xe[j + 1] - xe[j], ye[i + 1] - ye[i], fill=False, hatch="///",
                                   edgecolor="C1", lw=1.2))
        ax.set_xscale("log" if x.log else "linear")
        ax.set_yscale("log" if y.log else "linear")
        ax.set_xlabel(x.label)
        ax.set_ylabel(y.label)
        ax.set_title(_group_label(key, cats), fontsize=9)
    if mesh is not None:
        fig.colorbar(mesh, ax=list(panels), label=f"{metric} ({unit})" if unit else metric)
    note = ", white outline: within 1 mm" if metric.startswith("tip_error") and unit == "mm" else ""
    touched = "\nhatched: outcome or branch changes under perturbation" if any(t.any() for _, _, t in cells) else ""
    fig.suptitle(f"{title}   (x: did not complete{note}){touched}", fontsize=9)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format=path.suffix[1:] or None))
    return path


def plot_lines(rows, metric, x: _Axis, cats, path: Path, title: str, dpi: float = DPI) -> Path:
    factor, unit = _scale(metric)
    fig = Figure(figsize=(WIDTH, 4.0), dpi=DPI, layout="constrained")
    ax = fig.subplots()
    all_vals = []
    for k, (key, members) in enumerate(_groups(rows, cats)):
        color = f"C{k % 10}"
        xs, med, lo, hi, bad, touchy = [], [], [], [], [], []
        for xv in x.values:
            here = [r for r in members if r.get(x.column) == xv]
            vals = [v * factor for v in (_value(r, metric) for r in here) if v is not None]
            if vals:
                xs.append(xv)
                med.append(float(np.median(vals)))
                lo.append(min(vals))
                hi.append(max(vals))
                if any(_sensitive(r) for r in here):
                    touchy.append((xv, med[-1]))
            if len(vals) < len(here):
                bad.append(xv)
        all_vals += lo + hi
        ax.plot(xs, med, "o-", color=color, label=_group_label(key, cats))
        if any(a != b for a, b in zip(lo, hi)):
            ax.fill_between(xs, lo, hi, color=color, alpha=0.2, lw=0)
        if bad:
            ax.plot(bad, [1.0] * len(bad), "x", color=color, ms=9, mew=2, transform=ax.get_xaxis_transform(),
                    clip_on=False, label=f"did not complete ({len(bad)})")
        if touchy:
            ax.plot(*zip(*touchy), "o", ms=12, mfc="none", mec="black", mew=1.2,
                    label=f"changes under perturbation ({len(touchy)})")
    ax.set_xscale("log" if x.log else "linear")
    if all_vals and min(all_vals) > 0:
        ax.set_yscale("log")
    ax.set_xlabel(x.label)
    ax.set_ylabel(f"{metric} ({unit})" if unit else metric)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=9)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format=path.suffix[1:] or None))
    return path


def plot_box(rows, metric, xs: Sequence[_Axis], cats, path: Path, title: str, dpi: float = DPI) -> Path:
    """Box plots of the metric over repeats/samples at each combination of the x axes, per category."""
    factor, unit = _scale(metric)
    fig = Figure(figsize=(WIDTH, 4.0), dpi=DPI, layout="constrained")
    ax = fig.subplots()
    groups = _groups(rows, cats)
    combos: list[tuple] = []
    for r in rows:
        c = tuple(r.get(a.column) for a in xs)
        if c not in combos:
            combos.append(c)
    width = 0.8 / max(len(groups), 1)
    all_vals, handles = [], []
    for k, (key, members) in enumerate(groups):
        data, pos, bad, touchy = [], [], [], []
        for i, c in enumerate(combos):
            here = [r for r in members if tuple(r.get(a.column) for a in xs) == c]
            vals = [v * factor for v in (_value(r, metric) for r in here) if v is not None]
            if here:
                data.append(vals if vals else [np.nan])
                pos.append(i + (k - (len(groups) - 1) / 2) * width)
                bad.append(len(here) - len(vals))
                touchy.append(any(_sensitive(r) for r in here))
        all_vals += [v for d in data for v in d if np.isfinite(v)]
        bp = ax.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True, manage_ticks=False)
        for patch in bp["boxes"]:
            patch.set_facecolor(f"C{k % 10}")
            patch.set_alpha(0.5)
        handles.append((bp["boxes"][0] if bp["boxes"] else None, _group_label(key, cats)))
        for p, b, t in zip(pos, bad, touchy):
            if b:
                ax.text(p, 1.0, f"{b}x", transform=ax.get_xaxis_transform(), ha="center", va="bottom",
                        color="C3", fontsize=7)
            if t:
                ax.text(p, 0.0, "~", transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=11)
    ax.set_xticks(range(len(combos)))
    ax.set_xticklabels([", ".join(_text(v) for v in c) or "all" for c in combos], fontsize=8,
                       rotation=30 if len(combos) > 6 else 0)
    if all_vals and min(all_vals) > 0 and max(all_vals) / min(all_vals) > 20:
        ax.set_yscale("log")
    ax.set_xlabel(" / ".join(a.label for a in xs) or "points")
    ax.set_ylabel(f"{metric} ({unit})" if unit else metric)
    ax.grid(True, axis="y", which="both", alpha=0.3)
    if len(groups) > 1:
        ax.legend([h for h, _ in handles if h is not None], [l for h, l in handles if h is not None], fontsize=8)
    ax.set_title(title + "   (red Nx: points that did not complete)", fontsize=9)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format=path.suffix[1:] or None))
    return path


def plot_scatter(rows, metric, rnd: Sequence[_Axis], cats, path: Path, title: str, dpi: float = DPI) -> Path:
    factor, unit = _scale(metric)
    fig = Figure(figsize=(WIDTH, 3.6), dpi=DPI, layout="constrained")
    panels = fig.subplots(1, len(rnd), squeeze=False)[0]
    for ax, a in zip(panels, rnd):
        for k, (key, members) in enumerate(_groups(rows, cats)):
            ok = [(r.get(a.column), _value(r, metric)) for r in members]
            good = [(u, v * factor) for u, v in ok if v is not None]
            if good:
                ax.plot(*zip(*good), "o", ms=3, color=f"C{k % 10}", label=_group_label(key, cats))
            touchy = [(r.get(a.column), _value(r, metric) * factor) for r in members
                      if _sensitive(r) and _value(r, metric) is not None]
            if touchy:
                ax.plot(*zip(*touchy), "o", ms=8, mfc="none", mec="black", mew=1.0)
            bad = [u for u, v in ok if v is None]
            if bad:
                ax.plot(bad, [1.0] * len(bad), "x", color="C3", transform=ax.get_xaxis_transform(), clip_on=False)
        ax.set_xlabel(a.label)
        ax.set_xscale("log" if a.log else "linear")
        ax.set_ylabel(f"{metric} ({unit})" if unit else metric)
        ax.grid(True, alpha=0.3)
    panels[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format=path.suffix[1:] or None))
    return path


def plot_sweep(sweep_dir: str | Path, *, metric: str = "tip_error_rms", out: str | Path | None = None,
               fmt: str = "png", dpi: float | None = None) -> list[Path]:
    """Write the figure(s) of a sweep directory into out (default DIR/figures/); returns their paths.

    dpi: raster resolution of PNG figures (default rodrun.plot.DPI).
    """
    sweep_dir = Path(sweep_dir)
    if fmt not in FORMATS:
        raise PlotError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    if dpi is not None and not (isinstance(dpi, (int, float)) and math.isfinite(dpi) and 10 <= dpi <= 2000):
        raise PlotError(f"--dpi {dpi!r}: expected a number in 10..2000")
    dpi = float(dpi) if dpi is not None else DPI
    meta, rows = _load(sweep_dir)
    rows = [r for r in rows if not r.get("perturbation")]  # perturbed copies only mark their cell (sensitive)
    if not rows:
        raise PlotError(f"{sweep_dir}: no finished points to plot")
    if metric not in rows[0]:
        from .sweep_summary import TIMING_COLUMNS

        skip = {"index", "point", "status", "message", "outcome", "sensitive", *meta.get("columns", []),
                *TIMING_COLUMNS}
        have = [c for c in rows[0] if c not in skip]
        raise PlotError(f"--metric {metric!r}: not a column of {sweep_dir / 'summary.parquet'} "
                        f"(metrics: {', '.join(have)})")
    out_dir = Path(out) if out is not None else sweep_dir / "figures"
    if out_dir.exists() and not out_dir.is_dir():
        raise PlotError(f"-o {out_dir}: exists and is not a directory")
    out_dir.mkdir(parents=True, exist_ok=True)
    numeric, cats, rnd = _axes(meta, rows)
    repeats = int(meta.get("repeats", 1))
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    title = f"{meta.get('name', sweep_dir.name)}: {len(rows)} points (" + ", ".join(
        f"{n} {s}" for s, n in sorted(counts.items())) + ")"
    touchy = sum(1 for r in rows if _sensitive(r))
    if meta.get("perturb"):
        title += f", {touchy} sensitive"
    written = []
    if rnd:
        written.append(plot_scatter(rows, metric, rnd, cats + numeric, out_dir / f"{metric}_scatter.{fmt}", title, dpi=dpi))
    elif len(numeric) == 2:
        written.append(plot_heatmap(rows, metric, numeric[0], numeric[1], cats, out_dir / f"{metric}_heatmap.{fmt}", title, dpi=dpi))
    elif len(numeric) == 1:
        written.append(plot_lines(rows, metric, numeric[0], cats, out_dir / f"{metric}_lines.{fmt}", title, dpi=dpi))
        if repeats > 1:
            written.append(plot_box(rows, metric, numeric, cats, out_dir / f"{metric}_box.{fmt}", title, dpi=dpi))
    elif len(numeric) == 0:
        written.append(plot_box(rows, metric, cats[:1], cats[1:], out_dir / f"{metric}_box.{fmt}", title, dpi=dpi))
    else:
        raise PlotError(f"{sweep_dir}: {len(numeric)} numeric axes vary ({', '.join(a.column for a in numeric)}); "
                        "a figure shows at most two: sweep a slice")
    return written
