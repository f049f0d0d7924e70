"""A tendon robot's fit parameters: ``model.tendons.<k>.<field>`` (k = 1..nt, list order; rodrun.fit.tendon).

The names follow the spec's own fields (rodrun.tendon_spec.Tendon) and are written back into them:

==========================================  ===============================================  ==========
``model.tendons.<k>.offset``                the offset, m: straight and helical (constant),   planar
                                            converging (at the start; the offset is linear    signed,
                                            in arc length to ``routing.end_offset``)          spatial >= 0
``model.tendons.<k>.routing.end_offset``    a converging tendon's offset at its termination   m
``model.tendons.<k>.routing.offset.<j>``    entry j (1..n) of a table tendon's offsets        m
``model.tendons.<k>.routing.offset_scale``  a table tendon's whole profile times a factor     1
                                            (written back as the scaled table)
``model.tendons.<k>.drive.k_t``             a displacement-driven tendon's stiffness          N/m
                                            (written back as k_t; E and area are dropped)
``model.tendons.<k>.drive.pretension``      its tension at zero pull on the straight rod      N
==========================================  ===============================================  ==========

A table's entries are what the spec holds, so a fit can free any of them; but the entries of a long
table are seldom identified one by one from tip data (each moves the internal moment T r(s) over a
stretch of the rod only), and the usual error of a routing drawn from CAD is its radius, a common
factor: ``offset_scale`` is that one number (it excludes the table's entries in one fit). A name of a
field the tendon's routing kind or drive does not have is refused naming it (exit 2), as are the
``segments`` shorthand's tendons (their offsets are shared by segments).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from ..errors import ParameterError

#: the fittable tendon names (rodrun.fit.openloop's list of parameters)
NAMES = ("model.tendons.<k>.offset", "model.tendons.<k>.routing.end_offset", "model.tendons.<k>.routing.offset.<j>",
         "model.tendons.<k>.routing.offset_scale", "model.tendons.<k>.drive.k_t",
         "model.tendons.<k>.drive.pretension")
_NAME = re.compile(r"^model\.tendons\.([0-9]+)\.(.+)$")
_FIELD = re.compile(r"^(offset|routing\.end_offset|routing\.offset\.([0-9]+)|routing\.offset_scale|drive\.k_t"
                    r"|drive\.pretension)$")
#: which routing kinds have which field (the drive's fields: displacement drives)
_KINDS = {"offset": ("straight", "helical", "converging"), "routing.end_offset": ("converging",),
          "routing.offset": ("table",), "routing.offset_scale": ("table",)}


@dataclass(frozen=True)
class TendonField:
    """One tendon parameter: tendon k (0-based), field ('offset', 'end_offset', 'table', 'scale', 'k_t',
    'pretension'), table entry j (0-based) or None, its spec value, lower bound and unit."""

    k: int
    field: str
    j: int | None
    value: float
    lower: float
    unit: str


def tendon_field(name: str, rod) -> TendonField | None:
    """The TendonField of ``model.tendons.<k>.<field>``; None for a name outside model.tendons;
    ParameterError (naming it) for a rod without tendons, k out of range, a field the tendon's
    routing or drive does not have, or a shorthand's tendon."""
    match = _NAME.match(name)
    if match is None:
        return None
    if not hasattr(rod, "routing"):
        raise ParameterError(f"--params: {name}: the model has no tendons (model.tendons is empty)")
    k = int(match.group(1))
    if not 1 <= k <= rod.m:
        raise ParameterError(f"--params: {name}: tendon {k} is not in 1..{rod.m} (model.tendons in list order)")
    field = _FIELD.match(match.group(2))
    if field is None:
        raise ParameterError(f"--params: {name}: not a fittable tendon parameter (one of: {', '.join(NAMES)})")
    if rod.shorthand:
        raise ParameterError(f"--params: {name}: model.tendons uses the segments shorthand (offsets shared by "
                             "segments); write the tendons one by one to fit them")
    t = rod.tendons[k - 1]
    kind = getattr(t.routing, "kind", "straight")
    key = "routing.offset" if field.group(2) is not None else field.group(1)
    lower = 0.0 if rod.spatial else float("-inf")  # a spatial offset is >= 0 (the angle gives the side)
    if key.startswith("drive."):
        drive = getattr(t, "drive", None)
        if getattr(drive, "kind", "tension") != "displacement":
            raise ParameterError(f"--params: {name}: tendon {k} is tension-driven (its inputs are tensions, N); "
                                 f"{key} is a displacement drive's (model.tendons[{k - 1}].drive.kind: displacement)")
        if key == "drive.k_t":
            value = rod.drive.k_t[k - 1]  # given, or E area / l0 on the model rod
            return TendonField(k - 1, "k_t", None, float(value), 0.0, "N/m")
        return TendonField(k - 1, "pretension", None, float(drive.pretension), 0.0, "N")
    if kind not in _KINDS[key]:
        has = [f"model.tendons.{k}.{f}" + (".<j>" if f == "routing.offset" else "") for f, kinds in _KINDS.items()
               if kind in kinds]
        raise ParameterError(f"--params: {name}: tendon {k} has {kind} routing, which has no such field (its "
                             f"offsets: {', '.join(has)})")
    if key == "offset":
        return TendonField(k - 1, "offset", None, float(t.offset), lower, "m")
    if key == "routing.end_offset":
        return TendonField(k - 1, "end_offset", None, float(t.routing.end_offset), lower, "m")
    if key == "routing.offset_scale":
        return TendonField(k - 1, "scale", None, 1.0, 0.0, "-")
    j = int(field.group(2))
    n = len(t.routing.offset)
    if not 1 <= j <= n:
        raise ParameterError(f"--params: {name}: tendon {k}'s table has entries 1..{n} (routing.offset)")
    return TendonField(k - 1, "table", j - 1, float(t.routing.offset[j - 1]), lower, "m")


