"""The spatial rod's kernel set of the rod-kernel contract (rodrun.kernels.rods; issues 19 and 21).

The arithmetic of the rod is rodrun.spatial.kernels (geometry, right-hand side, O(N) factor and
solve) and rodrun.spatial.steps (ROS2 and Euler on the group); this module packs a rod into the
contract's record and adds the output map of eq. (12) in 3D.

Contract state: ``q`` (4N,) unit quaternions (w, x, y, z per link, body -> world) and ``v`` (3N,)
body angular velocities, flat (reshaped to (N, 4), (N, 3) inside); nodes 0..N in d = 3 (node 0 the
base); ``fac`` (N, NF = 60) the geometry (R, R_rel, phi) and the O(N) elimination's rows. Loads
``f_ext`` (N, 6) per node/link (``rod_load_width`` = 6): columns 0:3 a dead world force on node
j+1, 3:6 a dead world moment on link j+1; or (0, 6) for none. Inputs ``u`` (m,) are the record's
follower point moments: input k is a body moment about ``axes[k]`` (the link's own frame) on link
``act[k]``, expressed in the link's frame at every evaluation (rodrun.spatial.kernels._rhs).

The output is the position of node ``node`` (1..N): m_y = 3 (no angle component: ``angle`` is
ignored). Its velocity is y_dot = h sum_{j < node} R_j (Omega_j x e3) = h sum (Omega_2 d1 - Omega_1 d2).

Consistent output map (of the step (q, v) -> (q1, v1) just taken with u = 0 and no f_ext, ``fac`` its
factor), y_dot_{n+1} = y_dot_n + h (ydd0 + J u): ydd0 = (y_dot(q1, v1) - y_dot(q, v)) / h, and J the
step's sensitivity to u, the planar formulas (rodrun.kernels.planar ``ros2_output_sensitivity_w``,
``euler_output_map``) lifted with 3x3 blocks:

- ROS2: dk1w = W^-1 [0; B], dk1t = c dk1w; the stage state moves by dq_s = h dk1t (body rotation
  vectors), dOmega_s = h dk1w; stage 2 linearized with the geometry frozen at the step start (the
  W-method's M_eff, C = G^T (D/h) G, K_W = G^T (K/h) G of the factor): M da_s = B - K_W dq_s - C dOmega_s,
  dk2w = W^-1 [0; B - K_W dq_s - C dOmega_s - 2 M dk1w - c K_W (dOmega_s - 2 dk1t)],
  dk2t = dOmega_s - 2 dk1t + c dk2w; the end of the step moves by
  delta = h (3/2 dk1t + 1/2 dk2t) (body rotation of q1), dOmega = h (3/2 dk1w + 1/2 dk2w);
- Euler: dOmega = h W^-1 [0; B], delta = h dOmega;

and J = (sum_{j < node} h [R1_j (dOmega_j x e3) + R1_j (delta_j x (Omega1_j x e3))]) / h with the
output's velocity Jacobians at the step's end (q1, v1). The rotation increment enters through
q1 = q exp(h inc) as the body rotation delta = J_r(h inc) d(h inc) (J_r the right Jacobian of exp,
h inc = log(q^* q1) per link; I in a plane, where the planar update is additive).

Instantaneous (consistent = 0): fac is refactored at q with no implicit term (W = M) and
ydd0 = pdd of the node with u = 0 (gravity and the record's static loads), J = the node's pdd per
unit input (eq. 12 in 3D).

Cost per call: benchmarks/bench_spatial_kernels.py.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from ..spatial.kernels import (
    DD, H, KD, NF, NO_ACT, R, _factor, _joint_flat, _mass_flat, _qlog, _qmat_into, _qmul, _rhs, _solve_rows,
    _solve_w_rows, _sweep_out, geometry,
)
from .tendons import angle_cs as _angle_cs, drive_correction, drive_tensions, drive_work_size, \
    spatial_loads_cs as _spatial_tendon_loads
from ..spatial.steps import EULER_WORK, ROS2_WORK, _group_update, euler_advance_mode, ros2_advance_mode
from ._jit import jit_inline as _jit_inline, jit_internal as _jit_internal

#: One spatial rod in the kernels' packed form (rodrun.spatial.model._Structure): consts (10,) [h, K/h (3),
#: D/h (3), Jd (3)], node_mass (N,) kg, grav (N, 3) N (constant node forces: gravity and static dead
#: forces), act (m,) int64 0-based link of each input, axes (m, 3) its unit body axis (follower moments),
#: qb (4,) the base quaternion, p0 (3,) m the base position, lw (N, 3) N m constant dead world link
#: moments (static loads) or (0, 3).
#: Tendons (issue 20): off, ang (nt, N+1) offset m and angle rad at the routing points (nodes 0..N), first,
#: last (nt,) int64 routing points, and B (nt, N, 6) the loads per newton of each tendon at the current state
#: (world force on node j+1, world moment on link j+1; rewritten by the step and the output map); the inputs
#: u are then the tensions (act, axes empty). Without tendons nt = 0: the inputs are the point moments.
#: cs (nt, N+1, 2): cos and sin of ang (tendons.angle_cs, once); Bq (4N,): the state q that B was computed at
#: (NaN: none yet; the output map and the observer step ask for the columns at the same state: computed once).
#: Displacement drives (issue 20): kt, T0, l0 (nt,) (rodrun.tendons.DisplacementDrive; (0,) for tension
#: inputs) and ln (nt,) the path lengths at Bq (computed with B); the inputs u are then the pulls, m.
SpatialRodK = namedtuple("SpatialRodK", ["consts", "node_mass", "grav", "act", "axes", "qb", "p0", "lw",
                                         "off", "ang", "first", "last", "B", "cs", "Bq", "kt", "T0", "l0", "ln"])

#: node coordinates; load columns per node/link (force 3 + moment 3); factor row length
SPATIAL_DIM = 3
SPATIAL_LOAD_WIDTH = 6
SPATIAL_NF = NF


def _static(name: str, value, N: int) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    try:
        a = np.broadcast_to(a, (N, 3))
    except ValueError:
        raise ValueError(f"{name} must be (N, 3) = ({N}, 3) world vectors, got shape {a.shape}") from None
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return a


def spatial_record(rod, static_f=None, static_l=None, routing=None, drive=None) -> SpatialRodK:
    """The contract record of a SpatialRod (rodrun.spatial.model), with constant static loads folded in:
    static_f (N, 3) dead world node forces on nodes 1..N (added to gravity), static_l (N, 3) dead world
    link moments on links 1..N (applied at every right-hand-side evaluation, stage 2 included).
    routing: a spatial rodrun.tendons.Routing: the tendons are the inputs (tensions, N), else the
    rod's point moments; drive: its rodrun.tendons.DisplacementDrive (the inputs are then pulls, m)."""
    st = rod.structure
    N = int(st.node_mass.shape[0])
    if routing is not None and (not routing.spatial or routing.N != N):
        raise ValueError(f"the routing is for a {'spatial' if routing.spatial else 'planar'} rod of N = "
                         f"{routing.N} links, not this spatial rod of {N}")
    nt = 0 if routing is None else routing.m
    grav = np.array(st.gravity_force, dtype=np.float64)
    if static_f is not None:
        grav = grav + _static("static_f", static_f, N)
    lw = np.empty((0, 3)) if static_l is None else np.array(_static("static_l", static_l, N), dtype=np.float64)
    ang = np.ascontiguousarray(np.empty((0, N + 1)) if routing is None else routing.angles, dtype=np.float64)
    cs = np.empty((nt, N + 1, 2))
    _angle_cs(ang, cs)
    return SpatialRodK(
        consts=np.ascontiguousarray(st.consts, dtype=np.float64),
        node_mass=np.ascontiguousarray(st.node_mass, dtype=np.float64),
        grav=np.ascontiguousarray(grav),
        act=np.ascontiguousarray(st.act if routing is None else np.empty(0), dtype=np.int64),
        axes=np.ascontiguousarray(st.axes if routing is None else np.empty((0, 3)), dtype=np.float64).reshape(-1, 3),
        qb=np.ascontiguousarray(st.qb, dtype=np.float64),
        p0=np.ascontiguousarray(st.p0, dtype=np.float64),
        lw=np.ascontiguousarray(lw),
        off=np.ascontiguousarray(np.empty((0, N + 1)) if routing is None else routing.offsets, dtype=np.float64),
        ang=ang,
        first=np.ascontiguousarray(np.empty(0) if routing is None else routing.first, dtype=np.int64),
        last=np.ascontiguousarray(np.empty(0) if routing is None else routing.last, dtype=np.int64),
        B=np.zeros((nt, N, 6)),
        cs=cs,
        Bq=np.full(4 * N, np.nan),
        **_drive_fields(drive, nt),
    )


