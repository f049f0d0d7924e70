"""Experiment spec: the YAML a user writes, validated once at the edge (pydantic v2).

``load_spec(path, overrides)`` reads a YAML file (or the resolved spec attached
to a run's MCAP), applies ``--set a.b.c=VALUE`` overrides to the raw mapping,
and validates it into a frozen :class:`ExperimentSpec`. ``build_experiment``
maps the spec onto the library's typed input, :class:`rodrun.experiment.Experiment`,
doing the cross-field checks (links and nodes in range, sizes that must agree).
Every failure is a :class:`rodrun.errors.SpecError` whose message is one line
naming the field path and the offending value.

Units are SI, angles in radians; links 1..N and nodes 0..N as in the paper.
Defaults reproduce the paper's circle task (Tables I, II) except the plant,
which defaults to an exact copy of the model (configs/circle.yaml adds the mismatch).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, ValidationError, field_validator, model_validator

from .errors import ParameterError, SpecError
from .experiment import (
    PD,
    Arc,
    ControllerParams,
    Disturbance,
    Experiment,
    Explicit,
    InitialCondition,
    ObserverParams,
    Output,
    SensorParams,
    SlidingMode,
    Straight,
)
from .model import RodParams, node_positions

__all__ = [
    "ExperimentSpec",
    "load_spec",
    "parse_spec",
    "apply_overrides",
    "dump_resolved",
    "spec_hash",
    "build_experiment",
    "build_plant",
    "build_model",
    "json_schema",
    "format_validation_error",
]

Vec2 = tuple[float, float]


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def _tagged(default: str, field: str = "kind"):
    """Discriminator reading `field` from a mapping or a model; `default` when absent."""

    def tag(value: Any) -> str:
        if isinstance(value, dict):
            return value.get(field, default)
        return getattr(value, field, default)

    return Discriminator(tag)


# --------------------------------------------------------------------- rod
class BaseSpec(_Spec):
    """Clamped base pose of the rod (node 0 and theta_0)."""

    x: float = Field(0.0, description="Base x position, m.")
    y: float = Field(0.0, description="Base y position, m.")
    theta: float = Field(math.pi / 2, description="Base tangent angle theta_0, rad (pi/2: rod along +y).")


class RodSpec(_Spec):
    """A discrete Kirchhoff rod (paper Table I). Defaults are the paper's prototype."""

    EI: float = Field(0.14, gt=0, description="Bending stiffness, N m^2.")
    BI: float = Field(0.003, ge=0, description="Kelvin-Voigt bending damping (eq. 3), N m^2 s.")
    rhoA: float = Field(0.8, gt=0, description="Mass per unit length, kg/m.")
    rhoI: float = Field(0.0, ge=0, description="Rotary inertia per unit length, kg m (0 is allowed, sec. IV).")
    L: float = Field(0.275, gt=0, description="Rod length, m.")
    N: int = Field(20, ge=1, description="Number of links (nodes 0..N).")
    base: BaseSpec = Field(default_factory=BaseSpec, description="Clamped base pose.")
    actuators: tuple[int, ...] = Field(
        (20, 10), min_length=1, description="1-based links receiving the point moments u (matrix B, eq. 11); tau_1 first."
    )
    gravity: Vec2 = Field((0.0, 0.0), description="In-plane gravitational acceleration (gx, gy), m/s^2.")


class ScaleSpec(_Spec):
    """Multiplicative plant/model mismatch (the paper: density x1.1, stiffness and damping x0.9)."""

    density: float = Field(1.0, gt=0, description="Factor on rhoA and rhoI, dimensionless.")
    stiffness: float = Field(1.0, gt=0, description="Factor on EI, dimensionless.")
    damping: float = Field(1.0, ge=0, description="Factor on BI, dimensionless.")


# ----------------------------------------------------------- initial states
class StraightSpec(_Spec):
    """theta_i = theta_0 for all links, at rest."""

    shape: Literal["straight"] = Field("straight", description="Initial shape.")


class ArcSpec(_Spec):
    """Constant-curvature arc: theta_i - theta_0 = tip_angle (i - 1)/(N - 1)."""

    shape: Literal["arc"] = Field("arc", description="Initial shape.")
    tip_angle: float = Field(0.3, description="Angle of the last link relative to theta_0, rad.")
    theta_dot: tuple[float, ...] | None = Field(None, description="Initial link rates (N,), rad/s; null = at rest.")


class ExplicitSpec(_Spec):
    """Explicit link angles and rates."""

    shape: Literal["explicit"] = Field("explicit", description="Initial shape.")
    theta: tuple[float, ...] = Field(description="Link angles theta_1..theta_N (N,), rad.")
    theta_dot: tuple[float, ...] | None = Field(None, description="Link rates (N,), rad/s; null = at rest.")


InitialSpec = Annotated[
    Union[
        Annotated[StraightSpec, Tag("straight")],
        Annotated[ArcSpec, Tag("arc")],
        Annotated[ExplicitSpec, Tag("explicit")],
    ],
    _tagged("straight", "shape"),
]


