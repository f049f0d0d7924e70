"""Compiled kernels of the spatial (3D) discrete Kirchhoff rod (issue 19): arrays in, arrays out.

The model (pinned by the issue). Links i = 1..N (0-based j = i - 1 here) of length h, orientation
R_j (unit quaternion q_j = (w, x, y, z), body -> world; material frame d1, d2, d3 = columns of
R_j, d3 the tangent), body angular velocity Omega_j (components in the link's own frame). Nodes
p_0 (clamped) and p_{j+1} = p_j + h d3_j. Masses m_j at nodes 1..N (rhoA h, half at the tip);
rotary inertia of link j about its inboard node Jd = diag(rhoI h, rhoI h, rhoJ h) (material frame).

Joint j joins link j-1 (the clamped base frame R_b for j = 0) to link j. With
R_rel = R_{j-1}^T R_j and phi = log(R_rel) (rotation vector; its components are the same in the
frames of both links, since R_rel phi = phi), the elastic energy is V_j = (1/2h) phi^T K phi,
K = diag(EI1, EI2, GJ) acting on those components. A body-frame variation R -> R exp(delta)
changes phi by J_r^{-1}(phi) delta_j - J_l^{-1}(phi) delta_{j-1}, so the moments (gradients) are

    on link j-1 (its frame):  + m,            m = J_r^{-1}(phi) K phi / h
    on link j   (its frame):  - R_rel^T m     (= -J_l^{-1}(phi) K phi / h: equal and opposite in the world)

with J_r^{-1}(phi) v = v + phi x v / 2 + beta(|phi|) phi x (phi x v),
beta(t) = 1/t^2 - (1 + cos t) / (2 t sin t). For an isotropic K this is K phi / h exactly.
Damping: (1/h) D w_rel, D = diag(BI, BI, BJ), w_rel = Omega_j - R_rel^T Omega_{j-1} the relative
angular velocity in the frame of the outboard link j (a ball joint's child frame): -D w_rel / h on
link j, + R_rel D w_rel / h on link j-1.

KKT system (eqs. 5-11 in 3D). Unknowns and rows interleaved per link j as
``[lambda_j (3), pdd_j (3), Omega_dot_j (3)]`` at 9 j .. 9 j + 8:

    constraint  pdd_{j-1} - pdd_j + A_j Omega_dot_j                   = rc_j
    momentum    m_j pdd_j - lambda_j + lambda_{j+1}                   = rf_j
    moment      A_j^T lambda_j + (Jd + Dg_j) Omega_dot_j
                + E_{j-1}^T Omega_dot_{j-1} + E_j Omega_dot_{j+1}      = rt_j

A_j = h [-d2, d1, 0] (d3' = A_j Omega / h), rc_j = -h R_j (Omega x (Omega x e3)), rf_j the node
force (gravity, dead loads), rt_j the body moment (joints, -Omega x Jd Omega, follower and dead
moments). The implicit term of the integrators, G^T W G summed over joints with G: (Omega_{j-1},
Omega_j) -> w_rel and W = diag(w1, w2, w3) (c D + c^2 K, per unit length), gives the diagonal blocks
Dg_j = W + R_rel,j+1 W R_rel,j+1^T (no second term at the tip) and E_{j-1} = -R_rel,j W.

The O(N) solve: the planar recursion (rodrun.kernels) with 3x3 blocks. Eliminating from the tip,
the outboard chain adds [[P, Q], [Q^T, S]] on (pdd_j, Omega_dot_j); with Mp = m_j I + P,
V = Mp A + Q and Sigma = Jd + Dg + S + A^T V + Q^T A (symmetric positive definite: the pivot block of
the SPD reduced matrix), block j's solve is

    Sigma w = rt + A^T rf + V^T (rc - p_{j-1}) - E_{j-1}^T w_{j-1},  p = A w - (rc - p_{j-1}),
    lambda = Mp p + Q w - rf

and it hands inward P = Mp - V Sigma^-1 V^T, Q = -V Sigma^-1 E^T, S = -E Sigma^-1 E^T
(E = E_{j-1}). Sigma is inverted by its LDL^T factors: a non-positive pivot (or NaN) is reported
as singular; no pivoting.

Factor storage ``fac`` (N, NF) float64, one row per link (column offsets below, 3x3 blocks
row-major). ``geometry`` fills the R, RREL, PHI columns from the quaternions; the rhs and the
factorization read them. Absent optional inputs are empty arrays; no bounds checks (the wrappers in
rodrun.spatial.model pass arrays of the right shapes). Compiled with rodrun.kernels' njit settings
(``RODRUN_NO_JIT=1``: plain Python).
"""

from __future__ import annotations

import math

import numpy as np

from ..kernels import _jit, _jit_inline

# packed per-rod scalars (model.SpatialRod.consts): h; K / h (3); D / h (3); Jd (3)
H = 0
KD = 1  # EI1/h, EI2/h, GJ/h
DD = 4  # BI/h, BI/h, BJ/h
JD = 7  # rhoI h, rhoI h, rhoJ h
NCONST = 10

# factor row columns
R = 0  # R_j (9)
RREL = 9  # R_{j-1}^T R_j (9); j = 0: the base joint's
MP = 18
VV = 27
QQ = 36
SI = 45  # Sigma^-1 (9)
WW = 54  # implicit weights w1, w2, w3
PHI = 57  # log(R_rel) (3)
NF = 60

EMPTY1 = np.empty(0)
EMPTY2 = np.empty((0, 3))
NO_ACT = np.empty(0, dtype=np.int64)  # _solve_w_rows: no column known to have a single nonzero block


