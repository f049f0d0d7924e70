"""Fit parameters and the open-loop simulation of the model at the data's times (see rodrun.fit)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ..errors import Interrupted, ParameterError
from ..integrate import get_integrator, integrate_fixed
from ..model import RodParams
from .data import Marker, MeasuredData
from .tendon import TickLoop, initial_equilibrium, is_tendon
from .tendon_params import NAMES as TENDON_NAMES, check_overlap, tendon_field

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


_MODEL_FIELDS = {  # path -> (lower bound, unit): a planar rod's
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
#: a spatial rod's (model.EI: both bending axes as one value; model.EI1, model.EI2: the pair about d1, d2,
#: written back as ``model.EI: [EI1, EI2]``; the names of SpatialModel.derived, which ``validate`` prints)
_SPATIAL_FIELDS = {
    "model.EI": (0.0, "N m^2"),
    "model.EI1": (0.0, "N m^2"),
    "model.EI2": (0.0, "N m^2"),
    "model.GJ": (0.0, "N m^2"),
    "model.BI": (0.0, "N m^2 s"),
    "model.BJ": (0.0, "N m^2 s"),
    "model.rhoA": (0.0, "kg/m"),
    "model.rhoI": (0.0, "kg m"),
    "model.rhoJ": (0.0, "kg m"),
    "model.L": (0.0, "m"),
}
_ACTUATOR = re.compile(r"^actuators\.(gain|offset)\.([1-9][0-9]*)$")
#: a constant offset of every measured marker (a motion-capture frame that is not the base's), m
MARKER_OFFSET = ("markers.offset.x", "markers.offset.y", "markers.offset.z")
FITTABLE = (*_MODEL_FIELDS, "actuators.gain.<k>", "actuators.offset.<k>", *MARKER_OFFSET[:2])
FITTABLE_SPATIAL = (*_SPATIAL_FIELDS, "actuators.gain.<k>", "actuators.offset.<k>", *MARKER_OFFSET)


def is_spatial(rod) -> bool:
    """The rod is a spatial one (rodrun.spatial.model.SpatialRod), not a planar RodParams."""
    from ..spatial.model import SpatialRod

    return isinstance(getattr(rod, "rod", rod), SpatialRod)  # a TendonRod: its rod's kind


def _current(rod, path: str) -> float:
    if is_spatial(rod):
        return float(getattr(rod, "EI1" if path == "model.EI" else path.split(".", 1)[1]))
    if path.startswith("model.base."):
        return rod.base[("x", "y", "theta").index(path.rsplit(".", 1)[1])]
    if path.startswith("model.gravity."):
        return rod.gravity[("x", "y").index(path.rsplit(".", 1)[1])]
    return float(getattr(rod, path.split(".", 1)[1]))


def _refuse_other_kind(name: str, rod) -> None:
    """A parameter of the other rod kind: ParameterError naming it and the spec's kind."""
    spatial = is_spatial(rod)
    own, other = (_SPATIAL_FIELDS, _MODEL_FIELDS) if spatial else (_MODEL_FIELDS, _SPATIAL_FIELDS)
    if name not in own and (name in other or (not spatial and name == MARKER_OFFSET[2])):
        raise ParameterError(f"--params: {name} is a {'planar' if spatial else 'spatial'} rod's parameter; this "
                             f"spec's rod is {'spatial' if spatial else 'planar'} (one of: "
                             f"{', '.join(FITTABLE_SPATIAL if spatial else FITTABLE)})")