def _drive_fields(drive, nt: int) -> dict:
    """The record's kt, T0, l0, ln of a DisplacementDrive of nt tendons (or none: empty)."""
    if drive is None:
        return {"kt": np.empty(0), "T0": np.empty(0), "l0": np.empty(0), "ln": np.zeros(nt)}
    return {name: np.ascontiguousarray(getattr(drive, attr), dtype=np.float64)
            for name, attr in (("kt", "k_t"), ("T0", "T0"), ("l0", "l0"))} | {"ln": np.zeros(nt)}


# ------------------------------------------------------------------ work layout of the output maps
@_jit_internal
def _map_work_size(N, m):
    """The consistent ROS2 map: m KKT vectors (9N) + 5 blocks of m (N, 3) vectors + _mass_flat's 3N."""
    return 9 * N * m + 15 * N * m + 3 * N


@_jit_internal
def _base_work_size(rod, m):
    N = rod.node_mass.shape[0]
    mm = max(m, _n_inputs(rod))
    return max(ROS2_WORK * N, EULER_WORK * N, _map_work_size(N, mm), 9 * N * (mm + 1))


@_jit_internal
def spatial_work_size(rod, m):
    """Length of the work array spatial_step / spatial_output_map need (N links, m inputs; at least the
    record's own inputs, whatever m the caller counts: the map's columns are the record's inputs), and the
    drive's scratch after it (_drive_step)."""
    N = rod.node_mass.shape[0]
    nt = rod.first.shape[0]
    return _base_work_size(rod, m) + 9 * N * nt + 3 * N + nt * nt + 4 * nt + drive_work_size(nt)


