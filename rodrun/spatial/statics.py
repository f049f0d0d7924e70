"""Statics and linearized modes of the spatial rod.

Static equations: the moment rows of the KKT system at rest with the constraint forces eliminated
(lambda_j = -sum_{k >= j} f_k from the momentum rows),

    g_j(q) = tau_j(q) + A_j(q)^T sum_{k >= j} f_k = 0     (N, 3), body frame of link j,

tau_j the joints' elastic moments, follower and dead moments, f_k the node forces (gravity, dead
forces). Unknowns: body-frame rotations delta_j, q_j <- q_j exp(delta_j). g_j depends on links
j-1, j, j+1 only (dead forces' distal sums are constant), so the Jacobian is block tridiagonal: it
is taken by central differences (eps = 1e-6 rad, truncation ~1e-12 relative, round-off ~1e-10),
three interleaved colours of links at once (18 residuals), and solved banded, O(N).

Tendons (issue 20): their spacer-disk loads (rodrun.tendons.spatial_loads) depend on the shape, so
they are evaluated at the current q inside g (tensions times the continuation's load fraction). The
Jacobian keeps its band: F_j = T (u_j - u_{j-1}) at point j depends on links j-1, j, j+1 (segment j
runs from point j to j+1: h d3_{j+1} + offsets in the frames of links j and j+1, translation-free),
its moment about node j likewise, and the distal sums telescope, sum_{k >= j} F_k = -T u_{j-1}
(links j-1, j). The loads are -T dl/dx, the gradient of T l(q): conservative (the Jacobian is symmetric
at an equilibrium, where the group's bracket term g . [a, b] / 2 vanishes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import eigh, solve_banded

from . import model as sm
from .model import SpatialRod

_EPS = 1e-6


@dataclass(frozen=True)
class StaticsResult:
    """Equilibrium: q (N, 4), nodes (N+1, 3) m; converged, Newton iterations (all increments),
    residual max |g| (N m) of the full-load equations at q, load fraction reached (1.0 when converged),
    the tendons' tensions at q."""

    q: np.ndarray
    nodes: np.ndarray
    converged: bool
    iterations: int
    residual: float
    load: float
    tensions: np.ndarray | None = None  # (m,) N of the tendons at q (a drive's), or None without tendons


def routing_frames(rod: SpatialRod, q) -> np.ndarray:
    """(N+1, 3, 3): the material frame at each routing point, the base's at point 0, link j's at point j."""
    return np.concatenate([rod.base_matrix[None], sm.quat_matrix(q)])


def tendon_loads(rod: SpatialRod, routing, q, T) -> tuple[np.ndarray, np.ndarray]:
    """World-frame node forces (N, 3) N on nodes 1..N and link moments (N, 3) N m of tensions T (m,) N
    of a spatial routing (rodrun.tendons.Routing) on the rod at q."""
    f, mom, _ = _spatial_tendons(rod, routing, q, T)
    return f, mom


def tendon_lengths(rod: SpatialRod, routing, q) -> np.ndarray:
    """The path lengths l (m,) m of a spatial routing's tendons through their routing points at q."""
    return _spatial_tendons(rod, routing, q, np.zeros(routing.m))[2]


def _spatial_tendons(rod, routing, q, T):
    from ..tendons import spatial_loads

    if not routing.spatial or routing.N != rod.N:
        raise ValueError(f"the routing is for a {'spatial' if routing.spatial else 'planar'} rod of N = {routing.N} "
                         f"links, not this spatial rod of {rod.N}")
    return spatial_loads(routing, sm.node_positions(rod, q), routing_frames(rod, q), T)


def tendon_gradients(rod: SpatialRod, routing, q) -> tuple[np.ndarray, np.ndarray]:
    """l (m,) m and dl/d(delta) (m, N, 3) m/rad: the path lengths and their gradient in the body-frame
    rotations delta_j of the links (q_j <- q_j exp(delta_j)), from the loads per newton: the spacer-disk
    loads are -T dl/dq, so dl/d(delta) is minus their generalized forces (load_forces)."""
    ln = tendon_lengths(rod, routing, q)
    grad = np.empty((routing.m, rod.N, 3))
    for k in range(routing.m):
        f, mom = tendon_loads(rod, routing, q, np.eye(routing.m)[k])
        grad[k] = -load_forces(rod, q, f, mom)
    return ln, grad


def load_forces(rod: SpatialRod, q, f, mom) -> np.ndarray:
    """The generalized forces (N, 3) on the body rotations of dead world node forces f (N, 3) on nodes
    1..N and link moments mom (N, 3): R_j^T mom_j + A_j^T sum_{k >= j} f_k (the module docstring's g)."""
    Rm = sm.quat_matrix(q)
    return np.einsum("jab,ja->jb", Rm, np.asarray(mom, float)) + _distal_moments(rod, Rm, np.asarray(f, float))


