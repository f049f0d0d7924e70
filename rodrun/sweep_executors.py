"""Where a sweep's points run: in-process, a local process pool, or a Dask distributed cluster.

Each point runs through :func:`run_point` -> :func:`rodrun.runner.run_sim` (the code path of
``rodrun sim``) into its own run directory; only small results travel back.

* in-process (``workers=1``);
* a local process pool, forked from this process when it runs a single thread, else from a
  forkserver. SIGINT in the workers is ignored (the parent decides) and the stop request reaches
  a running point through shared memory. The workers die with the sweep's process, even on
  SIGKILL: on Linux a parent-death signal (``prctl(PR_SET_PDEATHSIG)``), elsewhere a thread that
  watches the parent; and they close their copy of the directory lock, so a lock never outlives
  the sweep that took it;
* a Dask cluster (``distributed.Client(address)``; a ``distributed.Event`` carries the stop
  request). The MCAP files are written by whoever runs the point, so a Dask cluster needs ``DIR``
  on a filesystem shared with every worker (or ``logs=False``). A point that Dask retries after
  its worker died finds its own unfinished directory, marked by the sweep's attempt token
  (``DIR/.<label>.attempt``), removes it and runs again. The connection attempt is bounded
  (:data:`CONNECT_TIMEOUT`); losing the scheduler mid-sweep raises :class:`ClusterError`
  ("cluster lost").

A point's result depends only on its spec (seeded), so the summary is the same whatever the
executor and the number of workers, except the timing columns.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import sys
import threading
import time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Sequence

from .errors import RodrunError
from .sweep_file import SweepError

DASK_STOP_POLL = 0.25  # s of wall time between two looks at the cluster's stop event
CONNECT_TIMEOUT = 10.0  # s: the whole connection attempt to a scheduler (TCP, handshake, identity)
PARENT_POLL = 0.5  # s between two looks at the parent, where no parent-death signal exists
DASK_PORT = 8786  # the scheduler's default port (an address without one)


class ClusterError(RodrunError):
    """The Dask scheduler could not be reached or the cluster was lost; exit 1."""

    exit_code = 1


# ------------------------------------------------------------- one point
@dataclass(frozen=True)
class PointTask:
    """What a worker needs to run one point (small, picklable)."""

    index: int
    label: str
    spec_yaml: str  # the resolved spec (rodrun.spec.dump_resolved): what a worker rebuilds the point from
    run_dir: str  # absolute
    logs: bool
    spec: Any = None  # the validated Experiment itself, in-process only (never shipped to a worker)
    attempt: str = ""  # the sweep run's token: marks the directories its attempts made (Dask retries)

    def remote(self) -> "PointTask":
        """The task as sent to another process: text only (a few kB), no live objects."""
        return replace(self, spec=None)

    @property
    def marker(self) -> Path:
        run_dir = Path(self.run_dir)
        return run_dir.with_name(f".{run_dir.name}.attempt")


def _rebuild(spec_yaml: str):
    """The Experiment of a resolved spec, checked to resolve to the same text (the validated point)."""
    from .spec import dump_resolved, experiment_from_yaml

    exp = experiment_from_yaml(spec_yaml, "sweep point")
    if dump_resolved(exp) != spec_yaml:
        raise SweepError("the point's resolved spec does not read back to itself in the worker "
                         "(different rodrun versions on the workers?)")
    return exp


def _reclaim(task: PointTask) -> None:
    """Before a point runs: an existing directory of it that this sweep run's earlier attempt left
    (a worker killed mid-point, the task retried) is removed; then this attempt is marked."""
    if not task.attempt:
        return
    run_dir, marker = Path(task.run_dir), task.marker
    if run_dir.exists() or run_dir.is_symlink():
        try:
            ours = marker.read_text(encoding="utf-8") == task.attempt
        except OSError:
            ours = False
        if ours and run_dir.is_dir() and not run_dir.is_symlink():
            shutil.rmtree(run_dir)
    marker.write_text(task.attempt, encoding="utf-8")


def run_point(task: PointTask, stop: Callable[[], bool] | None = None) -> dict:
    """Run one point through runner.run_sim; never raises for a failing point (status "error").

    Returns {index, status, message, metrics, host, elapsed, cpu_time}; status "skipped" if
    stop() was already true before the run started (nothing is created then).
    """
    from .runner import run_sim

    t0, c0 = time.perf_counter(), time.thread_time()
    out = {"index": task.index, "host": socket.gethostname()}
    if stop is not None and stop():
        return {**out, "status": "skipped", "message": "", "metrics": None, "elapsed": 0.0, "cpu_time": 0.0}
    try:
        spec = task.spec if task.spec is not None else _rebuild(task.spec_yaml)
        _reclaim(task)
        outcome = run_sim(spec, out=Path(task.run_dir), stop=stop, log=task.logs, record=False)
        end = outcome.result.end
        out.update(status=end.status, message=end.message, metrics=outcome.metrics)
    except KeyboardInterrupt:  # a second signal while a point was stopping (its log is closed by run_sim)
        out.update(status="interrupted", message="stopped by a second signal", metrics=None)
    except Exception as err:  # noqa: BLE001 - a raising point is a result, not a crash of the sweep
        text = " ".join(str(err).split())
        out.update(status="error", message=text if isinstance(err, RodrunError) else f"{type(err).__name__}: {text}",
                   metrics=None)
    if task.attempt:
        try:
            task.marker.unlink()
        except OSError:
            pass
    out["elapsed"] = time.perf_counter() - t0
    out["cpu_time"] = time.thread_time() - c0  # this thread's CPU: what the point cost, whatever else runs
    return out


# --------------------------------------------------------------- in-process
class Interrupt:
    """SIGINT/SIGTERM in the sweep's process: set a flag; a second one raises KeyboardInterrupt."""

    def __init__(self, also: Callable[[], bool] | None = None) -> None:
        from .runner import StopFlag

        self.flag = StopFlag()
        self.also = also

    def __call__(self) -> bool:
        return self.flag() or bool(self.also and self.also())

    def __enter__(self) -> "Interrupt":
        self.flag.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.flag.__exit__(*exc)