# ------------------------------------------------------------------ geometry and nodes
@_jit_internal
def spatial_geometry(rod, q, fac):
    """The state's geometry cache in fac (R, R_rel, phi of every link): read by positions, velocities, step."""
    N = fac.shape[0]
    geometry(q.reshape((N, 4)), rod.qb, fac)


@_jit_internal
def spatial_positions(rod, fac, out):
    """Node positions (N+1, 3) from the geometry cache: p_{j+1} = p_j + h d3_j (rodrun.spatial.kernels.
    node_positions' arithmetic, with d3 read from R)."""
    h = rod.consts[H]
    p0 = rod.p0
    out[0, 0], out[0, 1], out[0, 2] = p0[0], p0[1], p0[2]
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    for j in range(fac.shape[0]):
        a0 += fac[j, R + 2]
        a1 += fac[j, R + 5]
        a2 += fac[j, R + 8]
        out[j + 1, 0] = p0[0] + h * a0
        out[j + 1, 1] = p0[1] + h * a1
        out[j + 1, 2] = p0[2] + h * a2


@_jit_internal
def spatial_velocities(rod, fac, v, out):
    """Node velocities (N+1, 3) from the geometry cache and the body rates v (3N,), base at rest
    (rodrun.spatial.kernels.node_velocities' arithmetic)."""
    h = rod.consts[H]
    out[0, 0] = 0.0
    out[0, 1] = 0.0
    out[0, 2] = 0.0
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    for j in range(fac.shape[0]):
        w1, w2 = v[3 * j], v[3 * j + 1]
        a0 += -w1 * fac[j, R + 1] + w2 * fac[j, R + 0]
        a1 += -w1 * fac[j, R + 4] + w2 * fac[j, R + 3]
        a2 += -w1 * fac[j, R + 7] + w2 * fac[j, R + 6]
        out[j + 1, 0] = h * a0
        out[j + 1, 1] = h * a1
        out[j + 1, 2] = h * a2


