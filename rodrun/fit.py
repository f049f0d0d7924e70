"""Model identification from measured open-loop data: ``rodrun fit``.

The robot's markers are compared with the model rod simulated open-loop from the
data's own torques, and the model's parameters are fitted by least squares
(the step the paper describes as "we identified appropriate physical constants
and model parameters" from preliminary tests, sec. IV).

Measured data (:func:`load_data`)
    * a CSV with a header: ``t`` (s), ``u1..um`` (applied moments, N m, in the order of
      ``model.actuators``), and the measured positions (m) of one or more markers:
      ``x<k>,y<k>`` for model node k (0..N; k = N is the tip), or ``x@<s>,y@<s>`` for
      the point at arc-length fraction s in (0, 1] (linear along the model's polyline
      p_0..p_N, eq. 6). Sample times may be irregular. The torques of row i act over
      [t_i, t_{i+1}) (zero-order hold). Bad data raises :class:`DataError`, one line
      naming the file, the row and the column.
    * a rodrun ``run.mcap``: ``/sensors`` positions of the sensed nodes (at their
      arc-length fractions) and ``/control`` u, on the logged ticks. Repeated sensor
      rows (sample-and-hold at ``sensors.rate_hz``) count once, at the time they were
      taken; the torques stay on every tick.

Simulation (:func:`simulate_markers`)
    From the initial state at t_0, each data interval [t_i, t_{i+1}) is integrated with
    the model's integrator in n_i = ceil((t_{i+1} - t_i) / dt) equal steps (dt: the
    spec's ``sim.dt``), the torque gain_j u_ij + offset_j held; marker positions are
    taken at every t_i (eq. 6). A state beyond the divergence bound ends the
    simulation; the markers are then held where they were, so the residual stays
    finite and large and the optimizer backs off.

Least squares (:func:`fit_model`)
    ``scipy.optimize.least_squares`` (trust-region reflective) on the residual
    r = simulated - measured marker coordinates, all samples stacked, in the variables
    x_j = p_j / s_j with s_j the parameter's spec value (or the stated scale of a
    parameter whose spec value is 0). Lower bound 0 for positive parameters (EI, rhoA,
    L, gains; BI and rhoI >= 0). Sensitivities: forward finite differences through the
    integrator, one extra open-loop simulation per parameter and Jacobian, with the step
    FD_STEP = 1e-7 in x (the simulation is a smooth function of the parameters at fixed
    steps; measured against central differences: <= 1e-6 relative error per column at 1e-7
    (benchmarks/bench_fit.py prints it), 2e-6..6e-6 at sqrt(eps) = 1.5e-8, where rounding of
    the ~0.3 m positions dominates);
    ``FitResult`` counts the simulations and simulated seconds this took. Why not analytic
    forward sensitivities: the tangent of one ROS2 step in p parameter directions costs
    p extra KKT solves per stage (plus the derivative of the stage-2 factorization with
    respect to theta), the same order as p finite-difference simulations, which run
    through the compiled step; from Python it would be slower, and the measured
    finite-difference error (~1e-6) is far below what the standard errors need.
    Standard errors: cov = sigma^2 (J^T J)^-1 at the optimum (J in physical units,
    sigma^2 = |r|^2 / (n - p)), computed through the SVD of J, so an unidentifiable
    direction shows as an infinite (JSON null) or huge standard error and a
    correlation near +-1, never as a silently regularized number.

Outputs (:func:`write_outputs`): ``fit.json`` (parameters keyed by dotted path with
value and stderr, correlation, rms_residual, samples, iterations, wall_time, ...),
``fitted.yaml`` (the input spec with the fitted values written in, validated with
``rodrun.spec.parse_spec``) and ``fit.png`` (measured vs simulated before and after,
and the residual).
"""

from __future__ import annotations

import copy
import json
import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .errors import DataError, ParameterError, SpecError
from .integrate import get_integrator, integrate_fixed
from .model import RodParams
from .profiles import read_csv_table
from .safeio import write_atomically

#: |theta_dot| (rad/s) beyond which a trial simulation counts as diverged (sim.divergence_bound's default)
DIVERGENCE_BOUND = 1e5

#: forward-difference step of the sensitivities in the scaled parameters x = p / s (module docstring)
FD_STEP = 1e-7

#: initial-state choices of ``rodrun fit --initial``
INITIAL_CHOICES = ("spec", "straight", "from-data")


# =================================================================== measured data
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
    from .log import read_run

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


# =================================================================== parameters
@dataclass(frozen=True)
class Parameter:
    """A fittable quantity: dotted path, value in the spec, scale s (x = p / s), lower bound."""

    path: str
    spec_value: float
    scale: float
    lower: float  # -inf when unbounded
    unit: str