def run_inprocess(tasks: Sequence[PointTask], on_result: Callable[[dict], None], stopping: Interrupt) -> None:
    for task in tasks:
        if stopping():
            return
        # stop=None: run_sim's own SIGINT handler ends the running point cleanly (status interrupted)
        result = run_point(task, stopping.also)
        on_result(result)
        if result["status"] == "interrupted":
            return


# --------------------------------------------------------------- local pool
# Local pool workers: a shared byte the parent sets to ask running points to stop.
_WORKER_STOP = None
PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _die_with_parent(parent: int) -> None:
    """End this worker when the sweep's process ends, however it ends (SIGKILL included)."""
    done = False
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            done = libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
        except (OSError, AttributeError):
            done = False
    # a forkserver's child: its parent is the server, which exits when the sweep's process does
    # (and then this one is killed); the sweep's own pid is watched too, in case it died already
    if not _alive(parent) or os.getppid() == 1:
        os._exit(1)
    if not done:  # no parent-death signal: a thread that looks
        def watch() -> None:
            while _alive(parent):
                time.sleep(PARENT_POLL)
            os._exit(1)

        threading.Thread(target=watch, name="rodrun-parent-watch", daemon=True).start()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _init_pool_worker(flag, parent: int, lock_fd: int | None) -> None:
    global _WORKER_STOP
    _WORKER_STOP = flag
    _die_with_parent(parent)
    if lock_fd is not None:  # a forked copy of the sweep's directory lock: only the sweep holds it
        try:
            os.close(lock_fd)
        except OSError:
            pass
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C reaches the parent, which decides
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's (forked) deferred handler
    from . import signals

    signals.consume()  # a forked worker is not the `rodrun` command: its stop request comes through `flag`


def _pool_stop() -> bool:
    return bool(_WORKER_STOP is not None and _WORKER_STOP.value)


def _run_point_pool(task: PointTask) -> dict:
    return run_point(task, _pool_stop)


def cpu_count() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def warm_up() -> None:
    """Load the compiled kernels and everything a point uses with a 10-step run in a scratch directory.

    Only an optimization (measured: a worker's first point 1.2-1.5 s -> 0.2 s under load 6):
    any failure here is left to show in the points themselves.
    """
    import tempfile

    try:  # the whole path of a point: spec, simulate, the MCAP writer, metrics (in a scratch directory)
        from .runner import run_sim
        from .spec import load_spec

        with tempfile.TemporaryDirectory(prefix="rodrun-warm-") as scratch:
            run_sim(load_spec(None, ["sim.duration=0.001", "metrics.window=[0.0, null]"]), out=Path(scratch) / "run",
                    stop=lambda: False)
    except Exception:  # noqa: BLE001 - an exception here would take the forkserver down with it
        pass


