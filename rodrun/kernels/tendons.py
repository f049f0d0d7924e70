"""Compiled (numba) kernels of routed tendons and of the bounded input allocation; the tendon-driven planar
rod's kernel set of the rod-kernel contract (``PlanarTendonRod``, rodrun.kernels.rods).

The same pattern as rodrun.kernels (whose ``_jit`` and cache locator these use): one
implementation, arrays in and arrays out, plain Python under ``RODRUN_NO_JIT=1``, no bounds
checks (rodrun.tendons shapes the arguments).

Planar routing (rodrun.tendons builds it). Tendon k runs through routing points j = s_k..e_k
(``first[k]``, ``last[k]``; s_k = 0 is the base). Point j sits at node j, offset off[k, j] (signed,
> 0 on the left) along the normal n_j = (-sin, cos)(phi_j) of link j (phi_0 = theta_0, the base),

    x_j = p_j + off[k, j] n_j,

and the tendon is straight between consecutive points (spacer disks). Segment j (from x_j to x_{j+1})
is d_j = h t_{j+1} + r_{j+1} n_{j+1} - r_j n_j: it depends on phi_j and phi_{j+1} only.
Its path length is l_k = sum_j |d_j|, and a tension T >= 0 loads each point with

    F_j = T (u_j - u_{j-1})        (u_j = d_j / |d_j|; u_{s-1} = u_e = 0),

i.e. F = -T dl/dx: the interior points with the change of direction, the termination with T along the
last segment (toward the base), the first point with T along the first segment (a tendon starting on a
link reaches it inside the backbone, whose length does not change; at the base the load goes to the
ground). On link j the force acts at node j with the moment (r_j n_j) x F_j about it: the rhs's node
forces f_ext and link moments l_ext (rodrun.model.kkt_rhs). The generalized force on the link angles is
Q = -L^T T with L = dl/dtheta (m, N): the same loads by virtual work.

Spatial routing (``spatial_loads``): the same load model for any rod that gives node positions
and material frames, x_j = p_j + r_j (cos a_j d1_j + sin a_j d2_j), loads as world-frame node
forces and moments about the nodes (the spatial rod's parametrization is its own).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from ._jit import jit as _jit, jit_inline as _jit_inline
from .planar import H, THETA0, _solve_theta, planar_output_map, planar_step, planar_work_size


@_jit_inline
def _node_angle(theta, consts, j):
    """phi_j: the angle of link j's frame at node j (the base's theta_0 at node 0)."""
    return consts[THETA0] if j == 0 else theta[j - 1]


@_jit_inline
def _segment(consts, off, k, j, sa, ca, sb, cb):
    """d_j of tendon k (x_{j+1} - x_j) and its length, from sin/cos of phi_j (sa, ca) and phi_{j+1} (sb, cb).

    The loops carry phi_{j+1}'s sin/cos to the next segment: one sin/cos per point."""
    h = consts[H]
    r0 = off[k, j]
    r1 = off[k, j + 1]
    # r1 n_{j+1} - r0 n_j first: exactly zero for a straight stretch of constant offset
    dx = h * cb + (r0 * sa - r1 * sb)
    dy = h * sb + (r1 * cb - r0 * ca)
    return dx, dy, math.sqrt(dx * dx + dy * dy)


@_jit_inline
def _segment_gradient(consts, off, k, j, sa, ca, sb, cb):
    """|d_j| of tendon k and its derivatives by phi_{j+1} and phi_j (dd/dphi_{j+1} = h n_{j+1} - r1 t_{j+1},
    dd/dphi_j = r0 t_j)."""
    dx, dy, ln = _segment(consts, off, k, j, sa, ca, sb, cb)
    ux = dx / ln
    uy = dy / ln
    h = consts[H]
    r0 = off[k, j]
    r1 = off[k, j + 1]
    gb = ux * (-h * sb - r1 * cb) + uy * (h * cb - r1 * sb)
    ga = r0 * (ux * ca + uy * sa)
    return ln, gb, ga


