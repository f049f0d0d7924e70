"""simulate(): the only place where the loop (rodrun.stepper) and the sinks meet.

Closed loop of the paper's Fig. 2, sampled-data form (the stepper's docstring has the
tick; every control tick t_n = n Tc):

    z_n = sensors(plant) + noise -> outer loop (eq. 14/15) -> ydd0, J at the estimate
    (eq. 12) -> damped pseudo-inverse (eq. 13) -> limits -> observer step (eq. 16)
    -> Tc/dt plant steps with u held (ZOH), actuator lag, disturbances

The observer is driven by the commanded (limited) torque: an actuator lag is
plant dynamics the model does not know, like the parameter mismatch. The
measured output is the sensor reading of the output node when it is sensed,
else a reading of it with the same noise model (tip angle, for tip_pose: noiseless).

The driver: ``prepare(exp)`` (rodrun.stepper), then blocks of ticks -- each block
covers at most ``BLOCK_SECONDS`` of simulated time and ``BLOCK_TICKS`` ticks -- run by
the one tick (rodrun.stepper; a user's outer law without a compiled form is called from
Python every tick, with one warning), each handed to every sink as ``write_block(t, data)``
(rodrun.channels). ``stop()`` is polled between blocks. Nothing keeps the samples
unless ``record=True`` (the default for library calls: ``SimResult.channels``).

The sinks run on one worker thread (:class:`SinkThread`), one block behind the loop: the loop
fills one of two block buffers (its compiled tick releases the GIL) while the sinks encode and
reduce the other, so on two cores the log's encoding and the streamed metrics overlap the
simulation instead of adding to it. Every sink still sees every block in order, one call at a
time; ``start`` and ``finish`` run on the caller's thread; a sink's exception stops the run at the
next block boundary and is raised from ``simulate``. ``sink_thread=False`` calls the sinks on the
caller's thread (the same blocks, the same results). A sink's optional ``drain()`` (the MCAP
writer's: its last chunks written) is called before the wall clock stops, so the run's wall time
covers the loop, the sinks' work and finishing the log.
"""

from __future__ import annotations

import threading
import time
import warnings
from typing import Callable, Sequence

import numpy as np

from .channels import Recorder, RunEnd, SimResult, Sink, per_tick
from .errors import SpecError
from .experiment import Experiment
from . import kernels as _kern
from .stepper import prepare

#: simulated time (s) and ticks per block, at most: the stop() latency and the block buffer size
BLOCK_SECONDS = 0.05
BLOCK_TICKS = 1024