class PlantSpec(_Spec):
    """The simulated robot: the model rod with these changes.

    Scale factors multiply the model's values; any rod field may instead be set
    outright (then its scale factor must stay 1, so the two never silently mix).
    If N is changed and actuators are not, the plant's actuators sit at the same
    arc-length fractions as the model's: link round(a Np / Nm), clipped to 1..Np.
    """

    scale: ScaleSpec = Field(default_factory=ScaleSpec, description="Multiplicative mismatch against the model.")
    EI: float | None = Field(None, gt=0, description="Bending stiffness outright, N m^2; null = model.EI x scale.stiffness.")
    BI: float | None = Field(None, ge=0, description="Bending damping outright, N m^2 s; null = model.BI x scale.damping.")
    rhoA: float | None = Field(None, gt=0, description="Mass per length outright, kg/m; null = model.rhoA x scale.density.")
    rhoI: float | None = Field(None, ge=0, description="Rotary inertia per length outright, kg m; null = model.rhoI x scale.density.")
    L: float | None = Field(None, gt=0, description="Length outright, m; null = model.L.")
    N: int | None = Field(None, ge=1, description="Number of links; null = model.N.")
    base: BaseSpec | None = Field(None, description="Base pose; null = model.base.")
    actuators: tuple[int, ...] | None = Field(
        None, min_length=1, description="Actuated plant links; null = the model's, at the same arc-length fractions."
    )
    gravity: Vec2 | None = Field(None, description="Gravity (gx, gy), m/s^2; null = model.gravity.")
    initial: InitialSpec = Field(default_factory=StraightSpec, description="Plant initial state (the paper: straight, at rest).")


class ObserverSpec(_Spec):
    """Force-based observer, eq. (16): a model copy pulled toward the sensed nodes."""

    Lp: float = Field(0.5, ge=0, description="Virtual spring gain L_p, N/m (Table II).")
    Ld: float = Field(0.1, ge=0, description="Virtual damper gain L_d, N s/m (Table II).")
    sensed_nodes: tuple[int, ...] | None = Field(
        None, min_length=1, description="Sensed model node numbers (1..N); null = [N], the tip only."
    )
    initial: InitialSpec = Field(
        default_factory=lambda: ArcSpec(tip_angle=0.3), description="Observer initial state (differs from the plant's)."
    )


# -------------------------------------------------------------- controller
class PDSpec(_Spec):
    """Linear outer loop with acceleration feed-forward, eq. (14)."""

    kind: Literal["pd"] = Field("pd", description="Outer loop.")
    kp: float = Field(1600.0, ge=0, description="Position gain, 1/s^2.")
    kd: float = Field(80.0, ge=0, description="Velocity gain, 1/s.")


class SlidingModeSpec(_Spec):
    """Sliding-mode outer loop, eq. (15): a = r_dd - alpha e_dot - k sgn_c(e_dot + alpha e)."""

    kind: Literal["sliding_mode"] = Field("sliding_mode", description="Outer loop.")
    alpha: float = Field(40.0, gt=0, description="Sliding-surface slope alpha, 1/s (Table II).")
    k: float = Field(80.0, ge=0, description="Switching gain k, m/s^2 (Table II).")
    c: float = Field(40.0, gt=0, description="Steepness c of the smoothed sgn, s/m (Table II).")
    smoothing: Literal["erf", "tanh", "sat", "none"] = Field("erf", description="Smoothing of sgn (the paper: erf).")


OuterSpec = Annotated[
    Union[Annotated[PDSpec, Tag("pd")], Annotated[SlidingModeSpec, Tag("sliding_mode")]],
    _tagged("sliding_mode"),
]


class OutputSpec(_Spec):
    """Controlled output y = C q. A bare string is accepted as the kind."""

    kind: Literal["tip_position", "node_position", "tip_pose"] = Field(
        "tip_position", description="tip_position (m = 2), node_position (m = 2, needs node), tip_pose (x, y, tip angle; m = 3)."
    )
    node: int | None = Field(None, ge=1, description="Model node number 1..N for node_position; null otherwise.")

    @model_validator(mode="before")
    @classmethod
    def _from_string(cls, value: Any) -> Any:
        return {"kind": value} if isinstance(value, str) else value

    @model_validator(mode="after")
    def _node_iff_node_position(self) -> "OutputSpec":
        if self.kind == "node_position" and self.node is None:
            raise ValueError("node_position needs a node (model node number 1..N)")
        if self.kind != "node_position" and self.node is not None:
            raise ValueError(f"node is only used with kind node_position, not {self.kind}")
        return self


