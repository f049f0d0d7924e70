"""Sweep files: the YAML a user writes -> a validated :class:`SweepFile` -> a :class:`Sweep` of points.

A sweep file names a base spec and axes over any spec field, with the dotted paths and YAML
values of ``rodrun sim --set``::

    name: robustness                 # optional; default: the file's stem
    base: ../circle.yaml             # relative to this file, or absolute
    set: {sim.duration: 1.0}         # fixed overrides for every point (or a list of "PATH=VALUE")
    grid:                            # Cartesian product, first axis outermost
      plant.scale.stiffness: {logspace: [0.1, 10, 9]}    # or a list; also {linspace: [a, b, n]}
      controller.outer.kind: [sliding_mode, pd]
    zip:                             # paired lists of equal length (one axis together)
      controller.rate_hz: [500, 20000]
      sim.dt: [1.0e-4, 5.0e-5]
    random: {n: 0, seed: 0, axes: {plant.scale.density: {uniform: [0.9, 1.3]}}}  # normal: [mu, sigma]; log_uniform
    repeats: 1                       # seeds seed, seed + 1, ... of the base (after `set`) per point
    perturb:                         # optional: each point again with these fields moved by a few ulps
      fields: [observer.initial.tip_angle]   # float fields of the spec (swept or not)
      ulps: [-1, 1]                  # default; one extra run per field and ulp

The file is validated by the pydantic models below (``extra="forbid"``, finite numbers, strict
types: the validation style of :mod:`rodrun.experiment`); cross-field rules (equal zip lengths,
a field set twice, the point limit, duplicate values) are checked as the points are expanded.
Points are the product grid x zip rows x random samples x repeats x perturbations (perturbations
innermost); a point's overrides apply after ``set``, in that order, then ``name``. A *cell* is a
nominal point with its perturbed copies (``Point.cell``: the nominal point's index).
Every point is validated (:func:`validate_points`, ``rodrun.spec.load_spec``: every check of the
experiment) before anything runs, stopping at the first invalid ones.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Callable, Sequence, Union

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, ValidationError, model_validator

from .errors import RodrunError, SpecError
from .experiment import Float, Int  # the experiment's strict number types

MAX_POINTS = 100_000  # per sweep: validating them takes ~2 ms each; larger studies are split
MAX_ULPS = 1000  # |ulps| of a perturbation: a few ulps is the point; more is a different study
INVALID_LISTED = 3  # invalid points named in the error
INVALID_LOOKAHEAD = 20  # points checked after the first invalid one, for the others to list


class SweepError(SpecError):
    """A malformed sweep file or sweep directory (names the file and the key); exit 2."""


# ------------------------------------------------------------- YAML values
def _number_text(v: float) -> str:
    if math.isnan(v) or math.isinf(v):
        return ".nan" if math.isnan(v) else (".inf" if v > 0 else "-.inf")
    text = repr(float(v))
    mantissa, e, exponent = text.partition("e")
    if e:  # PyYAML (YAML 1.1) reads a float only with a dot and a signed exponent: 1e-05 -> 1.0e-05
        if "." not in mantissa:
            mantissa += ".0"
        if exponent[0] not in "+-":
            exponent = "+" + exponent
        text = f"{mantissa}e{exponent}"
    return text


def yaml_value(value: Any) -> str:
    """A value as flow-style YAML text that ``yaml.safe_load`` reads back exactly (for --set)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return _number_text(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a YAML double-quoted scalar
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(yaml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))}: {yaml_value(v)}" for k, v in value.items()) + "}"
    if hasattr(value, "item"):  # a numpy scalar
        return yaml_value(value.item())
    raise SweepError(f"cannot write {value!r} ({type(value).__name__}) as a spec value")


def short(value: Any, limit: int = 40) -> str:
    """A value for an error message, at most ``limit`` characters."""
    from .yamlio import preview

    return preview(value, limit) if not isinstance(value, str) else (value if len(value) <= limit else value[: limit - 3] + "...")


