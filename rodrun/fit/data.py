"""Measured data of a fit: a CSV or a rodrun run log, as markers on one time grid (see rodrun.fit)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..model import RodParams
from ..profiles import read_csv_table


@dataclass(frozen=True)
class Marker:
    """A measured point of the rod: model node ``node`` (0..N) or arc-length fraction ``fraction``
    in (0, 1]. ``label`` is how the data named it (``20`` for x20/y20, ``@0.5`` for x@0.5)."""

    label: str
    node: int | None = None
    fraction: float | None = None

    def position_on(self, rod: RodParams) -> tuple[int, float]:
        """(lo, w): the marker is p_lo + w (p_{lo+1} - p_lo) on the rod's nodes p_0..p_N."""
        if self.node is not None:
            if not 0 <= self.node <= rod.N:
                raise DataError(f"marker x{self.label},y{self.label}: node {self.node} is not a node of the "
                                f"model (0..N = 0..{rod.N})")
            return (self.node, 0.0) if self.node < rod.N else (rod.N - 1, 1.0)
        s = self.fraction * rod.N
        if abs(s - round(s)) < 1e-9:  # on a node (up to the rounding of a decimal fraction)
            node = int(round(s))
            return (node, 0.0) if node < rod.N else (rod.N - 1, 1.0)
        lo = min(int(math.floor(s)), rod.N - 1)
        return lo, s - lo


@dataclass(frozen=True)
class MeasuredData:
    """Open-loop measurements on one time grid.

    t: (T,) s, strictly increasing; u: (T, m) N m, row i acting over [t_i, t_{i+1});
    positions: (T, k, 2) m, marker j's (x, y) at t_i; measured: (T,) bool, the rows whose
    positions count (all for CSV data; the fresh sensor samples of a run log).
    """

    source: str
    t: np.ndarray
    u: np.ndarray
    markers: tuple[Marker, ...]
    positions: np.ndarray
    measured: np.ndarray
    notes: tuple[str, ...] = ()

    @property
    def m(self) -> int:
        return self.u.shape[1]

    @property
    def samples(self) -> int:
        """Number of measured time samples."""
        return int(self.measured.sum())

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


_COLUMN = re.compile(r"^(?:(t)|u([1-9][0-9]*)|([xy])([0-9]+)|([xy])@([0-9.eE+-]+))$")


def load_data(path: str | Path) -> MeasuredData:
    """Measured data from a CSV file or a rodrun ``run.mcap`` (see the module docstring)."""
    path = Path(path)
    if path.suffix == ".mcap":
        return _data_from_run(path)
    return _data_from_csv(path)


def _data_from_csv(path: Path) -> MeasuredData:
    what = "fit data"
    table = read_csv_table(path, what, DataError)
    here = f"{what} {str(path)!r} line {table.header_line}"
    t_col = None
    u_cols: dict[int, int] = {}
    xy: dict[tuple[str, str], dict[str, int]] = {}  # (kind, key) -> {"x": col, "y": col}
    for col, name in enumerate(table.names):
        match = _COLUMN.match(name)
        if match is None:
            raise DataError(f"{here}: column {col + 1} is not one of t, u<j>, x<k>, y<k>, x@<s>, y@<s> "
                            f"(k: model node, s: arc-length fraction)")
        t_name, u_idx, axis, node, axis_f, frac = match.groups()
        if t_name:
            t_col = col
        elif u_idx:
            u_cols[int(u_idx)] = col
        elif axis:
            _add_axis(xy, ("node", str(int(node))), str(int(node)), axis, col, name, here)
        else:
            try:
                s = float(frac)
            except ValueError:
                s = float("nan")
            if not 0.0 < s <= 1.0:
                raise DataError(f"{here}: column {name}: the arc-length fraction must be in (0, 1]")
            _add_axis(xy, ("fraction", repr(s)), "@" + frac, axis_f, col, name, here)
    if t_col is None:
        raise DataError(f"{here}: missing column t (time, s)")
    if not u_cols:
        raise DataError(f"{here}: missing torque columns u1..um (N m)")
    missing_u = [j for j in range(1, max(u_cols) + 1) if j not in u_cols]
    if missing_u:
        raise DataError(f"{here}: missing column u{missing_u[0]} (torque columns must be u1..um)")
    if not xy:
        raise DataError(f"{here}: no marker columns (x<k>,y<k> for model node k, or x@<s>,y@<s>)")
    markers, cols = [], []
    for (kind, key), axes in xy.items():
        label = axes["label"]
        for axis in ("x", "y"):
            if axis not in axes:
                have = "x" if axis == "y" else "y"
                raise DataError(f"{here}: missing column {axis}{label} (column {have}{label} needs it)")
        markers.append(Marker(label, node=int(key)) if kind == "node" else Marker(label, fraction=float(key)))
        cols.append((axes["x"], axes["y"]))
    T = table.data.shape[0]
    if T < 2:
        raise DataError(f"{what} {str(path)!r}: needs at least 2 data rows, got {T}")
    d = table.data
    u = np.ascontiguousarray(d[:, [u_cols[j] for j in range(1, len(u_cols) + 1)]])
    positions = np.stack([d[:, list(c)] for c in cols], axis=1)  # (T, k, 2)
    return MeasuredData(source=str(path), t=d[:, t_col].copy(), u=u, markers=tuple(markers),
                        positions=np.ascontiguousarray(positions), measured=np.ones(T, dtype=bool))


