"""Routed tendons (issue 20): routing, spacer-disk loads, path lengths, statics, bounded allocation.

Pure: arrays and frozen records in, arrays out; the arithmetic is rodrun.kernels.tendons (its
docstring has the geometry). The spec classes that describe tendons are in rodrun.tendon_spec.

Planar conventions (CLARIFICATIONS "Tendons"): a signed offset, > 0 on the left of the rod, so a
positive tension gives a counterclockwise moment T * offset at the termination. Routing point j of
a tendon sits at node j in the frame of link j (node 0: the base), for j = start..end; the tendon is
straight between points. Tensions are N, lengths m, link numbers 1..N, node/point numbers 0..N.

Displacement-driven tendons: the servo reels in d (m), the tendon is a spring of stiffness k_t
(N/m) between its anchor and the servo, so its tension is

    T = max(0, T0 + k_t (d + l(theta) - l0))

with l0 the path length of the straight rod and T0 a pretension offset (N). (Issue 20 writes
d + l0 - l; that tension would grow as the rod bends toward the tendon, which shortens the path.
The form here is the one with the potential V = max(0, T0 + k_t (d + l - l0))^2 / (2 k_t), whose
generalized force -dV/dtheta = -T dl/dtheta is exactly the spacer-disk load.)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from .kernels import tendons as _tk
from .errors import ParameterError


def _f64(x) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64)


# ------------------------------------------------------------------ routing
ROUTING_KINDS = ("straight", "helical", "converging", "table")


def routing_profile(routing: Any, offset: float | None, angle: float, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (n_points,) m and angles (n_points,) rad of one tendon's routing points, start to end.

    ``routing`` has a ``kind`` and that kind's fields (rodrun.tendon_spec): straight (constant
    offset and angle), helical (angle + 2 pi turns f, f the arc-length fraction from start to end),
    converging (offset linear to ``end_offset``), table (``offset`` and optional ``angle`` sampled
    at equal arc-length steps from start to end, linearly interpolated onto the points; one value per
    point reproduces the table).
    """
    kind = getattr(routing, "kind", "straight")
    f = np.linspace(0.0, 1.0, n_points)
    if kind == "table":
        tab = np.asarray(routing.offset, float)
        r = np.interp(f, np.linspace(0.0, 1.0, tab.size), tab)
        ang = getattr(routing, "angle", None)
        phi = np.full(n_points, angle) if ang is None else np.interp(
            f, np.linspace(0.0, 1.0, len(ang)), np.asarray(ang, float))
        return r, phi
    if offset is None:
        raise ParameterError(f"tendon offset: {kind} routing needs an offset, got null")
    if kind == "straight":
        return np.full(n_points, float(offset)), np.full(n_points, float(angle))
    if kind == "helical":
        return np.full(n_points, float(offset)), angle + 2.0 * np.pi * float(routing.turns) * f
    if kind == "converging":
        return offset + (float(routing.end_offset) - offset) * f, np.full(n_points, float(angle))
    raise ParameterError(f"tendon routing: unknown kind {kind!r} (known: {', '.join(ROUTING_KINDS)})")


@dataclass(frozen=True)
class Routing:
    """The tendons of one rod of N links: offsets (m, N+1) m and angles (m, N+1) rad (from d1 toward d2;
    zero on a planar rod, whose offsets are signed) at nodes 0..N (0 off each tendon's points),
    first/last routing point (m,) (0 = the base; last = the termination link), tension limits (m, 2) N
    (T_max may be inf). drive: "tension" (the inputs are tensions) or "displacement" (pulls, m; the
    spec's drive: k_t (m,) N/m, or NaN where EA (m,) N = E area gives k_t = EA / l0; pretension (m,) N;
    all None for tension drives; rodrun.tendons.routing_drive makes the DisplacementDrive on a rod)."""

    offsets: np.ndarray
    angles: np.ndarray
    first: np.ndarray
    last: np.ndarray
    limits: np.ndarray
    spatial: bool = False
    drive: str = "tension"
    k_t: np.ndarray | None = None
    EA: np.ndarray | None = None
    pretension: np.ndarray | None = None

    @property
    def m(self) -> int:
        return int(self.first.shape[0])

    @property
    def N(self) -> int:
        return int(self.offsets.shape[1]) - 1

    def per_link(self) -> list[list[tuple[int, float]]]:
        """For each tendon the (point number, offset m) of its routing points, start to end (validate)."""
        return [[(j, float(self.offsets[k, j])) for j in range(int(self.first[k]), int(self.last[k]) + 1)]
                for k in range(self.m)]


