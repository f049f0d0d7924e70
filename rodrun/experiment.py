"""One experiment, described once: the YAML schema, the JSON Schema, the docs and the library input.

Every class here is a frozen, validated pydantic model (``extra="forbid"``): the
same object is what a YAML spec validates into (``rodrun.spec.load_spec``), what
``--set`` paths walk, what ``rodrun schema`` prints, and what
``rodrun.sim.simulate`` takes. Outer loops live with their laws in
``rodrun.control`` and references with their r(t) in ``rodrun.references``;
this module collects them into tagged unions (the ``kind`` field).

Defaults are written once: the rod's in :class:`rodrun.model.RodParams`
(paper Table I), the gains here (Table II) and the reference in
``rodrun.references``. The default :class:`Experiment` *is* the paper's circle
task with an exact plant; ``configs/circle.yaml`` adds the 10 % mismatch.

Derived values (plant = model x scale, placements mapped to link/node numbers,
control sub-steps, the reference with its ramp-in, initial states) are computed
once, when an Experiment is built, by :func:`resolve`; every cross-field check
runs there too, before anything is written. ``Experiment.resolved`` holds the
result, and ``rodrun validate`` prints it. Units are SI, angles in radians;
links 1..N and nodes 0..N as in the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field as dc_field, fields as dc_fields
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Discriminator, Field, PrivateAttr, Strict, Tag, field_validator, model_validator

from . import profiles as _profiles
from . import references as _refs
from . import tendon_spec as _tendons
from .channels import DEFAULT_LOG_COMPRESSION, LOG_COMPRESSIONS
from .control import OUTER_LOOPS, SlidingMode
from .errors import ParameterError, SpecError
from .model import RodParams
from .schema_walk import tag_of
from .initial import initial_state, spatial_initial_state  # noqa: F401 - re-exported (rodrun.fit)
from .placement import PLACEMENT_HELP, place  # noqa: F401 - re-exported (rodrun.experiment.place)
from .spatial.spec import Load, SpatialModel, load_arrays

Int = Annotated[int, Strict()]  # rejects booleans and strings ("20")
Float = Annotated[float, Strict()]  # accepts integers, rejects booleans and strings
Vec2 = tuple[Float, Float]

#: A place on the rod: 'tip', 'mid', an arc-length fraction written with a decimal point
#: (0.5, 1.0), or an integer link/node number. Mapped by :func:`place` (ties toward the tip).
Placement = Union[Literal["tip", "mid"], Int, Float]


def _rod_default(name: str) -> Any:
    """The paper's value of a rod constant: RodParams' default, the one place it is written."""
    return next(f.default for f in dc_fields(RodParams) if f.name == name)


class Section(BaseModel):
    """Base of every spec section: frozen, unknown fields rejected, no inf/nan."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def tagged(default: str, field: str = "kind") -> Discriminator:
    """Discriminator reading `field` from a mapping or an object; `default` when absent."""

    def tag(value: Any) -> str:
        if isinstance(value, dict):
            return value.get(field, default)
        return getattr(value, field, default)

    return Discriminator(tag)


def union_of(classes, default: str, field: str = "kind"):
    """A tagged union type over `classes`, each tagged by its `field` default."""
    members = tuple(Annotated[c, Tag(tag_of(c, field))] for c in classes)
    return Annotated[Union[members], tagged(default, field)]  # type: ignore[valid-type]




# --------------------------------------------------------------------- rod
class Base(Section):
    """Clamped base pose of the rod (node 0 and theta_0)."""

    x: Float = Field(_rod_default("base")[0], description="Base x position, m.")
    y: Float = Field(_rod_default("base")[1], description="Base y position, m.")
    theta: Float = Field(_rod_default("base")[2], description="Base tangent angle theta_0, rad (pi/2: rod along +y).")

    def pose(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.theta)


class Rod(Section):
    """A discrete Kirchhoff rod (paper Table I). Defaults are the paper's prototype."""

    # excluded from dumps: a planar spec's resolved YAML (and its hash) reads as before the spatial rod
    kind: Literal["planar"] = Field("planar", exclude=True, description="Rod kind: planar (this) or spatial.")
    EI: Float = Field(_rod_default("EI"), gt=0, description="Bending stiffness, N m^2.")
    BI: Float = Field(_rod_default("BI"), ge=0, description="Kelvin-Voigt bending damping (eq. 3), N m^2 s.")
    rhoA: Float = Field(_rod_default("rhoA"), gt=0, description="Mass per unit length, kg/m.")
    rhoI: Float = Field(_rod_default("rhoI"), ge=0, description="Rotary inertia per unit length, kg m (0 is allowed, sec. IV).")
    L: Float = Field(_rod_default("L"), gt=0, description="Rod length, m.")
    N: Int = Field(_rod_default("N"), ge=1, le=100_000, description="Number of links (nodes 0..N).")
    base: Base = Field(default_factory=Base, description="Clamped base pose.")
    actuators: tuple[Placement, ...] = Field(
        ("tip", "mid"), min_length=1, max_length=64,
        description=f"Links receiving the point moments u (matrix B, eq. 11), tau_1 first: {PLACEMENT_HELP}.",
    )
    gravity: Vec2 = Field(_rod_default("gravity"), description="In-plane gravitational acceleration (gx, gy), m/s^2.")
    tendons: tuple[_tendons.TendonEntry, ...] = Field((), max_length=64, description=_tendons.TENDONS_HELP)


AnyRod = union_of((Rod, SpatialModel), "planar")


class Scale(Section):
    """Multiplicative plant/model mismatch (the paper: density x1.1, stiffness and damping x0.9)."""

    density: Float = Field(1.0, gt=0, description="Factor on rhoA and rhoI (spatial: and rhoJ), dimensionless.")
    stiffness: Float = Field(1.0, gt=0, description="Factor on EI (spatial: and GJ), dimensionless.")
    damping: Float = Field(1.0, ge=0, description="Factor on BI (spatial: and BJ), dimensionless.")


# ----------------------------------------------------------- initial states
class Straight(Section):
    """theta_i = theta_0 for all links, at rest."""

    shape: Literal["straight"] = Field("straight", description="Initial shape.")