class ControllerSpec(_Spec):
    """IO feedback linearization (eqs. 12-13) with an outer loop (eq. 14 or 15)."""

    output: OutputSpec = Field(default_factory=OutputSpec, description="Controlled output y.")
    beta: float = Field(0.1, ge=0, description="Damping beta of the pseudo-inverse, eq. (13), dimensionless (Table II).")
    outer: OuterSpec = Field(default_factory=SlidingModeSpec, description="Outer loop: sliding_mode (eq. 15) or pd (eq. 14).")
    rate_hz: float | None = Field(
        None, gt=0, description="Control rate with zero-order hold, Hz; null = every plant step (continuous-time, as in the paper)."
    )
    torque_limit: tuple[Annotated[float, Field(gt=0)], ...] | None = Field(
        None, description="Saturation per actuator (m,), N m; null = unlimited."
    )
    actuator_lag: float | None = Field(None, gt=0, description="First-order actuator lag time constant, s; null = none.")
    linearization: Literal["consistent", "instantaneous"] = Field(
        "consistent",
        description="ydd0, J from the integrator's implicit step (consistent) or eq. (12) as is (instantaneous, the paper).",
    )


class SensorSpec(_Spec):
    """Position/velocity sensors on the plant at the sensed nodes' arc-lengths."""

    position_noise: float = Field(0.0, ge=0, description="Position noise std per channel, m.")
    velocity_noise: float = Field(0.0, ge=0, description="Velocity noise std per channel, m/s.")
    rate_hz: float | None = Field(None, gt=0, description="Sample-and-hold rate, Hz; null = every control tick.")


class DisturbanceSpec(_Spec):
    """A constant force on one plant node over [t_start, t_end)."""

    node: int = Field(description="Plant node number 1..N (plant numbering).", ge=1)
    force: Vec2 = Field(description="Force (fx, fy), N.")
    t_start: float = Field(0.0, ge=0, description="Start time, s.")
    t_end: float = Field(description="End time (exclusive), s.")

    @model_validator(mode="after")
    def _ordered(self) -> "DisturbanceSpec":
        if not self.t_end > self.t_start:
            raise ValueError(f"t_end ({self.t_end}) must be after t_start ({self.t_start})")
        return self


# --------------------------------------------------------------- references
class _RefSpec(_Spec):
    """Fields shared by every reference (rodrun.references: the rest are constructor keywords)."""

    kind: str = Field(description="Reference trajectory.")
    ramp_in: float | None = Field(
        None, gt=0, description="Blend in from the plant's initial tip position over this long (C2 RampIn), s; null = none."
    )
    angle: float | None = Field(
        None, description="Constant tip-angle set-point theta_N, rad, the third component for output tip_pose; null = none."
    )


class CircleSpec(_RefSpec):
    """r(t) = center + radius (cos(2 pi f t + phase), direction sin(2 pi f t + phase))."""

    kind: Literal["circle"] = Field("circle", description="Reference trajectory.")
    center: Vec2 = Field((0.0, 0.24), description="Circle center, m.")
    radius: float = Field(0.03, gt=0, description="Radius, m.")
    frequency: float = Field(5.0, gt=0, description="Revolutions per second, Hz.")
    phase: float = Field(0.0, description="Phase at t = 0, rad.")
    direction: Literal[1, -1] = Field(1, description="+1 counter-clockwise, -1 clockwise.")


class LineSpec(_RefSpec):
    """r(t) = center + amplitude sin(2 pi f t + phase) direction/|direction|."""

    kind: Literal["line"] = Field("line", description="Reference trajectory.")
    center: Vec2 = Field((0.0, 0.24), description="Midpoint of the segment, m.")
    amplitude: float = Field(0.03, gt=0, description="Half-length of the segment, m.")
    frequency: float = Field(5.0, gt=0, description="Oscillation frequency, Hz.")
    direction: Vec2 = Field((1.0, 0.0), description="Direction of the line (normalized), dimensionless.")
    phase: float = Field(0.0, description="Phase at t = 0, rad.")


class LissajousSpec(_RefSpec):
    """r_k(t) = center_k + amplitude_k sin(2 pi frequency_k t + phase_k), k = x, y."""

    kind: Literal["lissajous"] = Field("lissajous", description="Reference trajectory.")
    center: Vec2 = Field((0.0, 0.24), description="Center, m.")
    amplitude: tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]] = Field(
        (0.03, 0.03), description="Amplitudes (ax, ay), m."
    )
    frequency: tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]] = Field(
        (2.5, 5.0), description="Frequencies (fx, fy), Hz ((f, 2 f) with zero phases: a figure eight)."
    )
    phase: Vec2 = Field((0.0, 0.0), description="Phases (px, py), rad.")


class SetpointSpec(_RefSpec):
    """A constant target position (r_dot = r_ddot = 0)."""

    kind: Literal["setpoint"] = Field("setpoint", description="Reference trajectory.")
    point: Vec2 = Field((0.0, 0.24), description="Target position, m.")


class WaypointsSpec(_RefSpec):
    """C2 cubic spline through timed waypoints, held at the ends."""

    kind: Literal["waypoints"] = Field("waypoints", description="Reference trajectory.")
    times: tuple[float, ...] = Field(description="Time of each waypoint, s (strictly increasing, at least 2).", min_length=2)
    points: tuple[Vec2, ...] = Field(description="Waypoints (x, y), m, one per time.", min_length=2)
    bc: Literal["clamped", "natural", "not-a-knot"] = Field(
        "clamped", description="Spline end conditions (clamped: at rest at the first and last waypoint)."
    )