def planar_routing(N: int, tendons: Sequence[Any], starts: Sequence[int], ends: Sequence[int]) -> Routing:
    """The Routing of `tendons` (objects with offset, angle, routing, limits: rodrun.tendon_spec.Tendon) on a
    planar rod, with resolved start points (0 = base, else a link) and termination links (1..N)."""
    return _routing(N, tendons, starts, ends, spatial=False)


def spatial_routing(N: int, tendons: Sequence[Any], starts: Sequence[int], ends: Sequence[int]) -> Routing:
    """As planar_routing on a spatial rod: every routing kind, offsets >= 0 at their angles."""
    return _routing(N, tendons, starts, ends, spatial=True)


def _routing(N, tendons, starts, ends, spatial: bool) -> Routing:
    m = len(tendons)
    if m == 0:
        raise ParameterError("tendons: a tendon routing needs at least one tendon")
    off, ang, lim = np.zeros((m, N + 1)), np.zeros((m, N + 1)), np.empty((m, 2))
    for k, (t, s, e) in enumerate(zip(tendons, starts, ends)):
        where = f"tendons[{k}]"
        if not 0 <= s < e <= N:
            raise ParameterError(f"{where}: start {s} must lie before end {e} within 0..N = 0..{N}")
        angle = float(getattr(t, "angle", 0.0) or 0.0)
        if not spatial:
            if getattr(t.routing, "kind", "straight") == "helical":
                raise ParameterError(f"{where}.routing: helical routing needs a spatial rod (its angle has no plane)")
            if angle != 0.0 or getattr(t.routing, "angle", None) is not None:
                raise ParameterError(f"{where}.angle: the angle is for spatial rods; a planar offset is signed")
        r, phi = routing_profile(t.routing, t.offset, angle, e - s + 1)
        if spatial and np.any(r < 0):
            raise ParameterError(f"{where}.offset: a spatial offset is >= 0 (the angle gives the side), got {r.min()}")
        off[k, s : e + 1], ang[k, s : e + 1] = r, phi
        lo, hi = t.limits
        lim[k] = (lo, np.inf if hi is None else hi)
    return Routing(offsets=off, angles=ang, first=np.asarray(starts, np.int64), last=np.asarray(ends, np.int64),
                   limits=lim, spatial=spatial)


def spatial_loads(routing: Routing, positions, frames, T) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World-frame loads of tensions T (m,) N on a spatial rod given its node positions (N+1, 3) m and
    the material frames (N+1, 3, 3) at the routing points (columns d1, d2, d3; row 0 the base):
    node forces (N, 3) N on nodes 1..N, moments (N, 3) N m about them, and the path lengths (m,) m."""
    pos, fr = _f64(positions), _f64(frames)
    N = pos.shape[0] - 1
    if fr.shape != (N + 1, 3, 3) or routing.offsets.shape[1] != N + 1:
        raise ValueError(f"positions (N+1, 3), frames (N+1, 3, 3) and the routing must agree: {pos.shape}, {fr.shape}")
    f, mom, ln = np.zeros((N, 3)), np.zeros((N, 3)), np.empty(routing.m)
    _tk.spatial_loads(pos, fr, _f64(routing.offsets), _f64(routing.angles), routing.first, routing.last,
                      _f64(np.broadcast_to(np.asarray(T, float), (routing.m,))), f, mom, ln)
    return f, mom, ln


def _args(rod, routing: Routing, theta):
    th = _f64(theta)
    if th.shape != (rod.N,):
        raise ValueError(f"theta must have shape ({rod.N},), got {th.shape}")
    if routing.N != rod.N or routing.spatial:
        raise ValueError(f"the routing is for a {'spatial' if routing.spatial else 'planar'} rod of N = {routing.N} "
                         f"links, not this planar rod of {rod.N}")
    return th, rod.structure.consts, _f64(routing.offsets), routing.first, routing.last


def _tensions(routing: Routing, T) -> np.ndarray:
    Ta = _f64(np.broadcast_to(np.asarray(T, float), (routing.m,)))
    return Ta


# ------------------------------------------------------------------ planar geometry and loads
def path_lengths(rod, routing: Routing, theta) -> tuple[np.ndarray, np.ndarray]:
    """l (m,) m, the tendons' path lengths through their routing points, and L = dl/dtheta (m, N) m/rad."""
    th, c, off, s, e = _args(rod, routing, theta)
    ln, jac = np.empty(routing.m), np.empty((routing.m, rod.N))
    _tk.planar_lengths(th, c, off, s, e, ln, jac)
    return ln, jac


