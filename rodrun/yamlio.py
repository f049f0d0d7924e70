"""YAML from users under limits, and error-message previews that never build more than they print.

A spec, a sweep file or a ``--set`` value is parsed by :func:`parse_yaml`: PyYAML's SafeLoader with
duplicate keys rejected, at most ``MAX_ALIASES`` aliases and ``MAX_NODES`` values after alias
expansion (a 330-byte alias bomb fails at once instead of expanding to gigabytes), YAML 1.2 floats
(``1e-3`` is a number) and dates kept as text. :func:`preview` shows any value in at most ~60
characters without serializing the rest.
"""

from __future__ import annotations

import re
from typing import Any, Callable, Collection

import yaml

from .errors import SpecError

MAX_SPEC_BYTES = 1 << 20  # 1 MiB: a spec is a few kB; anything larger is a mistake or an attack
MAX_ALIASES = 100  # YAML aliases per document
MAX_NODES = 200_000  # scalars + collections after alias expansion


#: characters of a value quoted in an error about a spec (an unknown field's value, a bad value)
PREVIEW_CHARS = 32


def require_document(data: Any, source: str, *, known: Collection[str], kind: str = "rodrun spec",
                     error: Callable[[str], Exception] = SpecError) -> dict:
    """``data`` (parsed YAML of the file ``source``) if it is recognisably a ``kind``, else one error line
    that names the file and says so, without its content.

    Recognisably a spec: a mapping (or an empty document) at least as many of whose top-level keys
    are ``known`` names (rodrun's sections) or close misspellings of them as are not. So ``/etc/shadow`` (every line a key), a
    kubeconfig or a CI file are "not a rodrun spec", and none of their keys or values (tokens) reach a
    terminal or a CI log; a spec with a typo or two is still a spec, and its errors quote at most a
    short preview (:data:`PREVIEW_CHARS`) of the values. Shared by every reader of user YAML:
    specs (:func:`rodrun.spec.read_spec_data`, so a sweep's ``base:`` too) and sweep files.
    """
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise error(f"{source}: not a {kind}: expected a mapping of fields at the top level, "
                    f"got {type(data).__name__}")
    import difflib

    known = list(known)
    ours = sum(1 for k in data if isinstance(k, str) and (  # a section, or a typo of one ("modle")
        k in known or difflib.get_close_matches(k, known, n=1, cutoff=0.8)))
    if ours < len(data) - ours:
        raise error(f"{source}: not a {kind} ({len(data) - ours} of its {len(data)} top-level keys are not "
                    f"{kind} fields; expected some of: {', '.join(known)}); its content is not shown")
    return data


def short_key(key: Any) -> str:
    """A mapping key for an error line: as written if short and printable, else a preview."""
    text = str(key)
    return text if len(text) <= PREVIEW_CHARS and text.isprintable() else preview(text, PREVIEW_CHARS)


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
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {preview(key, PREVIEW_CHARS)}", key_node.start_mark)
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
    problem = str(getattr(err, "problem", None) or str(err).splitlines()[0])
    problem = problem if len(problem) <= 80 else problem[:77] + "..."  # PyYAML quotes a token at most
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
