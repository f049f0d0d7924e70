"""The runs a user accumulates: list them, compare their metrics, export a run's channels as a table.

``list_runs(root)``   every run directory under root (one with spec.resolved.yaml and a
                      metrics.json or run.mcap): name, start, status, what differs from the
                      defaults (every field of the resolved spec, a sweep's base included) and,
                      for a sweep point, its swept values; tip error, wall time.
``compare(targets)``  metrics side by side, with relative differences to the first.
``export_run(run)``   every channel of a run as one wide table: one row per logged tick, a
                      ``t`` column and one column per scalar (``plant.theta.0``, ...,
                      ``control.J.3``; a spatial run's ``plant.z.<k>``, ``plant.quat.<j>``,
                      ``plant.omega.<j>``; fields empty for the rod kind give none), as CSV or Parquet.

``RUN`` arguments accept a run directory or its ``run.mcap``. Every file read here (metrics.json,
spec.resolved.yaml, sweep.json) goes through rodrun.safeio's reader: regular files only, size-capped,
a non-blocking open (a FIFO or /dev/zero is refused, never read).
"""

from __future__ import annotations

import functools
import json
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .errors import RodrunError
from .geometry import as_2d

__all__ = ["RunsError", "RunRow", "list_runs", "compare", "export_run", "channel_table", "resolve_run"]


class RunsError(RodrunError, ValueError):
    """A RUN argument that is not a run (names it), or a bad export request; exit 2."""

    exit_code = 2


# ------------------------------------------------------------------ listing
@dataclass
class RunRow:
    """One run in `rodrun runs`."""

    path: str
    name: str
    start: str  # ISO time the run started (spec.resolved.yaml is written at the start)
    status: str
    changes: str  # the fields of the resolved spec that differ from the defaults (the name aside)
    swept: str  # the swept values of a sweep point (default or not), else ""
    tip_error_rms: float | None
    tip_error_max: float | None
    wall_time: float | None


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    out[prefix[:-1]] = d
    return out


#: size caps of the files a listing or comparison reads (a run's are a few kB)
MAX_METRICS_BYTES = 1 << 20
MAX_SPEC_BYTES = 1 << 20
MAX_SWEEP_BYTES = 64 << 20  # sweep.json lists every point of a sweep


#: the smallest spec of a spatial rod (rhoI has no default: a spatial rod needs some rotary inertia); a spatial
#: run's listing is against its defaults, the model section against SpatialModel's own (rhoI included)
_SPATIAL_MINIMAL = {"model": {"kind": "spatial", "rhoI": 2e-5}, "controller": {}}


@functools.lru_cache(maxsize=2)
def _defaults(kind: str = "planar") -> dict[str, Any]:
    """The default experiment's resolved fields of a rod kind, flattened (computed once per process and kind)."""
    try:
        import yaml

        from .spec import dump_resolved, load_spec, parse_spec

        if kind != "spatial":
            return _flatten(yaml.safe_load(dump_resolved(load_spec(None))))
        from .spatial.spec import SpatialModel

        base = _flatten(yaml.safe_load(dump_resolved(parse_spec(dict(_SPATIAL_MINIMAL), "spatial defaults"))))
        return {**base, **_flatten({"model": SpatialModel().model_dump(mode="json")})}
    except Exception:  # noqa: BLE001 - no diff column rather than no listing
        return {}


def _changes(spec: dict | None) -> str:
    from .sweep import yaml_value

    if not isinstance(spec, dict):
        return ""
    model = spec.get("model")
    flat = _flatten(spec)
    base = _defaults("spatial" if isinstance(model, dict) and model.get("kind") == "spatial" else "planar")
    if not base:
        return ""
    diffs = [f"{k}={yaml_value(v)}" for k, v in flat.items() if k not in ("name",) and base.get(k, object()) != v]
    return " ".join(diffs)


def _sweep_points(sweep_dir: Path, cache: dict) -> dict[str, dict]:
    if sweep_dir not in cache:
        points = {}
        try:
            meta = _read_json(sweep_dir / "sweep.json", MAX_SWEEP_BYTES)
            points = {p["label"]: p["values"] for p in (meta or {}).get("points", [])}
        except (KeyError, TypeError, AttributeError):
            pass
        cache[sweep_dir] = points
    return cache[sweep_dir]