@_jit_inline
def _length_gradients(theta, consts, off, first, last, lengths, with_lengths, G, transposed):
    """dl_k/dtheta of every tendon into G: G[k, i] (nt, N), or -G[i, k] (N, nt) when transposed (overwritten);
    the path lengths into lengths (nt,) when with_lengths."""
    N = theta.shape[0]
    for k in range(first.shape[0]):
        if with_lengths:
            lengths[k] = 0.0
        for i in range(N):
            if transposed:
                G[i, k] = 0.0
            else:
                G[k, i] = 0.0
        a = _node_angle(theta, consts, first[k])
        sa = math.sin(a)
        ca = math.cos(a)
        for j in range(first[k], last[k]):
            b = theta[j]
            sb = math.sin(b)
            cb = math.cos(b)
            ln, gb, ga = _segment_gradient(consts, off, k, j, sa, ca, sb, cb)
            sa = sb
            ca = cb
            if with_lengths:
                lengths[k] += ln
            if transposed:
                G[j, k] -= gb
                if j > 0:
                    G[j - 1, k] -= ga
            else:
                G[k, j] += gb
                if j > 0:
                    G[k, j - 1] += ga


@_jit
def planar_lengths(theta, consts, off, first, last, lengths, jac):
    """Path lengths l (nt,) m and their Jacobian L = dl/dtheta (nt, N) m/rad (overwritten)."""
    _length_gradients(theta, consts, off, first, last, lengths, True, jac, False)


@_jit
def planar_lengths_input_matrix(theta, consts, off, first, last, lengths, Bu):
    """planar_input_matrix and the path lengths (nt,) m (overwritten)."""
    _length_gradients(theta, consts, off, first, last, lengths, True, Bu, True)


@_jit
def planar_input_matrix(theta, consts, off, first, last, Bu):
    """Bu (N, nt) = -L^T (overwritten): link-angle generalized force per newton of each tendon, the input
    matrix of tendon actuators (the rod-kernel contract's Bu; point moments have unit columns). No allocation."""
    _length_gradients(theta, consts, off, first, last, consts, False, Bu, True)


@_jit
def planar_loads(theta, consts, off, first, last, tension, f_out, l_out):
    """Add the tendons' loads F_j (module docstring) to node forces f_out (N, 2) N and link moments
    l_out (N,) N m. Tensions below zero count as zero (a tendon never pushes)."""
    for k in range(first.shape[0]):
        T = tension[k]
        if not T > 0.0:
            continue
        s = first[k]
        e = last[k]
        pux = 0.0  # u_{j-1}
        puy = 0.0
        a = _node_angle(theta, consts, s)
        sa = math.sin(a)  # of phi_j
        ca = math.cos(a)
        for j in range(s, e + 1):
            sb = 0.0
            cb = 0.0
            if j < e:
                b = theta[j]
                sb = math.sin(b)
                cb = math.cos(b)
                dx, dy, ln = _segment(consts, off, k, j, sa, ca, sb, cb)
                ux = dx / ln
                uy = dy / ln
            else:
                ux = 0.0
                uy = 0.0
            if j > 0:
                fx = T * (ux - pux)
                fy = T * (uy - puy)
                r = off[k, j]
                f_out[j - 1, 0] += fx
                f_out[j - 1, 1] += fy
                l_out[j - 1] += r * (-sa * fy - ca * fx)
            pux = ux
            puy = uy
            sa = sb
            ca = cb


@_jit
def planar_generalized_forces(theta, consts, off, first, last, tension, lengths, jac, q_out):
    """q_out (N,) N m = -L^T max(T, 0): the tendons' generalized forces on the link angles;
    lengths (nt,), jac (nt, N) receive l and L (planar_lengths)."""
    planar_lengths(theta, consts, off, first, last, lengths, jac)
    N = theta.shape[0]
    for i in range(N):
        q_out[i] = 0.0
    for k in range(first.shape[0]):
        T = tension[k]
        if T > 0.0:
            for i in range(N):
                q_out[i] -= T * jac[k, i]