# ------------------------------------------------------ the file's schema
Count = Annotated[Int, Field(ge=1, le=MAX_POINTS)]


class _Part(BaseModel):
    """Base of every part of a sweep file: frozen, unknown keys rejected, no inf/nan."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Linspace(_Part):
    """``{linspace: [start, stop, count]}``: count evenly spaced values, endpoints included."""

    linspace: tuple[Float, Float, Count]


class Logspace(_Part):
    """``{logspace: [start, stop, count]}``: count log-spaced values between the endpoints (not exponents)."""

    logspace: tuple[Float, Float, Count]

    @model_validator(mode="after")
    def _positive(self) -> "Logspace":
        if not (self.logspace[0] > 0 and self.logspace[1] > 0):
            raise ValueError(f"logspace needs start and stop > 0, got {list(self.logspace)}")
        return self


def _values_tag(v: Any) -> str | None:
    if isinstance(v, list):
        return "list"
    if isinstance(v, dict) and len(v) == 1 and next(iter(v)) in ("linspace", "logspace"):
        return next(iter(v))
    return None


AxisValues = Annotated[
    Union[Annotated[list[Any], Tag("list"), Field(min_length=1, max_length=MAX_POINTS)],
          Annotated[Linspace, Tag("linspace")], Annotated[Logspace, Tag("logspace")]],
    Discriminator(_values_tag, custom_error_type="axis_values",
                  custom_error_message="expected a list of values or {linspace|logspace: [start, stop, count]}"),
]


class Uniform(_Part):
    uniform: tuple[Float, Float]

    @model_validator(mode="after")
    def _check(self) -> "Uniform":
        a, b = self.uniform
        if not a < b:
            raise ValueError(f"uniform needs low < high, got {list(self.uniform)}")
        if not math.isfinite(b - a):
            raise ValueError(f"uniform [{a!r}, {b!r}]: high - low overflows a float")
        return self


class Normal(_Part):
    normal: tuple[Float, Float]

    @model_validator(mode="after")
    def _check(self) -> "Normal":
        if not self.normal[1] >= 0:
            raise ValueError(f"normal needs [mean, std] with std >= 0, got {list(self.normal)}")
        return self


class LogUniform(_Part):
    log_uniform: tuple[Float, Float]

    @model_validator(mode="after")
    def _check(self) -> "LogUniform":
        if not 0 < self.log_uniform[0] < self.log_uniform[1]:
            raise ValueError(f"log_uniform needs 0 < low < high, got {list(self.log_uniform)}")
        return self


DISTRIBUTIONS = ("uniform", "normal", "log_uniform")


def _dist_tag(v: Any) -> str | None:
    return next(iter(v)) if isinstance(v, dict) and len(v) == 1 and next(iter(v)) in DISTRIBUTIONS else None


Distribution = Annotated[
    Union[Annotated[Uniform, Tag("uniform")], Annotated[Normal, Tag("normal")], Annotated[LogUniform, Tag("log_uniform")]],
    Discriminator(_dist_tag, custom_error_type="distribution",
                  custom_error_message="expected one of {uniform: [a, b]}, {normal: [mean, std]}, {log_uniform: [a, b]}"),
]


class Random(_Part):
    """Monte Carlo samples: ``n`` draws of every axis' distribution (seeded, in file order)."""

    n: Annotated[Int, Field(ge=0, le=MAX_POINTS)] = 0
    seed: Annotated[Int, Field(ge=0)] = 0
    axes: dict[str, Distribution] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _samples(self) -> "Random":
        if self.axes and self.n == 0:
            raise ValueError("random.axes are given but n is 0 (no samples)")
        return self


Ulps = Annotated[Int, Field(ge=-MAX_ULPS, le=MAX_ULPS)]