def _read_text(path: Path, max_bytes: int) -> str:
    """A run file's text through the safe reader (regular file, at most max_bytes); RunsError naming it."""
    from .safeio import read_user_text

    return read_user_text(path, "run file", RunsError, max_bytes=max_bytes)


def _parse_json(path: Path, max_bytes: int) -> Any:
    """The JSON value of a run file; RunsError (one line, exit 2) if unreadable, invalid or nested too deeply."""
    text = _read_text(path, max_bytes)
    try:
        return json.loads(text)
    except ValueError as exc:
        raise RunsError(f"{path}: not valid JSON ({exc})") from None
    except RecursionError:
        raise RunsError(f"{path}: JSON nested too deeply to be a rodrun file") from None


def _read_json(path: Path, max_bytes: int = MAX_METRICS_BYTES) -> dict | None:
    """A JSON object of a run directory, or None if absent, unreadable or not an object (a listing goes on)."""
    if not path.exists():
        return None
    try:
        data = _parse_json(path, max_bytes)
    except RunsError:
        return None
    return data if isinstance(data, dict) else None


def _read_spec(path: Path) -> dict | None:
    import yaml

    try:
        spec = yaml.safe_load(_read_text(path, MAX_SPEC_BYTES))
    except (RunsError, yaml.YAMLError, RecursionError):
        return None
    return spec if isinstance(spec, dict) else None


def list_runs(root: str | Path = "runs") -> list[RunRow]:
    """Every run directory under root, oldest first."""
    from .sweep import yaml_value

    root = Path(root)
    if not root.exists():
        raise RunsError(f"{root}: no such directory")
    if not root.is_dir():
        raise RunsError(f"{root}: not a directory")
    dirs = sorted({p.parent for p in root.rglob("spec.resolved.yaml")
                   if (p.parent / "metrics.json").exists() or (p.parent / "run.mcap").exists()})
    rows, sweeps = [], {}
    for d in dirs:
        spec_path = d / "spec.resolved.yaml"
        spec = _read_spec(spec_path)
        metrics = _read_json(d / "metrics.json")
        status = str(metrics.get("status")) if metrics else "unfinished (no metrics.json)"
        points = _sweep_points(d.parent, sweeps) if (d.parent / "sweep.json").exists() else {}
        swept = points.get(d.name)
        swept_txt = " ".join(f"{k}={yaml_value(v)}" for k, v in swept.items()) if isinstance(swept, dict) else ""

        def metric(name: str) -> float | None:
            v = (metrics or {}).get(name)
            return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None

        rows.append(RunRow(
            path=str(d), name=str(spec.get("name", d.name)) if isinstance(spec, dict) else d.name,
            start=datetime.fromtimestamp(spec_path.stat().st_mtime).isoformat(timespec="seconds"),
            status=status, changes=_changes(spec), swept=swept_txt, tip_error_rms=metric("tip_error_rms"),
            tip_error_max=metric("tip_error_max"), wall_time=metric("wall_time"),
        ))
    rows.sort(key=lambda r: (r.start, r.path))
    return rows


def runs_table(rows: Sequence[RunRow], title: str):
    """A rich Table of list_runs rows (errors in mm, wall time in s)."""
    from rich.table import Table

    table = Table(title=title)
    for col, just in (("name", "left"), ("start", "left"), ("status", "left"), ("differs from defaults", "left"),
                      ("tip rms (mm)", "right"), ("tip max (mm)", "right"), ("wall (s)", "right"), ("path", "left")):
        table.add_column(col, justify=just, overflow="fold")
    mm = lambda v: "-" if v is None else f"{1e3 * v:.4g}"  # noqa: E731
    for r in rows:
        differs = (f"swept: {r.swept}; " if r.swept else "") + (r.changes or "-")
        table.add_row(r.name, r.start, r.status, differs, mm(r.tip_error_rms), mm(r.tip_error_max),
                      "-" if r.wall_time is None else f"{r.wall_time:.3g}", r.path)
    return table


