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

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .kernels import control as _kc


def smooth_sign(x: np.ndarray, c: float, kind: str) -> np.ndarray:
    """Continuous approximations of sgn(x) used in eq. (15) (kernels.control.smooth_sign: libm's erf)."""
    if kind not in _kc.SMOOTHING_CODES:
        raise ValueError(f"controller.outer.smoothing: unknown smoothing {kind!r}")
    x = np.asarray(x, dtype=np.float64)
    flat = np.ascontiguousarray(x).reshape(-1)
    out = np.empty_like(flat)
    _kc.smooth_sign(flat, float(c), _kc.SMOOTHING_CODES[kind], out)
    return out.reshape(x.shape)


def _law(code: int, smooth: int, g1: float, g2: float, g3: float, e, e_dot, r_ddot):
    """(a, s) of kernels.control.outer_law for (m,) vectors."""
    e = np.ascontiguousarray(e, dtype=np.float64)
    m = e.shape[0]
    ref = np.zeros((1, 3, m))
    ref[0, 2] = r_ddot
    a, s = np.empty(m), np.empty(m)
    _kc.outer_law(code, smooth, float(g1), float(g2), float(g3), e, np.ascontiguousarray(e_dot, dtype=np.float64), ref,
                  0, a, s)
    return a, s


class _Law(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=True)


class PD(_Law):
    """Linear outer loop with acceleration feed-forward, eq. (14)."""

    kind: Literal["pd"] = Field("pd", description="Outer loop.")
    kp: float = Field(1600.0, ge=0, description="Position gain, 1/s^2.")
    kd: float = Field(80.0, ge=0, description="Velocity gain, 1/s.")

    def law(self, e: np.ndarray, e_dot: np.ndarray, r_ddot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """a = r_ddot - kd e_dot - kp e; no sliding variable (zeros)."""
        return _law(_kc.OUTER_CODES["pd"], 0, self.kp, self.kd, 0.0, e, e_dot, r_ddot)


class SlidingMode(_Law):
    """Sliding-mode outer loop, eq. (15): a = r_dd - alpha e_dot - k sgn_c(e_dot + alpha e)."""

    kind: Literal["sliding_mode"] = Field("sliding_mode", description="Outer loop.")
    alpha: float = Field(40.0, gt=0, description="Sliding-surface slope alpha, 1/s (Table II).")
    k: float = Field(80.0, ge=0, description="Switching gain k, m/s^2 (Table II).")
    c: float = Field(40.0, gt=0, description="Steepness c of the smoothed sgn, s/m (Table II).")
    smoothing: Literal["erf", "tanh", "sat", "none"] = Field("erf", description="Smoothing of sgn (the paper: erf).")

    def law(self, e: np.ndarray, e_dot: np.ndarray, r_ddot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """s = e_dot + alpha e, a = r_ddot - alpha e_dot - k sgn_c(s)."""
        return _law(_kc.OUTER_CODES["sliding_mode"], _kc.SMOOTHING_CODES[self.smoothing], self.alpha, self.k, self.c, e,
                    e_dot, r_ddot)


#: The outer loops a spec can name (controller.outer.kind). A new outer loop is one frozen model
#: here: its gains as fields (with units in the descriptions), a unique ``kind`` and a method
#: ``law(e, e_dot, r_ddot) -> (a, s)``; adding it to this tuple makes it part of the schema.
OUTER_LOOPS: tuple[type[_Law], ...] = (SlidingMode, PD)


def outer_loop(outer: _Law, e: np.ndarray, e_dot: np.ndarray, r_ddot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Commanded output acceleration a (m,) and sliding variable s (m,) (zeros for PD).

    e = y - r, e_dot = y_dot - r_dot (m,), from the measured output.
    """
    law = getattr(outer, "law", None)
    if law is None:
        raise TypeError(f"no outer-loop law: {type(outer).__name__} has no law(e, e_dot, r_ddot) method")
    return law(e, e_dot, r_ddot)


def damped_pseudo_inverse(J: np.ndarray, residual: np.ndarray, beta: float) -> np.ndarray:
    """u = (J^T J + beta I)^-1 J^T (a - ydd0), eq. (13); J (m, m), residual (m,) (kernels.control.damped_pinv)."""
    J = np.ascontiguousarray(J, dtype=np.float64)
    u = np.empty(J.shape[1])
    _kc.damped_pinv(J, np.ascontiguousarray(residual, dtype=np.float64), float(beta), u)
    return u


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
    f = np.empty((N, 2))
    f64 = lambda x: np.ascontiguousarray(x, dtype=np.float64)  # noqa: E731
    _kc.observer_forces(np.ascontiguousarray(sensed_nodes, dtype=np.int64), f64(est_pos), f64(est_vel), f64(z_pos),
                        f64(z_vel), float(Lp), float(Ld), f)
    return f
