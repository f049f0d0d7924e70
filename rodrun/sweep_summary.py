"""A sweep's results: the journal (results.jsonl), the summary tables and the lines a user reads.

``DIR/results.jsonl`` holds one JSON line per finished point (:class:`JournalRecord`, validated
when ``--resume`` reads it back; a torn last line is ignored). ``summary.csv`` and
``summary.parquet`` hold one row per finished point: index, point, swept values (columns named
by the dotted path), status, message, every metric by its metrics.json name, run, host, elapsed
(wall s of the point) and cpu_time (CPU s of the thread that ran it).

With perturbations (``perturb`` in the sweep file) two more columns follow the status:
``outcome`` (tracks: tip error RMS within :data:`TRACKING_THRESHOLD`; misses; diverged; error;
interrupted; completed when the run has no tip error) and ``sensitive`` (on every row of a
cell: true when the cell's runs do not all share one outcome and one ``shape_branch``; empty
until every run of the cell finished). Every file here is read through :mod:`rodrun.safeio`
(regular files only, size-capped).
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .safeio import iter_user_lines, read_user_file, read_user_json, write_atomically
from .sweep_file import Sweep, SweepError, yaml_value

#: Summary columns that legitimately differ between executors (everything else must be equal).
TIMING_COLUMNS = ("wall_time", "realtime_factor", "elapsed", "cpu_time", "run", "host")
#: Statuses that are results: --resume does not run these points again.
FINAL_STATUSES = ("completed", "diverged")
STATUSES = ("completed", "diverged", "error", "interrupted")
TRACKING_THRESHOLD = 1e-3  # m: a point "tracks" when its tip error RMS is within it (1 mm)
MAX_JOURNAL_BYTES = 512 << 20  # results.jsonl: ~1 kB a point, 100,000 points
MAX_SUMMARY_BYTES = 512 << 20  # summary.parquet
MAX_META_BYTES = 64 << 20  # sweep.json: ~0.5 kB a point
SENSITIVE_LISTED = 6  # cells named in the report


# ------------------------------------------------------------------ journal
class JournalRecord(BaseModel):
    """One line of results.jsonl: what a finished point left."""

    model_config = ConfigDict(extra="ignore", frozen=True)

    index: int = Field(ge=0)
    point: str
    values: dict[str, Any]
    status: str
    message: str = ""
    metrics: dict[str, Any] | None = None
    run: str = ""
    host: str = ""
    elapsed: float | None = 0.0
    cpu_time: float | None = None


def read_journal(out_dir: Path) -> dict[int, dict]:
    """The last result per point index in results.jsonl (a line torn by a kill is ignored).

    A record of the wrong shape (tampered, or another program's file) is refused: SweepError
    naming the line.
    """
    path = Path(out_dir) / "results.jsonl"
    if not path.exists() and not path.is_symlink():
        return {}
    results: dict[int, dict] = {}
    for number, line in iter_user_lines(path, "journal", SweepError, max_bytes=MAX_JOURNAL_BYTES):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by a kill mid-write (then resumed after): that point simply runs again
        except RecursionError:
            raise SweepError(f"{path}: line {number}: nested too deeply (not a record this sweep wrote)") from None
        try:
            checked = JournalRecord.model_validate(rec)
        except ValidationError as err:
            e = err.errors(include_url=False)[0]
            where = ".".join(str(x) for x in e["loc"]) or "(record)"
            raise SweepError(f"{path}: line {number}: {where}: {e['msg']} (not a record this sweep wrote)") from None
        results[checked.index] = checked.model_dump()
    return results


def read_meta(out_dir: Path) -> dict:
    """sweep.json of a sweep directory (rodrun.safeio.read_user_json: regular file, size-capped), a mapping."""
    path = Path(out_dir) / "sweep.json"
    meta = read_user_json(path, "sweep description", SweepError, max_bytes=MAX_META_BYTES)
    if not isinstance(meta, dict):
        raise SweepError(f"{path}: unreadable (expected a JSON object, got {type(meta).__name__})")
    return meta


# ------------------------------------------------------------------ summary
def _flat_metrics(metrics: dict | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in (metrics or {}).items():
        if k in ("status", "message", "reasons"):
            continue  # the status/message columns; reasons stay in metrics.json
        if isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                out[f"{k}.{i}"] = x
        elif not isinstance(v, dict):
            out[k] = v
    return out


def _cell(v: Any) -> Any:
    return v if v is None or isinstance(v, (bool, int, float, str)) else yaml_value(v)


def outcome(rec: dict) -> str:
    """What a point's run did, as the robustness map reads it: tracks / misses / diverged / error / ..."""
    if rec["status"] != "completed":
        return rec["status"]
    err = (rec.get("metrics") or {}).get("tip_error_rms")
    if not (isinstance(err, (int, float)) and not isinstance(err, bool) and math.isfinite(err)):
        return "completed"
    return "tracks" if err <= TRACKING_THRESHOLD else "misses"


def _branch(rec: dict) -> Any:
    return (rec.get("metrics") or {}).get("shape_branch")


def sensitive_cells(sweep: Sweep, results: dict[int, dict]) -> dict[int, bool | None]:
    """Per cell (its nominal point's index): whether its runs differ in outcome or shape branch;
    None while a run of the cell has not finished. Empty without perturbations."""
    if sweep.perturb is None:
        return {}
    members: dict[int, list[int]] = {}
    for p in sweep.points:
        members.setdefault(p.cell, []).append(p.index)
    out: dict[int, bool | None] = {}
    for cell, indices in members.items():
        recs = [results.get(i) for i in indices]
        if any(r is None for r in recs):
            out[cell] = None
        else:
            out[cell] = len({(outcome(r), _branch(r)) for r in recs}) > 1
    return out


def summary_rows(sweep: Sweep, results: dict[int, dict]) -> tuple[list[str], list[dict]]:
    """(columns, rows) of the summary: one row per finished point, by index."""
    from .metrics import NUMERIC_METRICS

    flags = sensitive_cells(sweep, results)
    cells = {p.index: p.cell for p in sweep.points}
    marks = ["outcome", "sensitive"] if sweep.perturb is not None else []
    rows, metric_cols = [], []
    for index in sorted(results):
        rec = results[index]
        flat = _flat_metrics(rec.get("metrics"))
        for k in flat:
            if k not in metric_cols:
                metric_cols.append(k)
        row = {"index": index, "point": rec["point"]}
        for c in sweep.columns:
            row[c] = _cell(rec["values"].get(c))
        row.update(status=rec["status"], message=rec.get("message") or "")
        if marks:
            row.update(outcome=outcome(rec), sensitive=flags.get(cells.get(index, index)))
        row.update(flat)
        row.update(run=rec["run"], host=rec.get("host", ""), elapsed=rec.get("elapsed"), cpu_time=rec.get("cpu_time"))
        rows.append(row)
    order = {m: i for i, m in enumerate(NUMERIC_METRICS)}
    metric_cols.sort(key=lambda m: (order.get(m.split(".")[0], len(order)), m))
    columns = ["index", "point", *sweep.columns, "status", "message", *marks, *metric_cols,
               "run", "host", "elapsed", "cpu_time"]
    return columns, [{c: r.get(c) for c in columns} for r in rows]


def _csv_text(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _arrow_column(values: list):
    import pyarrow as pa

    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.int64())
    if present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], type=pa.float64())
    return pa.array([None if v is None else (v if isinstance(v, str) else _csv_text(v)) for v in values],
                    type=pa.string())