@_jit
def planar_length_hessian(theta, consts, off, first, last, weight, hess):
    """hess (3, N) += sum_k weight[k] d^2 l_k / dtheta^2 in banded form: hess[1] the diagonal, hess[0, i]
    the (i - 1, i) and hess[2, i - 1] the (i, i - 1) entries (scipy.linalg.solve_banded's layout).
    The Hessian is tridiagonal: segment j depends on phi_j and phi_{j+1} only."""
    h = consts[H]
    for k in range(first.shape[0]):
        wk = weight[k]
        if wk == 0.0:
            continue
        a = _node_angle(theta, consts, first[k])
        sa_next = math.sin(a)
        ca_next = math.cos(a)
        for j in range(first[k], last[k]):
            sa = sa_next
            ca = ca_next
            b = theta[j]
            sb = math.sin(b)
            cb = math.cos(b)
            sa_next = sb
            ca_next = cb
            dx, dy, ln = _segment(consts, off, k, j, sa, ca, sb, cb)
            ux = dx / ln
            uy = dy / ln
            r0 = off[k, j]
            r1 = off[k, j + 1]
            bx = -h * sb - r1 * cb  # dd/dphi_{j+1}
            by = h * cb - r1 * sb
            bbx = -h * cb + r1 * sb  # d2d/dphi_{j+1}^2 = -h t - r1 n
            bby = -h * sb - r1 * cb
            ub = ux * bx + uy * by
            hbb = (bx * bx + by * by - ub * ub) / ln + ux * bbx + uy * bby
            hess[1, j] += wk * hbb
            if j > 0:
                ax = r0 * ca  # dd/dphi_j = r0 t_j
                ay = r0 * sa
                aax = -r0 * sa  # d2d/dphi_j^2 = r0 n_j
                aay = r0 * ca
                ua = ux * ax + uy * ay
                haa = (ax * ax + ay * ay - ua * ua) / ln + ux * aax + uy * aay
                hab = (ax * bx + ay * by - ua * ub) / ln  # d2d/dphi_j dphi_{j+1} = 0
                hess[1, j - 1] += wk * haa
                hess[0, j] += wk * hab
                hess[2, j - 1] += wk * hab


@_jit
def planar_points(theta, consts, x0, y0, off, first, last, out):
    """Routing points x_j (nt, N+1, 2) m; NaN outside each tendon's points s_k..e_k."""
    h = consts[H]
    N = theta.shape[0]
    px = x0
    py = y0
    for j in range(N + 1):
        if j > 0:
            px += h * math.cos(theta[j - 1])
            py += h * math.sin(theta[j - 1])
        phi = _node_angle(theta, consts, j)
        for k in range(first.shape[0]):
            if first[k] <= j <= last[k]:
                out[k, j, 0] = px - off[k, j] * math.sin(phi)
                out[k, j, 1] = py + off[k, j] * math.cos(phi)
            else:
                out[k, j, 0] = np.nan
                out[k, j, 1] = np.nan


# ------------------------------------------------------------------ bounded allocation
@_jit
def alloc_work_size(m):
    """Size of bounded_allocation's work array for m inputs."""
    return 2 * m * m + 4 * m


@_jit_inline
def _free_solve(Hm, c, u, state, m, Lf, y, free):
    """u[F] = H_FF^-1 (c_F - H_FW u_W) for the free set F (state == 0) by Cholesky in Lf (m, m) of work.

    free (m,) int work holds the free indices; returns False when H_FF is not positive definite."""
    nf = 0
    for i in range(m):
        if state[i] == 0:
            free[nf] = i
            nf += 1
    for a in range(nf):
        i = free[a]
        r = c[i]
        for b in range(m):
            if state[b] != 0:
                r -= Hm[i, b] * u[b]
        y[a] = r
    for a in range(nf):  # Cholesky H_FF = Lf Lf^T
        for b in range(a + 1):
            s = Hm[free[a], free[b]]
            for q in range(b):
                s -= Lf[a, q] * Lf[b, q]
            if a == b:
                if not s > 0.0:
                    return False
                Lf[a, a] = math.sqrt(s)
            else:
                Lf[a, b] = s / Lf[b, b]
    for a in range(nf):
        s = y[a]
        for q in range(a):
            s -= Lf[a, q] * y[q]
        y[a] = s / Lf[a, a]
    for a in range(nf - 1, -1, -1):
        s = y[a]
        for q in range(a + 1, nf):
            s -= Lf[q, a] * y[q]
        y[a] = s / Lf[a, a]
    for a in range(nf):
        u[free[a]] = y[a]
    return True


