"""Baselines (``rodrun check``): a file of per-metric values and tolerances, validated by pydantic
models, and the comparison of a run's metrics with it.

The circle task has two steady S-shape branches (the mid-rod bulges left or right of the
base-to-tip chord) and round-off at the 1-ulp level picks one; they differ by 3-26 % in the
tracking and torque metrics while each branch reproduces to well under 1 %. So a baseline keeps
per-branch ``values`` (and may keep per-branch tolerances) and :func:`check` compares a run with
the values of the branch it took (``shape_branch``).

Tolerances come from a measured round-off spread by :data:`TOLERANCE_RULE`
(:func:`derive_baseline`, run by benchmarks/baseline_variation.py), or, for a baseline made from
one run by ``check --update``, by :data:`NEW_BASELINE_RULE`. A baseline also records the run
conditions its numbers depend on (:data:`CONDITIONS`: rod kind, duration, step, N, window); a run
under other conditions is refused (:class:`NotComparableError`, exit 2), not reported as a regression.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Mapping, Optional, Union

import pydantic
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .definitions import BRANCHED_METRICS, BY_NAME, NUMERIC_METRICS, UNCHECKED_METRICS, BaselineError, fmt_value

__all__ = ["BaselineError", "CONDITIONS", "CheckReport", "CheckRow", "NEW_BASELINE_RULE",
           "NotComparableError", "REL_FLOOR", "SAFETY", "SETTLE_FLOOR_PERIODS", "TOLERANCE_RULE", "assert_comparable",
           "baseline_branches", "check", "conditions_of", "derive_baseline", "load_baseline", "new_baseline",
           "report_table", "round_up", "tolerance", "update_baseline", "validate_baseline", "write_baseline"]

MAX_BASELINE_BYTES = 1 << 20


class NotComparableError(BaselineError):
    """The run was made under other conditions (rod kind, duration, step, N, window) than the baseline's numbers."""


# ------------------------------------------------------------------ the rules
SAFETY = 3.0  # x the measured round-off half-range
REL_FLOOR = 1e-3  # smallest rel_tol: 10x the 1e-4 reproduction of a checked-in value across machines
SETTLE_FLOOR_PERIODS = 10  # smallest settle_time abs_tol, in control periods (it is one sample's time)
MIN_BRANCH_RUNS = 5  # a branch with fewer round-off variants takes the largest spread of all branches
TOLERANCE_RULE = (
    "round-off rule (rodrun.metrics.baselines.derive_baseline; benchmarks/baseline_variation.py): run the spec "
    "unchanged, repeated, with model.base.theta and plant.scale.density each moved by -8..+8 ulp, and at a few of "
    "those points uncompiled (RODRUN_NO_JIT=1); put each run on its S-shape branch; per branch b and metric the "
    "value v_b is the midpoint of the variants' range and h_b its half-range (a branch with fewer than "
    f"{MIN_BRANCH_RUNS} variants takes the largest h/|v| of all branches); rel_tol_b = max({SAFETY:g} h_b / |v_b|, "
    f"{REL_FLOOR:g}) rounded up to two significant digits; settle_time (a threshold-crossing time) abs_tol_b = "
    f"max({SAFETY:g} h_b, {SETTLE_FLOOR_PERIODS} control periods) rounded up; a metric null or exactly 0 in every "
    "variant must stay so; status, steps, window_samples exact; sim_time to 1e-9 s; torque_peak(_time) "
    "(start-up transient), wall_time, realtime_factor (machine) not checked")
