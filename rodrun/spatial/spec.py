"""The spec section of a spatial rod (issue 19, CLARIFICATIONS "Spatial rod"): ``model: {kind: spatial, ...}``.

Its own module so that rodrun.experiment can put :class:`SpatialModel` beside the planar ``Rod`` in a
``kind``-tagged union (planar the default) without this module importing the schema: it depends only
on the pydantic base ``Section`` and the placement helper, both imported lazily where a cycle could
form. :meth:`SpatialModel.rod` builds the :class:`~rodrun.spatial.model.SpatialRod`; every check of
the constants is there (one place), and :meth:`SpatialModel.derived` is what ``validate`` prints.

Precedence of the constants: a value given outright, else the one derived from ``section``, else the
default (EI, BI, rhoA, L, N: the planar rod's; GJ = EI / 1.3, BJ = BI GJ / EI, rhoJ = 2 rhoI; with an
EI pair, EI there is the pair's mean).
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, Strict

from .. import tendon_spec as _tendons
from ..errors import SpecError

Int = Annotated[int, Strict()]
Float = Annotated[float, Strict()]
Vec3 = tuple[Float, Float, Float]
Placement = Union[Literal["tip", "mid"], Int, Float]
AXES = {"d1": (1.0, 0.0, 0.0), "d2": (0.0, 1.0, 0.0), "d3": (0.0, 0.0, 1.0)}


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class SpatialBase(_Section):
    """Clamped base of a spatial rod."""

    position: Vec3 = Field((0.0, 0.0, 0.0), description="Node 0, m.")
    direction: Vec3 = Field((0.0, 0.0, 1.0), description="Initial tangent d3 at the base (any length > 0).")
    normal: Vec3 | None = Field(
        None, description="Material d1 at the base (made perpendicular to direction); null: +z made perpendicular "
                          "to direction, or +x when direction is within ~26 deg of the z axis.")


class CrossSection(_Section):
    """A solid or hollow circular section: derives EI, GJ, rhoA, rhoI, rhoJ."""

    E: Float = Field(gt=0, description="Young's modulus, Pa.")
    nu: Float | None = Field(None, gt=-1, lt=0.5, description="Poisson's ratio (G = E / (2 (1 + nu))); or give G.")
    G: Float | None = Field(None, gt=0, description="Shear modulus, Pa (instead of nu).")
    density: Float = Field(gt=0, description="kg/m^3.")
    outer_radius: Float = Field(gt=0, description="m.")
    inner_radius: Float = Field(0.0, ge=0, description="m (0: solid).")

    def constants(self) -> dict[str, float]:
        if (self.nu is None) == (self.G is None):
            raise SpecError("model.section: give exactly one of nu and G")
        if self.inner_radius >= self.outer_radius:
            raise SpecError(f"model.section.inner_radius = {self.inner_radius!r} must be < outer_radius = {self.outer_radius!r}")
        ro, ri = self.outer_radius, self.inner_radius
        A = math.pi * (ro ** 2 - ri ** 2)
        I = math.pi / 4 * (ro ** 4 - ri ** 4)  # noqa: E741
        G = self.G if self.G is not None else self.E / (2 * (1 + self.nu))
        return {"EI": self.E * I, "GJ": G * 2 * I, "rhoA": self.density * A, "rhoI": self.density * I,
                "rhoJ": self.density * 2 * I}


class MomentActuator(_Section):
    """Follower point moments on one link about axes of the link's own frame, one input per axis."""

    at: Placement = Field(description="The link: 'tip', 'mid', a fraction or a link number.")
    axes: tuple[Union[Literal["d1", "d2", "d3"], Vec3], ...] = Field(
        ("d1", "d2"), min_length=1, max_length=3, description="Body axes: d1, d2, d3 or a vector in the link frame.")


def _kind_is_required(schema: dict) -> None:
    """JSON Schema: a spatial model states its kind (an absent kind is the planar rod), so that an editor's
    oneOf over the rod kinds matches one of them."""
    schema["required"] = ["kind", *schema.get("required", [])]


