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
"""

from __future__ import annotations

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
    t_buf = np.empty(rows_max)
    buf = np.empty((rows_max, plan.layout.width))
    for snk in targets:
        snk.start(info)

    status, message, t = "completed", "", 0.0
    wall0 = time.perf_counter()
    n = 0
    while n < n_ticks:
        if stop is not None and stop():
            status, message = "interrupted", f"stopped at t = {t:.6g} s"
            break
        n1 = min(n_ticks, n + per_block)
        adv = eng.advance(n, n1, t_buf, buf)
        if adv.rows:
            tb, db = t_buf[: adv.rows], buf[: adv.rows]
            for snk in targets:
                snk.write_block(tb, db)
        if adv.status == "diverged":
            status, message, t = "diverged", adv.message, adv.t_end
            break
        n += adv.ticks
        t = n * Tc
    wall = time.perf_counter() - wall0
    end = RunEnd(status=status, sim_time=t, wall_time=wall, steps=eng.steps, message=message)
    for snk in targets:
        snk.finish(end)
    return SimResult(info=info, end=end, channels=recorder.channels() if recorder is not None else {})
