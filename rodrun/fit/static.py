"""Quasi-static fits (``rodrun fit --static``, issue 20): each data row is an equilibrium of the model.

Real tendon robots are identified from slow servo motions recorded with motion capture: a table of
inputs and marker positions. Row i is predicted by ``rodrun.analysis.static_equilibrium`` with that
row's inputs (gravity included), warm-started from row i - 1's equilibrium (the rows of a slow motion
are close, so the Newton continuation starts next to its answer and stays on the branch the motion
follows); on a spatial rod by rodrun.fit.rows (the equations of rodrun.spatial.statics, chord Newton
along the rows from an extrapolation of the last two). The marker positions on the model's polyline
plus the optional constant marker offset (``markers.offset.x|y``, ``|z`` spatial: a mocap frame that is
not the base's) are fitted by the same least squares,
standard errors and discretization bias as the dynamic fit (rodrun.fit.lsq, rodrun.fit.bias). A row
whose equilibrium is not found ends the prediction there (the markers held, like a diverged
simulation). ``--validate VAL.csv``: the tip RMSE (Euclidean, after the fitted offset) on held-out rows.

Inputs: :func:`inputs_for` is the one place where a row's input columns become loads of the statics.
Point moments u<j> (N m) on ``model.actuators`` through the fitted gains and offsets, or a tendon
robot's tensions u<k> (N) or pulls (m, displacement drives; rodrun.fit.tendon). Units of the marker
columns and of pulls are explicit (the header's ``x20[mm]``, ``u1[mm]`` or ``--units mm``;
rodrun.fit.data), never guessed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..analysis import static_equilibrium
from ..errors import Interrupted, ParameterError
from ..model import RodParams
from .data import Marker, MeasuredData
from .openloop import ModelState, Parameter, apply_parameters, is_spatial, marker_positions, spatial_marker_positions
from .tendon import TendonInputs, is_tendon

#: parameters that do not enter the statics (damping, rotary inertia; a spatial rod's twist ones too)
NOT_STATIC = ("model.BI", "model.rhoI", "model.BJ", "model.rhoJ")


@dataclass(frozen=True)
class MomentInputs:
    """A row's inputs as point moments u (N m) on ``model.actuators`` (B of eq. 11), through the
    fitted gains and offsets."""

    describe: str = "point moments u<j> (N m) on model.actuators"

    def equilibrium(self, model: ModelState, u_row: np.ndarray, theta_guess: np.ndarray | None) -> np.ndarray:
        """The row's equilibrium link angles (N,) rad (ParameterError when none is found)."""
        return static_equilibrium(model.rod, u=model.gain * u_row + model.offset, theta_guess=theta_guess)

    def spatial_loads(self, model: ModelState, u_row: np.ndarray) -> dict:
        """A spatial row's loads as rodrun.spatial.statics.static_equilibrium's keywords: follower moments."""
        return {"u": model.gain * u_row + model.offset}


def inputs_for(rod: RodParams) -> MomentInputs | TendonInputs:
    """How a row's inputs load this rod: the one place. Point moments, or a tendon robot's tensions or pulls
    (rodrun.fit.tendon.TendonRod: rodrun.tendons.tendon_statics, spatial rodrun.fit.rows; its finer model
    of the discretization bias carries the routing and the drive at 2N)."""
    return TendonInputs() if is_tendon(rod) else MomentInputs()


def check_static_parameters(params: Sequence[Parameter], rod: RodParams) -> None:
    """Refuse parameters the statics cannot see (ParameterError, naming it)."""
    for p in params:
        if p.path in NOT_STATIC:
            raise ParameterError(f"--params: {p.path} does not enter the statics (--static fits equilibria)")
        if p.path == "model.rhoA" and not any(rod.gravity) and not any(q.path.startswith("model.gravity.")
                                                                        for q in params):
            raise ParameterError("--params: model.rhoA enters the statics only through gravity, and "
                                 "model.gravity is 0")


