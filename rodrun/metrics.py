"""Run metrics from logged channels, and regression checks against baselines.

Pure core: :func:`compute_metrics` takes the ``channels[name][field]`` arrays
of :mod:`rodrun.channels` (an in-memory ``SimResult`` or a log read back by
``rodrun.log.read_run`` -- the same layout) and a :class:`RunEnd`, and returns a
flat, JSON-ready dict. ``rodrun sim`` and ``rodrun metrics`` both go through
:func:`metrics_from_run`, so recomputing from the MCAP gives exactly the
numbers in ``metrics.json`` (float64 arithmetic, Python floats that round-trip
through JSON with ``repr``).

Metrics (SI units). "window" = samples with ``t0 <= t <= t1`` (``t1`` None =
the end of the run); by default (0.3 s, end), i.e. after the transient.

=====================  ======  ==============================================
name                   unit    definition
=====================  ======  ==============================================
tip_error_rms          m       sqrt(mean_t |e|^2) over the window, e = position
                               part (first two components) of /output.error
                               = y_true - r (the tip for the default output)
tip_error_max          m       max_t |e| over the window
settle_time            s       whole run: the time the error norm last drops
                               below ``settle_threshold`` (1 mm), linearly
                               interpolated between the bracketing samples;
                               0.0 if it never exceeds it; null if it still
                               exceeds it at the last sample (not settled)
torque_rms             N m     sqrt(mean_t mean_j u_j^2) over the window
                               (/control.u, all actuators pooled)
torque_max             N m     max_t max_j |u_j| over the window
torque_peak            N m     max_t max_j |u_j| over the whole run
torque_peak_time       s       first time the whole-run peak is reached
torque_rate_rms        N m/s   sqrt(mean mean_j (du_j/dt)^2), forward finite
                               differences between consecutive window samples
estimation_error_rms   m       sqrt(mean_t mean_j |p_plant(s_j) - p_est,j|^2)
                               over the window, model nodes j = 1..Nm at
                               arc-length fraction s_j = j/Nm; the plant
                               polyline is interpolated at s_j (Np may differ
                               from Nm; node 0 is the shared base, left out)
sliding_rms            m/s     sqrt(mean_t mean_j s_j^2) of /control.s over the
                               window (0.0 for PD, whose s is logged as zeros)
status, sim_time, wall_time, steps   from RunEnd
realtime_factor        1       sim_time / wall_time (null if wall_time == 0)
window                 s       [t0, t1] as used (t1 null = end of run)
window_samples         1       number of samples in the window
=====================  ======  ==============================================

Every aggregate over actuators is symmetric (pooled squares, max of absolute
values), so a run and its mirror image (u -> -u, actuators swapped) have the
same torque metrics. A metric that cannot be computed (empty window after a
diverged or short run, non-finite samples) is ``None`` and ``reasons[name]``
says why; nothing raises on a bad run.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .channels import RunEnd
from .errors import RodrunError
from .fmt import seconds as _seconds

DEFAULT_WINDOW: tuple[float, float | None] = (0.3, None)
SETTLE_THRESHOLD = 1e-3  # m

#: Numeric metric names that a baseline may check (besides "status").
NUMERIC_METRICS: tuple[str, ...] = (
    "tip_error_rms",
    "tip_error_max",
    "settle_time",
    "torque_rms",
    "torque_max",
    "torque_peak",
    "torque_peak_time",
    "torque_rate_rms",
    "estimation_error_rms",
    "sliding_rms",
    "sim_time",
    "wall_time",
    "realtime_factor",
    "steps",
    "window_samples",
)
UNITS: dict[str, str] = {
    "tip_error_rms": "m",
    "tip_error_max": "m",
    "settle_time": "s",
    "torque_rms": "N m",
    "torque_max": "N m",
    "torque_peak": "N m",
    "torque_peak_time": "s",
    "torque_rate_rms": "N m/s",
    "estimation_error_rms": "m",
    "sliding_rms": "m/s",
    "sim_time": "s",
    "wall_time": "s",
    "realtime_factor": "",
    "steps": "",
    "window_samples": "",
    "status": "",
    "window": "s",
}


class BaselineError(RodrunError, ValueError):
    """A missing, unreadable or malformed baseline file (names the file and the field)."""

    exit_code = 2


# ------------------------------------------------------------------ helpers
def _field(channels: Mapping, name: str, fld: str) -> np.ndarray | None:
    ch = channels.get(name)
    if ch is None or fld not in ch:
        return None
    return np.asarray(ch[fld], dtype=np.float64)


def _times(channels: Mapping, name: str) -> np.ndarray | None:
    return _field(channels, name, "t")


def _rms(values: np.ndarray) -> float:
    """sqrt of the mean of squares over all entries (time and components)."""
    return float(np.sqrt(np.mean(np.square(values))))


def _window_mask(t: np.ndarray, window: tuple[float, float | None]) -> np.ndarray:
    t0, t1 = window
    mask = t >= t0
    if t1 is not None:
        mask &= t <= t1
    return mask


def _as_2d(a: np.ndarray) -> np.ndarray:
    return a.reshape(a.shape[0], -1)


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


# ------------------------------------------------------------------ pieces
def settle_time(t: np.ndarray, err_norm: np.ndarray, threshold: float = SETTLE_THRESHOLD) -> float | None:
    """Time (s) the error norm last comes down through ``threshold``.

    t: (T,) s increasing, err_norm: (T,) m. 0.0 if it never exceeds the
    threshold; None if the last sample still exceeds it. Between the last
    exceeding sample k and sample k+1 the crossing is linearly interpolated.
    """
    above = np.flatnonzero(err_norm > threshold)
    if above.size == 0:
        return 0.0
    k = int(above[-1])
    if k == t.size - 1:
        return None
    n0, n1 = err_norm[k], err_norm[k + 1]
    frac = (n0 - threshold) / (n0 - n1)  # n0 > threshold >= n1, so 0 < frac <= 1
    return float(t[k] + frac * (t[k + 1] - t[k]))


def interpolate_polyline(x: np.ndarray, y: np.ndarray, fractions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points of the polylines (T, n+1) at arc-length fractions (k,) in [0, 1] -> (T, k) each.

    The nodes of a discrete rod are equally spaced in arc length (links of
    length h = L/N, eq. 6), so node i sits at fraction i/N and a point at
    fraction s lies on link ceil(s N) at the linear position s N - floor(s N).
    """
    n = x.shape[1] - 1
    pos = np.asarray(fractions, dtype=np.float64) * n
    k = np.clip(np.floor(pos).astype(int), 0, max(n - 1, 0))
    w = pos - k
    if n == 0:
        return x[:, [0] * len(pos)], y[:, [0] * len(pos)]
    return (1.0 - w) * x[:, k] + w * x[:, k + 1], (1.0 - w) * y[:, k] + w * y[:, k + 1]


