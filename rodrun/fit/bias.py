"""The discretization bias of a fit: how far the estimates of an N-link model sit from the rod's.

A fit's standard errors cover the noise only. The model is a rod of N links; the robot is a
continuum (or, in a synthetic test, a finer rod), and the fitted values of an N-link model are
its *effective* parameters: they move as N grows. Measured (``benchmarks/bench_fit.py --bias``
prints it): 2 s of chirp data from an N = 60 plant with 0.1 mm tip noise, fitted with models of
N = 20, 40, 80, give offsets from the plant's values of EI +3.29 / +0.79 / -0.44 %,
BI +3.62 / +1.09 / -0.16 %, rhoA -3.37 / -0.89 / +0.37 % (stderr 0.12 %): C (1/N - 1/60) to within
the noise, first order in 1/N (a second-order law would predict +0.51 % at N = 40, not +0.79 %).

So the estimate is: re-fit at 2N and take the shift s = p_2N - p_N; with first-order
convergence p_N - p_inf = 2 (p_N - p_2N) = -2 s (Richardson). That bias is of the model against
the continuum; for data from a plant of N_p links the offset expected is bias (1 - N / N_p).

The re-fit at 2N is done by chord (simplified Gauss-Newton) iterations that reuse the Jacobian
J of the N-link fit at its optimum: x_{k+1} = x_k - J^+ r_2N(x_k), one 2N simulation each, until
the step is below 1e-3 of the shift (at most :data:`CHORD_ITERATIONS`). The Jacobians of the two
models differ by O(1/N), so the chord converges linearly and fast (measured: each step ~0.05 of the
last at N = 10 and 20; tests compare it with a full re-fit at 2N).

The finer model: N -> 2N links, actuator on link a -> link 2a (the same distal end, so 'tip' and
'mid' stay where they were), node markers k -> arc-length fraction k/N, an explicit initial shape
with each angle (and rate) repeated twice (the same polyline). A spatial rod the same way: follower moments
on link a -> 2a about the same body axis, explicit quaternions and body rates repeated; its constants are
re-derived from the spec section at 2N (rodrun.fit.openloop.apply_parameters).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..model import RodParams
from .data import Marker
from .openloop import InitialState, is_spatial

#: refinement factor of the finer model and the convergence order in 1/N (measured: module docstring)
FACTOR = 2
ORDER = 1
#: chord iterations at most (one simulation of the finer model each)
CHORD_ITERATIONS = 6
#: the bias "dominates" the statistical error when it exceeds this many standard errors
DOMINATES = 2.0


@dataclass(frozen=True)
class Discretization:
    """The bias estimate of a fit (arrays in the order of the fit's parameters, physical units)."""

    model_N: int
    finer_N: int
    shift: np.ndarray  # (p,) p_2N - p_N
    bias: np.ndarray  # (p,) p_N - p_inf ~ -shift / (1 - 2^-ORDER); nan where not identifiable
    simulations: int
    converged: bool  # chord steps fell below 1e-3 of the shift (False: rough, or none on divergence)
    note: str = ""  # why the estimate is missing (a diverging finer simulation) or rough, else ""

    def as_dict(self, names: list[str]) -> dict:
        finite = lambda x: float(x) if np.isfinite(x) else None  # noqa: E731 (JSON has no inf/nan)
        return {
            "model_N": self.model_N, "finer_N": self.finer_N, "order": ORDER,
            "method": (f"chord re-fit at N = {self.finer_N} from the N = {self.model_N} optimum (its Jacobian); "
                       f"bias = (p_N - p_{FACTOR}N) / (1 - {FACTOR}^-{ORDER}), first order in 1/N (measured)"),
            "shift": {n: finite(s) for n, s in zip(names, self.shift)},
            "bias": {n: finite(b) for n, b in zip(names, self.bias)},
            "simulations": self.simulations, "settled": self.converged, "note": self.note,
        }


def finer_rod(rod: RodParams, factor: int = FACTOR) -> RodParams:
    """The same rod in ``factor`` N links, actuators at the same distal link ends (a spatial rod's
    follower moments: link a -> factor a, the same body axis)."""
    if is_spatial(rod):
        return rod.replace(N=factor * rod.N, actuators=tuple((factor * a, ax) for a, ax in rod.actuators))
    return rod.replace(N=factor * rod.N, actuators=tuple(factor * a for a in rod.actuators))


def finer_markers(markers: tuple[Marker, ...], N: int) -> tuple[Marker, ...]:
    """Node markers of an N-link model as the arc-length fractions they are (any N)."""
    return tuple(Marker(m.label, fraction=m.node / N) if m.node is not None else m for m in markers)


def finer_initial(initial: InitialState, factor: int = FACTOR) -> InitialState:
    """The initial state on the finer rod: explicit angles (quaternions) and rates repeated (the same shape)."""
    return initial.finer(factor)


def chord_refit(residual_fine: Callable[[np.ndarray], tuple[np.ndarray, float | None]], x0: np.ndarray,
                J: np.ndarray, identifiable: np.ndarray, static: bool = False) -> tuple[np.ndarray | None, int, bool, str]:
    """(x at the finer model's optimum, simulations, settled, note) by chord iterations with J;
    x is None when the finer model's simulation diverges (the note says where).

    ``residual_fine(x)`` -> (r, t_diverged); parameters not ``identifiable`` are held. ``static``: the
    data are rows of equilibria (t_diverged is then the row index of the first one not found).
    """
    cols = np.flatnonzero(identifiable)
    x = x0.copy()
    sims = 0
    for _ in range(CHORD_ITERATIONS):
        r, diverged = residual_fine(x)
        sims += 1
        if diverged is not None:
            return None, sims, False, (f"the N-refined model has no equilibrium for row {int(diverged) + 1} (or a "
                                       "chord step left the parameters' range)" if static else
                                       f"the N-refined model's simulation diverges at t = {diverged:.6g} s")
        step = np.linalg.lstsq(J[:, cols], -r, rcond=None)[0]
        x[cols] += step
        if np.all(np.abs(step) <= 1e-3 * np.maximum(np.abs(x - x0)[cols], 1e-12)):
            return x, sims, True, ""
    return x, sims, False, f"the chord iterations had not settled after {CHORD_ITERATIONS} steps (rough estimate)"


def bias_from_shift(shift: np.ndarray) -> np.ndarray:
    """p_N - p_inf from the shift p_2N - p_N under convergence of order ORDER in 1/N."""
    return -shift / (1.0 - FACTOR ** -float(ORDER))


def bias_warnings(names: list[str], units: list[str], value: np.ndarray, stderr: np.ndarray,
                  disc: Discretization) -> list[str]:
    """One warning per parameter whose discretization bias exceeds DOMINATES standard errors."""
    out = []
    for n, u, v, s, b in zip(names, units, value, stderr, disc.bias):
        if np.isfinite(b) and np.isfinite(s) and abs(b) > DOMINATES * s:
            rel = f" ({b / v:+.2%})" if v != 0 else ""
            times = f"{abs(b) / s:.3g} times its stderr {s:.3g}" if s > 0 else "larger than its stderr 0"
            out.append(f"{n}: the N = {disc.model_N} model's discretization bias {b:+.3g} {u}{rel} is {times}: "
                       f"the value is an effective parameter of {disc.model_N} links (the rod's own value is about "
                       f"{v - b:.4g}); raise model.N to shrink it")
    return out