def runs_json(rows: Sequence[RunRow]) -> str:
    return json.dumps([asdict(r) for r in rows], indent=2) + "\n"


# -------------------------------------------------------------- comparing
def resolve_run(target: str | Path) -> Path:
    """A run directory or its run.mcap -> the run.mcap path (which must exist)."""
    p = Path(target)
    if p.is_dir():
        p = p / "run.mcap"
        if not p.exists():
            raise RunsError(f"{target}: a directory without run.mcap (not a run directory, or run with --no-logs)")
    elif not p.exists():
        raise RunsError(f"{target}: no such run (expected a run directory or its run.mcap)")
    return p


def load_metrics(target: str | Path) -> tuple[str, dict]:
    """(label, metrics) of a run directory, a run.mcap or a metrics.json file."""
    from .metrics import metrics_from_run

    p = Path(target)
    if p.is_dir():
        if (p / "metrics.json").is_file():
            p = p / "metrics.json"
        elif not (p / "run.mcap").is_file():
            raise RunsError(f"{target}: not a run directory (no metrics.json or run.mcap)")
    if not p.exists():
        raise RunsError(f"{target}: no such run or metrics file")
    if p.suffix == ".mcap":
        from .log import read_run

        run = read_run(p)
        return str(target), run.metrics if run.metrics is not None else metrics_from_run(run)
    data = _parse_json(p, MAX_METRICS_BYTES)
    if not isinstance(data, dict):
        raise RunsError(f"{p}: not a JSON metrics object")
    return str(target), data


def _experiment(target: str | Path):
    """The resolved experiment of a run directory, run.mcap or metrics.json: from the spec recorded with it (the
    log's attachment, else spec.resolved.yaml beside it); None if it cannot be found or read."""
    from .errors import LogError
    from .metrics import experiment_of

    p = Path(target)
    mcap = p if p.suffix == ".mcap" else p / "run.mcap" if p.is_dir() else p.parent / "run.mcap"
    if mcap.is_file():
        from .log.series import read_head

        try:
            exp = experiment_of(read_head(mcap))
        except LogError:
            exp = None
        if exp is not None:
            return exp
    spec = (p if p.is_dir() else p.parent) / "spec.resolved.yaml"
    if spec.is_file():
        from .spec import experiment_from_yaml

        try:
            return experiment_from_yaml(_read_text(spec, MAX_SPEC_BYTES))
        except RodrunError:
            return None
    return None


def run_conditions(target: str | Path, metrics: dict | None = None) -> dict[str, Any]:
    """The run conditions (rodrun.metrics.CONDITIONS) of a run directory, run.mcap or metrics.json: from the
    spec recorded with it (:func:`_experiment`) and the metrics' window. Conditions that cannot be found are
    left out."""
    from .metrics import conditions_of

    return conditions_of(_experiment(target), metrics)


def _relative(v: Any, v0: Any) -> float | None:
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (v, v0)):
        return None
    if v0 == 0:
        return 0.0 if v == 0 else None
    return (v - v0) / abs(v0)


def compare(targets: Sequence[str | Path]) -> dict:
    """{"runs": [labels], "metrics": {name: {"values": [...], "relative": [None, rel2, ...]}}, "units": {name: unit}}.

    Metrics: the numeric ones and status, in the order of the first run, then any the others add.
    relative: (v_i - v_1) / |v_1| (None where either is missing or v_1 = 0 != v_i). units: each metric's
    unit in these runs (the torque metrics "N m | N" when moment and tendon runs are compared).
    """
    from .metrics import NUMERIC_METRICS, input_kind, units

    if not targets:
        raise RunsError("compare needs at least one run")
    loaded = [load_metrics(t) for t in targets]
    names = ["status"] + [m for m in NUMERIC_METRICS if any(m in d for _, d in loaded)]
    for _, d in loaded:
        names += [k for k, v in d.items() if k not in names and isinstance(v, (int, float)) and not isinstance(v, bool)]
    table = {}
    for name in names:
        values = [d.get(name) for _, d in loaded]
        table[name] = {"values": values, "relative": [None] + [_relative(v, values[0]) for v in values[1:]]}
    per_run = [units(input_kind(_experiment(t))) for t in targets]  # N m for moments, N for tendon tensions
    unit = {n: " | ".join(dict.fromkeys(u.get(n, "") for u in per_run)) for n in names}
    return {"runs": [label for label, _ in loaded], "metrics": table, "units": {n: u for n, u in unit.items() if u}}


