"""Planar discrete Kirchhoff rod in maximal coordinates (paper section II).

Unknowns of the KKT system (eq. 11) are interleaved per link so the matrix is
banded: for link i (1-based, 0-based j = i - 1) the block is
``[lambda_i (2), p_i (2), theta_i (1)]`` at indices ``5 j .. 5 j + 4``; rows
are ordered the same way (constraint i, momentum of node i, moment of link i).
With the implicit stiffness/damping term the half-bandwidth is 5, so one LU
factorization with partial pivoting (LAPACK ``dgbtrf``) costs O(N).

Sign convention: ``lambda = -n`` (the paper's internal force n of eq. 7 with
the constraint phi_i = h t_i - p_i + p_{i-1} of eq. 10), so ``n_i = -lambda_i``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.linalg import lapack

from . import kernels as _kern
from .errors import ParameterError

KL = KU = 5  # half-bandwidths of the interleaved KKT matrix
_LDAB = 2 * KL + KU + 1  # LAPACK band storage rows (kl extra rows for pivoting fill)
# Each public numerical function below has two implementations with the same arithmetic:
# compiled kernels (rodrun.kernels, when kernels.ENABLED) and the numpy/LAPACK reference
# (_*_reference), which the tests compare and RODRUN_NO_JIT=1 selects.


def _f64(x) -> np.ndarray:
    """x as a C-contiguous float64 array (no copy when it already is one): the kernels' only type."""
    return np.ascontiguousarray(x, dtype=np.float64)


def _vector_arg(rod: "RodParams", x) -> np.ndarray:
    """theta / theta_dot (N,) for a kernel; anything else fails loudly (kernels do not bounds-check)."""
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.shape != (rod.N,):
        raise ValueError(f"expected a link vector of shape ({rod.N},), got shape {a.shape}")
    return a


def _load_args(rod: "RodParams", u, f_ext, l_ext, extra=None):
    """Optional loads as kernel arguments: (m,), (N, 2), (N,), (N,) arrays, empty when absent.

    Broadcasting follows the reference's numpy arithmetic (e.g. one (2,) force on every node).
    """
    N = rod.N
    if u is None:
        ua = _kern.EMPTY1
    else:
        ua = np.ascontiguousarray(u, dtype=np.float64)
        if ua.shape != (rod.m,):
            raise ValueError(f"u must hold {rod.m} actuator moments, got shape {ua.shape}")
    fa = _kern.EMPTY2 if f_ext is None else _broadcast(f_ext, (N, 2))
    la = _kern.EMPTY1 if l_ext is None else _broadcast(l_ext, (N,))
    ea = _kern.EMPTY1 if extra is None else _broadcast(extra, (N,))
    return ua, fa, la, ea


def _broadcast(x, shape) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != shape:
        a = np.broadcast_to(a, shape)
    return np.ascontiguousarray(a)


def _implicit_weight(rod: "RodParams", implicit: float) -> float:
    """w = c b + c^2 k of the implicit theta-theta term (see assemble_banded)."""
    return implicit * rod.b + implicit * implicit * rod.k


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ParameterError(f"{name} must be a positive finite number, got {value!r}")
    return value