# ------------------------------------------------------------------ the step
@_jit_internal
def spatial_step(rod, method, fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2):
    """One step of the integrator (method 0 ros2, c = gamma h; 1 euler) into q1 (4N,), v1 (3N,): 0 or the
    link of the failing pivot.

    mode: what fac already holds at q (0 nothing, 1 the geometry cache, 2 the step's whole factor: same
    state, same h); the factor of the step's implicit matrix is left in fac. f_ext (N, 6) dead world
    forces and moments, or (0, 6); the record's static moments lw are added to its moments."""
    N = fac.shape[0]
    qm = q.reshape((N, 4))
    om = v.reshape((N, 3))
    qo = q1.reshape((N, 4))
    oo = v1.reshape((N, 3))
    if rod.kt.shape[0] > 0 and u.shape[0] > 0:  # displacement drives
        return _drive_step(rod, method, fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2)
    if rod.first.shape[0] > 0 and u.shape[0] > 0:  # tendons: their loads at q (frozen over the step) join
        T = work[_base_work_size(rod, u.shape[0]):][: u.shape[0]]  # f_ext; no moment inputs (u empty: zero tensions)
        for k in range(u.shape[0]):
            T[k] = 0.0 if u[k] < 0.0 else u[k]  # a tendon never pushes; NaN stays NaN (the divergence check)
        f_ext = _tendon_loads(rod, q, T, f_ext)
        u = u[:0]
    if method == 0:
        info = ros2_advance_mode(fac, fac2, mode, rod.consts, rod.node_mass, rod.grav, rod.act, rod.axes, rod.qb, qm,
                                 om, h, c, u, f_ext, rod.lw, qo, oo, work)
        return abs(info)
    return euler_advance_mode(fac, mode, rod.consts, rod.node_mass, rod.grav, rod.act, rod.axes, rod.qb, qm, om, h,
                              u, f_ext, rod.lw, qo, oo, work)


# ------------------------------------------------------------------ output maps (eq. 12)
@_jit_internal
def _n_inputs(rod):
    """Inputs: the tendons, else the point moments."""
    return rod.first.shape[0] if rod.first.shape[0] > 0 else rod.act.shape[0]


@_jit_inline
def _inputs_into(rod, fac, work, base, N):
    """The m input columns [0; B] as KKT vectors at base + col 9N: follower moments on the moment rows, or
    the tendons' loads per newton (rod.B at fac's state: world forces on the force rows, the world moments
    in the link's frame, R^T m, on the moment rows)."""
    m = _n_inputs(rod)
    for i in range(9 * N * m):
        work[base + i] = 0.0
    if rod.first.shape[0] > 0:
        for col in range(m):
            for j in range(N):
                o = base + col * 9 * N + 9 * j
                for a in range(3):
                    work[o + 3 + a] = rod.B[col, j, a]
                    work[o + 6 + a] = (fac[j, R + a] * rod.B[col, j, 3] + fac[j, R + 3 + a] * rod.B[col, j, 4]
                                       + fac[j, R + 6 + a] * rod.B[col, j, 5])
        return
    for col in range(m):
        o = base + col * 9 * N + 9 * rod.act[col] + 6
        for a in range(3):
            work[o + a] = rod.axes[col, a]


@_jit_internal
def _tendon_columns(rod, q):
    """rod.B at the state q (4N,): each tendon's spacer-disk loads per newton (rodrun.kernels.tendons.
    spatial_loads, linear in the tension), from the node positions and the frames at the routing points
    (the base's at point 0, link j's at point j). Kept when q is the state of the last call (rod.Bq)."""
    N = rod.node_mass.shape[0]
    same = True
    for i in range(4 * N):
        if not q[i] == rod.Bq[i]:  # NaN (none yet, or a NaN state) is never the same
            same = False
            break
    if same:
        return
    h = rod.consts[H]
    pos = np.empty((N + 1, 3))
    fr9 = np.empty((N + 1, 9))  # row-major 3x3 per point (the geometry's rotation formula)
    _qmat_into(rod.qb[0], rod.qb[1], rod.qb[2], rod.qb[3], fr9, 0, 0)
    for a in range(3):
        pos[0, a] = rod.p0[a]
    for j in range(N):
        _qmat_into(q[4 * j], q[4 * j + 1], q[4 * j + 2], q[4 * j + 3], fr9, j + 1, 0)
        for a in range(3):
            pos[j + 1, a] = pos[j, a] + h * fr9[j + 1, 3 * a + 2]
    fr = fr9.reshape((N + 1, 3, 3))
    one = np.ones(1)
    for k in range(rod.first.shape[0]):
        for j in range(N):
            for a in range(6):
                rod.B[k, j, a] = 0.0
        _spatial_tendon_loads(pos, fr, rod.off[k:k + 1], rod.cs[k:k + 1], rod.first[k:k + 1], rod.last[k:k + 1],
                              one, rod.B[k, :, 0:3], rod.B[k, :, 3:6], rod.ln[k:k + 1])
    for i in range(4 * N):
        rod.Bq[i] = q[i]