# ------------------------------------------------------------------ quaternions
@_jit_inline
def _qmul(a0, a1, a2, a3, b0, b1, b2, b3):
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


@_jit_inline
def _qmat_into(w, x, y, z, out, j, o):
    """Rotation matrix of the unit quaternion (w, x, y, z), row-major into out[j, o:o+9]."""
    out[j, o + 0] = 1.0 - 2.0 * (y * y + z * z)
    out[j, o + 1] = 2.0 * (x * y - w * z)
    out[j, o + 2] = 2.0 * (x * z + w * y)
    out[j, o + 3] = 2.0 * (x * y + w * z)
    out[j, o + 4] = 1.0 - 2.0 * (x * x + z * z)
    out[j, o + 5] = 2.0 * (y * z - w * x)
    out[j, o + 6] = 2.0 * (x * z - w * y)
    out[j, o + 7] = 2.0 * (y * z + w * x)
    out[j, o + 8] = 1.0 - 2.0 * (x * x + y * y)


@_jit_inline
def _qlog(w, x, y, z):
    """Rotation vector of the unit quaternion (w, x, y, z), angle th in [0, pi]: f (x, y, z), f = th / s,
    s = |(x, y, z)| = sin(th/2), th = 2 atan2(s, w).

    Below s = 1/4 (th < 0.505: every joint and step rotation of the shipped tasks) no libm call: with
    tau = s / (1 + w) = tan(th/4) (|q| = 1) <= 0.1271, th = 4 atan(tau) and f = 4 / (1 + w) atan(tau) / tau,
    atan(tau) / tau = sum_k (-tau^2)^k / (2k + 1) through k = 8 (truncation < tau^18 / 19 < 4e-18). Agrees
    with the atan2 form to round-off (tests/test_spatial_arithmetic.py: within a few ulp of numpy's
    arctan2 on [0, 0.505])."""
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s2 = x * x + y * y + z * z
    if s2 < 0.0625:
        d = 1.0 / (1.0 + w)
        u = s2 * d * d
        f = 4.0 * d * (1.0 - u * (1.0 / 3.0 - u * (1.0 / 5.0 - u * (1.0 / 7.0 - u * (1.0 / 9.0 - u * (
            1.0 / 11.0 - u * (1.0 / 13.0 - u * (1.0 / 15.0 - u * (1.0 / 17.0)))))))))
    else:
        s = math.sqrt(s2)
        f = 2.0 * math.atan2(s, w) / s
    return f * x, f * y, f * z


@_jit_inline
def _qexp(vx, vy, vz):
    """Unit quaternion of the rotation vector v. Below |v| = 0.01 (a step's rotation: dt |Omega|) the
    series of cos(t/2) and sin(t/2)/t (next terms t^6/46080, t^6/645120 < 3e-17): no libm calls."""
    t2 = vx * vx + vy * vy + vz * vz
    if t2 < 1e-4:
        c = 1.0 - t2 * (1.0 / 8.0 - t2 / 384.0)
        sf = 0.5 - t2 * (1.0 / 48.0 - t2 / 3840.0)
    else:
        t = math.sqrt(t2)
        c = math.cos(0.5 * t)
        sf = math.sin(0.5 * t) / t
    return c, sf * vx, sf * vy, sf * vz


@_jit
def geometry(q, qb, fac):
    """R_j, R_rel,j = R_{j-1}^T R_j (R_{-1}: the base frame qb) and phi_j = log(R_rel,j) into fac."""
    pw, px, py, pz = qb[0], qb[1], qb[2], qb[3]
    for j in range(q.shape[0]):
        w, x, y, z = q[j, 0], q[j, 1], q[j, 2], q[j, 3]
        _qmat_into(w, x, y, z, fac, j, R)
        r0, r1, r2, r3 = _qmul(pw, -px, -py, -pz, w, x, y, z)
        if r0 < 0.0:
            r0, r1, r2, r3 = -r0, -r1, -r2, -r3
        _qmat_into(r0, r1, r2, r3, fac, j, RREL)
        f0, f1, f2 = _qlog(r0, r1, r2, r3)
        fac[j, PHI] = f0
        fac[j, PHI + 1] = f1
        fac[j, PHI + 2] = f2
        pw, px, py, pz = w, x, y, z


@_jit_inline
def _beta(t2):
    """beta(t) = 1/t^2 - (1 + cos t) / (2 t sin t) of J_r^{-1} at t^2 = t2. Below t = 1/2 its series
    beta = sum_{n >= 1} |B_2n| t^(2n - 2) / (2n)! (B_2n Bernoulli numbers: cot's series) through t^14
    (next term 8.6e-15 t^16 < 1.4e-19, 1.6e-18 relative): no sqrt, sin, cos there (the shipped circle's
    joints reach 0.22 rad). beta enters the joint moment only as beta phi x (phi x K phi), t^2 / 12 of it."""
    if t2 < 0.25:
        return 1.0 / 12.0 + t2 * (1.0 / 720.0 + t2 * (1.0 / 30240.0 + t2 * (1.0 / 1209600.0 + t2 * (
            1.0 / 47900160.0 + t2 * (691.0 / 1307674368000.0 + t2 * (1.0 / 74724249600.0 + t2 * (
                3617.0 / 10670622842880000.0)))))))
    t = math.sqrt(t2)
    return 1.0 / t2 - (1.0 + math.cos(t)) / (2.0 * t * math.sin(t))


