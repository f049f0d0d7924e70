"""Compiled (numba) kernels of the rod's numerical core; pure arrays in, arrays out.

The reference path of ``rodrun.model`` / ``rodrun.integrate`` is numpy + LAPACK
(``dgbtrf``/``dgbtrs``); on the paper's rod (N = 20, 5N = 100 unknowns,
half-bandwidth 5) almost all of its time is per-call overhead on tiny arrays.
These kernels do the same arithmetic in the same order (so results agree to
round-off) in one call each:

- ``assemble_factor``: banded KKT matrix of eq. (11) (+ the implicit
  theta-theta term) and its LU factorization with partial pivoting, a port of
  LAPACK's unblocked ``dgbtf2`` (which is what ``dgbtrf`` runs for KL = 5);
- ``gbtrf`` / ``gbtrs``: the factorization and the matching solve (``dgbtrs``,
  no transpose) of any band, for several right-hand sides;
- ``kkt_rhs``, ``mass_times``, ``stiffness_times``, ``node_positions``,
  ``node_velocities``: the O(N) vector operations of ``rodrun.model``;
- ``ros2_advance``, ``ros2_output_map``, ``euler_advance``: one whole
  integrator step (or the step's output map) after the step's factorization.

Band storage: LAPACK keeps entry (r, c) at ``ab[KL + KU + r - c, c]`` of a
Fortran-ordered (2 KL + KU + 1, n) array. The kernels use its transpose
``abT`` (n, 2 KL + KU + 1), C-ordered: the same memory, so ``abT.T`` *is* the
LAPACK array and factors move freely between the two paths. Pivots are
0-based int32, as ``scipy.linalg.lapack.dgbtrf`` returns them.

Absent optional inputs (u, f_ext, l_ext, theta_extra) are passed as empty
arrays so every kernel has a single signature (float64, C-contiguous): numba
compiles each once, and ``cache=True`` keeps the machine code on disk.

``ENABLED`` is False when numba cannot be imported or the environment sets
``RODRUN_NO_JIT=1``; callers then take the reference path. Tests flip it to
compare the two paths.
"""

from __future__ import annotations

import math
import os

import numpy as np

try:
    if os.environ.get("RODRUN_NO_JIT", "").strip() not in ("", "0"):
        raise ImportError("RODRUN_NO_JIT is set")
    from numba import njit as _njit

    ENABLED = True
except ImportError:  # pragma: no cover - exercised with RODRUN_NO_JIT=1
    _njit = None
    ENABLED = False


def _jit(fn):
    """njit(cache=True) when numba is available; plain Python otherwise (never called then)."""
    return _njit(cache=True, nogil=True)(fn) if _njit is not None else fn


KL = KU = 5
KV = KL + KU  # band row of the diagonal
LDAB = 2 * KL + KU + 1

# packed per-rod scalars (model._KKTStructure.consts)
H, K, B, J, THETA0 = range(5)

# "absent" optional inputs (inside kernels: np.empty(0), since a global array would be typed read-only)
EMPTY1 = np.empty(0)
EMPTY2 = np.empty((0, 2))