class Arc(Section):
    """Constant-curvature arc: theta_i - theta_0 = tip_angle (i - 1)/(N - 1); spatial rods: link i turned by
    tip_angle (i - 1)/(N - 1) about a world axis, at rest."""

    shape: Literal["arc"] = Field("arc", description="Initial shape.")
    tip_angle: Float = Field(0.3, description="Angle of the last link relative to theta_0 (the base frame), rad.")
    theta_dot: tuple[Float, ...] | None = Field(None, description="Initial link rates (N,), rad/s; null = at rest "
                                                "(planar rods only).")
    axis: tuple[Float, Float, Float] | None = Field(None, description="Spatial rods: the world axis the arc bends "
                                                    "about; null: the base's d1. Planar rods: null (about +z).")


class Explicit(Section):
    """Explicit link angles and rates (planar), or link quaternions and body angular velocities (spatial)."""

    shape: Literal["explicit"] = Field("explicit", description="Initial shape.")
    theta: tuple[Float, ...] | None = Field(None, description="Planar: link angles theta_1..theta_N (N,), rad.")
    theta_dot: tuple[Float, ...] | None = Field(None, description="Planar: link rates (N,), rad/s; null = at rest.")
    quat: tuple[Float, ...] | None = Field(None, description="Spatial: link orientations, unit quaternions (w, x, y, "
                                           "z) body to world, 4 per link (4N,); normalized.")
    omega: tuple[Float, ...] | None = Field(None, description="Spatial: body angular velocities, 3 per link (3N,), "
                                            "rad/s; null = at rest.")


INITIAL_SHAPES = (Straight, Arc, Explicit)
Initial = union_of(INITIAL_SHAPES, "straight", "shape")


class Plant(Section):
    """The simulated robot: the model rod with these changes.

    Scale factors multiply the model's values; any rod field may instead be set
    outright (then its scale factor must stay 1, so the two never silently mix).
    Placements given as 'tip', 'mid' or a fraction mean the same place on any N;
    with actuators null the plant's sit where the model's do (same arc-length fraction).
    """

    scale: Scale = Field(default_factory=Scale, description="Multiplicative mismatch against the model.")
    EI: Float | None = Field(None, gt=0, description="Bending stiffness outright, N m^2; null = model.EI x scale.stiffness.")
    BI: Float | None = Field(None, ge=0, description="Bending damping outright, N m^2 s; null = model.BI x scale.damping.")
    rhoA: Float | None = Field(None, gt=0, description="Mass per length outright, kg/m; null = model.rhoA x scale.density.")
    rhoI: Float | None = Field(None, ge=0, description="Rotary inertia per length outright, kg m; null = model.rhoI x scale.density.")
    GJ: Float | None = Field(None, gt=0, description="Spatial rods: torsional stiffness outright, N m^2; "
                             "null = model GJ x scale.stiffness.")
    BJ: Float | None = Field(None, ge=0, description="Spatial rods: torsional damping outright, N m^2 s; "
                             "null = model BJ x scale.damping.")
    rhoJ: Float | None = Field(None, gt=0, description="Spatial rods: rotary inertia per length about d3 outright, "
                               "kg m; null = model rhoJ x scale.density.")
    L: Float | None = Field(None, gt=0, description="Length outright, m; null = model.L.")
    N: Int | None = Field(None, ge=1, le=100_000, description="Number of links; null = model.N.")
    base: Base | None = Field(None, description="Base pose; null = model.base.")
    actuators: tuple[Placement, ...] | None = Field(
        None, min_length=1, max_length=64,
        description=f"Actuated plant links ({PLACEMENT_HELP}); null = the model's, at the same arc-length fractions.",
    )
    gravity: Vec2 | None = Field(None, description="Gravity (gx, gy), m/s^2; null = model.gravity.")
    tendons: tuple[_tendons.TendonEntry, ...] | None = Field(
        None, max_length=64, description="The plant's tendons (as many as the model's); null = the model's, at the "
        "same arc-length fractions.")
    initial: Initial = Field(default_factory=Straight, description="Plant initial state (the paper: straight, at rest).")


class Observer(Section):
    """Force-based observer, eq. (16): a model copy pulled toward the sensed nodes."""

    Lp: Float = Field(0.5, ge=0, description="Virtual spring gain L_p, N/m (Table II).")
    Ld: Float = Field(0.1, ge=0, description="Virtual damper gain L_d, N s/m (Table II).")
    sensed_nodes: tuple[Placement, ...] = Field(
        ("tip",), min_length=1, max_length=100_000,
        description=f"Sensed model nodes ({PLACEMENT_HELP}); the paper: the tip only.",
    )
    initial: Initial = Field(default_factory=lambda: Arc(tip_angle=0.3),
                             description="Observer initial state (differs from the plant's).")


# -------------------------------------------------------------- controller
OutputKind = Literal["tip_position", "node_position", "tip_pose"]


class Output(Section):
    """Controlled output y = C q. A bare string is accepted as the kind."""

    kind: OutputKind = Field(
        "tip_position", description="tip_position (m = 2), node_position (m = 2, needs node), tip_pose (x, y, tip angle; m = 3)."
    )
    node: Placement | None = Field(None, description=f"Model node for node_position ({PLACEMENT_HELP}); null otherwise.")

    @property
    def m(self) -> int:
        """Number of output components."""
        return 3 if self.kind == "tip_pose" else 2

    def node_on(self, N: int) -> int:
        """The output's node number (1..N) on a rod of N links."""
        return N if self.kind != "node_position" else place(self.node, N, "controller.output.node")


OuterLoop = union_of(OUTER_LOOPS, "sliding_mode")


