"""Kernels of the controller and observer laws (paper section III): the one implementation.

rodrun.control's library functions (``PD.law``, ``SlidingMode.law``, ``smooth_sign``,
``damped_pseudo_inverse``, ``observer_forces``) call these; the stepper calls them per tick.
Plain loops only (no BLAS or LAPACK: their results depend on the library and the CPU), and
sgn smoothed by ``math.erf`` (libm's, the same compiled and uncompiled; scipy's erf differs from
it in the last digit on ~17 % of arguments).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from ._jit import ENABLED, jit_inline as _jit
from .tendons import bounded_allocation

#: outer-loop codes of outer_law (controller.outer.kind) and smoothing codes of smooth_sign1
OUTER_CODES = {"pd": 0, "sliding_mode": 1}
SMOOTHING_CODES = {"erf": 0, "tanh": 1, "sat": 2, "none": 3}


@_jit
def smooth_sign1(x, c, kind):
    """Smoothed sgn of eq. (15) of one number: erf, tanh, saturation or the pure sign (NaN stays NaN)."""
    if kind == 0:
        return math.erf(c * x)
    if kind == 1:
        return math.tanh(c * x)
    if kind == 2:
        return min(max(c * x, -1.0), 1.0)
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return x  # 0 (and NaN stays NaN, as np.sign)


@_jit
def smooth_sign(x, c, kind, out):
    """smooth_sign1 of every element of x (1-D) into out."""
    for i in range(x.shape[0]):
        out[i] = smooth_sign1(x[i], c, kind)


@_jit
def outer_law(kind, smooth, g1, g2, g3, e, e_dot, ref, n, a, s):
    """a, s of eq. (14) (kind 0: PD, kp = g1, kd = g2; s = 0) or eq. (15) (kind 1: alpha = g1, k = g2,
    c = g3, sgn smoothed by code smooth); r_ddot = ref[n, 2] (ref (T, 3, m): r, r_dot, r_ddot rows)."""
    for i in range(e.shape[0]):
        if kind == 0:
            a[i] = ref[n, 2, i] - g2 * e_dot[i] - g1 * e[i]
            s[i] = 0.0
        else:
            s[i] = e_dot[i] + g1 * e[i]
            a[i] = ref[n, 2, i] - g1 * e_dot[i] - g2 * smooth_sign1(s[i], g3, smooth)


@_jit
def damped_pinv(J, res, beta, u):
    """u = (J^T J + beta I)^-1 J^T res, eq. (13); J (my, m), res (my,), u (m,) (damped_pinv_w, its scratch here)."""
    m = J.shape[1]
    damped_pinv_w(J, res, beta, u, np.empty(0) if m == 2 else np.zeros(m * (m + 1)))


@_jit
def damped_pinv_w(J, res, beta, u, A):
    """damped_pinv with its scratch given (no allocation): A (>= m (m + 1),) holds [J^T J + beta I | J^T res]
    row-major for m != 2 (unused for m = 2).

    m = 2: the closed form (Cramer's rule); else Gaussian elimination with partial pivoting.
    """
    m = J.shape[1]
    my = J.shape[0]
    if m == 2:
        a11 = beta
        a12 = 0.0
        a22 = beta
        b0 = 0.0
        b1 = 0.0
        for r in range(my):
            a11 += J[r, 0] * J[r, 0]
            a12 += J[r, 0] * J[r, 1]
            a22 += J[r, 1] * J[r, 1]
            b0 += J[r, 0] * res[r]
            b1 += J[r, 1] * res[r]
        det = a11 * a22 - a12 * a12
        u[0] = (a22 * b0 - a12 * b1) / det
        u[1] = (a11 * b1 - a12 * b0) / det
        return
    w = m + 1  # A[i, j] at A[i * w + j]
    for i in range(m):
        for j in range(m):
            acc = 0.0
            for r in range(my):
                acc += J[r, i] * J[r, j]
            A[i * w + j] = acc
        A[i * w + i] += beta
        acc = 0.0
        for r in range(my):
            acc += J[r, i] * res[r]
        A[i * w + m] = acc
    for col in range(m):
        p = col
        for r in range(col + 1, m):
            if abs(A[r * w + col]) > abs(A[p * w + col]):
                p = r
        if p != col:
            for j in range(m + 1):
                A[col * w + j], A[p * w + j] = A[p * w + j], A[col * w + j]
        for r in range(col + 1, m):
            f = A[r * w + col] / A[col * w + col]
            for j in range(col, m + 1):
                A[r * w + j] -= f * A[col * w + j]
    for i in range(m - 1, -1, -1):
        acc = A[i * w + m]
        for j in range(i + 1, m):
            acc -= A[i * w + j] * u[j]
        u[i] = acc / A[i * w + i]


@_jit
def observer_forces(sensed, p_est, v_est, z_pos, z_vel, Lp, Ld, g):
    """g (N, w) load rows: the virtual forces of eq. (16) in its first d columns (moments 0) on nodes 1..N: Ld (z_dot - p~dot) + Lp (z - p~) at the
    sensed nodes (sensed (k,) distinct node numbers 1..N; p_est, v_est (N+1, d); z_pos, z_vel (k, d)), 0
    elsewhere."""
    for j in range(g.shape[0]):
        for c in range(g.shape[1]):
            g[j, c] = 0.0
    for j in range(sensed.shape[0]):
        idx = sensed[j]
        for c in range(p_est.shape[1]):
            g[idx - 1, c] = Ld * (z_vel[j, c] - v_est[idx, c]) + Lp * (z_pos[j, c] - p_est[idx, c])


# ------------------------------------------------------------------ input allocation, chosen per run
#: The closed loop's input allocation (the stepper's TickParams.alloc), a token whose *type* is the choice:
#: numba compiles the stepper once per choice with only that kernel (the circle never compiles the
#: bounded allocation); the uncompiled path tells them apart with isinstance.
DampedPinv = namedtuple("DampedPinv", [])
BoundedAllocation = namedtuple("BoundedAllocation", [])
PINV, BOUNDED = DampedPinv(), BoundedAllocation()


def allocate(alloc, J, res, lo, hi, beta, u, active, work, free):
    """u (m,) for r = res (my,) = a - ydd0: PINV, the damped pseudo-inverse of eq. (13); BOUNDED (one-sided
    bounded inputs, tendons), min |J u - r|^2 + beta |u - lo|^2 subject to lo <= u <= hi
    (kernels.tendons.bounded_allocation; active (m,) int8, work, free: its state and scratch)."""
    if isinstance(alloc, BoundedAllocation):
        bounded_allocation(J, res, lo, lo, hi, beta, u, active, work, free)
    else:  # work (>= m (m + 1)) is damped_pinv_w's scratch: no allocation (the stepper's act is jit_noref)
        damped_pinv_w(J, res, beta, u, work)


def bounded_inputs(alloc):
    """True for the bounded allocation (the inputs are clamped to [lo, hi] and their bounds logged)."""
    return isinstance(alloc, BoundedAllocation)


if ENABLED:
    from numba.extending import overload

    _CALL = {"cache": True, "nogil": True, "no_cpython_wrapper": True, "no_cfunc_wrapper": True}

    @overload(allocate, jit_options=_CALL)
    def _ov_allocate(alloc, J, res, lo, hi, beta, u, active, work, free):
        if getattr(alloc, "instance_class", None) is BoundedAllocation:
            return (lambda alloc, J, res, lo, hi, beta, u, active, work, free:
                    bounded_allocation(J, res, lo, lo, hi, beta, u, active, work, free))
        if getattr(alloc, "instance_class", None) is DampedPinv:
            return lambda alloc, J, res, lo, hi, beta, u, active, work, free: damped_pinv_w(J, res, beta, u, work)

    @overload(bounded_inputs, jit_options={"cache": True, "nogil": True}, inline="always")
    def _ov_bounded_inputs(alloc):
        flag = getattr(alloc, "instance_class", None) is BoundedAllocation
        return lambda alloc: flag