# ------------------------------------------------------------------ right-hand side
@_jit
def _rhs(fac, om, consts, grav, act, axes, u, f_ext, l_ext, extra, eo, use_extra, out):
    """Interleaved right-hand side of the KKT system (module docstring), (9N,), from fac's geometry.

    f_ext: dead world node forces (N, 3), or (N, 6) with dead world link moments in columns 3:6 (the
    rod-kernel contract's load rows), or empty; l_ext: dead world link moments (N, 3) or empty (both
    given: their sum). extra: an extra body moment extra[eo + 3 j + a] when use_extra (an offset
    into a work array).
    """
    N = om.shape[0]
    h = consts[H]
    has_l = l_ext.shape[0] > 0
    has_fl = f_ext.shape[0] > 0 and f_ext.shape[1] == 6
    k1, k2, k3 = consts[KD], consts[KD + 1], consts[KD + 2]
    b1, b2, b3 = consts[DD], consts[DD + 1], consts[DD + 2]
    J1, J2, J3 = consts[JD], consts[JD + 1], consts[JD + 2]
    for j in range(N):
        o = 9 * j
        w1, w2, w3 = om[j, 0], om[j, 1], om[j, 2]
        # rc = h [(w1^2 + w2^2) d3 - w3 (w1 d1 + w2 d2)]
        c3 = h * (w1 * w1 + w2 * w2)
        c1 = -h * w3 * w1
        c2 = -h * w3 * w2
        for a in range(3):
            out[o + a] = c1 * fac[j, R + 3 * a] + c2 * fac[j, R + 3 * a + 1] + c3 * fac[j, R + 3 * a + 2]
        if f_ext.shape[0] > 0:
            for a in range(3):
                out[o + 3 + a] = grav[j, a] + f_ext[j, a]
        else:
            for a in range(3):
                out[o + 3 + a] = grav[j, a]
        # -Omega x (Jd Omega)
        L1, L2, L3 = J1 * w1, J2 * w2, J3 * w3
        out[o + 6] = -(w2 * L3 - w3 * L2)
        out[o + 7] = -(w3 * L1 - w1 * L3)
        out[o + 8] = -(w1 * L2 - w2 * L1)
        if has_l or has_fl:  # dead world moments to the body frame: R^T l
            if has_l and has_fl:
                l0, l1, l2 = l_ext[j, 0] + f_ext[j, 3], l_ext[j, 1] + f_ext[j, 4], l_ext[j, 2] + f_ext[j, 5]
            elif has_l:
                l0, l1, l2 = l_ext[j, 0], l_ext[j, 1], l_ext[j, 2]
            else:
                l0, l1, l2 = f_ext[j, 3], f_ext[j, 4], f_ext[j, 5]
            for a in range(3):
                out[o + 6 + a] += fac[j, R + a] * l0 + fac[j, R + 3 + a] * l1 + fac[j, R + 6 + a] * l2
        if use_extra:
            for a in range(3):
                out[o + 6 + a] += extra[eo + 3 * j + a]
    for j in range(N):  # joint j: link j-1 (base for j = 0) to link j
        o = 9 * j
        p1, p2, p3 = fac[j, PHI], fac[j, PHI + 1], fac[j, PHI + 2]
        g1, g2, g3 = k1 * p1, k2 * p2, k3 * p3  # K phi / h
        be = _beta(p1 * p1 + p2 * p2 + p3 * p3)
        x1 = p2 * g3 - p3 * g2  # phi x K phi
        x2 = p3 * g1 - p1 * g3
        x3 = p1 * g2 - p2 * g1
        y1 = p2 * x3 - p3 * x2  # phi x (phi x K phi)
        y2 = p3 * x1 - p1 * x3
        y3 = p1 * x2 - p2 * x1
        m1 = g1 + 0.5 * x1 + be * y1  # J_r^{-1} K phi / h, frame of link j-1
        m2 = g2 + 0.5 * x2 + be * y2
        m3 = g3 + 0.5 * x3 + be * y3
        # relative angular velocity in link j's frame: Omega_j - R_rel^T Omega_{j-1}
        v1, v2, v3 = om[j, 0], om[j, 1], om[j, 2]
        if j > 0:
            u1, u2, u3 = om[j - 1, 0], om[j - 1, 1], om[j - 1, 2]
            v1 -= fac[j, RREL + 0] * u1 + fac[j, RREL + 3] * u2 + fac[j, RREL + 6] * u3
            v2 -= fac[j, RREL + 1] * u1 + fac[j, RREL + 4] * u2 + fac[j, RREL + 7] * u3
            v3 -= fac[j, RREL + 2] * u1 + fac[j, RREL + 5] * u2 + fac[j, RREL + 8] * u3
        d1, d2, d3 = b1 * v1, b2 * v2, b3 * v3
        # on link j: -R_rel^T m - D w_rel / h
        for a in range(3):
            out[o + 6 + a] -= (fac[j, RREL + a] * m1 + fac[j, RREL + 3 + a] * m2 + fac[j, RREL + 6 + a] * m3)
        out[o + 6] -= d1
        out[o + 7] -= d2
        out[o + 8] -= d3
        if j > 0:  # on link j-1: m + R_rel D w_rel / h
            op = o - 9
            for a in range(3):
                out[op + 6 + a] += (m1 if a == 0 else (m2 if a == 1 else m3)) + (
                    fac[j, RREL + 3 * a] * d1 + fac[j, RREL + 3 * a + 1] * d2 + fac[j, RREL + 3 * a + 2] * d3)
    for col in range(u.shape[0]):
        o = 9 * act[col] + 6
        for a in range(3):
            out[o + a] += u[col] * axes[col, a]


