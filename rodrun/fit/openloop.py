"""Fit parameters and the open-loop simulation of the model at the data's times (see rodrun.fit)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..errors import Interrupted, ParameterError
from ..integrate import get_integrator, integrate_fixed
from ..model import RodParams
from .data import Marker, MeasuredData

#: |theta_dot| (rad/s) beyond which a trial simulation counts as diverged (sim.divergence_bound's default)
DIVERGENCE_BOUND = 1e5
#: steps of one compiled call at most: a longer data interval is integrated in chunks of this many,
#: so a stop request (SIGINT/SIGTERM) is seen within ~0.1 s
CHUNK_STEPS = 20_000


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
#: a constant offset of every measured marker (a motion-capture frame that is not the base's), m
MARKER_OFFSET = ("markers.offset.x", "markers.offset.y")
FITTABLE = (*_MODEL_FIELDS, "actuators.gain.<k>", "actuators.offset.<k>", *MARKER_OFFSET)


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
    (1e-3 N m if it is 0), marker offset (spec value 0) -> L.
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
        if name in MARKER_OFFSET:
            out.append(Parameter(name, 0.0, rod.L, -np.inf, "m"))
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
    """A parameter set applied: the rod, the torque map u_applied = gain u + offset (m,), and the
    offset (2,) m added to every simulated marker (the data's frame)."""

    rod: RodParams
    gain: np.ndarray
    offset: np.ndarray
    marker_offset: np.ndarray = field(default_factory=lambda: np.zeros(2))


def apply_parameters(base: RodParams, params: Sequence[Parameter], values: np.ndarray) -> ModelState:
    """The model with parameter values (physical units) written in."""
    changes: dict[str, Any] = {}
    bx = list(base.base)
    g = list(base.gravity)
    gain, offset, shift = np.ones(base.m), np.zeros(base.m), np.zeros(2)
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
        elif p.path in MARKER_OFFSET:
            shift[MARKER_OFFSET.index(p.path)] = v
        else:
            kind, k = _ACTUATOR.match(p.path).groups()
            (gain if kind == "gain" else offset)[int(k) - 1] = v
    return ModelState(base.replace(**changes) if changes else base, gain, offset, shift)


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
        from ..analysis import static_equilibrium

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
                     counter: SimCounter | None = None, stop=None) -> tuple[np.ndarray, float | None]:
    """Open-loop marker trajectories (T, k, 2) m at the data times t (T,) s, torques u (T, m) ZOH.

    Returns (positions, t_diverged): t_diverged is None, or the data time at which the state
    was found outside |theta_dot| <= DIVERGENCE_BOUND (checked every 16 samples and at the end)
    or a solve failed; from the last good sample on the markers are held. ``stop()`` is asked
    every 16 samples and between chunks of CHUNK_STEPS steps: True raises Interrupted.
    """
    rod = model.rod
    u_applied = np.ascontiguousarray(u * model.gain[None, :] + model.offset[None, :])
    n_sub = step_counts(t, dt)
    for mk in markers:  # a marker off the model fails before the simulation
        mk.position_on(rod)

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
                elif n_sub[i] <= CHUNK_STEPS:  # several steps in one compiled loop
                    _, ths, oms = integrate_fixed(integrator, rod, th, om, spans[i], spans[i], u=u_applied[i],
                                                  substeps=int(n_sub[i]))
                    th, om = ths[-1], oms[-1]
                else:  # a long interval: chunks of steps h = span / n, asking stop() in between
                    h, left = spans[i] / n_sub[i], int(n_sub[i])
                    while left:
                        k = min(left, CHUNK_STEPS)
                        _, ths, oms = integrate_fixed(integrator, rod, th, om, h, k * h, u=u_applied[i])
                        th, om, left = ths[-1], oms[-1], left - k
                        if stop is not None and stop():
                            raise Interrupted("the fit was stopped")
                        if not np.abs(om).max() <= DIVERGENCE_BOUND:
                            break
                thetas[i + 1] = th
                # the bound every 16 samples and at the end (overflow raises in between anyway)
                if i % 16 == 15 and stop is not None and stop():
                    raise Interrupted("the fit was stopped")
                if (i % 16 == 15 or i == T - 2 or n_sub[i] > CHUNK_STEPS) and not np.abs(om).max() <= DIVERGENCE_BOUND:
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
    out = marker_positions(rod, thetas, markers) + model.marker_offset
    if counter is not None:
        counter.simulations += 1
        last = i + 1 if diverged is None else i
        counter.simulated_seconds += float(t[last] - t[0])
        counter.steps += int(n_sub[:last].sum())
    return out, diverged


def marker_positions(rod: RodParams, thetas: np.ndarray, markers: Sequence[Marker]) -> np.ndarray:
    """(T, k, 2) m: the markers on the rod's polyline for link angles thetas (T, N) (eq. 6:
    p_i = p_0 + h sum_{j <= i} (cos, sin) theta_j, all samples at once)."""
    T = len(thetas)
    places = [mk.position_on(rod) for mk in markers]
    lo = np.array([p[0] for p in places], dtype=int)
    w = np.array([p[1] for p in places])
    px = np.concatenate([np.full((T, 1), rod.base[0]), rod.base[0] + rod.h * np.cumsum(np.cos(thetas), axis=1)], 1)
    py = np.concatenate([np.full((T, 1), rod.base[1]), rod.base[1] + rod.h * np.cumsum(np.sin(thetas), axis=1)], 1)
    out = np.empty((T, len(markers), 2))
    out[:, :, 0] = px[:, lo] + w * (px[:, lo + 1] - px[:, lo])
    out[:, :, 1] = py[:, lo] + w * (py[:, lo + 1] - py[:, lo])
    return out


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
