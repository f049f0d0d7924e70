"""`rodrun sim` orchestration: run directory, sinks, progress, signals, exit codes.

The order matters for the "bad spec leaves nothing behind" rule: everything
that can reject the input (spec validation, ``build_experiment``) runs before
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

import math
import signal
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any, Callable, Sequence, TextIO

from .channels import RunEnd, RunInfo, Sample, SimResult, Sink
from .errors import SpecError
from .spec import ExperimentSpec, build_experiment, dump_resolved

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
    """runs/<name>/<YYYYmmdd-HHMMSS>, made unique with -1, -2, ... if it already exists."""
    stamp = (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
    base = Path(root) / name / stamp
    candidate, k = base, 0
    while candidate.exists():
        k += 1
        candidate = base.with_name(f"{stamp}-{k}")
    return candidate


def check_out_dir(out: Path) -> Path:
    """An explicit --out directory must not hold a previous run (never overwrite one)."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise SpecError(f"--out {out}: exists and is not an empty directory (refusing to overwrite a run)")
    blocker = next((p for p in out.parents if p.exists()), None)  # the nearest existing ancestor
    if not out.exists() and blocker is not None and not blocker.is_dir():
        raise SpecError(f"--out {out}: cannot create a directory under {blocker}, which is a file")
    return out


class RunDirSink:
    """Creates the run directory and writes spec.resolved.yaml when the run starts."""

    def __init__(self, run_dir: Path, spec_yaml: str, *, may_exist: bool = False):
        self.run_dir = Path(run_dir)
        self.spec_yaml = spec_yaml
        self.may_exist = may_exist  # an explicit, empty --out directory

    def start(self, info: RunInfo) -> None:
        # exist_ok=False otherwise: two runs racing for one stamp fail loudly instead of mixing files
        self.run_dir.mkdir(parents=True, exist_ok=self.may_exist)
        (self.run_dir / "spec.resolved.yaml").write_text(self.spec_yaml, encoding="utf-8")

    def write(self, t: float, sample: Sample) -> None:
        pass

    def finish(self, end: RunEnd) -> None:
        pass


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

    def write(self, t: float, sample: Sample) -> None:
        now = time.perf_counter()
        if now - self._last < self.refresh:
            return
        self._last = now
        self._update(t, now)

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


def _format_seconds(s: float) -> str:
    if not math.isfinite(s) or s < 0:
        return "-"
    m, sec = divmod(int(round(s)), 60)
    return f"{m}:{sec:02d}"


# ------------------------------------------------------------------- signals
class StopFlag:
    """SIGINT/SIGTERM set a flag that simulate's `stop` callable reads (the run ends cleanly).

    A second signal while stopping raises KeyboardInterrupt (escape hatch).
    Use as a context manager: the previous handlers are restored on exit.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def __call__(self) -> bool:
        return self.signum is not None

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self) -> "StopFlag":
        for sig in self.SIGNALS:
            try:
                self._previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: no handlers, stop only by the caller
                pass
        return self

    def __exit__(self, *exc: object) -> None:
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
            getattr(self.sink, method)(*args)
        except Exception as err:  # noqa: BLE001 - any failure of an optional sink is reported, not raised
            self.failed = " ".join(str(err).split()) or type(err).__name__
            print(f"warning: {self.label} stopped: {self.failed} (the run and its log go on)",
                  file=self.stream or sys.stderr)

    def start(self, info: RunInfo) -> None:
        self._guard("start", info)

    def write(self, t: float, sample: Sample) -> None:
        self._guard("write", t, sample)

    def finish(self, end: RunEnd) -> None:
        self._guard("finish", end)


def run_sim(
    spec: ExperimentSpec,
    *,
    out: Path | None = None,
    progress: bool = False,
    extra_sinks: Sequence[Sink] = (),
    stop: Callable[[], bool] | None = None,
    runs_root: Path = RUNS_ROOT,
    log: bool = True,
) -> RunOutcome:
    """Run one experiment into a run directory; returns its path, the result and the metrics.

    out: the run directory itself (must not exist or be empty); None = the
    default under runs_root. progress: show a live progress bar on stderr.
    extra_sinks: more sinks (e.g. a Rerun stream) after the MCAP writer; optional: one that fails
    is disabled with a warning line (OptionalSink), the run and its log go on.
    stop: polled once per control tick; default: SIGINT/SIGTERM (StopFlag).
    log: False = no run.mcap (metrics from the in-memory result; `rodrun sweep --no-logs`).
    Raises SpecError before creating anything if the spec cannot be built.
    """
    from .log import McapSink  # imported before any file exists: a broken install fails cleanly
    from .metrics import metrics_from_run, metrics_json
    from .sim import simulate

    experiment = build_experiment(spec)
    spec_yaml = dump_resolved(spec)
    run_dir = check_out_dir(out) if out is not None else default_run_dir(spec.name, runs_root)

    mcap = McapSink(run_dir / "run.mcap") if log else None
    sinks: list[Sink] = [RunDirSink(run_dir, spec_yaml, may_exist=out is not None), *([mcap] if mcap else [])]
    if progress:
        sinks.append(ProgressSink())
    sinks.extend(OptionalSink(s, type(s).__name__) for s in extra_sinks)
    try:
        with StopFlag() as flag:
            result = simulate(experiment, sinks, name=spec.name, spec_yaml=spec_yaml, stop=stop or flag)
        metrics = metrics_from_run(result, tuple(spec.metrics.window))
        if mcap is not None:
            mcap.write_metrics(metrics)
    finally:
        if mcap is not None:
            mcap.close()  # finalized on every path: a diverged or interrupted run still has a valid log
    (run_dir / "metrics.json").write_text(metrics_json(metrics), encoding="utf-8")
    return RunOutcome(run_dir=run_dir, result=result, metrics=metrics)


def summary_rows(outcome: RunOutcome) -> list[tuple[str, str]]:
    """(quantity, value with unit) rows of the short table `rodrun sim` prints."""
    from .metrics import UNITS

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
                rows.append((name, f"{value:.4g} {UNITS.get(name, '')}".rstrip()))
    return rows