@_jit
def kkt_rhs(q, qb, om, consts, grav, act, axes, u, f_ext, l_ext, extra, fac, out):
    """geometry + right-hand side (9N,) into out; extra (N, 3) body moments, or empty."""
    geometry(q, qb, fac)
    _rhs(fac, om, consts, grav, act, axes, u, f_ext, l_ext, extra.reshape(extra.size), 0,
         extra.shape[0] > 0, out)


# ------------------------------------------------------------------ O(N) solve
@_jit_inline
def _eliminate(fac, j, h, x, o, rc):
    """Tip-to-base step for block j > 0 at offset o = 9 j: block j-1's rows minus block j's solution.

    rc False: the right-hand side has no constraint rows (zero in every block; the elimination never writes
    them), so V^T rc and Mp rc are skipped: structurally zero terms, the same values (up to the sign of an
    exact zero)."""
    r0 = x[o + 6] + (-h * fac[j, R + 1]) * x[o + 3] + (-h * fac[j, R + 4]) * x[o + 4] + (-h * fac[j, R + 7]) * x[o + 5]
    r1 = x[o + 7] + h * fac[j, R + 0] * x[o + 3] + h * fac[j, R + 3] * x[o + 4] + h * fac[j, R + 6] * x[o + 5]
    r2 = x[o + 8]
    if rc:
        for b in range(3):  # + V^T rc
            t = fac[j, VV + b] * x[o] + fac[j, VV + 3 + b] * x[o + 1] + fac[j, VV + 6 + b] * x[o + 2]
            if b == 0:
                r0 += t
            elif b == 1:
                r1 += t
            else:
                r2 += t
    y0 = fac[j, SI + 0] * r0 + fac[j, SI + 1] * r1 + fac[j, SI + 2] * r2
    y1 = fac[j, SI + 3] * r0 + fac[j, SI + 4] * r1 + fac[j, SI + 5] * r2
    y2 = fac[j, SI + 6] * r0 + fac[j, SI + 7] * r1 + fac[j, SI + 8] * r2
    for a in range(3):  # rf_{j-1} -= V y - Mp rc - rf
        if rc:
            x[o - 6 + a] -= (fac[j, VV + 3 * a] * y0 + fac[j, VV + 3 * a + 1] * y1 + fac[j, VV + 3 * a + 2] * y2
                             - (fac[j, MP + 3 * a] * x[o] + fac[j, MP + 3 * a + 1] * x[o + 1]
                                + fac[j, MP + 3 * a + 2] * x[o + 2]) - x[o + 3 + a])
        else:
            x[o - 6 + a] -= (fac[j, VV + 3 * a] * y0 + fac[j, VV + 3 * a + 1] * y1 + fac[j, VV + 3 * a + 2] * y2
                             - x[o + 3 + a])
    z0 = fac[j, WW] * y0  # rt_{j-1} -= E y = -R_rel W y
    z1 = fac[j, WW + 1] * y1
    z2 = fac[j, WW + 2] * y2
    for a in range(3):
        x[o - 3 + a] += fac[j, RREL + 3 * a] * z0 + fac[j, RREL + 3 * a + 1] * z1 + fac[j, RREL + 3 * a + 2] * z2