@_jit_internal
def _tendon_power(rod, fac, k, x, o, st):
    """G_k . x: the power of tendon k's loads per newton (rod.B[k]) under body rates x (3N) read at
    x[o + st j + a] (fac: the geometry at rod.B's state): sum_j F_j . p_dot_{j+1} + M_j . (R_j x_j), the
    node velocities p_dot_{j+1} = p_dot_j + h (x_j2 d1 - x_j1 d2) (spatial_velocities). Minus the rate
    of the tendon's path length: the loads are -dl/dq per newton."""
    hl = rod.consts[H]
    p0 = 0.0
    p1 = 0.0
    p2 = 0.0
    s = 0.0
    for j in range(fac.shape[0]):
        x0, x1, x2 = x[o + st * j], x[o + st * j + 1], x[o + st * j + 2]
        p0 += hl * (-x0 * fac[j, R + 1] + x1 * fac[j, R + 0])
        p1 += hl * (-x0 * fac[j, R + 4] + x1 * fac[j, R + 3])
        p2 += hl * (-x0 * fac[j, R + 7] + x1 * fac[j, R + 6])
        s += rod.B[k, j, 0] * p0 + rod.B[k, j, 1] * p1 + rod.B[k, j, 2] * p2
        for a in range(3):
            s += rod.B[k, j, 3 + a] * (fac[j, R + 3 * a] * x0 + fac[j, R + 3 * a + 1] * x1 + fac[j, R + 3 * a + 2] * x2)
    return s


@_jit_internal
def _drive_step(rod, method, fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2):
    """spatial_step with displacement drives: the tensions T = max(0, T0 + kt (u + l(q) - l0)) at q; the
    Euler step takes the drive's stiffness implicitly like the rod's (rodrun.kernels.tendons.tendon_step
    in 3D: the loads at T_eff = T - h kt G.Omega_n, G.x = _tendon_power, and the rank-nt term
    h^2 G diag(kt) G^T by drive_correction on the Omega rows); ROS2 takes the tensions frozen (the spec
    refuses it)."""
    N = fac.shape[0]
    m = u.shape[0]
    hl = rod.consts[H]
    S = 9 * N
    b = _base_work_size(rod, m)
    Y, OM, GtY = b, b + S * m, b + S * m + 3 * N
    T = work[GtY + m * m : GtY + m * m + m]
    uc = work[GtY + m * m + m : GtY + m * m + 2 * m]
    GtA = work[GtY + m * m + 2 * m : GtY + m * m + 3 * m]
    cc = work[GtY + m * m + 3 * m : GtY + m * m + 4 * m]
    dw = work[GtY + m * m + 4 * m :]
    _tendon_columns(rod, q)
    if mode == 0:
        geometry(q.reshape((N, 4)), rod.qb, fac)
        mode = 1
    drive_tensions(rod.kt, rod.T0, rod.l0, rod.ln, u, T)
    for k in range(m):
        uc[k] = T[k]
        if method == 1 and T[k] > 0.0:
            uc[k] -= h * rod.kt[k] * _tendon_power(rod, fac, k, v, 0, 3)
    fe = _tendon_loads(rod, q, uc, f_ext)
    qm = q.reshape((N, 4))
    om = v.reshape((N, 3))
    qo = q1.reshape((N, 4))
    oo = v1.reshape((N, 3))
    if method == 0:
        return abs(ros2_advance_mode(fac, fac2, mode, rod.consts, rod.node_mass, rod.grav, rod.act, rod.axes, rod.qb,
                                     qm, om, h, c, u[:0], fe, rod.lw, qo, oo, work))
    info = euler_advance_mode(fac, mode, rod.consts, rod.node_mass, rod.grav, rod.act, rod.axes, rod.qb, qm, om, h,
                              u[:0], fe, rod.lw, qo, oo, work)
    if info != 0:
        return info
    for k in range(m):  # G^T a0 from the Omega rows of the step's solution z = work[:9N]
        GtA[k] = _tendon_power(rod, fac, k, work, 6, 9)
    _inputs_into(rod, fac, work, Y, N)  # Y = W^-1 [0; B] (fac: the step's factor and the geometry at q)
    _solve_rows(fac, hl, work, Y, m, S)
    G = work[GtY : GtY + m * m].reshape((m, m))
    for k in range(m):
        for l in range(m):
            G[k, l] = _tendon_power(rod, fac, k, work, Y + l * S + 6, 9)
    if not drive_correction(rod.kt, T, h, GtA, G, cc, dw, np.empty(2 * m, np.int64)):
        return N
    for j in range(N):
        for a in range(3):
            s = work[9 * j + 6 + a]
            for l in range(m):
                s -= work[Y + l * S + 9 * j + 6 + a] * cc[l]
            w1 = om[j, a] + h * s
            oo[j, a] = w1
            work[OM + 3 * j + a] = w1
    _group_update(qm, work, OM, h, qo)
    return 0