class CsvSpec(_RefSpec):
    """The waypoint spline through the rows t, x, y (s, m, m) of a CSV file."""

    kind: Literal["csv"] = Field("csv", description="Reference trajectory.")
    path: str = Field(description="CSV file; a relative path is resolved against the spec file's directory.")
    bc: Literal["clamped", "natural", "not-a-knot"] = Field("clamped", description="Spline end conditions.")


ReferenceSpec = Annotated[
    Union[
        Annotated[CircleSpec, Tag("circle")],
        Annotated[LineSpec, Tag("line")],
        Annotated[LissajousSpec, Tag("lissajous")],
        Annotated[SetpointSpec, Tag("setpoint")],
        Annotated[WaypointsSpec, Tag("waypoints")],
        Annotated[CsvSpec, Tag("csv")],
    ],
    _tagged("circle"),
]


# ------------------------------------------------------------ run settings
class SimSpec(_Spec):
    """Time integration of the plant."""

    duration: float = Field(2.0, gt=0, description="Simulated time, s.")
    dt: float = Field(1.0e-4, gt=0, description="Plant step, s.")
    method: str = Field("ros2", description="Integrator name (rodrun.integrate.METHODS).")
    divergence_bound: float = Field(1.0e5, gt=0, description="|theta_dot| beyond which the run counts as diverged, rad/s (the transient from the straight, singular start reaches ~1.5e3).")


class MetricsSpec(_Spec):
    """Which part of the run the tracking metrics cover."""

    window: tuple[float, float | None] = Field(
        (0.3, None), description="Metrics time window [start, end], s; end null = end of the run (default: after the transient)."
    )

    @field_validator("window")
    @classmethod
    def _ordered(cls, window: tuple[float, float | None]) -> tuple[float, float | None]:
        start, end = window
        if start < 0 or (end is not None and end <= start):
            raise ValueError("must satisfy 0 <= start < end (s)")
        return window


class LogSpec(_Spec):
    """MCAP logging."""

    every: int = Field(1, ge=1, description="Record every k-th control tick, dimensionless.")


class RerunSpec(_Spec):
    """Rerun streaming/replay."""

    fps: float = Field(60.0, gt=0, description="Frame rate of the visual stream, 1/s.")


class ExperimentSpec(_Spec):
    """One closed-loop experiment. Model, observer, controller and reference defaults are the
    paper's circle task (Tables I, II); the plant defaults to the model itself (no mismatch)."""

    name: str = Field(
        "run",
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$",
        description="Run name (directory under runs/); default: the spec file's stem.",
    )
    seed: int = Field(0, ge=0, description="Seed of numpy.random.Generator (sensor noise).")
    model: RodSpec = Field(default_factory=RodSpec, description="The rod the controller and observer believe in (Table I).")
    plant: PlantSpec = Field(default_factory=PlantSpec, description="The simulated robot: the model with these changes.")
    observer: ObserverSpec = Field(default_factory=ObserverSpec, description="Observer, eq. (16).")
    controller: ControllerSpec = Field(default_factory=ControllerSpec, description="Controller, eqs. (12)-(15).")
    sensors: SensorSpec = Field(default_factory=SensorSpec, description="Sensors: noise and rate.")
    disturbances: tuple[DisturbanceSpec, ...] = Field((), description="External forces on plant nodes.")
    reference: ReferenceSpec = Field(default_factory=CircleSpec, description="Reference trajectory of the output.")
    sim: SimSpec = Field(default_factory=SimSpec, description="Time integration.")
    metrics: MetricsSpec = Field(default_factory=MetricsSpec, description="Metrics window.")
    log: LogSpec = Field(default_factory=LogSpec, description="Logging.")
    rerun: RerunSpec = Field(default_factory=RerunSpec, description="Rerun viewer.")


# ---------------------------------------------------------- error messages
def _short(value: Any, limit: int = 60) -> str:
    text = json.dumps(value, default=str) if not isinstance(value, str) else repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _format_loc(loc: tuple, data: Any) -> str:
    """Dotted field path of a pydantic error location, without union tags."""
    parts: list[str] = []
    node = data
    for el in loc:
        if isinstance(el, int):
            parts.append(f"[{el}]")
            node = node[el] if isinstance(node, (list, tuple)) and -len(node) <= el < len(node) else None
            continue
        if el in _TAGS and not (isinstance(node, dict) and el in node):
            continue  # discriminated-union member name, not a field
        parts.append(("." if parts else "") + str(el))
        node = node.get(el) if isinstance(node, dict) else None
    return "".join(parts) or "(top level)"