NEW_REL_TOL = 0.01
NEW_SETTLE_REL_TOL = 0.1
NEW_BASELINE_RULE = (
    "new-baseline rule (rodrun.metrics.baselines.new_baseline, one run, so no measured spread): status, steps and "
    "window_samples exact; sim_time to 1e-9 s; every other continuous metric per S-shape branch with "
    f"rel_tol {NEW_REL_TOL:g} (the within-branch round-off spread of the paper tasks is <= 0.8 %, "
    "benchmarks/baseline_variation.py, and a check must catch a 10 % change), settle_time "
    f"rel_tol {NEW_SETTLE_REL_TOL:g} (it is where the error last crosses the threshold during the transient: "
    "round-off moves it by up to 4 % on the circle); abs_tol 0 (an exact zero, e.g. sliding_rms of PD, stays "
    "exact); torque_peak, torque_peak_time, wall_time, realtime_factor not checked (start-up transient, "
    "machine). Replace them with measured ones: python benchmarks/baseline_variation.py SPEC --write FILE"
)


def round_up(x: float) -> float:
    """x rounded up to two significant digits (0 stays 0)."""
    if x <= 0:
        return 0.0
    e = math.floor(math.log10(x)) - 1
    return float(f"{math.ceil(x / 10**e - 1e-9) * 10**e:.2g}")


# ------------------------------------------------------------------ the file (pydantic models)
_STRICT = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)
NonNegative = Annotated[float, Field(ge=0)]
Why = Annotated[str, Field(min_length=1, pattern=r"\S", description="how the tolerance was chosen")]
#: a tolerance: one number for every branch, or one per branch
Tolerance = Union[NonNegative, dict[str, NonNegative]]


class StatusEntry(BaseModel):
    """metrics.status: must match exactly."""

    model_config = _STRICT
    value: Literal["completed", "diverged", "interrupted"]
    why: Why


class MetricEntry(BaseModel):
    """A numeric metric: a value (or one per S-shape branch), its tolerances and why they are what they are.

    A run passes if |now - value| <= max(abs_tol, rel_tol |value|); null must stay null."""

    model_config = _STRICT
    value: Optional[float] = None
    values: Optional[Annotated[dict[str, Optional[float]], Field(min_length=1)]] = None
    abs_tol: Tolerance
    rel_tol: Tolerance
    why: Why

    @model_validator(mode="after")
    def _one_kind_of_value(self) -> "MetricEntry":
        given = {"value", "values"} & self.model_fields_set
        if not given:
            raise ValueError("value is missing (or per-branch values)")
        if len(given) == 2:
            raise ValueError("give value or per-branch values, not both")
        for key in ("abs_tol", "rel_tol"):
            tol = getattr(self, key)
            if isinstance(tol, dict) and (self.values is None or set(tol) != set(self.values)):
                raise ValueError(f"per-branch {key} must name the branches of values")
        return self


class Baseline(BaseModel):
    """A baseline file (baselines/NAME.json)."""

    model_config = _STRICT
    spec: Optional[str] = Field(None, description="the spec the numbers come from")
    set: list[str] = Field(default_factory=list, description="--set overrides of the spec (check applies them)")
    note: Optional[str] = None
    rule: Optional[str] = Field(None, description="how the tolerances were derived")
    branches: dict[str, str] = Field(default_factory=dict, description="how each branch's values were obtained")
    conditions: dict[str, Any] = Field(default_factory=dict, description="run conditions of the numbers "
                                       "(CONDITIONS): a run under others is not comparable")
    metrics: Annotated[dict[str, dict[str, Any]], Field(min_length=1)]

    @model_validator(mode="after")
    def _known(self) -> "Baseline":
        if "status" not in self.metrics:
            raise ValueError("metrics.status is missing (every baseline pins the run status)")
        unknown = [n for n in self.metrics if n != "status" and n not in NUMERIC_METRICS]
        if unknown:
            raise ValueError(f"metrics.{unknown[0]}: unknown metric (known: status, {', '.join(NUMERIC_METRICS)})")
        bad = [k for k in self.conditions if k not in CONDITIONS]
        if bad:
            raise ValueError(f"conditions.{bad[0]}: unknown condition (known: {', '.join(CONDITIONS)})")
        return self


