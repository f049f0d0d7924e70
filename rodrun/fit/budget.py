"""What a fit will cost, bounded before it starts (issue 18 item 7).

A fit runs up to ``max_evaluations`` residual evaluations, each possibly followed by a Jacobian of
p more simulations, then the discretization bias's chord iterations at 2N (twice the links): so at
most S = max_evaluations (1 + p) + 1 + 2 CHORD_ITERATIONS simulations of the data's whole span,
each of n = sum_i max(1, ceil((t_{i+1} - t_i) / sim.dt)) integration steps (rodrun.fit.openloop).

* n S beyond :data:`MAX_STEPS` is refused (exit 2) unless ``--force``: at the measured ~2.3e5
  steps/s of N = 20 (``benchmarks/bench_fit.py``: a 2 s fit, 24 simulations of 20,000 steps in
  2.1 s) that is about 15 min of the worst case; a typical fit stops after ~6 iterations.
* one simulation beyond :data:`MAX_STEPS_PER_SIMULATION` (t = 1e300, or sim.dt = 1e-12 over seconds)
  is refused whatever the options: it could not end.
* a static fit (``--static``): S x rows equilibria beyond :data:`MAX_EQUILIBRIA` need ``--force``
  (measured ~3 ms per warm-started equilibrium at N = 20-40 under load: 2e6 is about 1.5 h of the worst
  case; a typical fit of a few thousand rows takes ~30 evaluations, 1/14 of it). A spatial row costs more
  (benchmarks/bench_fit_static.py: 21 ms at N = 10 under load 6, about 12 h of the worst case): the same
  count is kept, so the realistic case (3000 rows, 23 evaluations, 25 min) runs without --force.
* the memory of the simulated markers and of the Jacobian against the available memory (the same
  reading as ``rodrun sim``'s check).
"""

from __future__ import annotations

import numpy as np

from ..errors import DataError, SpecError
from .bias import CHORD_ITERATIONS, FACTOR
from .data import MeasuredData

#: integration steps over all of a fit's simulations before --force is needed (module docstring)
MAX_STEPS = 2e8
#: steps of one simulation that no option lets run (about 2 months at 2e5 steps/s)
MAX_STEPS_PER_SIMULATION = 1e12
STEPS_PER_SECOND = 2.3e5  # measured, N = 20 (module docstring): for the message only
#: equilibria over all of a static fit's evaluations before --force is needed (module docstring)
MAX_EQUILIBRIA = 2e6


def check_static_budget(data: MeasuredData, n_params: int, max_evaluations: int, *, force: bool = False) -> float:
    """Refuse a static fit beyond MAX_EQUILIBRIA (unless ``force``); returns its worst-case equilibria."""
    sims = max_evaluations * (1 + n_params) + 1 + FACTOR * CHORD_ITERATIONS
    total = float(sims) * len(data.t)
    if total > MAX_EQUILIBRIA and not force:
        raise SpecError(f"fit --static: up to {sims} evaluations x {len(data.t)} rows = {total:.3g} equilibria, more "
                        f"than the limit of {MAX_EQUILIBRIA:.0e} (about 1.5 h planar, longer spatial): fewer rows, "
                        f"lower --max-evaluations, or --force")
    return total


def steps_per_simulation(t: np.ndarray, dt: float) -> float:
    """Integration steps of one simulation of the data's span (float: no overflow for absurd spans)."""
    with np.errstate(over="ignore"):
        return float(np.sum(np.maximum(1.0, np.ceil(np.diff(t) / dt * (1.0 - 1e-9)))))


def check_budget(data: MeasuredData, rod, n_params: int, dt: float, max_evaluations: int, *,
                 discretization: bool = True, force: bool = False) -> tuple[float, float]:
    """Refuse a fit that cannot end or would exceed the budget; returns (steps per simulation, total)."""
    from ..runner import _available_memory, _human

    n = steps_per_simulation(data.t, dt)
    span = data.duration
    if not n <= MAX_STEPS_PER_SIMULATION:
        i = int(np.argmax(np.diff(data.t)))
        raise DataError(f"fit data {data.source!r}: the data span {span:.6g} s (rows {i + 1}-{i + 2}: t = "
                        f"{data.t[i]:.6g} -> {data.t[i + 1]:.6g} s) needs {n:.3g} steps of sim.dt = {dt:g} s per "
                        f"simulation, more than {MAX_STEPS_PER_SIMULATION:.0e}: no fit could end (check column t "
                        f"and sim.dt)")
    sims = max_evaluations * (1 + n_params) + 1 + (FACTOR * CHORD_ITERATIONS if discretization else 0)
    total = n * sims
    if total > MAX_STEPS and not force:
        raise SpecError(f"fit: up to {sims} simulations x {n:.4g} steps (data span {span:.6g} s / sim.dt = {dt:g} s) "
                        f"= {total:.3g} integration steps, more than the limit of {MAX_STEPS:.0e} (about "
                        f"{MAX_STEPS / STEPS_PER_SECOND / 60:.0f} min): shorten the data, raise sim.dt, lower "
                        f"--max-evaluations, or --force")
    n_fine = FACTOR * rod.N if discretization else rod.N
    residuals = data.samples * len(data.markers) * data.d
    # per row: the states (N planar; 4N quaternions and 3N tangents spatial) and the nodes (N+1) x d
    per_row = (3 * (n_fine + 1)) if data.d == 2 else (10 * n_fine + 3 * (n_fine + 1))
    need = 8 * (len(data.t) * (per_row + 12 * len(data.markers)) + residuals * (n_params + 8))
    memory = _available_memory()
    if memory is not None and need > memory:
        raise DataError(f"fit data {data.source!r}: {len(data.t)} rows x {len(data.markers)} markers need about "
                        f"{_human(need)} for the fit, more than the {_human(memory)} of available memory "
                        f"(fewer rows or markers)")
    return n, total