def straight_lengths(rod, routing: Routing) -> np.ndarray:
    """l0 (m,) m: the path lengths with every link along the base (the straight rod), planar or spatial."""
    if routing.spatial:  # every frame the base's, node j at p0 + j h d3
        R = np.asarray(rod.base_matrix, float)
        pos = np.asarray(rod.base_position, float) + rod.h * np.arange(rod.N + 1)[:, None] * R[:, 2]
        return spatial_loads(routing, pos, np.broadcast_to(R, (rod.N + 1, 3, 3)), 0.0)[2]
    return path_lengths(rod, routing, np.full(rod.N, rod.base[2]))[0]


def loads(rod, routing: Routing, theta, T) -> tuple[np.ndarray, np.ndarray]:
    """The spacer-disk loads of tensions T (m,) N as node forces (N, 2) N on nodes 1..N and link moments
    (N,) N m: the rhs's f_ext and l_ext (rodrun.model.kkt_rhs). Negative tensions count as zero."""
    th, c, off, s, e = _args(rod, routing, theta)
    f, mom = np.zeros((rod.N, 2)), np.zeros(rod.N)
    _tk.planar_loads(th, c, off, s, e, _tensions(routing, T), f, mom)
    return f, mom


def generalized_forces(rod, routing: Routing, theta, T) -> np.ndarray:
    """Q = -L^T max(T, 0) (N,) N m: the loads' generalized forces on the link angles."""
    th, c, off, s, e = _args(rod, routing, theta)
    q = np.empty(rod.N)
    _tk.planar_generalized_forces(th, c, off, s, e, _tensions(routing, T), np.empty(routing.m),
                                  np.empty((routing.m, rod.N)), q)
    return q


def input_matrix(rod, routing: Routing, theta) -> np.ndarray:
    """Bu = -L^T (N, m) m: the generalized force per newton of each (taut) tendon; the tendons' input
    matrix on the link-angle rows (what the point moments' unit columns are for moment actuators)."""
    th, c, off, s, e = _args(rod, routing, theta)
    Bu = np.empty((rod.N, routing.m))
    _tk.planar_input_matrix(th, c, off, s, e, Bu)
    return Bu


def length_hessian(rod, routing: Routing, theta, weights) -> np.ndarray:
    """sum_k weights[k] d^2 l_k / dtheta^2 in banded form (3, N) (scipy.linalg.solve_banded layout)."""
    th, c, off, s, e = _args(rod, routing, theta)
    hess = np.zeros((3, rod.N))
    _tk.planar_length_hessian(th, c, off, s, e, _tensions(routing, weights), hess)
    return hess


def banded_to_dense(ab: np.ndarray) -> np.ndarray:
    """A (3, N) tridiagonal band (solve_banded layout) as a dense (N, N) matrix."""
    return np.diag(ab[1]) + np.diag(ab[0, 1:], 1) + np.diag(ab[2, :-1], -1)


