"""The spec's description of tendons (issue 20): ``model.tendons`` and ``plant.tendons``.

Frozen pydantic sections like rodrun.experiment's (which puts them in its rod sections); the
geometry they describe is rodrun.tendons'. A list entry is one tendon (``kind: tendon``, the
default), or the multi-segment shorthand (``kind: segments``: S termination points x n tendons at
given offsets/angles). Placements
of ``start``/``end`` are resolved by rodrun.experiment's ``place`` (passed in: no import cycle),
with the word ``base`` for node 0.
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, Any, Callable, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Discriminator, Field, Strict, Tag, model_validator

from .errors import ParameterError, SpecError
from .tendons import Routing, planar_routing, routing_drive, spatial_routing

Int = Annotated[int, Strict()]
Float = Annotated[float, Strict()]
TendonPlace = Union[Literal["base", "tip", "mid"], Int, Float]
PLACE_HELP = "'base' (start only), 'tip', 'mid', an arc-length fraction in [0, 1] or a link number"


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class StraightRouting(_Section):
    """Constant offset and angle."""

    kind: Literal["straight"] = Field("straight", description="Routing kind.")


class HelicalRouting(_Section):
    """Angle linear in arc length: angle + 2 pi turns (s - s_start) / (s_end - s_start) (spatial rods)."""

    kind: Literal["helical"] = Field("helical", description="Routing kind.")
    turns: Float = Field(description="Turns about the centreline from start to end (signed: + from d1 toward d2).")


class ConvergingRouting(_Section):
    """Offset linear in arc length from the tendon's offset at its start to end_offset at its end."""

    kind: Literal["converging"] = Field("converging", description="Routing kind.")
    end_offset: Float = Field(description="Offset at the termination, m (planar: signed).")


class TableRouting(_Section):
    """Offsets (and angles) at equal arc-length steps from start to end, interpolated onto the points.

    One value per routing point, start to end, gives them exactly.
    """

    kind: Literal["table"] = Field("table", description="Routing kind.")
    offset: tuple[Float, ...] = Field(min_length=2, max_length=100_000, description="Offsets, m, start to end.")
    angle: tuple[Float, ...] | None = Field(None, min_length=2, max_length=100_000,
                                            description="Angles, rad, start to end (spatial); null = the tendon's angle.")


def _kind_tag(value: Any) -> str:
    return value.get("kind", "straight") if isinstance(value, dict) else getattr(value, "kind", "straight")


ROUTINGS = (StraightRouting, HelicalRouting, ConvergingRouting, TableRouting)
Routing = Annotated[Union[tuple(Annotated[c, Tag(c.model_fields["kind"].default)] for c in ROUTINGS)],  # type: ignore[misc]
                    Discriminator(_kind_tag)]
Limits = tuple[Annotated[Float, Field(ge=0)], Annotated[Float, Field(gt=0)] | None]


class TensionDrive(_Section):
    """The inputs are the tensions, N (the default)."""

    kind: Literal["tension"] = Field("tension", description="Drive kind: tension (inputs N) or displacement (inputs m).")


class DisplacementDrive(_Section):
    """A position-controlled servo pulls the tendon by d (m); the tendon is a spring that goes slack:
    T = max(0, pretension + k_t (d + l(q) - l0)) (rodrun.tendons, whose docstring has the sign), l0 its
    straight path length in the rod. k_t is given, or E area / l0 of the tendon's material."""

    kind: Literal["displacement"] = Field("displacement", description="Drive kind (give it).")
    k_t: Float | None = Field(None, gt=0, description="Tendon stiffness, N/m (> 0); or give E and area instead.")
    E: Float | None = Field(None, gt=0, description="Young's modulus of the tendon, Pa: k_t = E area / l0.")
    area: Float | None = Field(None, gt=0, description="Cross-section of the tendon, m^2: k_t = E area / l0.")
    pretension: Float = Field(0.0, ge=0, description="Tension at zero pull on the straight rod, N (>= 0).")

    @model_validator(mode="after")
    def _stiffness(self) -> "DisplacementDrive":
        if self.k_t is not None and (self.E is not None or self.area is not None):
            raise ValueError("k_t: give k_t or E and area (k_t = E area / l0), not both")
        if self.k_t is None and (self.E is None or self.area is None):
            raise ValueError("k_t: a displacement drive needs k_t (N/m), or E (Pa) and area (m^2)")
        return self


