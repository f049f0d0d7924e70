"""Spatial equilibria of a sequence of static rows (``rodrun fit --static`` on a spatial rod).

Row i's equilibrium solves the equations of rodrun.spatial.statics (g(q) = 0, its static_residual with
the row's loads at full strength), warm-started from the previous rows: the guess is row i - 1's
equilibrium turned once more by each link's turn from row i - 2 to i - 1 (rodrun.fit.static.extrapolated;
row i - 1's itself if Newton fails from there). The rows of a slow motion are close, so an earlier row's
banded Jacobian (rodrun.spatial.statics.static_jacobian, 18 residuals by coloured central differences:
most of a Newton step's cost) is a good one for the next rows too: the steps are chord (simplified
Newton) steps with the Jacobian kept while each step reduces max |g| by :data:`CONTRACTION` or more,
and taken afresh at the current state when one does not (then a full Newton step). A row is converged at max |g| <= :data:`TOL`
max(EI1, EI2, GJ) / L (rodrun.spatial.statics' scale, 100 times tighter than its default: the
fit's finite differences of 1e-7 in the parameters difference these shapes) or a step below 1e-13
rad. A row that does not converge this way (a fresh Jacobian's step that does not reduce |g|, a
link turning more than :data:`MAX_STEP` rad in one step, a non-finite step) is solved by
rodrun.spatial.statics.static_equilibrium from the previous row's shape (its load continuation);
if that fails too the row has no equilibrium (None). Displacement-driven tendons: the tensions follow
the shape (rodrun.tendons.DisplacementDrive), so the Jacobian is the banded one at the tensions frozen
plus the drive's rank-m part, solved by the Woodbury identity as rodrun.spatial.statics does.

Measured (300 rows of benchmarks/bench_fit_static.py --spatial's motion, N = 10): 4.0 residuals per row
and 2 Jacobians in all (CONTRACTION 0.1; 0.25 kept stale Jacobians: 6.1 residuals per row; the previous row
as the guess instead of the extrapolation: 9.1), against 8 Newton steps with a Jacobian each (~150
residuals) in static_equilibrium's continuation from the previous row.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

#: relative tolerance of a row's max |g| (see the module docstring)
TOL = 1e-12
#: a chord step must reduce max |g| by this factor, else the Jacobian is taken afresh
CONTRACTION = 0.1
#: the largest link rotation (rad) of one step before the row goes to the load continuation
MAX_STEP = 0.3
#: steps per row at most before the continuation takes over
MAX_STEPS = 30


@dataclass(frozen=True)
class Row:
    """One row's equations on the rod: ``residual(q)`` -> g (N, 3) at full load; ``linear(q)`` -> (the
    residual with the tendons' tensions frozen at q's, V (3N, r) or None): the Jacobian at q is the
    former's banded Jacobian minus V V^T (a displacement drive's rank-r part, as rodrun.spatial.statics
    solves it)."""

    residual: Callable
    linear: Callable


def row_equations(rod, loads: dict) -> Row:
    """The Row of rodrun.spatial.statics.static_equilibrium's load keywords: follower moments ``u``, a
    ``routing`` with its ``tensions``, or with ``displacements`` through its ``drive`` (T = max(0, T0 + k_t
    (d + l(q) - l0)): the tensions follow the shape)."""
    from ..spatial.statics import static_residual, tendon_gradients, tendon_lengths

    u, routing = loads.get("u"), loads.get("routing")
    if routing is None or "tensions" in loads:
        tendons = None if routing is None else (routing, np.maximum(np.asarray(loads["tensions"], float), 0.0))
        res = lambda q: static_residual(rod, q, u, None, None, 1.0, tendons)  # noqa: E731
        return Row(res, lambda q: (res, None))
    drive, d = loads["drive"], np.asarray(loads["displacements"], float)

    def residual(q):
        return static_residual(rod, q, u, None, None, 1.0, (routing, drive.tensions(tendon_lengths(rod, routing, q), d)))

    def linear(q):
        ln, grad = tendon_gradients(rod, routing, q)
        T = drive.tensions(ln, d)
        taut = T > 0.0
        V = (np.sqrt(drive.k_t[taut])[:, None] * grad[taut].reshape(-1, 3 * rod.N)).T
        return (lambda x: static_residual(rod, x, u, None, None, 1.0, (routing, T))), V

    return Row(residual, linear)


class RowSolver:
    """Equilibria of consecutive rows on one spatial rod, the last Jacobian kept between rows.

    ``solve(row, q_guess, fallback, q_prev)``: row a :class:`Row`; fallback(q_guess) ->
    rodrun.spatial.statics.StaticsResult (the load continuation). Returns q (N, 4), or None when no
    equilibrium was found. ``counts`` holds residuals, jacobians, fallbacks over all rows."""

    def __init__(self, rod) -> None:
        self.rod = rod
        self.scale = TOL * max(rod.EI1, rod.EI2, rod.GJ) / rod.L
        self.jac: tuple | None = None  # (banded Jacobian (11, 3N), V (3N, r) or None)
        self.counts = {"rows": 0, "residuals": 0, "jacobians": 0, "fallbacks": 0}

    def _jacobian(self, q: np.ndarray, row: Row) -> tuple:
        from ..spatial.statics import static_jacobian

        self.counts["jacobians"] += 1
        self.counts["residuals"] += 18
        frozen, V = row.linear(q)
        return static_jacobian(self.rod, q, frozen), V

    def _newton(self, row: Row, q: np.ndarray) -> np.ndarray | None:
        from ..spatial.statics import _banded_low_rank_solve, _rotate

        g = row.residual(q)
        self.counts["residuals"] += 1
        err = float(np.max(np.abs(g)))
        fresh = False
        for _ in range(MAX_STEPS):
            if err <= self.scale:
                return q
            if self.jac is None:
                self.jac, fresh = self._jacobian(q, row), True
            try:
                d = _banded_low_rank_solve(*self.jac, -g.ravel())
            except (np.linalg.LinAlgError, ValueError):
                d = np.full(g.size, np.nan)
            if not np.all(np.isfinite(d)) or np.max(np.abs(d)) > MAX_STEP:
                if fresh:
                    return None
                self.jac = None  # a stale Jacobian's step: try again with a fresh one
                continue
            q1 = _rotate(q, d.reshape(-1, 3))
            g1 = row.residual(q1)
            self.counts["residuals"] += 1
            err1 = float(np.max(np.abs(g1)))
            if np.max(np.abs(d)) < 1e-13 and err1 <= max(err, self.scale):
                return q1
            if err1 > CONTRACTION * err:  # too slow for a chord: a fresh Jacobian (at q1 if it improved)
                if fresh and err1 >= err:
                    return None
                self.jac = None
                if err1 >= err:
                    continue
            else:
                fresh = False
            q, g, err = q1, g1, err1
        return None

    def solve(self, row: Row, q_guess: np.ndarray, fallback: Callable,
              q_prev: np.ndarray | None = None) -> np.ndarray | None:
        """The row's equilibrium from q_guess (an extrapolation of the last rows), else from q_prev (the
        previous row's), else by the fallback (the load continuation) from q_prev."""
        self.counts["rows"] += 1
        q = self._newton(row, q_guess)
        if q is not None:
            return q
        if q_prev is not None and q_prev is not q_guess:
            self.jac = None
            q = self._newton(row, q_prev)
            if q is not None:
                return q
            q_guess = q_prev
        self.counts["fallbacks"] += 1
        self.jac = None
        eq = fallback(q_guess)
        if not eq.converged:
            return None
        return self._newton(row, eq.q)  # to the row tolerance from the continuation's answer