def compare_table(result: dict):
    from rich.table import Table

    table = Table(title="compare (relative to the first run)")
    table.add_column("metric")
    for i, label in enumerate(result["runs"]):
        table.add_column(label if i == 0 else f"{label}", justify="right", overflow="fold")
    for name, entry in result["metrics"].items():
        cells = []
        for i, (v, rel) in enumerate(zip(entry["values"], entry["relative"])):
            text = "-" if v is None else f"{v:.4g}" if isinstance(v, float) else str(v)
            if i > 0 and rel is not None and isinstance(v, (int, float)) and name != "status":
                text += f" ({100 * rel:+.3g} %)"
            cells.append(text)
        unit = result.get("units", {}).get(name, "")
        table.add_row(f"{name} ({unit})" if unit else name, *cells)
    return table


# ---------------------------------------------------------------- export
def channel_table(run) -> tuple[list[str], list[np.ndarray]]:
    """(column names, columns (T,)) of a run: t, then channel.field.i for every logged scalar."""
    from .channels import CHANNELS

    chans = run.channels
    order = [c for c in CHANNELS if c in chans] + sorted(c for c in chans if c not in CHANNELS)
    if not order:
        raise RunsError(f"{getattr(run, 'path', 'run')}: no channels logged")
    t = np.asarray(chans[order[0]]["t"], dtype=float)
    names, cols = ["t"], [t]
    for ch in order:
        tc = np.asarray(chans[ch]["t"], dtype=float)
        if tc.shape != t.shape or not np.array_equal(tc, t):
            raise RunsError(f"{getattr(run, 'path', 'run')}: channel {ch} is not logged at the ticks of {order[0]}")
        # the channel table's fields in order (empty ones give no column; a log's schema may predate some)
        fields = [f for f in CHANNELS[ch] if f in chans[ch]] if ch in CHANNELS else [f for f in chans[ch] if f != "t"]
        for f in fields:
            a = as_2d(np.asarray(chans[ch][f], dtype=float))
            for i in range(a.shape[1]):
                names.append(f"{ch.strip('/').replace('/', '.')}.{f}.{i}")
                cols.append(a[:, i])
    return names, cols


def export_run(target: str | Path, to: str, out: str | Path | None = None) -> Path:
    """Write a run's channels as one wide CSV or Parquet table; returns the file written.

    out: a file, or a directory to write run.<to> into; default: run.<to> beside the run.mcap.
    The file is replaced atomically (a reader never sees half a table).
    """
    from .log import read_run
    from .safeio import check_output_target, write_atomically

    if to not in ("csv", "parquet"):
        raise RunsError(f"--to {to!r}: expected csv or parquet")
    mcap = resolve_run(target)
    dest = Path(out) if out is not None else mcap.with_suffix(f".{to}")
    if dest.is_dir():
        dest = dest / f"run.{to}"
    check_output_target(dest, "-o")  # before reading the log; write_atomically checks again
    names, cols = channel_table(read_run(mcap))

    if to == "csv":
        def write(tmp: Path) -> None:
            data = np.column_stack(cols) if cols else np.empty((0, 0))
            with open(tmp, "w", encoding="utf-8", newline="") as f:
                f.write(",".join(names) + "\n")
                np.savetxt(f, data, delimiter=",", fmt="%.17g")  # %.17g: every float64 round-trips
    else:
        def write(tmp: Path) -> None:
            import pyarrow as pa
            import pyarrow.parquet as pq

            pq.write_table(pa.table({n: pa.array(c, type=pa.float64()) for n, c in zip(names, cols)}), tmp)

    write_atomically(dest, write, "-o")
    return dest