@_jit
def _factor(fac, consts, node_mass, w1, w2, w3, x):
    """Tip-to-base elimination from fac's geometry with implicit weights W = diag(w1, w2, w3).

    When x (9N,) is not empty, its tip-to-base sweep is done in the same loop. Returns 0, or
    j + 1 for the first Sigma_j that is not positive definite (or NaN). Scalar locals throughout
    (no 3x3 arrays: a third of the time), symmetric blocks (P, S, Sigma) computed once per pair.
    """
    N = fac.shape[0]
    h = consts[H]
    solve = x.shape[0] > 0
    implicit = w1 != 0.0 or w2 != 0.0 or w3 != 0.0
    J1 = consts[JD] + w1
    J2 = consts[JD + 1] + w2
    J3 = consts[JD + 2] + w3
    # the outboard chain's Schur complement on (pdd_j, Omega_dot_j): P, S symmetric, Q full
    p00 = p01 = p02 = p11 = p12 = p22 = 0.0
    q00 = q01 = q02 = q10 = q11 = q12 = q20 = q21 = q22 = 0.0
    s00 = s01 = s02 = s11 = s12 = s22 = 0.0
    for j in range(N - 1, -1, -1):
        mj = node_mass[j]
        # A = h [-d2, d1, 0]
        a00 = -h * fac[j, R + 1]
        a10 = -h * fac[j, R + 4]
        a20 = -h * fac[j, R + 7]
        a01 = h * fac[j, R + 0]
        a11 = h * fac[j, R + 3]
        a21 = h * fac[j, R + 6]
        m00 = p00 + mj
        m01 = p01
        m02 = p02
        m11 = p11 + mj
        m12 = p12
        m22 = p22 + mj
        # V = Mp A + Q (A's third column is zero)
        v00 = m00 * a00 + m01 * a10 + m02 * a20 + q00
        v10 = m01 * a00 + m11 * a10 + m12 * a20 + q10
        v20 = m02 * a00 + m12 * a10 + m22 * a20 + q20
        v01 = m00 * a01 + m01 * a11 + m02 * a21 + q01
        v11 = m01 * a01 + m11 * a11 + m12 * a21 + q11
        v21 = m02 * a01 + m12 * a11 + m22 * a21 + q21
        v02, v12, v22 = q02, q12, q22
        # Sigma = S + A^T V + Q^T A + Jd + W (+ R_rel,j+1 W R_rel,j+1^T)
        g00 = s00 + (a00 * v00 + a10 * v10 + a20 * v20) + (q00 * a00 + q10 * a10 + q20 * a20) + J1
        g01 = s01 + (a00 * v01 + a10 * v11 + a20 * v21) + (q00 * a01 + q10 * a11 + q20 * a21)
        g02 = s02 + (a00 * v02 + a10 * v12 + a20 * v22)
        g11 = s11 + (a01 * v01 + a11 * v11 + a21 * v21) + (q01 * a01 + q11 * a11 + q21 * a21) + J2
        g12 = s12 + (a01 * v02 + a11 * v12 + a21 * v22)
        g22 = s22 + J3
        if implicit and j < N - 1:
            n = j + 1
            r00, r01, r02 = fac[n, RREL + 0], fac[n, RREL + 1], fac[n, RREL + 2]
            r10, r11, r12 = fac[n, RREL + 3], fac[n, RREL + 4], fac[n, RREL + 5]
            r20, r21, r22 = fac[n, RREL + 6], fac[n, RREL + 7], fac[n, RREL + 8]
            g00 += r00 * w1 * r00 + r01 * w2 * r01 + r02 * w3 * r02
            g01 += r00 * w1 * r10 + r01 * w2 * r11 + r02 * w3 * r12
            g02 += r00 * w1 * r20 + r01 * w2 * r21 + r02 * w3 * r22
            g11 += r10 * w1 * r10 + r11 * w2 * r11 + r12 * w3 * r12
            g12 += r10 * w1 * r20 + r11 * w2 * r21 + r12 * w3 * r22
            g22 += r20 * w1 * r20 + r21 * w2 * r21 + r22 * w3 * r22
        # LDL^T (the pivots d0, d1, d2 are Cholesky's squared: the same positivity test, no square roots), then
        # the inverse L^-T D^-1 L^-1
        if not g00 > 0.0:
            return j + 1
        i0 = 1.0 / g00
        l10 = g01 * i0
        l20 = g02 * i0
        d1 = g11 - l10 * g01
        if not d1 > 0.0:
            return j + 1
        i1 = 1.0 / d1
        e12 = g12 - l20 * g01  # l21 d1
        l21 = e12 * i1
        d2 = g22 - l20 * g02 - l21 * e12
        if not d2 > 0.0:
            return j + 1
        i2 = 1.0 / d2
        n20 = l10 * l21 - l20  # L^-1 = [[1, 0, 0], [-l10, 1, 0], [n20, -l21, 1]]
        si02 = n20 * i2
        si12 = -l21 * i2
        si22 = i2
        si01 = -l10 * i1 + n20 * si12
        si11 = i1 - l21 * si12
        si00 = i0 + l10 * l10 * i1 + n20 * si02
        fac[j, MP + 0], fac[j, MP + 1], fac[j, MP + 2] = m00, m01, m02
        fac[j, MP + 3], fac[j, MP + 4], fac[j, MP + 5] = m01, m11, m12
        fac[j, MP + 6], fac[j, MP + 7], fac[j, MP + 8] = m02, m12, m22
        fac[j, VV + 0], fac[j, VV + 1], fac[j, VV + 2] = v00, v01, v02
        fac[j, VV + 3], fac[j, VV + 4], fac[j, VV + 5] = v10, v11, v12
        fac[j, VV + 6], fac[j, VV + 7], fac[j, VV + 8] = v20, v21, v22
        fac[j, QQ + 0], fac[j, QQ + 1], fac[j, QQ + 2] = q00, q01, q02
        fac[j, QQ + 3], fac[j, QQ + 4], fac[j, QQ + 5] = q10, q11, q12
        fac[j, QQ + 6], fac[j, QQ + 7], fac[j, QQ + 8] = q20, q21, q22
        fac[j, SI + 0], fac[j, SI + 1], fac[j, SI + 2] = si00, si01, si02
        fac[j, SI + 3], fac[j, SI + 4], fac[j, SI + 5] = si01, si11, si12
        fac[j, SI + 6], fac[j, SI + 7], fac[j, SI + 8] = si02, si12, si22
        fac[j, WW], fac[j, WW + 1], fac[j, WW + 2] = w1, w2, w3
        if j > 0:
            # Y = Sigma^-1 V^T (Y[a, b] = sum_c Si[a, c] V[b, c]); P = Mp - V Y (symmetric)
            y00 = si00 * v00 + si01 * v01 + si02 * v02
            y01 = si00 * v10 + si01 * v11 + si02 * v12
            y02 = si00 * v20 + si01 * v21 + si02 * v22
            y10 = si01 * v00 + si11 * v01 + si12 * v02
            y11 = si01 * v10 + si11 * v11 + si12 * v12
            y12 = si01 * v20 + si11 * v21 + si12 * v22
            y20 = si02 * v00 + si12 * v01 + si22 * v02
            y21 = si02 * v10 + si12 * v11 + si22 * v12
            y22 = si02 * v20 + si12 * v21 + si22 * v22
            p00 = m00 - (v00 * y00 + v01 * y10 + v02 * y20)
            p01 = m01 - (v00 * y01 + v01 * y11 + v02 * y21)
            p02 = m02 - (v00 * y02 + v01 * y12 + v02 * y22)
            p11 = m11 - (v10 * y01 + v11 * y11 + v12 * y21)
            p12 = m12 - (v10 * y02 + v11 * y12 + v12 * y22)
            p22 = m22 - (v20 * y02 + v21 * y12 + v22 * y22)
            if implicit:
                # E = -R_rel,j W; Z = Sigma^-1 E^T (Z[a, b] = sum_c Si[a, c] E[b, c]); Q = -V Z, S = -E Z
                e00, e01, e02 = -fac[j, RREL + 0] * w1, -fac[j, RREL + 1] * w2, -fac[j, RREL + 2] * w3
                e10, e11, e12 = -fac[j, RREL + 3] * w1, -fac[j, RREL + 4] * w2, -fac[j, RREL + 5] * w3
                e20, e21, e22 = -fac[j, RREL + 6] * w1, -fac[j, RREL + 7] * w2, -fac[j, RREL + 8] * w3
                z00 = si00 * e00 + si01 * e01 + si02 * e02
                z01 = si00 * e10 + si01 * e11 + si02 * e12
                z02 = si00 * e20 + si01 * e21 + si02 * e22
                z10 = si01 * e00 + si11 * e01 + si12 * e02
                z11 = si01 * e10 + si11 * e11 + si12 * e12
                z12 = si01 * e20 + si11 * e21 + si12 * e22
                z20 = si02 * e00 + si12 * e01 + si22 * e02
                z21 = si02 * e10 + si12 * e11 + si22 * e12
                z22 = si02 * e20 + si12 * e21 + si22 * e22
                q00 = -(v00 * z00 + v01 * z10 + v02 * z20)
                q01 = -(v00 * z01 + v01 * z11 + v02 * z21)
                q02 = -(v00 * z02 + v01 * z12 + v02 * z22)
                q10 = -(v10 * z00 + v11 * z10 + v12 * z20)
                q11 = -(v10 * z01 + v11 * z11 + v12 * z21)
                q12 = -(v10 * z02 + v11 * z12 + v12 * z22)
                q20 = -(v20 * z00 + v21 * z10 + v22 * z20)
                q21 = -(v20 * z01 + v21 * z11 + v22 * z21)
                q22 = -(v20 * z02 + v21 * z12 + v22 * z22)
                s00 = -(e00 * z00 + e01 * z10 + e02 * z20)
                s01 = -(e00 * z01 + e01 * z11 + e02 * z21)
                s02 = -(e00 * z02 + e01 * z12 + e02 * z22)
                s11 = -(e10 * z01 + e11 * z11 + e12 * z21)
                s12 = -(e10 * z02 + e11 * z12 + e12 * z22)
                s22 = -(e20 * z02 + e21 * z12 + e22 * z22)
            if solve:
                _eliminate(fac, j, h, x, 9 * j, True)
    return 0