_TYPE_TAG = re.compile(r"^(constrained-|function-|dict\[|list\[|union\[|literal\[)|^(float|int|str|bool|none)$")


def _one_line(err: pydantic.ValidationError, where: str) -> str:
    """The first problem of a validation error as '<file>: <field path>: <what is wrong> (got ...)'."""
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"] if not _TYPE_TAG.search(str(p)))  # not pydantic's union tags
    path = f"{where}{'.' if ':' in where else ': '}{loc}" if loc else where
    if first["type"] == "missing":
        return f"{path} is missing"
    msg = first["msg"].removeprefix("Value error, ")
    got = "" if first["type"] == "value_error" else f" (got {first.get('input')!r:.60})"
    return f"{path}: {msg}{got}"


def validate_baseline(data: Any, source: str = "baseline") -> dict:
    """Validate a baseline dict by :class:`Baseline` and its entries by :class:`StatusEntry` /
    :class:`MetricEntry`; returns ``data``; BaselineError naming the file and the field otherwise."""
    if not isinstance(data, dict):
        raise BaselineError(f"{source}: top level must be a JSON object, got {type(data).__name__}")
    try:
        base = Baseline.model_validate(data)
    except pydantic.ValidationError as err:
        raise BaselineError(_one_line(err, source)) from None
    for name, entry in base.metrics.items():
        model = StatusEntry if name == "status" else MetricEntry
        try:
            model.model_validate(entry)
        except pydantic.ValidationError as err:
            raise BaselineError(_one_line(err, f"{source}: metrics.{name}")) from None
    return data


def load_baseline(path: str | Path) -> dict:
    """Read and validate a baseline JSON file through the safe reader (regular files, <= 1 MiB, content
    never echoed); BaselineError (one line, exit 2) on any problem."""
    from ..safeio import read_user_text

    path = Path(path)
    if not path.exists() and not path.is_symlink():
        raise BaselineError(f"baseline file not found: {path} (check --update creates it from a run)")
    text = read_user_text(path, "baseline", BaselineError, max_bytes=MAX_BASELINE_BYTES)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BaselineError(f"baseline {path} is not valid JSON: {exc.msg} at line {exc.lineno}") from None
    except RecursionError:
        raise BaselineError(f"baseline {path} is nested too deeply to be a baseline") from None
    return validate_baseline(data, str(path))


def write_baseline(path: str | Path, data: Mapping) -> Path:
    """Write a baseline atomically (rodrun.safeio.write_atomically: only a regular file or a new one, the old
    file whole if the write fails, every write error naming ``path``)."""
    from ..safeio import write_atomically

    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    return write_atomically(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"), "check --update")


# ------------------------------------------------------------------ conditions (comparability)
#: the run conditions a baseline's numbers depend on: a run under other ones is not comparable
CONDITIONS: tuple[str, ...] = ("model.kind", "sim.duration", "sim.dt", "model.N", "plant.N", "metrics.window")
#: the value of a condition that a baseline written before it was a condition implies (those are all planar)
IMPLIED_CONDITIONS: dict[str, Any] = {"model.kind": "planar"}


def conditions_of(exp: Any, metrics: Mapping | None = None) -> dict[str, Any]:
    """The :data:`CONDITIONS` of a run: from its resolved experiment (None: unknown) and its metrics (the
    window as used)."""
    out: dict[str, Any] = {}
    if exp is not None:
        out["model.kind"] = str(exp.model.kind)
        out["sim.duration"] = float(exp.sim.duration)
        out["sim.dt"] = float(exp.sim.dt)
        out["model.N"] = int(exp.model.N)
        out["plant.N"] = int(exp.resolved.plant.N)
        out["metrics.window"] = list(exp.metrics.window)
    if metrics is not None and isinstance(metrics.get("window"), list):
        out["metrics.window"] = list(metrics["window"])
    return out


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=0.0)
    return a == b