class _Actuation(Section):
    """What every controller shares: the output y = C q and how its torques reach the plant."""

    output: Output = Field(default_factory=Output, description="Output y (controlled; logged either way).")
    rate_hz: Float | None = Field(None, gt=0, description="Control rate with zero-order hold, Hz; null = every "
                                  "plant step (continuous-time, as in the paper).")
    torque_limit: Annotated[Float, Field(gt=0)] | tuple[Annotated[Float, Field(gt=0)], ...] | None = Field(
        None, description="Saturation, N m: one value for every actuator or one per actuator (m,); null = unlimited.")
    actuator_lag: Float | None = Field(None, gt=0, description="First-order actuator lag time constant, s; null = none.")

    # the shorthand `output: tip_position` is part of the JSON Schema too (editors accept the configs)
    @field_validator("output", mode="before", json_schema_input_type=Union[Output, OutputKind])
    @classmethod
    def _output_from_string(cls, value: Any) -> Any:
        return {"kind": value} if isinstance(value, str) else value


class Controller(_Actuation):
    """IO feedback linearization (eqs. 12-13) with an outer loop (eq. 14 or 15)."""

    kind: Literal["task_space"] = Field("task_space", description="Controller: task_space (the paper's closed loop) "
                                        "or open_loop (torque profiles, no feedback).")
    beta: Float = Field(0.1, ge=0, description="Damping beta of the pseudo-inverse, eq. (13), dimensionless (Table II).")
    outer: OuterLoop = Field(default_factory=SlidingMode, description="Outer loop: sliding_mode (eq. 15) or pd (eq. 14).")
    linearization: Literal["consistent", "instantaneous"] = Field("consistent", description="ydd0, J from the "
                                                                  "integrator's implicit step (consistent) or eq. (12) as is (instantaneous, the paper).")


TorqueProfile = union_of(tuple(_profiles.PROFILES.values()), "constant")


class OpenLoop(_Actuation):
    """Open-loop torques u(t) from profiles (identification experiments): no reference needed, no
    outer loop or linearization; the observer still runs (how well sparse sensing rebuilds the state)."""

    kind: Literal["open_loop"] = Field("open_loop", description="Controller.")
    torque: TorqueProfile | tuple[TorqueProfile, ...] = Field(
        description="One profile for all actuators (per-actuator values inside it), or a list: one profile per "
                    "actuator, tau_1 first. Kinds: " + ", ".join(_profiles.PROFILES) + ".")


CONTROLLERS = (Controller, OpenLoop)
AnyController = union_of(CONTROLLERS, "task_space")


class Sensors(Section):
    """Position/velocity sensors on the plant at the sensed nodes' arc-lengths."""

    position_noise: Float = Field(0.0, ge=0, description="Position noise std per channel, m.")
    velocity_noise: Float = Field(0.0, ge=0, description="Velocity noise std per channel, m/s.")
    rate_hz: Float | None = Field(None, gt=0, description="Sample-and-hold rate, Hz; null = every control tick.")


class Disturbance(Section):
    """A constant force on one plant node over [t_start, t_end)."""

    node: Placement = Field(description=f"Plant node ({PLACEMENT_HELP}, plant numbering).")
    force: tuple[Float, ...] = Field(min_length=2, max_length=3, description="Force, N: (fx, fy) planar, "
                                     "(fx, fy, fz) spatial; world frame.")
    moment: Float | tuple[Float, Float, Float] | None = Field(None, description="Moment on the link ending at the "
                                                              "node, N m: a scalar (about +z) planar, (mx, my, mz) "
                                                              "spatial; world frame; null = none.")
    t_start: Float = Field(0.0, ge=0, description="Start time, s.")
    t_end: Float = Field(description="End time (exclusive), s; after t_start.")

    @model_validator(mode="after")
    def _ordered(self) -> "Disturbance":
        if not self.t_end > self.t_start:
            raise ValueError(f"t_end {self.t_end} s must be after t_start = {self.t_start} s")
        return self


import contextvars as _contextvars  # noqa: E402

from . import references_spatial as _refs3  # noqa: E402

#: the rod kind of the Experiment being validated (set by its before-validator): selects the planar or the
#: spatial reference classes for the same ``kind`` names
_ROD_KIND: _contextvars.ContextVar[str] = _contextvars.ContextVar("rodrun_rod_kind", default="planar")
_SPATIAL_REFS = tuple(_refs3.SPATIAL_REFERENCES.values())


def _reference_tag(value: Any) -> str:
    if isinstance(value, dict):
        kind = value.get("kind", "circle")
        return f"spatial:{kind}" if _ROD_KIND.get() == "spatial" else kind
    kind = getattr(value, "kind", "circle")
    return f"spatial:{kind}" if isinstance(value, _SPATIAL_REFS) else kind


Reference = Annotated[Union[tuple(  # type: ignore[misc]
    [Annotated[c, Tag(tag_of(c, "kind"))] for c in _refs.REFERENCES.values()]
    + [Annotated[c, Tag("spatial:" + tag_of(c, "kind"))] for c in _SPATIAL_REFS])], Discriminator(_reference_tag)]


# ------------------------------------------------------------ run settings
class Sim(Section):
    """Time integration of the plant."""

    duration: Float = Field(2.0, gt=0, description="Simulated time, s (a whole number of steps dt).")
    dt: Float = Field(1.0e-4, gt=0, description="Plant step, s.")
    method: str = Field("ros2", description="Integrator (rodrun.integrate.METHODS): ros2 (Rosenbrock-W, 2nd order, "
                        "default; euler for displacement-driven tendons), euler (linearly implicit, 1st order), radau (scipy's adaptive Radau IIA at tight "
                        "tolerances: a slow reference for validation).")
    divergence_bound: Float = Field(
        1.0e5, gt=0, description="|theta_dot| beyond which the run counts as diverged, rad/s "
        "(the transient from the straight, singular start reaches ~1.5e3).")


class Metrics(Section):
    """Which part of the run the tracking metrics cover."""

    window: tuple[Annotated[Float, Field(ge=0)], Float | None] = Field(
        (0.3, None), description="Metrics time window [start, end], s; end null = end of the run (default: after the transient)."
    )
    settle_threshold: Float = Field(
        1e-3, gt=0, description="Position error norm below which the output counts as settled (settle_time), m.")

    @field_validator("window")
    @classmethod
    def _ordered(cls, window: tuple) -> tuple:
        if window[1] is not None and not window[1] > window[0]:
            raise ValueError(f"end {window[1]} s must be after start {window[0]} s")
        return window