def write_summary(out_dir: Path, sweep: Sweep, results: dict[int, dict]) -> tuple[Path, Path]:
    """Write summary.csv and summary.parquet (atomically: a reader never sees half a file)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns, rows = summary_rows(sweep, results)

    def write_csv(tmp: Path) -> None:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(columns)
        for r in rows:
            w.writerow([_csv_text(r[c]) for c in columns])
        tmp.write_text(buf.getvalue(), encoding="utf-8")

    def write_parquet(tmp: Path) -> None:
        table = pa.table({c: _arrow_column([r[c] for r in rows]) for c in columns})
        pq.write_table(table, tmp)

    csv_path, pq_path = out_dir / "summary.csv", out_dir / "summary.parquet"
    write_atomically(csv_path, write_csv)
    write_atomically(pq_path, write_parquet)
    return csv_path, pq_path


def read_summary(out_dir: Path) -> list[dict]:
    """The rows of a sweep directory's summary.parquet (typed), in point order."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(out_dir) / "summary.parquet"
    if not path.exists():
        raise SweepError(f"{out_dir}: no summary.parquet (not a sweep directory, or no point finished)")
    data = read_user_file(path, "summary", SweepError, max_bytes=MAX_SUMMARY_BYTES)
    try:
        # no reader threads (CPU or I/O pool): a pool thread still alive at interpreter exit aborts the process
        # ("terminate called without an active exception", apache/arrow#34314), seen at `rodrun plot`'s exit
        return pq.read_table(pa.BufferReader(data), use_threads=False, pre_buffer=False).to_pylist()
    except Exception as err:  # noqa: BLE001 - any unreadable file is bad input
        raise SweepError(f"{path}: unreadable parquet ({' '.join(str(err).split())[:120]})") from None