_MODEL_FIELDS = {  # path -> (lower bound, unit)
    "model.EI": (0.0, "N m^2"),
    "model.BI": (0.0, "N m^2 s"),
    "model.rhoA": (0.0, "kg/m"),
    "model.rhoI": (0.0, "kg m"),
    "model.L": (0.0, "m"),
    "model.base.x": (-np.inf, "m"),
    "model.base.y": (-np.inf, "m"),
    "model.base.theta": (-np.inf, "rad"),
    "model.gravity.x": (-np.inf, "m/s^2"),
    "model.gravity.y": (-np.inf, "m/s^2"),
}
_ACTUATOR = re.compile(r"^actuators\.(gain|offset)\.([1-9][0-9]*)$")
FITTABLE = (*_MODEL_FIELDS, "actuators.gain.<k>", "actuators.offset.<k>")


def _current(rod: RodParams, path: str) -> float:
    if path.startswith("model.base."):
        return rod.base[("x", "y", "theta").index(path.rsplit(".", 1)[1])]
    if path.startswith("model.gravity."):
        return rod.gravity[("x", "y").index(path.rsplit(".", 1)[1])]
    return float(getattr(rod, path.split(".", 1)[1]))


def parse_parameters(names: Sequence[str] | str, rod: RodParams, data: MeasuredData | None = None) -> list[Parameter]:
    """Parameters from dotted paths (``model.EI,model.BI`` or a list); ParameterError on a bad one.

    Scale: the spec value; for a spec value of 0: rhoI -> rhoA h^2 / 12 (a link's inertia
    about its centre per length, the natural size of the rotary term), gravity -> 9.81 m/s^2,
    base x/y -> L, base angle -> 1 rad, actuator offset -> 10 % of the data's largest |u_k|
    (1e-3 N m if it is 0).
    """
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",")]
    names = [n for n in names if n]
    if not names:
        raise ParameterError(f"--params: name at least one parameter (one of: {', '.join(FITTABLE)})")
    out: list[Parameter] = []
    for name in names:
        if name in (p.path for p in out):
            raise ParameterError(f"--params: {name} is given twice")
        if name in _MODEL_FIELDS:
            lower, unit = _MODEL_FIELDS[name]
            value = _current(rod, name)
            scale = abs(value)
            if scale == 0.0:
                scale = {"model.rhoI": rod.rhoA * rod.h**2 / 12.0, "model.gravity.x": 9.81,
                         "model.gravity.y": 9.81, "model.base.x": rod.L, "model.base.y": rod.L,
                         "model.base.theta": 1.0}.get(name, 1.0)
            out.append(Parameter(name, value, scale, lower, unit))
            continue
        match = _ACTUATOR.match(name)
        if match is None:
            raise ParameterError(f"--params: {name!r} is not a fittable parameter (one of: {', '.join(FITTABLE)})")
        kind, k = match.group(1), int(match.group(2))
        if k > rod.m:
            raise ParameterError(f"--params: {name}: actuator {k} is not in 1..m = 1..{rod.m}")
        if kind == "gain":
            out.append(Parameter(name, 1.0, 1.0, 0.0, "-"))
        else:
            umax = float(np.max(np.abs(data.u[:, k - 1]))) if data is not None else 0.0
            out.append(Parameter(name, 0.0, 0.1 * umax if umax > 0 else 1e-3, -np.inf, "N m"))
    return out


@dataclass(frozen=True)
class ModelState:
    """A parameter set applied: the rod, and the torque map u_applied = gain u + offset (m,)."""

    rod: RodParams
    gain: np.ndarray
    offset: np.ndarray


def apply_parameters(base: RodParams, params: Sequence[Parameter], values: np.ndarray) -> ModelState:
    """The model with parameter values (physical units) written in."""
    changes: dict[str, Any] = {}
    bx = list(base.base)
    g = list(base.gravity)
    gain, offset = np.ones(base.m), np.zeros(base.m)
    for p, v in zip(params, values):
        v = float(v)
        if p.path.startswith("model.base."):
            bx[("x", "y", "theta").index(p.path.rsplit(".", 1)[1])] = v
            changes["base"] = tuple(bx)
        elif p.path.startswith("model.gravity."):
            g[("x", "y").index(p.path.rsplit(".", 1)[1])] = v
            changes["gravity"] = tuple(g)
        elif p.path.startswith("model."):
            changes[p.path.split(".", 1)[1]] = v
        else:
            kind, k = _ACTUATOR.match(p.path).groups()
            (gain if kind == "gain" else offset)[int(k) - 1] = v
    return ModelState(base.replace(**changes) if changes else base, gain, offset)