def _distal_moments(rod: SpatialRod, Rm, f) -> np.ndarray:
    """A_j^T sum_{k >= j} f_k (N, 3), A^T = h [-d2, d1, 0]^T: the node forces' moments on the links."""
    distal = np.cumsum(f[::-1], axis=0)[::-1]
    out = np.zeros((rod.N, 3))
    out[:, 0] = -rod.h * np.sum(Rm[:, :, 1] * distal, axis=1)
    out[:, 1] = rod.h * np.sum(Rm[:, :, 0] * distal, axis=1)
    return out


def static_residual(rod: SpatialRod, q, u=None, f_ext=None, l_ext=None, scale: float = 1.0,
                    tendons=None) -> np.ndarray:
    """g (N, 3) N m of the module docstring, every load (gravity included) times scale; tendons:
    (routing, tensions (m,) N), their loads at q with the tensions times scale."""
    N = rod.N
    uu = None if u is None else scale * np.asarray(u, float)
    fe = None if f_ext is None else scale * np.asarray(f_ext, float)
    le = None if l_ext is None else scale * np.asarray(l_ext, float)
    if tendons is not None:
        ft, mt = tendon_loads(rod, tendons[0], q, scale * np.asarray(tendons[1], float))
        fe = ft if fe is None else fe + ft
        le = mt if le is None else le + mt
    r = sm.kkt_rhs(rod, q, np.zeros((N, 3)), uu, fe, le).reshape(N, 9)
    tau = r[:, 6:]
    f = r[:, 3:6] - (1.0 - scale) * rod.structure.gravity_force  # gravity times scale too
    return tau + _distal_moments(rod, sm.quat_matrix(q), f)


def _rotate(q, delta):
    out = sm.quat_mul(q, sm.quat_from_rotvec(delta))
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def static_jacobian(rod: SpatialRod, q, residual) -> np.ndarray:
    """dg/d(delta) in banded form (11, 3N) for solve_banded((5, 5), ...), by coloured central differences."""
    N = rod.N
    n = 3 * N
    ab = np.zeros((11, n))
    for colour in range(3):
        links = np.arange(colour, N, 3)
        for a in range(3):
            d = np.zeros((N, 3))
            d[links, a] = _EPS
            dg = (residual(_rotate(q, d)) - residual(_rotate(q, -d))) / (2 * _EPS)  # (N, 3)
            for j in links:
                col = 3 * j + a
                for i in range(max(0, j - 1), min(N, j + 2)):
                    for b in range(3):
                        row = 3 * i + b
                        ab[5 + row - col, col] = dg[i, b]
    return ab


def _dense(ab: np.ndarray) -> np.ndarray:
    n = ab.shape[1]
    J = np.zeros((n, n))
    for k in range(-5, 6):
        idx = np.arange(max(0, -k), min(n, n - k))
        J[idx + k, idx] = ab[5 + k, idx]
    return J