@_jit
def bounded_allocation(J, a, u_ref, lo, hi, damping, u, state, work, free):
    """min |J u - a|^2 + damping |u - u_ref|^2 subject to lo <= u <= hi, exactly (primal active set).

    J (my, m), a (my,), u_ref, lo, hi (m,) (lo <= hi; +-inf allowed); damping > 0 (the Hessian
    H = J^T J + damping I is then positive definite and the minimizer unique). Without active bounds
    u = u_ref + (J^T J + damping I)^-1 J^T (a - J u_ref): eq. (13)'s damped pseudo-inverse about u_ref.
    Out: u (m,), state (m,) int8: -1 at the lower bound, +1 at the upper, 0 free. work
    (alloc_work_size(m),), free (m,) int64: scratch. Returns the number of active-set iterations
    (>= 1), or -1 if H_FF was not positive definite, -2 if the iteration limit was reached.
    Allocation-free: no arrays are created.
    """
    m = u.shape[0]
    my = a.shape[0]
    Hm = work[: m * m].reshape((m, m))
    Lf = work[m * m : 2 * m * m].reshape((m, m))
    c = work[2 * m * m : 2 * m * m + m]
    y = work[2 * m * m + m : 2 * m * m + 2 * m]
    cand = work[2 * m * m + 2 * m : 2 * m * m + 3 * m]
    grad = work[2 * m * m + 3 * m : 2 * m * m + 4 * m]
    for i in range(m):
        s = damping * u_ref[i]
        for r in range(my):
            s += J[r, i] * a[r]
        c[i] = s
        for j in range(i + 1):
            s = 0.0
            for r in range(my):
                s += J[r, i] * J[r, j]
            Hm[i, j] = s
            Hm[j, i] = s
        Hm[i, i] += damping
    # feasible start: u_ref clipped; the bounds it sits on form the first working set
    for i in range(m):
        v = u_ref[i]
        if v <= lo[i]:
            u[i] = lo[i]
            state[i] = -1
        elif v >= hi[i]:
            u[i] = hi[i]
            state[i] = 1
        else:
            u[i] = v
            state[i] = 0
    for it in range(1, 8 * m + 16):
        for i in range(m):
            cand[i] = u[i]
        if not _free_solve(Hm, c, cand, state, m, Lf, y, free):
            return -1
        # largest step toward the candidate that stays feasible; the first bound met joins the set
        alpha = 1.0
        block = -1
        for i in range(m):
            if state[i] == 0:
                dv = cand[i] - u[i]
                if dv < 0.0 and cand[i] < lo[i]:
                    t = (lo[i] - u[i]) / dv
                    if t < alpha:
                        alpha = t
                        block = i
                elif dv > 0.0 and cand[i] > hi[i]:
                    t = (hi[i] - u[i]) / dv
                    if t < alpha:
                        alpha = t
                        block = i
        if block >= 0:
            for i in range(m):
                if state[i] == 0:
                    u[i] = u[i] + alpha * (cand[i] - u[i])
            if cand[block] < lo[block]:
                u[block] = lo[block]
                state[block] = -1
            else:
                u[block] = hi[block]
                state[block] = 1
            # keep the free variables inside their bounds against round-off
            for i in range(m):
                if state[i] == 0:
                    u[i] = min(max(u[i], lo[i]), hi[i])
            continue
        for i in range(m):
            if state[i] == 0:
                u[i] = cand[i]
        # multipliers of the working set: gradient g = H u - c must push against each bound held
        worst = 0.0
        leave = -1
        for i in range(m):
            if state[i] != 0:
                g = -c[i]
                for j in range(m):
                    g += Hm[i, j] * u[j]
                grad[i] = g
                viol = -g if state[i] == -1 else g  # at lo: need g >= 0; at hi: need g <= 0
                if viol > worst:
                    worst = viol
                    leave = i
        if leave < 0 or worst <= 1e-14 * (1.0 + abs(c[leave])):
            return it
        state[leave] = 0
    return -2


