"""Sweeps and Monte Carlo: a sweep file -> validated points -> an executor -> one normal run per point.

The parts live by concern: :mod:`rodrun.sweep_file` (the file's schema, its expansion into
points, their validation), :mod:`rodrun.sweep_executors` (in-process, local pool, Dask) and
:mod:`rodrun.sweep_summary` (journal, summary tables, the report). This module runs a sweep in
its directory and re-exports the public names.

The sweep directory ``DIR`` holds

    sweep.yaml        the sweep file as given
    sweep.json        the expanded sweep: absolute base path, axes, perturbations, every point's overrides
    results.jsonl     one JSON line per finished point (the journal ``--resume`` reads)
    summary.csv       one row per point (rodrun.sweep_summary)
    summary.parquet
    <index>-<label>/  one normal run directory per point

Statuses: ``completed`` and ``diverged`` (results; skipped by ``--resume``), ``error`` (the point
raised; message says what), ``interrupted`` (stopped by Ctrl-C; both re-run on resume).
Before anything runs every point is validated and the disk the logs will take is estimated
(said through ``say``; refused when it cannot fit).
"""

from __future__ import annotations

import json
import os
import shutil
import time
import uuid
from pathlib import Path
from typing import Any, Callable, Sequence

from .sweep_executors import (
    ClusterError,
    Interrupt,
    PointTask,
    connect,
    cpu_count,
    run_dask,
    run_inprocess,
    run_point,
    run_pool,
    warm_up,
)
from .sweep_file import Perturb, Point, Sweep, SweepError, load_sweep, validate_points, yaml_value
from .sweep_summary import (
    FINAL_STATUSES,
    TIMING_COLUMNS,
    SweepOutcome,
    disk_estimate,
    read_journal,
    read_meta,
    read_summary,
    summary_rows,
    write_summary,
)

__all__ = [
    "SweepError",
    "ClusterError",
    "Sweep",
    "Point",
    "Perturb",
    "SweepOutcome",
    "load_sweep",
    "validate_points",
    "run_sweep",
    "resume_sweep",
    "open_sweep_dir",
    "run_point",
    "read_summary",
    "summary_rows",
    "yaml_value",
    "warm_up",
    "TIMING_COLUMNS",
]

SWEEPS_ROOT = Path("runs") / "sweeps"
SUMMARY_EVERY = 2.0  # s between two rewrites of summary.csv/parquet while the sweep runs


def run_sweep(
    sweep: Sweep,
    out_dir: Path | None = None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    logs: bool = True,
    on_start: Callable[[int, int], None] | None = None,
    on_result: Callable[[dict], None] | None = None,
    stop: Callable[[], bool] | None = None,
    say: Callable[[str], None] | None = None,
) -> SweepOutcome:
    """Validate every point, then run the points not yet final; write the summary on every exit path.

    out_dir: the sweep directory (new or empty; None = runs/sweeps/<name>/<stamp>/); with
    resume=True an existing sweep directory whose final points are skipped. workers: local
    processes (None = the CPU count, 1 = in-process); scheduler: a Dask scheduler address
    (overrides workers). logs=False: no run.mcap per point. on_start(total, already_done) and
    on_result(result) report progress; say(line): notes before the start (the disk estimate).
    stop: polled between points (and, in-process, during them); SIGINT/SIGTERM also stop the
    sweep (the running points end as "interrupted").
    """
    specs = validate_points(sweep)  # every point, before anything is created
    if workers is not None and workers < 1:
        raise SweepError(f"--workers must be >= 1, got {workers}")
    explicit = out_dir is not None
    out_dir = Path(out_dir) if explicit else default_sweep_dir(sweep.name)
    if resume and not (out_dir / "sweep.json").is_file():
        raise SweepError(f"--resume {out_dir}: not a sweep directory (no sweep.json)")
    client = connect(scheduler) if scheduler else None  # an unreachable cluster fails before any file
    try:
        with Interrupt(stop) as stopping:  # from the first file on, a signal stops the sweep cleanly
            return _run_claimed(sweep, specs, out_dir, explicit, stopping, workers=workers, scheduler=scheduler,
                                client=client, resume=resume, logs=logs, on_start=on_start, on_result=on_result,
                                say=say)
    finally:
        if client is not None:
            try:
                client.close(timeout=2)
            except Exception:  # noqa: BLE001 - closing a lost connection must not hide the real error
                pass


