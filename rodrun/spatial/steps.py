"""Compiled integrator steps of the spatial rod: the planar ROS2 and linearly-implicit Euler lifted to SO(3).

State: unit quaternions q (N, 4) and body angular velocities om (N, 3). The stiff linear part is
the joints' operator of rodrun.spatial.kernels at the step start: damping C = G^T (D/h) G and
stiffness K_W = G^T (K/h) G (G: link rates -> relative angular velocities in the outboard frame),
frozen over the step with the reduced mass M_eff (a W-method: ROS2 keeps its order 2 for any W).

ROS2 (Verwer et al. 1999, gamma = 1 + 1/sqrt 2, c = gamma dt), as rodrun.kernels.ros2_advance_mode
with the angle updates replaced by the group update q <- q exp(increment) (Munthe-Kaas: no dexp^-1
correction is needed at order 2):

    stage 1: (M + cC + c^2 K_W) k1w = M a_n - c K_W om_n,  k1t = om_n + c k1w
    stage 2: q_s = q_n exp(dt k1t), om_s = om_n + dt k1w, a_s = accelerations(q_s, om_s),
             (M + cC + c^2 K_W) k2w = M (a_s - 2 k1w) - c K_W (om_s - 2 k1t),
             k2t = om_s - 2 k1t + c k2w
    q_{n+1} = q_n exp(dt (3/2 k1t + 1/2 k2t)),  om_{n+1} = om_n + dt (3/2 k1w + 1/2 k2w).

In a plane (every rotation about one fixed axis) the rotations commute and this is the planar
arithmetic. Euler: (M + dt C + dt^2 K_W) a = F_n - dt K_W om_n, om_{n+1} = om_n + dt a,
q_{n+1} = q_n exp(dt om_{n+1}). Quaternions are renormalized after each update.

``ros2_advance_mode`` / ``euler_advance_mode`` take what the factor array already holds at q (the
rod-kernel contract's modes, rodrun.kernels.spatial): 0 nothing, 1 the geometry, 2 the stage-1
factorization (the same bits as mode 0).
"""

from __future__ import annotations

import math

import numpy as np

from ..kernels import _jit, _jit_internal
from . import kernels as _k
from .kernels import DD, H, KD, NF

ROS2_WORK = 30  # work per link (float64) of ros2_advance
EULER_WORK = 12


@_jit_internal
def _group_update(q, inc, io, scale, out):
    """out[j] = q[j] exp(scale inc[io + 3 j : io + 3 j + 3]), renormalized."""
    for j in range(q.shape[0]):
        e0, e1, e2, e3 = _k._qexp(scale * inc[io + 3 * j], scale * inc[io + 3 * j + 1], scale * inc[io + 3 * j + 2])
        a0, a1, a2, a3 = _k._qmul(q[j, 0], q[j, 1], q[j, 2], q[j, 3], e0, e1, e2, e3)
        n = 1.0 / math.sqrt(a0 * a0 + a1 * a1 + a2 * a2 + a3 * a3)
        out[j, 0] = a0 * n
        out[j, 1] = a1 * n
        out[j, 2] = a2 * n
        out[j, 3] = a3 * n


@_jit
def ros2_advance(fac, fac2, consts, node_mass, grav, act, axes, qb, q, om, dt, c, u, f_ext, l_ext,
                 q_out, om_out, work):
    """One ROS2 step (module docstring) into q_out (N, 4), om_out (N, 3) (distinct from q, om).

    fac, fac2 (N, NF): the step-start factor of M + cC + c^2 K_W and stage 2's (work);
    work: (ROS2_WORK N,). Returns 0, or -(j + 1) / (j + 1) for a singular stage-1 / stage-2 pivot.
    f_ext: dead world node forces (N, 3), or (N, 6) with dead world link moments in columns 3:6
    (rodrun.spatial.kernels._rhs), or empty; l_ext (N, 3) dead world link moments or empty.
    """
    return ros2_advance_mode(fac, fac2, 0, consts, node_mass, grav, act, axes, qb, q, om, dt, c, u, f_ext, l_ext,
                             q_out, om_out, work)