def _allowed_fields(loc: tuple) -> list[str]:
    """Field names of the model that reported an extra field at `loc` (for the message)."""
    cls: Any = ExperimentSpec
    for el in loc[:-1]:
        if isinstance(el, int):
            continue
        if el in _TAGS and isinstance(cls, list):
            cls = next((c for c in cls if _tag_of(c) == el), None)
            continue
        if not (isinstance(cls, type) and issubclass(cls, BaseModel)) or el not in cls.model_fields:
            return []
        annotation = cls.model_fields[el].annotation
        element = _is_sequence_of_models(annotation)
        cls = [element] if element is not None else _models_in(annotation)
        cls = cls[0] if len(cls) == 1 else cls
    if isinstance(cls, type) and issubclass(cls, BaseModel):
        return list(cls.model_fields)
    return []


def format_validation_error(err: ValidationError, data: Any = None) -> str:
    """One line: '<field path>: <message> (got <value>)' for the first error, '(+k more)'."""
    errors = err.errors(include_url=False)
    first = errors[0]
    loc = _format_loc(tuple(first["loc"]), data)
    kind = first["type"]
    if kind == "extra_forbidden":
        allowed = _allowed_fields(tuple(first["loc"]))
        msg = "unknown field" + (f" (expected one of: {', '.join(allowed)})" if allowed else "")
    elif kind == "union_tag_invalid":
        ctx = first.get("ctx", {})
        field = "shape" if "straight" in str(ctx.get("expected_tags", "")) else "kind"
        loc = f"{loc}.{field}" if loc != "(top level)" else field
        return f"{loc}: unknown {field} {ctx.get('tag')!r} (expected one of: {ctx.get('expected_tags')})"
    elif kind == "missing":
        msg = "required field is missing"
    else:
        msg = first["msg"].removeprefix("Value error, ")
    got = "" if kind == "missing" or isinstance(first.get("input"), dict) else f" (got {_short(first.get('input'))})"
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{loc}: {msg}{got}{more}"