class Perturb(_Part):
    """Each point again with one field moved by a few ulps (``math.nextafter``), one run per field and ulp."""

    fields: tuple[str, ...] = Field(min_length=1, max_length=16)
    ulps: tuple[Ulps, ...] = Field((-1, 1), min_length=1, max_length=16)

    @model_validator(mode="after")
    def _check(self) -> "Perturb":
        if 0 in self.ulps:
            raise ValueError("ulps: 0 is the point itself (give nonzero steps, e.g. [-1, 1])")
        for what, items in (("fields", self.fields), ("ulps", self.ulps)):
            if len(set(items)) < len(items):
                raise ValueError(f"{what}: duplicate entries {list(items)}")
        return self


def _set_tag(v: Any) -> str | None:
    return "mapping" if isinstance(v, dict) else "list" if isinstance(v, list) else None


SetOverrides = Annotated[
    Union[Annotated[dict[str, Any], Tag("mapping")],
          Annotated[list[Annotated[str, Field(pattern=r"^[^=]+=")]], Tag("list")]],
    Discriminator(_set_tag, custom_error_type="set_overrides",
                  custom_error_message="expected a mapping {path: value} or a list of 'path=value'"),
]


class SweepFile(_Part):
    """A sweep file as written (see the module docstring); ``base`` is required unless given apart."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", max_length=100)] | None = None
    description: str = ""
    base: str | None = None
    set: SetOverrides | None = None
    grid: dict[str, AxisValues] | None = None
    zip: dict[str, AxisValues] | None = None
    random: Random | None = None
    repeats: Annotated[Int, Field(ge=1, le=MAX_POINTS)] = 1
    perturb: Perturb | None = None


SWEEP_KEYS = tuple(SweepFile.model_fields)


_TAGGED_AT = {"grid": 2, "zip": 2, "random": 3, "set": 1}  # where a union member's tag sits in a location


def _loc(loc: Sequence[Any]) -> str:
    """A pydantic location as the user's key path (``grid.plant.scale.stiffness.linspace[2]``):
    the union members' tags pydantic inserts are left out."""
    skip = _TAGGED_AT.get(loc[0]) if loc else None
    parts = []
    for i, el in enumerate(loc):
        if i == skip:
            continue
        parts.append(f"[{el}]" if isinstance(el, int) else ("." if parts else "") + str(el))
    return "".join(parts) or "(top level)"


def format_sweep_error(err: ValidationError) -> str:
    """The first problem of a sweep file, one line ``<key path>: <what is wrong> (got <value>)``."""
    e = err.errors(include_url=False)[0]
    where = _loc(e["loc"])
    if e["type"] == "extra_forbidden":
        if len(e["loc"]) == 1:
            return f"{where}: not a sweep key (expected one of: {', '.join(SWEEP_KEYS)})"
        return f"{where}: unknown key"
    if e["type"] == "missing":
        return f"{where}: required"
    msg = e["msg"].removeprefix("Value error, ")
    got = "" if e["type"] == "value_error" else f" (got {short(e.get('input'))})"
    return f"{where}: {msg}{got}"


# ------------------------------------------------------------------ points
@dataclass(frozen=True)
class Axis:
    """One swept spec field: its dotted path, how it is combined, and its values in order."""

    path: str
    kind: str  # "grid" | "zip" | "random"
    values: tuple
    distribution: dict | None = None  # random axes: {"uniform": [a, b]} etc.


@dataclass(frozen=True)
class Point:
    """One run of the sweep: index, directory label, swept values and the overrides that make it."""

    index: int
    label: str
    values: dict  # dotted path -> value (axes, plus "repeat"/"seed" with repeats, "perturbation" with perturb)
    overrides: tuple[str, ...]  # after the sweep's `set`
    cell: int = -1  # the index of the nominal point this one perturbs (its own index when nominal)

    @property
    def nominal(self) -> bool:
        return not self.values.get("perturbation")