@_jit_internal
def ros2_advance_mode(fac, fac2, mode, consts, node_mass, grav, act, axes, qb, q, om, dt, c, u, f_ext, l_ext,
                      q_out, om_out, work):
    """ros2_advance with what fac already holds at q: mode 0 nothing, 1 the geometry (R, R_rel, phi),
    2 the whole factor of M + cC + c^2 K_W (the same c). Same arithmetic in every mode."""
    N = q.shape[0]
    h = consts[H]
    k1, k2, k3 = consts[KD], consts[KD + 1], consts[KD + 2]
    w1 = c * consts[DD] + c * c * k1
    w2 = c * consts[DD + 1] + c * c * k2
    w3 = c * consts[DD + 2] + c * c * k3
    z = work  # [0, 9N)
    K1T, K1W, ST, RT, RW, MRW, MW = 9 * N, 12 * N, 15 * N, 18 * N, 21 * N, 24 * N, 27 * N
    omf = om.reshape(3 * N)
    if mode == 0:
        _k.geometry(q, qb, fac)
    _k._joint_flat(fac, -c * k1, -c * k2, -c * k3, omf, 0, work, ST, False)
    _k._rhs(fac, om, consts, grav, act, axes, u, f_ext, l_ext, work, ST, True, z)
    if mode == 2:  # the elimination of _factor's loop, from the stored rows: the same operations
        _k._solve_w(fac, h, z, 0)
    else:
        info = _k._factor(fac, consts, node_mass, w1, w2, w3, z)
        if info != 0:
            return -info
        _k._sweep_out_w(fac, h, z, 0)
    for j in range(N):
        for a in range(3):
            k1w = z[9 * j + 6 + a]
            work[K1W + 3 * j + a] = k1w
            work[K1T + 3 * j + a] = om[j, a] + c * k1w
            om_out[j, a] = om[j, a] + dt * k1w
    _group_update(q, work, K1T, dt, q_out)
    # stage 2: accelerations at the stage state (new factorization, no implicit term)
    _k.geometry(q_out, qb, fac2)
    _k._rhs(fac2, om_out, consts, grav, act, axes, u, f_ext, l_ext, work, 0, False, z)
    info = _k._factor(fac2, consts, node_mass, 0.0, 0.0, 0.0, z)
    if info != 0:
        return info
    _k._sweep_out_w(fac2, h, z, 0)
    for j in range(N):
        for a in range(3):
            work[RT + 3 * j + a] = om_out[j, a] - 2.0 * work[K1T + 3 * j + a]
            work[RW + 3 * j + a] = z[9 * j + 6 + a] - 2.0 * work[K1W + 3 * j + a]
    _k._mass_flat(fac, consts, node_mass, work, RW, work, MRW, MW)
    _k._joint_flat(fac, c * k1, c * k2, c * k3, work, RT, work, ST, False)
    for j in range(N):  # [0; M rw - c K_W rt]: zero forces (the constraint rows are not read: _solve_w_rows)
        for a in range(3):
            z[9 * j + 3 + a] = 0.0
            z[9 * j + 6 + a] = work[MRW + 3 * j + a] - work[ST + 3 * j + a]
    _k._solve_w_rows(fac, h, z, 0, 1, 9 * N, _k.NO_ACT)
    for j in range(N):
        for a in range(3):
            k2w = z[9 * j + 6 + a]
            k2t = work[RT + 3 * j + a] + c * k2w
            work[MRW + 3 * j + a] = 1.5 * work[K1T + 3 * j + a] + 0.5 * k2t  # the increment / dt
            om_out[j, a] = om[j, a] + dt * (1.5 * work[K1W + 3 * j + a] + 0.5 * k2w)
    _group_update(q, work, MRW, dt, q_out)
    return 0


@_jit
def euler_advance(fac, consts, node_mass, grav, act, axes, qb, q, om, dt, u, f_ext, l_ext, q_out, om_out, work):
    """One linearly-implicit Euler step into q_out, om_out; work (EULER_WORK N,). Returns 0 or j + 1."""
    return euler_advance_mode(fac, 0, consts, node_mass, grav, act, axes, qb, q, om, dt, u, f_ext, l_ext, q_out,
                              om_out, work)


@_jit_internal
def euler_advance_mode(fac, mode, consts, node_mass, grav, act, axes, qb, q, om, dt, u, f_ext, l_ext, q_out,
                       om_out, work):
    """euler_advance with what fac already holds at q (the modes of ros2_advance_mode; 2: the factor
    of M + dt C + dt^2 K_W)."""
    N = q.shape[0]
    h = consts[H]
    k1, k2, k3 = consts[KD], consts[KD + 1], consts[KD + 2]
    z = work
    ST = 9 * N
    if mode == 0:
        _k.geometry(q, qb, fac)
    _k._joint_flat(fac, -dt * k1, -dt * k2, -dt * k3, om.reshape(3 * N), 0, work, ST, False)
    _k._rhs(fac, om, consts, grav, act, axes, u, f_ext, l_ext, work, ST, True, z)
    if mode == 2:
        _k._solve_w(fac, h, z, 0)
    else:
        info = _k._factor(fac, consts, node_mass, dt * consts[DD] + dt * dt * k1,
                          dt * consts[DD + 1] + dt * dt * k2, dt * consts[DD + 2] + dt * dt * k3, z)
        if info != 0:
            return info
        _k._sweep_out_w(fac, h, z, 0)
    for j in range(N):
        for a in range(3):
            v = om[j, a] + dt * z[9 * j + 6 + a]
            om_out[j, a] = v
            work[ST + 3 * j + a] = v
    _group_update(q, work, ST, dt, q_out)
    return 0


@_jit
def run(method, consts, node_mass, grav, act, axes, qb, q0, om0, dt, c, substeps, u, f_ext, l_ext, qs, oms):
    """A whole fixed-step loop: rows 1.. of qs (S+1, N, 4), oms (S+1, N, 3) after `substeps` steps each.

    method 0: ROS2 (c = gamma dt), 1: Euler. Returns 0 or the step's info.
    """
    N = q0.shape[0]
    fac = np.empty((N, NF))
    fac2 = np.empty((N, NF))
    work = np.empty(ROS2_WORK * N)
    q = q0.copy()
    om = om0.copy()
    q1 = np.empty((N, 4))
    om1 = np.empty((N, 3))
    qs[0] = q
    oms[0] = om
    for n in range(1, qs.shape[0]):
        for _ in range(substeps):
            if method == 0:
                info = ros2_advance(fac, fac2, consts, node_mass, grav, act, axes, qb, q, om, dt, c, u, f_ext, l_ext,
                                    q1, om1, work)
            else:
                info = euler_advance(fac, consts, node_mass, grav, act, axes, qb, q, om, dt, u, f_ext, l_ext, q1, om1,
                                     work)
            if info != 0:
                return info
            q, q1 = q1, q
            om, om1 = om1, om
        qs[n] = q
        oms[n] = om
    return 0