def routing_points(rod, routing: Routing, theta) -> np.ndarray:
    """Routing points (m, N+1, 2) m in the world; NaN where a tendon has no point."""
    th, c, off, s, e = _args(rod, routing, theta)
    out = np.empty((routing.m, rod.N + 1, 2))
    _tk.planar_points(th, c, rod.base[0], rod.base[1], off, s, e, out)
    return out


def kernel_record(rod, routing: Routing | None, drive: "DisplacementDrive | None" = None):
    """The rod in the rod-kernel contract (rodrun.kernels.rods): its PlanarRod without tendons, else a
    PlanarTendonRod (its own Bu array, rewritten by the kernels at every state); drive: the tendons'
    DisplacementDrive (routing_drive): the inputs are then pulls, m, and the kernels' step takes the
    drive's tensions and stiffness."""
    from .spatial.model import SpatialRod

    if isinstance(rod, SpatialRod):
        from .kernels.spatial import spatial_record

        return spatial_record(rod, routing=routing, drive=drive)
    st = rod.structure
    if routing is None:
        return st.pack
    if routing.N != rod.N or routing.spatial:
        raise ValueError(f"the routing is for N = {routing.N} links, the rod has {rod.N}")
    kt, t0, l0 = ((np.empty(0),) * 3 if drive is None else (_f64(drive.k_t), _f64(drive.T0), _f64(drive.l0)))
    return _tk.PlanarTendonRod(st.consts, st.node_mass, st.gravity_force, np.zeros((rod.N, routing.m)),
                               np.array(rod.base), _f64(routing.offsets), routing.first, routing.last,
                               kt, t0, l0, np.zeros(routing.m))


# ------------------------------------------------------------------ displacement-driven tendons
@dataclass(frozen=True)
class DisplacementDrive:
    """Tendons pulled by position-controlled servos: stiffness k_t (m,) N/m, pretension offset T0 (m,) N,
    and the straight path lengths l0 (m,) m (straight_lengths)."""

    k_t: np.ndarray
    T0: np.ndarray
    l0: np.ndarray

    def tensions(self, lengths, d) -> np.ndarray:
        """T = max(0, T0 + k_t (d + l - l0)) (m,) N for pulls d (m,) m at path lengths l (m,) m
        (rodrun.kernels.tendons.drive_tensions, the kernels' arithmetic)."""
        m = self.k_t.shape[0]
        out = np.empty(m)
        _tk.drive_tensions(self.k_t, self.T0, self.l0, _f64(np.broadcast_to(np.asarray(lengths, float), (m,))),
                           _f64(np.broadcast_to(np.asarray(d, float), (m,))), out)
        return out


def displacement_drive(rod, routing: Routing, k_t, T0=0.0) -> DisplacementDrive:
    """The drive of stiffness k_t (m,) N/m and pretension offsets T0 (m,) N >= 0 of the routing's tendons
    on a planar or spatial rod (l0: straight_lengths)."""
    k = np.broadcast_to(np.asarray(k_t, float), (routing.m,)).copy()
    t0 = np.broadcast_to(np.asarray(T0, float), (routing.m,)).copy()
    if not np.all(np.isfinite(k)) or np.any(k <= 0):
        raise ParameterError(f"tendon k_t must be positive finite N/m, got {k.tolist()}")
    if not np.all(np.isfinite(t0)) or np.any(t0 < 0):
        raise ParameterError(f"tendon pretension must be finite and >= 0 N, got {t0.tolist()}")
    return DisplacementDrive(k_t=k, T0=t0, l0=straight_lengths(rod, routing))


def routing_drive(rod, routing: Routing | None) -> DisplacementDrive | None:
    """The DisplacementDrive of a displacement-driven routing on its rod (k_t = EA / l0 where the spec
    gave E and area), None for tension-driven tendons (or none)."""
    if routing is None or routing.drive != "displacement":
        return None
    l0 = straight_lengths(rod, routing)
    k = np.where(np.isnan(routing.k_t), routing.EA / l0, routing.k_t)
    return displacement_drive(rod, routing, k, routing.pretension)