@_jit_inline
def _sweep_block(fac, h, x, o, j, rc, lam):
    """Block j of the base-to-tip sweep at offset o (its right-hand side reduced by the tip-to-base sweep),
    with link j-1's solved p, Omega_dot read from x[o - 6 : o] (p_{-1} = 0, w_{-1} = 0 for j = 0).

    rc False: no constraint rows in the right-hand side (as in _eliminate; x[o : o + 3] is not read);
    lam False: lambda is not wanted (x[o : o + 3] is not written): the steps read Omega_dot alone."""
    if rc:
        if j > 0:
            c0 = x[o] - x[o - 6]
            c1 = x[o + 1] - x[o - 5]
            c2 = x[o + 2] - x[o - 4]
        else:
            c0 = x[o]
            c1 = x[o + 1]
            c2 = x[o + 2]
    elif j > 0:
        c0 = -x[o - 6]
        c1 = -x[o - 5]
        c2 = -x[o - 4]
    else:
        c0 = 0.0
        c1 = 0.0
        c2 = 0.0
    f0, f1, f2 = x[o + 3], x[o + 4], x[o + 5]
    r0 = x[o + 6] + (-h * fac[j, R + 1]) * f0 + (-h * fac[j, R + 4]) * f1 + (-h * fac[j, R + 7]) * f2
    r1 = x[o + 7] + h * fac[j, R + 0] * f0 + h * fac[j, R + 3] * f1 + h * fac[j, R + 6] * f2
    r2 = x[o + 8]
    if rc or j > 0:
        r0 += fac[j, VV + 0] * c0 + fac[j, VV + 3] * c1 + fac[j, VV + 6] * c2
        r1 += fac[j, VV + 1] * c0 + fac[j, VV + 4] * c1 + fac[j, VV + 7] * c2
        r2 += fac[j, VV + 2] * c0 + fac[j, VV + 5] * c1 + fac[j, VV + 8] * c2
    if j > 0:  # - E^T w_{j-1} = W R_rel^T w_{j-1}
        wp0, wp1, wp2 = x[o - 3], x[o - 2], x[o - 1]
        r0 += fac[j, WW] * (fac[j, RREL + 0] * wp0 + fac[j, RREL + 3] * wp1 + fac[j, RREL + 6] * wp2)
        r1 += fac[j, WW + 1] * (fac[j, RREL + 1] * wp0 + fac[j, RREL + 4] * wp1 + fac[j, RREL + 7] * wp2)
        r2 += fac[j, WW + 2] * (fac[j, RREL + 2] * wp0 + fac[j, RREL + 5] * wp1 + fac[j, RREL + 8] * wp2)
    w0 = fac[j, SI + 0] * r0 + fac[j, SI + 1] * r1 + fac[j, SI + 2] * r2
    w1 = fac[j, SI + 3] * r0 + fac[j, SI + 4] * r1 + fac[j, SI + 5] * r2
    w2 = fac[j, SI + 6] * r0 + fac[j, SI + 7] * r1 + fac[j, SI + 8] * r2
    # p = A w - rc'
    p0 = -h * fac[j, R + 1] * w0 + h * fac[j, R + 0] * w1 - c0
    p1 = -h * fac[j, R + 4] * w0 + h * fac[j, R + 3] * w1 - c1
    p2 = -h * fac[j, R + 7] * w0 + h * fac[j, R + 6] * w1 - c2
    if lam:
        for a in range(3):
            x[o + a] = (fac[j, MP + 3 * a] * p0 + fac[j, MP + 3 * a + 1] * p1 + fac[j, MP + 3 * a + 2] * p2
                        + fac[j, QQ + 3 * a] * w0 + fac[j, QQ + 3 * a + 1] * w1 + fac[j, QQ + 3 * a + 2] * w2
                        - x[o + 3 + a])
    x[o + 3] = p0
    x[o + 4] = p1
    x[o + 5] = p2
    x[o + 6] = w0
    x[o + 7] = w1
    x[o + 8] = w2