class SinkThread:
    """The sinks' worker thread over two block buffers (module docstring).

    ``buffer(k)`` waits until buffer k (0 or 1) is free and returns it, raising the first exception a
    sink raised; ``hand(k, rows)`` passes its first rows to the sinks; ``close()`` waits for every
    handed block and raises a sink's exception; ``stop()`` (idempotent, for ``finally``) ends the
    thread without raising.
    """

    def __init__(self, sinks: Sequence[Sink], rows: int, width: int) -> None:
        self.sinks = list(sinks)
        self.buffers = [(np.empty(rows), np.empty((rows, width))) for _ in range(2)]
        self._free = [threading.Semaphore(1), threading.Semaphore(1)]
        self._queue: list = []
        self._ready = threading.Condition()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="rodrun-sinks", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            with self._ready:
                while not self._queue:
                    self._ready.wait()
                item = self._queue.pop(0)
            if item is None:
                return
            k, rows = item
            try:
                if self.error is None:
                    t, data = self.buffers[k]
                    tb, db = t[:rows], data[:rows]
                    for snk in self.sinks:
                        snk.write_block(tb, db)
            except BaseException as err:  # noqa: BLE001 - raised on the caller's thread
                self.error = err
            finally:
                self._free[k].release()

    def _put(self, item) -> None:
        with self._ready:
            self._queue.append(item)
            self._ready.notify()

    def buffer(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        self._free[k].acquire()
        if self.error is not None:
            self._free[k].release()
            raise self.error
        return self.buffers[k]

    def hand(self, k: int, rows: int) -> None:
        if rows:
            self._put((k, rows))
        else:
            self._free[k].release()

    def close(self) -> None:
        self.stop()
        if self.error is not None:
            raise self.error

    def stop(self) -> None:
        if self._thread.is_alive():
            self._put(None)
            self._thread.join()


class _SameThread:
    """SinkThread's interface, calling the sinks on the caller's thread (``sink_thread=False``)."""

    def __init__(self, sinks: Sequence[Sink], rows: int, width: int) -> None:
        self.sinks = list(sinks)
        self.buffers = [(np.empty(rows), np.empty((rows, width)))]

    def buffer(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        return self.buffers[0]

    def hand(self, k: int, rows: int) -> None:
        if rows:
            t, data = self.buffers[0]
            tb, db = t[:rows], data[:rows]
            for snk in self.sinks:
                snk.write_block(tb, db)

    def close(self) -> None:
        pass

    def stop(self) -> None:
        pass


class PythonPathWarning(UserWarning):
    """A component has no compiled form: it is called from Python every tick (same tick, slower)."""


def simulate(
    exp: Experiment,
    sinks: Sequence[Sink] = (),
    *,
    name: str = "run",
    spec_yaml: str = "",
    stop: Callable[[], bool] | None = None,
    record: bool = True,
    engine: str = "auto",
    sink_thread: bool = True,
) -> SimResult:
    """Run the closed loop of one experiment; stream blocks of samples to sinks.

    Returns when the run completes, diverges (non-finite state, |theta_dot|
    above bound, or a singular solve), or when stop() is true (polled between
    blocks; status "interrupted"). Never raises for numerical failure of the run.
    record: keep every sample in memory (``SimResult.channels``); False = channels
    is empty (``rodrun sim`` reads its log back instead).
    engine: "auto" (compiled unless RODRUN_NO_JIT), "compiled" (ValueError without numba) or
    "python" (the same tick's functions uncompiled: the same arithmetic, slow).
    sinks: block sinks (``write_block``); a per-tick sink (``write(t, sample)``) is adapted.
    sink_thread: call the sinks' ``write_block`` on a worker thread, one block behind the loop (module
    docstring); False: on the caller's thread.
    """
    plan = prepare(exp)  # everything fixed for the run
    if engine not in ("auto", "compiled", "python"):
        raise ValueError(f"simulate: engine must be 'auto', 'compiled' or 'python', got {engine!r}")
    if engine == "compiled" and not _kern.ENABLED:
        raise ValueError("simulate: engine 'compiled' needs numba (not installed, or RODRUN_NO_JIT is set)")
    if plan.law is not None:
        warnings.warn(f"the outer loop {type(plan.law).__name__} has no compiled form: its law is called from "
                      "Python every tick (slower)", PythonPathWarning, stacklevel=2)
    eng = plan.engine(compiled=engine != "python" and _kern.ENABLED)

    info = plan.run_info(name, spec_yaml)
    recorder = Recorder() if record else None
    targets = [per_tick(s) for s in sinks] + ([recorder] if recorder is not None else [])
    n_ticks, Tc = plan.n_ticks, plan.Tc
    per_block = max(1, min(BLOCK_TICKS, int(round(BLOCK_SECONDS / Tc))))
    rows_max = plan.recorded_ticks(0, per_block) + 1
    for snk in targets:
        snk.start(info)

    status, message, t = "completed", "", 0.0
    wall0 = time.perf_counter()
    pipe = (SinkThread if sink_thread and targets else _SameThread)(targets, rows_max, plan.layout.width)
    try:
        n = k = 0
        while n < n_ticks:
            if stop is not None and stop():
                status, message = "interrupted", f"stopped at t = {t:.6g} s"
                break
            n1 = min(n_ticks, n + per_block)
            t_buf, buf = pipe.buffer(k)
            adv = eng.advance(n, n1, t_buf, buf)
            pipe.hand(k, adv.rows)
            k = 1 - k
            if adv.status == "diverged":
                status, message, t = "diverged", adv.message, adv.t_end
                break
            n += adv.ticks
            t = n * Tc
        pipe.close()  # every block through the sinks (and a sink's exception raised here)
        for snk in targets:  # their pending work (the log's last chunks) counts in the wall time
            drain = getattr(snk, "drain", None)
            if callable(drain):
                drain()
    finally:
        pipe.stop()
    wall = time.perf_counter() - wall0
    end = RunEnd(status=status, sim_time=t, wall_time=wall, steps=eng.steps, message=message)
    for snk in targets:
        snk.finish(end)
    return SimResult(info=info, end=end, channels=recorder.channels() if recorder is not None else {})