# ------------------------------------------------------------------ band LU (dgbtf2 / dgbtrs)
@_jit
def gbtrf(abT, piv):
    """LU with partial pivoting of the band in abT (n, LDAB), in place (LAPACK dgbtf2, KL = KU = 5).

    piv (n,) int32 receives 0-based row interchanges. Returns LAPACK's info:
    0, or j + 1 for the first exactly zero pivot U[j, j].
    """
    n = abT.shape[0]
    info = 0
    # fill-in rows of columns KU+1 .. KV-1 start empty (the rest is cleared column by column below)
    for j in range(KU + 1, min(KV, n)):
        for i in range(KV - j, KL):
            abT[j, i] = 0.0
    ju = 0
    for j in range(n):
        if j + KV < n:
            for i in range(KL):
                abT[j + KV, i] = 0.0
        km = min(KL, n - 1 - j)
        jp = 0
        amax = abs(abT[j, KV])
        for i in range(1, km + 1):
            a = abs(abT[j, KV + i])
            if a > amax:
                amax = a
                jp = i
        piv[j] = j + jp
        if abT[j, KV + jp] != 0.0:
            ju = max(ju, min(j + KU + jp, n - 1))
            if jp != 0:
                for c in range(j, ju + 1):  # swap rows j and j + jp in columns j..ju
                    r1 = KV + j - c
                    t = abT[c, r1 + jp]
                    abT[c, r1 + jp] = abT[c, r1]
                    abT[c, r1] = t
            if km == KL:  # interior columns: constant trip counts, which LLVM unrolls
                rp = 1.0 / abT[j, KV]
                for i in range(1, KL + 1):
                    abT[j, KV + i] *= rp
                for c in range(j + 1, ju + 1):  # rank-1 update of the trailing band
                    r1 = KV + j - c
                    f = abT[c, r1]
                    if f != 0.0:
                        for i in range(1, KL + 1):
                            abT[c, r1 + i] -= abT[j, KV + i] * f
            elif km > 0:
                rp = 1.0 / abT[j, KV]
                for i in range(1, km + 1):
                    abT[j, KV + i] *= rp
                for c in range(j + 1, ju + 1):
                    r1 = KV + j - c
                    f = abT[c, r1]
                    if f != 0.0:
                        for i in range(1, km + 1):
                            abT[c, r1 + i] -= abT[j, KV + i] * f
        elif info == 0:
            info = j + 1
    return info


@_jit
def _gbtrs_vec(abT, piv, x):
    """Solve A x = b in place for one right-hand side x (n,) from the factors of gbtrf (dgbtrs 'N')."""
    n = abT.shape[0]
    for j in range(n - 1):  # L: interchanges and unit lower multipliers
        lm = min(KL, n - 1 - j)
        p = piv[j]
        if p != j:
            t = x[p]
            x[p] = x[j]
            x[j] = t
        xj = x[j]
        if xj != 0.0:
            if lm == KL:  # constant trip count in the interior (unrolled)
                for i in range(1, KL + 1):
                    x[j + i] -= abT[j, KV + i] * xj
            else:
                for i in range(1, lm + 1):
                    x[j + i] -= abT[j, KV + i] * xj
    for j in range(n - 1, -1, -1):  # U: upper band of width KL + KU (dtbsv)
        if x[j] != 0.0:
            x[j] /= abT[j, KV]
            t = x[j]
            if j >= KV:
                for i in range(1, KV + 1):
                    x[j - i] -= t * abT[j, KV - i]
            else:
                for i in range(j - 1, -1, -1):
                    x[i] -= t * abT[j, KV + i - j]


gbtrs_vec = _gbtrs_vec


@_jit
def gbtrs(abT, piv, X):
    """Solve in place for the right-hand sides in the rows of X (k, n)."""
    for r in range(X.shape[0]):
        _gbtrs_vec(abT, piv, X[r])


# ------------------------------------------------------------------ KKT matrix of eq. (11)
@_jit
def _assemble(abT, theta, consts, node_mass, w):
    """Band of the interleaved KKT matrix (+ w Kt on theta-theta) into abT, all other entries zero."""
    N = theta.shape[0]
    h, Jr = consts[H], consts[J]
    abT[:, :] = 0.0
    for j in range(N):
        lx, ly, px, py, th = 5 * j, 5 * j + 1, 5 * j + 2, 5 * j + 3, 5 * j + 4
        # A[r, c] lives at abT[c, KV + r - c]
        abT[px, KV + lx - px] = -1.0  # d phi_i / d p_i = -I
        abT[lx, KV + px - lx] = -1.0
        abT[py, KV + ly - py] = -1.0
        abT[ly, KV + py - ly] = -1.0
        if j > 0:  # d phi_i / d p_{i-1} = +I
            qx, qy = px - 5, py - 5
            abT[qx, KV + lx - qx] = 1.0
            abT[lx, KV + qx - lx] = 1.0
            abT[qy, KV + ly - qy] = 1.0
            abT[ly, KV + qy - ly] = 1.0
        abT[px, KV] = node_mass[j]
        abT[py, KV] = node_mass[j]
        hs = h * math.sin(theta[j])
        hc = h * math.cos(theta[j])
        abT[th, KV + lx - th] = -hs  # (lambda_i, theta_i) = h (-sin, cos), both triangles
        abT[lx, KV + th - lx] = -hs
        abT[th, KV + ly - th] = hc
        abT[ly, KV + th - ly] = hc
        if w != 0.0:
            abT[th, KV] = Jr + w * (1.0 if j == N - 1 else 2.0)
            if j < N - 1:
                abT[th + 5, KV - 5] = -w  # (theta_i, theta_{i+1})
                abT[th, KV + 5] = -w  # (theta_{i+1}, theta_i)
        else:
            abT[th, KV] = Jr