# ------------------------------------------------------------------ spatial routing (any rod parametrization)
@_jit_inline
def _spatial_point(pos, frames, off, cs, k, j):
    """x_j = p_j + r (cos a d1_j + sin a d2_j) and the offset vector x_j - p_j (frames[j] columns d1, d2, d3;
    cs[k, j] = cos a, sin a: angle_cs)."""
    r = off[k, j]
    ca = cs[k, j, 0]
    sa = cs[k, j, 1]
    ox = r * (ca * frames[j, 0, 0] + sa * frames[j, 0, 1])
    oy = r * (ca * frames[j, 1, 0] + sa * frames[j, 1, 1])
    oz = r * (ca * frames[j, 2, 0] + sa * frames[j, 2, 1])
    return pos[j, 0] + ox, pos[j, 1] + oy, pos[j, 2] + oz, ox, oy, oz


@_jit
def angle_cs(ang, out):
    """out[k, j] = cos, sin of the routing angles ang (nt, N+1) (constants of a routing: computed once)."""
    for k in range(ang.shape[0]):
        for j in range(ang.shape[1]):
            out[k, j, 0] = math.cos(ang[k, j])
            out[k, j, 1] = math.sin(ang[k, j])


@_jit
def spatial_loads(pos, frames, off, ang, first, last, tension, f_out, m_out, lengths):
    """Spatial spacer-disk loads, world frame, for any rod kind that gives node positions and frames.

    pos (N+1, 3) m: nodes 0..N; frames (N+1, 3, 3): the material frame at each routing point (columns
    d1, d2, d3; row 0 the base's); off, ang (nt, N+1): offset m and angle rad (from d1 toward d2) at
    each node. Adds F_j (as in the planar case) to f_out (N, 3) N on nodes 1..N and its moment
    (x_j - p_j) x F_j about node j to m_out (N, 3) N m; lengths (nt,) receive the path lengths.
    Tensions below zero count as zero.
    """
    cs = np.empty((ang.shape[0], ang.shape[1], 2))
    angle_cs(ang, cs)
    spatial_loads_cs(pos, frames, off, cs, first, last, tension, f_out, m_out, lengths)


@_jit
def spatial_loads_cs(pos, frames, off, cs, first, last, tension, f_out, m_out, lengths):
    """spatial_loads with the angles' cos and sin given (cs (nt, N+1, 2), angle_cs): no trigonometry."""
    for k in range(first.shape[0]):
        T = tension[k]
        if T < 0.0:
            T = 0.0
        s = first[k]
        e = last[k]
        lengths[k] = 0.0
        pux = 0.0
        puy = 0.0
        puz = 0.0
        x0, y0, z0, ox, oy, oz = _spatial_point(pos, frames, off, cs, k, s)
        x1, y1, z1, ox1, oy1, oz1 = x0, y0, z0, ox, oy, oz
        for j in range(s, e + 1):
            if j < e:
                x1, y1, z1, ox1, oy1, oz1 = _spatial_point(pos, frames, off, cs, k, j + 1)
                dx = x1 - x0
                dy = y1 - y0
                dz = z1 - z0
                ln = math.sqrt(dx * dx + dy * dy + dz * dz)
                lengths[k] += ln
                ux = dx / ln
                uy = dy / ln
                uz = dz / ln
            else:
                ux = 0.0
                uy = 0.0
                uz = 0.0
            if j > 0 and T > 0.0:
                fx = T * (ux - pux)
                fy = T * (uy - puy)
                fz = T * (uz - puz)
                f_out[j - 1, 0] += fx
                f_out[j - 1, 1] += fy
                f_out[j - 1, 2] += fz
                m_out[j - 1, 0] += oy * fz - oz * fy
                m_out[j - 1, 1] += oz * fx - ox * fz
                m_out[j - 1, 2] += ox * fy - oy * fx
            pux = ux
            puy = uy
            puz = uz
            if j < e:
                x0, y0, z0, ox, oy, oz = x1, y1, z1, ox1, oy1, oz1