def parse_parameters(names: Sequence[str] | str, rod, data: MeasuredData | None = None) -> list[Parameter]:
    """Parameters from dotted paths (``model.EI,model.BI`` or a list); ParameterError on a bad one.

    ``rod``: a planar RodParams or a spatial SpatialRod (its parameters: FITTABLE_SPATIAL); a parameter
    of the other kind is refused naming it. On a spatial rod model.EI is one value for both bending axes
    (refused when the spec's pair differs: fit model.EI1, model.EI2) and excludes model.EI1/EI2.

    Scale: the spec value; for a spec value of 0: rhoI -> rhoA h^2 / 12 (a link's inertia
    about its centre per length, the natural size of the rotary term), gravity -> 9.81 m/s^2,
    base x/y -> L, base angle -> 1 rad, actuator offset -> 10 % of the data's largest |u_k|
    (1e-3 N m if it is 0), marker offset (spec value 0) -> L, a tendon offset -> h; a displacement
    drive's pretension at least k_t x 1 mm (rodrun.fit.tendon_params).
    """
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",")]
    names = [n for n in names if n]
    if not names:
        raise ParameterError(f"--params: name at least one parameter (one of: {', '.join(FITTABLE)})")
    spatial = is_spatial(rod)
    fields = _SPATIAL_FIELDS if spatial else _MODEL_FIELDS
    fittable = (FITTABLE_SPATIAL if spatial else FITTABLE) + (TENDON_NAMES if is_tendon(rod) else ())
    if spatial and "model.EI" in names and ({"model.EI1", "model.EI2"} & set(names)):
        raise ParameterError("--params: model.EI (both bending axes) and model.EI1/model.EI2 (the pair) overlap: "
                             "give one or the other")
    out: list[Parameter] = []
    for name in names:
        if name in (p.path for p in out):
            raise ParameterError(f"--params: {name} is given twice")
        _refuse_other_kind(name, rod)
        if spatial and name == "model.EI" and rod.EI1 != rod.EI2:
            raise ParameterError(f"--params: model.EI: the model's bending stiffness is a pair (EI1 = {rod.EI1:g}, "
                                 f"EI2 = {rod.EI2:g} N m^2 about d1, d2): fit model.EI1,model.EI2")
        if name in fields:
            lower, unit = fields[name]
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
        routed = tendon_field(name, rod)  # model.tendons.<k>.<field> (rodrun.fit.tendon_params)
        if routed is not None:  # scale: |spec value|, else h (offsets); a pretension's at least k_t x 1 mm
            if routed.field == "pretension":  # (the tension of a millimetre's pull: a small one is seen against it)
                size = max(abs(routed.value), rod.drive.k_t[routed.k] * 1e-3)
            else:
                size = abs(routed.value) or rod.h
            out.append(Parameter(name, routed.value, size, routed.lower, routed.unit))
            continue
        match = _ACTUATOR.match(name)
        if match is None:
            raise ParameterError(f"--params: {name!r} is not a fittable parameter (one of: {', '.join(fittable)})")
        kind, k = match.group(1), int(match.group(2))
        if k > rod.m:
            raise ParameterError(f"--params: {name}: actuator {k} is not in 1..m = 1..{rod.m}")
        if kind == "gain":
            out.append(Parameter(name, 1.0, 1.0, 0.0, "-"))
        else:
            umax = float(np.max(np.abs(data.u[:, k - 1]))) if data is not None else 0.0
            unit = ("m" if rod.drive is not None else "N") if is_tendon(rod) else "N m"  # a pull's offset: m
            out.append(Parameter(name, 0.0, 0.1 * umax if umax > 0 else 1e-3, -np.inf, unit))
    if is_tendon(rod):
        check_overlap([tendon_field(p.path, rod) for p in out if p.path.startswith("model.tendons.")],
                      [p.path for p in out if p.path.startswith("model.tendons.")])
    return out


@dataclass(frozen=True)
class ModelState:
    """A parameter set applied: the rod (planar RodParams or spatial SpatialRod), the torque map
    u_applied = gain u + offset (m,), and the offset (d,) m added to every simulated marker (the data's
    frame; d = 2 planar, 3 spatial)."""

    rod: Any
    gain: np.ndarray
    offset: np.ndarray
    marker_offset: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.marker_offset is None:
            object.__setattr__(self, "marker_offset", np.zeros(3 if is_spatial(self.rod) else 2))