# ------------------------------------------------------------------ loading
def parse_spec(data: Any, source: str = "spec") -> ExperimentSpec:
    """Validate a raw mapping into an ExperimentSpec (SpecError naming the field on failure)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise SpecError(f"{source}: expected a mapping of spec fields at the top level, got {type(data).__name__}")
    try:
        spec = ExperimentSpec.model_validate(data)
    except ValidationError as err:
        raise SpecError(format_validation_error(err, data)) from None
    _check_method(spec.sim.method)
    return spec


def _check_method(method: str) -> None:
    from .integrate import METHODS  # the integrator registry

    if method not in METHODS:
        raise SpecError(f"sim.method: unknown integrator {method!r} (expected one of: {', '.join(METHODS)})")


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    """The BaseModel classes an annotation can hold (through Optional, Union, Annotated)."""
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _models_in(typing.get_args(annotation)[0])
    if origin in (Union, types.UnionType):
        out: list[type[BaseModel]] = []
        for arg in typing.get_args(annotation):
            out.extend(_models_in(arg))
        return out
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return []


def _tag_of(cls: type[BaseModel]) -> str | None:
    for key in ("kind", "shape"):
        if key in cls.model_fields:
            return cls.model_fields[key].default
    return None


#: Member names of the discriminated unions: they appear in pydantic error locations, not in the YAML.
_TAGS = {_tag_of(m) for union in (InitialSpec, OuterSpec, ReferenceSpec) for m in _models_in(union)}


def _is_sequence_of_models(annotation: Any) -> type[BaseModel] | None:
    origin = typing.get_origin(annotation)
    if origin in (tuple, list):
        args = [a for a in typing.get_args(annotation) if a is not Ellipsis]
        models = _models_in(args[0]) if len(args) == 1 else []
        return models[0] if len(models) == 1 else None
    return None


def _pick_member(members: list[type[BaseModel]], node: Any, default_cls: type[BaseModel] | None) -> type[BaseModel]:
    if len(members) == 1:
        return members[0]
    tag = None
    if isinstance(node, dict):
        tag = node.get("kind", node.get("shape"))
    if tag is None and default_cls is not None:
        return default_cls
    return next((m for m in members if _tag_of(m) == tag), members[0])


def _default_model(field) -> type[BaseModel] | None:
    if field.default_factory is not None:
        value = field.default_factory()
        return type(value) if isinstance(value, BaseModel) else None
    return type(field.default) if isinstance(field.default, BaseModel) else None


def apply_overrides(data: dict, overrides: list[str] | tuple[str, ...]) -> dict:
    """Apply 'a.b.c=VALUE' overrides (VALUE parsed as YAML) to a raw spec mapping, in place.

    Paths are checked against the schema: a path that names no field raises
    SpecError naming it. Integer parts index into lists (disturbances.0.node=3).
    """
    for item in overrides:
        path, sep, text = item.partition("=")
        path = path.strip()
        if not sep or not path:
            raise SpecError(f"--set {item!r}: expected PATH=VALUE, e.g. controller.beta=0.2")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise SpecError(f"--set {path}: value {text!r} is not valid YAML ({_yaml_problem(err)})") from None
        _set_path(data, path, value)
    return data


def _set_path(data: dict, path: str, value: Any) -> None:
    keys = path.split(".")
    cls: type[BaseModel] = ExperimentSpec
    node: Any = data
    where = ""
    i = 0
    while True:
        key = keys[i]
        where = f"{where}.{key}" if where else key
        if key not in cls.model_fields:
            raise SpecError(f"--set {path}: {where} is not a spec field (expected one of: {', '.join(cls.model_fields)})")
        if i == len(keys) - 1:
            node[key] = value
            return
        field = cls.model_fields[key]
        element = _is_sequence_of_models(field.annotation)
        if element is not None:  # a list of sections: the next key is an index
            seq, idx = node.get(key), keys[i + 1]
            if not isinstance(seq, list) or not idx.lstrip("-").isdigit() or not -len(seq) <= int(idx) < len(seq):
                raise SpecError(f"--set {path}: {where}[{idx}] does not exist in the spec")
            where += f"[{idx}]"
            if i + 1 == len(keys) - 1:
                seq[int(idx)] = value
                return
            node, cls, i = seq[int(idx)], element, i + 2
            if not isinstance(node, dict):
                raise SpecError(f"--set {path}: {where} is not a mapping in the spec (got {_short(node)})")
            continue
        members = _models_in(field.annotation)
        if not members:
            raise SpecError(f"--set {path}: {where} is a value, not a section (got a path below it)")
        child = node.get(key)
        if child is None:
            child = node[key] = {}
        elif isinstance(child, str) and "kind" in members[0].model_fields:  # a bare-string kind (OutputSpec)
            child = node[key] = {"kind": child}
        elif not isinstance(child, dict):
            raise SpecError(f"--set {path}: {where} is not a mapping in the spec (got {_short(child)})")
        cls, node, i = _pick_member(members, child, _default_model(field)), child, i + 1


def _yaml_problem(err: yaml.YAMLError) -> str:
    mark = getattr(err, "problem_mark", None)
    problem = getattr(err, "problem", None) or str(err).splitlines()[0]
    return f"line {mark.line + 1}: {problem}" if mark is not None else str(problem)


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that rejects a key given twice in one mapping (PyYAML keeps the last silently)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r}", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def read_spec_data(path: str | Path) -> dict:
    """The raw spec mapping of a YAML file, or of the resolved spec attached to a run's MCAP."""
    path = Path(path)
    if path.suffix == ".mcap":
        from .log import read_run  # the log helper's reader

        text = read_run(path).spec_yaml
        if not text:
            raise SpecError(f"{path}: the run has no attached spec to re-run")
        source = f"{path} (attached spec)"
    else:
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise SpecError(f"{path}: not a text file (cannot decode as UTF-8)") from None
        except OSError as err:
            raise SpecError(f"cannot read spec {path}: {err.strerror or err}") from None
        source = str(path)
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as err:
        raise SpecError(f"{source}: not valid YAML ({_yaml_problem(err)})") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise SpecError(f"{source}: expected a mapping of spec fields at the top level, got {type(data).__name__}")
    if path.suffix != ".mcap":
        data.setdefault("name", _name_from(path))
        ref = data.get("reference")
        if isinstance(ref, dict) and ref.get("kind") == "csv" and isinstance(ref.get("path"), str):
            csv = Path(ref["path"])
            if not csv.is_absolute():
                ref["path"] = str((path.parent / csv).resolve())
    return data


def _name_from(path: Path) -> str:
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem)
    return stem if stem and stem[0].isalnum() else f"run_{stem}"


def load_spec(path: str | Path | None, overrides: list[str] | tuple[str, ...] = ()) -> ExperimentSpec:
    """Read, override and validate a spec. path None = all defaults (the paper's circle task)."""
    data = {} if path is None else read_spec_data(path)
    apply_overrides(data, list(overrides or ()))
    return parse_spec(data, str(path) if path is not None else "spec")


def dump_resolved(spec: ExperimentSpec) -> str:
    """The spec as YAML with every default filled in; load_spec of it gives the same spec."""
    return yaml.safe_dump(spec.model_dump(mode="json"), sort_keys=False, default_flow_style=None, width=100)


def spec_hash(spec: ExperimentSpec) -> str:
    """sha256 (hex) of dump_resolved(spec): the MCAP metadata's spec_sha256 of the same run."""
    return hashlib.sha256(dump_resolved(spec).encode()).hexdigest()


def json_schema() -> dict:
    """JSON Schema of the spec (rodrun schema)."""
    return ExperimentSpec.model_json_schema()


# ----------------------------------------------------------------- building
def _rod(section: str, **kwargs) -> RodParams:
    try:
        return RodParams(**kwargs)
    except ParameterError as err:
        raise SpecError(_name_field(section, str(err))) from None


def _name_field(section: str, message: str) -> str:
    """'actuators: link 25 ...' -> 'model.actuators: link 25 ...'; 'N must be ...' -> 'model.N: must be ...'."""
    match = re.match(r"^(\w+)(?::\s*|\s+)(.*)$", message)
    if match is None:
        return f"{section}: {message}"
    return f"{section}.{match.group(1)}: {match.group(2)}"