@_jit_internal
def spatial_applied(rod, q, u):
    """u (m,) in place: the tensions the tendons see at q (a displacement drive's, N; u stays otherwise)."""
    if rod.kt.shape[0] == 0:
        return
    _tendon_columns(rod, q)
    drive_tensions(rod.kt, rod.T0, rod.l0, rod.ln, u, u)


@_jit_internal
def _tendon_loads(rod, q, u, f_ext):
    """f_ext (N, 6) plus the tendons' loads at q for the tensions u (as given: the callers clamp tension
    inputs at zero), as a new (N, 6) array."""
    N = rod.node_mass.shape[0]
    _tendon_columns(rod, q)
    out = np.zeros((N, 6))
    if f_ext.shape[0] > 0:
        for j in range(N):
            for a in range(6):
                out[j, a] = f_ext[j, a]
    for k in range(rod.first.shape[0]):
        T = u[k]
        for j in range(N):
            for a in range(6):
                out[j, a] += T * rod.B[k, j, a]
    return out


@_jit_inline
def _jr_coefficients(t2):
    """(1 - cos t) / t^2 and (t - sin t) / t^3 of the right Jacobian of exp at |th|^2 = t2 (series below
    t = 0.01: next terms t^6 / 40320, t^6 / 362880, < 3e-17)."""
    if t2 < 1e-4:
        return 0.5 - t2 * (1.0 / 24.0 - t2 / 720.0), 1.0 / 6.0 - t2 * (1.0 / 120.0 - t2 / 5040.0)
    t = math.sqrt(t2)
    return (1.0 - math.cos(t)) / t2, (t - math.sin(t)) / (t2 * t)