class SpatialModel(_Section):
    """A spatial (3D) discrete Kirchhoff rod (issue 19)."""

    model_config = ConfigDict(json_schema_extra=_kind_is_required)

    kind: Literal["spatial"] = Field("spatial", description="Rod kind.")
    N: Int | None = Field(None, ge=1, le=100_000, description="Links; null: the planar default (20).")
    L: Float | None = Field(None, gt=0, description="Length, m; null: the planar default.")
    EI: Float | tuple[Float, Float] | None = Field(
        None, description="Bending stiffness, N m^2, or a pair (about d1, about d2); null: section or planar default.")
    GJ: Float | None = Field(None, gt=0, description="Torsional stiffness, N m^2; null: section, else EI / 1.3 (nu = 0.3).")
    BI: Float | None = Field(None, ge=0, description="Bending damping, N m^2 s; null: the planar default.")
    BJ: Float | None = Field(None, ge=0, description="Torsional damping, N m^2 s; null: BI GJ / EI.")
    rhoA: Float | None = Field(None, gt=0, description="Mass per length, kg/m; null: section or planar default.")
    rhoI: Float | None = Field(None, ge=0, description="Rotary inertia per length about d1, d2, kg m; null: section or 0.")
    rhoJ: Float | None = Field(None, description="Rotary inertia per length about d3, kg m (> 0); null: section, else 2 rhoI.")
    base: SpatialBase = Field(default_factory=SpatialBase, description="Clamped base.")
    gravity: Vec3 = Field((0.0, 0.0, 0.0), description="Gravitational acceleration, m/s^2.")
    section: CrossSection | None = Field(None, description="Derive the constants from a circular section.")
    actuators: Literal["bending"] | tuple[MomentActuator, ...] = Field(
        "bending", description="Follower moment inputs; 'bending': d1 and d2 at the tip and the mid link "
                               "(order tip d1, tip d2, mid d1, mid d2).")
    tendons: tuple[_tendons.TendonEntry, ...] = Field((), max_length=64, description=_tendons.TENDONS_HELP + " Spatial: "
                                                      "offset >= 0 at angle (rad, from d1 toward d2); the tendons "
                                                      "replace the moment actuators.")

    def derived(self) -> dict[str, Any]:
        """The rod's constants after section derivation and defaults (what validate prints)."""
        from ..model import RodParams

        planar = RodParams()
        sec = self.section.constants() if self.section is not None else {}
        pick = lambda name, default: getattr(self, name) if getattr(self, name) is not None else sec.get(name, default)  # noqa: E731
        EI = pick("EI", planar.EI)
        EI1, EI2 = (float(EI), float(EI)) if not isinstance(EI, tuple) else (float(EI[0]), float(EI[1]))
        EIm = 0.5 * (EI1 + EI2)
        GJ = pick("GJ", EIm / 1.3)
        BI = pick("BI", planar.BI)
        rhoI = pick("rhoI", planar.rhoI)
        return {"N": pick("N", planar.N), "L": pick("L", planar.L), "EI1": EI1, "EI2": EI2, "GJ": GJ, "BI": BI,
                "BJ": pick("BJ", BI * GJ / EIm), "rhoA": pick("rhoA", planar.rhoA), "rhoI": rhoI,
                "rhoJ": pick("rhoJ", 2.0 * rhoI)}

    def rod(self, N: int | None = None):
        """The SpatialRod (N overrides the section's, e.g. a plant's own N); errors name the field."""
        from ..errors import ParameterError
        from ..placement import place
        from .model import SpatialRod

        c = self.derived()
        if N is not None:
            c["N"] = N
        if not c["rhoJ"] > 0:
            raise SpecError(f"model.rhoJ = {c['rhoJ']!r}: a spatial rod needs rhoJ > 0 (give rhoJ, rhoI or section; "
                            "twist has no other inertia)")
        n = c["N"]
        if self.actuators == "bending":
            acts = None
        else:
            acts = []
            for k, a in enumerate(self.actuators):
                link = place(a.at, n, f"model.actuators[{k}].at")
                acts += [(link, AXES[ax] if isinstance(ax, str) else ax) for ax in a.axes]
        try:
            return SpatialRod(EI1=c["EI1"], EI2=c["EI2"], GJ=c["GJ"], BI=c["BI"], BJ=c["BJ"], rhoA=c["rhoA"],
                              rhoI=c["rhoI"], rhoJ=c["rhoJ"], L=c["L"], N=n, base_position=self.base.position,
                              base_direction=self.base.direction, base_normal=self.base.normal, gravity=self.gravity,
                              actuators=None if acts is None else tuple(acts))
        except ParameterError as e:
            raise SpecError(f"model: {e}") from None


class Load(_Section):
    """A static load on the plant, applied throughout (top-level ``loads``, both rod kinds): a dead force on
    a node and an optional dead moment on the link ending there, world frame."""

    at: Placement = Field(description="The node (force) and the link ending at it (moment): 'tip', 'mid', a fraction or 1..N.")
    force: tuple[Float, ...] = Field(min_length=2, max_length=3, description="N: [fx, fy] planar, [fx, fy, fz] spatial.")
    moment: Float | Vec3 | None = Field(None, description="N m: a scalar (about +z) planar, [mx, my, mz] spatial; null: none.")


def load_arrays(loads, rod) -> tuple:
    """(f_ext (N, d), l_ext) of a ``loads`` list on a rod (d = 2 planar, l_ext (N,); d = 3 spatial,
    l_ext (N, 3)); loads at the same place add. Wrong sizes for the rod's kind fail naming the entry."""
    import numpy as np

    from ..placement import place
    from .model import SpatialRod

    spatial = isinstance(rod, SpatialRod)
    d = 3 if spatial else 2
    f = np.zeros((rod.N, d))
    lm = np.zeros((rod.N, 3)) if spatial else np.zeros(rod.N)
    for i, ld in enumerate(loads):
        k = place(ld.at, rod.N, f"loads[{i}].at") - 1
        if len(ld.force) != d:
            raise SpecError(f"loads[{i}].force: a {'spatial' if spatial else 'planar'} rod takes {d} components, "
                            f"got {list(ld.force)}")
        f[k] += ld.force
        if ld.moment is not None:
            if spatial != isinstance(ld.moment, tuple):
                raise SpecError(f"loads[{i}].moment: a {'spatial rod takes [mx, my, mz]' if spatial else 'planar rod takes a scalar'}, "
                                f"got {ld.moment!r}")
            lm[k] += ld.moment
    return f, lm
