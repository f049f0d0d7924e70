"""The spatial kernels' speed-motivated arithmetic (issue 21, "Speed"), each against an independent form.

- ``_qlog``'s atan series (below s = 1/4) against numpy's arctan2 form of the rotation vector;
- ``_beta``'s Bernoulli series (below t = 1/2) against the same series summed in exact rationals;
- the solves that skip structurally zero work (``_solve_w_rows``, ``_solve_w``) against the full solve
  (``_solve_rows``) on the same right-hand sides: the same values.

Tolerances: the series are round-off accurate (truncation < 4e-18 relative); the bounds below are a few
ulps for two independently rounded evaluations (each within ~2-3 ulp), not the series' error.
"""

from fractions import Fraction
from math import comb, factorial

import numpy as np
import pytest

from rodrun.kernels import ENABLED, uncompiled
from rodrun.spatial import kernels as k
from test_spatial_model import random_state
from test_spatial_contract import spatial_rod

EPS = np.finfo(float).eps


def _compiled(fn):
    """fn compiled by numba (a thin caller: the kernels below have no Python wrapper), or itself uncompiled."""
    if not ENABLED:
        return fn
    import numba

    return numba.njit(fn)


@_compiled
def c_qlog_many(Q, out):
    for i in range(Q.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = k._qlog(Q[i, 0], Q[i, 1], Q[i, 2], Q[i, 3])


@_compiled
def c_beta_many(T2, out):
    for i in range(T2.shape[0]):
        out[i] = k._beta(T2[i])


@_compiled
def c_solve_rows(fac, h, x, nr, stride):
    k._solve_rows(fac, h, x, 0, nr, stride)


@_compiled
def c_solve_w_rows(fac, h, x, nr, stride, act):
    k._solve_w_rows(fac, h, x, 0, nr, stride, act)


@_compiled
def c_solve(fac, h, x):
    k._solve(fac, h, x, 0)


@_compiled
def c_solve_w(fac, h, x):
    k._solve_w(fac, h, x, 0)


def unit_quaternions(rng, angles):
    ax = rng.normal(size=(len(angles), 3))
    ax /= np.linalg.norm(ax, axis=1)[:, None]
    Q = np.column_stack([np.cos(angles / 2), np.sin(angles / 2)[:, None] * ax])
    Q /= np.linalg.norm(Q, axis=1)[:, None]
    flip = rng.random(len(angles)) < 0.5  # -q is the same rotation (w < 0: the kernel flips it)
    Q[flip] *= -1.0
    return Q


def test_qlog_series_agrees_with_arctan2(rng):
    """Rotation vectors of unit quaternions with angles over the series' range [0, 0.505] (every joint and
    step rotation of the shipped tasks: <= 0.22 rad), across its end and beyond (the atan2 branch), and tiny
    angles: within 6 ulp of 2 atan2(s, w) / s (x, y, z) by numpy (measured: <= 2.9 ulp); uncompiled == compiled
    bit for bit."""
    th = np.concatenate([rng.uniform(0.0, 0.505, 20000), rng.uniform(0.45, 0.6, 5000), rng.uniform(0.6, 3.1, 2000),
                         10.0 ** rng.uniform(-12.0, -3.0, 2000), [0.0]])
    Q = unit_quaternions(rng, th)
    out = np.empty((len(th), 3))
    c_qlog_many(Q, out)
    P = np.where(Q[:, :1] < 0.0, -Q, Q)
    s = np.linalg.norm(P[:, 1:], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(s > 0.0, 2.0 * np.arctan2(s, P[:, 0]) / s, 2.0)
    ref = f[:, None] * P[:, 1:]
    err = np.linalg.norm(out - ref, axis=1)
    scale = np.linalg.norm(ref, axis=1)
    assert np.all(err <= 6.0 * EPS * scale), (err / np.maximum(scale, 1e-300)).max() / EPS
    assert np.array_equal(out[-1], np.zeros(3))
    py = uncompiled(k._qlog)
    for i in range(0, len(th), 997):
        assert py(*Q[i]) == tuple(out[i])


def _bernoulli(n_max):
    B = [Fraction(1)]
    for n in range(1, n_max + 1):
        B.append(-sum(comb(n + 1, j) * B[j] for j in range(n)) / (n + 1))
    return B


def test_beta_series_agrees_with_the_exact_series(rng):
    """beta(t) = sum_{n >= 1} |B_2n| t^(2n-2) / (2n)! (Bernoulli numbers; cot's series), summed in exact
    rationals to n = 14 at the exact t^2 given (the remainder < 1e-30 for t <= 1/2): the kernel's float
    series within 3 ulp below t = 1/2 (measured <= 1.5 ulp; the closed form 1/t^2 - (1 + cos t)/(2 t sin t)
    loses ~12 / t^2 ulp there to cancellation, thousands of ulp at t = 0.1). Above 1/2 the closed form, which
    still agrees to 1e-13 relative (its cancellation) at the switch."""
    B = _bernoulli(28)
    coef = [abs(B[2 * n]) / factorial(2 * n) for n in range(1, 15)]
    t2 = np.concatenate([rng.uniform(0.0, 0.25, 300), 10.0 ** rng.uniform(-16.0, -2.0, 50), [0.0, 0.2499999999]])
    got = np.empty_like(t2)
    c_beta_many(t2, got)
    for x, g in zip(t2, got):
        X = Fraction(float(x))
        ref = float(sum(c * X ** i for i, c in enumerate(coef)))
        assert abs(g - ref) <= 3.0 * EPS * ref, (x, (g - ref) / ref / EPS)
    lo, hi = np.empty(1), np.empty(1)
    c_beta_many(np.array([np.nextafter(0.25, 0.0)]), lo)
    c_beta_many(np.array([0.25]), hi)
    assert abs(hi[0] - lo[0]) <= 1e-13 * lo[0]


def _zero_constraint_rhs(rng, N, nr, act):
    """nr right-hand sides (9N each, stacked) without constraint rows: random force and moment rows, or for
    the columns with act[r] >= 0 one unit-ish moment on link act[r] alone (a point moment's [0; B])."""
    X = np.zeros((nr, N, 9))
    for r in range(nr):
        if act[r] >= 0:
            X[r, act[r], 6:] = rng.normal(size=3)
        else:
            X[r, :, 3:] = rng.normal(size=(N, 6))
    return X.ravel()


@pytest.mark.parametrize("implicit", [False, True])
def test_structurally_skipped_solves_equal_the_full_solve(implicit, rng):
    """_solve_w_rows (no constraint rows read, no lambda, nothing above a point moment's block) and _solve_w
    (no lambda) give the full _solve_rows' pdd and Omega_dot exactly (the skipped terms are products with
    exact zeros), on a random bent state of N = 9 with and without the implicit weights."""
    rod = spatial_rod(N=9)
    N = rod.N
    q, _ = random_state(rod, rng)
    fac = np.empty((N, k.NF))
    st = rod.structure
    w = np.array([2e-3, 3e-3, 1e-3]) if implicit else np.zeros(3)
    assert k.kkt_factor(np.ascontiguousarray(q), st.qb, st.consts, st.node_mass, w, fac) == 0
    h = st.consts[k.H]
    act = np.array([N - 1, 4, 0, -1, -1], dtype=np.int64)
    x = _zero_constraint_rhs(rng, N, len(act), act)
    full = x.copy()
    c_solve_rows(fac, h, full, len(act), 9 * N)
    for acts in (np.where(act >= 0, act, N - 1), k.NO_ACT):
        got = x.copy()
        c_solve_w_rows(fac, h, got, len(act), 9 * N, acts)
        np.testing.assert_array_equal(got.reshape(-1, N, 9)[:, :, 3:], full.reshape(-1, N, 9)[:, :, 3:])
    # one right-hand side with constraint rows (a step's stage 1): _solve_w == _solve on pdd, Omega_dot
    y = rng.normal(size=9 * N)
    ref = y.copy()
    c_solve(fac, h, ref)
    c_solve_w(fac, h, y)
    np.testing.assert_array_equal(y.reshape(N, 9)[:, 3:], ref.reshape(N, 9)[:, 3:])