assemble = _assemble


@_jit
def assemble_factor(abT, piv, theta, consts, node_mass, w):
    """Assemble the KKT band at theta with implicit weight w and factor it; returns gbtrf's info."""
    _assemble(abT, theta, consts, node_mass, w)
    return gbtrf(abT, piv)


# ------------------------------------------------------------------ vectors of eqs. (6)-(11)
@_jit
def _kkt_rhs(theta, theta_dot, consts, grav, act, u, f_ext, l_ext, extra, out):
    """Right-hand side of eq. (11), interleaved (5N,), into out; same operation order as the reference."""
    N = theta.shape[0]
    h, k, b = consts[H], consts[K], consts[B]
    for j in range(N):
        w2 = h * theta_dot[j] * theta_dot[j]
        out[5 * j] = w2 * math.cos(theta[j])
        out[5 * j + 1] = w2 * math.sin(theta[j])
        if f_ext.shape[0] > 0:
            out[5 * j + 2] = grav[j, 0] + f_ext[j, 0]
            out[5 * j + 3] = grav[j, 1] + f_ext[j, 1]
        else:
            out[5 * j + 2] = grav[j, 0]
            out[5 * j + 3] = grav[j, 1]
    # joint moments k d + b d_dot with d_i = theta_i - theta_{i-1} (theta_0 and its rate from the base)
    prev = k * (theta[0] - consts[THETA0]) + b * theta_dot[0]
    for j in range(N):
        if j < N - 1:
            nxt = k * (theta[j + 1] - theta[j]) + b * (theta_dot[j + 1] - theta_dot[j])
        else:
            nxt = 0.0  # free tip (eq. 8)
        out[5 * j + 4] = nxt - prev
        prev = nxt
    for col in range(u.shape[0]):
        out[5 * act[col] + 4] += u[col]
    if l_ext.shape[0] > 0:
        for j in range(N):
            out[5 * j + 4] += l_ext[j]
    if extra.shape[0] > 0:
        for j in range(N):
            out[5 * j + 4] += extra[j]


kkt_rhs = _kkt_rhs


@_jit
def _mass_times(theta, V, consts, node_mass, out):
    """out (N, k) = T^T M T V, by the two cumulative sums of the reference."""
    N, ncol = V.shape
    h, Jr = consts[H], consts[J]
    mx = np.empty(N)
    my = np.empty(N)
    for col in range(ncol):
        ax = 0.0
        ay = 0.0
        for i in range(N):  # node velocities from link rates, then momenta
            ax += math.sin(theta[i]) * V[i, col]
            ay += math.cos(theta[i]) * V[i, col]
            mx[i] = node_mass[i] * (-h * ax)
            my[i] = node_mass[i] * (h * ay)
        rx = 0.0
        ry = 0.0
        for i in range(N - 1, -1, -1):  # link i collects the momentum of nodes >= i
            rx += mx[i]
            ry += my[i]
            out[i, col] = h * (-math.sin(theta[i]) * rx + math.cos(theta[i]) * ry) + Jr * V[i, col]