def static_equilibrium(rod: SpatialRod, u=None, f_ext=None, l_ext=None, q_guess=None, tol: float = 1e-10,
                       max_iter: int = 40, max_rotation: float = 0.3, routing=None, tensions=None,
                       displacements=None, drive=None) -> StaticsResult:
    """Equilibrium under gravity, follower inputs u (m,), dead node forces f_ext (N, 3) on nodes 1..N,
    dead link moments l_ext (N, 3) (world frame) and the tendons of a spatial ``routing`` at
    ``tensions`` (m,) N (negative ones count as zero) or pulled by ``displacements`` (m,) m through
    their ``drive`` (rodrun.tendons.DisplacementDrive: T = max(0, T0 + k_t (d + l(q) - l0)), the pulls
    times the load fraction), by Newton with load continuation from q_guess (default: straight). An
    increment is accepted when Newton converges (max |g| <= tol EI_max / L, or a step below 1e-13 rad)
    and no link turns by more than max_rotation over it; else halved, down to 1e-5 of the load: then
    converged=False with the last accepted state (the caller says so).

    With a drive the tensions depend on the whole shape: the banded Jacobian is taken at the iterate's
    tensions, and the drive's rank-m part -sum k_t G_k G_k^T (G_k = -dl_k/d(delta), taut tendons) is
    added by the Woodbury identity (m + 1 banded solves).
    """
    q = sm.straight_state(rod)[0] if q_guess is None else np.array(q_guess, float)
    if routing is not None and (tensions is None) == (displacements is None):
        raise ValueError("spatial statics: give the routing's tensions or its displacements (one of them)")
    if (routing is None) != (tensions is None and displacements is None) or (displacements is None) != (drive is None):
        raise ValueError("spatial statics: give a routing with its tensions, or with displacements and their drive")
    fixed = None if tensions is None else np.maximum(np.asarray(tensions, float), 0.0)
    d = None if displacements is None else np.broadcast_to(np.asarray(displacements, float), (routing.m,))
    gscale = max(rod.EI1, rod.EI2, rod.GJ) / rod.L
    iters = 0

    def tendons_at(qq, lam):
        """(routing, tensions) at qq, and the drive's columns sqrt(k_t) G (3N, r) of the taut tendons."""
        if routing is None:
            return None, None
        if d is None:
            return (routing, fixed), None
        ln, grad = tendon_gradients(rod, routing, qq)
        T = drive.tensions(ln, lam * d)
        taut = T > 0.0
        return (routing, T / lam), (np.sqrt(drive.k_t[taut])[:, None] * grad[taut].reshape(-1, 3 * rod.N)).T

    def newton(q0, lam):
        nonlocal iters
        qq = q0
        for _ in range(max_iter):
            tendons, V = tendons_at(qq, lam)
            res = lambda x: static_residual(rod, x, u, f_ext, l_ext, lam, tendons)  # noqa: E731
            g = res(qq)
            if np.max(np.abs(g)) <= tol * gscale:
                return qq
            iters += 1
            ab = static_jacobian(rod, qq, res)
            try:
                step = _banded_low_rank_solve(ab, V, -g.ravel())
            except (np.linalg.LinAlgError, ValueError):
                return None
            if not np.all(np.isfinite(step)) or np.max(np.abs(step)) > 2.0:
                return None
            qq = _rotate(qq, step.reshape(-1, 3))
            if np.max(np.abs(step)) < 1e-13:
                return qq
        tendons, _ = tendons_at(qq, lam)
        return qq if np.max(np.abs(static_residual(rod, qq, u, f_ext, l_ext, lam, tendons))) <= tol * gscale else None

    lam, step = 0.0, 0.25
    while lam < 1.0:
        target = min(1.0, lam + step)
        qn = newton(q, target)
        if qn is not None:
            turn = 2 * np.arccos(np.clip(np.abs(np.sum(qn * q, axis=1)), 0.0, 1.0)).max()
            if turn <= max_rotation:
                q, lam = qn, target
                step = min(2 * step, 0.25)
                continue
        step *= 0.5
        if step < 1e-5:
            break
    tendons, _ = tendons_at(q, 1.0)
    residual = float(np.max(np.abs(static_residual(rod, q, u, f_ext, l_ext, 1.0, tendons))))  # full load
    return StaticsResult(q=q, nodes=sm.node_positions(rod, q), converged=lam >= 1.0, iterations=iters,
                         residual=residual, load=float(lam), tensions=None if tendons is None else tendons[1])


def _banded_low_rank_solve(ab, V, b) -> np.ndarray:
    """x with (A - V V^T) x = b, A banded (11, n) for solve_banded((5, 5)), V (n, r) or None: Woodbury,
    x = y + Z (I - V^T Z)^-1 V^T y with y = A^-1 b, Z = A^-1 V."""
    if V is None or V.shape[1] == 0:
        return solve_banded((5, 5), ab, b)
    yz = solve_banded((5, 5), ab, np.column_stack([b, V]))
    y, Z = yz[:, 0], yz[:, 1:]
    return y + Z @ np.linalg.solve(np.eye(V.shape[1]) - V.T @ Z, V.T @ y)


def reduced_mass_matrix(rod: SpatialRod, q) -> np.ndarray:
    """Dense M_eff (3N, 3N) in body-frame link rates (analysis only)."""
    n = 3 * rod.N
    return sm.mass_times(rod, q, np.eye(n).reshape(n, rod.N, 3)).reshape(n, n).T


def modal_analysis(rod: SpatialRod, q_eq=None) -> tuple[np.ndarray, np.ndarray]:
    """Undamped natural frequencies (Hz, ascending: both bending families and torsion) and modal
    damping ratios of the rod linearized about an equilibrium (default: the static one under its
    gravity; the straight rod when unloaded). K = -dg/d(delta) (elastic + geometric, symmetrized),
    K phi = w^2 M_eff phi; zeta = phi^T C phi / (2 w), C = G^T (D/h) G (mass-normalized phi)."""
    if q_eq is None:
        res = static_equilibrium(rod)
        q_eq = res.q
    q_eq = np.asarray(q_eq, float)
    n = 3 * rod.N
    M = reduced_mass_matrix(rod, q_eq)
    Kt = -_dense(static_jacobian(rod, q_eq, lambda qq: static_residual(rod, qq)))
    Kt = 0.5 * (Kt + Kt.T)
    C = sm.joint_times(rod, q_eq, rod.damping / rod.h, np.eye(n).reshape(n, rod.N, 3)).reshape(n, n).T
    w2, phi = eigh(Kt, 0.5 * (M + M.T))
    w = np.sqrt(np.clip(w2, 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        zeta = np.einsum("ij,ik,kj->j", phi, C, phi) / (2 * w)
    order = np.argsort(w)
    return w[order] / (2 * np.pi), zeta[order]
