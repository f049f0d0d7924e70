"""Measured data of a fit: a CSV or a rodrun run log, as markers on one time grid (see rodrun.fit)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..profiles import read_csv_table


@dataclass(frozen=True)
class Marker:
    """A measured point of the rod: model node ``node`` (0..N) or arc-length fraction ``fraction``
    in (0, 1]. ``label`` is how the data named it (``20`` for x20/y20, ``@0.5`` for x@0.5)."""

    label: str
    node: int | None = None
    fraction: float | None = None

    def position_on(self, rod) -> tuple[int, float]:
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
    positions: (T, k, d) m, marker j's (x, y) (planar, d = 2) or (x, y, z) (spatial, d = 3) at t_i;
    measured: (T,) bool, the rows whose positions count (all for CSV data; the fresh sensor samples
    of a run log).
    """

    source: str
    t: np.ndarray
    u: np.ndarray
    markers: tuple[Marker, ...]
    positions: np.ndarray
    measured: np.ndarray
    notes: tuple[str, ...] = ()
    closed_loop: str | None = None  # how the data are known to come from a closed-loop run, else None
    static: bool = False  # each row an equilibrium (``rodrun fit --static``); t is then the row index

    @property
    def m(self) -> int:
        return self.u.shape[1]

    @property
    def d(self) -> int:
        """Coordinates per marker: 2 (x, y) or 3 (x, y, z)."""
        return self.positions.shape[2]

    @property
    def samples(self) -> int:
        """Number of measured time samples."""
        return int(self.measured.sum())

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


_COLUMN = re.compile(r"^(?:(t)|u([1-9][0-9]*)|([xyz])([0-9]+)|([xyz])@([0-9.eE+-]+)"
                     r"|control\.u\.([0-9]+)|plant\.([xyz])\.([0-9]+))$")
_EXPORTED = re.compile(r"^([a-z]+)\.([a-z_0-9]+)\.[0-9]+$")  # rodrun export's channel.field.i
#: the fit's limit on data rows (over 8 min at 1 kHz; the residual vector and the simulated markers
#: scale with it: a 1e7-row CSV took 60 s and 7.5 GB before parsing ended)
MAX_ROWS = 500_000
#: a marker farther than this many rod lengths from the base is out of any shape's reach
REACH_FACTOR = 1.5
_NAMES = "t, u<j>, x<k>, y<k>(, z<k>), x@<s>, y@<s>(, z@<s>), control.u.<i>, plant.x.<k>, plant.y.<k>(, plant.z.<k>)"
#: length units of marker columns: a header suffix ``x20[mm]`` or the --units option (metres per unit)
LENGTH_UNITS = {"m": 1.0, "mm": 1e-3}
_UNIT = re.compile(r"\s*\[(m|mm)\]$")


def load_data(path: str | Path) -> MeasuredData:
    """Measured data from a CSV file or a rodrun ``run.mcap`` (see the rodrun.fit docstring)."""
    path = Path(path)
    if path.suffix == ".mcap":
        return _data_from_run(path)
    return _data_from_csv(path)


def load_static_data(path: str | Path, units: str | None = None, pulls: bool = False) -> MeasuredData:
    """Quasi-static data (``rodrun fit --static``): a CSV of rows of inputs and marker positions, each row
    an equilibrium, marker units explicit in the header (``x20[mm]``) or given by ``units``. ``pulls``: the
    inputs are displacement-driven tendons' pulls, lengths too (``u1[mm]`` or ``units``; stored in m);
    otherwise a length unit on an input column is refused (tensions are N, moments N m)."""
    return _data_from_csv(Path(path), static=True, units=units, pulls=pulls)


def _shown(name: str) -> str:
    """A column name for a message: quoted when it is a short identifier, else not shown."""
    return repr(name) if re.fullmatch(r"[a-z0-9_.@+-]{1,40}", name) else f"<{len(name)} characters, not shown>"


@dataclass
class _Header:
    """The columns of a fit CSV: t, torques (actuator j -> column), markers, ignored export columns."""

    t: int = -1
    u: dict = field(default_factory=dict)  # j (1-based) -> column
    xy: dict = field(default_factory=dict)  # (kind, key) -> {"label": ..., "x": col, "y": col}
    plant: dict = field(default_factory=dict)  # (axis, k) -> column of plant.<axis>.<k>
    accel: list = field(default_factory=list)  # control.a.<i> columns (non-zero: a closed-loop run)
    units: dict = field(default_factory=dict)  # marker column -> metres per unit, from a [m] / [mm] suffix

    def keep(self) -> list[int]:
        return sorted({self.t, *self.u.values(), *(c for e in self.xy.values() for a, c in e.items() if a != "label"),
                       *self.plant.values(), *self.accel} - {-1})

    def marker_columns(self) -> list[int]:
        return [c for e in self.xy.values() for a, c in e.items() if a != "label"]