def _kind_or(default: str) -> Callable[[Any], str]:
    """The discriminator of a union tagged by ``kind``, ``default`` when a raw or parsed value has none."""
    def tag(value: Any) -> str:
        return value.get("kind", default) if isinstance(value, dict) else getattr(value, "kind", default)
    return tag


Drive = Annotated[Union[Annotated[TensionDrive, Tag("tension")], Annotated[DisplacementDrive, Tag("displacement")]],
                  Discriminator(_kind_or("tension"))]
DRIVE_HELP = ("How the tendon is driven: {kind: tension} (inputs N) or {kind: displacement, k_t (N/m) | E (Pa) "
              "and area (m^2), pretension (N)} (inputs: pull displacements, m); one kind per rod; null: tension "
              "(model), the model's tendon's drive (plant.tendons).")


def _check_limits(limits: tuple) -> None:
    if limits[1] is not None and not limits[1] > limits[0]:
        raise ValueError(f"limits: T_max {limits[1]} N must exceed T_min {limits[0]} N")


class Tendon(_Section):
    """One tendon from its start to its termination link through a routing point on every link between."""

    kind: Literal["tendon"] = Field("tendon", description="Entry kind: one tendon (the default), or segments.")
    offset: Float | None = Field(None, description="Offset from the centreline, m: planar signed (> 0 on the left: a "
                                 "positive tension turns the rod counterclockwise), spatial >= 0; null only for table routing.")
    angle: Float = Field(0.0, description="Angle of the routing point from the material d1 toward d2, rad (spatial only).")
    start: TendonPlace = Field("base", description=f"Where the routing starts ({PLACE_HELP}); a link: the tendon reaches "
                               "it inside the backbone.")
    end: TendonPlace = Field("tip", description=f"Termination link ({PLACE_HELP}).")
    routing: Routing = Field(default_factory=StraightRouting, description="Routing: straight, helical, converging or table.")
    limits: Limits = Field((0.0, None), description="Tension limits [T_min, T_max], N (T_min >= 0: the pretension; "
                           "T_max null: none).")
    drive: Drive | None = Field(None, description=DRIVE_HELP)

    @model_validator(mode="after")
    def _consistent(self) -> "Tendon":
        _check_limits(self.limits)
        if self.routing.kind == "table" and self.offset is not None:
            raise ValueError("offset: table routing takes its offsets from routing.offset; drop offset")
        if self.routing.kind != "table" and self.offset is None:
            raise ValueError(f"offset: {self.routing.kind} routing needs an offset (m)")
        return self


class TendonSegments(_Section):
    """Multi-segment shorthand: n tendons from the base per segment end; tendon k of segment s is s n + k.

    Each segment (by its termination) has n tendons at the given offsets (and angles), all from the base.
    """

    kind: Literal["segments"] = Field("segments", description="Entry kind (give it: the default entry is one tendon).")
    segments: tuple[TendonPlace, ...] = Field(min_length=1, max_length=64,
                                              description=f"Termination of each segment, base to tip ({PLACE_HELP}).")
    offsets: tuple[Float, ...] = Field(min_length=1, max_length=64,
                                       description="Offset of each tendon of a segment, m (planar: signed).")
    angles: tuple[Float, ...] | None = Field(None, min_length=1, max_length=64,
                                             description="Angle of each tendon of a segment, rad (spatial only).")
    limits: Limits = Field((0.0, None), description="Tension limits [T_min, T_max] of every tendon, N.")
    drive: Drive | None = Field(None, description="The drive of every tendon of the shorthand: " + DRIVE_HELP)

    @model_validator(mode="after")
    def _consistent(self) -> "TendonSegments":
        _check_limits(self.limits)
        if self.angles is not None and len(self.angles) != len(self.offsets):
            raise ValueError(f"angles: {len(self.angles)} values for {len(self.offsets)} offsets")
        return self

    def expand(self) -> tuple[Tendon, ...]:
        angles = self.angles or (0.0,) * len(self.offsets)
        return tuple(Tendon(offset=r, angle=a, end=e, limits=self.limits, drive=self.drive)
                     for e in self.segments for r, a in zip(self.offsets, angles))