@dataclass
class Sweep:
    """A parsed sweep file, expanded into points (not yet validated against the spec schema)."""

    name: str
    source: Path
    text: str
    base: Path
    set: tuple[str, ...]
    axes: list[Axis]
    repeats: int
    points: list[Point]
    description: str = ""
    perturb: Perturb | None = None

    @property
    def columns(self) -> list[str]:
        """The swept-value columns of the summary, in order."""
        cols = [a.path for a in self.axes]
        if self.repeats > 1:
            cols += ["repeat", "seed"]
        if self.perturb is not None:
            cols.append("perturbation")
        return cols

    def to_json(self) -> dict:
        return {
            "format": 1,
            "name": self.name,
            "source": str(self.source),
            "base": str(self.base),
            "set": list(self.set),
            "repeats": self.repeats,
            "perturb": self.perturb.model_dump(mode="json") if self.perturb else None,
            "axes": [{"path": a.path, "kind": a.kind, "values": list(a.values),
                      **({"distribution": a.distribution} if a.distribution else {})} for a in self.axes],
            "columns": self.columns,
            "points": [{"index": p.index, "label": p.label, "values": p.values, "overrides": list(p.overrides),
                        "cell": p.cell} for p in self.points],
        }


def _fail(source: Path | str, where: str, message: str) -> SweepError:
    return SweepError(f"sweep {source}: {where}: {message}")


def _finite(source: Path, where: str, how: str, args: Any, values) -> tuple:
    import numpy as np

    if not np.all(np.isfinite(values)):
        raise _fail(source, where, f"{how} {short(list(args))}: the values overflow a float")
    return tuple(float(v) for v in values)


def _values(source: Path, where: str, spec: Any, unique: bool = True) -> tuple:
    """An axis' value list (validated by AxisValues); duplicate values are refused (``unique``)."""
    import numpy as np

    if isinstance(spec, list):
        values = tuple(spec)
    else:
        how = "linspace" if isinstance(spec, Linspace) else "logspace"
        a, b, n = getattr(spec, how)
        with np.errstate(all="ignore"):  # an overflow is refused below, not printed as a warning
            raw = np.linspace(a, b, n) if how == "linspace" else np.geomspace(a, b, n)
        values = _finite(source, where, how, [a, b, n], raw)
    if unique:
        _once(source, where, values, "value")
    return values


def _once(source: Path, where: str, values: Sequence, what: str) -> None:
    seen: set[str] = set()
    for v in values:
        key = json.dumps(v, sort_keys=True, default=str)
        if key in seen:
            raise _fail(source, where, f"{what} {short(v)} occurs twice (each point would run twice)")
        seen.add(key)


def _sample(source: Path, where: str, dist: Any, rng, n: int) -> tuple[tuple, dict]:
    import numpy as np

    how = next(iter(type(dist).model_fields))  # the model's one field: uniform, normal or log_uniform
    a, b = getattr(dist, how)
    with np.errstate(all="ignore"):
        if how == "uniform":
            values = rng.uniform(a, b, size=n)
        elif how == "normal":
            values = rng.normal(a, b, size=n)
        else:
            values = np.exp(rng.uniform(math.log(a), math.log(b), size=n))
    return _finite(source, where, how, [a, b], values), {how: [a, b]}


def _label_part(path: str, value: Any, short_names: dict[str, str]) -> str:
    if isinstance(value, dict) and "kind" in value:
        value = value["kind"]
    if isinstance(value, float):
        text = format(value, ".4g")
    elif isinstance(value, (str, int)):
        text = str(value)
    else:
        text = yaml_value(value)
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{short_names[path]}_{text.replace('+', '')}").strip("_")


def _short_names(paths: Sequence[str]) -> dict[str, str]:
    """Last path component per axis, or more components where two axes would share one."""
    out = {}
    for p in paths:
        parts = p.split(".")
        k = 1
        while k < len(parts) and sum(1 for q in paths if q.split(".")[-k:] == parts[-k:]) > 1:
            k += 1
        out[p] = "_".join(parts[-k:])
    return out


def nudged(value: float, ulps: int) -> float:
    """``value`` moved by ``ulps`` units in the last place (math.nextafter, |ulps| times)."""
    toward = math.inf if ulps > 0 else -math.inf
    for _ in range(abs(ulps)):
        value = math.nextafter(value, toward)
    return value


