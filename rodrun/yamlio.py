"""YAML from users under limits, and error-message previews that never build more than they print.

A spec, a sweep file or a ``--set`` value is parsed by :func:`parse_yaml`: PyYAML's SafeLoader with
duplicate keys rejected, at most ``MAX_ALIASES`` aliases and ``MAX_NODES`` values after alias
expansion (a 330-byte alias bomb fails at once instead of expanding to gigabytes), YAML 1.2 floats
(``1e-3`` is a number) and dates kept as text. :func:`preview` shows any value in at most ~60
characters without serializing the rest.
"""

from __future__ import annotations

import re
from typing import Any

import yaml

from .errors import SpecError

MAX_SPEC_BYTES = 1 << 20  # 1 MiB: a spec is a few kB; anything larger is a mistake or an attack
MAX_ALIASES = 100  # YAML aliases per document
MAX_NODES = 200_000  # scalars + collections after alias expansion


def preview(value: Any, limit: int = 60) -> str:
    """A short repr of any value that never builds more than ~limit characters (alias bombs)."""
    out: list[str] = []
    size = 0

    def emit(text: str) -> bool:
        nonlocal size
        out.append(text)
        size += len(text)
        return size < limit

    def walk(v: Any) -> bool:
        if isinstance(v, dict):
            if not emit("{"):
                return False
            for i, (k, x) in enumerate(v.items()):
                if (i and not emit(", ")) or not walk(k) or not emit(": ") or not walk(x):
                    return False
            return emit("}")
        if isinstance(v, (list, tuple)):
            if not emit("["):
                return False
            for i, x in enumerate(v):
                if (i and not emit(", ")) or not walk(x):
                    return False
            return emit("]")
        if isinstance(v, str):
            return emit(repr(v[:limit]))
        return emit(repr(v)[:limit])

    complete = walk(value)
    text = "".join(out)
    return text if complete and len(text) <= limit else text[: limit - 3] + "..."


class _SpecLoader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate keys, caps aliases and keeps dates as text."""

    def __init__(self, stream):
        super().__init__(stream)
        self._aliases = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_ALIASES:
                mark = self.peek_event().start_mark
                raise yaml.constructor.ConstructorError(
                    None, None, f"more than {MAX_ALIASES} YAML aliases (a spec needs none)", mark)
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


# dates and times stay strings (a run name like 2024-01-01 is text)
_SpecLoader.yaml_implicit_resolvers = {
    k: [(tag, rx) for tag, rx in v if tag != "tag:yaml.org,2002:timestamp"]
    for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()
}


# YAML 1.2 floats: PyYAML (YAML 1.1) reads 1e-3 and 2e-4 (no dot) as strings
_SpecLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _expanded_size(data: Any) -> int:
    """Number of values in `data` with shared (aliased) parts counted every time they occur."""
    memo: dict[int, int] = {}

    def size(v: Any) -> int:
        if not isinstance(v, (dict, list)):
            return 1
        key = id(v)
        if key not in memo:
            memo[key] = 0  # a cycle counts once
            items = list(v.keys()) + list(v.values()) if isinstance(v, dict) else v
            memo[key] = 1 + sum(size(x) for x in items)
        return memo[key]

    return size(data)


def _yaml_problem(err: yaml.YAMLError) -> str:
    mark = getattr(err, "problem_mark", None)
    problem = getattr(err, "problem", None) or str(err).splitlines()[0]
    return f"line {mark.line + 1}: {problem}" if mark is not None else str(problem)


def parse_yaml(text: str, source: str) -> Any:
    """YAML text -> Python data under the spec limits (SpecError naming `source`)."""
    if len(text) > MAX_SPEC_BYTES:
        raise SpecError(f"{source}: {len(text)} characters is over the {MAX_SPEC_BYTES >> 20} MiB spec limit")
    try:
        data = yaml.load(text, Loader=_SpecLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as err:
        raise SpecError(f"{source}: not valid YAML ({_yaml_problem(err)})") from None
    except RecursionError:
        raise SpecError(f"{source}: nested too deeply") from None
    if _expanded_size(data) > MAX_NODES:
        raise SpecError(f"{source}: expands to more than {MAX_NODES} values (YAML aliases?)")
    return data