def estimation_error(channels: Mapping) -> tuple[np.ndarray, np.ndarray] | None:
    """(t (T,), per-sample mean squared node distance (T,) m^2) between plant and estimate.

    Compared at the model's nodes 1..Nm (arc-length fractions j/Nm) with the
    plant polyline interpolated there, so Np != Nm is fine. None if either
    channel is absent.
    """
    px, py = _field(channels, "/plant", "x"), _field(channels, "/plant", "y")
    ex, ey = _field(channels, "/estimate", "x"), _field(channels, "/estimate", "y")
    t = _times(channels, "/estimate")
    if t is None:
        t = _times(channels, "/plant")
    if px is None or py is None or ex is None or ey is None or t is None:
        return None
    px, py, ex, ey = _as_2d(px), _as_2d(py), _as_2d(ex), _as_2d(ey)
    T = min(px.shape[0], ex.shape[0], t.shape[0])
    px, py, ex, ey, t = px[:T], py[:T], ex[:T], ey[:T], t[:T]
    nm = ex.shape[1] - 1
    if nm < 1:
        return t, np.zeros(T)
    fractions = np.arange(1, nm + 1) / nm
    ix, iy = interpolate_polyline(px, py, fractions)
    d2 = np.square(ix - ex[:, 1:]) + np.square(iy - ey[:, 1:])
    return t, np.mean(d2, axis=1)