def pool_context():
    """How the local workers are started: ``(multiprocessing context, name)``.

    * ``fork`` (Linux, and this process runs a single thread, as ``rodrun sweep`` does before its
      progress bar starts): the workers are copies of this process, with rodrun imported and the
      kernels loaded by :func:`warm_up` first, so they start in milliseconds;
    * ``forkserver`` otherwise (a process with other threads, e.g. a notebook or a Dask client, must
      not fork): a fresh server process imports rodrun and loads the kernels once
      (``rodrun._sweep_warmup``) and the workers are forked from it (~1.5-3 s to start).
    """
    import multiprocessing as mp

    if sys.platform.startswith("linux") and threading.active_count() == 1:
        warm_up()
        return mp.get_context("fork"), "fork"
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["rodrun.sweep_executors", "rodrun.runner", "rodrun.sim", "rodrun.log",
                                "rodrun._sweep_warmup"])
    return ctx, "forkserver"


def run_pool(tasks: Sequence[PointTask], on_result: Callable[[dict], None], stopping: Interrupt,
             workers: int, started: Callable[[], None], lock_fd: int | None = None) -> None:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")  # one BLAS thread per worker: the workers are the parallelism
    ctx, how = pool_context()
    flag = ctx.RawValue("b", 0)
    inherited = lock_fd if how == "fork" else None  # a forkserver's children never had the lock's descriptor
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_pool_worker,
                               initargs=(flag, os.getpid(), inherited))
    try:
        pending = {pool.submit(_run_point_pool, t.remote()): t for t in tasks}
        started()  # the workers exist now (a fork context starts them all at the first submit)
        while pending:
            done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            for fut in done:
                task = pending.pop(fut)
                if fut.cancelled():
                    continue
                err = fut.exception()
                if err is not None:  # the worker process died (BrokenProcessPool): a result too
                    on_result({"index": task.index, "status": "error", "host": socket.gethostname(),
                               "message": f"worker failed: {type(err).__name__}: {' '.join(str(err).split())}",
                               "metrics": None, "elapsed": 0.0})
                else:
                    on_result(fut.result())
            if stopping() and not flag.value:
                flag.value = 1  # running points stop at their next tick; queued ones return "skipped"
                for fut in pending:
                    fut.cancel()
    finally:
        flag.value = 1
        pool.shutdown(wait=True, cancel_futures=True)


# --------------------------------------------------------------------- Dask
class _DaskStop:
    """The cluster-wide stop request (a distributed.Event), looked at most every DASK_STOP_POLL s."""

    def __init__(self, name: str) -> None:
        self.name, self._event, self._next, self._set = name, None, 0.0, False

    def __call__(self) -> bool:
        now = time.monotonic()
        if self._set or now < self._next:
            return self._set
        self._next = now + DASK_STOP_POLL
        try:
            if self._event is None:
                from distributed import Event

                self._event = Event(self.name)
            self._set = bool(self._event.is_set())
        except Exception:  # noqa: BLE001 - a scheduler hiccup must not cost the run
            pass
        return self._set


def _run_point_dask(task: PointTask, stop_event: str) -> dict:
    return run_point(task, _DaskStop(stop_event))


def scheduler_address(scheduler: str) -> str:
    """A scheduler address in full (``tcp://host:port``), or SweepError (exit 2) if malformed."""
    match = re.fullmatch(r"(?:(tcp|tls|ws|wss|inproc)://)?(\[[0-9A-Fa-f:]+\]|[A-Za-z0-9_.-]+)(?::(\d{1,5}))?/?",
                         scheduler.strip())
    if match is None or (match.group(3) is not None and not 1 <= int(match.group(3)) <= 65535):
        raise SweepError(f"--scheduler {scheduler[:80]!r}: expected a Dask scheduler address like tcp://host:8786")
    scheme, host, port = match.group(1) or "tcp", match.group(2), match.group(3) or str(DASK_PORT)
    if scheme == "inproc":
        raise SweepError(f"--scheduler {scheduler!r}: an inproc address is not reachable from this command")
    return f"{scheme}://{host}:{port}"


class _QuietDel:
    """Silence the 'Exception ignored in Client.__del__' traceback of a Client that never connected."""

    def __enter__(self) -> "_QuietDel":
        self._hook = sys.unraisablehook
        sys.unraisablehook = self._filter
        return self

    def _filter(self, unraisable) -> None:
        obj = getattr(unraisable, "object", None)
        if "distributed" not in getattr(obj, "__module__", "") and "Client" not in repr(obj)[:200]:
            self._hook(unraisable)

    def __exit__(self, *exc: object) -> None:
        import gc

        gc.collect()  # a half-built Client is finalized here, under the filter
        sys.unraisablehook = self._hook


