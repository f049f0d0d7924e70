"""The metrics table: every metric declared once (name, unit, window, reducer, definition, baseline rule).

Everything else is derived from :data:`METRICS`: the accumulator's result assembly
(rodrun.metrics.streaming), :data:`NUMERIC_METRICS` and :data:`UNITS`, ``rodrun metrics --explain``
(:func:`explain_table`, :data:`METRIC_DOCS`), the README's metrics table (:func:`explain_markdown`,
tests/test_metrics.py checks they are equal), and which metrics a baseline keeps per branch, exactly
or not at all (rodrun.metrics.baselines).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from ..errors import RodrunError

DEFAULT_WINDOW: tuple[float, float | None] = (0.3, None)
SETTLE_THRESHOLD = 1e-3  # m, the default of spec.metrics.settle_threshold
SETTLE_HOLD_FRACTION = 0.1  # of the window length: the hold of settle_time when the reference has no period
STRAIGHT_FRACTION = 0.01  # |mid_offset| up to this fraction of the rod length: no S-shape branch ("straight")
#: a tick's request is unreachable when the bounds cost more than this fraction of |a - ydd0| (unreachable_ticks)
UNREACHABLE_RTOL = 1e-2


class BaselineError(RodrunError, ValueError):
    """A missing, unreadable or malformed baseline file, or a metrics window (names the file and the field)."""

    exit_code = 2


#: reducer -> what the accumulator does with the metric's source (a per-tick series of the window,
#: pooled over its components) or with the run's end record
REDUCERS: dict[str, str] = {
    "rms": "sqrt(sum of squares / number of entries) over the window",
    "max": "max |x| over the window",
    "mean": "sum / number of samples over the window",
    "sqrt_mean": "sqrt(sum / number of samples) over the window",
    "count": "number of samples in the window",
    "settle": "last threshold crossing up to the window end, held",
    "peak": "max |x| over the whole run",
    "peak_time": "first time of the whole run's max |x|",
    "branch": "sign and spread of the window's mid offsets",
    "end": "the run's end record",
    "ratio": "sim_time / wall_time of the end record",
    "window": "the window as used",
    "unreachable": "number of window samples of /control whose request was unreachable",
    "unreachable_fraction": "unreachable samples / window samples of /control",
}

#: how a baseline treats a metric: "branch" values per S-shape branch, tolerance by the round-off rule;
#: "exact" integer, must match; "reach" sim_time, to 1e-9 s; "match" a string, must match; "no" not
#: checked (machine-dependent or chaotic); "" not a baseline metric
BASELINE_KINDS = ("branch", "exact", "reach", "match", "no", "")


@dataclass(frozen=True)
class Metric:
    name: str
    unit: str  # "" = dimensionless
    window: str  # the samples it is formed over
    reducer: str  # a key of REDUCERS
    source: str  # the per-tick series (rodrun.metrics.streaming.SOURCES) or end-record field it reduces
    definition: str
    baseline: str = "branch"  # a value of BASELINE_KINDS


METRICS: tuple[Metric, ...] = (
    Metric("tip_error_rms", "m", "window", "rms", "tip_error",
           "sqrt(mean |e|^2) over the window samples; e = position part of /output.error = y_true - r, the true "
           "output (no sensor noise) minus the reference: the tip for tip_position and tip_pose, the chosen node for "
           "node_position; x, y (the first two components) for a planar rod, x, y, z for a spatial one"),
    Metric("tip_error_max", "m", "window", "max", "tip_error",
           "max |e| over the window samples (e as for tip_error_rms)"),
    Metric("tip_angle_error_rms", "rad", "window", "rms", "tip_angle_error",
           "sqrt(mean e_a^2) over the window samples; e_a = angle component of /output.error (tip link angle minus "
           "reference angle, as the controller sees it, not wrapped); tip_pose output only (planar), null otherwise"),
    Metric("tip_angle_error_max", "rad", "window", "max", "tip_angle_error",
           "max |e_a| over the window samples (tip_pose output only)"),
    Metric("settle_time", "s", "run start to window end", "settle", "tip_error",
           "first time t_s after which |e| stays <= metrics.settle_threshold (default 1 mm) up to the window end, "
           "linearly interpolated at the last crossing; it must stay below for at least one reference period "
           "(10 % of the window length when the reference has no period) before the window end, else null with "
           "the reason; 0 when |e| never exceeds the threshold"),
    Metric("torque_rms", "N m", "window", "rms", "torque",
           "sqrt(mean u_j^2) over the window samples and all inputs j = 1..nu (pooled); u = /control.u, the input "
           "applied to the plant (after limit and lag): moments, N m, or tendon tensions, N (the unit of the "
           "torque metrics is then N)"),
    Metric("torque_max", "N m", "window", "max", "torque",
           "max |u_j| over the window samples and actuators: the steady-state peak (compare torque_peak)"),
    Metric("torque_peak", "N m", "whole run", "peak", "torque",
           "max |u_j| over the whole run and all actuators, the start-up transient included", baseline="no"),
    Metric("torque_peak_time", "s", "whole run", "peak_time", "torque",
           "first time torque_peak is reached", baseline="no"),
    Metric("torque_rate_rms", "N m/s", "window", "rms", "torque_rate",
           "sqrt(mean ((u_j,k+1 - u_j,k) / (t_k+1 - t_k))^2): forward differences between consecutive logged "
           "window samples (so it depends on log.every), pooled over actuators"),
    Metric("estimation_error_rms", "m", "window", "sqrt_mean", "estimation_d2",
           "sqrt(mean over window samples and model nodes j = 1..Nm of |p_plant(j/Nm) - p_est,j|^2): every "
           "estimated node, not only the sensed ones, against the plant polyline interpolated at the same "
           "arc-length fraction (Np may differ from Nm), distances in x, y (planar) or x, y, z (spatial); the "
           "shared base node 0 is left out"),
    Metric("sliding_rms", "m/s", "window", "rms", "sliding",
           "sqrt(mean s_i^2) over the window samples and outputs; s = /control.s = e_dot + alpha e of the sliding-"
           "mode loop (eq. 15; rad/s for the angle of tip_pose); 0 for PD, which logs s as zeros"),
    Metric("mid_offset", "m", "window", "mean", "mid_offset",
           "mean over the window samples of the signed distance of the plant's mid-arc point (arc-length fraction "
           "0.5) from the base-to-tip chord, > 0 when it lies to the left looking from base to tip; planar only "
           "(null for a spatial rod: in space the offset has no side)"),
    Metric("shape_branch", "", "window", "branch", "mid_offset",
           "the steady shape the run took: mid-left / mid-right by the sign of mid_offset; straight when "
           "|mid_offset| <= 1 % of the rod length; mixed when the per-sample offset is beyond that band on both "
           "sides inside the window (the run changed branch); `rodrun check` compares each branch with its own "
           "values; planar only (null for a spatial rod, whose baseline keeps plain values)", baseline=""),
    Metric("unreachable_ticks", "", "window", "unreachable", "unreachable",
           "number of logged ticks (window samples of /control, every log.every-th) whose requested output "
           "acceleration was not reachable within the input bounds: some input at a bound (/control.active != 0) and "
           "|J u_cmd - (a - ydd0)| - |J u* - (a - ydd0)| > 1 % of |a - ydd0|, with u* = u_ref + (J^T J + beta I)^-1 "
           "J^T (a - ydd0 - J u_ref) the same damped allocation without bounds (eq. 13; u_ref = T_min for tendons, "
           "0 for moments), so the damping's own residual does not count; tendon runs (bounded allocation) and "
           "moment runs with controller.torque_limit (clipped) alike; null without input bounds or open loop",
           baseline="no"),
    Metric("unreachable_fraction", "", "window", "unreachable_fraction", "unreachable",
           "unreachable_ticks / window samples of /control (null as unreachable_ticks)", baseline="no"),
    Metric("status", "", "run", "end", "status", "completed, diverged or interrupted (how the run ended)",
           baseline="match"),
    Metric("sim_time", "s", "run", "end", "sim_time", "simulated time reached", baseline="reach"),
    Metric("wall_time", "s", "run", "end", "wall_time",
           "wall-clock time of the run loop, the sinks' work and finishing the log", baseline="no"),
    Metric("realtime_factor", "", "run", "ratio", "sim_time/wall_time", "sim_time / wall_time (null if wall_time is 0)",
           baseline="no"),
    Metric("steps", "", "run", "end", "steps", "plant integration steps taken", baseline="exact"),
    Metric("window", "s", "", "window", "", "[t0, t1] as used (t1 null = end of the run)", baseline=""),
    Metric("window_samples", "", "window", "count", "tip_error", "number of logged samples in the window",
           baseline="exact"),
)

BY_NAME: dict[str, Metric] = {m.name: m for m in METRICS}

#: the sources whose unit is the input's: N m for moments, N for tendon tensions
INPUT_SOURCES = ("torque", "torque_rate")
#: the unit of an input by the rod's actuators (:func:`rodrun.metrics.streaming.input_kind`)
INPUT_UNITS = {"moments": "N m", "tensions": "N"}


def units(inputs: str = "moments") -> dict[str, str]:
    """{metric: unit} of a run whose inputs are ``inputs`` (moments or tensions, a key of INPUT_UNITS)."""
    return {m.name: (m.unit.replace(INPUT_UNITS["moments"], INPUT_UNITS[inputs], 1) if m.source in INPUT_SOURCES
                     else m.unit) for m in METRICS}


def error_parts(kind: str, columns: int) -> tuple[int, int | None]:
    """(position components, angle column or None) of /output.error of a run of rod ``kind`` (RunInfo.kind)
    with ``columns`` outputs: the one place this is decided. A spatial output (tip_position, node_position)
    is x, y, z and has no angle; a planar one is x, y, and tip_pose (3 outputs) adds the tip angle, column 2."""
    if kind == "spatial":
        return 3, None
    return 2, (2 if columns >= 3 else None)

assert all(m.reducer in REDUCERS and m.baseline in BASELINE_KINDS for m in METRICS)

#: (name, unit, window, definition) of every metric: `rodrun metrics --explain --json`.
METRIC_DOCS: tuple[tuple[str, str, str, str], ...] = tuple((m.name, m.unit, m.window, m.definition) for m in METRICS)
#: Numeric metric names that a baseline may check (besides "status").
NUMERIC_METRICS: tuple[str, ...] = tuple(m.name for m in METRICS if m.baseline not in ("", "match"))
UNITS: dict[str, str] = units()
#: Metrics whose baseline values are kept per S-shape branch (the run's ``shape_branch`` picks them).
BRANCHED_METRICS: tuple[str, ...] = tuple(m.name for m in METRICS if m.baseline == "branch")
#: Left out of a baseline: the start-up transient's peak (chaotic) and the machine-dependent timings.
UNCHECKED_METRICS: tuple[str, ...] = tuple(m.name for m in METRICS if m.baseline == "no")


def normalize_window(window: Any) -> tuple[float, float | None]:
    """(t0, t1) from a sequence of 1-2 numbers (t1 None or missing = end of run); validated."""
    if window is None:
        return DEFAULT_WINDOW
    try:
        items = list(window)
    except TypeError:
        raise BaselineError(f"window must be [t0, t1] in s, got {window!r}") from None
    if not 1 <= len(items) <= 2:
        raise BaselineError(f"window must be [t0, t1] in s, got {window!r}")
    try:
        t0 = float(items[0])
        t1 = None if len(items) == 1 or items[1] is None else float(items[1])
    except (TypeError, ValueError):
        raise BaselineError(f"window must be numbers [t0, t1] in s, got {window!r}") from None
    if not math.isfinite(t0) or t0 < 0 or (t1 is not None and (not math.isfinite(t1) or t1 < t0)):
        raise BaselineError(f"window must satisfy 0 <= t0 <= t1 (s), got {window!r}")
    return (t0, t1)


# ------------------------------------------------------------------ presentation (CLI tables, README)
def fmt_value(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)):  # the window: [t0, t1], t1 None = end of run
        return "[" + ", ".join("end" if v is None else fmt_value(v) for v in value) + "]"
    return str(value)


def metrics_table(metrics: Mapping, title: str = "metrics", unit_of: Mapping[str, str] | None = None):
    """A rich Table of a metrics dict: metric, value, unit (``unit_of``, default :data:`UNITS`: moments),
    note (why a value is null)."""
    from rich.table import Table

    table = Table(title=title)
    for col in ("metric", "value", "unit", "note"):
        table.add_column(col, justify="right" if col == "value" else "left")
    reasons = metrics.get("reasons", {})
    for name, value in metrics.items():
        if name == "reasons":
            continue
        table.add_row(name, fmt_value(value), (unit_of or UNITS).get(name, ""), reasons.get(name, ""))
    return table


def _unit_text(m: Metric) -> str:
    """The unit column of the explain tables: '1' for dimensionless, both units for an input's metric."""
    tension = units("tensions")[m.name]
    return (m.unit or "1") + (f" (tendons: {tension})" if tension != m.unit else "")