# ------------------------------------------------------------------ displacement drives (both rod kinds)
@_jit
def drive_tensions(kt, T0, l0, lengths, d, out):
    """out (nt,) = max(0, T0 + kt (d + l - l0)) N: the tensions of displacement-driven tendons at path
    lengths l (nt,) m for pulls d (nt,) m (rodrun.tendons' docstring has the law; NaN stays NaN)."""
    for k in range(kt.shape[0]):
        T = T0[k] + kt[k] * (d[k] + lengths[k] - l0[k])
        out[k] = 0.0 if T < 0.0 else T


@_jit
def drive_work_size(m):
    """Scratch of drive_correction for m tendons."""
    return 3 * m * m + 4 * m


@_jit_inline
def drive_correction(kt, T, h, GtA, GtY, c, work, free):
    """The Euler step's implicit drive stiffness by the Woodbury identity: c (m,) solves
    (diag(1 / (h^2 kt)) + G^T Y) c = G^T a0 over the taut tendons (T > 0; c = 0 for the slack ones),
    G the tendons' generalized forces per newton, a0 the step's accelerations without the rank-r term
    h^2 G diag(kt) G^T, Y = W^-1 G; then a = a0 - Y c. GtA (m,), GtY (m, m); work
    (drive_work_size(m),), free (m,) int64. Returns False if the small system is not positive definite."""
    m = kt.shape[0]
    Hm = work[: m * m].reshape((m, m))
    Lf = work[m * m : 2 * m * m].reshape((m, m))
    y = work[2 * m * m : 2 * m * m + m]
    st = free[m:]
    for i in range(m):
        c[i] = 0.0
        st[i] = 0 if T[i] > 0.0 else 1
        for j in range(m):
            Hm[i, j] = GtY[i, j]
        if T[i] > 0.0:
            Hm[i, i] += 1.0 / (h * h * kt[i])
    return _free_solve(Hm, GtA, c, st, m, Lf, y, free[:m])


# ------------------------------------------------------------------ the tendon-driven planar rod's kernel set
#: A planar rod driven by tendons, in the rod-kernel contract (rodrun.kernels.rods): PlanarRod's fields, its
#: input matrix Bu (N, m) rewritten at every state as -L^T (the tendons' moment arms per newton), and the
#: routing: off (m, N+1) signed offsets m at nodes 0..N, first, last (m,) int64 routing points.
#: Displacement drives (issue 20): kt, T0, l0 (m,) (rodrun.tendons.DisplacementDrive; (0,) for tension
#: inputs), ln (m,) the path lengths at the step's state (scratch); the inputs u are then the pulls, m.
PlanarTendonRod = namedtuple("PlanarTendonRod", ["consts", "node_mass", "grav", "Bu", "base", "off", "first", "last",
                                                 "kt", "T0", "l0", "ln"])


@_jit
def tendon_work_size(rod, m):
    """planar_work_size and the step's tensions (m), the drive's columns Y (N m), products and scratch."""
    N = rod.node_mass.shape[0]
    return planar_work_size(rod, m) + 5 * N + N * m + m * m + 2 * m + drive_work_size(m)