def _field(data: Any, path: str) -> tuple[Any, list[str]]:
    """(value at a dotted spec path ``a.b[0]`` / ``a.b.0`` of a dumped experiment, the ``kind``/``shape``
    overrides of the tagged sections on the way), or KeyError. Setting a section's tag to the
    value it has is a no-op that pins the section's kind for the ``--set`` walk."""
    node, prefix, tags = data, "", []
    for part in [p for p in re.split(r"\.|\[(\d+)\]", path) if p not in (None, "")]:
        if isinstance(node, dict):
            tag = next((t for t in ("kind", "shape") if t in node and t != part), None)
            if tag is not None and prefix:
                tags.append(f"{prefix}.{tag}={yaml_value(node[tag])}")
            node = node[part]
        elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        else:
            raise KeyError(path)
        prefix = f"{prefix}.{part}" if prefix else part
    return node, tags


def _base_spec(base_path: Path, set_overrides: tuple[str, ...], source: Path):
    """The validated base after `set` (for the seed of repeats and the unswept values a perturbation moves)."""
    from .spec import load_spec

    return spec_or_fail(lambda: load_spec(base_path, list(set_overrides)), source, "set")


def _base_path(source: Path, data: SweepFile, base: str | Path | None) -> Path:
    """The absolute base spec path; the file itself is read (kind, size, content) by rodrun.spec."""
    from .spec import read_spec_data

    if base is None:
        if data.base is None:
            raise _fail(source, "base", "the base spec file is required (a path)")
        try:
            path = Path(data.base).expanduser()
        except RuntimeError as err:  # ~nosuchuser/...
            raise _fail(source, "base", f"cannot expand {short(data.base)} ({err})") from None
        path = path if path.is_absolute() else source.resolve().parent / path
    else:
        path = Path(base)
    try:
        path = path.resolve()
    except (OSError, RuntimeError) as err:  # a symlink loop
        raise _fail(source, "base", f"cannot resolve {short(str(path), 80)} ({err})") from None
    spec_or_fail(lambda: read_spec_data(path), source, "base")  # a FIFO, a directory, /etc/shadow: said here
    return path


def parse_sweep_file(text: str, source: Path) -> SweepFile:
    """The validated sweep file of YAML text (SweepError naming the file and the key)."""
    from .yamlio import parse_yaml, require_document

    try:  # the spec's YAML limits (aliases, size), duplicate keys refused, YAML 1.2 floats (1e-4 is a number)
        data = parse_yaml(text, f"sweep {source}")
    except SpecError as err:
        raise SweepError(str(err)) from None
    # /etc/shadow or a kubeconfig given as a sweep file: one line naming it, none of its content
    data = require_document(data, f"sweep {source}", known=SWEEP_KEYS, kind="rodrun sweep file", error=SweepError)
    try:
        return SweepFile.model_validate(data)
    except ValidationError as err:
        raise SweepError(f"sweep {source}: {format_sweep_error(err)}") from None