def _check_disk(sweep: Sweep, specs: Sequence, indices: Sequence[int], out_dir: Path, logs: bool,
                say: Callable[[str], None] | None) -> None:
    """Say what the points' logs will take; refuse when even their compressed lower bound cannot fit."""
    from .runner import LOG_COMPRESSION_BOUND, _human

    if not logs or not indices:
        return
    sizes = {i: disk_estimate([specs[i]], logs) for i in indices}  # each point's raw log, estimated once
    raw = sum(sizes.values())
    least = sum(size / LOG_COMPRESSION_BOUND[specs[i].log.compression] for i, size in sizes.items())
    anchor = next((p for p in (out_dir, *out_dir.parents) if p.exists()), Path("."))
    try:
        free = shutil.disk_usage(anchor).free
    except OSError:
        free = None
    if free is not None and least > free:
        raise SweepError(f"sweep {sweep.source}: the logs of {len(indices)} points need at least "
                         f"{_human(least)} (up to {_human(raw)}), more than the {_human(free)} "
                         f"free at {anchor}; --no-logs keeps only metrics, or split the sweep")
    if say is not None:
        room = f", {_human(free)} free" if free is not None else ""
        say(f"disk: up to {_human(raw)} of logs for {len(indices)} points ({_human(raw / len(indices))} each; "
            f"--no-logs keeps only metrics{room})")


def _run_claimed(sweep: Sweep, specs: Sequence, out_dir: Path, explicit: bool, stopping: Interrupt, *,
                 resume: bool, logs: bool, say: Callable[[str], None] | None, **kwargs: Any) -> SweepOutcome:
    if not resume:
        _check_disk(sweep, specs, range(len(specs)), out_dir, logs, say)
        _claim(out_dir, explicit)
    with _Lock(out_dir) as lock:  # one sweep process per directory (a second --resume DIR is refused)
        done: dict[int, dict] = {}
        if resume:
            done = _resumable(out_dir, sweep, specs)
            _check_disk(sweep, specs, [i for i in range(len(specs)) if i not in done], out_dir, logs, say)
        else:
            (out_dir / "sweep.yaml").write_text(sweep.text, encoding="utf-8")
            (out_dir / "sweep.json").write_text(json.dumps(sweep.to_json(), indent=1) + "\n", encoding="utf-8")
        return _run_locked(sweep, specs, out_dir.resolve(), done, stopping, logs=logs, lock_fd=lock.fd, **kwargs)


def _run_locked(sweep: Sweep, specs: Sequence, out_dir: Path, done: dict[int, dict], stopping: Interrupt, *,
                workers: int | None, scheduler: str | None, client, logs: bool, lock_fd: int | None,
                on_start: Callable[[int, int], None] | None, on_result: Callable[[dict], None] | None) -> SweepOutcome:
    from .spec import dump_resolved

    results = dict(done)
    attempt = uuid.uuid4().hex  # this run of the sweep: its points' retries may reclaim their directories
    todo = []
    for p, spec in zip(sweep.points, specs):
        if p.index in done:
            continue
        run_dir = out_dir / p.label
        if run_dir.is_symlink() or run_dir.is_file():
            run_dir.unlink()
        elif run_dir.exists():  # a partial directory of an earlier, unfinished attempt of this point
            shutil.rmtree(run_dir)
        todo.append(PointTask(p.index, p.label, dump_resolved(spec), str(run_dir), logs, spec, attempt))
    n_workers = 1 if scheduler else min(workers or cpu_count(), max(1, len(todo)))
    executor = f"dask {scheduler}" if scheduler else "in-process" if n_workers == 1 else f"{n_workers} local processes"

    def started() -> None:
        if on_start is not None:
            on_start(len(sweep.points), len(done))

    journal_path = out_dir / "results.jsonl"
    torn = False
    if done or journal_path.exists():  # read (and checked) by _resumable: a regular file
        with open(journal_path, "rb") as f:
            if f.seek(0, os.SEEK_END):
                f.seek(-1, os.SEEK_END)
                torn = f.read(1) != b"\n"
    journal = open(journal_path, "a", encoding="utf-8")
    if torn:  # a line cut by a kill must not swallow the first new record
        journal.write("\n")
    last_write = [time.monotonic()]
    ran = [0]
    by_index = {p.index: p for p in sweep.points}

    def record(result: dict) -> None:
        if result["status"] == "skipped":
            return
        p = by_index[result["index"]]
        rec = {"index": p.index, "point": p.label, "values": p.values, "status": result["status"],
               "message": result.get("message") or "", "metrics": result.get("metrics"),
               "run": p.label, "host": result.get("host", ""), "elapsed": result.get("elapsed", 0.0),
               "cpu_time": result.get("cpu_time")}
        journal.write(json.dumps(rec, allow_nan=False) + "\n")
        journal.flush()
        results[p.index] = rec
        ran[0] += 1
        if time.monotonic() - last_write[0] > SUMMARY_EVERY:
            write_summary(out_dir, sweep, results)
            last_write[0] = time.monotonic()
        if on_result is not None:
            on_result(rec)

    t0 = time.perf_counter()
    interrupted = False
    try:
        if not todo:
            started()
        elif scheduler:
            started()
            run_dask(todo, record, stopping, client)
        elif n_workers == 1:
            started()
            run_inprocess(todo, record, stopping)
        else:  # the progress bar (a thread) starts once the workers exist: they may be forked
            run_pool(todo, record, stopping, n_workers, started, lock_fd=lock_fd)
    except KeyboardInterrupt:  # a second signal (library use): the summary below still holds what finished
        interrupted = True
    finally:
        journal.close()
        write_summary(out_dir, sweep, results)
    interrupted = interrupted or stopping() or any(r["status"] == "interrupted" for r in results.values())
    return SweepOutcome(out_dir=out_dir, sweep=sweep, results=results, ran=ran[0], skipped=len(done),
                        interrupted=interrupted, wall_time=time.perf_counter() - t0, executor=executor)