# ------------------------------------------------------------------ main entry
def compute_metrics(
    channels: Mapping[str, Mapping[str, np.ndarray]],
    end: RunEnd,
    window: tuple[float, float | None] = DEFAULT_WINDOW,
    *,
    settle_threshold: float = SETTLE_THRESHOLD,
) -> dict:
    """Metrics of one run (see the module docstring for every definition).

    channels: ``channels[name][field] -> (T, ...)`` float arrays with ``"t"``
    (T,) s per channel (layout of :mod:`rodrun.channels`). end: how the run
    ended. window: (t0, t1) s, t1 None = end. Returns a flat dict of floats,
    ints, strings and None, plus ``reasons`` {metric: why it is None}.
    Never raises on a short, diverged or non-finite run.
    """
    window = normalize_window(window)
    # a diverged run may hold huge values: let them overflow to inf, which is reported, not raised
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _compute(channels, end, window, settle_threshold)


def _compute(channels: Mapping, end: RunEnd, window: tuple[float, float | None], settle_threshold: float) -> dict:
    out: dict[str, Any] = {}
    reasons: dict[str, str] = {}

    def put(name: str, value: float | None, why: str | None = None) -> None:
        if value is not None and not math.isfinite(value):
            why, value = why or f"non-finite value ({value!r})", None
        out[name] = value
        if value is None:
            reasons[name] = why or "not computed"

    window_txt = f"[{window[0]!r}, {'end' if window[1] is None else repr(window[1])}] s"

    def windowed(name: str, fld: str) -> tuple[np.ndarray | None, str]:
        """(T_w, k) samples of a channel field inside the window, or None and the reason."""
        a, t = _field(channels, name, fld), _times(channels, name)
        if a is None or t is None:
            return None, f"channel {name}.{fld} not logged"
        a = _as_2d(a)
        mask = _window_mask(t[: a.shape[0]], window)
        if not mask.any():
            last = _seconds(t[-1]) if t.size else "no samples"
            return None, f"no samples in window {window_txt} (last sample {last}, status {end.status})"
        w = a[: mask.size][mask]
        if not np.all(np.isfinite(w)):
            return None, f"non-finite samples of {name}.{fld} in window {window_txt}"
        return w, ""

    # -- tracking error (position part of /output.error)
    err, why = windowed("/output", "error")
    if err is not None:
        norm = np.sqrt(np.sum(np.square(err[:, :2]), axis=1))
        put("tip_error_rms", float(np.sqrt(np.mean(np.square(norm)))))
        put("tip_error_max", float(np.max(norm)))
        samples = int(norm.size)
    else:
        put("tip_error_rms", None, why)
        put("tip_error_max", None, why)
        samples = 0

    e_all, t_all = _field(channels, "/output", "error"), _times(channels, "/output")
    if e_all is None or t_all is None or e_all.shape[0] == 0:
        put("settle_time", None, "channel /output.error not logged or empty")
    else:
        e_all = _as_2d(e_all)
        norm_all = np.sqrt(np.sum(np.square(e_all[:, :2]), axis=1))
        if not np.all(np.isfinite(norm_all)):
            put("settle_time", None, "non-finite samples of /output.error")
        else:
            st = settle_time(t_all[: norm_all.size], norm_all, settle_threshold)
            put(
                "settle_time",
                st,
                f"error norm above {settle_threshold!r} m at the last sample (t = {_seconds(t_all[norm_all.size - 1])}): not settled",
            )

    # -- torques (pooled over actuators: symmetric under mirror images)
    u, why = windowed("/control", "u")
    if u is not None:
        put("torque_rms", _rms(u))
        put("torque_max", float(np.max(np.abs(u))))
        tu = _times(channels, "/control")
        tu = tu[: _as_2d(_field(channels, "/control", "u")).shape[0]]
        tw = tu[_window_mask(tu, window)]
        if u.shape[0] >= 2:
            dt = np.diff(tw)
            if np.any(dt <= 0):
                put("torque_rate_rms", None, "non-increasing /control times in window")
            else:
                put("torque_rate_rms", _rms(np.diff(u, axis=0) / dt[:, None]))
        else:
            put("torque_rate_rms", None, f"fewer than 2 samples in window {window_txt}")
    else:
        for name in ("torque_rms", "torque_max", "torque_rate_rms"):
            put(name, None, why)

    u_all, tu_all = _field(channels, "/control", "u"), _times(channels, "/control")
    if u_all is None or tu_all is None or u_all.shape[0] == 0:
        put("torque_peak", None, "channel /control.u not logged or empty")
        put("torque_peak_time", None, "channel /control.u not logged or empty")
    else:
        mag = np.max(np.abs(_as_2d(u_all)), axis=1)
        if not np.all(np.isfinite(mag)):
            put("torque_peak", None, "non-finite samples of /control.u")
            put("torque_peak_time", None, "non-finite samples of /control.u")
        else:
            k = int(np.argmax(mag))
            put("torque_peak", float(mag[k]))
            put("torque_peak_time", float(tu_all[k]))

    # -- state estimation
    est = estimation_error(channels)
    if est is None:
        put("estimation_error_rms", None, "channels /plant or /estimate x, y not logged")
    else:
        t_e, d2 = est
        mask = _window_mask(t_e, window)
        if not mask.any():
            put("estimation_error_rms", None, f"no samples in window {window_txt} (status {end.status})")
        elif not np.all(np.isfinite(d2[mask])):
            put("estimation_error_rms", None, f"non-finite node positions in window {window_txt}")
        else:
            put("estimation_error_rms", float(np.sqrt(np.mean(d2[mask]))))

    # -- sliding variable
    s, why = windowed("/control", "s")
    put("sliding_rms", _rms(s) if s is not None else None, why)

    # -- run facts
    out["status"] = str(end.status)
    put("sim_time", float(end.sim_time))
    put("wall_time", float(end.wall_time))
    if end.wall_time > 0:
        put("realtime_factor", float(end.sim_time) / float(end.wall_time))
    else:
        put("realtime_factor", None, "wall_time is 0")
    out["steps"] = int(end.steps)
    out["window"] = [window[0], window[1]]
    out["window_samples"] = samples
    if end.message:
        out["message"] = str(end.message)
    out["reasons"] = reasons
    return out