def apply_parameters(base, params: Sequence[Parameter], values: np.ndarray, section=None) -> ModelState:
    """The model with parameter values (physical units) written in.

    A spatial rod's constants are re-derived as the spec derives them (rodrun.spatial.spec.SpatialModel:
    a value given outright, else from the cross-section, else the default: GJ = EI / 1.3, BJ = BI GJ / EI,
    rhoJ = 2 rhoI), from ``section`` (the spec's ``model`` section; None: every constant of ``base`` as given
    outright) with the fitted values given outright: the model simulated is the one fitted.yaml describes.
    N, the actuators and the base of ``base`` are kept (the finer model of rodrun.fit.bias keeps its own)."""
    spatial = is_spatial(base)
    changes: dict[str, Any] = {}
    gain, offset, shift = np.ones(base.m), np.zeros(base.m), np.zeros(3 if spatial else 2)
    routed: dict[tuple, float] = {}  # a tendon robot's parameters by (tendon 0-based, field, table entry)
    if not spatial:
        bx, g = list(base.base), list(base.gravity)
    for p, v in zip(params, values):
        v = float(v)
        if p.path.startswith("model.tendons."):
            f = tendon_field(p.path, base)
            routed[(f.k, f.field, f.j)] = v
        elif p.path in MARKER_OFFSET:
            shift[MARKER_OFFSET.index(p.path)] = v
        elif p.path.startswith("actuators."):
            kind, k = _ACTUATOR.match(p.path).groups()
            (gain if kind == "gain" else offset)[int(k) - 1] = v
        elif spatial:
            changes[p.path.split(".", 1)[1]] = v
        elif p.path.startswith("model.base."):
            bx[("x", "y", "theta").index(p.path.rsplit(".", 1)[1])] = v
            changes["base"] = tuple(bx)
        elif p.path.startswith("model.gravity."):
            g[("x", "y").index(p.path.rsplit(".", 1)[1])] = v
            changes["gravity"] = tuple(g)
        else:
            changes[p.path.split(".", 1)[1]] = v
    if spatial and changes:
        rod = _spatial_rod(base, section, changes)
    else:
        rod = base.replace(**changes) if changes else base
    return ModelState(rod.with_tendon_values(routed) if routed else rod, gain, offset, shift)


_SPATIAL_CONSTANTS = ("EI1", "EI2", "GJ", "BI", "BJ", "rhoA", "rhoI", "rhoJ", "L")


def _spatial_rod(base, section, changes: dict[str, float]):
    """``base`` with the constants of ``section`` updated by ``changes`` (see apply_parameters)."""
    from ..spatial.spec import SpatialModel

    if section is None:
        section = SpatialModel(N=base.N, EI=(base.EI1, base.EI2), **{k: getattr(base, k) for k in _SPATIAL_CONSTANTS[2:]})
    update = {k: v for k, v in changes.items() if k not in ("EI1", "EI2")}
    if "EI1" in changes or "EI2" in changes:
        now = section.derived()
        update["EI"] = (changes.get("EI1", now["EI1"]), changes.get("EI2", now["EI2"]))
    c = section.model_copy(update=update).derived()
    return base.replace(**{k: c[k] for k in _SPATIAL_CONSTANTS})