def _resumable(out_dir: Path, sweep: Sweep, specs: Sequence) -> dict[int, dict]:
    """Final results of an earlier run of this sweep in out_dir (each checked against its spec).

    A point whose directory, metrics.json or spec.resolved.yaml is gone runs again (it cannot be
    checked); one whose stored spec differs from its spec now refuses the resume.
    """
    from .safeio import read_user_text
    from .spec import dump_resolved
    from .yamlio import MAX_SPEC_BYTES

    done = {}
    for index, rec in read_journal(out_dir).items():
        if index >= len(sweep.points) or rec.get("status") not in FINAL_STATUSES:
            continue
        p = sweep.points[index]
        run_dir = out_dir / p.label
        stored = run_dir / "spec.resolved.yaml"
        if rec.get("point") != p.label or not (run_dir / "metrics.json").is_file() or not stored.is_file():
            continue  # gone, renamed or incomplete: run it again
        text = read_user_text(stored, "resolved spec", SweepError, max_bytes=MAX_SPEC_BYTES)
        if text != dump_resolved(specs[index]):
            raise SweepError(f"--resume {out_dir}: point {index} ({p.label}) was run from a different spec "
                             f"(was {sweep.base} edited?); start a new sweep")
        done[index] = rec
    return done


def open_sweep_dir(out_dir: Path) -> Sweep:
    """The sweep stored in a sweep directory (sweep.yaml + sweep.json's absolute base and perturbations)."""
    from .safeio import read_user_text
    from .yamlio import MAX_SPEC_BYTES

    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise SweepError(f"{out_dir}: not a sweep directory (not found)")
    if not (out_dir / "sweep.json").exists() or not (out_dir / "sweep.yaml").exists():
        raise SweepError(f"{out_dir}: not a sweep directory (no sweep.json and sweep.yaml)")
    meta = read_meta(out_dir)
    meta_path = out_dir / "sweep.json"
    base, source, perturb = meta.get("base"), meta.get("source"), meta.get("perturb")
    if not isinstance(base, str) or not base:
        raise SweepError(f"{meta_path}: unreadable (base must be a path, got {type(base).__name__})")
    if source is not None and not isinstance(source, str):
        raise SweepError(f"{meta_path}: unreadable (source must be a path, got {type(source).__name__})")
    if perturb is not None and not isinstance(perturb, dict):
        raise SweepError(f"{meta_path}: unreadable (perturb must be a mapping, got {type(perturb).__name__})")
    copy = read_user_text(out_dir / "sweep.yaml", "sweep copy", SweepError, max_bytes=MAX_SPEC_BYTES)
    return load_sweep(Path(source or out_dir / "sweep.yaml"), text=copy, base=base, perturb=perturb)