def experiment_of(run: Any):
    """The resolved Experiment recorded with a run (its attached spec), or None if absent or invalid."""
    text = getattr(run.info, "spec_yaml", "") or ""
    if not text:
        return None
    from .spec import experiment_from_yaml

    try:
        return experiment_from_yaml(text)
    except RodrunError:
        return None


def metrics_from_run(run: Any, window: tuple[float, float | None] | None = None) -> dict:
    """Metrics of a run: a ``LoggedRun`` (rodrun.log.read_run) or an in-memory ``SimResult``.

    window None -> the one recorded in the run's resolved spec
    (``metrics.window``) if present, else :data:`DEFAULT_WINDOW`. ``rodrun sim``
    and ``rodrun metrics`` both call this, so their numbers are identical.
    """
    if window is None:
        exp = experiment_of(run)
        window = tuple(exp.metrics.window) if exp is not None else DEFAULT_WINDOW
    end = run.end
    if end is None:  # a log that was never finalized: treat as interrupted at its last sample
        t = _times(run.channels, "/control")
        if t is None:
            t = _times(run.channels, "/output")
        last = float(t[-1]) if t is not None and t.size else 0.0
        end = RunEnd(status="interrupted", sim_time=last, wall_time=0.0, steps=0, message="log has no end record")
    return compute_metrics(run.channels, end, window)