def assert_comparable(baseline: Mapping, conditions: Mapping[str, Any], *, run: str, source: str) -> None:
    """NotComparableError (exit 2) naming the first condition of the baseline that the run does not share (a
    baseline without model.kind is of a planar rod: :data:`IMPLIED_CONDITIONS`)."""
    given = baseline.get("conditions", {})
    implied = IMPLIED_CONDITIONS if baseline.get("metrics") else {}  # none for a baseline still to be created
    for key, expected in {**{k: v for k, v in implied.items() if k not in given}, **given}.items():
        if key in conditions and not _same(conditions[key], expected):
            raise NotComparableError(
                f"{run} is not comparable with baseline {source}: {key} is {fmt_value(conditions[key])} in the run, "
                f"{fmt_value(expected)} in the baseline (run the spec with the baseline's set, or make a new baseline)")


# ------------------------------------------------------------------ checking
@dataclass(frozen=True)
class CheckRow:
    metric: str
    baseline: Any
    now: Any
    tolerance: float | None  # effective max(abs_tol, rel_tol |value|); None for exact matches
    verdict: str  # "pass" | "FAIL"
    note: str = ""


@dataclass(frozen=True)
class CheckReport:
    rows: tuple[CheckRow, ...] = field(default_factory=tuple)
    branch: str | None = None  # the run's shape_branch, when the baseline keeps per-branch values
    known_branches: tuple[str, ...] = ()

    @property
    def passed(self) -> bool:
        return all(r.verdict == "pass" for r in self.rows)

    @property
    def failures(self) -> tuple[CheckRow, ...]:
        return tuple(r for r in self.rows if r.verdict != "pass")


def _tol(value: Any, branch: str | None) -> float:
    return float(value[branch]) if isinstance(value, Mapping) else float(value)


def tolerance(entry: Mapping, value: Any = None, branch: str | None = None) -> float:
    """Effective tolerance max(abs_tol, rel_tol |value|) of one baseline entry (value and branch: the run's
    branch's, for a per-branch entry)."""
    ref = entry.get("value") if value is None else value
    return max(_tol(entry["abs_tol"], branch), _tol(entry["rel_tol"], branch) * abs(float(ref)))


def baseline_branches(baseline: Mapping) -> tuple[str, ...]:
    """Branch names that a baseline has values for (union over its per-branch entries), in file order."""
    names: list[str] = []
    for entry in baseline["metrics"].values():
        for b in entry.get("values", {}) if isinstance(entry, Mapping) else ():
            if b not in names:
                names.append(b)
    return tuple(names)


def check(metrics: Mapping, baseline: Mapping) -> CheckReport:
    """Compare a metrics dict with a (validated) baseline.

    A numeric metric passes if ``|now - value| <= max(abs_tol, rel_tol * |value|)``;
    an entry with per-branch ``values`` is compared with the value (and tolerance)
    of the branch the run took (its ``shape_branch``), and fails, saying so, if the
    baseline has no values for that branch. A baseline value of null passes only if
    the metric is null now too (and vice versa); ``status`` must match exactly. A
    metric missing from ``metrics`` fails.
    """
    rows = []
    known = baseline_branches(baseline)
    branch = metrics.get("shape_branch") if known else None
    if known:
        if branch is None:
            why = "shape_branch" not in metrics and "the run's metrics have no shape_branch (recompute them from its run.mcap)"
            note = why or str(metrics.get("reasons", {}).get("shape_branch", "no branch"))
            rows.append(CheckRow("shape_branch", " | ".join(known), None, None, "FAIL", note))
        elif branch not in known:
            rows.append(CheckRow("shape_branch", " | ".join(known), branch, None, "FAIL",
                                 f"the run took branch {branch}, which the baseline has no values for "
                                 "(check --update with this run adds them)"))
        else:
            rows.append(CheckRow("shape_branch", " | ".join(known), branch, None, "pass"))
    for name, entry in baseline["metrics"].items():
        if "values" in entry:
            if branch not in entry["values"]:
                rows.append(CheckRow(name, None, metrics.get(name), None, "FAIL",
                                     f"no baseline value for branch {branch}"))
                continue
            ref = entry["values"][branch]
        else:
            ref = entry.get("value")
        if name not in metrics:
            rows.append(CheckRow(name, ref, None, None, "FAIL", "metric missing from the run"))
            continue
        now = metrics[name]
        if name == "status" or isinstance(ref, str):
            ok = now == ref
            rows.append(CheckRow(name, ref, now, None, "pass" if ok else "FAIL"))
            continue
        tol = tolerance(entry, ref, branch) if ref is not None else 0.0
        if ref is None or now is None:
            ok = ref is None and now is None
            note = "" if ok else str(metrics.get("reasons", {}).get(name, "undefined"))
            rows.append(CheckRow(name, ref, now, tol, "pass" if ok else "FAIL", note))
            continue
        diff = abs(float(now) - float(ref))
        ok = math.isfinite(diff) and diff <= tol
        rows.append(CheckRow(name, ref, now, tol, "pass" if ok else "FAIL"))
    return CheckReport(tuple(rows), branch=branch, known_branches=known)