mass_times = _mass_times


@_jit
def _stiffness_times(X, coeff, out):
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


stiffness_times = _stiffness_times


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


# ------------------------------------------------------------------ fused integrator steps
@_jit
def _solve_theta(abT, piv, Bth, out):
    """out (N, k) = theta rows of K^-1 [0; Bth] for Bth (N, k) on the theta rows only."""
    N, ncol = Bth.shape
    x = np.empty(5 * N)
    for col in range(ncol):
        x[:] = 0.0
        for i in range(N):
            x[5 * i + 4] = Bth[i, col]
        _gbtrs_vec(abT, piv, x)
        for i in range(N):
            out[i, col] = x[5 * i + 4]


@_jit
def ros2_advance(lu, piv, consts, node_mass, grav, act, theta, theta_dot, dt, c, u, f_ext, l_ext,
                 th_out, w_out):
    """One ROS2 step (integrate._Ros2Step._stages + advance) from the W factors (lu, piv).

    Writes the next state into th_out, w_out (N,); returns the info of the stage-2
    factorization (0 when regular). The call graph stays one level deep: numba
    re-optimizes every callee inside each caller, so nesting would multiply compile time.
    """
    N = theta.shape[0]
    ck = c * consts[K]
    # stage 1: (M + cD + c^2K) k1w = M a_n - c K w_n; the augmented KKT solve gives it directly
    st = np.empty((N, 1))
    _stiffness_times(theta_dot.reshape((N, 1)), ck, st)
    extra = np.empty(N)
    for i in range(N):
        extra[i] = -st[i, 0]
    z = np.empty(5 * N)
    _kkt_rhs(theta, theta_dot, consts, grav, act, u, f_ext, l_ext, extra, z)
    _gbtrs_vec(lu, piv, z)
    k1t = np.empty(N)
    k1w = np.empty(N)
    th_s = np.empty(N)
    w_s = np.empty(N)
    for i in range(N):
        k1w[i] = z[5 * i + 4]
        k1t[i] = theta_dot[i] + c * k1w[i]
        th_s[i] = theta[i] + dt * k1t[i]
        w_s[i] = theta_dot[i] + dt * k1w[i]
    # stage 2: F at y_n + dt k1 exactly (new factorization, no implicit term), then the same W-solve
    abT2 = np.empty((5 * N, LDAB))
    piv2 = np.empty(5 * N, np.int32)
    _assemble(abT2, th_s, consts, node_mass, 0.0)
    info = gbtrf(abT2, piv2)
    if info != 0:
        return info
    _kkt_rhs(th_s, w_s, consts, grav, act, u, f_ext, l_ext, np.empty(0), z)
    _gbtrs_vec(abT2, piv2, z)
    rt = np.empty((N, 1))
    rw = np.empty((N, 1))
    for i in range(N):
        rt[i, 0] = w_s[i] - 2.0 * k1t[i]
        rw[i, 0] = z[5 * i + 4] - 2.0 * k1w[i]
    mrw = np.empty((N, 1))
    _mass_times(theta, rw, consts, node_mass, mrw)
    _stiffness_times(rt, ck, st)
    z[:] = 0.0
    for i in range(N):
        z[5 * i + 4] = mrw[i, 0] - st[i, 0]
    _gbtrs_vec(lu, piv, z)  # solve_theta
    for i in range(N):
        k2w = z[5 * i + 4]
        k2t = rt[i, 0] + c * k2w
        th_out[i] = theta[i] + dt * (1.5 * k1t[i] + 0.5 * k2t)
        w_out[i] = theta_dot[i] + dt * (1.5 * k1w[i] + 0.5 * k2w)
    return 0


@_jit
def _output_velocity(theta, theta_dot, h, node, with_angle, out):
    """OutputMap.velocity: velocity of node `node` (1-based), then theta_dot of link `node` if with_angle."""
    ax = 0.0
    ay = 0.0
    for i in range(node):
        ax += math.sin(theta[i]) * theta_dot[i]
        ay += math.cos(theta[i]) * theta_dot[i]
    out[0] = -h * ax
    out[1] = h * ay
    if with_angle:
        out[2] = theta_dot[node - 1]