def resume_sweep(out_dir: Path, sweep_file: Path | None = None, **kwargs: Any) -> SweepOutcome:
    """Run the points of the sweep in out_dir that are not final yet (completed/diverged are kept)."""
    from .safeio import read_user_text
    from .yamlio import MAX_SPEC_BYTES

    sweep = open_sweep_dir(out_dir)
    if sweep_file is not None:
        given = read_user_text(sweep_file, "sweep", SweepError, max_bytes=MAX_SPEC_BYTES)
        if given != sweep.text:
            raise SweepError(f"--resume {out_dir}: {sweep_file} differs from the sweep.yaml stored there "
                             "(resume runs the stored sweep; leave out the SWEEP argument)")
    return run_sweep(sweep, out_dir, resume=True, **kwargs)


# ---------------------------------------------------------------- progress
class SweepProgress:
    """A rich progress bar over points with ETA and status counts (stderr, for a TTY)."""

    def __init__(self, stream=None) -> None:
        import sys

        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self.progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("{task.fields[counts]}"), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
            console=Console(file=stream or sys.stderr), transient=True,
        )
        self.counts: dict[str, int] = {}
        self._task = None

    def start(self, total: int, already: int) -> None:
        self.progress.start()
        self._task = self.progress.add_task("sweep", total=total, completed=already,
                                            counts=f"({already} from before)" if already else "")

    def result(self, rec: dict) -> None:
        self.counts[rec["status"]] = self.counts.get(rec["status"], 0) + 1
        text = ", ".join(f"{v} {k}" for k, v in sorted(self.counts.items()))
        self.progress.update(self._task, advance=1, counts=text)

    def stop(self) -> None:
        self.progress.stop()


# ------------------------------------------------------------ directories
def default_sweep_dir(name: str, root: Path = SWEEPS_ROOT) -> Path:
    from .runner import default_run_dir

    return default_run_dir(name, root)


def _claim(out_dir: Path, explicit: bool) -> None:
    """Create/claim the sweep directory: a new or empty one (never a used one)."""
    if explicit:
        if out_dir.exists() and not out_dir.is_dir():
            raise SweepError(f"--out {out_dir}: exists and is not a directory")
        if out_dir.is_dir() and any(out_dir.iterdir()):
            raise SweepError(f"--out {out_dir}: exists and is not empty (a sweep never writes into a used "
                             "directory; --resume DIR continues a sweep)")
        blocker = next((q for q in out_dir.parents if q.exists()), None)
        if not out_dir.exists() and blocker is not None and not blocker.is_dir():
            raise SweepError(f"--out {out_dir}: cannot create a directory under {blocker}, which is a file")
        out_dir.mkdir(parents=True, exist_ok=True)
    else:
        out_dir.mkdir(parents=True, exist_ok=False)
    try:  # exclusive creation: two sweeps racing for one empty directory cannot both win
        with open(out_dir / "sweep.json", "x", encoding="utf-8"):
            pass
    except FileExistsError:
        raise SweepError(f"--out {out_dir}: claimed by another sweep") from None


class _Lock:
    """An advisory lock (flock) on DIR/.lock while a sweep runs in it (a second `--resume DIR` is refused).

    The kernel drops the lock when the holding process ends, however it ends; the pool workers
    close their forked copy of it at start (rodrun.sweep_executors), so only the sweep holds it.
    DIR/.lock holds the holder's pid, named in the refusal.
    """

    def __init__(self, out_dir: Path) -> None:
        self.path = out_dir / ".lock"
        self.fd: int | None = None

    def __enter__(self) -> "_Lock":
        try:
            import fcntl
        except ImportError:  # no advisory locks on this platform
            return self
        try:
            self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
        except OSError as err:
            raise SweepError(f"{self.path}: cannot open the sweep's lock ({err.strerror})") from None
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(self.fd, 32, 0).decode("ascii", "replace").strip()
            os.close(self.fd)
            self.fd = None
            who = f" (pid {holder})" if holder.isdigit() else ""
            raise SweepError(f"{self.path.parent}: another rodrun sweep is running in this directory{who}") from None
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, f"{os.getpid()}\n".encode(), 0)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing releases the lock