def load_sweep(path: str | Path, *, text: str | None = None, base: str | Path | None = None,
               perturb: Perturb | dict | None = None) -> Sweep:
    """Parse and expand a sweep file into points (see the module docstring for the format).

    text/base: a stored copy of the sweep file and its absolute base path (``--resume``).
    perturb: replaces the file's ``perturb`` (``rodrun sweep --perturb``).
    Raises SweepError naming the file and the key for any malformed part.
    """
    import numpy as np

    from .yamlio import MAX_SPEC_BYTES

    source = Path(path)
    if text is None:  # regular files only (a FIFO or device is refused, never read), size-capped
        from .safeio import read_user_text

        text = read_user_text(source, "sweep", SweepError, max_bytes=MAX_SPEC_BYTES)
    data = parse_sweep_file(text, source)
    if perturb is not None:
        try:
            data = data.model_copy(update={"perturb": Perturb.model_validate(perturb) if isinstance(perturb, dict) else perturb})
        except ValidationError as err:
            raise SweepError(f"--perturb: {format_sweep_error(err)}") from None
    name = data.name or re.sub(r"[^A-Za-z0-9_.-]", "_", source.stem)
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
        raise _fail(source, "name", f"must be letters, digits, '_', '.', '-' (got {name!r})")
    base_path = _base_path(source, data, base)

    fixed = data.set or {}
    set_overrides = tuple(f"{k}={yaml_value(v)}" for k, v in fixed.items()) if isinstance(fixed, dict) else tuple(fixed)

    axes = [Axis(str(p), "grid", _values(source, f"grid.{p}", v)) for p, v in (data.grid or {}).items()]
    zip_axes = [Axis(str(p), "zip", _values(source, f"zip.{p}", v, unique=False)) for p, v in (data.zip or {}).items()]
    if len({len(a.values) for a in zip_axes}) > 1:
        lengths = ", ".join(f"{a.path}: {len(a.values)}" for a in zip_axes)
        raise _fail(source, "zip", f"lists must have equal lengths (got {lengths})")
    if zip_axes:  # a value may recur in one list; a whole row may not
        _once(source, "zip", list(zip(*(a.values for a in zip_axes))), "row")
    axes += zip_axes
    rnd = data.random or Random()
    rng = np.random.default_rng(rnd.seed)
    random_axes = []
    for p, dist in rnd.axes.items():  # drawn in file order: the same file gives the same samples
        values, d = _sample(source, f"random.axes.{p}", dist, rng, rnd.n)
        random_axes.append(Axis(str(p), "random", values, d))
    axes += random_axes

    seen: dict[str, str] = {o.partition("=")[0].strip(): "set" for o in set_overrides}
    for a in axes:
        if a.path in seen:
            raise _fail(source, f"{a.kind}.{a.path}", f"the field is already set by {seen[a.path]}")
        seen[a.path] = a.kind
    repeats = data.repeats
    if repeats > 1 and "seed" in seen:
        raise _fail(source, "repeats", f"repeats set the seed, which {seen['seed']} also sets")
    pert = data.perturb
    variants = 1 + (len(pert.fields) * len(pert.ulps) if pert else 0)

    count = math.prod(len(a.values) for a in axes if a.kind == "grid") * repeats * variants
    count *= len(zip_axes[0].values) if zip_axes else 1
    count *= rnd.n if random_axes else 1
    if count > MAX_POINTS:
        raise _fail(source, "grid", f"{count} points is over the limit of {MAX_POINTS} per sweep (split the study)")

    base_exp = _base_spec(base_path, set_overrides, source) if repeats > 1 or pert else None
    base_seed = base_exp.seed if base_exp is not None else 0
    unswept, pinned = {}, {}
    for f in (pert.fields if pert else ()):
        if f in seen and seen[f] == "set":
            raise _fail(source, "perturb.fields", f"{f} is fixed by set; perturb it there or sweep it")
        if f not in seen:
            try:
                unswept[f], pinned[f] = _field(base_exp.model_dump(mode="json"), f)
            except KeyError:
                unswept[f] = None
            if not _is_float(unswept[f]):
                raise _fail(source, "perturb.fields", f"{f} is not a number field of the base spec "
                            f"(got {short(unswept[f])})")
            if isinstance(unswept[f], int):  # the typed dump: an int is an integer field (model.N)
                raise _fail(source, "perturb.fields", f"{f} is an integer field: an ulp of it is not a number "
                            f"it can take (perturb a float field)")

    combos: list[list[tuple[str, Any]]] = [[]]
    for a in (a for a in axes if a.kind == "grid"):
        combos = [c + [(a.path, v)] for c in combos for v in a.values]
    if zip_axes:
        combos = [c + [(a.path, a.values[i]) for a in zip_axes] for c in combos for i in range(len(zip_axes[0].values))]
    if random_axes:
        combos = [c + [(a.path, a.values[i]) for a in random_axes] for c in combos for i in range(rnd.n)]
    named = [a.path for a in axes] + (["repeat"] if repeats > 1 else [])
    names = _short_names(named + [f for f in (pert.fields if pert else ()) if f not in named])
    width = max(4, len(str(count - 1)))
    points: list[Point] = []
    for combo in combos:
        for r in range(repeats):
            values = dict(combo)
            overrides = [f"{p}={yaml_value(v)}" for p, v in combo]
            parts = [_label_part(p, v, names) for p, v in combo]
            if repeats > 1:
                values.update(repeat=r, seed=base_seed + r)
                overrides.append(f"seed={base_seed + r}")
                parts.append(f"r{r}")
            cell = len(points)
            variants_of = [("", overrides, parts)]
            for f in (pert.fields if pert else ()):
                current = values.get(f, unswept.get(f))
                if not _is_float(current):
                    raise _fail(source, "perturb.fields", f"{f} is swept over non-number values (got {short(current)})")
                for u in pert.ulps:
                    tag = f"{f}{u:+d}ulp"
                    moved = [o for o in overrides if o.partition("=")[0] != f] + pinned.get(f, []) \
                        + [f"{f}={yaml_value(nudged(float(current), u))}"]
                    variants_of.append((tag, moved, parts + [f"{names[f]}_{'up' if u > 0 else 'down'}{abs(u)}ulp"]))
            for tag, ovr, prt in variants_of:
                index = len(points)
                vals = {**values, "perturbation": tag} if pert else values
                label = "-".join([f"{index:0{width}d}", *prt])[:100].rstrip("-_.")
                points.append(Point(index, label, vals, (*ovr, f"name={yaml_value(f'{name}.{label}')}"), cell))
    return Sweep(name=name, source=source, text=text, base=base_path, set=set_overrides, axes=axes,
                 repeats=repeats, points=points, description=str(data.description), perturb=pert)