@_jit
def ros2_output_sensitivity(lu, piv, consts, node_mass, act, theta, theta_dot, th1, w1, dt, c, node, with_angle,
                            ydd0, Jy):
    """The rest of integrate._Ros2Step.output_map after the free step (theta, theta_dot) -> (th1, w1).

    ydd0 (m,) = (y_dot(th1, w1) - y_dot(theta, theta_dot)) / dt; Jy (m, m_act) from the step's
    sensitivity to u (stage-2 geometry frozen at the step start), for an
    OutputMap(node, with_angle).
    """
    N = theta.shape[0]
    m = act.shape[0]
    h, k, b = consts[H], consts[K], consts[B]
    my = ydd0.shape[0]
    v1 = np.empty(my)
    v0 = np.empty(my)
    _output_velocity(th1, w1, h, node, with_angle, v1)
    _output_velocity(theta, theta_dot, h, node, with_angle, v0)
    for r in range(my):
        ydd0[r] = (v1[r] - v0[r]) / dt
    Bm = np.zeros((N, m))
    for col in range(m):
        Bm[act[col], col] = 1.0
    K1w = np.empty((N, m))
    _solve_theta(lu, piv, Bm, K1w)
    K1t = np.empty((N, m))
    Ts = np.empty((N, m))
    Ws = np.empty((N, m))
    Rt = np.empty((N, m))
    for i in range(N):
        for col in range(m):
            K1t[i, col] = c * K1w[i, col]
            Ts[i, col] = dt * K1t[i, col]
            Ws[i, col] = dt * K1w[i, col]
            Rt[i, col] = Ws[i, col] - 2.0 * K1t[i, col]
    sT = np.empty((N, m))
    sW = np.empty((N, m))
    mK = np.empty((N, m))
    sR = np.empty((N, m))
    _stiffness_times(Ts, k, sT)
    _stiffness_times(Ws, b, sW)
    _mass_times(theta, K1w, consts, node_mass, mK)
    _stiffness_times(Rt, c * k, sR)
    MRw = np.empty((N, m))
    for i in range(N):
        for col in range(m):
            MRw[i, col] = (Bm[i, col] - sT[i, col] - sW[i, col] - 2.0 * mK[i, col]) - sR[i, col]
    K2w = np.empty((N, m))
    _solve_theta(lu, piv, MRw, K2w)
    # (Cv dw + Ct dth) / dt with the output's velocity Jacobians at the step's end
    Jy[:, :] = 0.0
    for i in range(node):
        s1 = math.sin(th1[i])
        c1 = math.cos(th1[i])
        for col in range(m):
            K2t = Rt[i, col] + c * K2w[i, col]
            dth = dt * (1.5 * K1t[i, col] + 0.5 * K2t)
            dw = dt * (1.5 * K1w[i, col] + 0.5 * K2w[i, col])
            Jy[0, col] += -h * s1 * dw + -h * c1 * w1[i] * dth
            Jy[1, col] += h * c1 * dw + -h * s1 * w1[i] * dth
            if with_angle and i == node - 1:
                Jy[2, col] += dw
    for r in range(my):
        for col in range(m):
            Jy[r, col] /= dt


@_jit
def euler_advance(lu, piv, consts, grav, act, theta, theta_dot, dt, u, f_ext, l_ext, extra, th_out, w_out):
    """One linearly-implicit Euler step (integrate._EulerStep.advance) into th_out, w_out (N,)."""
    N = theta.shape[0]
    z = np.empty(5 * N)
    _kkt_rhs(theta, theta_dot, consts, grav, act, u, f_ext, l_ext, extra, z)
    _gbtrs_vec(lu, piv, z)
    for i in range(N):
        w_out[i] = theta_dot[i] + dt * z[5 * i + 4]
        th_out[i] = theta[i] + dt * w_out[i]