def _non_negative(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value < 0:
        raise ParameterError(f"{name} must be a non-negative finite number, got {value!r}")
    return value


def _is_whole(value) -> bool:
    """True for an integral number (not bool, NaN or inf)."""
    if isinstance(value, bool):
        return False
    try:
        f = float(value)
    except (TypeError, ValueError):
        return False
    return bool(np.isfinite(f)) and f == int(f)


@dataclass(frozen=True)
class RodParams:
    """Constants of one discrete rod (paper Table I); validated on construction.

    EI: N m^2, BI: N m^2 s (Kelvin-Voigt damping, eq. 3), rhoA: kg/m, rhoI: kg m,
    L: m, N: links. base: clamped pose (x m, y m, theta_0 rad). actuators:
    1-based link numbers receiving the point moments u (matrix B of eq. 11).
    gravity: in-plane acceleration (m/s^2).
    """

    EI: float = 0.14
    BI: float = 0.003
    rhoA: float = 0.8
    rhoI: float = 0.0
    L: float = 0.275
    N: int = 20
    base: tuple[float, float, float] = (0.0, 0.0, np.pi / 2)
    actuators: tuple[int, ...] = (20, 10)
    gravity: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen)
        if not _is_whole(self.N) or int(self.N) < 1:
            raise ParameterError(f"N must be an integer >= 1, got {self.N!r}")
        set_("N", int(self.N))
        set_("EI", _positive("EI", self.EI))
        set_("rhoA", _positive("rhoA", self.rhoA))
        set_("L", _positive("L", self.L))
        set_("BI", _non_negative("BI", self.BI))
        set_("rhoI", _non_negative("rhoI", self.rhoI))
        base = tuple(float(b) for b in np.ravel(self.base))
        if len(base) != 3 or not all(np.isfinite(base)):
            raise ParameterError(f"base must be (x, y, theta_0) finite, got {self.base!r}")
        set_("base", base)
        g = tuple(float(v) for v in np.ravel(self.gravity))
        if len(g) != 2 or not all(np.isfinite(g)):
            raise ParameterError(f"gravity must be an in-plane vector (gx, gy), got {self.gravity!r}")
        set_("gravity", g)
        acts = tuple(self.actuators)
        if len(acts) < 1:
            raise ParameterError("actuators must name at least one link, got []")
        for a in acts:
            if not _is_whole(a) or not 1 <= int(a) <= self.N:
                raise ParameterError(f"actuators: link {a!r} is not in 1..N = 1..{self.N}")
        if len(set(int(a) for a in acts)) != len(acts):
            raise ParameterError(f"actuators: duplicate links in {list(acts)}")
        set_("actuators", tuple(int(a) for a in acts))

    # ---- derived constants (eq. 7) ----
    @cached_property
    def h(self) -> float:
        """Link length L/N (m)."""
        return self.L / self.N

    @cached_property
    def m(self) -> int:
        """Number of actuators."""
        return len(self.actuators)

    @cached_property
    def k(self) -> float:
        """Joint stiffness EI/h (N m/rad)."""
        return self.EI / self.h

    @cached_property
    def b(self) -> float:
        """Joint damping BI/h (N m s/rad)."""
        return self.BI / self.h

    @cached_property
    def J(self) -> float:
        """Link rotary inertia h rhoI (kg m^2)."""
        return self.h * self.rhoI

    @cached_property
    def node_mass(self) -> np.ndarray:
        """(N,) kg, nodes 1..N: h rhoA, with half of it at the free tip (eq. 8)."""
        mass = np.full(self.N, self.h * self.rhoA)
        mass[-1] *= 0.5
        return mass

    @cached_property
    def structure(self) -> "_KKTStructure":
        return _KKTStructure(self)

    def replace(self, **changes) -> "RodParams":
        from dataclasses import replace

        return replace(self, **changes)


