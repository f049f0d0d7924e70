"""YAML specs: read a file, apply ``--set`` overrides, validate into one :class:`Experiment`.

The schema itself is :mod:`rodrun.experiment` (one description of an experiment);
this module is only its YAML edge:

- :func:`read_spec_data`: the raw mapping of a spec file (or of the resolved spec
  attached to a run's MCAP), with limits against hostile input: at most
  ``MAX_SPEC_BYTES``, regular files only, duplicate keys rejected, YAML aliases
  capped and the expanded size bounded; dates stay text.
- :func:`apply_overrides`: ``--set a.b.c=VALUE`` (VALUE is YAML) with the
  user's intent: setting a ``kind``/``shape`` switches that section to the new
  kind with its defaults (fields the new kind lacks are dropped, and said);
  ``null`` resets a field to its default unless null is a value of the field
  (``torque_limit: null`` = unlimited); ``list[i]`` or ``list.i`` sets an element.
- :func:`parse_spec` / :func:`load_spec`: validation; every error is listed,
  one line each ``<field>: <what is wrong> (got <value>)``, capped at 20.
- :func:`dump_resolved`, :func:`spec_hash`, :func:`json_schema` (the Markdown field reference,
  docs/spec.md, is made by :mod:`rodrun.schema_doc` from the same classes).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import re
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Union

import yaml
from pydantic import BaseModel, ValidationError

from .errors import SpecError
from .experiment import Experiment, tag_of
from .safeio import read_user_text
from .yamlio import MAX_SPEC_BYTES, PREVIEW_CHARS, parse_yaml, preview, require_document, short_key

MAX_LISTED = 20  # errors printed; the rest are counted
SPEC_KEYS = tuple(Experiment.model_fields)  # a spec's top-level sections (what makes a file a spec)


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
        text, source = read_user_text(path, "spec", SpecError, max_bytes=MAX_SPEC_BYTES), str(path)
    data = require_document(parse_yaml(text, source), source, known=SPEC_KEYS)  # never echoes a non-spec
    if path.suffix != ".mcap":
        data.setdefault("name", _name_from(path))
        ctrl = data.get("controller")
        torque = ctrl.get("torque") if isinstance(ctrl, dict) else None
        for section in [data.get("reference"), *(torque if isinstance(torque, list) else [torque])]:
            if isinstance(section, dict) and section.get("kind") == "csv" and isinstance(section.get("path"), str):
                csv = Path(section["path"])  # a data file named relative to the spec file
                if not csv.is_absolute():
                    section["path"] = str((path.parent / csv).resolve())
    return data


def _name_from(path: Path) -> str:
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem)
    return stem if stem and stem[0].isalnum() else f"run_{stem}"


# ------------------------------------------------------------- schema walk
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


# ---------------------------------------------------------------- overrides
_PART = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[-?\d+\])*)$")


def _split_path(path: str) -> list[str | int]:
    """'observer.sensed_nodes[0]' / 'disturbances.0.node' -> ['observer', 'sensed_nodes', 0] / [..., 0, 'node']."""
    parts: list[str | int] = []
    for chunk in path.split("."):
        if chunk.lstrip("-").isdigit():
            parts.append(int(chunk))
            continue
        match = _PART.match(chunk)
        if match is None:
            raise SpecError(f"--set {path}: {chunk!r} is not a field name or an index")
        parts.append(match.group(1))
        parts.extend(int(i) for i in re.findall(r"\[(-?\d+)\]", match.group(2)))
    return parts


def apply_overrides(data: dict, overrides: list[str] | tuple[str, ...]) -> list[str]:
    """Apply 'a.b.c=VALUE' overrides left to right (VALUE parsed as YAML) to a raw mapping, in place.

    Returns notes for the user (fields dropped by a kind switch, fields reset to defaults).
    Paths are checked against the schema: a path that names no field raises SpecError naming it.
    """
    notes: list[str] = []
    for item in overrides:
        path, sep, text = item.partition("=")
        path = path.strip()
        if not sep or not path:
            raise SpecError(f"--set {preview(item)}: expected PATH=VALUE, e.g. controller.beta=0.2")
        value = parse_yaml(text, f"--set {path}")
        _set_path(data, path, value, notes)
    return notes


def _set_path(data: dict, path: str, value: Any, notes: list[str]) -> None:
    _walk(path, _split_path(path), Experiment, data, "", value, notes)


def _walk(path: str, parts: list, cls: type, node: dict, where: str, value: Any, notes: list[str]) -> None:
    """Set parts (below section `cls`, whose raw mapping is `node`) to value."""
    key, rest = parts[0], parts[1:]
    if isinstance(key, int):
        raise SpecError(f"--set {path}: {where or '(top level)'} is not a list")
    fields = _fields(cls)
    here = f"{where}.{key}" if where else key
    if key not in fields:
        raise SpecError(f"--set {path}: {here} is not a spec field (expected one of: {', '.join(fields)})")
    field = fields[key]
    if not rest:
        _assign(node, key, value, field, here, notes)
        return
    element = _sequence_element(field.annotation)
    if element is not None and isinstance(rest[0], int):  # a list: the next part indexes it
        idx, rest = rest[0], rest[1:]
        seq = node.get(key)
        if seq is None and isinstance(field.default, tuple):
            seq = node[key] = _as_data(field.default)
        if not isinstance(seq, list) or not -len(seq) <= idx < len(seq):
            have = f"{len(seq)} elements" if isinstance(seq, list) else "none"
            raise SpecError(f"--set {path}: {here}[{idx}] does not exist (the spec has {have})")
        here += f"[{idx}]"
        if not rest:
            seq[idx] = value
            return
        members = _sections_in(element)
        if not members or not isinstance(seq[idx], dict):
            raise SpecError(f"--set {path}: {here} is a value, not a section (got a path below it)")
        _walk(path, rest, _member(members, seq[idx], None), seq[idx], here, value, notes)
        return
    members = _sections_in(field.annotation)
    if not members:
        raise SpecError(f"--set {path}: {here} is a value, not a section (got a path below it)")
    child = node.get(key)
    if child is None:
        child = node[key] = {}
    elif isinstance(child, str) and "kind" in _fields(members[0]):  # a bare-string kind (output)
        child = node[key] = {"kind": child}
    elif not isinstance(child, dict):
        raise SpecError(f"--set {path}: {here} is not a mapping in the spec (got {preview(child, PREVIEW_CHARS)})")
    default = field.default if field.default is not dataclasses.MISSING else None
    current = _member(members, child, default)
    tag = _tag_field(members) if len(members) > 1 else None
    if tag is not None and rest == [tag]:
        _switch_kind(child, members, current, value, here, notes)
        return
    if tag is not None and isinstance(rest[0], str) and rest[0] not in _fields(current):
        owners = [tag_of(m, tag) for m in members if rest[0] in _fields(m)]
        if owners:
            raise SpecError(f"--set {path}: {rest[0]} is a field of {here}.{tag} {' / '.join(owners)}, "
                            f"not of {tag_of(current, tag)} (switch first: --set {here}.{tag}={owners[0]})")
    _walk(path, rest, current, child, here, value, notes)


def _assign(node: dict, key: str, value: Any, field: _Field, here: str, notes: list[str]) -> None:
    if value is None and not _admits_none(field.annotation):
        node.pop(key, None)  # null resets a field that cannot be null to its default
        notes.append(f"{here}: reset to its default {preview(_as_data(field.default))}"
                     if field.default is not dataclasses.MISSING else f"{here}: unset (required)")
        return
    node[key] = value


def _switch_kind(node: dict, members: list[type], current: type, value: Any, here: str, notes: list[str]) -> None:
    """Set the tag of a union section; a different kind keeps only the fields the new kind has."""
    tag_field = _tag_field(members)
    new = next((m for m in members if tag_of(m, tag_field) == value), None)
    if new is None:
        node[tag_field] = value  # validation names the allowed kinds
        return
    if new is not current:
        keep = _fields(new)
        dropped = [k for k in node if k != tag_field and not (k in keep and _fits(keep[k].annotation, node[k]))]
        for k in dropped:
            del node[k]
        if dropped:
            notes.append(f"{here}: {tag_field} {tag_of(current, tag_field)} -> {value} drops "
                         f"{', '.join(dropped)} (not valid fields of {value}; its defaults apply)")
    node[tag_field] = value


def _fits(annotation: Any, value: Any) -> bool:
    """Whether a raw value validates as a field of this annotation (kept across a kind switch)."""
    from pydantic import TypeAdapter

    try:
        TypeAdapter(annotation).validate_python(value)
    except (ValidationError, ValueError, TypeError):
        return False
    return True


# ------------------------------------------------------------------ errors
def _format_loc(loc: tuple, data: Any = None) -> str:
    """Dotted field path of a pydantic error location: the schema is walked alongside, so union
    members (tags such as 'task_space', type names such as 'tuple[...]') are left out."""
    return _walk_loc(loc)[0]


def _walk_loc(loc: tuple) -> tuple[str, list[type]]:
    """(dotted path, the section classes at its end) of a pydantic error location."""
    parts: list[str] = []
    current: list[type] = [Experiment]  # the section class(es) at this point of the path
    for el in loc:
        if isinstance(el, int):
            parts.append(f"[{el}]")
            continue
        el = str(el)
        fields = next((_fields(c) for c in current if el in _fields(c)), None) if len(current) == 1 else None
        if fields is None and len(current) > 1:
            tagged = [c for c in current if _tag_field(current) and tag_of(c, _tag_field(current)) == el]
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


def _relevant(errors: list[dict]) -> list[dict]:
    """Drop a union branch's bare type mismatch when another error says more about the same field
    (torque_limit: [5, -1] is 'element 1 must be > 0', not also 'should be a number')."""
    locs = [_format_loc(tuple(e["loc"])) for e in errors]
    typed = [e["type"].endswith(_TYPE_ERRORS) for e in errors]
    return [e for i, e in enumerate(errors) if not typed[i] or not any(
        j != i and locs[j].startswith(locs[i]) and (locs[j] != locs[i] or not typed[j]) for j in range(len(errors)))]


def _error_line(err: dict, data: Any) -> list[str]:
    kind = err["type"]
    loc = _format_loc(tuple(err["loc"]), data)
    if kind == "value_error" and err.get("loc") == () and isinstance(err.get("ctx", {}).get("error"), SpecError):
        return str(err["ctx"]["error"]).split("\n")  # the cross-field checks of rodrun.experiment.resolve
    if kind in ("extra_forbidden", "unexpected_keyword_argument"):
        where, current = _walk_loc(tuple(err["loc"])[:-1])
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


def format_validation_error(err: ValidationError, data: Any = None) -> str:
    """Every error, one line each ('<field path>: <message> (got <value>)'), at most MAX_LISTED."""
    lines: list[str] = []
    for e in _relevant(err.errors(include_url=False)):
        for line in _error_line(e, data):
            if line not in lines:
                lines.append(line)
    shown = lines[:MAX_LISTED]
    if len(lines) > MAX_LISTED:
        shown.append(f"(+{len(lines) - MAX_LISTED} more)")
    return "\n".join(shown)


# ------------------------------------------------------------------ loading
def parse_spec(data: Any, source: str = "spec") -> Experiment:
    """Validate a raw mapping into an Experiment (SpecError listing every problem)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise SpecError(f"{source}: expected a mapping of spec fields at the top level, got {type(data).__name__}")
    try:
        return Experiment.model_validate(data)
    except ValidationError as err:
        raise SpecError(format_validation_error(err, data)) from None