class Log(Section):
    """MCAP logging."""

    every: Int = Field(1, ge=1, description="Record every k-th control tick, dimensionless.")
    compression: Literal[LOG_COMPRESSIONS] = Field(
        DEFAULT_LOG_COMPRESSION, description="Chunk compression of run.mcap: none (default: the logged float64 "
        "states are near incompressible, zstd saves 10-20 % of the file for ~40 % more CPU per tick), zstd "
        "(level -1) or lz4. Any MCAP reader reads all three.")


class Rerun(Section):
    """Rerun streaming/replay."""

    fps: Float = Field(60.0, gt=0, le=1000, description="Frame rate of the visual stream, 1/s.")


# ------------------------------------------------------------ derived values
@dataclass(frozen=True)
class Resolved:
    """Everything derived from an Experiment, computed once by :func:`resolve` (arrays 0-based
    where said; link/node *numbers* 1-based as in the paper)."""

    model: RodParams  # the rod the controller and observer believe in
    plant: RodParams  # the simulated robot
    sensed_model: tuple[int, ...] = None  # model node numbers 1..Nm
    sensed_plant: tuple[int, ...] = None  # the same arc-length on the plant, 1..Np
    output_node_model: int = None  # 1..Nm
    output_node_plant: int = None  # 1..Np
    disturbance_nodes: tuple[int, ...] = None  # plant node numbers 1..Np, one per disturbance
    torque_limit: tuple[float, ...] | None = None  # N m, one per actuator (m,)
    n_steps: int = None  # plant steps in the run
    substeps: int = None  # plant steps per control tick
    control_dt: float = None  # s
    n_ticks: int = None  # control ticks in the run
    sensor_every: int = None  # control ticks per sensor sample
    reference: Any = None  # the r(t) the loop tracks (a rodrun.references object, RampIn-wrapped if asked); None: none
    torque_profile: Any = None  # open_loop: the u(t) profile for the model's m actuators (rodrun.profiles); else None
    plant_theta0: tuple[float, ...] = None  # (Np,) rad
    plant_theta_dot0: tuple[float, ...] = None  # (Np,) rad/s
    observer_theta0: tuple[float, ...] = None  # (Nm,) rad
    observer_theta_dot0: tuple[float, ...] = None  # (Nm,) rad/s
    warnings: tuple[str, ...] = ()
    tendons_model: Any = None  # rodrun.tendons.Routing of model.tendons, or None: point moments
    tendons_plant: Any = None  # the plant's (plant.tendons, else the model's at the same fractions)

    @property
    def drive_model(self):
        """The model's rodrun.tendons.DisplacementDrive (inputs: pulls, m), or None (tensions or moments)."""
        return _tendons.routing_drive(self.model, self.tendons_model)

    @property
    def drive_plant(self):
        """The plant's DisplacementDrive, or None."""
        return _tendons.routing_drive(self.plant, self.tendons_plant)
    # the spec's loads on the plant: (f_ext (Np, d) N on nodes 1..Np, l_ext (Np,) | (Np, 3) N m); arrays, not compared
    loads: Any = dc_field(default=None, compare=False)
    constants: Any = None  # spatial rods: {"model": ..., "plant": ...} resolved constants (SpatialModel.derived)
    rods_only: bool = False  # resolved for statics/modes: the controller, observer and time grid were not checked

    @property
    def m(self) -> int:
        """Number of inputs: the tendons when the rod has them, else the point moments."""
        return self.model.m if self.tendons_model is None else self.tendons_model.m

    def summary(self) -> dict[str, Any]:
        """The derived values as plain data (rodrun validate prints them)."""
        if self.constants is not None:  # a spatial rod: its constants, incl. those derived from model.section
            acts = ([[k, list(ax)] for k, ax in self.model.actuators] if self.tendons_model is None else "the tendons")
            out = {**self.constants, "model.actuators": acts, "loads (plant node, force, moment)": _load_rows(self.loads)}
            out.update({f"{rod}.tendons": _tendons.routing_summary(getattr(self, f"tendons_{rod}"), getattr(self, rod))
                        for rod in ("model", "plant") if getattr(self, f"tendons_{rod}") is not None})
            if not self.rods_only:  # the closed loop's derived values, as for a planar rod
                out.update({f.name: getattr(self, f.name) for f in dc_fields(self) if f.name not in _NOT_SHOWN})
            return _plain(out)
        out = {"plant": {f.name: getattr(self.plant, f.name) for f in dc_fields(RodParams)},
               "model.actuators": self.model.actuators if self.tendons_model is None else "the tendons"}
        if self.tendons_model is not None:  # the point-moment links do not act
            out["plant"]["actuators"] = "the tendons"
        out.update({f.name: getattr(self, f.name) for f in dc_fields(self) if f.name not in _NOT_SHOWN})
        if self.loads is not None and _load_rows(self.loads):
            out["loads (plant node, force, moment)"] = _load_rows(self.loads)
        for rod in ("model", "plant"):
            routing = getattr(self, f"tendons_{rod}")
            if routing is not None:  # the routing per link: each tendon's points and offsets
                out[f"{rod}.tendons"] = _tendons.routing_summary(routing, getattr(self, rod))
        return _plain(out)


_NOT_SHOWN = ("model", "plant", "loads", "constants", "rods_only", "reference", "torque_profile", "plant_theta0",
              "plant_theta_dot0", "observer_theta0", "observer_theta_dot0", "tendons_model", "tendons_plant")


def _load_rows(loads) -> list:
    """The nonzero rows of (f_ext, l_ext) as [node 1..N, force, moment]."""
    f, lm = loads
    return [[k + 1, f[k], lm[k]] for k in range(len(f)) if np.any(f[k] != 0) or np.any(lm[k] != 0)]


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (tuple, list, np.ndarray)):
        return [_plain(v) for v in value]
    return value.item() if isinstance(value, np.generic) else value