def _read_header(names: tuple[str, ...], here: str, need_t: bool = True) -> _Header:
    from ..channels import CHANNELS

    h = _Header()
    if need_t and "t" not in names:  # not a fit data file: nothing of it is quoted
        raise DataError(f"{here}: missing column t (time, s): the first line must be a header of {_NAMES}")
    if not need_t and not any(_COLUMN.match(_UNIT.sub("", n)) for n in names):
        raise DataError(f"{here}: no column is one of {_NAMES} (the first line must be the header)")
    for col, name in enumerate(names):
        unit = _UNIT.search(name)
        if unit is not None:
            name = name[:unit.start()]
            if not re.match(r"^(?:[xyz][0-9@]|plant\.[xyz]\.|u[1-9])", name):
                raise DataError(f"{here}: column {col + 1} ({_shown(name)}): a unit [{unit.group(1)}] is for "
                                f"marker columns (x<k>, y<k>, z<k>, x@<s>, ..., plant.x.<k>, ...) and tendon pulls u<k>")
            h.units[col] = LENGTH_UNITS[unit.group(1)]
        match = _COLUMN.match(name)
        if match is None:
            exported = _EXPORTED.match(name)
            if exported and exported.group(2) in {f.lower() for f in CHANNELS.get("/" + exported.group(1), ())}:
                if name.startswith("control.a."):
                    h.accel.append(col)
                continue  # another channel of `rodrun export`: not used
            raise DataError(f"{here}: column {col + 1} ({_shown(name)}) is not one of {_NAMES} "
                            f"(k: model node, s: arc-length fraction; export's numbering from 0)")
        t_name, u_idx, axis, node, axis_f, frac, u_export, axis_p, node_p = match.groups()
        if t_name and need_t:
            h.t = col
        elif t_name:
            raise DataError(f"{here}: column t: static data have no time column (each row is an equilibrium)")
        elif u_idx or u_export:
            j = int(u_idx) if u_idx else int(u_export) + 1
            if j in h.u:
                raise DataError(f"{here}: column {name} gives the torque of actuator {j} like column {h.u[j] + 1}")
            h.u[j] = col
        elif axis:
            _add_axis(h.xy, ("node", str(int(node))), str(int(node)), axis, col, name, here)
        elif axis_p:
            h.plant[(axis_p, int(node_p))] = col
        else:
            try:
                s = float(frac)
            except ValueError:
                s = float("nan")
            if not 0.0 < s <= 1.0:
                raise DataError(f"{here}: column {name}: the arc-length fraction must be in (0, 1]")
            _add_axis(h.xy, ("fraction", repr(s)), "@" + frac, axis_f, col, name, here)
    if h.plant:  # rodrun export's plant nodes 0..Np: the points at arc-length fraction k / Np
        n_p = max(k for _, k in h.plant)
        plant_axes = "xyz" if any(a == "z" for a, _ in h.plant) else "xy"  # a spatial run's export: plant.z.<k>
        for k in range(n_p + 1):
            for axis in plant_axes:
                if (axis, k) not in h.plant:
                    raise DataError(f"{here}: missing column plant.{axis}.{k} (plant.{'/'.join(plant_axes)}.<k> "
                                    f"are the plant's nodes 0..{n_p}, as rodrun export writes them)")
        if n_p < 1:
            raise DataError(f"{here}: plant.x.<k>, plant.y.<k> need nodes 0..Np with Np >= 1")
        for k in range(n_p + 1):
            key, label = (("node", "0"), "0") if k == 0 else (("fraction", repr(k / n_p)), f"@{k / n_p!r}")
            for axis in plant_axes:
                _add_axis(h.xy, key, label, axis, h.plant[(axis, k)], f"plant.{axis}.{k}", here)
    if not h.u:
        raise DataError(f"{here}: missing torque columns u1..um (N m; or rodrun export's control.u.0..)")
    missing_u = [j for j in range(1, max(h.u) + 1) if j not in h.u]
    if missing_u:
        raise DataError(f"{here}: missing column u{missing_u[0]} (torque columns must be u1..um, or "
                        f"control.u.0..control.u.<m-1>)")
    if not h.xy:
        raise DataError(f"{here}: no marker columns (x<k>,y<k> for model node k, x@<s>,y@<s>, or plant.x.<k>,"
                        f"plant.y.<k>; a spatial rod's with z<k>, z@<s>, plant.z.<k>)")
    three = next((e["label"] for e in h.xy.values() if "z" in e), None)  # 3D markers (a spatial rod's)
    for (kind, key), axes in h.xy.items():
        label = axes["label"]
        for axis in ("x", "y", "z") if three is not None else ("x", "y"):
            if axis not in axes:
                have = next(a for a in "xyz" if a in axes and a != axis)
                why = f"column z{three} makes the markers 3D" if axis == "z" else f"column {have}{label} needs it"
                raise DataError(f"{here}: missing column {axis}{label} ({why})")
    return h


