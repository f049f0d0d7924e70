"""`rodrun sim` orchestration: run directory, sinks, progress, signals, exit codes.

The order matters for the "bad spec leaves nothing behind" rule: everything
that can reject the input (spec validation, which derives and checks everything) runs before
any file is created, and the run directory itself is created by the first
sink's ``start`` -- so even a late ``ParameterError`` from ``simulate``'s own
checks (which run before the sinks start) leaves no directory.

Run directory (default ``runs/<name>/<YYYYmmdd-HHMMSS>/``, suffixed ``-1``,
``-2``, ... when taken)::

    spec.resolved.yaml   the spec with every default filled in (also attached to the MCAP)
    run.mcap             the log (rodrun.log.McapSink), finalized on every status
    metrics.json         rodrun.metrics.metrics_from_run, also written to the MCAP's /metrics
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import re
import shutil
import signal
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any, Callable, Sequence, TextIO

from . import signals as _signals
from .channels import RunEnd, RunInfo, Sample, SimResult, Sink, layout, write_rows
from .errors import LogWriteError, SpecError
from .experiment import Experiment
from .safeio import RUN_FILES  # a run directory's own files (one list)
from .spec import dump_resolved

#: Exit code of `rodrun sim` per run status (bad spec = SpecError.exit_code = 2).
EXIT_CODES = {"completed": 0, "diverged": 3, "interrupted": 130}

RUNS_ROOT = Path("runs")


@dataclass
class RunOutcome:
    """What `rodrun sim` produced."""

    run_dir: Path
    result: SimResult
    metrics: dict

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self.result.end.status]


# ------------------------------------------------------------- run directory


def default_run_dir(name: str, root: Path = RUNS_ROOT, now: datetime | None = None) -> Path:
    """runs/<name>/<YYYYmmdd-HHMMSS>, made unique with -1, -2, ... if it already exists.

    Only a proposal: :meth:`RunDirSink.start` claims it atomically (and moves on to the next
    suffix if another run took it in the meantime).
    """
    stamp = (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
    base = Path(root) / name / stamp
    candidate, k = base, 0
    while candidate.exists():
        k += 1
        candidate = base.with_name(f"{stamp}-{k}")
    return candidate


def check_out_dir(out: Path, force: bool = False) -> Path:
    """An explicit --out directory must not hold a previous run (never overwrite one, unless ``force``).

    An early, friendly check only; the atomic claim is :meth:`RunDirSink.start`.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SpecError(f"--out {out}: exists and is not a directory")
    if out.exists() and not force and any(out.iterdir()):
        raise SpecError(f"--out {out}: exists and is not an empty directory (refusing to overwrite a run; --force replaces it)")
    blocker = next((p for p in out.parents if p.exists()), None)  # the nearest existing ancestor
    if not out.exists() and blocker is not None and not blocker.is_dir():
        raise SpecError(f"--out {out}: cannot create a directory under {blocker}, which is a file")
    return out