# =================================================================== simulation
@dataclass(frozen=True)
class InitialState:
    """How the state at t_0 is made for a parameter set: 'straight' (theta = theta_0, at rest),
    'shape' (explicit/arc values from the spec, at rest or the spec's rates), or 'from-data'
    (at rest in the static equilibrium of the model under the first torque row and gravity:
    the robot held still before the record starts)."""

    kind: str  # 'straight' | 'arc' | 'explicit' | 'from-data'
    tip_angle: float = 0.0
    theta: tuple[float, ...] | None = None
    theta_dot: tuple[float, ...] | None = None

    def state(self, model: ModelState, u0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rod = model.rod
        N, theta0 = rod.N, rod.base[2]
        rate = np.zeros(N) if self.theta_dot is None else np.asarray(self.theta_dot, float)
        if self.kind == "straight":
            return np.full(N, theta0), np.zeros(N)
        if self.kind == "arc":
            return theta0 + self.tip_angle * np.arange(N) / max(N - 1, 1), rate
        if self.kind == "explicit":
            return np.asarray(self.theta, float), rate
        from .analysis import static_equilibrium

        return static_equilibrium(rod, u=model.gain * u0 + model.offset), np.zeros(N)

    def describe(self) -> str:
        return {"straight": "straight, at rest", "arc": f"arc (tip_angle {self.tip_angle:g} rad)",
                "explicit": "explicit (spec plant.initial)",
                "from-data": "at rest in the static equilibrium under the first torque row"}[self.kind]


@dataclass
class SimCounter:
    """Cost of a fit: open-loop simulations run and the simulated seconds they covered."""

    simulations: int = 0
    simulated_seconds: float = 0.0
    steps: int = 0


def step_counts(t: np.ndarray, dt: float) -> np.ndarray:
    """(T-1,) integration steps per data interval: ceil(dt_i / dt), at least 1."""
    d = np.diff(t)
    return np.maximum(1, np.ceil(d / dt * (1.0 - 1e-9))).astype(np.int64)


def simulate_markers(model: ModelState, integrator, theta0: np.ndarray, theta_dot0: np.ndarray, t: np.ndarray,
                     u: np.ndarray, markers: Sequence[Marker], dt: float,
                     counter: SimCounter | None = None) -> tuple[np.ndarray, float | None]:
    """Open-loop marker trajectories (T, k, 2) m at the data times t (T,) s, torques u (T, m) ZOH.

    Returns (positions, t_diverged): t_diverged is None, or the data time at which the state
    was found outside |theta_dot| <= DIVERGENCE_BOUND (checked every 16 samples and at the end)
    or a solve failed; from the last good sample on the markers are held.
    """
    rod = model.rod
    u_applied = np.ascontiguousarray(u * model.gain[None, :] + model.offset[None, :])
    n_sub = step_counts(t, dt)
    places = [mk.position_on(rod) for mk in markers]
    lo = np.array([p[0] for p in places])
    w = np.array([p[1] for p in places])[:, None]

    T = len(t)
    thetas = np.empty((T, rod.N))
    th, om = np.asarray(theta0, float), np.asarray(theta_dot0, float)
    thetas[0] = th
    diverged = None
    i = held = 0
    spans = np.diff(t)
    with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
        try:
            for i in range(T - 1):
                if n_sub[i] == 1:  # one step: begin/advance is the cheaper call (the same arithmetic)
                    th, om = integrator.begin(rod, th, om, spans[i]).advance(u_applied[i])
                else:  # several steps in one compiled loop
                    _, ths, oms = integrate_fixed(integrator, rod, th, om, spans[i], spans[i], u=u_applied[i],
                                                  substeps=int(n_sub[i]))
                    th, om = ths[-1], oms[-1]
                thetas[i + 1] = th
                # the bound every 16 samples and at the end (overflow raises in between anyway)
                if (i % 16 == 15 or i == T - 2) and not np.abs(om).max() <= DIVERGENCE_BOUND:
                    diverged = float(t[i])
                    held = 16 * (i // 16)  # the last sample checked inside the bound
                    break
        except (FloatingPointError, np.linalg.LinAlgError, ValueError) as err:
            if type(err) is ValueError and np.all(np.isfinite(th)) and np.all(np.isfinite(om)):
                raise  # a programming error, not a numerical failure
            diverged = float(t[i])
            held = i  # the last finite sample
    if diverged is not None:  # markers held from the last good sample on
        thetas[held + 1:] = thetas[held]
    # node positions p_0..p_N at every sample at once (eq. 6: p_i = p_0 + h sum_{j <= i} (cos, sin) theta_j)
    px = np.concatenate([np.full((T, 1), rod.base[0]), rod.base[0] + rod.h * np.cumsum(np.cos(thetas), axis=1)], 1)
    py = np.concatenate([np.full((T, 1), rod.base[1]), rod.base[1] + rod.h * np.cumsum(np.sin(thetas), axis=1)], 1)
    out = np.empty((T, len(markers), 2))
    out[:, :, 0] = px[:, lo] + w[:, 0] * (px[:, lo + 1] - px[:, lo])
    out[:, :, 1] = py[:, lo] + w[:, 0] * (py[:, lo + 1] - py[:, lo])
    if counter is not None:
        counter.simulations += 1
        last = i + 1 if diverged is None else i
        counter.simulated_seconds += float(t[last] - t[0])
        counter.steps += int(n_sub[:last].sum())
    return out, diverged


def open_loop_data(rod: RodParams, profile, t: np.ndarray, markers: Sequence[Marker], *, method: str = "ros2",
                   dt: float = 1e-4, initial: InitialState = InitialState("straight"), noise: float = 0.0,
                   rng: np.random.Generator | None = None, source: str = "synthetic") -> MeasuredData:
    """Synthetic measurements: the rod driven open-loop by ``profile`` (a rodrun.profiles torque
    profile, sampled at the data times t (T,) s and held over each interval), markers read at t,
    plus Gaussian noise of std ``noise`` (m) per coordinate."""
    t = np.asarray(t, float)
    u = profile.resolve(rod.m).sample(t)
    model = ModelState(rod, np.ones(rod.m), np.zeros(rod.m))
    th0, om0 = initial.state(model, u[0])
    pos, div = simulate_markers(model, get_integrator(method), th0, om0, t, u, markers, dt)
    if div is not None:
        raise ParameterError(f"open_loop_data: the rod's simulation diverges at t = {div:.6g} s")
    if noise:
        pos = pos + noise * (rng if rng is not None else np.random.default_rng()).standard_normal(pos.shape)
    return MeasuredData(source=source, t=t, u=u, markers=tuple(markers), positions=pos,
                        measured=np.ones(len(t), dtype=bool))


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


# =================================================================== the fit
@dataclass
class FitResult:
    """Outcome of :func:`fit_model`. Arrays are in the order of ``params``."""

    params: list[Parameter]
    initial: np.ndarray  # (p,) starting values (spec)
    value: np.ndarray  # (p,) fitted values
    stderr: np.ndarray  # (p,) standard errors (inf: not identifiable from the data)
    correlation: np.ndarray  # (p, p) (nan where undefined)
    converged: bool
    status: int  # scipy.optimize.least_squares status
    message: str  # why it stopped (optimizer message, or why it did not converge)
    rms_residual: float  # m, at the optimum
    rms_initial: float  # m, at the starting values
    sigma: float  # m, residual standard deviation sqrt(|r|^2 / (n - p))
    samples: int  # measured time samples
    residuals: int  # residual components (samples x markers x 2)
    iterations: int  # Jacobian evaluations (one per trust-region iteration)
    function_evaluations: int
    condition_number: float  # of the scaled Jacobian at the optimum (inf: rank deficient)
    wall_time: float  # s, the whole fit
    jacobian_wall_time: float  # s spent in finite-difference Jacobians
    counter: SimCounter
    diverged_at: float | None  # s: the fitted model's simulation diverged (None: it did not)
    positions_initial: np.ndarray  # (T, k, 2) simulated with the starting values
    positions_fitted: np.ndarray  # (T, k, 2) simulated with the fitted values
    initial_state: str = ""
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        names = [p.path for p in self.params]
        finite = lambda x: float(x) if np.isfinite(x) else None  # noqa: E731 (JSON has no inf/nan)
        return {
            "parameters": {p.path: {"value": float(v), "stderr": finite(s), "initial": float(v0), "unit": p.unit,
                                    "relative_stderr": finite(s / abs(v)) if v != 0 and np.isfinite(s) else None}
                           for p, v, s, v0 in zip(self.params, self.value, self.stderr, self.initial)},
            "correlation": {a: {b: finite(self.correlation[i, j]) for j, b in enumerate(names)}
                            for i, a in enumerate(names)},
            "rms_residual": self.rms_residual,
            "rms_residual_initial": self.rms_initial,
            "sigma": self.sigma,
            "samples": self.samples,
            "residuals": self.residuals,
            "iterations": self.iterations,
            "function_evaluations": self.function_evaluations,
            "simulations": self.counter.simulations,
            "simulated_seconds": self.counter.simulated_seconds,
            "integration_steps": self.counter.steps,
            "wall_time": self.wall_time,
            "jacobian": "forward finite differences through the integrator (one simulation per parameter)",
            "jacobian_wall_time": self.jacobian_wall_time,
            "condition_number": finite(self.condition_number),
            "converged": self.converged,
            "status": self.status,
            "message": self.message,
            "diverged_at": self.diverged_at,
            "initial_state": self.initial_state,
            "warnings": list(self.warnings),
        }


def fit_model(
    rod: RodParams,
    data: MeasuredData,
    params: Sequence[Parameter],
    *,
    method: str = "ros2",
    dt: float = 1e-4,
    initial: InitialState = InitialState("straight"),
    max_nfev: int = 100,
    ftol: float = 1e-10,
    xtol: float = 1e-10,
    gtol: float = 1e-10,
    progress: Callable[[str], None] | None = None,
) -> FitResult:
    """Fit ``params`` of the model ``rod`` to ``data`` (see the module docstring).

    Tolerances are scipy's (relative change of the cost / of x, scaled gradient); the
    defaults are tight because the cost of noise-free data goes to ~0 and Gauss-Newton
    converges fast there. ``progress`` receives one line per Jacobian evaluation.
    """
    from scipy.optimize import least_squares

    check_data(data, rod)
    params = list(params)
    if not params:
        raise ParameterError("fit: no parameters to fit")
    if not (np.isfinite(dt) and dt > 0):
        raise ParameterError(f"sim.dt must be > 0 s, got {dt!r}")
    integrator = get_integrator(method)
    scale = np.array([p.scale for p in params])
    x0 = np.array([p.spec_value for p in params]) / scale
    lower = np.array([p.lower for p in params]) / scale
    if np.any(x0 < lower):
        bad = params[int(np.flatnonzero(x0 < lower)[0])]
        raise ParameterError(f"{bad.path}: the spec value {bad.spec_value!r} is below the bound {bad.lower:g}")
    n_res = data.samples * len(data.markers) * 2
    if n_res <= len(params):
        raise DataError(f"fit data {data.source!r}: {n_res} residuals cannot determine {len(params)} parameters")
    measured = data.positions[data.measured]
    counter = SimCounter()
    wall0 = time.perf_counter()
    cache: dict[bytes, tuple[np.ndarray, np.ndarray, float | None]] = {}

    def simulate(x: np.ndarray) -> tuple[np.ndarray, float | None]:
        model = apply_parameters(rod, params, x * scale)
        th0, om0 = initial.state(model, data.u[0])
        return simulate_markers(model, integrator, th0, om0, data.t, data.u, data.markers, dt, counter)

    def evaluate(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float | None]:
        try:
            pos, div = simulate(x)
        except ParameterError:  # e.g. a trial L or base that makes the rod invalid: treat as far off
            pos, div = np.broadcast_to(data.positions[:1] + 1.0, data.positions.shape).copy(), float(data.t[0])
        return pos, (pos[data.measured] - measured).ravel(), div

    def residual(x: np.ndarray) -> np.ndarray:
        """r(x), remembering the last few points (the optimizer asks for f and J at the same x)."""
        key = x.tobytes()
        if key not in cache:
            if len(cache) >= 4:
                cache.pop(next(iter(cache)))
            cache[key] = evaluate(x)
        return cache[key][1]

    jac_time = [0.0, 0]

    def jacobian(x: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        f0 = residual(x)
        J = np.empty((f0.size, x.size))
        for j in range(x.size):
            h = FD_STEP * max(1.0, abs(x[j]))
            xj = x.copy()
            xj[j] += h  # forward: always inside the lower-bounded box
            J[:, j] = (evaluate(xj)[1] - f0) / (xj[j] - x[j])
        jac_time[0] += time.perf_counter() - t0
        jac_time[1] += 1
        if progress is not None:
            progress(f"iteration {jac_time[1]}: rms residual {math.sqrt(np.mean(f0 * f0)):.4g} m, "
                     + ", ".join(f"{p.path} = {v:.6g}" for p, v in zip(params, x * scale)))
        return J

    r_initial = residual(x0).copy()
    positions_initial = cache[x0.tobytes()][0].copy()
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):  # scipy's own arithmetic
        sol = least_squares(residual, x0, jac=jacobian, bounds=(lower, np.full(x0.size, np.inf)), method="trf",
                            x_scale=1.0, ftol=ftol, xtol=xtol, gtol=gtol, max_nfev=max_nfev)
    r = residual(sol.x)
    positions_fitted, diverged = cache[sol.x.tobytes()][0].copy(), cache[sol.x.tobytes()][2]
    J = jacobian(sol.x) if sol.njev == 0 else sol.jac
    value = sol.x * scale
    stderr, corr, cond = _covariance(np.asarray(J) / scale[None, :], r, len(params))
    converged = bool(sol.status > 0) and diverged is None
    if diverged is not None:
        message = (f"the model's open-loop simulation diverges at t = {diverged:.6g} s with the final parameters "
                   f"(|theta_dot| > {DIVERGENCE_BOUND:g} rad/s or a failed solve): no fit")
    elif sol.status == 0:
        message = f"the limit of {max_nfev} residual evaluations was reached before the tolerances were met"
    elif sol.status < 0:
        message = sol.message
    else:
        message = sol.message
    warnings = []
    names = [p.path for p in params]
    at_bound = (value - np.array([p.lower for p in params])) <= 1e-6 * scale
    for i in np.flatnonzero(at_bound):
        warnings.append(f"{params[i].path} ended at its lower bound {params[i].lower:g} {params[i].unit}: "
                        f"its stderr is that of the unconstrained problem there")
    for i, p in enumerate(params):
        if not np.isfinite(stderr[i]):
            warnings.append(f"{p.path} is not identifiable from this data (the Jacobian is rank deficient)")
        elif value[i] != 0 and stderr[i] > 0.5 * abs(value[i]):
            ratio = stderr[i] / abs(value[i])
            warnings.append(f"{p.path} is poorly identified: stderr {stderr[i]:.3g} {p.unit} is "
                            + (f"{ratio:.0%} of its value" if ratio < 1 else f"{ratio:.3g} times its value"))
    for i in range(len(params)):
        for j in range(i + 1, len(params)):
            if np.isfinite(corr[i, j]) and abs(corr[i, j]) > 0.99:
                warnings.append(f"{names[i]} and {names[j]} are nearly indistinguishable: "
                                f"correlation {corr[i, j]:+.4f}")
    return FitResult(
        params=params, initial=x0 * scale, value=value, stderr=stderr, correlation=corr, converged=converged,
        status=int(sol.status), message=message, rms_residual=float(np.sqrt(np.mean(r * r))),
        rms_initial=float(np.sqrt(np.mean(r_initial * r_initial))),
        sigma=float(math.sqrt(r @ r / (r.size - len(params)))), samples=data.samples, residuals=int(r.size),
        iterations=int(sol.njev or 0), function_evaluations=int(sol.nfev), condition_number=cond,
        wall_time=time.perf_counter() - wall0, jacobian_wall_time=jac_time[0], counter=counter,
        diverged_at=diverged, positions_initial=positions_initial, positions_fitted=positions_fitted,
        initial_state=initial.describe(), warnings=warnings,
    )


def _covariance(J: np.ndarray, r: np.ndarray, p: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(stderr (p,), correlation (p, p), condition number) from cov = sigma^2 (J^T J)^-1.

    Computed through the SVD of J with unit-norm columns (the condition number is then that
    of the problem, not of the units). A singular value at rounding level (rank deficiency)
    makes the parameters its direction touches unidentifiable: stderr inf, correlation nan.
    """
    sigma2 = float(r @ r) / (r.size - p)
    norms = np.linalg.norm(J, axis=0)
    safe = np.where(norms > 0, norms, 1.0)
    _, s, vt = np.linalg.svd(J / safe[None, :], full_matrices=False)
    tiny = s <= s[0] * max(J.shape) * np.finfo(float).eps if s[0] > 0 else np.ones(s.shape, dtype=bool)
    cond = float("inf") if np.any(tiny) else float(s[0] / s[-1])
    inv_s2 = np.zeros_like(s)
    inv_s2[~tiny] = 1.0 / s[~tiny] ** 2
    cov = sigma2 * ((vt.T * inv_s2[None, :]) @ vt) / safe[:, None] / safe[None, :]
    cov = 0.5 * (cov + cov.T)  # symmetric to the last bit (the report lists both triangles)
    touched = (np.any(np.abs(vt[tiny]) > 1e-8, axis=0) if np.any(tiny) else np.zeros(p, dtype=bool)) | (norms == 0)
    var = np.where(touched, np.inf, np.diag(cov))
    stderr = np.sqrt(var)
    corr = np.full((p, p), np.nan)
    ok = ~touched
    d = np.sqrt(np.diag(cov)[ok])
    corr[np.ix_(ok, ok)] = cov[np.ix_(ok, ok)] / np.outer(d, d)
    np.fill_diagonal(corr, 1.0)
    return stderr, corr, cond


# =================================================================== spec glue and outputs
def model_rod(spec) -> RodParams:
    """The model rod of a validated spec (what the controller and observer believe in)."""
    return spec.resolved.model


def initial_from_spec(spec, choice: str, rod: RodParams) -> InitialState:
    """The InitialState of ``--initial`` (spec: the spec's plant.initial, for the model rod)."""
    if choice not in INITIAL_CHOICES:
        raise ParameterError(f"--initial must be one of {', '.join(INITIAL_CHOICES)}, got {choice!r}")
    if choice == "straight":
        return InitialState("straight")
    if choice == "from-data":
        return InitialState("from-data")
    ic = spec.plant.initial
    shape = getattr(ic, "shape", "straight")
    rates = getattr(ic, "theta_dot", None)
    if rates is not None and len(rates) != rod.N:
        raise SpecError(f"plant.initial.theta_dot: needs {rod.N} values for the model rod, got {len(rates)}")
    if shape == "arc":
        return InitialState("arc", tip_angle=float(ic.tip_angle), theta_dot=rates)
    if shape == "explicit":
        if len(ic.theta) != rod.N:
            raise SpecError(f"plant.initial.theta: needs {rod.N} values for the model rod, got {len(ic.theta)}")
        return InitialState("explicit", theta=tuple(ic.theta), theta_dot=rates)
    return InitialState("straight")


def fitted_spec_data(raw: dict, params: Sequence[Parameter], values: np.ndarray, rod: RodParams) -> dict:
    """A copy of the raw spec mapping with the fitted model values written in (actuator gains and
    offsets have no spec field: they are left out and reported in the file's header)."""
    data = copy.deepcopy(raw)
    model = data.setdefault("model", {})
    if not isinstance(model, dict):
        raise SpecError("model: expected a mapping in the spec to write the fitted values into")
    for p, v in zip(params, values):
        v = float(v)
        if p.path.startswith("model.base."):
            base = model.get("base")
            if not isinstance(base, dict):
                base = model["base"] = {"x": rod.base[0], "y": rod.base[1], "theta": rod.base[2]}
            base[p.path.rsplit(".", 1)[1]] = v
        elif p.path.startswith("model.gravity."):
            g = list(model.get("gravity") or rod.gravity)
            g[("x", "y").index(p.path.rsplit(".", 1)[1])] = v
            model["gravity"] = [float(c) for c in g]
        elif p.path.startswith("model."):
            model[p.path.split(".", 1)[1]] = v
    return data


@dataclass
class FitOutcome:
    """What `rodrun fit` produced."""

    out_dir: Path
    result: FitResult
    files: list[Path]

    @property
    def exit_code(self) -> int:
        return 0 if self.result.converged else 3


def run_fit(
    spec_path: str | Path,
    data_path: str | Path,
    params: str | Sequence[str],
    *,
    out: str | Path | None = None,
    initial: str = "spec",
    overrides: Sequence[str] = (),
    max_evaluations: int = 100,
    progress: Callable[[str], None] | None = None,
) -> FitOutcome:
    """`rodrun fit`: read and check everything, fit, write DIR/fit.json, fitted.yaml, fit.png.

    Every input check (spec, data, parameter names, --initial, --out) runs before the fit;
    fitted.yaml is written only when the fit converged.
    """
    from .runner import check_out_dir, default_run_dir
    from .spec import apply_overrides, parse_spec, read_spec_data

    raw = read_spec_data(spec_path)
    apply_overrides(raw, list(overrides))
    spec = parse_spec(copy.deepcopy(raw), str(spec_path))
    rod = model_rod(spec)
    if isinstance(max_evaluations, bool) or not isinstance(max_evaluations, int) or max_evaluations < 1:
        raise ParameterError(f"--max-evaluations must be an integer >= 1, got {max_evaluations!r}")
    data = load_data(data_path)
    check_data(data, rod)
    plist = parse_parameters(params, rod, data)
    init = initial_from_spec(spec, initial, rod)
    out_dir = check_out_dir(Path(out)) if out is not None else default_run_dir("fit", root=Path("runs") / spec.name)
    out_dir.mkdir(parents=True, exist_ok=out is not None)
    try:  # claim the directory atomically: a concurrent fit into the same DIR fails here
        with open(out_dir / "fit.json", "x", encoding="utf-8") as f:
            f.write("{}\n")
    except FileExistsError:
        raise SpecError(f"--out {out_dir}: another fit has claimed this directory") from None
    result = fit_model(rod, data, plist, method=spec.sim.method, dt=spec.sim.dt, initial=init,
                       max_nfev=max_evaluations, progress=progress)
    files = write_outputs(out_dir, result, data, raw=raw, rod=rod, spec_path=Path(spec_path), spec_name=str(spec_path))
    return FitOutcome(out_dir=out_dir, result=result, files=files)


def write_outputs(out_dir: Path, result: FitResult, data: MeasuredData, *, raw: dict | None, rod: RodParams,
                  spec_path: Path | None = None, spec_name: str = "") -> list[Path]:
    """Write fit.json, fit.png and (when converged and a raw spec is given) fitted.yaml."""
    import yaml

    from .spec import parse_spec

    out_dir = Path(out_dir)
    files = []
    report = result.as_dict()
    report["data"] = {"source": data.source, "markers": [m.label for m in data.markers],
                      "t0": float(data.t[0]), "duration": data.duration, "notes": list(data.notes)}
    report["spec"] = spec_name
    if raw is not None and result.converged:
        fitted = fitted_spec_data(raw, result.params, result.value, rod)
        parse_spec(copy.deepcopy(fitted), "fitted spec")  # the file must be ready for rodrun sim
        header = [f"# rodrun fit of {spec_name} to {data.source}: fitted values (value +- stderr)"]
        for p, v, s in zip(result.params, result.value, result.stderr):
            header.append(f"#   {p.path} = {v:.10g} +- {s:.3g} {p.unit}" + (
                "  (no spec field: apply it to the torques, u = gain u_cmd + offset)"
                if p.path.startswith("actuators.") else ""))
        text = "\n".join(header) + "\n" + yaml.safe_dump(fitted, sort_keys=False, default_flow_style=None, width=100)
        (out_dir / "fitted.yaml").write_text(text, encoding="utf-8")
        files.append(out_dir / "fitted.yaml")
        report["fitted_spec"] = str(out_dir / "fitted.yaml")
    (out_dir / "fit.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    files.insert(0, out_dir / "fit.json")
    files.append(plot_fit(out_dir / "fit.png", result, data))
    return files


def plot_fit(path: Path, result: FitResult, data: MeasuredData, max_markers: int = 3) -> Path:
    """fit.png: per marker x(t), y(t) measured vs simulated before/after; the residual after (mm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = min(len(data.markers), max_markers)
    fig, axes = plt.subplots(2 * k + 1, 1, figsize=(9, 2.0 * (2 * k + 1) + 0.5), sharex=True, squeeze=False)
    axes = axes[:, 0]
    t = data.t
    sel = data.measured
    for j in range(k):
        for a, axis in enumerate("xy"):
            ax = axes[2 * j + a]
            ax.plot(t[sel], 1e3 * data.positions[sel, j, a], ".", ms=2, color="0.5", label="measured")
            ax.plot(t, 1e3 * result.positions_initial[:, j, a], "--", lw=1, color="tab:orange", label="before (spec)")
            ax.plot(t, 1e3 * result.positions_fitted[:, j, a], "-", lw=1, color="tab:blue", label="after (fitted)")
            ax.set_ylabel(f"{axis}{data.markers[j].label} (mm)")
            if j == 0 and a == 0:
                ax.legend(loc="upper right", fontsize=8, ncol=3)
    ax = axes[-1]
    for j in range(k):
        for a, axis in enumerate("xy"):
            ax.plot(t[sel], 1e3 * (result.positions_fitted[sel, j, a] - data.positions[sel, j, a]), lw=0.8,
                    label=f"{axis}{data.markers[j].label}")
    ax.set_ylabel("residual (mm)")
    ax.set_xlabel("t (s)")
    ax.legend(loc="upper right", fontsize=8, ncol=2 * k)
    status = "converged" if result.converged else "NOT converged"
    fig.suptitle(f"rodrun fit ({status}): rms residual {1e3 * result.rms_initial:.3g} -> "
                 f"{1e3 * result.rms_residual:.3g} mm; "
                 + ", ".join(f"{p.path.split('.', 1)[1]} = {v:.4g}" for p, v in zip(result.params, result.value)),
                 fontsize=9)
    fig.tight_layout()
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=110, format=path.suffix[1:] or None))
    plt.close(fig)
    return Path(path)


def report_lines(outcome: FitOutcome) -> list[str]:
    """The human summary `rodrun fit` prints."""
    r = outcome.result
    lines = [f"{'parameter':<20} {'initial':>12} {'fitted':>14} {'stderr':>11} {'rel':>8}"]
    for p, v0, v, s in zip(r.params, r.initial, r.value, r.stderr):
        rel = f"{s / abs(v):.2%}" if v != 0 and np.isfinite(s) else "-"
        lines.append(f"{p.path:<20} {v0:>12.6g} {v:>14.8g} {s:>11.3g} {rel:>8}  {p.unit}")
    lines.append(f"rms residual {1e3 * r.rms_initial:.4g} -> {1e3 * r.rms_residual:.4g} mm over {r.samples} samples "
                 f"x {len(r.positions_fitted[0])} marker(s); {r.iterations} iterations, {r.counter.simulations} "
                 f"simulations ({r.counter.simulated_seconds:.3g} s simulated) in {r.wall_time:.3g} s")
    if len(r.params) > 1:
        names = [p.path for p in r.params]
        pairs = [(abs(r.correlation[i, j]), names[i], names[j], r.correlation[i, j])
                 for i in range(len(names)) for j in range(i + 1, len(names)) if np.isfinite(r.correlation[i, j])]
        if pairs:
            _, a, b, c = max(pairs)
            lines.append(f"largest correlation {a} / {b}: {c:+.4f}")
    lines += [f"warning: {w}" for w in r.warnings]
    lines.append(("converged: " if r.converged else "NOT CONVERGED: ") + r.message)
    return lines