# ------------------------------------------------------------- the outcome
@dataclass
class SweepOutcome:
    """What a sweep left: its directory, every point's result (by index) and how it ended."""

    out_dir: Path
    sweep: Sweep
    results: dict[int, dict]
    ran: int  # points run by this call
    skipped: int  # points already final (resume)
    interrupted: bool
    wall_time: float
    executor: str  # "in-process", "2 local processes", "dask tcp://..."

    def counts(self) -> dict[str, int]:
        c: dict[str, int] = {}
        for r in self.results.values():
            c[r["status"]] = c.get(r["status"], 0) + 1
        return c

    def sensitive(self) -> dict[int, bool | None]:
        """Per cell: whether a perturbation changed its outcome or branch (see :func:`sensitive_cells`)."""
        return sensitive_cells(self.sweep, self.results)

    def report(self) -> list[str]:
        """A few lines for the terminal (stdout): counts per status, speed, perturbation findings."""
        counts = ", ".join(f"{n} {s}" for s, n in sorted(self.counts().items())) or "none finished"
        lines = [f"{len(self.sweep.points)} points: {counts}" + (f" ({self.skipped} from before)" if self.skipped else "")]
        rate = f", {60 * self.ran / self.wall_time:.3g} points/min" if self.ran and self.wall_time > 0 else ""
        where = self.executor if self.executor == "in-process" else f"on {self.executor}"
        lines.append(f"ran {self.ran} in {self.wall_time:.3g} s {where}{rate}")
        pert = self.sweep.perturb
        if pert is not None:
            flags = self.sensitive()
            hit = [c for c, f in flags.items() if f]
            what = ", ".join(pert.fields)
            steps = ", ".join(f"{u:+d}" for u in pert.ulps)
            known = sum(1 for f in flags.values() if f is not None)
            line = f"perturbed ({steps} ulp of {what}): {len(hit)} of {known} cells change outcome or shape branch"
            if hit:
                labels = [self.sweep.points[c].label for c in hit[:SENSITIVE_LISTED]]
                line += ": " + ", ".join(labels) + (f" (+{len(hit) - SENSITIVE_LISTED} more)" if len(hit) > SENSITIVE_LISTED else "")
            lines.append(line)
        return lines

    def note(self) -> str | None:
        """The line for stderr when the sweep did not finish (exit 130)."""
        if self.exit_code == 130:
            return f"interrupted: rodrun sweep --resume {self.out_dir} runs the rest"
        return None

    @property
    def exit_code(self) -> int:
        if self.interrupted or len(self.results) < len(self.sweep.points):
            return 130
        return 1 if any(r["status"] == "error" for r in self.results.values()) else 0


def disk_estimate(specs: Sequence, logs: bool) -> int:
    """Bytes of uncompressed samples the points' logs hold at most (rodrun.runner.estimate_run_bytes)."""
    from .runner import estimate_run_bytes

    if not logs:
        return 0
    return sum(ticks * per_tick for ticks, per_tick in map(estimate_run_bytes, specs))