def _write_new(path: Path, text: str) -> bool:
    """Create ``path`` exclusively (O_EXCL) holding ``text``: False if it existed (someone else's)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    return True


class RunDirSink:
    """Claims the run directory atomically and writes spec.resolved.yaml when the run starts.

    Two runs can never share a directory, however they race:

    * automatic directory (``out=None`` in :func:`run_sim`): the stamp directory is made with an
      exclusive ``mkdir``; if another run made it first, the next suffix ``-1``, ``-2``, ... is tried;
    * explicit ``--out``: the directory may exist if empty; it is claimed by creating its
      ``spec.resolved.yaml`` exclusively (the first file of every run, with or without a log), and a
      directory that is not empty or already claimed by another run is refused (SpecError, exit 2).
      ``force`` replaces the run files of a non-empty directory.

    ``on_claim(run_dir)`` is told the directory before any later sink starts (the MCAP sink's path).
    """

    def __init__(self, run_dir: Path, spec_yaml: str, *, may_exist: bool = False, force: bool = False,
                 on_claim: Callable[[Path], None] | None = None):
        self.run_dir = Path(run_dir)
        self.spec_yaml = spec_yaml
        self.may_exist = may_exist  # an explicit --out directory (new or empty)
        self.force = force
        self.on_claim = on_claim

    def start(self, info: RunInfo) -> None:
        try:
            if self.may_exist:
                self._claim_out()
            else:
                self._claim_auto()
                if not _write_new(self.run_dir / "spec.resolved.yaml", self.spec_yaml):  # pragma: no cover
                    raise SpecError(f"run directory {self.run_dir} was claimed by another run")
        except OSError as err:
            raise LogWriteError(f"cannot create the run directory {self.run_dir}: "
                                f"{err.filename or ''} {err.strerror or err}") from None
        if self.on_claim is not None:
            self.on_claim(self.run_dir)

    def _claim_out(self) -> None:
        out = self.run_dir
        try:
            out.mkdir(parents=True, exist_ok=True)
        except (FileExistsError, NotADirectoryError):
            raise SpecError(f"--out {out}: exists and is not a directory") from None
        if not out.is_dir():
            raise SpecError(f"--out {out}: exists and is not a directory")
        if self.force:
            for name in RUN_FILES:
                (out / name).unlink(missing_ok=True)
        elif any(p.name != "spec.resolved.yaml" for p in out.iterdir()):
            raise SpecError(f"--out {out}: exists and is not an empty directory (refusing to overwrite a run; --force replaces it)")
        if not _write_new(out / "spec.resolved.yaml", self.spec_yaml):
            raise SpecError(f"--out {out}: already claimed by another run (it holds a spec.resolved.yaml; "
                            "--force replaces it)")

    def _claim_auto(self) -> None:
        base = self.run_dir
        base.parent.mkdir(parents=True, exist_ok=True)
        for k in range(1000):
            candidate = base if k == 0 else base.with_name(f"{base.name}-{k}")
            try:
                candidate.mkdir()  # exclusive: exactly one racing run makes it
            except FileExistsError:
                continue
            self.run_dir = candidate
            return
        raise SpecError(f"cannot create a run directory: {base} and 999 suffixed names exist")

    def write(self, t: float, sample: Sample) -> None:
        pass

    def write_block(self, t, data) -> None:
        pass

    def finish(self, end: RunEnd) -> None:
        pass


def run_name(base: str, overrides: list[str] | tuple[str, ...]) -> str:
    """A run's name from its spec's name and its --set overrides, short and readable:
    circle + [model.N=40, controller.outer.kind=pd] -> 'circle_N40_kind-pd' (over 48 characters:
    cut, plus a 6-digit digest of all overrides, so different variants never share a name)."""
    last: dict[str, str] = {}  # overrides apply left to right: a path's last value is the one that runs
    for item in overrides:
        path, _, value = item.partition("=")
        last[path.strip()] = value
    parts = []
    for path, value in last.items():
        # the last field of the path, its list index kept as digits: sensed_nodes[0] / actuators.1 ->
        # sensed_nodes0 / actuators1 (a name holds only letters, digits, '_', '.', '-')
        key = re.sub(r"[^A-Za-z0-9_]+", "", re.sub(r"\.(\d+)$", r"\1", path).split(".")[-1]) or "set"
        text = re.sub(r"[^A-Za-z0-9.-]+", "-", value.strip()).strip("-.") or "null"
        indexed = key[-1].isdigit()  # actuators1-0.25, not actuators10.25
        parts.append(key + (text if (text[0].isdigit() or text[0] == "-") and not indexed else "-" + text))
    name = "_".join([base, *parts]) if parts else base
    if len(name) > 48:
        digest = hashlib.sha256("\n".join(overrides).encode()).hexdigest()[:6]
        name = f"{name[:41].rstrip('_.-')}_{digest}"
    return name


# ------------------------------------------------------------ resource check
#: each compression shrinks a rodrun log by well under this factor (zstd -1 measured 1.1-1.3x on the
#: configs); the disk check divides the raw size by it, so it refuses only runs that cannot fit
LOG_COMPRESSION_BOUND = {"none": 1.0, "zstd": 4.0, "lz4": 4.0}
_RECORD_OVERHEAD = 40  # bytes per message record: opcode, length, channel, sequence, times, tags, its t
_INDEX_ENTRY = 16  # bytes per message in the chunk's message index (log time, offset)
_FIELD_KEY = 4  # bytes per non-empty field at most: protobuf key and length varint


def estimate_run_bytes(experiment: Any) -> tuple[int, int]:
    """(logged ticks, bytes per logged tick) of a run: an upper bound of both its in-memory samples and its
    uncompressed log.

    Derived from the run's block layout (:func:`rodrun.stepper.prepare`: the channel table's field sizes for
    this rod kind and these dimensions), one float64 per column, plus each message's framing, its key bytes
    and its message index entry.
    """
    from .channels import CHANNELS
    from .stepper import prepare

    plan = prepare(experiment)
    fields = sum(1 for lengths in plan.lengths.values() for n in lengths.values() if n)
    per_tick = 8 * plan.layout.width + len(CHANNELS) * (_RECORD_OVERHEAD + _INDEX_ENTRY) + _FIELD_KEY * fields
    return -(-plan.n_ticks // experiment.log.every), per_tick


def _human(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} EiB"  # pragma: no cover


def _available_memory() -> int | None:
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


#: per-tick allowance of a run that does not record its samples (record=False): its metrics stream
#: (O(1) memory), so this is a guard, not a measurement: it refuses absurd durations of runs without a
#: log (sweeps with --no-logs), which no disk check would catch; the disk check counts the whole log
SERIES_BYTES_PER_TICK = 8 * 10


def check_resources(experiment: Any, run_dir: Path, *, log: bool = True, record: bool = True) -> None:
    """Refuse (SpecError, exit 2, naming sim.duration) a run whose samples cannot fit in memory or
    whose log cannot fit on the disk of ``run_dir`` -- before anything is allocated or written.
    record False: only the metric series stay in memory (``rodrun sim``)."""
    ticks, per_tick = estimate_run_bytes(experiment)
    kept = per_tick if record else SERIES_BYTES_PER_TICK
    raw = ticks * kept
    what = (f"sim.duration = {experiment.sim.duration!r} s: {ticks} logged ticks x {kept} B "
            f"= {_human(raw)} of {'samples' if record else 'metric series'}")
    memory = _available_memory()
    if memory is not None and raw > memory:
        raise SpecError(f"{what}, more than the {_human(memory)} of available memory "
                        "(shorten sim.duration or raise log.every)")
    if not log:
        return
    raw = ticks * per_tick
    what = (f"sim.duration = {experiment.sim.duration!r} s: {ticks} logged ticks x {per_tick} B "
            f"= {_human(raw)} of samples")
    anchor = next((p for p in (run_dir, *run_dir.parents) if p.exists()), Path("."))
    try:
        free = shutil.disk_usage(anchor).free
    except OSError:
        return
    least = raw / LOG_COMPRESSION_BOUND[experiment.log.compression]
    if least > free:
        raise SpecError(f"{what}: the log needs at least {_human(least)}, more than the "
                        f"{_human(free)} free at {anchor} (shorten sim.duration or raise log.every)")


# ------------------------------------------------------------------ progress
class ProgressSink:
    """Live progress on a terminal: simulated time, real-time factor, ETA (rich).

    Redraws at most every `refresh` s of wall time, so write() stays cheap on
    the hot path. Writes to `stream` (stderr by default, keeping stdout for
    the run's path and summary).
    """

    def __init__(self, stream: TextIO | None = None, refresh: float = 0.1):
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn

        self.console = Console(file=stream or sys.stderr)
        self.refresh = refresh
        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("t = {task.completed:.3f} / {task.total:.3f} s"),
            TextColumn("{task.fields[rtf]}"),
            TextColumn("ETA {task.fields[eta]}"),
            console=self.console,
            transient=True,
        )
        self._task = None
        self._wall0 = 0.0
        self._last = 0.0

    def start(self, info: RunInfo) -> None:
        self._wall0 = self._last = time.perf_counter()
        self.progress.start()
        self._task = self.progress.add_task(info.name, total=info.duration, rtf="", eta="-")

    def note(self, text: str) -> None:
        """A line above the live bar (kept when the bar goes), e.g. :class:`CompileNotice`'s."""
        self.console.print(text, markup=False, highlight=False)

    def write(self, t: float, sample: Sample) -> None:
        now = time.perf_counter()
        if now - self._last < self.refresh:
            return
        self._last = now
        self._update(t, now)

    def write_block(self, t, data) -> None:
        if len(t):
            self.write(float(t[-1]), {})

    def _update(self, t: float, now: float) -> None:
        wall = now - self._wall0
        total = self.progress.tasks[0].total or 0.0
        if t > 0 and wall > 0:
            rtf = t / wall
            eta = _format_seconds((total - t) / rtf)
            rtf_text = f"x{rtf:.3g} real time"
        else:
            rtf_text, eta = "", "-"
        self.progress.update(self._task, completed=t, rtf=rtf_text, eta=eta)

    def finish(self, end: RunEnd) -> None:
        self.progress.stop()


#: what the first run after installing or changing rodrun spends compiling the numba kernels (measured
#: 28 s CPU for configs/circle.yaml, 58 s for configs/spatial/circle.yaml: benchmarks/bench_first_run.py,
#: `rodrun sim SPEC --set sim.duration=0.05` with empty NUMBA_CACHE_DIR and XDG_CACHE_HOME); said once,
#: when numba starts compiling one of rodrun's functions
COMPILE_NOTICE = ("compiling rodrun's numba kernels (first run after installing or changing rodrun, "
                  "about 30-60 s; cached in {cache} for later runs)...")


class CompileNotice:
    """Says :data:`COMPILE_NOTICE` through ``say`` the first time numba compiles a rodrun function while
    active (a context manager). numba's own ``numba:compile`` event fires only on a cache miss, so a
    warm cache costs nothing and says nothing, and nothing is guessed from the cache's files."""

    def __init__(self, say: Callable[[str], None]) -> None:
        self.say, self.said, self._listener = say, False, None

    def __enter__(self) -> "CompileNotice":
        try:
            from numba.core import event

            from . import kernels
        except ImportError:  # no numba (or RODRUN_NO_JIT): nothing is compiled
            return self
        if not kernels.ENABLED:
            return self
        notice = self

        class _Listener(event.Listener):
            def on_start(self, ev) -> None:
                dispatcher = (ev.data or {}).get("dispatcher")
                module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
                if not notice.said and module.startswith("rodrun"):
                    notice.said = True
                    notice.say(COMPILE_NOTICE.format(cache=kernels.CACHE_DIR))

            def on_end(self, ev) -> None:
                pass

        self._listener = _Listener()
        event.register("numba:compile", self._listener)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._listener is not None:
            from numba.core import event

            event.unregister("numba:compile", self._listener)
            self._listener = None


def _format_seconds(s: float) -> str:
    if not math.isfinite(s) or s < 0:
        return "-"
    m, sec = divmod(int(round(s)), 60)
    return f"{m}:{sec:02d}"


# ------------------------------------------------------------------- signals
class StopFlag:
    """SIGINT/SIGTERM set a flag that simulate's `stop` callable reads (the run ends cleanly).

    In the ``rodrun`` command the handlers of :mod:`rodrun.signals` are already installed (first
    thing at start-up): then this only reads their record, and the whole block is a deferred phase
    (a signal during the run or while the log is finalized is recorded, never raised).
    For library use it installs its own handlers; a second signal while stopping raises
    KeyboardInterrupt (escape hatch). Use as a context manager: the previous handlers are
    restored on exit.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}
        self._deferred = None

    def __call__(self) -> bool:
        if self._deferred is not None:
            return _signals.requested() is not None
        return self.signum is not None

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> "StopFlag":
        if _signals.installed():
            self._deferred = _signals.deferred()
            self._deferred.__enter__()
            _signals.mark_started()
            return self
        for sig in self.SIGNALS:
            try:
                self._previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: no handlers, stop only by the caller
                pass
        return self

    def __exit__(self, *exc: object) -> None:
        if self._deferred is not None:
            self._deferred.__exit__(*exc)
            self._deferred = None
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


# ---------------------------------------------------------------- the run
class OptionalSink:
    """A sink whose failure must not cost the run (e.g. a Rerun viewer that goes away mid-run).

    The first exception from start/write/finish disables it and leaves one line on stderr; the
    simulation, the MCAP log and metrics.json go on.
    """

    def __init__(self, sink: Sink, label: str, stream: TextIO | None = None) -> None:
        self.sink, self.label, self.stream, self.failed = sink, label, stream, None

    def _guard(self, method: str, *args: Any) -> None:
        if self.failed is not None:
            return
        try:
            getattr(self if method == "_rows" else self.sink, method)(*args)
        except Exception as err:  # noqa: BLE001 - any failure of an optional sink is reported, not raised
            self.failed = " ".join(str(err).split()) or type(err).__name__
            print(f"warning: {self.label} stopped: {self.failed} (the run and its log go on)",
                  file=self.stream or sys.stderr)

    def start(self, info: RunInfo) -> None:
        self._layout = layout(info)
        self._guard("start", info)

    def write(self, t: float, sample: Sample) -> None:
        self._guard("write", t, sample)

    def write_block(self, t, data) -> None:
        if hasattr(self.sink, "write_block"):
            self._guard("write_block", t, data)
        else:  # a per-tick sink gets the block row by row (rodrun.channels.write_rows)
            self._guard("_rows", t, data)

    def _rows(self, t, data) -> None:
        write_rows(self.sink, self._layout, t, data)

    def finish(self, end: RunEnd) -> None:
        self._guard("finish", end)


def run_sim(
    spec: Experiment,
    *,
    out: Path | None = None,
    force: bool = False,
    progress: bool = False,
    extra_sinks: Sequence[Sink] = (),
    stop: Callable[[], bool] | None = None,
    runs_root: Path = RUNS_ROOT,
    log: bool = True,
    record: bool = True,
    sink_thread: bool = True,
) -> RunOutcome:
    """Run one experiment into a run directory; returns its path, the result and the metrics.

    out: the run directory itself (new, or an existing empty directory, claimed atomically: see
    :class:`RunDirSink`; ``force`` replaces the run in a non-empty one); None = the default under
    runs_root. progress: show a live progress bar on stderr.
    extra_sinks: more sinks (e.g. a Rerun stream) after the MCAP writer; optional: one that fails
    is disabled with a warning line (OptionalSink), the run and its log go on.
    stop: polled between blocks of ticks (rodrun.sim.BLOCK_SECONDS of simulated time); default: SIGINT/SIGTERM (StopFlag).
    log: False = no run.mcap (`rodrun sweep --no-logs`).
    record: keep every sample in ``outcome.result.channels`` (library callers); False (``rodrun sim``):
    only the per-tick series the metrics need (rodrun.log.series), so memory does not grow with
    every sample of the run.
    sink_thread: the sinks on simulate's worker thread (rodrun.sim), False: on the caller's thread.
    Raises SpecError before creating anything if the spec cannot be built, or if its samples
    cannot fit in memory or its log on the disk (:func:`check_resources`). A file write that
    fails (a full disk, ``ulimit -f``) raises LogWriteError naming the file, after the log was
    finalized as far as it goes.
    """
    from .log import McapSink  # imported before any file exists: a broken install fails cleanly
    from .metrics import MetricsRecorder, allocation_of, metric_settings, metrics_json
    from .sim import simulate

    experiment = spec  # validated and resolved when loaded
    spec_yaml = dump_resolved(spec)
    run_dir = check_out_dir(out, force) if out is not None else default_run_dir(spec.name, runs_root)
    check_resources(experiment, run_dir, log=log, record=record)

    mcap = McapSink(run_dir / "run.mcap", compression=spec.log.compression) if log else None

    def claimed(final: Path) -> None:  # an automatic directory may have moved on to a suffix
        if mcap is not None:
            mcap.path = final / "run.mcap"

    dir_sink = RunDirSink(run_dir, spec_yaml, may_exist=out is not None, force=force, on_claim=claimed)
    sinks: list[Sink] = [dir_sink, *([mcap] if mcap else [])]
    bar = ProgressSink() if progress else None
    if bar is not None:
        sinks.append(bar)
    sinks.extend(OptionalSink(s, type(s).__name__) for s in extra_sinks)
    # a terminal is told why the first run sits at t = 0 (numba compiling), once
    notice = CompileNotice(bar.note) if bar is not None else contextlib.nullcontext()
    with StopFlag() as flag, notice:  # the whole run and its finalization: a signal is recorded, never raised
        try:
            # the metrics accumulated while the run streams, no per-tick array kept (rodrun.log.series)
            series = MetricsRecorder(*metric_settings(experiment, tuple(spec.metrics.window)),
                                     allocation=allocation_of(experiment))
            result = simulate(experiment, [*sinks, series], name=spec.name, spec_yaml=spec_yaml, stop=stop or flag,
                              record=record, sink_thread=sink_thread)
            metrics = series.metrics(result.end)
            if mcap is not None:
                mcap.write_metrics(metrics)
        except BaseException as err:
            if mcap is not None:
                try:
                    mcap.close()  # as far as it goes (a full disk may refuse the summary too)
                except Exception:  # noqa: BLE001 - the first error (naming the file) is the one reported
                    pass
                if isinstance(err, LogWriteError) and mcap.salvage_note():
                    note = _salvaged_metrics(mcap.path, dir_sink.run_dir / "metrics.json", tuple(spec.metrics.window))
                    raise LogWriteError(f"{err}{mcap.salvage_note()}{note}") from None
            raise
        if mcap is not None:
            mcap.close()  # finalized on every status: a diverged or interrupted run still has a valid log
        run_dir = dir_sink.run_dir
        _write_text(run_dir / "metrics.json", metrics_json(metrics))
    return RunOutcome(run_dir=run_dir, result=result, metrics=metrics)


def _salvaged_metrics(log_path: Path, out: Path, window: tuple) -> str:
    """metrics.json of the part of a run its salvaged log kept (a small file: it may still fit)."""
    from .log import read_run
    from .metrics import metrics_from_run, metrics_json

    try:
        out.write_text(metrics_json(metrics_from_run(read_run(log_path), window)), encoding="utf-8")
    except Exception:  # noqa: BLE001 - best effort after a write failure; the error already names the log
        return ""
    return f"; {out.name} holds the metrics of that part"


def _write_text(path: Path, text: str) -> None:
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as err:
        raise LogWriteError(f"cannot write {path}: {err.strerror or err}") from None


def summary_rows(outcome: RunOutcome) -> list[tuple[str, str]]:
    """(quantity, value with unit) rows of the short table `rodrun sim` prints."""
    from .metrics import experiment_of, input_kind, units

    unit_of = units(input_kind(experiment_of(outcome.result)))  # N m for moments, N for tendon tensions
    end = outcome.result.end
    rows = [("status", end.status + (f" ({end.message})" if end.message else ""))]
    rows.append(("simulated", f"{end.sim_time:.4g} s in {end.wall_time:.3g} s wall, {end.steps} steps"))
    reasons, said_by = outcome.metrics.get("reasons") or {}, {}
    for name in ("tip_error_rms", "tip_error_max", "settle_time", "torque_rms", "torque_peak",
                 "estimation_error_rms", "realtime_factor"):
        if name in outcome.metrics:
            value = outcome.metrics[name]
            if value is None:  # say why (once per reason), e.g. a run shorter than the metrics window
                why = reasons.get(name)
                note = "" if why is None else f" (same as {said_by[why]})" if why in said_by else f" ({why})"
                rows.append((name, "-" + note))
                said_by.setdefault(why, name)
            else:
                rows.append((name, f"{value:.4g} {unit_of.get(name, '')}".rstrip()))
    return rows