def metrics_json(metrics: Mapping) -> str:
    """Strict JSON text of a metrics dict (floats as repr: exact round-trip; no NaN)."""
    return json.dumps(metrics, indent=2, allow_nan=False) + "\n"


# ------------------------------------------------------------------ baselines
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

    @property
    def passed(self) -> bool:
        return all(r.verdict == "pass" for r in self.rows)

    @property
    def failures(self) -> tuple[CheckRow, ...]:
        return tuple(r for r in self.rows if r.verdict != "pass")


def tolerance(entry: Mapping) -> float:
    """Effective tolerance max(abs_tol, rel_tol |value|) of one baseline entry."""
    return max(float(entry["abs_tol"]), float(entry["rel_tol"]) * abs(float(entry["value"])))


def check(metrics: Mapping, baseline: Mapping) -> CheckReport:
    """Compare a metrics dict with a (validated) baseline.

    A numeric metric passes if ``|now - value| <= max(abs_tol, rel_tol * |value|)``;
    a baseline value of null passes only if the metric is null now too (and vice
    versa); ``status`` must match exactly. A metric missing from ``metrics`` fails.
    """
    rows = []
    for name, entry in baseline["metrics"].items():
        ref = entry.get("value")
        if name not in metrics:
            rows.append(CheckRow(name, ref, None, None, "FAIL", "metric missing from the run"))
            continue
        now = metrics[name]
        if name == "status" or isinstance(ref, str):
            ok = now == ref
            rows.append(CheckRow(name, ref, now, None, "pass" if ok else "FAIL"))
            continue
        tol = tolerance(entry) if ref is not None else 0.0
        if ref is None or now is None:
            ok = ref is None and now is None
            note = "" if ok else str(metrics.get("reasons", {}).get(name, "undefined"))
            rows.append(CheckRow(name, ref, now, tol, "pass" if ok else "FAIL", note))
            continue
        diff = abs(float(now) - float(ref))
        ok = math.isfinite(diff) and diff <= tol
        rows.append(CheckRow(name, ref, now, tol, "pass" if ok else "FAIL"))
    return CheckReport(tuple(rows))


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def validate_baseline(data: Any, source: str = "baseline") -> dict:
    """Check the structure of a baseline dict; raises BaselineError naming the field."""
    if not isinstance(data, dict):
        raise BaselineError(f"{source}: top level must be a JSON object, got {type(data).__name__}")
    unknown = set(data) - {"spec", "set", "metrics", "note"}
    if unknown:
        raise BaselineError(f"{source}: unknown top-level key(s) {sorted(unknown)}")
    if "spec" in data and not isinstance(data["spec"], str):
        raise BaselineError(f"{source}: 'spec' must be a path string, got {data['spec']!r}")
    sets = data.get("set", [])
    if not isinstance(sets, list) or not all(isinstance(s, str) for s in sets):
        raise BaselineError(f"{source}: 'set' must be a list of 'key=value' strings, got {sets!r}")
    metrics = data.get("metrics")
    if not isinstance(metrics, dict) or not metrics:
        raise BaselineError(f"{source}: 'metrics' must be a non-empty object, got {metrics!r}")
    if "status" not in metrics:
        raise BaselineError(f"{source}: metrics.status is missing (every baseline pins the run status)")
    for name, entry in metrics.items():
        where = f"{source}: metrics.{name}"
        if name != "status" and name not in NUMERIC_METRICS:
            raise BaselineError(f"{where}: unknown metric (known: status, {', '.join(NUMERIC_METRICS)})")
        if not isinstance(entry, dict):
            raise BaselineError(f"{where} must be an object with value/abs_tol/rel_tol/why, got {entry!r}")
        if "value" not in entry:
            raise BaselineError(f"{where}.value is missing")
        why = entry.get("why")
        if not isinstance(why, str) or not why.strip():
            raise BaselineError(f"{where}.why must say how the tolerance was chosen, got {why!r}")
        if name == "status":
            if entry["value"] not in ("completed", "diverged", "interrupted"):
                raise BaselineError(f"{where}.value must be completed/diverged/interrupted, got {entry['value']!r}")
            extra = set(entry) - {"value", "why"}
            if extra:
                raise BaselineError(f"{where}: status matches exactly, no {sorted(extra)}")
            continue
        extra = set(entry) - {"value", "abs_tol", "rel_tol", "why"}
        if extra:
            raise BaselineError(f"{where}: unknown key(s) {sorted(extra)}")
        if entry["value"] is not None and not _is_number(entry["value"]):
            raise BaselineError(f"{where}.value must be a finite number or null, got {entry['value']!r}")
        for key in ("abs_tol", "rel_tol"):
            if key not in entry:
                raise BaselineError(f"{where}.{key} is missing")
            if not _is_number(entry[key]) or entry[key] < 0:
                raise BaselineError(f"{where}.{key} must be a finite number >= 0, got {entry[key]!r}")
    return data