def static_markers(model: ModelState, u: np.ndarray, markers: Sequence[Marker],
                   stop: Callable[[], bool] | None = None) -> tuple[np.ndarray, float | None]:
    """(positions (T, k, d) m, failed row index or None): the equilibrium of every row of inputs u (T, m),
    each warm-started from the previous one; from a failed row on the markers are held."""
    rod = model.rod
    inputs = inputs_for(rod)
    if is_spatial(rod):
        qs, failed = spatial_rows(model, inputs, u, stop)
        return spatial_marker_positions(rod, qs, markers) + model.marker_offset, failed
    T = len(u)
    thetas = np.empty((T, rod.N))
    th = None
    failed = None
    for i in range(T):
        if stop is not None and i % 64 == 0 and stop():
            raise Interrupted("the fit was stopped")
        try:
            th = inputs.equilibrium(model, u[i], th)
        except ParameterError:
            failed = float(i)
            thetas[i:] = thetas[i - 1] if i else np.full(rod.N, rod.base[2])
            break
        thetas[i] = th
    return marker_positions(rod, thetas, markers) + model.marker_offset, failed


def spatial_rows(model: ModelState, inputs, u: np.ndarray, stop: Callable[[], bool] | None = None,
                 solver=None) -> tuple[np.ndarray, float | None]:
    """(link quaternions (T, N, 4), failed row index or None) of a spatial rod's rows (rodrun.fit.rows:
    chord Newton along the rows, the load continuation of rodrun.spatial.statics where it fails; ``solver``:
    a rodrun.fit.rows.RowSolver of the rod, to read its counts)."""
    from ..spatial.model import straight_state
    from ..spatial.statics import static_equilibrium as spatial_equilibrium
    from .rows import RowSolver, row_equations

    rod = getattr(model.rod, "rod", model.rod)  # a tendon robot's SpatialRod
    solver = RowSolver(rod) if solver is None else solver
    T = len(u)
    qs = np.empty((T, rod.N, 4))
    q = straight_state(rod)[0]
    for i in range(T):
        if stop is not None and i % 64 == 0 and stop():
            raise Interrupted("the fit was stopped")
        loads = inputs.spatial_loads(model, u[i])
        q_new = solver.solve(row_equations(rod, loads), extrapolated(qs[i - 2], q) if i >= 2 else q,
                             lambda guess: spatial_equilibrium(rod, q_guess=guess, **loads), q_prev=q)
        if q_new is None:
            qs[i:] = qs[i - 1] if i else q
            return qs, float(i)
        qs[i] = q = q_new
    return qs, None


def extrapolated(q2: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """The next row's guess from the last two rows' link quaternions (N, 4): q1 turned once more by each
    link's body-frame turn from q2 to q1 (linear extrapolation on the rotation group)."""
    from ..spatial.model import quat_mul

    turn = quat_mul(q2 * np.array([1.0, -1.0, -1.0, -1.0]), q1)  # q2^-1 q1
    out = quat_mul(q1, turn)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def predictor(u: np.ndarray, stop: Callable[[], bool] | None = None):
    """The ``predict(model, markers, initial)`` of :func:`rodrun.fit.lsq.fit_model` for static rows u."""
    return lambda model, markers, initial: static_markers(model, u, markers, stop)


def tip_marker(markers: Sequence[Marker], N: int) -> int:
    """Index of the most distal marker (the tip, when it is measured)."""
    return int(np.argmax([m.node / N if m.node is not None else m.fraction for m in markers]))


def validate(rod: RodParams, params: Sequence[Parameter], values: np.ndarray, val: MeasuredData,
             section=None) -> dict:
    """The fitted model on held-out static rows: tip RMSE (Euclidean, after the fitted marker offset);
    ``section``: a spatial rod's spec section (its constants re-derived as in the fit, apply_parameters)."""
    pos, failed = static_markers(apply_parameters(rod, params, values, section), val.u, val.markers)
    j = tip_marker(val.markers, rod.N)
    err = np.linalg.norm(pos - val.positions, axis=2)  # (T, k) m
    rows = len(val.t) if failed is None else int(failed)
    ok = err[:rows]
    return {
        "source": val.source, "rows": len(val.t), "tip_marker": val.markers[j].label,
        "tip_rmse": float(np.sqrt(np.mean(ok[:, j] ** 2))) if rows else None,
        "tip_max": float(np.max(ok[:, j])) if rows else None,
        "rmse_all_markers": float(np.sqrt(np.mean(ok ** 2))) if rows else None,
        "failed_row": None if failed is None else int(failed) + 1,
    }