def check_overlap(fields: list[TendonField], names: list[str]) -> None:
    """A table's offset_scale and its entries in one fit overlap (as model.EI and model.EI1): refused."""
    for f, n in zip(fields, names):
        if f.field == "scale" and any(g.k == f.k and g.field == "table" for g in fields):
            raise ParameterError(f"--params: {n} and tendon {f.k + 1}'s table entries (routing.offset.<j>) overlap: "
                                 "give one or the other")


def updated_tendons(tendons: tuple, values: dict[tuple[int, str, int | None], float]) -> tuple:
    """The tendons (rodrun.tendon_spec.Tendon) with parameter values written in, keyed (k, field, j)."""
    out = list(tendons)
    for k in sorted({key[0] for key in values}):
        t = out[k]
        mine = {(f, j): v for (kk, f, j), v in values.items() if kk == k}
        update: dict[str, Any] = {}
        routing = t.routing
        if ("offset", None) in mine:
            update["offset"] = mine[("offset", None)]
        if ("end_offset", None) in mine:
            routing = routing.model_copy(update={"end_offset": mine[("end_offset", None)]})
        table = [(j, v) for (f, j), v in mine.items() if f == "table"]
        if table or ("scale", None) in mine:
            offsets = list(routing.offset)
            for j, v in table:
                offsets[j] = v
            s = mine.get(("scale", None), 1.0)
            routing = routing.model_copy(update={"offset": tuple(s * r for r in offsets)})
        if routing is not t.routing:
            update["routing"] = routing
        drive = {f: v for (f, _), v in mine.items() if f in ("k_t", "pretension")}
        if drive:
            update["drive"] = t.drive.model_copy(update={**drive, **({"E": None, "area": None} if "k_t" in drive
                                                                      else {})})
        out[k] = t.model_copy(update=update)
    return tuple(out)


def write_back(entries: list, field: TendonField, value: float, path: str) -> None:
    """Write a fitted value into the k-th entry of the raw spec's model.tendons (fitted.yaml)."""
    from ..errors import SpecError

    k = field.k
    if not isinstance(entries, list) or len(entries) <= k or not isinstance(entries[k], dict):
        raise SpecError(f"model.tendons: expected a list of {k + 1} or more mappings to write {path} into")
    entry = entries[k]
    if field.field == "offset":
        entry["offset"] = value
        return
    if field.field in ("k_t", "pretension"):
        drive = entry.setdefault("drive", {"kind": "displacement"})
        drive[field.field] = value
        if field.field == "k_t":
            drive.pop("E", None)
            drive.pop("area", None)
        return
    routing = entry.get("routing")
    if not isinstance(routing, dict):
        raise SpecError(f"model.tendons[{k}].routing: expected a mapping to write {path} into")
    if field.field == "end_offset":
        routing["end_offset"] = value
    elif field.field == "table":
        table = list(routing["offset"])
        table[field.j] = value
        routing["offset"] = table
    else:  # scale: the table scaled (by the value at the start, 1)
        routing["offset"] = [value * float(r) for r in routing["offset"]]