def load_baseline(path: str | Path) -> dict:
    """Read and validate a baseline JSON file; BaselineError (one line) on any problem."""
    from .safeio import MiB, read_user_text

    path = Path(path)
    if not path.exists():
        raise BaselineError(f"baseline file not found: {path}")
    text = read_user_text(path, "baseline", BaselineError, max_bytes=MiB)  # regular files only, content never echoed
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BaselineError(f"baseline {path} is not valid JSON: {exc.msg} at line {exc.lineno}") from None
    return validate_baseline(data, str(path))


def update_baseline(path: str | Path, metrics: Mapping) -> dict:
    """Rewrite the values of an existing baseline from ``metrics``, keeping tolerances and whys.

    Every metric the baseline lists must be present in ``metrics``. Returns the new baseline.
    """
    path = Path(path)
    data = load_baseline(path)
    for name, entry in data["metrics"].items():
        if name not in metrics:
            raise BaselineError(f"cannot update {path}: metric {name!r} is not in the run's metrics")
        value = metrics[name]
        entry["value"] = value if (value is None or isinstance(value, (str, int))) else float(value)
    validate_baseline(data, str(path))
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return data


# ------------------------------------------------------------------ presentation (CLI tables)
def _fmt(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)):  # the window: [t0, t1], t1 None = end of run
        return "[" + ", ".join("end" if v is None else _fmt(v) for v in value) + "]"
    return str(value)


def metrics_table(metrics: Mapping, title: str = "metrics"):
    """A rich Table of a metrics dict: metric, value, unit, note (why a value is null)."""
    from rich.table import Table

    table = Table(title=title)
    for col in ("metric", "value", "unit", "note"):
        table.add_column(col, justify="right" if col == "value" else "left")
    reasons = metrics.get("reasons", {})
    for name, value in metrics.items():
        if name == "reasons":
            continue
        table.add_row(name, _fmt(value), UNITS.get(name, ""), reasons.get(name, ""))
    return table


def report_table(report: CheckReport, title: str = "baseline check"):
    """A rich Table of a CheckReport: metric, baseline, now, tolerance, verdict."""
    from rich.table import Table

    table = Table(title=title)
    for col in ("metric", "baseline", "now", "tolerance", "verdict"):
        table.add_column(col, justify="left" if col in ("metric", "verdict") else "right")
    notes: list[str] = []
    for r in report.rows:
        verdict = "[green]pass[/green]" if r.verdict == "pass" else f"[bold red]{r.verdict}[/bold red]"
        tol = "exact" if r.tolerance is None else f"±{r.tolerance:.3g}"
        now = _fmt(r.now)
        if r.note:
            if r.note not in notes:
                notes.append(r.note)
            now += f" [{notes.index(r.note) + 1}]"
        table.add_row(r.metric, _fmt(r.baseline), now, tol, verdict)
    if notes:
        table.caption = "  ".join(f"[{i}] {n}" for i, n in enumerate(notes, 1))
    return table