@_jit_internal
def _step_output(rod, fac, q, v, q1, v1, h, node, work, DW, DT, m, ydd0, J):
    """ydd0 = (y_dot(q1, v1) - y_dot(q, v)) / h (y_dot(q, v) from fac's R: spatial_velocities' arithmetic;
    y_dot(q1, v1): node_velocities'), J (3, m) from the step-end increments dOmega and s = d(h inc) of each
    input (work[DW + col 3N + 3j + a], work[DT + ...]) with the velocity Jacobians at (q1, v1); the body
    rotation of q1 = q exp(h inc) is delta = J_r(h inc) s."""
    N = fac.shape[0]
    hl = rod.consts[H]
    for r in range(3):
        for col in range(m):
            J[r, col] = 0.0
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    b0 = 0.0
    b1 = 0.0
    b2 = 0.0
    for j in range(node):
        w, x, y, z = q1[4 * j], q1[4 * j + 1], q1[4 * j + 2], q1[4 * j + 3]
        # d1, d2, d3 of R(q1_j) (rodrun.spatial.kernels._qmat_into)
        e00 = 1.0 - 2.0 * (y * y + z * z)
        e01 = 2.0 * (x * y - w * z)
        e02 = 2.0 * (x * z + w * y)
        e10 = 2.0 * (x * y + w * z)
        e11 = 1.0 - 2.0 * (x * x + z * z)
        e12 = 2.0 * (y * z - w * x)
        e20 = 2.0 * (x * z - w * y)
        e21 = 2.0 * (y * z + w * x)
        e22 = 1.0 - 2.0 * (x * x + y * y)
        # the step's rotation of link j, th = log(q_j^* q1_j), and the coefficients of the right Jacobian of
        # exp: J_r(th) x = x - ca th x x + cb th x (th x x)
        r0, r1, r2, r3 = _qmul(q[4 * j], -q[4 * j + 1], -q[4 * j + 2], -q[4 * j + 3], w, x, y, z)
        p1, p2, p3 = _qlog(r0, r1, r2, r3)
        ca, cb = _jr_coefficients(p1 * p1 + p2 * p2 + p3 * p3)
        o1, o2 = v1[3 * j], v1[3 * j + 1]
        a0 += -o1 * e01 + o2 * e00
        a1 += -o1 * e11 + o2 * e10
        a2 += -o1 * e21 + o2 * e20
        u1, u2 = v[3 * j], v[3 * j + 1]
        b0 += -u1 * fac[j, R + 1] + u2 * fac[j, R + 0]
        b1 += -u1 * fac[j, R + 4] + u2 * fac[j, R + 3]
        b2 += -u1 * fac[j, R + 7] + u2 * fac[j, R + 6]
        for col in range(m):
            k = 3 * N * col + 3 * j
            dw1, dw2 = work[DW + k], work[DW + k + 1]
            s1, s2, s3 = work[DT + k], work[DT + k + 1], work[DT + k + 2]
            x1, x2, x3 = p2 * s3 - p3 * s2, p3 * s1 - p1 * s3, p1 * s2 - p2 * s1  # th x s
            t1 = s1 - ca * x1 + cb * (p2 * x3 - p3 * x2)  # delta = J_r(th) s
            t2 = s2 - ca * x2 + cb * (p3 * x1 - p1 * x3)
            t3 = s3 - ca * x3 + cb * (p1 * x2 - p2 * x1)
            # R1 (dOmega x e3) + R1 (delta x (Omega1 x e3)) = (dw2 + t3 o1) d1 + (-dw1 + t3 o2) d2 - (t1 o1 + t2 o2) d3
            c1 = dw2 + t3 * o1
            c2 = -dw1 + t3 * o2
            c3 = -(t1 * o1 + t2 * o2)
            J[0, col] += hl * (c1 * e00 + c2 * e01 + c3 * e02)
            J[1, col] += hl * (c1 * e10 + c2 * e11 + c3 * e12)
            J[2, col] += hl * (c1 * e20 + c2 * e21 + c3 * e22)
    for r in range(3):
        for col in range(m):
            J[r, col] /= h
    ydd0[0] = (hl * a0 - hl * b0) / h
    ydd0[1] = (hl * a1 - hl * b1) / h
    ydd0[2] = (hl * a2 - hl * b2) / h


@_jit_internal
def _ros2_increments(rod, fac, h, c, work, m):
    """The consistent ROS2 map's per-input step-end increments (module docstring) from the step's factor
    fac; returns the offsets (DW, DT) of dOmega and s = d(h inc) in work (m blocks of 3N each).

    The stage-1 increments are all proportional to dk1w (dq_s = h c dk1w, dOmega_s = h dk1w,
    drt = (h - 2c) dk1w), so K_W dq_s + C dOmega_s + c K_W drt is one joints' operator G^T diag(g) G dk1w,
    g = (h c + c (h - 2c)) K/h + h D/h."""
    N = fac.shape[0]
    consts = rod.consts
    hl = consts[H]
    S = 9 * N  # stride of the m KKT vectors at [0, 9 N m)
    nm = 3 * N * m  # m (N, 3) vectors per block, block col at + col 3N
    o = S * m
    K1W, GK, MK, DT, DW = o, o + nm, o + 2 * nm, o + 3 * nm, o + 4 * nm
    MW = o + 5 * nm  # 3N: _mass_flat's work
    ck = h * c + c * (h - 2.0 * c)
    g1 = ck * consts[KD] + h * consts[DD]
    g2 = ck * consts[KD + 1] + h * consts[DD + 1]
    g3 = ck * consts[KD + 2] + h * consts[DD + 2]
    # dk1w = Omega rows of W^-1 [0; B]
    _inputs_into(rod, fac, work, 0, N)
    _solve_w_rows(fac, hl, work, 0, m, S, rod.act)  # no constraint rows; a point moment: one nonzero block
    for col in range(m):
        for j in range(N):
            for a in range(3):
                work[K1W + col * 3 * N + 3 * j + a] = work[col * S + 9 * j + 6 + a]
    for col in range(m):
        co = col * 3 * N
        _joint_flat(fac, g1, g2, g3, work, K1W + co, work, GK + co, False)
        _mass_flat(fac, consts, rod.node_mass, work, K1W + co, work, MK + co, MW)
    # dk2w = Omega rows of W^-1 [0; B - G^T diag(g) G dk1w - 2 M dk1w]
    _inputs_into(rod, fac, work, 0, N)
    for col in range(m):
        for j in range(N):
            for a in range(3):
                q = col * 3 * N + 3 * j + a
                r = col * S + 9 * j + 6 + a
                work[r] = work[r] - work[GK + q] - 2.0 * work[MK + q]
    _solve_w_rows(fac, hl, work, 0, m, S, NO_ACT)
    cm = h - 2.0 * c
    for col in range(m):
        for j in range(N):
            for a in range(3):
                q = col * 3 * N + 3 * j + a
                k1w = work[K1W + q]
                k2w = work[col * S + 9 * j + 6 + a]
                k2t = cm * k1w + c * k2w
                work[DT + q] = h * (1.5 * (c * k1w) + 0.5 * k2t)  # s = d(h inc)
                work[DW + q] = h * (1.5 * k1w + 0.5 * k2w)  # dOmega
    return DW, DT