# ------------------------------------------------------------------ making and updating baselines
def _number(value: Any) -> Any:
    return value if (value is None or isinstance(value, (str, int))) else float(value)


def _fixed_entries(metrics: Mapping) -> dict[str, dict]:
    """The entries every rule shares: steps and window_samples exact, sim_time reached."""
    entries: dict[str, dict] = {}
    for name in NUMERIC_METRICS:
        kind = BY_NAME[name].baseline
        if name not in metrics or kind not in ("exact", "reach"):
            continue
        if kind == "exact":
            entries[name] = {"value": _number(metrics[name]), "abs_tol": 0, "rel_tol": 0.0,
                             "why": f"exact: {BY_NAME[name].definition}"}
        else:
            entries[name] = {"value": _number(metrics[name]), "abs_tol": 1e-9, "rel_tol": 0.0,
                             "why": "the run must reach it; 1e-9 s absorbs the summation of the step"}
    return entries


def new_baseline(metrics: Mapping, *, spec: str | None = None, sets: list[str] | tuple[str, ...] = (),
                 source: str = "", conditions: Mapping[str, Any] | None = None) -> dict:
    """A baseline from one run's metrics, tolerances by :data:`NEW_BASELINE_RULE`.

    Continuous metrics get per-branch ``values`` keyed by the run's
    ``shape_branch`` (other branches are added by ``check --update`` with a run
    that takes them); a run without a branch (no plant shape) gets plain values.
    """
    branch = metrics.get("shape_branch")
    why = f"from {source or 'one run'}; {NEW_BASELINE_RULE}"
    entries: dict[str, dict] = {"status": {"value": str(metrics.get("status")), "why": "must match exactly"}}
    for name in NUMERIC_METRICS:
        if name not in metrics or BY_NAME[name].baseline != "branch":
            continue
        rel = NEW_SETTLE_REL_TOL if name == "settle_time" else NEW_REL_TOL
        entry: dict[str, Any] = {"abs_tol": 0.0, "rel_tol": rel, "why": why}
        value = _number(metrics[name])
        entries[name] = {"values": {branch: value}, **entry} if branch is not None else {"value": value, **entry}
    entries.update(_fixed_entries(metrics))
    return _assemble(spec, sets, f"created by rodrun check --update from {source or 'a run'}", NEW_BASELINE_RULE,
                     {branch: f"values from {source or 'the first run'}"} if branch is not None else {},
                     conditions or {}, entries, "new baseline")


def _assemble(spec, sets, note, rule, branches, conditions, entries, source) -> dict:
    data: dict[str, Any] = {}
    if spec is not None:
        data["spec"] = spec
    data["set"] = list(sets)
    data["note"] = note
    data["rule"] = rule
    if branches:
        data["branches"] = dict(branches)
    if conditions:
        data["conditions"] = dict(conditions)
    data["metrics"] = entries
    return validate_baseline(data, source)