@_jit
def _sweep_out(fac, h, x, base):
    """Base-to-tip sweep of the right-hand side stored at x[base : base + 9N] (p_{-1} = 0, w_{-1} = 0)."""
    for j in range(fac.shape[0]):
        _sweep_block(fac, h, x, base + 9 * j, j, True, True)


@_jit
def _sweep_out_w(fac, h, x, base):
    """_sweep_out without lambda (x's constraint rows keep the tip-to-base sweep's values): pdd and
    Omega_dot, the same bits."""
    for j in range(fac.shape[0]):
        _sweep_block(fac, h, x, base + 9 * j, j, True, False)


@_jit
def _solve_rows(fac, h, x, base, nr, stride):
    """_solve of nr right-hand sides stored at x[base + r stride] (r < nr), link by link: the same operations
    per right-hand side as _solve (the same bits), the nr dependency chains overlapping in the CPU."""
    N = fac.shape[0]
    for j in range(N - 1, 0, -1):
        for r in range(nr):
            _eliminate(fac, j, h, x, base + r * stride + 9 * j, True)
    for j in range(N):
        for r in range(nr):
            _sweep_block(fac, h, x, base + r * stride + 9 * j, j, True, True)


@_jit
def _solve_w_rows(fac, h, x, base, nr, stride, act):
    """_solve_rows of right-hand sides without constraint rows (force and moment rows only; their constraint
    rows are neither read nor written), for pdd and Omega_dot alone (no lambda): the same values as
    _solve_rows (up to the sign of an exact zero) with the structurally zero work skipped. act: (nr,) the
    link of each right-hand side's only nonzero block (a point moment: the elimination above it is of
    zeros), or empty: any."""
    N = fac.shape[0]
    some = act.shape[0] > 0
    for j in range(N - 1, 0, -1):
        for r in range(nr):
            if some and j > act[r]:
                continue
            _eliminate(fac, j, h, x, base + r * stride + 9 * j, False)
    for j in range(N):
        for r in range(nr):
            _sweep_block(fac, h, x, base + r * stride + 9 * j, j, False, False)


@_jit
def _solve(fac, h, x, base):
    """Solve in place for one interleaved right-hand side at x[base : base + 9N]."""
    for j in range(fac.shape[0] - 1, 0, -1):
        _eliminate(fac, j, h, x, base + 9 * j, True)
    _sweep_out(fac, h, x, base)


@_jit
def _solve_w(fac, h, x, base):
    """_solve for pdd and Omega_dot alone (no lambda: the constraint rows keep the tip-to-base values)."""
    for j in range(fac.shape[0] - 1, 0, -1):
        _eliminate(fac, j, h, x, base + 9 * j, True)
    _sweep_out_w(fac, h, x, base)


@_jit
def kkt_factor(q, qb, consts, node_mass, wdiag, fac):
    """Geometry + factorization at q with implicit weights wdiag (3,) into fac (N, NF); 0 or j + 1."""
    geometry(q, qb, fac)
    return _factor(fac, consts, node_mass, wdiag[0], wdiag[1], wdiag[2], np.empty(0))


@_jit
def kkt_solve(fac, consts, X):
    """Solve in place for the right-hand sides in the rows of X (k, 9N)."""
    flat = X.reshape(X.size)
    for r in range(X.shape[0]):
        _solve(fac, consts[H], flat, r * X.shape[1])


@_jit
def accelerations(q, qb, om, consts, node_mass, grav, act, axes, u, f_ext, l_ext, fac, z):
    """rhs + factorization + solve of the KKT system into z (9N,); returns 0 or the singular link + 1."""
    geometry(q, qb, fac)
    _rhs(fac, om, consts, grav, act, axes, u, f_ext, l_ext, z, 0, False, z)
    info = _factor(fac, consts, node_mass, 0.0, 0.0, 0.0, z)
    if info != 0:
        return info
    _sweep_out(fac, consts[H], z, 0)
    return 0