# ------------------------------------------------------------------ kinematics
def tangents(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.cos(theta), np.sin(theta)


def node_positions(rod: RodParams, theta: np.ndarray) -> np.ndarray:
    """Node positions p_0..p_N, (N+1, 2) m, by the recursion of eq. (6)."""
    if _kern.ENABLED:
        p = np.empty((rod.N + 1, 2))
        _kern.node_positions(_vector_arg(rod, theta), rod.structure.consts, rod.base[0], rod.base[1], p)
        return p
    return _node_positions_reference(rod, theta)


def _node_positions_reference(rod: RodParams, theta: np.ndarray) -> np.ndarray:
    c, s = tangents(theta)
    p = np.empty((rod.N + 1, 2))
    p[0] = rod.base[:2]
    p[1:, 0] = rod.base[0] + rod.h * np.cumsum(c)
    p[1:, 1] = rod.base[1] + rod.h * np.cumsum(s)
    return p


def node_velocities(rod: RodParams, theta: np.ndarray, theta_dot: np.ndarray) -> np.ndarray:
    """Node velocities pdot_0..pdot_N, (N+1, 2) m/s, eq. (6) differentiated (base at rest)."""
    if _kern.ENABLED:
        v = np.empty((rod.N + 1, 2))
        _kern.node_velocities(_vector_arg(rod, theta), _vector_arg(rod, theta_dot), rod.structure.consts, v)
        return v
    return _node_velocities_reference(rod, theta, theta_dot)


def _node_velocities_reference(rod: RodParams, theta: np.ndarray, theta_dot: np.ndarray) -> np.ndarray:
    c, s = tangents(theta)
    v = np.zeros((rod.N + 1, 2))
    v[1:, 0] = -rod.h * np.cumsum(s * theta_dot)
    v[1:, 1] = rod.h * np.cumsum(c * theta_dot)
    return v


def mass_times(rod: RodParams, theta: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Reduced mass matrix times v: M_eff(theta) v = T^T M T v, O(N).

    T (3N x N) maps link rates to maximal velocities; v is (N,) or (N, k).
    """
    if _kern.ENABLED:
        v = np.asarray(v, dtype=np.float64)
        V = _f64(v if v.ndim == 2 else v.reshape(-1, 1))
        if V.shape[0] != rod.N:
            raise ValueError(f"mass_times: v must have {rod.N} rows, got shape {v.shape}")
        out = np.empty(V.shape)
        st = rod.structure
        _kern.mass_times(_vector_arg(rod, theta), V, st.consts, st.node_mass, out)
        return out if v.ndim == 2 else out[:, 0]
    return _mass_times_reference(rod, theta, v)


def _mass_times_reference(rod: RodParams, theta: np.ndarray, v: np.ndarray) -> np.ndarray:
    c, s = tangents(theta)
    h = rod.h
    v2 = v if v.ndim == 2 else v[:, None]
    vx = -h * np.cumsum(s[:, None] * v2, axis=0)  # node velocities from link rates
    vy = h * np.cumsum(c[:, None] * v2, axis=0)
    mx = rod.node_mass[:, None] * vx
    my = rod.node_mass[:, None] * vy
    # T^T: link j collects the momentum of all nodes i >= j
    rx = np.cumsum(mx[::-1], axis=0)[::-1]
    ry = np.cumsum(my[::-1], axis=0)[::-1]
    out = h * (-s[:, None] * rx + c[:, None] * ry) + rod.J * v2
    return out if v.ndim == 2 else out[:, 0]


def stiffness_times(rod: RodParams, x: np.ndarray, coeff: float) -> np.ndarray:
    """coeff * Kt x, with Kt = tridiag(-1, 2, -1) and Kt[N-1, N-1] = 1 (eqs. 7-8)."""
    if _kern.ENABLED:
        x = np.asarray(x, dtype=np.float64)
        X = _f64(x if x.ndim == 2 else x.reshape(-1, 1))
        if X.shape[0] < 1:
            raise ValueError("stiffness_times: x must have at least one row")
        out = np.empty(X.shape)
        _kern.stiffness_times(X, float(coeff), out)
        return out if x.ndim == 2 else out[:, 0]
    return _stiffness_times_reference(rod, x, coeff)


def _stiffness_times_reference(rod: RodParams, x: np.ndarray, coeff: float) -> np.ndarray:
    x2 = x if x.ndim == 2 else x[:, None]
    out = 2.0 * x2
    out[-1] = x2[-1]
    out[1:] -= x2[:-1]
    out[:-1] -= x2[1:]
    out *= coeff
    return out if x.ndim == 2 else out[:, 0]


def joint_matrix(N: int) -> np.ndarray:
    """Dense Kt (N x N) of stiffness_times (tests, modal analysis)."""
    Kt = 2.0 * np.eye(N) - np.eye(N, k=1) - np.eye(N, k=-1)
    Kt[-1, -1] = 1.0
    return Kt


# ------------------------------------------------------------------ KKT system
class _KKTStructure:
    """Index maps and the constant part of the banded KKT matrix of one rod."""

    def __init__(self, rod: RodParams) -> None:
        N = rod.N
        self.n = n = 5 * N
        j = np.arange(N)
        self.lam = np.stack([5 * j, 5 * j + 1], axis=1)  # (N, 2)
        self.p = np.stack([5 * j + 2, 5 * j + 3], axis=1)  # (N, 2)
        self.th = 5 * j + 4  # (N,)

        def flat(r, c):
            r = np.asarray(r)
            c = np.asarray(c)
            return (KL + KU + r - c) * n + c

        rows, cols, vals = [], [], []

        def sym(r, c, v):
            rows.extend([r, c]), cols.extend([c, r]), vals.extend([v, v])

        # -I on (lambda_i, p_i): d phi_i / d p_i
        for a in range(2):
            sym(self.lam[:, a], self.p[:, a], np.full(N, -1.0))
            # +I on (lambda_i, p_{i-1}), i >= 2
            sym(self.lam[1:, a], self.p[:-1, a], np.ones(N - 1))
        rows.append(self.p[:, 0]), cols.append(self.p[:, 0]), vals.append(rod.node_mass)
        rows.append(self.p[:, 1]), cols.append(self.p[:, 1]), vals.append(rod.node_mass)
        template = np.zeros((_LDAB, n))
        template.flat[flat(np.concatenate(rows), np.concatenate(cols))] = np.concatenate(vals)
        template.flat[flat(self.th, self.th)] = rod.J
        self.template = np.asfortranarray(template)
        self.gravity_force = np.outer(rod.node_mass, rod.gravity)  # (N, 2) N
        # state-dependent entries: (lambda_i, theta_i) = h (-sin, cos), both triangles
        self.geo_x = np.concatenate([flat(self.lam[:, 0], self.th), flat(self.th, self.lam[:, 0])])
        self.geo_y = np.concatenate([flat(self.lam[:, 1], self.th), flat(self.th, self.lam[:, 1])])
        # theta-theta block: diagonal and first off-diagonals (links i, i+1)
        self.th_diag = flat(self.th, self.th)
        self.th_off = np.concatenate([flat(self.th[:-1], self.th[1:]), flat(self.th[1:], self.th[:-1])])
        self.kt_diag = np.full(N, 2.0)
        self.kt_diag[-1] = 1.0
        B = np.zeros((N, rod.m))
        for col, link in enumerate(rod.actuators):
            B[link - 1, col] = 1.0
        self.B = B  # (N, m), theta rows of the B matrix of eq. (11)
        # constants in the kernels' packed form (rodrun.kernels.H, K, B, J, THETA0)
        self.consts = np.array([rod.h, rod.k, rod.b, rod.J, rod.base[2]])
        self.node_mass = np.ascontiguousarray(rod.node_mass)
        self.act = np.array(rod.actuators, dtype=np.int64) - 1  # 0-based actuated links


def assemble_banded(rod: RodParams, theta: np.ndarray, implicit: float = 0.0) -> np.ndarray:
    """Banded KKT matrix of eq. (11) in LAPACK gbtrf layout, (2 KL + KU + 1, 5N), Fortran order.

    ``implicit`` = c adds (c b + c^2 k) Kt to the theta-theta block: the
    linearly-implicit treatment of stiffness and damping over a step of size c.
    Entry (r, c) of the matrix lives at ab[KL + KU + r - c, c]; the
    state-dependent entries are written through strided views (fast).
    """
    if _kern.ENABLED:
        st = rod.structure
        abT = np.empty((st.n, _LDAB))
        _kern.assemble(abT, _vector_arg(rod, theta), st.consts, st.node_mass, _implicit_weight(rod, implicit))
        return abT.T
    return _assemble_banded_reference(rod, theta, implicit)


def _assemble_banded_reference(rod: RodParams, theta: np.ndarray, implicit: float = 0.0) -> np.ndarray:
    st = rod.structure
    ab = st.template.copy(order="F")
    h = rod.h
    hs = h * np.sin(theta)
    hc = h * np.cos(theta)
    d = KL + KU
    # (lambda_i, theta_i) = h (-sin, cos): rows 5j, 5j+1 vs column 5j+4, and the transposes
    ab[d - 4, 4::5] = -hs
    ab[d - 3, 4::5] = hc
    ab[d + 4, 0::5] = -hs
    ab[d + 3, 1::5] = hc
    w = _implicit_weight(rod, implicit)
    if w != 0.0:
        ab[d, 4::5] = rod.J + w * st.kt_diag
        if rod.N > 1:
            ab[d - 5, 9::5] = -w  # (theta_i, theta_{i+1})
            ab[d + 5, 4:-1:5] = -w  # (theta_{i+1}, theta_i)
    return ab


class KKTFactor:
    """LU factors of one banded KKT matrix; solve() takes several right-hand sides.

    lu (2 KL + KU + 1, 5N) Fortran-ordered and piv (5N,) int32 0-based are in
    LAPACK dgbtrf form on either path (the kernels port dgbtf2/dgbtrs); abT = lu.T
    is the C-ordered view the kernels take.
    """

    __slots__ = ("rod", "lu", "piv", "theta", "implicit", "abT")

    def __init__(self, rod: RodParams, theta: np.ndarray, implicit: float = 0.0) -> None:
        self.rod = rod
        self.theta = theta
        self.implicit = implicit
        if _kern.ENABLED:
            st = rod.structure
            abT = np.empty((st.n, _LDAB))
            piv = np.empty(st.n, dtype=np.int32)
            info = _kern.assemble_factor(
                abT, piv, _vector_arg(rod, theta), st.consts, st.node_mass, _implicit_weight(rod, implicit)
            )
            lu = abT.T
        else:
            lu, piv, info = lapack.dgbtrf(_assemble_banded_reference(rod, theta, implicit), KL, KU, overwrite_ab=1)
            abT = lu.T
        if info != 0:
            raise np.linalg.LinAlgError(f"KKT matrix is singular (dgbtrf info={info})")
        self.lu, self.piv, self.abT = lu, piv, abT

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """Solve for (5N,) or (5N, k) right-hand sides in the interleaved ordering."""
        if _kern.ENABLED:
            rhs = np.asarray(rhs, dtype=np.float64)
            n = self.abT.shape[0]
            if rhs.ndim not in (1, 2) or rhs.shape[0] != n:
                raise ValueError(f"KKTFactor.solve: right-hand side must have {n} rows, got shape {rhs.shape}")
            if rhs.ndim == 1:
                x = rhs.copy()
                _kern.gbtrs_vec(self.abT, self.piv, x)
                return x
            X = rhs.T.copy()  # (k, 5N) C-ordered: one contiguous right-hand side per row, never the caller's
            _kern.gbtrs(self.abT, self.piv, X)
            return X.T
        x, info = lapack.dgbtrs(self.lu, KL, KU, rhs, self.piv)
        if info != 0:
            raise np.linalg.LinAlgError(f"dgbtrs failed (info={info})")
        return x

    def solve_theta(self, b: np.ndarray) -> np.ndarray:
        """theta-part of the solution for a right-hand side b (N,) or (N, k) on the theta rows only.

        Returns (M_eff + P)^{-1} b with P the implicit theta-theta term (see assemble_banded).
        """
        st = self.rod.structure
        rhs = np.zeros((st.n,) + b.shape[1:])
        rhs[st.th] = b
        return self.solve(rhs)[st.th]


def _link_moments(rod: RodParams, theta, theta_dot, u, l_ext, out: np.ndarray) -> None:
    """Stiffness + damping moments (eqs. 7-8, theta_0 prescribed, base at rest) + B u + l_ext into out (N,)."""
    k, b = rod.k, rod.b
    # d_i = theta_i - theta_{i-1}; moment_i = -k d_i + k d_{i+1} (no d_{N+1}: free tip, eq. 8)
    d = np.empty(rod.N + 1)
    d[0] = theta[0] - rod.base[2]
    np.subtract(theta[1:], theta[:-1], out=d[1:-1])
    d[-1] = 0.0
    dd = np.empty(rod.N + 1)
    dd[0] = theta_dot[0]
    np.subtract(theta_dot[1:], theta_dot[:-1], out=dd[1:-1])
    dd[-1] = 0.0
    d *= k
    dd *= b
    d += dd
    np.subtract(d[1:], d[:-1], out=out)
    if u is not None:
        for col, link in enumerate(rod.actuators):
            out[link - 1] += u[col]
    if l_ext is not None:
        out += l_ext


def generalized_forces(
    rod: RodParams,
    theta: np.ndarray,
    theta_dot: np.ndarray,
    u: np.ndarray | None = None,
    f_ext: np.ndarray | None = None,
    l_ext: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right-hand side blocks of eq. (11): node forces (N, 2), link moments (N,), gamma (N, 2).

    Link moments include stiffness and damping (eqs. 7-8, theta_0 and its rate
    prescribed by the base), B u, and l_ext (N,). Node forces are gravity
    plus f_ext (N, 2) on nodes 1..N.
    """
    r = kkt_rhs(rod, theta, theta_dot, u, f_ext, l_ext).reshape(rod.N, 5)
    return r[:, 2:4].copy(), r[:, 4].copy(), r[:, 0:2].copy()


def kkt_rhs(rod: RodParams, theta, theta_dot, u=None, f_ext=None, l_ext=None, theta_extra=None) -> np.ndarray:
    """Interleaved right-hand side [F; gamma] + [B; 0] u of eq. (11), (5N,).

    Per link i the rows are [gamma_i (2), force on node i (2), moment on link i].
    gamma_i = h theta_dot_i^2 (cos, sin) (base at rest, so p0_ddot = 0).
    theta_extra (N,) is added to the theta rows (used by implicit steps).
    """
    if _kern.ENABLED:
        st = rod.structure
        ua, fa, la, ea = _load_args(rod, u, f_ext, l_ext, theta_extra)
        r = np.empty(st.n)
        _kern.kkt_rhs(_vector_arg(rod, theta), _vector_arg(rod, theta_dot), st.consts, st.gravity_force, st.act,
                      ua, fa, la, ea, r)
        return r
    return _kkt_rhs_reference(rod, theta, theta_dot, u, f_ext, l_ext, theta_extra)


def _kkt_rhs_reference(rod: RodParams, theta, theta_dot, u=None, f_ext=None, l_ext=None, theta_extra=None):
    N = rod.N
    r = np.empty((N, 5))
    w2 = rod.h * theta_dot * theta_dot
    np.multiply(w2, np.cos(theta), out=r[:, 0])
    np.multiply(w2, np.sin(theta), out=r[:, 1])
    if f_ext is None:
        r[:, 2:4] = rod.structure.gravity_force
    else:
        np.add(rod.structure.gravity_force, f_ext, out=r[:, 2:4])
    moment = np.empty(N)
    _link_moments(rod, theta, theta_dot, u, l_ext, moment)
    if theta_extra is not None:
        moment += theta_extra
    r[:, 4] = moment
    return r.reshape(-1)


@dataclass(frozen=True)
class Accelerations:
    """Solution of eq. (11): theta_ddot (N,) rad/s^2, p_ddot (N, 2) m/s^2 of nodes 1..N,
    lam (N, 2) N (internal link forces, n_i = -lam_i)."""

    theta_ddot: np.ndarray
    p_ddot: np.ndarray
    lam: np.ndarray


def unpack(rod: RodParams, z: np.ndarray) -> Accelerations:
    st = rod.structure
    return Accelerations(theta_ddot=z[st.th], p_ddot=z[st.p], lam=z[st.lam])


def accelerations(rod: RodParams, theta, theta_dot, u=None, f_ext=None, l_ext=None) -> Accelerations:
    """Forward dynamics: one banded factorization and solve of eq. (11)."""
    theta = np.asarray(theta, dtype=float)
    theta_dot = np.asarray(theta_dot, dtype=float)
    z = KKTFactor(rod, theta).solve(kkt_rhs(rod, theta, theta_dot, u, f_ext, l_ext))
    return unpack(rod, z)


# ------------------------------------------------------------------ energy
def energy(rod: RodParams, theta, theta_dot) -> float:
    """Total mechanical energy (J): kinetic + elastic (eq. 10) + gravitational."""
    v = node_velocities(rod, theta, theta_dot)[1:]
    p = node_positions(rod, theta)[1:]
    T = 0.5 * np.sum(rod.node_mass * np.sum(v * v, axis=1)) + 0.5 * rod.J * np.sum(theta_dot**2)
    d = np.diff(theta, prepend=rod.base[2])
    V = 0.5 * rod.k * np.sum(d * d) - np.sum(rod.node_mass * (p @ np.asarray(rod.gravity)))
    return float(T + V)


def energy_rate(rod: RodParams, theta, theta_dot, acc: Accelerations) -> float:
    """dE/dt (W) from the state and the accelerations of eq. (11)."""
    v = node_velocities(rod, theta, theta_dot)[1:]
    g = np.asarray(rod.gravity)
    d = np.diff(theta, prepend=rod.base[2])
    dV = rod.k * d
    dV[:-1] -= rod.k * d[1:]
    return float(
        np.sum(rod.node_mass * np.sum(v * acc.p_ddot, axis=1))
        + rod.J * theta_dot @ acc.theta_ddot
        + dV @ theta_dot
        - np.sum(rod.node_mass * (v @ g))
    )