def load(path: str | Path | None, overrides: list[str] | tuple[str, ...] = ()) -> tuple[Experiment, list[str]]:
    """(experiment, notes of the overrides) of a spec file; path None = all defaults (the paper's circle)."""
    data = {} if path is None else read_spec_data(path)
    notes = apply_overrides(data, list(overrides or ()))
    return parse_spec(data, str(path) if path is not None else "spec"), notes


def load_spec(path: str | Path | None, overrides: list[str] | tuple[str, ...] = ()) -> Experiment:
    """Read, override and validate a spec. path None = all defaults (the paper's circle task)."""
    return load(path, overrides)[0]


def dump_resolved(exp: Experiment) -> str:
    """The spec as YAML with every default filled in; load_spec of it gives the same experiment."""
    return yaml.safe_dump(exp.model_dump(mode="json"), sort_keys=False, default_flow_style=None, width=100)


def spec_hash(exp: Experiment) -> str:
    """sha256 (hex) of dump_resolved(exp): the MCAP metadata's spec_sha256 of the same run."""
    return hashlib.sha256(dump_resolved(exp).encode()).hexdigest()


def experiment_from_yaml(text: str, source: str = "resolved spec") -> Experiment:
    """The Experiment of a resolved spec (a run's spec.resolved.yaml / MCAP attachment)."""
    return parse_spec(require_document(parse_yaml(text, source), source, known=SPEC_KEYS), source)


def json_schema() -> dict:
    """JSON Schema of the spec (rodrun schema)."""
    return Experiment.model_json_schema()