class Experiment(Section):
    """One closed-loop experiment. Model, observer, controller and reference defaults are the
    paper's circle task (Tables I, II); the plant defaults to the model itself (no mismatch)."""

    name: str = Field(
        "run", pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", max_length=200,
        description="Run name (directory under runs/); default: the spec file's stem.",
    )
    seed: Int = Field(0, ge=0, description="Seed of numpy.random.Generator (sensor noise).")
    model: AnyRod = Field(default_factory=Rod, description="The rod the controller and observer believe in (Table I); "
                          "kind planar (default) or spatial.")
    plant: Plant = Field(default_factory=Plant, description="The simulated robot: the model with these changes.")
    observer: Observer = Field(default_factory=Observer, description="Observer, eq. (16).")
    controller: AnyController = Field(default_factory=Controller, description="Controller: the task-space loop, "
                                      "eqs. (12)-(15), or open-loop torques.")
    sensors: Sensors = Field(default_factory=Sensors, description="Sensors: noise and rate.")
    disturbances: tuple[Disturbance, ...] = Field((), max_length=1000, description="External forces on plant nodes.")
    loads: tuple[Load, ...] = Field((), max_length=1000, description="Static dead loads on the plant, world frame, "
                                    "throughout (rodrun statics and rodrun sim apply them).")
    reference: Reference | None = Field(default_factory=_refs.Circle, description="Reference trajectory of the output; "
                                        "null = none (open-loop runs only; their default).")
    sim: Sim = Field(default_factory=Sim, description="Time integration.")
    metrics: Metrics = Field(default_factory=Metrics, description="Metrics window.")
    log: Log = Field(default_factory=Log, description="Logging.")
    rerun: Rerun = Field(default_factory=Rerun, description="Rerun viewer.")

    _resolved: Resolved = PrivateAttr()

    @model_validator(mode="before")
    @classmethod
    def _open_loop_has_no_default_reference(cls, data: Any) -> Any:
        m = data.get("model") if isinstance(data, dict) else None
        tendons = m.get("tendons") if isinstance(m, dict) else getattr(m, "tendons", None)
        has_tendons = bool(tendons)
        spatial = (m.get("kind") if isinstance(m, dict) else getattr(m, "kind", None)) == "spatial"
        _ROD_KIND.set("spatial" if spatial else "planar")
        if spatial and "controller" in data and "reference" not in data:  # issue 21's circle, not the planar one
            data = {**data, "reference": {"kind": "circle"}}
        if (has_tendons or spatial) and "controller" not in data:  # CLARIFICATIONS: tendon rods default to zero inputs
            data = {**data, "controller": {"kind": "open_loop", "torque": {"kind": "constant", "level": [0.0]}}}
        if _tendons.displacement_driven(tendons):
            s = data.get("sim")  # the drive's stiffness is implicit in the Euler step only: its default there
            if s is None or (isinstance(s, dict) and "method" not in s):
                data = {**data, "sim": {**(s or {}), "method": "euler"}}
        c = data.get("controller") if isinstance(data, dict) else None
        kind = c.get("kind") if isinstance(c, dict) else getattr(c, "kind", None)
        if kind == "open_loop" and "reference" not in data:
            data = {**data, "reference": None}
        return data

    @field_validator("name", mode="before")
    @classmethod
    def _name_as_text(cls, value: Any) -> Any:
        import datetime

        return value.isoformat() if isinstance(value, (datetime.date, datetime.datetime)) else value

    def model_post_init(self, context: Any) -> None:
        self._resolved = resolve(self, rods_only=bool(isinstance(context, dict) and context.get("rods_only")))

    @property
    def resolved(self) -> Resolved:
        """The derived values (computed once, when the experiment was built)."""
        return self._resolved

    def replace(self, **changes: Any) -> "Experiment":
        """A validated copy with top-level fields changed (for dotted paths: rodrun.spec.load's overrides)."""
        return replace(self, **changes)


def replace(section: Any, **changes: Any) -> Any:
    """A validated copy of an experiment or any of its sections with some fields changed.

    Raises SpecError listing every problem (as loading a spec file does)."""
    from pydantic import ValidationError

    from .schema_walk import format_errors

    try:
        return type(section).model_validate({**dict(section), **changes})
    except ValidationError as err:
        raise SpecError(format_errors(err, type(section))) from None


# --------------------------------------------------------------- resolution
def _same_place(number: int, n_from: int, n_to: int, lowest: int = 1) -> int:
    """The node at the same arc-length fraction on a rod of n_to links (ties toward the tip)."""
    return int(min(max(math.floor(number * n_to / n_from + 0.5), lowest), n_to))


#: steps of one run at most (the step counters are int64): a larger ratio (1e308 s, an infinite one)
#: is refused by name, never carried into an integer conversion; runs below it that cannot fit in
#: memory or on the disk are refused by the resource estimate (rodrun.runner.check_resources)
MAX_STEPS = 10**18


def _steps(period: float, dt: float) -> int | None:
    """period / dt when it is a whole number in [1, MAX_STEPS], else None."""
    steps = period / dt
    if not math.isfinite(steps) or steps > MAX_STEPS:
        return None
    k = round(steps)
    return k if k >= 1 and abs(steps - k) <= 1e-6 * steps else None


class _Errors(list):
    """Collects every cross-field error of one experiment (reported together)."""

    def __call__(self, fn, *args, **kwargs):
        """fn(*args) or None, recording its SpecError/ParameterError."""
        try:
            return fn(*args, **kwargs)
        except (SpecError, ParameterError) as err:
            self.append(str(err))
            return None

    def places(self, values: tuple, N: int, where: str) -> tuple[int, ...] | None:
        """Distinct link/node numbers of placements on a rod of N links, or None (errors recorded)."""
        nums = [self(place, v, N, f"{where}[{i}]") for i, v in enumerate(values)]
        if None in nums:
            return None
        if len(set(nums)) != len(nums):
            self.append(f"{where}: {list(values)} map to the same link/node twice on N = {N}: {nums}")
            return None
        return tuple(nums)

    def rod(self, section: str, **kwargs) -> RodParams | None:
        try:
            return RodParams(**kwargs)
        except ParameterError as err:  # 'N must be ...' -> 'model.N: must be ...'
            head, _, rest = str(err).partition(" ")
            field = head.rstrip(":")
            self.append(f"{section}.{field}: {rest}" if field.isidentifier() else f"{section}: {err}")
            return None