def _base(b: BaseSpec) -> tuple[float, float, float]:
    return (b.x, b.y, b.theta)


def build_model(spec: ExperimentSpec) -> RodParams:
    """The model rod (what controller and observer believe in)."""
    m = spec.model
    return _rod(
        "model", EI=m.EI, BI=m.BI, rhoA=m.rhoA, rhoI=m.rhoI, L=m.L, N=m.N,
        base=_base(m.base), actuators=m.actuators, gravity=m.gravity,
    )


def plant_actuators(model_actuators: tuple[int, ...], n_model: int, n_plant: int) -> tuple[int, ...]:
    """Model links mapped to plant links at the same arc-length fraction: round(a Np / Nm), in 1..Np."""
    from .sim import map_node

    return tuple(max(map_node(a, n_model, n_plant), 1) for a in model_actuators)


def build_plant(spec: ExperimentSpec, model: RodParams | None = None) -> RodParams:
    """The simulated robot: model x scale factors, with outright overrides (see PlantSpec)."""
    model = build_model(spec) if model is None else model
    p = spec.plant
    s = p.scale
    for name, factor in (("EI", "stiffness"), ("BI", "damping"), ("rhoA", "density"), ("rhoI", "density")):
        if getattr(p, name) is not None and getattr(s, factor) != 1.0:
            raise SpecError(
                f"plant.{name}: set outright ({getattr(p, name)}) while plant.scale.{factor} = {getattr(s, factor)};"
                f" set plant.scale.{factor} to 1 or drop plant.{name}"
            )
    N = model.N if p.N is None else p.N
    if p.actuators is not None:
        actuators = p.actuators
    elif N != model.N:
        actuators = plant_actuators(model.actuators, model.N, N)
    else:
        actuators = model.actuators
    if len(actuators) != model.m:
        raise SpecError(
            f"plant.actuators: {list(actuators)} has {len(actuators)} links but model.actuators has {model.m}"
        )
    try:
        return _rod(
            "plant",
            EI=p.EI if p.EI is not None else model.EI * s.stiffness,
            BI=p.BI if p.BI is not None else model.BI * s.damping,
            rhoA=p.rhoA if p.rhoA is not None else model.rhoA * s.density,
            rhoI=p.rhoI if p.rhoI is not None else model.rhoI * s.density,
            L=model.L if p.L is None else p.L,
            N=N,
            base=model.base if p.base is None else _base(p.base),
            actuators=actuators,
            gravity=model.gravity if p.gravity is None else p.gravity,
        )
    except SpecError as err:
        if p.actuators is None and N != model.N and str(err).startswith("plant.actuators"):
            raise SpecError(f"{err} (model.actuators {list(model.actuators)} mapped to plant.N = {N})") from None
        raise


def _initial(init, rod: RodParams, where: str) -> InitialCondition:
    def rates(values, what: str):
        if values is not None and len(values) != rod.N:
            raise SpecError(f"{where}.{what}: needs {rod.N} values (one per link), got {len(values)}")
        return None if values is None else tuple(values)

    if isinstance(init, StraightSpec):
        return Straight()
    if isinstance(init, ArcSpec):
        return Arc(tip_angle=init.tip_angle, theta_dot=rates(init.theta_dot, "theta_dot"))
    return Explicit(theta=rates(init.theta, "theta"), theta_dot=rates(init.theta_dot, "theta_dot"))


def _outer(o) -> PD | SlidingMode:
    if isinstance(o, PDSpec):
        return PD(kp=o.kp, kd=o.kd)
    return SlidingMode(alpha=o.alpha, k=o.k, c=o.c, smoothing=o.smoothing)


def _check_rate(rate_hz: float | None, dt: float, where: str) -> None:
    if rate_hz is None:
        return
    steps = 1.0 / (rate_hz * dt)
    if steps < 1.0 - 1e-9 or abs(steps - round(steps)) > 1e-6 * steps:
        raise SpecError(
            f"{where}: period 1/{rate_hz:g} s is not a whole number of plant steps (sim.dt = {dt:g} s)"
        )


def output_start(plant: RodParams, theta: np.ndarray, output: Output, n_model: int) -> np.ndarray:
    """The plant's true output (m,) at link angles theta (N,): where a ramp-in starts.

    tip_position: p_N (m); node_position: the plant point at the model node's
    arc-length fraction node / Nm (m); tip_pose: p_N and theta_N (m, m, rad).
    """
    p = node_positions(plant, theta)
    if output.kind == "node_position":
        s = output.node / n_model * plant.N  # fractional plant node index
        lo = min(int(math.floor(s)), plant.N - 1)
        return p[lo] + (s - lo) * (p[lo + 1] - p[lo])
    if output.kind == "tip_pose":
        return np.append(p[-1], theta[-1])
    return p[-1]


