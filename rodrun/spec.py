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

The walk over the schema classes (fields, union tags, pydantic errors as one line per field path)
is :mod:`rodrun.schema_walk`, shared with :mod:`rodrun.experiment` and :mod:`rodrun.schema_doc`
without an import cycle.
"""

from __future__ import annotations

import contextvars

import dataclasses
import hashlib
import re
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from .errors import SpecError
from .experiment import Experiment
from .safeio import read_user_text
from .schema_walk import (
    _Field, _admits_none, _as_data, _fields, _member, _sections_in, _sequence_element, _tag_field,
    format_errors, tag_of,
)
from .yamlio import MAX_SPEC_BYTES, PREVIEW_CHARS, parse_yaml, preview, require_document

SPEC_KEYS = tuple(Experiment.model_fields)  # a spec's top-level sections (what makes a file a spec)


def read_spec_data(path: str | Path) -> dict:
    """The raw spec mapping of a YAML file, or of the resolved spec attached to a run's MCAP."""
    path = Path(path)
    if path.is_dir() and (path / "run.mcap").is_file():  # a run directory: its log (as every RUN argument)
        path = path / "run.mcap"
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
    model = data.get("model")
    token = _ROD_KIND.set(model.get("kind", "planar") if isinstance(model, dict) else "planar")
    try:
        _walk(path, _split_path(path), Experiment, data, "", value, notes)
    finally:
        _ROD_KIND.reset(token)


#: the rod kind of the spec being overridden: its reference is a planar or a spatial one (the same kinds)
_ROD_KIND: contextvars.ContextVar[str] = contextvars.ContextVar("rodrun_set_rod_kind", default="planar")


def _for_rod_kind(members: list[type]) -> list[type]:
    """The union members of the spec's rod kind (the spatial references share the planar ones' kind names)."""
    spatial = [m for m in members if m.__module__.endswith("references_spatial")]
    if not spatial:
        return members
    if _ROD_KIND.get() == "spatial":
        return spatial
    return [m for m in members if m not in spatial]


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
    members = _for_rod_kind(_sections_in(field.annotation))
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
    if tag is not None and not child and default is not None:
        # a section the spec leaves out takes its default's kind (observer.initial: arc), not the
        # union's first member: write that tag, so a field of the default kind can be set alone
        child[tag] = tag_of(current, tag)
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


def format_validation_error(err: ValidationError, data: Any = None) -> str:
    """Every error of validating an Experiment, one line each ('<field path>: <message> (got <value>)'),
    at most ``schema_walk.MAX_LISTED`` (``data`` is accepted for old callers and unused)."""
    return format_errors(err, Experiment)


# ------------------------------------------------------------------ loading
def parse_spec(data: Any, source: str = "spec", rods_only: bool = False) -> Experiment:
    """Validate a raw mapping into an Experiment (SpecError listing every problem)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise SpecError(f"{source}: expected a mapping of spec fields at the top level, got {type(data).__name__}")
    try:
        return Experiment.model_validate(data, context={"rods_only": rods_only})
    except ValidationError as err:
        raise SpecError(format_validation_error(err, data)) from None


def load(path: str | Path | None, overrides: list[str] | tuple[str, ...] = ()) -> tuple[Experiment, list[str]]:
    """(experiment, notes of the overrides) of a spec file; path None = all defaults (the paper's circle)."""
    data = {} if path is None else read_spec_data(path)
    notes = apply_overrides(data, list(overrides or ()))
    return parse_spec(data, str(path) if path is not None else "spec"), notes


#: the rod sections: what rodrun statics and modes read (CLARIFICATIONS "Spatial rod")
ROD_KEYS = ("name", "model", "plant", "loads")


def load_rods(path: str | Path | None, overrides: list[str] | tuple[str, ...] = ()) -> Experiment:
    """The spec's rod sections only (name, model, plant, loads), resolved without the controller,
    reference, observer or time grid: those are dropped unread, so their checks never fail here."""
    data = {} if path is None else read_spec_data(path)
    apply_overrides(data, list(overrides or ()))
    source = str(path) if path is not None else "spec"
    if not isinstance(data, dict):
        return parse_spec(data, source)  # the one message for a non-mapping
    return parse_spec({k: v for k, v in data.items() if k in ROD_KEYS}, source, rods_only=True)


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