def _plant_rod(err: _Errors, exp: Experiment, model: RodParams) -> RodParams | None:
    p, s, m = exp.plant, exp.plant.scale, exp.model
    for name, factor in (("EI", "stiffness"), ("BI", "damping"), ("rhoA", "density"), ("rhoI", "density")):
        if getattr(p, name) is not None and getattr(s, factor) != 1.0:
            err.append(f"plant.{name}: set outright ({getattr(p, name)}) while plant.scale.{factor} = "
                       f"{getattr(s, factor)}; set plant.scale.{factor} to 1 or drop plant.{name}")
    N = model.N if p.N is None else p.N
    if p.actuators is not None and len(p.actuators) != model.m:
        err.append(f"plant.actuators: {list(p.actuators)} has {len(p.actuators)} links but model.actuators has {model.m}")
        return None
    # null: the model's placements on the plant (words and fractions as such, numbers by arc length)
    acts = p.actuators or tuple(a0 if not isinstance(a0, int) else a / model.N for a, a0 in zip(model.actuators, m.actuators))
    acts = err.places(acts, N, "plant.actuators")
    if acts is None:
        return None
    return err.rod(
        "plant", L=m.L if p.L is None else p.L, N=N, actuators=acts,
        EI=p.EI if p.EI is not None else m.EI * s.stiffness, BI=p.BI if p.BI is not None else m.BI * s.damping,
        rhoA=p.rhoA if p.rhoA is not None else m.rhoA * s.density,
        rhoI=p.rhoI if p.rhoI is not None else m.rhoI * s.density,
        base=model.base if p.base is None else p.base.pose(), gravity=model.gravity if p.gravity is None else p.gravity)


def resolve(exp: Experiment, rods_only: bool = False) -> Resolved:
    """Every derived value and cross-field check of an experiment; SpecError lists all problems.

    rods_only: only the rod sections (model, plant, loads): what rodrun statics and modes read;
    a spatial rod is always resolved so (its closed loop does not exist yet)."""
    from .integrate import METHODS

    if isinstance(exp.model, SpatialModel):
        return _resolve_spatial(exp, rods_only)
    err = _Errors()
    m_, c, sim, out = exp.model, exp.controller, exp.sim, exp.controller.output
    if sim.method not in METHODS:
        err.append(f"sim.method: unknown integrator {sim.method!r} (expected one of: {', '.join(METHODS)})")
    # --- rods
    acts = err.places(m_.actuators, m_.N, "model.actuators")
    model = acts and err.rod("model", EI=m_.EI, BI=m_.BI, rhoA=m_.rhoA, rhoI=m_.rhoI, L=m_.L, N=m_.N,
                             base=m_.base.pose(), actuators=acts, gravity=m_.gravity)
    plant = model and _plant_rod(err, exp, model)
    tend_m, tend_p = (model and plant and _resolve_tendons(err, exp, model, plant)) or (None, None)
    m_in = model and (model.m if tend_m is None else tend_m.m)  # inputs: the tendons when present, else the moments
    for name in ("GJ", "BJ", "rhoJ"):
        if getattr(exp.plant, name) is not None:
            err.append(f"plant.{name}: only a spatial rod (model.kind: spatial) has it, got {getattr(exp.plant, name)}")
    loads = plant and err(load_arrays, exp.loads, plant)
    if rods_only:
        if err:
            raise SpecError("\n".join(err))
        return Resolved(model=model, plant=plant, tendons_model=tend_m, tendons_plant=tend_p, loads=loads,
                        rods_only=True)
    # --- time grid
    n_steps, substeps, control_dt, sensor_every = _time_grid(err, exp)
    err.extend(_tendons.drive_problems(tend_m, exp.controller.kind, exp.sim.method))
    # --- controller and placements
    if out.kind == "node_position" and out.node is None:
        err.append("controller.output.node: node_position needs a node (a model node 1..N, 'tip', 'mid' or a fraction)")
    if out.kind != "node_position" and out.node is not None:
        err.append(f"controller.output.node: only used with kind node_position, not {out.kind}")
    limit = sensed = out_model = out_plant = sensed_plant = profile = None
    if model:
        if tend_m is None and out.m != model.m:
            err.append(f"controller.output: {out.kind} has {out.m} components but model.actuators has "
                       f"{model.m} links (the output and the actuators must be as many)")
        limit = (c.torque_limit,) * m_in if isinstance(c.torque_limit, float) else c.torque_limit
        if limit is not None and tend_m is not None:
            err.append("controller.torque_limit: tendon inputs have their own limits (model.tendons[k].limits)")
        elif limit is not None and len(limit) != model.m:
            err.append(f"controller.torque_limit: needs 1 or {model.m} values (one per actuator), got {list(limit)}")
        if c.kind == "open_loop":
            profile = err(lambda: _profiles.stack(c.torque).resolve(m_in))
        if tend_m is not None and c.kind != "open_loop" and not c.beta > 0:
            err.append(f"controller.beta: must be > 0 with tendon inputs (the bounded allocation), got {c.beta}")
        sensed = err.places(exp.observer.sensed_nodes, model.N, "observer.sensed_nodes")
        if not (out.kind == "node_position" and out.node is None):
            out_model = err(out.node_on, model.N)
    dist_nodes = tuple(err(place, d.node, plant.N, f"disturbances[{i}].node")
                       for i, d in enumerate(exp.disturbances)) if plant else ()
    _disturbance_checks(err, exp, 2)
    if plant and sensed:
        sensed_plant = tuple(_same_place(s, model.N, plant.N) for s in sensed)
    if plant and out_model:
        out_plant = _same_place(out_model, model.N, plant.N)
    # --- initial states and the reference
    warnings: list[str] = []
    th0w0 = plant and err(initial_state, plant, exp.plant.initial, "plant.initial")
    eth0ew0 = model and err(initial_state, model, exp.observer.initial, "observer.initial")
    ref = reference = exp.reference
    if ref is None:
        if c.kind != "open_loop":
            err.append("reference: the task_space controller needs a reference to track, got null")
    elif ref.angle is None and out.m == 3:
        err.append(f"reference.angle: output {out.kind} needs a tip-angle set-point (rad), got null")
    elif ref.angle is not None and out.m == 2:
        err.append(f"reference.angle: only used with output tip_pose, got {ref.angle!r} with {out.kind}")
    elif th0w0 and out_plant:
        if ref.ramp_in is not None:
            from .outputs import OutputMap

            start = OutputMap(plant, out_plant, out.m == 3).value(th0w0[0])
            reference = err(_refs.RampIn, ref, start=tuple(float(v) for v in start), duration=ref.ramp_in)
        if reference is not None and n_steps is not None:
            err(_refs.check_reachable, reference, plant.base[:2], plant.L * out_plant / plant.N, out_plant,
                sim.duration, control_dt)
        distal = [a for a in model.actuators if a > out_model] if tend_m is None else []
        if distal and c.kind != "open_loop":
            warnings.append(f"controller.output: actuator links {distal} lie distal of the output node {out_model}"
                            " (non-collocated: such loops diverged within milliseconds when measured)")
    if err:
        raise SpecError("\n".join(err))
    return Resolved(
        model=model, plant=plant, sensed_model=sensed, sensed_plant=sensed_plant, output_node_model=out_model,
        output_node_plant=out_plant, disturbance_nodes=dist_nodes, torque_limit=limit, n_steps=n_steps,
        substeps=substeps, control_dt=control_dt, n_ticks=n_steps // substeps, sensor_every=sensor_every,
        reference=reference, torque_profile=profile, plant_theta0=tuple(th0w0[0]), plant_theta_dot0=tuple(th0w0[1]),
        observer_theta0=tuple(eth0ew0[0]), observer_theta_dot0=tuple(eth0ew0[1]), warnings=tuple(warnings),
        tendons_model=tend_m, tendons_plant=tend_p, loads=loads)