def derive_baseline(variants: Mapping[str, Mapping], *, control_dt: float, spec: str | None = None,
                    sets: list[str] | tuple[str, ...] = (), conditions: Mapping[str, Any] | None = None,
                    note: str = "", context: Mapping[str, str] | None = None) -> dict:
    """A baseline from the metrics of round-off variants of one run ({variant name: metrics}), tolerances
    per metric and per branch by :data:`TOLERANCE_RULE`. ``context`` {metric: text} is appended to a
    metric's why (e.g. how far the regression probes land)."""
    branches: dict[str, list[str]] = {}
    for name, m in variants.items():
        branches.setdefault(str(m["shape_branch"]), []).append(name)
    statuses = {m["status"] for m in variants.values()}
    if len(statuses) != 1:
        raise BaselineError(f"the round-off variants end differently ({sorted(statuses)}): no baseline")
    status = statuses.pop()
    entries: dict[str, dict] = {"status": {"value": status, "why": f"must match exactly: every round-off variant {status}"}}
    for key in BRANCHED_METRICS:
        per: dict[str, list] = {b: [variants[n].get(key) for n in names] for b, names in branches.items()}
        if any(v is None for vals in per.values() for v in vals):
            if all(v is None for vals in per.values() for v in vals):
                entries[key] = {"values": {b: None for b in per}, "abs_tol": 0.0, "rel_tol": 0.0,
                                "why": "null in every round-off variant"}
            continue  # null in some variants only: not checkable
        mid = {b: (min(v) + max(v)) / 2 for b, v in per.items()}
        half = {b: (max(v) - min(v)) / 2 for b, v in per.items()}
        spread = {b: half[b] / abs(mid[b]) if mid[b] else 0.0 for b in per}
        widest = max(spread.values())
        for b in per:  # too few variants to tell a branch's own spread: the widest one
            if len(per[b]) < MIN_BRANCH_RUNS:
                spread[b], half[b] = widest, widest * abs(mid[b])
        txt = ", ".join(f"{b} {mid[b]:.6g} +-{spread[b] * 100:.2g} % ({len(per[b])} runs)" for b in per)
        if all(v == 0 for vals in per.values() for v in vals):
            entry = {"values": mid, "abs_tol": 0.0, "rel_tol": 0.0, "why": f"exactly 0 in every round-off variant ({txt})"}
        elif key == "settle_time":
            entry = {"values": mid, "abs_tol": {b: round_up(max(SAFETY * half[b], SETTLE_FLOOR_PERIODS * control_dt))
                                                for b in per}, "rel_tol": 0.0,
                     "why": f"round-off half-range {txt}; abs_tol = max({SAFETY:g} x half-range, "
                            f"{SETTLE_FLOOR_PERIODS} control periods) rounded up"}
        else:
            entry = {"values": mid, "abs_tol": 0.0,
                     "rel_tol": {b: round_up(max(SAFETY * spread[b], REL_FLOOR)) for b in per},
                     "why": f"round-off half-range {txt}; rel_tol = max({SAFETY:g} x half-range / value, "
                            f"{REL_FLOOR:g}) rounded up"}
        if context and context.get(key):
            entry["why"] += f"; {context[key]}"
        entries[key] = entry
    some = next(iter(variants.values()))
    if all(m.get("shape_branch") is None for m in variants.values()):  # no branches (a spatial rod): plain values
        for entry in entries.values():
            if "values" in entry:
                entry["value"] = entry.pop("values")["None"]
                for key in ("abs_tol", "rel_tol"):
                    if isinstance(entry[key], dict):
                        entry[key] = entry[key]["None"]
        described = {}
    else:
        described = {b: f"midpoint of the round-off variants {', '.join(n)}" for b, n in branches.items()}
    entries.update(_fixed_entries(some))
    return _assemble(spec, sets, note, TOLERANCE_RULE, described, conditions or {}, entries, "derived baseline")