TendonEntry = Annotated[Union[Annotated[Tendon, Tag("tendon")], Annotated[TendonSegments, Tag("segments")]],
                        Discriminator(_kind_or("tendon"))]
TENDONS_HELP = ("Routed tendons, the rod's actuators in list order when given (inputs: tensions, N, or pull "
                "displacements, m, of displacement-driven tendons): "
                "{offset, angle, start, end, routing: {kind: straight | helical | converging | table}, limits, drive}, "
                "or the shorthand {kind: segments, segments, offsets, angles, limits, drive}.")


def expand(entries) -> tuple[Tendon, ...]:
    """The tendons of a list of entries, the shorthands expanded in place."""
    out: list[Tendon] = []
    for e in entries:
        out.extend(e.expand() if isinstance(e, TendonSegments) else (e,))
    return tuple(out)


def routing_of(entries, N: int, where: str, place: Callable[..., int], from_N: int | None = None,
               spatial: bool = False, inherit: Routing | None = None) -> Routing:
    """The Routing of spec entries on a rod of N links (planar; spatial=True: a spatial rod's, offsets
    >= 0 at their angles). ``place(value, N, where, lowest)`` maps placements
    (rodrun.experiment.place); from_N: the entries are another rod's (the model's, for the plant), so
    integer link numbers move to the same arc-length fraction. inherit: the model's Routing, whose
    drives the tendons without a ``drive`` keep (the plant's); without it they are tension-driven."""
    tendons = expand(entries)

    def at(value, lowest, field):
        if value == "base":
            if lowest > 0:
                raise SpecError(f"{field}: 'base' is only a start (an end is a link 1..N)")
            return 0
        if from_N is not None and isinstance(value, int) and not isinstance(value, bool):
            value = value / from_N
        return place(value, N, field, lowest)

    starts = [at(t.start, 0, f"{where}[{k}].start") for k, t in enumerate(tendons)]
    ends = [at(t.end, 1, f"{where}[{k}].end") for k, t in enumerate(tendons)]
    for i, e in enumerate(entries):  # a shorthand's segments run base to tip: their ends strictly increase
        if isinstance(e, TendonSegments):
            links = [at(v, 1, f"{where}[{i}].segments[{j}]") for j, v in enumerate(e.segments)]
            if any(b <= a for a, b in zip(links, links[1:])):
                raise SpecError(f"{where}[{i}].segments: the segment ends must run base to tip (links strictly "
                                f"increasing), got links {links}")
    try:
        routing = (spatial_routing if spatial else planar_routing)(N, tendons, starts, ends)
    except ParameterError as err:  # 'tendons[k]...' -> 'model.tendons[k]...'
        raise SpecError(f"{where}{str(err)[len('tendons'):]}" if str(err).startswith("tendons") else f"{where}: {err}") from None
    return _with_drives(routing, tendons, where, inherit)