def _resolve_spatial(exp: Experiment, rods_only: bool = False) -> Resolved:
    """A spatial rod: model and plant SpatialRods (plant = model x plant.scale, values outright, its own N),
    the loads on the plant, and (unless rods_only) the closed-loop sections as in the plane: the output a
    node's position (m = 3), inputs the model's moment actuators, 3D references, spatial initial states."""
    m_, p, s = exp.model, exp.plant, exp.plant.scale
    err = _Errors()
    for name in ("base", "actuators", "gravity"):
        if getattr(p, name) is not None:
            err.append(f"plant.{name}: a spatial plant takes the model's (set model.{name}), got {getattr(p, name)!r}")
    if m_.section is not None:
        err(m_.section.constants)
    model = err(m_.rod)
    if err:
        raise SpecError("\n".join(err))
    c = m_.derived()
    factor = {"EI": "stiffness", "GJ": "stiffness", "BI": "damping", "BJ": "damping", "rhoA": "density",
              "rhoI": "density", "rhoJ": "density"}
    own = {}
    for name, f in factor.items():
        outright, k = getattr(p, name), getattr(s, f)
        if outright is not None and k != 1.0:
            err.append(f"plant.{name}: set outright ({outright}) while plant.scale.{f} = {k}; set plant.scale.{f} "
                       f"to 1 or drop plant.{name}")
        if name == "EI":
            own[name] = (outright, outright) if outright is not None else (c["EI1"] * k, c["EI2"] * k)
        else:
            own[name] = outright if outright is not None else c[name] * k
    if err:
        raise SpecError("\n".join(err))
    plant_model = m_.model_copy(update={**own, "section": None, "L": c["L"] if p.L is None else p.L,
                                        "N": c["N"] if p.N is None else p.N})
    try:
        plant = plant_model.rod()
    except SpecError as e:
        raise SpecError(str(e).replace("model", "plant", 1)) from None
    loads = load_arrays(exp.loads, plant)
    tendons = _resolve_tendons(err, exp, model, plant, spatial=True)
    if err:
        raise SpecError("\n".join(err))
    constants = {"model": c, "plant": plant_model.derived()}
    if rods_only:
        return Resolved(model=model, plant=plant, loads=loads, rods_only=True, constants=constants,
                        tendons_model=tendons[0], tendons_plant=tendons[1])
    return _resolve_spatial_loop(exp, model, plant, loads, constants, tendons)