@_jit_internal
def _euler_increments(rod, fac, h, work, m):
    """The consistent Euler map's step-end increments: dOmega = h W^-1 [0; B], delta = h dOmega."""
    N = fac.shape[0]
    hl = rod.consts[H]
    S = 9 * N
    DW = S * m
    DT = DW + 3 * N * m
    _inputs_into(rod, fac, work, 0, N)
    _solve_w_rows(fac, hl, work, 0, m, S, rod.act)
    for col in range(m):
        for i in range(3 * N):
            q = col * 3 * N + i
            dw = h * work[col * S + 9 * (i // 3) + 6 + i % 3]
            work[DW + q] = dw
            work[DT + q] = h * dw
    return DW, DT


@_jit_internal
def _instantaneous_map(rod, fac, q, v, node, ydd0, J, work):
    """ydd0, J of eq. (12) from the KKT system at (q, v), W = M (fac refactored): 0 or the pivot's link."""
    N = fac.shape[0]
    m = _n_inputs(rod)
    hl = rod.consts[H]
    geometry(q.reshape((N, 4)), rod.qb, fac)
    _rhs(fac, v.reshape((N, 3)), rod.consts, rod.grav, rod.act, rod.axes, np.empty(0), np.empty((0, 3)), rod.lw,
         work, 0, False, work)
    _inputs_into(rod, fac, work, 9 * N, N)
    info = _factor(fac, rod.consts, rod.node_mass, 0.0, 0.0, 0.0, work)
    if info != 0:
        return info
    _sweep_out(fac, hl, work, 0)
    _solve_rows(fac, hl, work, 9 * N, m, 9 * N)
    o = 9 * (node - 1) + 3
    for a in range(3):
        ydd0[a] = work[o + a]
        for col in range(m):
            J[a, col] = work[9 * N * (1 + col) + o + a]
    return 0


@_jit_internal
def spatial_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work):
    """ydd0 (3,), J (3, m) of eq. (12) for the position of node (1..N) (module docstring; angle ignored).

    consistent: of the step (q, v) -> (q1, v1) that spatial_step just took with u = 0 and no loads (fac:
    its factor; fac is not changed); else of the instantaneous KKT system at (q, v) (fac is refactored).
    Returns 0 or the factorization's info."""
    m = _n_inputs(rod)
    if rod.first.shape[0] > 0:  # the tendons' loads per newton at q (the step's start)
        _tendon_columns(rod, q)
    if not consistent:
        return _instantaneous_map(rod, fac, q, v, node, ydd0, J, work)
    if method == 0:
        DW, DT = _ros2_increments(rod, fac, h, c, work, m)
    else:
        DW, DT = _euler_increments(rod, fac, h, work, m)
    _step_output(rod, fac, q, v, q1, v1, h, node, work, DW, DT, m, ydd0, J)
    return 0


@_jit_internal
def spatial_angle(rod, q, v, node):
    """No angle component for the spatial rod's outputs (never called: tip_pose is planar)."""
    return 0.0, 0.0