def tendon_stiffness(rod, routing: Routing, theta, T, drive: DisplacementDrive | None = None):
    """The tendons' stiffness K_t = -dQ/dtheta at theta: (band (3, N), W (r, N)) with
    K_t = band + W^T W (band: sum_k T_k d^2 l_k, tridiagonal; W: rows sqrt(k_t) L_k of the taut
    displacement-driven tendons, empty for tension-driven ones). T: the tensions at theta. The
    implicit step adds K_t to the rod's stiffness (its rank-r part by r extra solves)."""
    T = np.maximum(_tensions(routing, T), 0.0)
    band = length_hessian(rod, routing, theta, T)
    if drive is None:
        return band, np.empty((0, rod.N))
    _, jac = path_lengths(rod, routing, theta)
    taut = T > 0.0
    return band, np.sqrt(drive.k_t[taut])[:, None] * jac[taut]


def euler_step(rod, routing: Routing, theta, theta_dot, dt: float, tensions=None, displacements=None,
               drive: DisplacementDrive | None = None, f_ext=None, l_ext=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One linearly-implicit Euler step of the planar rod with tendons (library path; the compiled tick
    takes tendons through the rod-kernel contract). Returns theta, theta_dot (N,) at t + dt and the
    tensions (m,) N at the step start.

    rodrun.kernels.euler_advance's step with the tendons' generalized force Q_n = -L^T T at the
    start and their elastic stiffness implicit like the rod's: with K_t = G + W^T W
    (rodrun.tendons.tendon_stiffness; W^T W = sum k_t L^T L of the taut displacement-driven tendons,
    G = sum T d^2 l the geometric part),

        (M_eff + dt D + dt^2 (K + W^T W)) a = F_n + Q_n - dt (K + W^T W) w_n,

    w_{n+1} = w_n + dt a, theta_{n+1} = theta_n + dt w_{n+1}. The rank-r term is solved by the
    Woodbury identity (r extra O(N) solves of the step's factorization); G (of the order of T h,
    small beside k = EI/h) stays explicit, inside Q_n.
    """
    from .model import KKTFactor, kkt_rhs, stiffness_times

    theta, w = _f64(theta), _f64(theta_dot)
    if (tensions is None) == (displacements is None) or (displacements is not None and drive is None):
        raise ParameterError("tendon step: give tensions, or displacements with their DisplacementDrive")
    ln, jac = path_lengths(rod, routing, theta)
    if tensions is not None:
        T = np.maximum(_tensions(routing, tensions), 0.0)
        W = np.empty((0, rod.N))
    else:
        T = drive.tensions(ln, _f64(np.broadcast_to(displacements, (routing.m,))))
        taut = T > 0.0
        W = np.sqrt(drive.k_t[taut])[:, None] * jac[taut]
    q = -jac.T @ T
    fac = KKTFactor(rod, theta, implicit=dt)
    extra = stiffness_times(rod, w, -dt * rod.k) + q - dt * (W.T @ (W @ w))
    a = fac.solve(kkt_rhs(rod, theta, w, None, f_ext, l_ext, extra))[rod.structure.th]
    if W.shape[0]:
        U = dt * W.T  # (N, r): the implicit term dt^2 W^T W = U U^T
        Y = fac.solve_theta(U)
        a = a - Y @ np.linalg.solve(np.eye(U.shape[1]) + U.T @ Y, U.T @ a)
    w1 = w + dt * a
    return theta + dt * w1, w1, T


# ------------------------------------------------------------------ statics
def tendon_statics(rod, routing: Routing, tensions=None, displacements=None, drive=None, **kwargs) -> np.ndarray:
    """Equilibrium link angles (N,) rad of the planar rod under its gravity and the tendons: tensions
    (m,) N, or pulls displacements (m,) m of a DisplacementDrive. kwargs go to
    rodrun.analysis.static_equilibrium (f_ext, l_ext, theta_guess, load_steps, ...), whose load
    continuation scales the tensions (or pulls) with the other loads."""
    from .analysis import static_equilibrium

    if (tensions is None) == (displacements is None):
        raise ParameterError("tendon statics: give tensions or displacements (one of them)")
    if displacements is not None and drive is None:
        raise ParameterError("tendon statics: displacements need a DisplacementDrive (k_t, pretension)")

    def extra(theta, lam):
        if tensions is not None:
            T = lam * np.maximum(_tensions(routing, tensions), 0.0)
            q = generalized_forces(rod, routing, theta, T)
            band, W = tendon_stiffness(rod, routing, theta, T)
        else:
            ln, _ = path_lengths(rod, routing, theta)
            T = drive.tensions(ln, lam * _f64(np.broadcast_to(displacements, (routing.m,))))
            q = generalized_forces(rod, routing, theta, T)
            band, W = tendon_stiffness(rod, routing, theta, T, drive)
        return q, -(banded_to_dense(band) + W.T @ W)

    return static_equilibrium(rod, extra=extra, **kwargs)


def actuator_statics(rod, inputs=None, routing: Routing | None = None, drive: DisplacementDrive | None = None,
                     **kwargs) -> np.ndarray:
    """Equilibrium link angles (N,) rad of a planar rod under constant inputs in actuator order
    (what `rodrun statics --input` gives): point moments (m,) N m without a routing, tensions (m,) N
    >= 0 with one, pull displacements (m,) m with its drive; None = zero inputs. kwargs go to
    rodrun.analysis.static_equilibrium."""
    from .analysis import static_equilibrium

    u = actuator_inputs(rod.m if routing is None else routing.m, inputs,
                        tensions=routing is not None and drive is None)
    if routing is None:
        return static_equilibrium(rod, u=u, **kwargs)
    if drive is not None:
        return tendon_statics(rod, routing, displacements=u, drive=drive, **kwargs)
    return tendon_statics(rod, routing, tensions=u, **kwargs)


def actuator_inputs(m: int, inputs, tensions: bool) -> np.ndarray:
    """Constant inputs (m,) in actuator order (None: zero), checked: m finite values, tensions >= 0 N."""
    u = np.zeros(m) if inputs is None else np.asarray(inputs, float).reshape(-1)
    if u.shape != (m,) or not np.all(np.isfinite(u)):
        raise ParameterError(f"--input: needs {m} finite values (one per actuator), got {np.asarray(inputs).tolist()}")
    if tensions and np.any(u < 0):
        raise ParameterError(f"--input: tendon tensions must be >= 0 N (a tendon never pushes), got {u.tolist()}")
    return u


# ------------------------------------------------------------------ bounded allocation
def bounded_allocation(J, a, u_ref, lo, hi, beta: float) -> tuple[np.ndarray, np.ndarray, int]:
    """u = argmin |J u - a|^2 + beta |u - u_ref|^2 subject to lo <= u <= hi (exact, active set).

    J (my, m), a (my,), u_ref, lo, hi (m,); beta > 0 is the damping of eq. (13) (the coefficient
    of I in its normal equations, the spec's controller.beta). Without an active bound this is
    u_ref + (J^T J + beta I)^-1 J^T (a - J u_ref). Returns u (m,), state (m,) int8 (-1 at T_min,
    +1 at T_max, 0 free), and the active-set iterations.
    """
    J = _f64(np.atleast_2d(J))
    m = J.shape[1]
    a, u_ref, lo, hi = (_f64(np.broadcast_to(np.asarray(x, float), (n,))) for x, n in
                        ((a, J.shape[0]), (u_ref, m), (lo, m), (hi, m)))
    if not beta > 0:
        raise ParameterError(f"controller.beta must be > 0 for bounded (tendon) inputs, got {beta!r}")
    if np.any(lo > hi):
        raise ParameterError(f"allocation bounds: lower {lo.tolist()} above upper {hi.tolist()}")
    u, state = np.empty(m), np.empty(m, np.int8)
    it = _tk.bounded_allocation(J, a, u_ref, lo, hi, float(beta), u, state, np.empty(_tk.alloc_work_size(m)),
                                np.empty(m, np.int64))
    if it < 0:
        raise ParameterError("bounded allocation failed (" + ("a free block not positive definite" if it == -1
                             else "no convergence in the iteration limit") + ")")
    return u, state, int(it)