# =================================================================== simulation
@dataclass(frozen=True)
class InitialState:
    """How the state at t_0 is made for a parameter set: 'straight' (theta = theta_0, at rest),
    'shape' (explicit/arc values from the spec, at rest or the spec's rates), or 'from-data'
    (at rest in the static equilibrium of the model under the first torque row and gravity:
    the robot held still before the record starts).

    On a spatial rod: 'straight' along the base frame, 'arc' about the world ``axis`` (None: the base's
    d1; rodrun.spatial.model.arc_state), 'explicit' link quaternions ``quat`` (4N,) and body rates
    ``omega`` (3N,), 'from-data' (rodrun.spatial.statics.static_equilibrium); the state is (q (N, 4),
    om (N, 3))."""

    kind: str  # 'straight' | 'arc' | 'explicit' | 'from-data'
    tip_angle: float = 0.0
    theta: tuple[float, ...] | None = None
    theta_dot: tuple[float, ...] | None = None
    axis: tuple[float, float, float] | None = None  # spatial arc
    quat: tuple[float, ...] | None = None  # spatial explicit
    omega: tuple[float, ...] | None = None

    def state(self, model: ModelState, u0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rod = model.rod
        if is_spatial(rod):
            return self._spatial(model, u0)
        N, theta0 = rod.N, rod.base[2]
        rate = np.zeros(N) if self.theta_dot is None else np.asarray(self.theta_dot, float)
        if self.kind == "straight":
            return np.full(N, theta0), np.zeros(N)
        if self.kind == "arc":
            return theta0 + self.tip_angle * np.arange(N) / max(N - 1, 1), rate
        if self.kind == "explicit":
            return np.asarray(self.theta, float), rate
        if is_tendon(rod):  # the equilibrium under the first row's tensions
            return initial_equilibrium(model, u0), np.zeros(N)
        from ..analysis import static_equilibrium

        return static_equilibrium(rod, u=model.gain * u0 + model.offset), np.zeros(N)

    def _spatial(self, model: ModelState, u0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        from ..spatial.model import arc_state, straight_state

        rod = getattr(model.rod, "rod", model.rod)  # a tendon robot's SpatialRod
        if self.kind == "straight":
            return straight_state(rod)
        if self.kind == "arc":
            return arc_state(rod, rod.base_normal if self.axis is None else self.axis, self.tip_angle)
        if self.kind == "explicit":
            om = np.zeros((rod.N, 3)) if self.omega is None else np.asarray(self.omega, float).reshape(rod.N, 3)
            return np.asarray(self.quat, float).reshape(rod.N, 4), om
        if is_tendon(model.rod):  # the equilibrium under the first row's tensions
            return initial_equilibrium(model, u0), np.zeros((rod.N, 3))
        from ..spatial.statics import static_equilibrium

        eq = static_equilibrium(rod, u=model.gain * u0 + model.offset)
        if not eq.converged:
            raise ParameterError(f"--initial from-data: no static equilibrium of the model under the first torque "
                                 f"row (the Newton continuation reached {eq.load:.0%} of the load)")
        return eq.q, np.zeros((rod.N, 3))

    def finer(self, factor: int) -> "InitialState":
        """The same initial shape on a rod of ``factor`` N links: explicit angles, quaternions and rates
        of each link repeated ``factor`` times (the same polyline; rodrun.fit.bias)."""
        def rep(v, width):
            return None if v is None else tuple(np.repeat(np.asarray(v, float).reshape(-1, width), factor, axis=0).ravel())

        return InitialState(self.kind, tip_angle=self.tip_angle, theta=rep(self.theta, 1),
                            theta_dot=rep(self.theta_dot, 1), axis=self.axis, quat=rep(self.quat, 4),
                            omega=rep(self.omega, 3))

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


class SpatialMethod:
    """A spatial rod's integrator by name (rodrun.spatial.integrate: ros2, euler), as the fit steps it."""

    def __init__(self, name: str) -> None:
        from ..spatial.integrate import METHODS

        if name not in METHODS:
            raise ParameterError(f"sim.method: unknown integrator {name!r} for a spatial rod (known: "
                                 f"{', '.join(METHODS)})")
        self.name = name

    def run(self, rod, q, om, dt: float, duration: float, substeps: int, u: np.ndarray):
        """rodrun.spatial.integrate.integrate_fixed from (q, om) with u held: the state at the end."""
        from ..spatial.integrate import integrate_fixed as spatial_fixed

        _, qs, oms = spatial_fixed(rod, q, om, dt, duration, self.name, u=u, substeps=substeps)
        return qs[-1], oms[-1]


def integrator_for(rod, method: str):
    """The integrator the fit steps ``rod`` with: rodrun.integrate's (planar), a SpatialMethod, or a tendon
    robot's TickLoop (the sim's open loop, rodrun.fit.tendon)."""
    if is_tendon(rod):
        if method not in ("ros2", "euler"):
            raise ParameterError(f"sim.method: a tendon rod is fitted with the sim's plant step (ros2 or euler), "
                                 f"got {method!r}")
        return TickLoop(method, DIVERGENCE_BOUND, CHUNK_STEPS)
    return SpatialMethod(method) if is_spatial(rod) else get_integrator(method)


def _steps(integrator, rod, x, v, dt: float, duration: float, substeps: int, u: np.ndarray):
    """integrate_fixed(dt, duration, substeps) with u held, one compiled call: the state at the end (the
    planar fixed-step loop, or the spatial library's)."""
    if isinstance(integrator, SpatialMethod):
        return integrator.run(rod, x, v, dt, duration, substeps, u)
    if substeps == 1 and duration == dt:  # one step: begin/advance is the cheaper call (the same arithmetic)
        return integrator.begin(rod, x, v, dt).advance(u)
    _, xs, vs = integrate_fixed(integrator, rod, x, v, dt, duration, u=u, substeps=substeps)
    return xs[-1], vs[-1]


def simulate_markers(model: ModelState, integrator, theta0: np.ndarray, theta_dot0: np.ndarray, t: np.ndarray,
                     u: np.ndarray, markers: Sequence[Marker], dt: float,
                     counter: SimCounter | None = None, stop=None) -> tuple[np.ndarray, float | None]:
    """Open-loop marker trajectories (T, k, d) m at the data times t (T,) s, torques u (T, m) ZOH.

    The state (theta0, theta_dot0) is a planar rod's link angles and rates (N,), or a spatial rod's
    quaternions (N, 4) and body rates (N, 3) (``integrator`` from :func:`integrator_for`: the spatial
    library's rodrun.spatial.integrate.integrate_fixed, the arithmetic of the sim's plant).
    Returns (positions, t_diverged): t_diverged is None, or the data time at which the state
    was found outside |rates| <= DIVERGENCE_BOUND (checked every 16 samples and at the end)
    or a solve failed; from the last good sample on the markers are held. ``stop()`` is asked
    every 16 samples and between chunks of CHUNK_STEPS steps: True raises Interrupted.
    """
    rod = model.rod
    u_applied = np.ascontiguousarray(u * model.gain[None, :] + model.offset[None, :])
    n_sub = step_counts(t, dt)
    for mk in markers:  # a marker off the model fails before the simulation
        mk.position_on(rod)
    if isinstance(integrator, TickLoop):  # a tendon robot: the sim's open loop over the whole record
        states, diverged = integrator.simulate(model, theta0, theta_dot0, t, u, dt, counter, stop)
        positions = spatial_marker_positions if is_spatial(rod) else marker_positions
        return positions(rod, states, markers) + model.marker_offset, diverged

    T = len(t)
    th, om = np.asarray(theta0, float), np.asarray(theta_dot0, float)
    states = np.empty((T,) + th.shape)
    states[0] = th
    diverged = None
    i = held = 0
    spans = np.diff(t)
    with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
        try:
            for i in range(T - 1):
                if n_sub[i] <= CHUNK_STEPS:  # the interval's steps in one compiled call
                    th, om = _steps(integrator, rod, th, om, spans[i], spans[i], int(n_sub[i]), u_applied[i])
                else:  # a long interval: chunks of steps h = span / n, asking stop() in between
                    h, left = spans[i] / n_sub[i], int(n_sub[i])
                    while left:
                        k = min(left, CHUNK_STEPS)
                        th, om = _steps(integrator, rod, th, om, h, k * h, 1, u_applied[i])
                        left -= k
                        if stop is not None and stop():
                            raise Interrupted("the fit was stopped")
                        if not np.abs(om).max() <= DIVERGENCE_BOUND:
                            break
                states[i + 1] = th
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
        states[held + 1:] = states[held]
    positions = spatial_marker_positions if is_spatial(rod) else marker_positions
    out = positions(rod, states, markers) + model.marker_offset
    if counter is not None:
        counter.simulations += 1
        last = i + 1 if diverged is None else i
        counter.simulated_seconds += float(t[last] - t[0])
        counter.steps += int(n_sub[:last].sum())
    return out, diverged


def _on_polyline(px: np.ndarray, markers: Sequence[Marker], rod) -> np.ndarray:
    """(T, k, d): the markers on the polylines of the nodes px (T, N+1, d) (linear between nodes)."""
    places = [mk.position_on(rod) for mk in markers]
    lo = np.array([p[0] for p in places], dtype=int)
    w = np.array([p[1] for p in places])[None, :, None]
    return px[:, lo] + w * (px[:, lo + 1] - px[:, lo])


def marker_positions(rod: RodParams, thetas: np.ndarray, markers: Sequence[Marker]) -> np.ndarray:
    """(T, k, 2) m: the markers on the rod's polyline for link angles thetas (T, N) (eq. 6:
    p_i = p_0 + h sum_{j <= i} (cos, sin) theta_j, all samples at once)."""
    T = len(thetas)
    px = np.concatenate([np.full((T, 1), rod.base[0]), rod.base[0] + rod.h * np.cumsum(np.cos(thetas), axis=1)], 1)
    py = np.concatenate([np.full((T, 1), rod.base[1]), rod.base[1] + rod.h * np.cumsum(np.sin(thetas), axis=1)], 1)
    return _on_polyline(np.stack([px, py], axis=2), markers, rod)


def spatial_marker_positions(rod, qs: np.ndarray, markers: Sequence[Marker]) -> np.ndarray:
    """(T, k, 3) m: the markers on a spatial rod's polyline for link quaternions qs (T, N, 4): p_0 the base,
    p_i = p_{i-1} + h d3_i (rodrun.spatial.model.node_positions, all samples at once)."""
    w, x, y, z = (qs[..., i] for i in range(4))
    # (T, N, 3): the links' tangents d3, the third column of rodrun.spatial.model.quat_matrix (its expressions)
    d3 = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=-1)
    p0 = np.asarray(rod.base_position, float)
    px = np.concatenate([np.broadcast_to(p0, (len(qs), 1, 3)), p0 + rod.h * np.cumsum(d3, axis=1)], axis=1)
    return _on_polyline(px, markers, rod)


def open_loop_data(rod, profile, t: np.ndarray, markers: Sequence[Marker], *, method: str = "ros2",
                   dt: float = 1e-4, initial: InitialState = InitialState("straight"), noise: float = 0.0,
                   rng: np.random.Generator | None = None, source: str = "synthetic") -> MeasuredData:
    """Synthetic measurements: the rod (planar or spatial) driven open-loop by ``profile`` (a rodrun.profiles torque
    profile, sampled at the data times t (T,) s and held over each interval), markers read at t,
    plus Gaussian noise of std ``noise`` (m) per coordinate."""
    t = np.asarray(t, float)
    u = profile.resolve(rod.m).sample(t)
    model = ModelState(rod, np.ones(rod.m), np.zeros(rod.m))
    th0, om0 = initial.state(model, u[0])
    pos, div = simulate_markers(model, integrator_for(rod, method), th0, om0, t, u, markers, dt)
    if div is not None:
        raise ParameterError(f"open_loop_data: the rod's simulation diverges at t = {div:.6g} s")
    if noise:
        pos = pos + noise * (rng if rng is not None else np.random.default_rng()).standard_normal(pos.shape)
    return MeasuredData(source=source, t=t, u=u, markers=tuple(markers), positions=pos,
                        measured=np.ones(len(t), dtype=bool))
