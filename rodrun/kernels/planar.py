"""Compiled (numba) kernels of the rod's numerical core: the one implementation, arrays in, arrays out.

- ``kkt_factor`` / ``kkt_solve``: an exact O(N) solve of the KKT system of
  eq. (11), plus the implicit theta-theta term w Kt the integrators add, by
  block elimination over the chain from the tip to the base (an
  articulated-body recursion, see below);
- ``kkt_rhs``, ``mass_times``, ``stiffness_times``, ``node_positions``,
  ``node_velocities``: the O(N) vector operations of ``rodrun.model``;
- ``accelerations``: rhs + factorization + solve of eq. (11) in one call;
- ``ros2_advance``, ``ros2_output_sensitivity``, ``euler_advance``: one whole
  integrator step (or its output map) from the step's factorization;
  ``ros2_run`` / ``euler_run``: a whole fixed-step time loop (``integrate_fixed``).

The O(N) KKT solve. Unknowns and rows are interleaved per link j (0-based)
as ``[lambda_j (2), p_j (2), theta_j (1)]`` (rodrun.model). Block j's rows are

    constraint  p_{j-1} - p_j + a_j theta_j            = rc_j     a_j = h (-sin, cos)(theta_j)
    momentum    m_j p_j - lambda_j + lambda_{j+1}      = rf_j
    moment      a_j . lambda_j + (J + w kt_j) theta_j
                - w theta_{j-1} - w theta_{j+1}        = rt_j     kt = 2 (1 at the tip)

so the matrix is block tridiagonal and block j meets block j-1 only through
(p_{j-1}, theta_{j-1}). Eliminating the blocks from the tip inward, the
outboard chain adds a 3x3 Schur complement [[P_j, q_j], [q_j^T, s_j]] on
(p_j, theta_j) (P_j is the articulated inertia of the outboard rod seen at
node j); with Mp = m_j I + P_j, v = Mp a + q and sigma = J + w kt + s +
a.(Mp a) + 2 a.q, block j's own solve is

    theta = (rt + v.rc + a.rf) / sigma,  p = a theta - rc,  lambda = Mp p + q theta - rf

and it hands inward P_{j-1} = Mp - v v^T / sigma, q_{j-1} = w v / sigma,
s_{j-1} = -w^2 / sigma. sigma is the pivot of theta_j when the reduced matrix
M_eff + w Kt (symmetric positive definite for positive node masses, rhoI = 0
included) is eliminated from the tip: always positive, so no pivoting is
needed (a sigma <= 0 or NaN is reported as singular). About 35 flops
per link to factor, 30 per right-hand side to solve (tip-to-base sweep for
the reduced right-hand side, base-to-tip sweep for the unknowns).

Factor storage: ``fac`` (N, NF) float64, one row per link (columns below).

Absent optional inputs (u, f_ext, l_ext, extra) are passed as empty arrays so
every kernel has a single signature (float64, C-contiguous). The kernels do
no bounds checks: the wrappers in rodrun.model / rodrun.integrate pass
arrays of the right shapes.

Compilation and the uncompiled twins: rodrun.kernels._jit. The planar rod's kernel set of the
rod-kernel contract (docs/architecture.md) is at the end of this module.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from ._jit import jit as _jit, jit_inline as _jit_inline, jit_internal as _jit_internal, jit_noref as _jit_noref


# packed per-rod scalars (model._KKTStructure.consts)
H, K, B, J, THETA0 = range(5)
# columns of a factor row: sin, cos of theta_j; a_j; Mp (xx, xy, yy); v; q; 1/sigma; w
SN, CS, AX, AY, MXX, MXY, MYY, VX, VY, QX, QY, RS, W = range(13)
NF = 13

# "absent" optional inputs (inside kernels: np.empty(0), since a global array would be typed read-only)
EMPTY1 = np.empty(0)
EMPTY2 = np.empty((0, 2))


# ------------------------------------------------------------------ O(N) KKT solve of eq. (11)
@_jit_noref
def _rhs(fac, trig, theta, theta_dot, consts, grav, Bu, u, f_ext, l_ext, extra, eo, use_extra, out):
    """Right-hand side [F; gamma] + [B; 0] u of eq. (11), interleaved (5N,), into out[:5N].

    extra: an extra link moment extra[eo + j] when use_extra (offsets into a work array: no view).
    l_ext (N,) link moments, or empty: then f_ext's third column when it has one (load rows (N, 3)).

    sin/cos of theta: computed and stored in fac's SN, CS columns when trig, else read from them.
    gamma_j = h theta_dot_j^2 (cos, sin); node force = gravity + f_ext; link moment = joint
    moment j+1 - joint moment j, joint moment k d + b d_dot with d_i = theta_i - theta_{i-1}
    (theta_0 and its rate from the base; no joint beyond the free tip, eq. 8), + B u + l_ext + extra.
    """
    N = theta.shape[0]
    h, k, b = consts[H], consts[K], consts[B]
    for j in range(N):
        if trig:  # one load of theta[j] before the stores: LLVM then fuses sin and cos into one sincos call
            tj = theta[j]
            sn = math.sin(tj)
            cs = math.cos(tj)
            fac[j, SN] = sn
            fac[j, CS] = cs
        w2 = h * theta_dot[j] * theta_dot[j]
        out[5 * j] = w2 * fac[j, CS]
        out[5 * j + 1] = w2 * fac[j, SN]
        if f_ext.shape[0] > 0:
            out[5 * j + 2] = grav[j, 0] + f_ext[j, 0]
            out[5 * j + 3] = grav[j, 1] + f_ext[j, 1]
        else:
            out[5 * j + 2] = grav[j, 0]
            out[5 * j + 3] = grav[j, 1]
    prev = k * (theta[0] - consts[THETA0]) + b * theta_dot[0]
    for j in range(N):
        if j < N - 1:
            nxt = k * (theta[j + 1] - theta[j]) + b * (theta_dot[j + 1] - theta_dot[j])
        else:
            nxt = 0.0
        out[5 * j + 4] = nxt - prev
        prev = nxt
    for col in range(u.shape[0]):  # B u: the actuators' link moments per unit input (Bu (N, m))
        for j in range(N):
            out[5 * j + 4] += Bu[j, col] * u[col]
    if l_ext.shape[0] > 0:
        for j in range(N):
            out[5 * j + 4] += l_ext[j]
    elif f_ext.shape[0] > 0 and f_ext.shape[1] > 2:  # load rows (N, 3): the link moment in column 2
        for j in range(N):
            out[5 * j + 4] += f_ext[j, 2]
    if use_extra:
        for j in range(N):
            out[5 * j + 4] += extra[eo + j]


@_jit_internal
def _trig(theta, fac):
    for j in range(theta.shape[0]):
        tj = theta[j]  # one load before the stores: one sincos call
        sn = math.sin(tj)
        cs = math.cos(tj)
        fac[j, SN] = sn
        fac[j, CS] = cs


# No row views (fac[j], X[r]) inside the per-link loops: each view costs an atomic incref/decref of
# the array's meminfo, which was a third of a closed-loop tick; fac[j, col] indexing is free.
@_jit_inline
def _eliminate(fac, j, x, o):
    """Tip-to-base step for block j > 0 at offset o = 5 j: block j-1's rows minus block j's eliminated solution."""
    rcx, rcy, rfx, rfy = x[o], x[o + 1], x[o + 2], x[o + 3]
    th = (x[o + 4] + fac[j, VX] * rcx + fac[j, VY] * rcy + fac[j, AX] * rfx + fac[j, AY] * rfy) * fac[j, RS]
    x[o - 3] -= fac[j, VX] * th - (fac[j, MXX] * rcx + fac[j, MXY] * rcy) - rfx
    x[o - 2] -= fac[j, VY] * th - (fac[j, MXY] * rcx + fac[j, MYY] * rcy) - rfy
    x[o - 1] += fac[j, W] * th


@_jit_internal
def _factor(fac, consts, node_mass, w, x):
    """Tip-to-base elimination (module docstring) from fac's SN, CS columns, with implicit weight w.

    When x (5N,) is not empty, its tip-to-base sweep is done in the same loop (the solve's
    dependency chain overlaps the factorization's). Returns 0, or j + 1 for the first
    sigma_j <= 0 (or NaN).
    """
    N = fac.shape[0]
    h, Jr = consts[H], consts[J]
    solve = x.shape[0] > 0
    pxx = 0.0
    pxy = 0.0
    pyy = 0.0
    qx = 0.0
    qy = 0.0
    s = 0.0
    for j in range(N - 1, -1, -1):
        ax = -h * fac[j, SN]
        ay = h * fac[j, CS]
        mxx = node_mass[j] + pxx
        mxy = pxy
        myy = node_mass[j] + pyy
        vx = mxx * ax + mxy * ay + qx
        vy = mxy * ax + myy * ay + qy
        sigma = Jr + w * (1.0 if j == N - 1 else 2.0) + s + ax * (vx + qx) + ay * (vy + qy)
        if not sigma > 0.0:  # also NaN
            return j + 1
        rs = 1.0 / sigma
        fac[j, AX] = ax
        fac[j, AY] = ay
        fac[j, MXX] = mxx
        fac[j, MXY] = mxy
        fac[j, MYY] = myy
        fac[j, VX] = vx
        fac[j, VY] = vy
        fac[j, QX] = qx
        fac[j, QY] = qy
        fac[j, RS] = rs
        fac[j, W] = w
        pxx = mxx - vx * vx * rs
        pxy = mxy - vx * vy * rs
        pyy = myy - vy * vy * rs
        qx = w * vx * rs
        qy = w * vy * rs
        s = -w * w * rs
        if solve and j > 0:
            _eliminate(fac, j, x, 5 * j)
    return 0


@_jit_internal
def _sweep_out(fac, x):
    """The base-to-tip sweep: block j's unknowns with p_{j-1}, theta_{j-1} known (p_0 fixed, theta_0 prescribed)."""
    ppx = 0.0
    ppy = 0.0
    tp = 0.0
    for j in range(fac.shape[0]):
        o = 5 * j
        rcx = x[o] - ppx
        rcy = x[o + 1] - ppy
        rfx, rfy = x[o + 2], x[o + 3]
        th = (x[o + 4] + fac[j, W] * tp + fac[j, VX] * rcx + fac[j, VY] * rcy + fac[j, AX] * rfx
              + fac[j, AY] * rfy) * fac[j, RS]
        px = fac[j, AX] * th - rcx
        py = fac[j, AY] * th - rcy
        x[o] = fac[j, MXX] * px + fac[j, MXY] * py + fac[j, QX] * th - rfx
        x[o + 1] = fac[j, MXY] * px + fac[j, MYY] * py + fac[j, QY] * th - rfy
        x[o + 2] = px
        x[o + 3] = py
        x[o + 4] = th
        ppx, ppy, tp = px, py, th


@_jit_internal
def _solve(fac, x):
    """Solve in place for one interleaved right-hand side x (5N,) from the factor rows."""
    for j in range(fac.shape[0] - 1, 0, -1):
        _eliminate(fac, j, x, 5 * j)
    _sweep_out(fac, x)


@_jit_internal
def _solve_rows(fac, x, base, nr, stride):
    """_solve of nr right-hand sides stored flat in x at base + r stride (r < nr), link by link: the same
    operations per right-hand side as _solve (the same result), the nr dependency chains overlapping in
    the CPU; no array views (each costs an atomic incref/decref)."""
    N = fac.shape[0]
    for j in range(N - 1, 0, -1):
        for r in range(nr):
            _eliminate(fac, j, x, base + r * stride + 5 * j)
    for j in range(N):
        for r in range(nr):
            o = base + r * stride + 5 * j
            if j > 0:
                ppx, ppy, tp = x[o - 3], x[o - 2], x[o - 1]  # link j-1's p, theta (solved just before)
            else:
                ppx, ppy, tp = 0.0, 0.0, 0.0
            rcx = x[o] - ppx
            rcy = x[o + 1] - ppy
            rfx, rfy = x[o + 2], x[o + 3]
            th = (x[o + 4] + fac[j, W] * tp + fac[j, VX] * rcx + fac[j, VY] * rcy + fac[j, AX] * rfx
                  + fac[j, AY] * rfy) * fac[j, RS]
            px = fac[j, AX] * th - rcx
            py = fac[j, AY] * th - rcy
            x[o] = fac[j, MXX] * px + fac[j, MXY] * py + fac[j, QX] * th - rfx
            x[o + 1] = fac[j, MXY] * px + fac[j, MYY] * py + fac[j, QY] * th - rfy
            x[o + 2] = px
            x[o + 3] = py
            x[o + 4] = th


@_jit_internal
def _stiff_flat(x, xo, coeff, out, oo, N, m):
    """stiffness_times on (N, m) matrices stored flat, row-major, at x[xo:], out[oo:] (same arithmetic)."""
    for col in range(m):
        for i in range(N):
            v = x[xo + i * m + col] if i == N - 1 else 2.0 * x[xo + i * m + col]
            if i > 0:
                v -= x[xo + (i - 1) * m + col]
            if i < N - 1:
                v -= x[xo + (i + 1) * m + col]
            out[oo + i * m + col] = v * coeff


@_jit_internal
def _mass_flat(fac, x, xo, consts, node_mass, out, oo, mo, N, m):
    """_mass_times on (N, m) matrices stored flat at x[xo:], out[oo:]; x[mo : mo + 2N] is work (mx, my)."""
    h, Jr = consts[H], consts[J]
    for col in range(m):
        ax = 0.0
        ay = 0.0
        for i in range(N):  # node velocities from link rates, then momenta
            ax += fac[i, SN] * x[xo + i * m + col]
            ay += fac[i, CS] * x[xo + i * m + col]
            x[mo + i] = node_mass[i] * (-h * ax)
            x[mo + N + i] = node_mass[i] * (h * ay)
        rx = 0.0
        ry = 0.0
        for i in range(N - 1, -1, -1):  # link i collects the momentum of nodes >= i
            rx += x[mo + i]
            ry += x[mo + N + i]
            out[oo + i * m + col] = h * (-fac[i, SN] * rx + fac[i, CS] * ry) + Jr * x[xo + i * m + col]


@_jit
def kkt_factor(theta, consts, node_mass, w, fac):
    """Factor the KKT matrix of eq. (11) at theta (+ w Kt on theta-theta) into fac (N, NF); 0 or j + 1."""
    _trig(theta, fac)
    return _factor(fac, consts, node_mass, w, np.empty(0))


@_jit
def kkt_solve(fac, X):
    """Solve in place for the right-hand sides in the rows of X (k, 5N)."""
    _solve_rows(fac, X.reshape(X.size), 0, X.shape[0], X.shape[1])


# ------------------------------------------------------------------ vectors of eqs. (6)-(11)
@_jit
def kkt_rhs(theta, theta_dot, consts, grav, Bu, u, f_ext, l_ext, extra, out):
    """Right-hand side of eq. (11) into out (5N,)."""
    _rhs(np.empty((theta.shape[0], 2)), True, theta, theta_dot, consts, grav, Bu, u, f_ext, l_ext, extra, 0,
         extra.shape[0] > 0, out)


@_jit
def accelerations(theta, theta_dot, consts, node_mass, grav, Bu, u, f_ext, l_ext):
    """Forward dynamics: the solution of eq. (11) as (N, 5) rows [lambda, p_ddot, theta_ddot] per link;
    an empty (0, 5) array if the matrix is singular. (Work and result are allocated here: cheaper
    than passing them in from Python.)
    """
    N = theta.shape[0]
    fac = np.empty((N, NF))
    zz = np.empty((N, 5))
    z = zz.reshape(5 * N)
    _rhs(fac, True, theta, theta_dot, consts, grav, Bu, u, f_ext, l_ext, z, 0, False, z)
    if _factor(fac, consts, node_mass, 0.0, z) != 0:
        return np.empty((0, 5))
    _sweep_out(fac, z)
    return zz


@_jit
def _mass_times(fac, V, consts, node_mass, out, mx, my):
    """out (N, k) = T^T M T V (reduced mass matrix times V), sin/cos from fac: two cumulative sums.

    mx, my (N,): work."""
    N, ncol = V.shape
    h, Jr = consts[H], consts[J]
    for col in range(ncol):
        ax = 0.0
        ay = 0.0
        for i in range(N):  # node velocities from link rates, then momenta
            ax += fac[i, SN] * V[i, col]
            ay += fac[i, CS] * V[i, col]
            mx[i] = node_mass[i] * (-h * ax)
            my[i] = node_mass[i] * (h * ay)
        rx = 0.0
        ry = 0.0
        for i in range(N - 1, -1, -1):  # link i collects the momentum of nodes >= i
            rx += mx[i]
            ry += my[i]
            out[i, col] = h * (-fac[i, SN] * rx + fac[i, CS] * ry) + Jr * V[i, col]


@_jit
def mass_times(theta, V, consts, node_mass, out):
    sc = np.empty((theta.shape[0], 2))
    for j in range(theta.shape[0]):
        sc[j, SN] = math.sin(theta[j])
        sc[j, CS] = math.cos(theta[j])
    _mass_times(sc, V, consts, node_mass, out, np.empty(theta.shape[0]), np.empty(theta.shape[0]))


@_jit
def stiffness_times(X, coeff, out):
    """out (N, k) = coeff Kt X, Kt = tridiag(-1, 2, -1) with Kt[N-1, N-1] = 1."""
    N, ncol = X.shape
    for col in range(ncol):
        for i in range(N):
            v = X[i, col] if i == N - 1 else 2.0 * X[i, col]
            if i > 0:
                v -= X[i - 1, col]
            if i < N - 1:
                v -= X[i + 1, col]
            out[i, col] = v * coeff


@_jit
def node_positions(theta, consts, x0, y0, out):
    """out (N+1, 2): p_0 = (x0, y0), p_i = p_0 + h sum_{j <= i} t_j (eq. 6)."""
    h = consts[H]
    out[0, 0] = x0
    out[0, 1] = y0
    ax = 0.0
    ay = 0.0
    for i in range(theta.shape[0]):
        ax += math.cos(theta[i])
        ay += math.sin(theta[i])
        out[i + 1, 0] = x0 + h * ax
        out[i + 1, 1] = y0 + h * ay


@_jit_internal
def node_positions_sc(fac, consts, x0, y0, out):
    """node_positions with sin/cos of theta read from fac's SN, CS columns (same arithmetic)."""
    h = consts[H]
    out[0, 0] = x0
    out[0, 1] = y0
    ax = 0.0
    ay = 0.0
    for i in range(fac.shape[0]):
        ax += fac[i, CS]
        ay += fac[i, SN]
        out[i + 1, 0] = x0 + h * ax
        out[i + 1, 1] = y0 + h * ay


@_jit_internal
def node_velocities_sc(fac, theta_dot, consts, out):
    """node_velocities with sin/cos of theta read from fac's SN, CS columns (same arithmetic)."""
    h = consts[H]
    out[0, 0] = 0.0
    out[0, 1] = 0.0
    ax = 0.0
    ay = 0.0
    for i in range(fac.shape[0]):
        ax += fac[i, SN] * theta_dot[i]
        ay += fac[i, CS] * theta_dot[i]
        out[i + 1, 0] = -h * ax
        out[i + 1, 1] = h * ay


@_jit
def node_velocities(theta, theta_dot, consts, out):
    """out (N+1, 2): pdot_i = h sum_{j <= i} (-sin, cos)(theta_j) theta_dot_j, base at rest."""
    h = consts[H]
    out[0, 0] = 0.0
    out[0, 1] = 0.0
    ax = 0.0
    ay = 0.0
    for i in range(theta.shape[0]):
        ax += math.sin(theta[i]) * theta_dot[i]
        ay += math.cos(theta[i]) * theta_dot[i]
        out[i + 1, 0] = -h * ax
        out[i + 1, 1] = h * ay


# ------------------------------------------------------------------ integrator steps
@_jit
def _solve_theta(fac, Bth, x, out):
    """out (N, k) = theta rows of K^-1 [0; Bth] for Bth (N, k) on the theta rows only; x (5N,) is work."""
    N, ncol = Bth.shape
    for col in range(ncol):
        x[:] = 0.0
        for i in range(N):
            x[5 * i + 4] = Bth[i, col]
        _solve(fac, x)
        for i in range(N):
            out[i, col] = x[5 * i + 4]


ROS2_WORK = 5 + 10 + NF  # work size per link of ros2_advance


@_jit
def ros2_advance(fac, have_fac, consts, node_mass, grav, Bu, theta, theta_dot, dt, c, u, f_ext, l_ext,
                 th_out, w_out, work):
    """One ROS2 step (rodrun.integrate._Ros2Step, Verwer et al. 1999) into th_out, w_out (N,).

    fac (N, NF): the factor of W = M_eff + c D + c^2 K at theta (kkt_factor with w = c b + c^2 k);
    computed here (in the stage-1 sweep) unless have_fac. work is (ROS2_WORK N,) scratch.
    Returns 0, or the info of the first singular factorization (W: -(j + 1), stage 2: j + 1).
    """
    N = theta.shape[0]
    fac2 = work[15 * N : (15 + NF) * N].reshape((N, NF))
    return ros2_advance_mode(fac, 2 if have_fac else 0, consts, node_mass, grav, Bu, theta, theta_dot, dt, c, u,
                             f_ext, l_ext, th_out, w_out, work, fac2)


@_jit_noref
def ros2_advance_mode(fac, mode, consts, node_mass, grav, Bu, theta, theta_dot, dt, c, u, f_ext, l_ext,
                      th_out, w_out, work, fac2):
    """ros2_advance with what fac already holds at theta: mode 0 nothing, 1 sin/cos (SN, CS columns,
    e.g. from node_positions' caller), 2 the whole factor of W; fac2 (N, NF): stage 2's factor (work).
    Same arithmetic in every mode. th_out, w_out (distinct from theta, theta_dot) hold stage 2's
    state until the step's end. work (>= 13 N) is used by offsets only: no array views per call
    (each view costs an atomic incref/decref, a fifth of a step's time).
    """
    N = theta.shape[0]
    have_fac = mode == 2
    ck = c * consts[K]
    z = work  # [0, 5N): the interleaved KKT vector
    # vectors of N at these offsets of work
    K1T = 5 * N
    K1W = 6 * N
    RT = 7 * N
    RW = 8 * N
    ST = 9 * N
    MRW = 10 * N
    MXY = 11 * N  # 2N: _mass_flat's work
    # stage 1: (M + cD + c^2K) k1w = M a_n - c K w_n; the augmented KKT solve gives it directly
    _stiff_flat(theta_dot, 0, -ck, work, ST, N, 1)
    _rhs(fac, mode == 0, theta, theta_dot, consts, grav, Bu, u, f_ext, l_ext, work, ST, True, z)
    if have_fac:
        _solve(fac, z)
    else:
        info = _factor(fac, consts, node_mass, c * consts[B] + c * c * consts[K], z)
        if info != 0:
            return -info
        _sweep_out(fac, z)
    for i in range(N):
        k1w = z[5 * i + 4]
        work[K1W + i] = k1w
        k1t = theta_dot[i] + c * k1w
        work[K1T + i] = k1t
        th_out[i] = theta[i] + dt * k1t  # stage 2's state, until the end
        w_out[i] = theta_dot[i] + dt * k1w
    # stage 2: F at y_n + dt k1 exactly (new factorization, no implicit term), then the same W-solve
    _rhs(fac2, True, th_out, w_out, consts, grav, Bu, u, f_ext, l_ext, work, 0, False, z)
    info = _factor(fac2, consts, node_mass, 0.0, z)
    if info != 0:
        return info
    _sweep_out(fac2, z)
    for i in range(N):
        work[RT + i] = w_out[i] - 2.0 * work[K1T + i]
        work[RW + i] = z[5 * i + 4] - 2.0 * work[K1W + i]
    _mass_flat(fac, work, RW, consts, node_mass, work, MRW, MXY, N, 1)
    _stiff_flat(work, RT, ck, work, ST, N, 1)
    for i in range(5 * N):
        z[i] = 0.0
    for i in range(N):
        z[5 * i + 4] = work[MRW + i] - work[ST + i]
    _solve(fac, z)  # solve_theta
    for i in range(N):
        k2w = z[5 * i + 4]
        k2t = work[RT + i] + c * k2w
        th_out[i] = theta[i] + dt * (1.5 * work[K1T + i] + 0.5 * k2t)
        w_out[i] = theta_dot[i] + dt * (1.5 * work[K1W + i] + 0.5 * k2w)
    return 0


@_jit
def ros2_run(consts, node_mass, grav, Bu, theta0, w0, dt, c, substeps, u, f_ext, l_ext, thetas, rates):
    """integrate_fixed for ROS2: rows 1.. of thetas, rates (S+1, N) after `substeps` steps of dt each.

    Row 0 holds the start. Returns 0, or ros2_advance's info of the first singular factorization.
    """
    N = theta0.shape[0]
    fac = np.empty((N, NF))
    fac2 = np.empty((N, NF))
    work = np.empty(ROS2_WORK * N)
    th = theta0.copy()
    w = w0.copy()
    th1 = np.empty(N)
    w1 = np.empty(N)
    thetas[0, :] = th
    rates[0, :] = w
    for n in range(1, thetas.shape[0]):
        for _ in range(substeps):
            info = ros2_advance_mode(fac, 0, consts, node_mass, grav, Bu, th, w, dt, c, u, f_ext, l_ext, th1, w1,
                                     work, fac2)
            if info != 0:
                return info
            th, th1 = th1, th
            w, w1 = w1, w
        thetas[n, :] = th
        rates[n, :] = w
    return 0


@_jit
def sensitivity_work_size(N, m):
    """Size of the work array of ros2_output_sensitivity_w for N links and m actuators."""
    return 5 * N * m + 12 * N * m + 2 * N


@_jit
def ros2_output_sensitivity(fac, consts, node_mass, Bu, theta, theta_dot, th1, w1, dt, c, node, with_angle,
                            ydd0, Jy):
    """ros2_output_sensitivity_w with its work allocated here (one array)."""
    N = theta.shape[0]
    m = Bu.shape[1]
    ros2_output_sensitivity_w(fac, consts, node_mass, Bu, theta, theta_dot, th1, w1, dt, c, node, with_angle,
                              ydd0, Jy, np.empty(sensitivity_work_size(N, m)))


@_jit_noref
def ros2_output_sensitivity_w(fac, consts, node_mass, Bu, theta, theta_dot, th1, w1, dt, c, node, with_angle,
                              ydd0, Jy, work):
    """The rest of integrate._Ros2Step.output_map after the free step (theta, theta_dot) -> (th1, w1).

    ydd0 (m,) = (y_dot(th1, w1) - y_dot(theta, theta_dot)) / dt; Jy (m, m_act) from the step's
    sensitivity to u (stage-2 geometry frozen at the step start), for an OutputMap(node, with_angle).
    fac: the step's factor of W at theta (its sin/cos included). work: (sensitivity_work_size(N, m),)
    scratch, used by offsets (no allocation, no array views). The m columns of each W-solve are
    solved together (_solve_rows).
    """
    N = theta.shape[0]
    m = Bu.shape[1]
    h, k, b = consts[H], consts[K], consts[B]
    my = ydd0.shape[0]
    S = 5 * N  # stride of the m KKT vectors at [0, 5 N m)
    nm = N * m  # the (N, m) matrices, row-major, at these offsets
    o = 5 * N * m
    BM, K1W, K1T, TS, WS, RTm = o, o + nm, o + 2 * nm, o + 3 * nm, o + 4 * nm, o + 5 * nm
    ST, SW, MK, SR, MRW, K2W = o + 6 * nm, o + 7 * nm, o + 8 * nm, o + 9 * nm, o + 10 * nm, o + 11 * nm
    MXY = o + 12 * nm  # 2N
    for q in range(nm):
        work[BM + q] = 0.0
    for i in range(N):
        for col in range(m):
            work[BM + i * m + col] = Bu[i, col]
    # K1w = theta rows of W^-1 [0; B]
    for q in range(5 * N * m):
        work[q] = 0.0
    for col in range(m):
        for i in range(N):
            work[col * S + 5 * i + 4] = work[BM + i * m + col]
    _solve_rows(fac, work, 0, m, S)
    for col in range(m):
        for i in range(N):
            work[K1W + i * m + col] = work[col * S + 5 * i + 4]
    for i in range(N):
        for col in range(m):
            q = i * m + col
            work[K1T + q] = c * work[K1W + q]
            work[TS + q] = dt * work[K1T + q]
            work[WS + q] = dt * work[K1W + q]
            work[RTm + q] = work[WS + q] - 2.0 * work[K1T + q]
    _stiff_flat(work, TS, k, work, ST, N, m)
    _stiff_flat(work, WS, b, work, SW, N, m)
    _mass_flat(fac, work, K1W, consts, node_mass, work, MK, MXY, N, m)
    _stiff_flat(work, RTm, c * k, work, SR, N, m)
    for i in range(N):
        for col in range(m):
            q = i * m + col
            work[MRW + q] = (work[BM + q] - work[ST + q] - work[SW + q] - 2.0 * work[MK + q]) - work[SR + q]
    # K2w = theta rows of W^-1 [0; MRw]
    for q in range(5 * N * m):
        work[q] = 0.0
    for col in range(m):
        for i in range(N):
            work[col * S + 5 * i + 4] = work[MRW + i * m + col]
    _solve_rows(fac, work, 0, m, S)
    for col in range(m):
        for i in range(N):
            work[K2W + i * m + col] = work[col * S + 5 * i + 4]
    # (Cv dw + Ct dth) / dt with the output's velocity Jacobians at the step's end; in the same loop
    # (the same sin/cos of th1) the output velocities y_dot(th1, w1) and y_dot(theta, theta_dot), the
    # latter from the sin/cos in fac (OutputMap.velocity, summed in the same order)
    for r in range(my):
        for col in range(m):
            Jy[r, col] = 0.0
    a0 = 0.0
    a1 = 0.0
    b0 = 0.0
    b1 = 0.0
    for i in range(node):
        s1 = math.sin(th1[i])
        c1 = math.cos(th1[i])
        a0 += s1 * w1[i]
        a1 += c1 * w1[i]
        b0 += fac[i, SN] * theta_dot[i]
        b1 += fac[i, CS] * theta_dot[i]
        for col in range(m):
            q = i * m + col
            K2t = work[RTm + q] + c * work[K2W + q]
            dth = dt * (1.5 * work[K1T + q] + 0.5 * K2t)
            dw = dt * (1.5 * work[K1W + q] + 0.5 * work[K2W + q])
            Jy[0, col] += -h * s1 * dw + -h * c1 * w1[i] * dth
            Jy[1, col] += h * c1 * dw + -h * s1 * w1[i] * dth
            if with_angle and i == node - 1:
                Jy[2, col] += dw
    for r in range(my):
        for col in range(m):
            Jy[r, col] /= dt
    ydd0[0] = (-h * a0 - -h * b0) / dt
    ydd0[1] = (h * a1 - h * b1) / dt
    if with_angle:
        ydd0[2] = (w1[node - 1] - theta_dot[node - 1]) / dt


EULER_WORK = 6  # work size per link of euler_advance


@_jit
def euler_advance(fac, have_fac, consts, node_mass, grav, Bu, theta, theta_dot, dt, u, f_ext, l_ext,
                  th_out, w_out, work):
    """One linearly-implicit Euler step into th_out, w_out (N,).

    Implicit Euler on the linear stiff part: (M_eff + dt D + dt^2 K) a = F_n - dt K w_n,
    w_{n+1} = w_n + dt a, theta_{n+1} = theta_n + dt w_{n+1}. fac (N, NF): the factor at theta
    with w = dt b + dt^2 k, computed here unless have_fac; work is (EULER_WORK N,) scratch.
    Returns 0 or the factorization's info.
    """
    return euler_advance_mode(fac, 2 if have_fac else 0, consts, node_mass, grav, Bu, theta, theta_dot, dt, u,
                              f_ext, l_ext, th_out, w_out, work)


@_jit_noref
def euler_advance_mode(fac, mode, consts, node_mass, grav, Bu, theta, theta_dot, dt, u, f_ext, l_ext,
                       th_out, w_out, work):
    """euler_advance with what fac already holds at theta (the modes of ros2_advance_mode)."""
    N = theta.shape[0]
    have_fac = mode == 2
    z = work  # [0, 5N); the extra moment at [5N, 6N) (offsets: no views)
    _stiff_flat(theta_dot, 0, -dt * consts[K], work, 5 * N, N, 1)
    _rhs(fac, mode == 0, theta, theta_dot, consts, grav, Bu, u, f_ext, l_ext, work, 5 * N, True, z)
    if have_fac:
        _solve(fac, z)
    else:
        info = _factor(fac, consts, node_mass, dt * consts[B] + dt * dt * consts[K], z)
        if info != 0:
            return info
        _sweep_out(fac, z)
    for i in range(N):
        w_out[i] = theta_dot[i] + dt * z[5 * i + 4]
        th_out[i] = theta[i] + dt * w_out[i]
    return 0


@_jit
def euler_run(consts, node_mass, grav, Bu, theta0, w0, dt, substeps, u, f_ext, l_ext, thetas, rates):
    """integrate_fixed for linearly-implicit Euler (see ros2_run)."""
    N = theta0.shape[0]
    fac = np.empty((N, NF))
    work = np.empty(EULER_WORK * N)
    th = theta0.copy()
    w = w0.copy()
    th1 = np.empty(N)
    w1 = np.empty(N)
    thetas[0, :] = th
    rates[0, :] = w
    for n in range(1, thetas.shape[0]):
        for _ in range(substeps):
            info = euler_advance(fac, False, consts, node_mass, grav, Bu, th, w, dt, u, f_ext, l_ext, th1, w1, work)
            if info != 0:
                return info
            th, th1 = th1, th
            w, w1 = w1, w
        thetas[n, :] = th
        rates[n, :] = w
    return 0


# ------------------------------------------------------------------ output maps (eq. 12) of the closed loop
@_jit
def euler_output_map(fac, consts, Bu, est, est_dot, th1, w1, Tc, node, angle, ydd0, J):
    """integrate._EulerStep.output_map after the free step (est, est_dot) -> (th1, w1), fac at est.

    ydd0 = (y_dot(th1, w1) - y_dot(est, est_dot)) / Tc; dw = Tc S^-1 B; J = (Cv dw + Ct Tc dw) / Tc
    with the output's velocity Jacobians at the step's end (outputs.OutputMap.velocity_jacobians).
    """
    N = est.shape[0]
    m = Bu.shape[1]
    h = consts[H]
    vel0 = np.empty((N + 1, 2))
    vel1 = np.empty((N + 1, 2))
    node_velocities(th1, w1, consts, vel1)
    node_velocities(est, est_dot, consts, vel0)
    for c in range(2):
        ydd0[c] = (vel1[node, c] - vel0[node, c]) / Tc
    if angle:
        ydd0[2] = (w1[node - 1] - est_dot[node - 1]) / Tc
    X = np.zeros((m, 5 * N))
    for col in range(m):
        for i in range(N):
            X[col, 5 * i + 4] = Bu[i, col]
    kkt_solve(fac, X)
    for r in range(ydd0.shape[0]):
        for col in range(m):
            J[r, col] = 0.0
    for col in range(m):
        cv0 = 0.0
        cv1 = 0.0
        ct0 = 0.0
        ct1 = 0.0
        for i in range(node):
            dw = Tc * X[col, 5 * i + 4]
            s1 = math.sin(th1[i])
            c1 = math.cos(th1[i])
            cv0 += -h * s1 * dw
            cv1 += h * c1 * dw
            ct0 += -h * c1 * w1[i] * (Tc * dw)
            ct1 += -h * s1 * w1[i] * (Tc * dw)
        J[0, col] = (cv0 + ct0) / Tc
        J[1, col] = (cv1 + ct1) / Tc
        if angle:
            J[2, col] = (Tc * X[col, 5 * (node - 1) + 4]) / Tc


@_jit
def kkt_output_map(fac, consts, grav, Bu, theta, theta_dot, f_ext, l_ext, extra, node, angle, ydd0, J):
    """ydd0 = [C 0] K^-1 [F; gamma], J = [C 0] K^-1 [B; 0] (eq. 12) from the factor fac of K at theta:
    m + 1 right-hand sides; f_ext (N, 2), l_ext and extra (N,) (each may be empty: absent)."""
    N = theta.shape[0]
    m = Bu.shape[1]
    X = np.zeros((1 + m, 5 * N))
    _rhs(np.empty((N, 2)), True, theta, theta_dot, consts, grav, Bu, np.empty(0), f_ext, l_ext, extra, 0,
         extra.shape[0] > 0, X[0])
    for col in range(m):
        for i in range(N):
            X[1 + col, 5 * i + 4] = Bu[i, col]
    kkt_solve(fac, X)
    o = 5 * (node - 1)
    ydd0[0] = X[0, o + 2]
    ydd0[1] = X[0, o + 3]
    if angle:
        ydd0[2] = X[0, o + 4]
    for col in range(m):
        J[0, col] = X[1 + col, o + 2]
        J[1, col] = X[1 + col, o + 3]
        if angle:
            J[2, col] = X[1 + col, o + 4]


# ------------------------------------------------------------------ the planar rod's kernel set (contract)
#: One planar rod in the kernels' packed form (model._KKTStructure.pack): consts (5,) [H, K, B, J, THETA0],
#: node_mass (N,) kg, grav (N, 2) N (gravity force per node), Bu (N, m) the actuator model's link moments per
#: unit input (point moments: unit entries), base (3,) (x0 m, y0 m, theta0 rad).
PlanarRod = namedtuple("PlanarRod", ["consts", "node_mass", "grav", "Bu", "base"])

#: state sizes per link: q = theta (1), v = theta_dot (1); node coordinates d = 2; factor row NF
PLANAR_DIM = 2


@_jit_internal
def planar_work_size(rod, m):
    """Length of the work array planar_step / planar_output_map need (N links, m inputs)."""
    N = rod.node_mass.shape[0]
    return max(ROS2_WORK * N, EULER_WORK * N, sensitivity_work_size(N, m))


@_jit_noref
def planar_geometry(rod, q, fac):
    """The state's geometry cache in fac (sin, cos of every theta): read by positions, velocities, step."""
    _trig(q, fac)


@_jit_noref
def planar_positions(rod, fac, out):
    """Node positions (N+1, 2) from the geometry cache (eq. 6)."""
    node_positions_sc(fac, rod.consts, rod.base[0], rod.base[1], out)


@_jit_noref
def planar_velocities(rod, fac, v, out):
    """Node velocities (N+1, 2) from the geometry cache and the link rates v."""
    node_velocities_sc(fac, v, rod.consts, out)


@_jit_noref
def planar_step(rod, method, fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2):
    """One step of the integrator (method 0 ros2, c = gamma h; 1 euler) into q1, v1: 0 or the solver's info.

    mode: what fac already holds at q (0 nothing, 1 the geometry cache, 2 the step's whole factor); the
    factor of the step's implicit matrix is left in fac. f_ext (N, 3) load rows (node force fx, fy, N; the
    link's moment, N m) or (0, 3) for none. Branches: planar_ros2/euler_step (for a token: kernels.rods)."""
    if method == 0:
        return planar_ros2_step(rod, method, fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2)
    return planar_euler_step(rod, method, fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2)


@_jit_noref
def planar_ros2_step(rod, method, fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2):
    """planar_step with method 0 (ros2); method is not read. No l_ext: the link moments are f_ext's column 2."""
    return abs(ros2_advance_mode(fac, mode, rod.consts, rod.node_mass, rod.grav, rod.Bu, q, v, h, c, u, f_ext,
                                 work[:0], q1, v1, work, fac2))


@_jit_noref
def planar_euler_step(rod, method, fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2):
    """planar_step with method 1 (euler); method and c are not read."""
    return euler_advance_mode(fac, mode, rod.consts, rod.node_mass, rod.grav, rod.Bu, q, v, h, u, f_ext,
                              work[:0], q1, v1, work)


@_jit_noref
def planar_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work):
    """ydd0, J of eq. (12) for the output (position of node, + the angle of link node if angle).

    consistent: of the step (q, v) -> (q1, v1) that planar_step just took with u = 0 (fac: its factor),
    y_dot_{n+1} = y_dot_n + h (ydd0 + J u); else of the instantaneous KKT system at q (fac is
    refactored). Returns 0 or the factorization's info. Branches: planar_kkt/ros2/euler_output_map."""
    if not consistent:
        return planar_kkt_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work)
    if method == 0:
        return planar_ros2_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work)
    return planar_euler_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work)


@_jit_internal
def planar_kkt_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work):
    """planar_output_map of the instantaneous KKT system at q (not consistent); method, consistent not read."""
    info = kkt_factor(q, rod.consts, rod.node_mass, 0.0, fac)
    if info == 0:
        kkt_output_map(fac, rod.consts, rod.grav, rod.Bu, q, v, np.empty((0, 2)), np.empty(0), np.empty(0), node,
                       angle, ydd0, J)
    return info


@_jit_noref
def planar_ros2_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work):
    """planar_output_map of the ros2 step just taken (consistent, method 0); method, consistent not read."""
    ros2_output_sensitivity_w(fac, rod.consts, rod.node_mass, rod.Bu, q, v, q1, v1, h, c, node, angle, ydd0, J, work)
    return 0


@_jit_noref
def planar_euler_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work):
    """planar_output_map of the euler step just taken (consistent, method 1); method, consistent not read."""
    euler_output_map(fac, rod.consts, rod.Bu, q, v, q1, v1, h, node, angle, ydd0, J)
    return 0