def _resolve_spatial_loop(exp: Experiment, model, plant, loads, constants, tendons=(None, None)) -> Resolved:
    """The closed-loop sections of a spatial rod (see _resolve_spatial); tendons: (model, plant) routings."""
    err = _Errors()
    c, sim, out = exp.controller, exp.sim, exp.controller.output
    from .integrate import METHODS

    if sim.method not in METHODS:
        err.append(f"sim.method: unknown integrator {sim.method!r} (expected one of: {', '.join(METHODS)})")
    n_steps, substeps, control_dt, sensor_every = _time_grid(err, exp)
    err.extend(_tendons.drive_problems(tendons[0], exp.controller.kind, exp.sim.method))
    m_in = model.m if tendons[0] is None else tendons[0].m  # the tendons are the inputs when present
    if out.kind == "tip_pose":
        err.append("controller.output.kind: tip_pose is planar (a link angle); a spatial output is tip_position or "
                   "node_position (m = 3)")
    if out.kind == "node_position" and out.node is None:
        err.append("controller.output.node: node_position needs a node (a model node 1..N, 'tip', 'mid' or a fraction)")
    if out.kind != "node_position" and out.node is not None:
        err.append(f"controller.output.node: only used with kind node_position, not {out.kind}")
    limit = (c.torque_limit,) * m_in if isinstance(c.torque_limit, float) else c.torque_limit
    if limit is not None and tendons[0] is not None:
        err.append("controller.torque_limit: tendon inputs have their own limits (model.tendons[k].limits)")
    elif limit is not None and len(limit) != m_in:
        err.append(f"controller.torque_limit: needs 1 or {m_in} values (one per input), got {list(limit)}")
    profile = None
    if c.kind == "open_loop":
        profile = err(lambda: _profiles.stack(c.torque).resolve(m_in))
    sensed = err.places(exp.observer.sensed_nodes, model.N, "observer.sensed_nodes")
    out_model = None
    if out.kind != "tip_pose" and not (out.kind == "node_position" and out.node is None):
        out_model = err(out.node_on, model.N)
    dist_nodes = tuple(err(place, d.node, plant.N, f"disturbances[{i}].node") for i, d in enumerate(exp.disturbances))
    _disturbance_checks(err, exp, 3)
    sensed_plant = tuple(_same_place(s_, model.N, plant.N) for s_ in sensed) if sensed else None
    out_plant = _same_place(out_model, model.N, plant.N) if out_model else None
    q0w0 = err(spatial_initial_state, plant, exp.plant.initial, "plant.initial")
    eq0ew0 = err(spatial_initial_state, model, exp.observer.initial, "observer.initial")
    ref = reference = exp.reference
    if ref is None:
        if c.kind != "open_loop":
            err.append("reference: the task_space controller needs a reference to track, got null")
    elif not isinstance(ref, _SPATIAL_REFS):
        err.append(f"reference: a spatial rod needs a 3D reference, got the planar {type(ref).__name__}")
    elif q0w0 and out_plant:
        if ref.ramp_in is not None:
            from .spatial.model import node_positions

            start = node_positions(plant, q0w0[0].reshape(plant.N, 4))[out_plant]
            reference = err(_refs.RampIn, ref, start=tuple(float(v) for v in start), duration=ref.ramp_in)
        if reference is not None and n_steps is not None:
            err(_refs.check_reachable, reference, np.array(plant.base_position), plant.L * out_plant / plant.N,
                out_plant, sim.duration, control_dt)
    if err:
        raise SpecError("\n".join(err))
    return Resolved(
        model=model, plant=plant, sensed_model=sensed, sensed_plant=sensed_plant, output_node_model=out_model,
        output_node_plant=out_plant, disturbance_nodes=dist_nodes, torque_limit=limit, n_steps=n_steps,
        substeps=substeps, control_dt=control_dt, n_ticks=n_steps // substeps, sensor_every=sensor_every,
        reference=reference, torque_profile=profile, plant_theta0=tuple(q0w0[0]), plant_theta_dot0=tuple(q0w0[1]),
        observer_theta0=tuple(eq0ew0[0]), observer_theta_dot0=tuple(eq0ew0[1]), loads=loads, constants=constants,
        tendons_model=tendons[0], tendons_plant=tendons[1])


def _time_grid(err: "_Errors", exp: Experiment) -> tuple:
    """(plant steps, plant steps per control tick, control period, control ticks per sensor sample) of the
    sim, controller.rate_hz and sensors.rate_hz sections (None where invalid: errors recorded)."""
    sim, c = exp.sim, exp.controller
    n_steps = _steps(sim.duration, sim.dt)
    if sim.dt > sim.duration:
        err.append(f"sim.dt: step {sim.dt:g} s is longer than sim.duration = {sim.duration:g} s")
    elif not sim.duration / sim.dt <= MAX_STEPS:
        err.append(f"sim.duration: {sim.duration:g} s is more than {MAX_STEPS:.0e} steps sim.dt = {sim.dt:g} s "
                   "(shorten sim.duration or lengthen sim.dt)")
    elif n_steps is None:
        err.append(f"sim.duration: {sim.duration:g} s is not a whole number of steps sim.dt = {sim.dt:g} s")
    substeps = 1 if c.rate_hz is None else _steps(1.0 / c.rate_hz, sim.dt)
    if substeps is None:
        err.append(f"controller.rate_hz: period 1/{c.rate_hz:g} s is not a whole number of plant steps "
                   f"(sim.dt = {sim.dt:g} s)")
    control_dt = (substeps or 1) * sim.dt
    sensor_every = 1 if exp.sensors.rate_hz is None else _steps(1.0 / exp.sensors.rate_hz, control_dt)
    if sensor_every is None:
        err.append(f"sensors.rate_hz: {exp.sensors.rate_hz:g} Hz must divide the control rate "
                   f"{1.0 / control_dt:g} Hz (a whole number >= 1 of control ticks per sample)")
    return n_steps, substeps, control_dt, sensor_every


def _disturbance_checks(err: "_Errors", exp: Experiment, d: int) -> None:
    """A disturbance's force has d components and its moment is a scalar (planar) or a 3-vector (spatial)."""
    for i, x in enumerate(exp.disturbances):
        if len(x.force) != d:
            err.append(f"disturbances[{i}].force: a {'spatial' if d == 3 else 'planar'} rod takes {d} components, "
                       f"got {list(x.force)}")
        if x.moment is not None and isinstance(x.moment, tuple) != (d == 3):
            err.append(f"disturbances[{i}].moment: a {'spatial rod takes [mx, my, mz]' if d == 3 else 'planar rod takes a scalar'}, "
                       f"got {x.moment!r}")


def _resolve_tendons(err: _Errors, exp: Experiment, model, plant, spatial: bool = False):
    """(model routing, plant routing) of the rod sections' tendons on the model and plant rods (their
    N; spatial: SpatialRods); (None, None) without tendons."""
    entries, own = exp.model.tendons, exp.plant.tendons
    if not entries:
        if own:
            err.append("plant.tendons: the model has no tendons (model.tendons is empty)")
        return None, None
    tend_m = err(_tendons.routing_of, entries, model.N, "model.tendons", place, spatial=spatial)
    if tend_m is None and own is None:  # reported once, as the model's
        return None, None
    if own is not None:
        tend_p = err(_tendons.routing_of, own, plant.N, "plant.tendons", place, spatial=spatial, inherit=tend_m)
    else:
        tend_p = err(_tendons.routing_of, entries, plant.N, "plant.tendons", place, from_N=model.N, spatial=spatial)
    if tend_m is not None and tend_p is not None and tend_p.m != tend_m.m:
        err.append(f"plant.tendons: {tend_p.m} tendons but model.tendons has {tend_m.m}")
    elif tend_m is not None and tend_p is not None and tend_p.drive != tend_m.drive:
        err.append(f"plant.tendons[0].drive: the plant's tendons are {tend_p.drive}-driven, the model's "
                   f"{tend_m.drive}-driven (the inputs must mean the same for both)")
    return tend_m, tend_p