def explain_rows() -> list[dict[str, str]]:
    """One dict per metric: metric, unit, unit_tendons (the unit in a run with tendons), window, reducer,
    definition (``metrics --explain --json``)."""
    return [{"metric": m.name, "unit": m.unit, "unit_tendons": units("tensions")[m.name], "window": m.window, "reducer": m.reducer,
             "definition": m.definition} for m in METRICS]


def explain_table(title: str = "metrics: definition, unit, window"):
    """A rich Table of :data:`METRICS` (``rodrun metrics --explain``)."""
    from rich.table import Table

    table = Table(title=title, show_lines=True)
    for col in ("metric", "unit", "window", "reducer", "definition"):
        table.add_column(col, overflow="fold", no_wrap=col in ("metric", "unit", "reducer"))
    for m in METRICS:
        table.add_row(m.name, m.unit or "1", m.window or "-", m.reducer, m.definition)
    table.caption = ("window = the spec's metrics.window [t0, t1] (default [0.3 s, end of run]); "
                     "a null metric comes with its reason in reasons[name]; the torque metrics of a rod with "
                     f"tendons are tensions: {INPUT_UNITS['tensions']} (rates {INPUT_UNITS['tensions']}/s)")
    return table


def explain_markdown() -> str:
    """:data:`METRICS` as a Markdown table (the README's metrics section; a test keeps them equal)."""
    lines = ["| metric | unit | window | reducer | definition |", "|---|---|---|---|---|"]
    for m in METRICS:
        lines.append(f"| `{m.name}` | {_unit_text(m)} | {m.window or '-'} | {m.reducer} | "
                     f"{m.definition.replace('|', chr(92) + '|')} |")
    return "\n".join(lines) + "\n"
