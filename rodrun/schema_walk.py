"""Walking the spec's schema classes (pydantic sections and stdlib dataclasses) without knowing them.

What :mod:`rodrun.spec` (``--set`` paths, error lines), :mod:`rodrun.schema_doc` (docs/spec.md) and
:mod:`rodrun.experiment` (``replace``'s error lines) share: a section's fields, the members of a
tagged union and their tags, and pydantic errors as one line per field path below any section
class. It imports no schema module, so none of them import each other for it.
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from typing import Annotated, Any, Union

from pydantic import BaseModel, ValidationError

from .errors import SpecError
from .yamlio import PREVIEW_CHARS, preview, short_key

MAX_LISTED = 20  # errors printed; the rest are counted


def tag_of(cls: type, field: str = "kind") -> str:
    """The tag (default of its ``kind``/``shape`` field) of a union member class."""
    if isinstance(cls, type) and issubclass(cls, BaseModel):
        return cls.model_fields[field].default
    return next(f.default for f in dataclasses.fields(cls) if f.name == field)


def _unwrap(annotation: Any) -> Any:
    while typing.get_origin(annotation) is Annotated:
        annotation = typing.get_args(annotation)[0]
    return annotation


def _is_section(cls: Any) -> bool:
    return isinstance(cls, type) and (issubclass(cls, BaseModel) or dataclasses.is_dataclass(cls))


def _sections_in(annotation: Any) -> list[type]:
    """The section classes (pydantic models or dataclasses) an annotation can hold."""
    annotation = _unwrap(annotation)
    if typing.get_origin(annotation) in (Union, types.UnionType):
        return [c for a in typing.get_args(annotation) for c in _sections_in(a)]
    return [annotation] if _is_section(annotation) else []


def _admits_none(annotation: Any) -> bool:
    annotation = _unwrap(annotation)
    if annotation is type(None):
        return True
    return typing.get_origin(annotation) in (Union, types.UnionType) and any(
        _admits_none(a) for a in typing.get_args(annotation))


def _sequence_element(annotation: Any) -> Any | None:
    """The element annotation of a variable-length tuple/list field (through Optional), else None."""
    for a in [_unwrap(annotation)] + list(typing.get_args(_unwrap(annotation))):
        a = _unwrap(a)
        if typing.get_origin(a) in (tuple, list):
            args = typing.get_args(a)
            if typing.get_origin(a) is list or (len(args) == 2 and args[1] is Ellipsis):
                return args[0]
    return None


@dataclasses.dataclass
class _Field:
    annotation: Any
    default: Any  # the default value, or dataclasses.MISSING


@functools.lru_cache(maxsize=None)
def _fields(cls: type) -> dict[str, _Field]:
    """Name -> (annotation, default) of a section class (once per class: read, never mutated)."""
    if issubclass(cls, BaseModel):
        out = {}
        for name, f in cls.model_fields.items():
            default = f.default_factory() if f.default_factory is not None else (
                dataclasses.MISSING if f.is_required() else f.default)
            out[name] = _Field(f.annotation, default)
        return out
    hints = typing.get_type_hints(cls, include_extras=True)
    return {f.name: _Field(hints[f.name], f.default if f.default is not dataclasses.MISSING else (
        f.default_factory() if f.default_factory is not dataclasses.MISSING else dataclasses.MISSING))
        for f in dataclasses.fields(cls) if f.init}


def _tag_field(members: list[type]) -> str | None:
    for name in ("kind", "shape"):
        if all(name in _fields(m) for m in members):
            return name
    return None


def _member(members: list[type], node: Any, default: Any) -> type:
    """The member of a union that a raw mapping (or, absent, the default) selects."""
    if len(members) == 1:
        return members[0]
    field = _tag_field(members)
    tag = node.get(field) if isinstance(node, dict) else None
    if tag is None:
        tag = getattr(default, field, None) if default is not None else None
    return next((m for m in members if tag_of(m, field) == tag), members[0])


def _as_data(value: Any) -> Any:
    """A default value as raw spec data (mappings and lists)."""
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if dataclasses.is_dataclass(value):
        return {f.name: _as_data(getattr(value, f.name)) for f in dataclasses.fields(value) if f.init}
    if isinstance(value, tuple):
        return [_as_data(v) for v in value]
    return value


# ------------------------------------------------------------------ errors
def _format_loc(loc: tuple, root: type) -> str:
    """Dotted field path of a pydantic error location below section ``root``: the schema is walked
    alongside, so union members (tags such as 'task_space', type names such as 'tuple[...]') are left out."""
    return _walk_loc(loc, root)[0]


def _loc_tag(cls: type, field: str) -> str:
    """A union member's tag as pydantic reports it: the spatial references (the same kinds as the plane's)
    are tagged 'spatial:<kind>' (rodrun.experiment.Reference)."""
    tag = tag_of(cls, field)
    return f"spatial:{tag}" if cls.__module__.endswith("references_spatial") else tag


def _walk_loc(loc: tuple, root: type) -> tuple[str, list[type]]:
    """(dotted path, the section classes at its end) of a pydantic error location below ``root``."""
    parts: list[str] = []
    current: list[type] = [root]  # the section class(es) at this point of the path
    for el in loc:
        if isinstance(el, int):
            parts.append(f"[{el}]")
            continue
        el = str(el)
        fields = next((_fields(c) for c in current if el in _fields(c)), None) if len(current) == 1 else None
        if fields is None and len(current) > 1:
            tagged = [c for c in current if _tag_field(current) and _loc_tag(c, _tag_field(current)) == el]
            if tagged:
                current = tagged  # a union member's tag: pick it, print nothing
                continue
            fields = next((_fields(c) for c in current if el in _fields(c)), None)
        if fields is None:
            continue  # a type name of a union member, not a field
        parts.append(("." if parts else "") + el)
        annotation = fields[el].annotation
        element = _sequence_element(annotation)
        current = _sections_in(annotation) + (_sections_in(element) if element is not None else [])
    return "".join(parts) or "(top level)", current


_TYPE_ERRORS = ("_type", "model_attributes_type", "union_tag_not_found")


def _relevant(errors: list[dict], root: type) -> list[dict]:
    """Drop a union branch's bare type mismatch when another error says more about the same field
    (torque_limit: [5, -1] is 'element 1 must be > 0', not also 'should be a number')."""
    locs = [_format_loc(tuple(e["loc"]), root) for e in errors]
    typed = [e["type"].endswith(_TYPE_ERRORS) for e in errors]
    return [e for i, e in enumerate(errors) if not typed[i] or not any(
        j != i and locs[j].startswith(locs[i]) and (locs[j] != locs[i] or not typed[j]) for j in range(len(errors)))]


def _error_line(err: dict, root: type) -> list[str]:
    kind = err["type"]
    loc = _format_loc(tuple(err["loc"]), root)
    if kind == "value_error" and err.get("loc") == () and isinstance(err.get("ctx", {}).get("error"), SpecError):
        return str(err["ctx"]["error"]).split("\n")  # the cross-field checks of rodrun.experiment.resolve
    if kind in ("extra_forbidden", "unexpected_keyword_argument"):
        where, current = _walk_loc(tuple(err["loc"])[:-1], root)
        name = short_key(err["loc"][-1])
        allowed = f" (expected one of: {', '.join(_fields(current[0]))})" if len(current) == 1 else ""
        where = name if where == "(top level)" else f"{where}.{name}"
        return [f"{where}: unknown field{allowed} (got {preview(err.get('input'), PREVIEW_CHARS)})"]
    if kind == "union_tag_invalid":
        ctx = err.get("ctx", {})
        field = "shape" if "straight" in str(ctx.get("expected_tags", "")) else "kind"
        loc = f"{loc}.{field}" if loc != "(top level)" else field
        return [f"{loc}: unknown {field} {preview(ctx.get('tag'), PREVIEW_CHARS)} (expected one of: {ctx.get('expected_tags')})"]
    if kind == "missing":
        return [f"{loc}: required field is missing"]
    msg = err["msg"].removeprefix("Value error, ")
    value = err.get("input")
    got = "" if isinstance(value, dict) else f" (got {preview(value, PREVIEW_CHARS)})"
    return [f"{loc}: {msg}{got}"]


def format_errors(err: ValidationError, root: type) -> str:
    """Every error of validating section class ``root``, one line each ('<field path>: <message>
    (got <value>)'), at most MAX_LISTED."""
    lines: list[str] = []
    for e in _relevant(err.errors(include_url=False), root):
        for line in _error_line(e, root):
            if line not in lines:
                lines.append(line)
    shown = lines[:MAX_LISTED]
    if len(lines) > MAX_LISTED:
        shown.append(f"(+{len(lines) - MAX_LISTED} more)")
    return "\n".join(shown)
