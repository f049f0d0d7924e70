"""Controller and observer laws of the paper's section III (pure functions).

- outer loops: linear PD with feed-forward (eq. 14) and sliding mode (eq. 15)
  with a selectable smoothing of sgn (erf as in the paper, tanh, saturation
  = boundary layer, or none = pure sgn);
- damped pseudo-inverse of the dynamic Jacobian (eq. 13);
- the observer's virtual spring-damper forces on the sensed nodes (eq. 16).

ydd0 and J themselves (eq. 12) come from the integrator's step context
(``rodrun.integrate``): either the instantaneous KKT system as in the paper,
or the same implicit step the model integrates with (integrator-consistent).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.special import erf

from .experiment import PD, OuterLoop, SlidingMode


def smooth_sign(x: np.ndarray, c: float, kind: str) -> np.ndarray:
    """Continuous approximations of sgn(x) used in eq. (15)."""
    if kind == "erf":
        return erf(c * x)
    if kind == "tanh":
        return np.tanh(c * x)
    if kind == "sat":
        return np.clip(c * x, -1.0, 1.0)
    if kind == "none":
        return np.sign(x)
    raise ValueError(f"controller.outer.smoothing: unknown smoothing {kind!r}")


def pd_law(outer: PD, e: np.ndarray, e_dot: np.ndarray, r_ddot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear outer loop with feed-forward, eq. (14): a = r_ddot - kd e_dot - kp e; no sliding variable."""
    return r_ddot - outer.kd * e_dot - outer.kp * e, np.zeros_like(e)


def sliding_mode_law(outer: SlidingMode, e, e_dot, r_ddot) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (15): s = e_dot + alpha e, a = r_ddot - alpha e_dot - k sgn_c(s)."""
    s = e_dot + outer.alpha * e
    return r_ddot - outer.alpha * e_dot - outer.k * smooth_sign(s, outer.c, outer.smoothing), s


#: Outer-loop laws by parameter type. A new outer loop is a frozen dataclass of its gains plus a law
#: ``(params, e, e_dot, r_ddot) -> (a, s)`` registered here (and a `kind` in rodrun.spec).
OUTER_LAWS: dict[type, Callable] = {PD: pd_law, SlidingMode: sliding_mode_law}


def outer_loop(outer: OuterLoop, e: np.ndarray, e_dot: np.ndarray, r_ddot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Commanded output acceleration a (m,) and sliding variable s (m,) (zeros for PD).

    e = y - r, e_dot = y_dot - r_dot (m,), from the measured output.
    """
    try:
        law = OUTER_LAWS[type(outer)]
    except KeyError:
        raise TypeError(f"no outer-loop law registered for {type(outer).__name__}") from None
    return law(outer, e, e_dot, r_ddot)


def damped_pseudo_inverse(J: np.ndarray, residual: np.ndarray, beta: float) -> np.ndarray:
    """u = (J^T J + beta I)^-1 J^T (a - ydd0), eq. (13); J (m, m), residual (m,)."""
    A = J.T @ J
    b = J.T @ residual
    if A.shape == (2, 2):  # closed form: the common case, and ~10x cheaper than a LAPACK call
        a11, a12, a21, a22 = A[0, 0] + beta, A[0, 1], A[1, 0], A[1, 1] + beta
        det = a11 * a22 - a12 * a21
        return np.array([a22 * b[0] - a12 * b[1], a11 * b[1] - a21 * b[0]]) / det
    return np.linalg.solve(A + beta * np.eye(A.shape[0]), b)


def observer_forces(
    N: int,
    sensed_nodes: np.ndarray,
    est_pos: np.ndarray,
    est_vel: np.ndarray,
    z_pos: np.ndarray,
    z_vel: np.ndarray,
    Lp: float,
    Ld: float,
) -> np.ndarray:
    """Virtual forces g_i = Ld (z_dot_i - p~dot_i) + Lp (z_i - p~_i) of eq. (16), as (N, 2) on nodes 1..N.

    sensed_nodes (k,) distinct model node numbers 1..N; est_pos/est_vel (N+1, 2) estimated
    node positions/velocities; z_pos/z_vel (k, 2) measurements.
    """
    f = np.zeros((N, 2))
    idx = np.asarray(sensed_nodes)
    f[idx - 1] = Ld * (z_vel - est_vel[idx]) + Lp * (z_pos - est_pos[idx])  # nodes are distinct
    return f