def _data_from_csv(path: Path, *, static: bool = False, units: str | None = None, pulls: bool = False) -> MeasuredData:
    """Data of a CSV file. ``static``: each row an equilibrium, no t column, marker units explicit (a
    ``[m]``/``[mm]`` header suffix or ``units``); otherwise marker columns without a unit are metres."""
    what = "static fit data" if static else "fit data"
    if units is not None and units not in LENGTH_UNITS:
        raise DataError(f"--units: expected one of {', '.join(LENGTH_UNITS)}, got {units!r}")
    header: list[_Header] = []

    def select(names: tuple[str, ...], line: int) -> list[int]:
        header.append(_read_header(names, f"{what} {str(path)!r} line {line}", need_t=not static))
        return header[0].keep()

    table = read_csv_table(path, what, DataError, select=select, max_rows=MAX_ROWS)
    if not header:
        raise DataError(f"{what} {str(path)!r}: empty (no header line)")
    h = header[0]
    pos = {c: i for i, c in enumerate(h.keep())}  # file column -> table column
    d = table.data.copy()
    for col in h.marker_columns():  # to metres: the header's unit, else --units, else (dynamic only) metres
        given = h.units.get(col)
        if given is not None and units is not None and given != LENGTH_UNITS[units]:
            raise DataError(f"{what} {str(path)!r}: column {table.names[pos[col]]} says its unit in the header, "
                            f"unlike --units {units}")
        if given is None and units is None and static:
            raise DataError(f"{what} {str(path)!r}: column {table.names[pos[col]]} has no unit: write it in the "
                            f"header ({table.names[pos[col]]}[mm] or [m]) or give --units mm|m (never guessed)")
        d[:, pos[col]] *= given if given is not None else LENGTH_UNITS[units or "m"]
    for j, col in h.u.items():  # inputs: pulls are lengths (stated, like the markers); tensions, moments are not
        given = h.units.get(col)
        name = table.names[pos[col]]
        if not pulls and given is not None:
            raise DataError(f"{what} {str(path)!r}: column {name}: the inputs are tensions (N) or moments (N m), "
                            "not lengths (a unit is for the pulls of displacement-driven tendons)")
        if pulls:
            if given is not None and units is not None and given != LENGTH_UNITS[units]:
                raise DataError(f"{what} {str(path)!r}: column {name} says its unit in the header, unlike --units "
                                f"{units}")
            if given is None and units is None:
                raise DataError(f"{what} {str(path)!r}: column {name}: the tendons are displacement-driven, so u{j} "
                                f"is a pull (a length) without a unit: write it in the header ({name}[mm] or [m]) or "
                                "give --units mm|m (never guessed)")
            d[:, pos[col]] *= given if given is not None else LENGTH_UNITS[units]
    markers, cols = [], []
    for (kind, key), axes in h.xy.items():
        markers.append(Marker(axes["label"], node=int(key)) if kind == "node" else
                       Marker(axes["label"], fraction=float(key)))
        cols.append(tuple(pos[axes[a]] for a in "xyz" if a in axes))
    T = d.shape[0]
    if T < (1 if static else 2):
        raise DataError(f"{what} {str(path)!r}: needs at least {1 if static else 2} data rows, got {T}")
    u = np.ascontiguousarray(d[:, [pos[h.u[j]] for j in range(1, len(h.u) + 1)]])
    positions = np.stack([d[:, list(c)] for c in cols], axis=1)  # (T, k, d)
    accel = d[:, [pos[c] for c in h.accel]]
    closed = ("the data come from a closed-loop run (its control.a columns are not zero)"
              if accel.size and np.any(accel != 0) else None)
    notes = ("columns of rodrun export: control.u.<i> is actuator i + 1, plant.x.<k>, plant.y.<k>(, plant.z.<k>) plant node k "
             f"(arc-length fraction k / {max(k for _, k in h.plant)})",) if h.plant else ()
    t = np.arange(T, dtype=float) if static else d[:, pos[h.t]].copy()
    return MeasuredData(source=str(path), t=t, u=u, markers=tuple(markers), positions=np.ascontiguousarray(positions),
                        measured=np.ones(T, dtype=bool), notes=notes, closed_loop=closed, static=static)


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
    k, d = len(info.sensed_nodes_plant), info.d
    if pos.shape[1] != d * k:
        raise DataError(f"{where}: /sensors position has {pos.shape[1]} values per tick, expected {d} x {k} sensed nodes")
    positions = pos.reshape(len(t), k, d)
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
                        measured=fresh, notes=tuple(notes), closed_loop=_controller_of(info.spec_yaml))