def _with_drives(routing: Routing, tendons, where: str, inherit: Routing | None) -> Routing:
    """The routing with its tendons' drives (rodrun.tendons.Routing's drive fields); one kind per rod."""
    rows = []  # per tendon: (kind, k_t, E area, pretension); NaN where the other stiffness is given
    for k, t in enumerate(tendons):
        d = t.drive
        if d is None and inherit is not None and k < inherit.m and inherit.drive != "tension":
            rows.append((inherit.drive, *(float(a[k]) for a in (inherit.k_t, inherit.EA, inherit.pretension))))
        elif d is None or d.kind == "tension":
            rows.append(("tension", np.nan, np.nan, 0.0))
        else:
            rows.append(("displacement", np.nan if d.k_t is None else d.k_t,
                         np.nan if d.E is None else d.E * d.area, d.pretension))
    kinds = [r[0] for r in rows]
    if len(set(kinds)) > 1:
        k = kinds.index(next(x for x in kinds if x != kinds[0]))
        raise SpecError(f"{where}[{k}].drive: all tendons of a rod share one drive kind; tendon 0 is "
                        f"{kinds[0]}-driven, tendon {k} {kinds[k]}-driven")
    if kinds[0] == "tension":
        return routing
    for k, t in enumerate(tendons):
        if tuple(t.limits) != (0.0, None):
            raise SpecError(f"{where}[{k}].limits: tension limits are for tension-driven tendons; a displacement "
                            f"drive's tension is max(0, pretension + k_t (d + l - l0)), got {list(t.limits)}")
    kt, ea, t0 = (np.array([r[i] for r in rows], float) for i in (1, 2, 3))
    return dataclasses.replace(routing, drive="displacement", k_t=kt, EA=ea, pretension=t0)


def routing_summary(routing: Routing, rod=None) -> list[dict[str, Any]]:
    """Per tendon: its routing points (node numbers; point j on link j, 0 the base), the offset at each
    (spatial: and the angle, rad from d1 toward d2), the tension limits and, given its rod, the drive
    (k_t, pretension and l0 of a displacement drive) (rodrun validate)."""
    drive = None if rod is None else routing_drive(rod, routing)
    out = []
    for k, (pts, lim) in enumerate(zip(routing.per_link(), routing.limits)):
        row = {"points": f"{pts[0][0]}..{pts[-1][0]}", "offsets_m": [round(r, 12) for _, r in pts]}
        if routing.spatial:
            row["angles_rad"] = [round(float(routing.angles[k, j]), 12) for j, _ in pts]
        row["limits_N"] = [float(lim[0]), float(lim[1]) if lim[1] < float("inf") else None]
        if rod is not None:
            row["drive"] = "tension" if drive is None else {
                "kind": "displacement", "k_t_N_per_m": float(drive.k_t[k]), "pretension_N": float(drive.T0[k]),
                "l0_m": float(drive.l0[k])}
        out.append(row)
    return out


def displacement_driven(entries: Any) -> bool:
    """Whether raw or parsed ``model.tendons`` entries ask for displacement drives (before validation: the
    spec's defaults that depend on it, e.g. ``sim.method: euler``)."""
    def kind(e: Any) -> Any:
        d = e.get("drive") if isinstance(e, dict) else getattr(e, "drive", None)
        return d.get("kind") if isinstance(d, dict) else getattr(d, "kind", None)
    return isinstance(entries, (list, tuple)) and any(kind(e) == "displacement" for e in entries)


def drive_problems(routing: Routing | None, controller_kind: str, method: str) -> list[str]:
    """Why a run cannot take the rod's displacement drives (docs/design-notes.md, "Displacement drives"):
    the closed loop's J through the drive is not built, and the drive's stiffness is implicit in the
    Euler step only."""
    if routing is None or routing.drive != "displacement":
        return []
    out = []
    if controller_kind != "open_loop":
        out.append("model.tendons[0].drive: a closed loop on displacement-driven tendons is not supported (its J "
                   "would be the output's response to the pulls); use controller.kind open_loop or tension drives")
    if method != "euler":
        out.append(f"sim.method: displacement-driven tendons (model.tendons[0].drive) step with euler (the drive's "
                   f"stiffness is implicit in the Euler step), got {method}")
    return out