def _add_axis(xy: dict, key: tuple[str, str], label: str, axis: str, col: int, name: str, here: str) -> None:
    """Record column `col` as the x or y of marker `key`; a second column for the same one is an error."""
    entry = xy.setdefault(key, {"label": label})
    if axis in entry:
        raise DataError(f"{here}: column {name} measures the same marker as column {entry[axis] + 1}")
    entry[axis] = col


def _data_from_run(path: Path) -> MeasuredData:
    from ..log import read_run

    run = read_run(path)
    info = run.info
    where = f"fit data {str(path)!r}"
    for topic, fld in (("/sensors", "position"), ("/control", "u")):
        if topic not in run.channels or fld not in run.channels[topic]:
            raise DataError(f"{where}: the run log has no {topic} {fld} channel")
    sens, ctrl = run.channels["/sensors"], run.channels["/control"]
    t = np.asarray(sens["t"], float)
    if len(t) < 2:
        raise DataError(f"{where}: needs at least 2 logged ticks, got {len(t)}")
    if len(ctrl["t"]) != len(t) or not np.array_equal(ctrl["t"], t):
        raise DataError(f"{where}: /sensors and /control are not logged on the same ticks")
    pos = np.asarray(sens["position"], float)
    k = len(info.sensed_nodes_plant)
    if pos.shape[1] != 2 * k:
        raise DataError(f"{where}: /sensors position has {pos.shape[1]} values per tick, expected 2 x {k} sensed nodes")
    positions = pos.reshape(len(t), k, 2)
    u = np.ascontiguousarray(ctrl["u"], dtype=float)
    for name, arr in (("t", t), ("/sensors position", positions), ("/control u", u)):
        if not np.all(np.isfinite(arr)):
            row = int(np.flatnonzero(~np.all(np.isfinite(arr.reshape(len(t), -1)), axis=1))[0]) if arr.ndim > 1 \
                else int(np.flatnonzero(~np.isfinite(arr))[0])
            raise DataError(f"{where} tick {row + 1}, {name}: not finite (a diverged run?)")
    if np.any(np.diff(t) <= 0):
        raise DataError(f"{where}: logged times are not strictly increasing")
    markers = tuple(Marker(f"@{n / info.N_plant!r}", fraction=n / info.N_plant) for n in info.sensed_nodes_plant)
    fresh = np.ones(len(t), dtype=bool)
    fresh[1:] = np.any(positions[1:] != positions[:-1], axis=(1, 2))  # sample-and-hold repeats count once
    notes = [f"markers at the run's sensed plant nodes {list(info.sensed_nodes_plant)} of N = {info.N_plant}"]
    if fresh.sum() < len(t):
        notes.append(f"{len(t) - int(fresh.sum())} repeated sensor rows (sample-and-hold) not counted")
    spacing = np.diff(t)
    if np.max(spacing) > info.control_dt * (1 + 1e-9):
        notes.append(f"log.every > 1: torques between logged ticks ({np.max(spacing):g} s apart) are taken as held")
    if run.end is not None and run.end.status != "completed":
        notes.append(f"the run ended {run.end.status}: {run.end.message}")
    return MeasuredData(source=str(path), t=t, u=u, markers=markers, positions=np.ascontiguousarray(positions),
                        measured=fresh, notes=tuple(notes))


def check_data(data: MeasuredData, rod: RodParams) -> None:
    """The data fits the model: one torque column per actuator, markers on the rod."""
    if data.m != rod.m:
        raise DataError(f"fit data {data.source!r}: has {data.m} torque column(s) u1..u{data.m} but the model has "
                        f"{rod.m} actuator(s) (links {list(rod.actuators)})")
    for mk in data.markers:
        mk.position_on(rod)



def write_csv(data: MeasuredData, path: str | Path) -> Path:
    """Write measured data in the CSV form :func:`load_data` reads (17 significant digits: exact)."""
    names = ["t"] + [f"u{j + 1}" for j in range(data.m)]
    for mk in data.markers:
        names += [f"x{mk.label}", f"y{mk.label}"]
    cols = [data.t[:, None], data.u, data.positions.reshape(len(data.t), -1)]
    table = np.concatenate(cols, axis=1)
    with open(path, "w", encoding="utf-8") as f:
        f.write(",".join(names) + "\n")
        for row in table:
            f.write(",".join(repr(float(v)) for v in row) + "\n")
    return Path(path)