def _controller_of(spec_yaml: str) -> str | None:
    """'the data come from a closed-loop run (...)' for a run whose spec has a feedback controller."""
    import yaml

    try:
        controller = yaml.safe_load(spec_yaml).get("controller") if spec_yaml.strip() else None
    except (yaml.YAMLError, AttributeError):
        return None
    kind = controller.get("kind", "task_space") if isinstance(controller, dict) else None
    if kind in (None, "open_loop"):
        return None
    outer = controller.get("outer", {}) if isinstance(controller.get("outer"), dict) else {}
    return f"the data come from a closed-loop run (controller {kind}, outer loop {outer.get('kind', 'default')})"


def check_data(data: MeasuredData, rod) -> None:
    """The data fits the model: one torque column per actuator, markers on the rod and within its reach
    (REACH_FACTOR L of the base: even a rod 50 % longer than the model's reaches no farther), 3D markers
    (x, y, z) for a spatial rod and planar ones (x, y) for a planar rod."""
    from ..spatial.model import SpatialRod

    spatial = isinstance(getattr(rod, "rod", rod), SpatialRod)  # a TendonRod: its rod's kind
    if data.m != rod.m and hasattr(rod, "routing"):  # a tendon robot (rodrun.fit.tendon.TendonRod)
        raise DataError(f"fit data {data.source!r}: has {data.m} input column(s) u1..u{data.m} but the model has "
                        f"{rod.m} tendon(s) (tensions, N, in model.tendons order)")
    if data.m != rod.m:
        acts = ("inputs in the order of model.actuators, " + ", ".join(f"link {a} {_axis_name(ax)}"
                                                                     for a, ax in rod.actuators)
                if spatial else f"links {list(rod.actuators)}")
        raise DataError(f"fit data {data.source!r}: has {data.m} torque column(s) u1..u{data.m} but the model has "
                        f"{rod.m} actuator(s) ({acts})")
    label = data.markers[0].label if data.markers else "0"
    if spatial and data.d != 3:
        raise DataError(f"fit data {data.source!r}: the model is a spatial rod: its markers need x{label},y{label},"
                        f"z{label} columns (3D positions, m); these data have no z")
    if not spatial and data.d != 2:
        raise DataError(f"fit data {data.source!r}: column z{label}: z columns are a spatial rod's markers; the "
                        f"model is planar (model.kind: spatial for a 3D rod)")
    for mk in data.markers:
        mk.position_on(rod)
    reach = REACH_FACTOR * rod.L
    base = np.asarray(rod.base_position if spatial else rod.base[:2], float)
    dist = np.linalg.norm(data.positions - base, axis=2)  # (T, k)
    if dist.size and not np.max(dist) <= reach:
        i, j = np.unravel_index(int(np.argmax(dist)), dist.shape)
        mk = data.markers[j]
        names = ",".join(f"{a}{mk.label}" for a in "xyz"[:data.d])
        where = ", ".join(f"{v:.6g}" for v in data.positions[i, j])
        raise DataError(f"fit data {data.source!r} row {i + 1}, marker {names}: ({where}) is {dist[i, j]:.4g} m from "
                        f"the base, out of the rod's reach ({REACH_FACTOR:g} L = {reach:.4g} m): positions are in "
                        f"metres (millimetres? divide by 1000)")


def _axis_name(axis) -> str:
    """d1, d2, d3 for a body axis along one of them, else the vector."""
    for k, e in enumerate(np.eye(3)):
        if np.allclose(axis, e):
            return f"d{k + 1}"
    return "[" + ", ".join(f"{v:.3g}" for v in axis) + "]"


def write_csv(data: MeasuredData, path: str | Path) -> Path:
    """Write measured data in the CSV form :func:`load_data` reads (17 significant digits: exact)."""
    names = ["t"] + [f"u{j + 1}" for j in range(data.m)]
    for mk in data.markers:
        names += [f"{a}{mk.label}" for a in "xyz"[:data.d]]
    cols = [data.t[:, None], data.u, data.positions.reshape(len(data.t), -1)]
    table = np.concatenate(cols, axis=1)
    with open(path, "w", encoding="utf-8") as f:
        f.write(",".join(names) + "\n")
        for row in table:
            f.write(",".join(repr(float(v)) for v in row) + "\n")
    return Path(path)