def _is_float(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def spec_or_fail(make: Callable[[], Any], source: Path, where: str):
    """``make()``, with a spec error turned into one SweepError line naming the sweep file and key."""
    from .spec import format_validation_error

    try:
        return make()
    except ValidationError as err:
        raise _fail(source, where, format_validation_error(err)) from None
    except RodrunError as err:
        raise _fail(source, where, one_line(str(err))) from None


def one_line(text: str) -> str:
    return "; ".join(" ".join(ln.split()) for ln in text.splitlines() if ln.strip())


def validate_points(sweep: Sweep, points: Sequence[Point] | None = None) -> list:
    """The validated ExperimentSpec of every point (or of ``points``), in order; nothing runs.

    Stops at the first invalid point, checking at most INVALID_LOOKAHEAD more to name up to
    INVALID_LISTED of them: a 100,000-point sweep whose point 0 is bad fails at once. Raises
    SweepError naming the first invalid point (index, swept values, the spec error), the others
    found, and how many points were checked.
    """
    from .spec import format_validation_error, load_spec

    todo = sweep.points if points is None else points
    specs, bad = [], []
    checked = 0
    for p in todo:
        if bad and checked >= bad[0][0] + 1 + INVALID_LOOKAHEAD or len(bad) >= INVALID_LISTED:
            break
        checked += 1
        try:  # load_spec validates and resolves everything a run needs (every cross-field check)
            specs.append(load_spec(sweep.base, [*sweep.set, *p.overrides]))
        except ValidationError as err:
            bad.append((checked - 1, p, format_validation_error(err)))
        except RodrunError as err:
            bad.append((checked - 1, p, str(err)))
    if bad:
        _, p, why = bad[0]
        swept = ", ".join(f"{k}={short(v)}" for k, v in p.values.items() if k != "perturbation" or v) or "no swept values"
        others = f"; also invalid: point{'s' if len(bad) > 2 else ''} {', '.join(str(q.index) for _, q, _ in bad[1:])}" \
            if len(bad) > 1 else ""
        raise SweepError(f"sweep {sweep.source}: point {p.index} ({swept}): {one_line(why)}{others}; "
                         f"checked {checked} of {len(todo)} points; nothing was run")
    return specs