# ------------------------------------------------------------------ vector operations
@_jit
def _mass_flat(fac, consts, node_mass, x, xo, out, oo, mo):
    """out[oo + 3j + a] = (M_eff x)_j, x (N, 3) flat at x[xo:], from fac's R; x[mo : mo + 3N] is work."""
    N = fac.shape[0]
    h = consts[H]
    v0 = 0.0
    v1 = 0.0
    v2 = 0.0
    for i in range(N):  # node velocities from the link rates, then momenta
        a0, a1 = x[xo + 3 * i], x[xo + 3 * i + 1]
        v0 += h * (-fac[i, R + 1] * a0 + fac[i, R + 0] * a1)
        v1 += h * (-fac[i, R + 4] * a0 + fac[i, R + 3] * a1)
        v2 += h * (-fac[i, R + 7] * a0 + fac[i, R + 6] * a1)
        x[mo + 3 * i] = node_mass[i] * v0
        x[mo + 3 * i + 1] = node_mass[i] * v1
        x[mo + 3 * i + 2] = node_mass[i] * v2
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    for i in range(N - 1, -1, -1):  # link i collects the momentum of the nodes >= i: A_i^T sum
        s0 += x[mo + 3 * i]
        s1 += x[mo + 3 * i + 1]
        s2 += x[mo + 3 * i + 2]
        out[oo + 3 * i] = -h * (fac[i, R + 1] * s0 + fac[i, R + 4] * s1 + fac[i, R + 7] * s2) + consts[JD] * x[xo + 3 * i]
        out[oo + 3 * i + 1] = h * (fac[i, R + 0] * s0 + fac[i, R + 3] * s1 + fac[i, R + 6] * s2) + consts[JD + 1] * x[xo + 3 * i + 1]
        out[oo + 3 * i + 2] = consts[JD + 2] * x[xo + 3 * i + 2]


@_jit
def _joint_flat(fac, g1, g2, g3, x, xo, out, oo, accumulate):
    """out (+)= G^T diag(g) G x (the joints' linear operator at fac's R_rel), x (N, 3) flat at x[xo:]."""
    N = fac.shape[0]
    if not accumulate:
        for i in range(3 * N):
            out[oo + i] = 0.0
    for j in range(N):
        v0, v1, v2 = x[xo + 3 * j], x[xo + 3 * j + 1], x[xo + 3 * j + 2]
        if j > 0:
            u0, u1, u2 = x[xo + 3 * j - 3], x[xo + 3 * j - 2], x[xo + 3 * j - 1]
            v0 -= fac[j, RREL + 0] * u0 + fac[j, RREL + 3] * u1 + fac[j, RREL + 6] * u2
            v1 -= fac[j, RREL + 1] * u0 + fac[j, RREL + 4] * u1 + fac[j, RREL + 7] * u2
            v2 -= fac[j, RREL + 2] * u0 + fac[j, RREL + 5] * u1 + fac[j, RREL + 8] * u2
        y0, y1, y2 = g1 * v0, g2 * v1, g3 * v2
        out[oo + 3 * j] += y0
        out[oo + 3 * j + 1] += y1
        out[oo + 3 * j + 2] += y2
        if j > 0:
            for a in range(3):
                out[oo + 3 * j - 3 + a] -= (fac[j, RREL + 3 * a] * y0 + fac[j, RREL + 3 * a + 1] * y1
                                            + fac[j, RREL + 3 * a + 2] * y2)


@_jit
def mass_times(q, qb, consts, node_mass, X, fac, out):
    """out (k, N, 3) = M_eff(q) X for X (k, N, 3) (reduced mass in body-frame rates)."""
    geometry(q, qb, fac)
    k, N = X.shape[0], X.shape[1]
    xf = X.reshape(X.size)
    of = out.reshape(out.size)
    tmp = np.empty(6 * N)  # [x of one right-hand side, _mass_flat's work]
    for r in range(k):
        for i in range(3 * N):
            tmp[i] = xf[3 * N * r + i]
        _mass_flat(fac, consts, node_mass, tmp, 0, of, 3 * N * r, 3 * N)


@_jit
def joint_times(q, qb, g, X, fac, out):
    """out (k, N, 3) = G^T diag(g) G X (the joints' operator, e.g. the stiffness K / h: g = consts[KD:KD+3])."""
    geometry(q, qb, fac)
    k, N = X.shape[0], X.shape[1]
    xf = X.reshape(X.size)
    of = out.reshape(out.size)
    for r in range(k):
        _joint_flat(fac, g[0], g[1], g[2], xf, 3 * N * r, of, 3 * N * r, False)


@_jit
def node_positions(q, p0, h, out):
    """out (N+1, 3): p_0, p_{j+1} = p_j + h d3_j."""
    out[0, 0], out[0, 1], out[0, 2] = p0[0], p0[1], p0[2]
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    for j in range(q.shape[0]):
        w, x, y, z = q[j, 0], q[j, 1], q[j, 2], q[j, 3]
        a0 += 2.0 * (x * z + w * y)
        a1 += 2.0 * (y * z - w * x)
        a2 += 1.0 - 2.0 * (x * x + y * y)
        out[j + 1, 0] = p0[0] + h * a0
        out[j + 1, 1] = p0[1] + h * a1
        out[j + 1, 2] = p0[2] + h * a2


@_jit
def node_velocities(q, om, h, out):
    """out (N+1, 3): v_0 = 0, v_{j+1} = v_j + h (-w1 d2 + w2 d1) (base at rest)."""
    out[0, 0] = 0.0
    out[0, 1] = 0.0
    out[0, 2] = 0.0
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    for j in range(q.shape[0]):
        w, x, y, z = q[j, 0], q[j, 1], q[j, 2], q[j, 3]
        w1, w2 = om[j, 0], om[j, 1]
        a0 += -w1 * 2.0 * (x * y - w * z) + w2 * (1.0 - 2.0 * (y * y + z * z))
        a1 += -w1 * (1.0 - 2.0 * (x * x + z * z)) + w2 * 2.0 * (x * y + w * z)
        a2 += -w1 * 2.0 * (y * z + w * x) + w2 * 2.0 * (x * z - w * y)
        out[j + 1, 0] = h * a0
        out[j + 1, 1] = h * a1
        out[j + 1, 2] = h * a2