def build_reference(spec: ExperimentSpec, plant: RodParams, plant_initial: InitialCondition, output: Output,
                    n_model: int):
    """The reference object (rodrun.references.REFERENCES[kind]), in a RampIn when ramp_in is set."""
    from . import references

    ref = spec.reference
    if output.m == 3 and ref.angle is None:
        raise SpecError(f"reference.angle: output {output.kind} needs a tip-angle set-point (rad), got null")
    if output.m == 2 and ref.angle is not None:
        raise SpecError(f"reference.angle: only used with output tip_pose, got {ref.angle!r} with {output.kind}")
    try:
        reference = references.REFERENCES[ref.kind](**ref.model_dump(exclude={"kind", "ramp_in"}))
        if ref.ramp_in is not None:
            from .sim import initial_state

            theta, _ = initial_state(plant, plant_initial, "plant.initial")
            start = output_start(plant, theta, output, n_model)
            reference = references.RampIn(reference, start=tuple(float(v) for v in start), duration=ref.ramp_in)
    except ParameterError as err:
        # 'Circle.radius must be ...' / 'CsvTrajectory.path ...: ...' -> 'reference.radius: ...'
        raise SpecError(_name_field("reference", re.sub(r"^\w+\.", "", str(err)))) from None
    return reference


def build_experiment(spec: ExperimentSpec) -> Experiment:
    """Map a validated spec onto rodrun.experiment.Experiment (cross-field checks here)."""
    model = build_model(spec)
    plant = build_plant(spec, model)
    c = spec.controller

    output = Output(kind=c.output.kind, node=c.output.node)
    if output.node is not None and not 1 <= output.node <= model.N:
        raise SpecError(f"controller.output.node: node {output.node} is not in 1..N = 1..{model.N}")
    if output.m != model.m:
        raise SpecError(
            f"controller.output: {output.kind} has {output.m} components but model.actuators has {model.m} links"
        )
    if c.torque_limit is not None and len(c.torque_limit) != model.m:
        raise SpecError(
            f"controller.torque_limit: needs {model.m} values (one per actuator), got {list(c.torque_limit)}"
        )
    _check_rate(c.rate_hz, spec.sim.dt, "controller.rate_hz")
    if spec.sensors.rate_hz is not None:
        control_rate = c.rate_hz if c.rate_hz is not None else 1.0 / spec.sim.dt
        if spec.sensors.rate_hz > control_rate * (1 + 1e-9):
            raise SpecError(
                f"sensors.rate_hz: {spec.sensors.rate_hz:g} Hz is faster than the control rate {control_rate:g} Hz"
            )
        _check_rate(spec.sensors.rate_hz, spec.sim.dt, "sensors.rate_hz")
    if spec.sim.dt > spec.sim.duration:
        raise SpecError(f"sim.dt: step {spec.sim.dt:g} s is longer than sim.duration = {spec.sim.duration:g} s")

    sensed = spec.observer.sensed_nodes if spec.observer.sensed_nodes is not None else (model.N,)
    for node in sensed:
        if not 1 <= node <= model.N:
            raise SpecError(f"observer.sensed_nodes: node {node} is not in 1..N = 1..{model.N}")
    if len(set(sensed)) != len(sensed):
        raise SpecError(f"observer.sensed_nodes: duplicate nodes in {list(sensed)}")

    disturbances = []
    for i, d in enumerate(spec.disturbances):
        if not 1 <= d.node <= plant.N:
            raise SpecError(f"disturbances[{i}].node: node {d.node} is not in 1..N = 1..{plant.N} (plant)")
        disturbances.append(Disturbance(node=d.node, force=tuple(d.force), t_start=d.t_start, t_end=d.t_end))

    plant_initial = _initial(spec.plant.initial, plant, "plant.initial")
    observer_initial = _initial(spec.observer.initial, model, "observer.initial")
    reference = build_reference(spec, plant, plant_initial, output, model.N)

    controller = ControllerParams(
        outer=_outer(c.outer),
        output=output,
        beta=c.beta,
        rate_hz=c.rate_hz,
        torque_limit=None if c.torque_limit is None else tuple(c.torque_limit),
        actuator_lag=c.actuator_lag,
        linearization=c.linearization,
    )
    try:
        return Experiment(
            model=model,
            plant=plant,
            reference=reference,
            controller=controller,
            observer=ObserverParams(Lp=spec.observer.Lp, Ld=spec.observer.Ld, sensed_nodes=tuple(sensed)),
            sensors=SensorParams(
                position_noise=spec.sensors.position_noise,
                velocity_noise=spec.sensors.velocity_noise,
                rate_hz=spec.sensors.rate_hz,
            ),
            plant_initial=plant_initial,
            observer_initial=observer_initial,
            disturbances=tuple(disturbances),
            duration=spec.sim.duration,
            dt=spec.sim.dt,
            method=spec.sim.method,
            seed=spec.seed,
            divergence_bound=spec.sim.divergence_bound,
            log_every=spec.log.every,
        )
    except ParameterError as err:
        raise SpecError(str(err)) from None