def update_baseline(path: str | Path, metrics: Mapping, *, spec: str | None = None,
                    sets: list[str] | tuple[str, ...] = (), source: str = "",
                    conditions: Mapping[str, Any] | None = None) -> tuple[dict, list[str]]:
    """Rewrite a baseline's values from ``metrics`` (creating the file if it does not exist), atomically.

    An existing baseline keeps its tolerances and whys; per-branch entries get
    the value of the run's branch (added if new, with the largest tolerance the
    entry has for another branch), other branches are kept. Every metric the
    baseline lists must be present in ``metrics``, and the run must be comparable
    (its conditions). Returns the new baseline and notes of what was done.
    """
    path = Path(path)
    if not path.exists():
        data = new_baseline(metrics, spec=spec, sets=sets, source=source, conditions=conditions)
        notes = [f"created {path} ({len(data['metrics'])} metrics; tolerances by the new-baseline rule)"]
    else:
        data = load_baseline(path)
        assert_comparable(data, conditions or {}, run=source or "the run", source=str(path))
        branch = metrics.get("shape_branch")
        notes = []
        for name, entry in data["metrics"].items():
            if name not in metrics:
                raise BaselineError(f"cannot update {path}: metric {name!r} is not in the run's metrics")
            if "values" in entry:
                if branch is None:
                    raise BaselineError(f"cannot update {path}: metric {name!r} is kept per branch but the run "
                                        "has no shape_branch")
                entry["values"][branch] = _number(metrics[name])
                for key in ("abs_tol", "rel_tol"):
                    if isinstance(entry[key], dict) and branch not in entry[key]:
                        entry[key][branch] = max(entry[key].values())
            else:
                entry["value"] = _number(metrics[name])
        known = baseline_branches(data)
        if known:
            data.setdefault("branches", {})
            if branch not in data["branches"]:
                data["branches"][branch] = f"values from {source or 'a run'} (check --update)"
            others = [b for b in known if b != branch]
            notes.append(f"updated the values of branch {branch}" +
                         (f"; kept those of {', '.join(others)} (not re-measured by this run)" if others else ""))
        else:
            notes.append(f"updated {path}")
        validate_baseline(data, str(path))
    write_baseline(path, data)
    return data, notes


# ------------------------------------------------------------------ presentation (CLI table)
def report_table(report: CheckReport, title: str = "baseline check"):
    """A rich Table of a CheckReport: metric, baseline, now, tolerance, verdict."""
    from rich.table import Table

    table = Table(title=title)
    for col in ("metric", "baseline", "now", "tolerance", "verdict"):
        table.add_column(col, justify="left" if col in ("metric", "verdict") else "right")
    notes: list[str] = []
    for r in report.rows:
        verdict = "[green]pass[/green]" if r.verdict == "pass" else f"[bold red]{r.verdict}[/bold red]"
        tol = "one of" if r.metric == "shape_branch" else "exact" if r.tolerance is None else f"±{r.tolerance:.3g}"
        now = fmt_value(r.now)
        if r.note:
            if r.note not in notes:
                notes.append(r.note)
            now += f" [{notes.index(r.note) + 1}]"
        table.add_row(r.metric, fmt_value(r.baseline), now, tol, verdict)
    caption = []
    if report.known_branches:
        caption.append(f"branch: the run took {report.branch or 'no branch'}; per-branch values compared with "
                       f"the baseline's {report.branch if report.branch in report.known_branches else '(none)'} "
                       f"values (baseline branches: {', '.join(report.known_branches)})")
    caption += [f"[{i}] {n}" for i, n in enumerate(notes, 1)]
    if caption:
        table.caption = "\n".join(caption)
    return table