def connect(scheduler: str):
    """A distributed.Client of the scheduler, before anything is written.

    Malformed address: SweepError (exit 2). Nothing answering, or something that is not a Dask
    scheduler, within CONNECT_TIMEOUT s: ClusterError (exit 1). One line, no traceback.
    """
    try:
        from distributed import Client
    except ImportError:
        raise ClusterError('--scheduler needs Dask distributed: pip install "rodrun[dask]"') from None
    address = scheduler_address(scheduler)
    if address.startswith(("tls://", "wss://")):
        import dask

        if not dask.config.get("distributed.comm.tls.client.cert", None) and \
                not dask.config.get("distributed.comm.tls.ca-file", None):
            raise SweepError(f"--scheduler {address}: TLS needs certificates in the Dask configuration "
                             "(distributed.comm.tls.*); none are configured")
    box: dict[str, Any] = {}
    answered = threading.Event()

    def attempt() -> None:  # in a thread: a peer that accepts and then never speaks Dask cannot hang us
        with _QuietDel():
            try:
                box["client"] = Client(address, timeout=f"{CONNECT_TIMEOUT}s", set_as_default=False)
            except BaseException as err:  # noqa: BLE001 - reported below, one line
                # text only: the exception's frames hold the half-built Client, whose __del__ may block
                # for its close timeout; it is finalized here, in this thread, after the answer
                box["error"] = (type(err), " ".join(str(err).split())[:160])
            answered.set()

    threading.Thread(target=attempt, name="rodrun-dask-connect", daemon=True).start()
    answered.wait(CONNECT_TIMEOUT + 1.0)
    if "client" in box:
        return box["client"]
    kind, text = box.get("error", (None, ""))
    if kind is None:
        why = "no answer"
    elif issubclass(kind, (OSError, TimeoutError)) and "unpack" not in text:
        why = text or kind.__name__
    else:  # a reply that is not the Dask protocol: a length read as 3 EiB, a struct error, ...
        name = kind.__qualname__ if kind.__module__ == "builtins" else f"{kind.__module__}.{kind.__qualname__}"
        why = f"the peer does not speak the Dask protocol: {name}"
    raise ClusterError(f"--scheduler {address}: cannot connect to a Dask scheduler within {CONNECT_TIMEOUT:g} s ({why})")


def _lost(client) -> bool:
    return getattr(client, "status", "running") not in ("running", "connecting", "newly-created")


def run_dask(tasks: Sequence[PointTask], on_result: Callable[[dict], None], stopping: Interrupt, client) -> None:
    """Run the tasks on the cluster; ClusterError ("cluster lost") when the scheduler goes away."""
    from distributed import Event, as_completed

    stop_name = f"rodrun-sweep-stop-{uuid.uuid4().hex}"
    try:
        event = Event(stop_name, client=client)
        futures = {}
        for t in tasks:
            fut = client.submit(_run_point_dask, t.remote(), stop_name, key=f"rodrun-point-{stop_name[-32:]}-{t.index}",
                                pure=False, priority=-t.index)
            futures[fut] = t
        arrivals = as_completed(list(futures), loop=client.loop, raise_errors=False)
        asked = False
        while not arrivals.is_empty():
            done = arrivals.next_batch(block=False) if arrivals.has_ready() else []
            if not done:
                if _lost(client):
                    raise ClusterError(f"cluster lost: the scheduler {client.scheduler.address} went away "
                                       "(the finished points are kept; --resume DIR runs the rest)")
                time.sleep(0.05)
            for fut in done:
                task = futures[fut]
                if fut.status == "finished":
                    on_result(fut.result())
                elif fut.status == "cancelled" and not asked:
                    if _lost(client) or not stopping():
                        raise ClusterError("cluster lost: the scheduler cancelled the sweep's tasks "
                                           "(the finished points are kept; --resume DIR runs the rest)")
                elif fut.status != "cancelled":
                    err = fut.exception()
                    on_result({"index": task.index, "status": "error", "host": "", "metrics": None, "elapsed": 0.0,
                               "message": f"task failed on the cluster: {type(err).__name__}: {' '.join(str(err).split())}"})
            if stopping() and not asked:
                asked = True
                event.set()  # running points stop within DASK_STOP_POLL s; queued ones return "skipped"
    finally:
        if not _lost(client):
            try:
                Event(stop_name, client=client).set()  # stragglers stop too
            except Exception:  # noqa: BLE001 - a lost connection must not hide the real error
                pass