@_jit_inline
def tendon_step(rod, method, fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2):
    """planar_step with the tendons' input matrix at q (their moment arms frozen over the step) and the
    tensions u clamped at zero (a tendon never pushes; NaN stays NaN, for the divergence check).

    Displacement drives (rod.kt non-empty): u are the pulls; the tensions are the drive's at q, and the
    Euler step (method 1) treats the drive's stiffness implicitly like the rod's (rodrun.tendons.euler_step:
    (M_eff + h D + h^2 (K + L^T kt L)) a = F_n - L^T T_eff, T_eff = T + h kt L w, over the taut tendons),
    the rank-m term by drive_correction; ROS2 takes the tensions frozen (the spec refuses it)."""
    m = u.shape[0]
    N = q.shape[0]
    n = planar_work_size(rod, m)
    uc = work[n : n + m]
    if rod.kt.shape[0] == 0:
        planar_input_matrix(q, rod.consts, rod.off, rod.first, rod.last, rod.Bu)
        for k in range(m):
            uc[k] = 0.0 if u[k] < 0.0 else u[k]
        return planar_step(rod, method, fac, mode, q, v, h, c, uc, f_ext, q1, v1, work, fac2)
    planar_lengths_input_matrix(q, rod.consts, rod.off, rod.first, rod.last, rod.ln, rod.Bu)
    T = work[n + m : n + 2 * m]
    drive_tensions(rod.kt, rod.T0, rod.l0, rod.ln, u, T)
    for k in range(m):
        uc[k] = T[k]
        if method == 1 and T[k] > 0.0:  # + h kt (L w), L w = -Bu^T w: the tension at the step's end, linearized
            s = 0.0
            for i in range(N):
                s -= rod.Bu[i, k] * v[i]
            uc[k] += h * rod.kt[k] * s
    info = planar_step(rod, method, fac, mode, q, v, h, c, uc, f_ext, q1, v1, work, fac2)
    if info != 0 or method != 1:
        return info
    o = n + 2 * m
    x = work[o : o + 5 * N]
    Y = work[o + 5 * N : o + 5 * N + N * m].reshape((N, m))
    GtY = work[o + 5 * N + N * m : o + 5 * N + N * m + m * m].reshape((m, m))
    GtA = work[o + 5 * N + N * m + m * m : o + 5 * N + N * m + m * m + m]
    cc = work[o + 5 * N + N * m + m * m + m : o + 5 * N + N * m + m * m + 2 * m]
    dw = work[o + 5 * N + N * m + m * m + 2 * m :]
    for k in range(m):  # G^T a0 (a0: the theta rows of the step's solution z = work[:5N])
        s = 0.0
        for i in range(N):
            s += rod.Bu[i, k] * work[5 * i + 4]
        GtA[k] = s
    _solve_theta(fac, rod.Bu, x, Y)  # Y = W^-1 G (theta rows; fac: the step's factor)
    for k in range(m):
        for l in range(m):
            s = 0.0
            for i in range(N):
                s += rod.Bu[i, k] * Y[i, l]
            GtY[k, l] = s
    if not drive_correction(rod.kt, T, h, GtA, GtY, cc, dw, np.empty(2 * m, np.int64)):
        return N
    for i in range(N):
        s = work[5 * i + 4]
        for k in range(m):
            s -= Y[i, k] * cc[k]
        v1[i] = v[i] + h * s
        q1[i] = q[i] + h * v1[i]
    return 0


@_jit_inline
def tendon_applied(rod, q, u):
    """u (m,) in place: the tensions the tendons see at q (a displacement drive's, N; u stays for tension
    inputs: the stepper has clamped them)."""
    if rod.kt.shape[0] == 0:
        return
    planar_lengths_input_matrix(q, rod.consts, rod.off, rod.first, rod.last, rod.ln, rod.Bu)
    drive_tensions(rod.kt, rod.T0, rod.l0, rod.ln, u, u)


@_jit
def tendon_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work):
    """planar_output_map with the tendons' input matrix at q: J is the output's response per newton."""
    planar_input_matrix(q, rod.consts, rod.off, rod.first, rod.last, rod.Bu)
    return planar_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work)
