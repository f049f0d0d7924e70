"""Planar discrete Kirchhoff rod in maximal coordinates (paper section II).

Unknowns of the KKT system (eq. 11) are interleaved per link: for link i
(1-based, 0-based j = i - 1) the block is ``[lambda_i (2), p_i (2),
theta_i (1)]`` at indices ``5 j .. 5 j + 4``; rows are ordered the same way
(constraint i, momentum of node i, moment of link i). The matrix is then block
tridiagonal (links couple only to their neighbours), and ``KKTFactor`` solves
it exactly in O(N) by a recursion over the chain (rodrun.kernels), with or
without the implicit stiffness/damping term of the integrators.

Sign convention: ``lambda = -n`` (the paper's internal force n of eq. 7 with
the constraint phi_i = h t_i - p_i + p_{i-1} of eq. 10), so ``n_i = -lambda_i``.

Every numerical function has one implementation, the kernel in rodrun.kernels;
the functions here shape the arguments and results.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import kernels as _kern
from .errors import ParameterError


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
    """w = c b + c^2 k of the implicit theta-theta term w Kt (see KKTFactor)."""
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
    1-based link numbers receiving the point moments u (matrix B of eq. 11); None (the default)
    = the paper's placement for any N: the tip link and the mid link (link round(N/2), ties up).
    gravity: in-plane acceleration (m/s^2).
    """

    EI: float = 0.14
    BI: float = 0.003
    rhoA: float = 0.8
    rhoI: float = 0.0
    L: float = 0.275
    N: int = 20
    base: tuple[float, float, float] = (0.0, 0.0, np.pi / 2)
    actuators: tuple[int, ...] | None = None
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
        acts = tuple(self.actuators) if self.actuators is not None else (
            (self.N, (self.N + 1) // 2) if self.N > 1 else (1,))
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
    p = np.empty((rod.N + 1, 2))
    _kern.node_positions(_vector_arg(rod, theta), rod.structure.consts, rod.base[0], rod.base[1], p)
    return p


def node_velocities(rod: RodParams, theta: np.ndarray, theta_dot: np.ndarray) -> np.ndarray:
    """Node velocities pdot_0..pdot_N, (N+1, 2) m/s, eq. (6) differentiated (base at rest)."""
    v = np.empty((rod.N + 1, 2))
    _kern.node_velocities(_vector_arg(rod, theta), _vector_arg(rod, theta_dot), rod.structure.consts, v)
    return v


def mass_times(rod: RodParams, theta: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Reduced mass matrix times v: M_eff(theta) v = T^T M T v, O(N).

    T (3N x N) maps link rates to maximal velocities; v is (N,) or (N, k).
    """
    v = np.asarray(v, dtype=np.float64)
    V = _f64(v if v.ndim == 2 else v.reshape(-1, 1))
    if V.shape[0] != rod.N:
        raise ValueError(f"mass_times: v must have {rod.N} rows, got shape {v.shape}")
    out = np.empty(V.shape)
    st = rod.structure
    _kern.mass_times(_vector_arg(rod, theta), V, st.consts, st.node_mass, out)
    return out if v.ndim == 2 else out[:, 0]


def stiffness_times(rod: RodParams, x: np.ndarray, coeff: float) -> np.ndarray:
    """coeff * Kt x, with Kt = tridiag(-1, 2, -1) and Kt[N-1, N-1] = 1 (eqs. 7-8)."""
    x = np.asarray(x, dtype=np.float64)
    X = _f64(x if x.ndim == 2 else x.reshape(-1, 1))
    if X.shape[0] != rod.N:
        raise ValueError(f"stiffness_times: x must have {rod.N} rows, got shape {x.shape}")
    out = np.empty(X.shape)
    _kern.stiffness_times(X, float(coeff), out)
    return out if x.ndim == 2 else out[:, 0]


def joint_matrix(N: int) -> np.ndarray:
    """Dense Kt (N x N) of stiffness_times (tests, modal analysis)."""
    Kt = 2.0 * np.eye(N) - np.eye(N, k=1) - np.eye(N, k=-1)
    Kt[-1, -1] = 1.0
    return Kt


# ------------------------------------------------------------------ KKT system
class _KKTStructure:
    """Index maps and constants of one rod's KKT system in the kernels' packed form."""

    def __init__(self, rod: RodParams) -> None:
        N = rod.N
        self.N = N
        self.n = 5 * N
        j = np.arange(N)
        self.lam = np.stack([5 * j, 5 * j + 1], axis=1)  # (N, 2)
        self.p = np.stack([5 * j + 2, 5 * j + 3], axis=1)  # (N, 2)
        self.th = 5 * j + 4  # (N,)
        self.gravity_force = np.outer(rod.node_mass, rod.gravity)  # (N, 2) N
        B = np.zeros((N, rod.m))
        for col, link in enumerate(rod.actuators):
            B[link - 1, col] = 1.0
        self.B = B  # (N, m), theta rows of the B matrix of eq. (11)
        # constants in the kernels' packed form (rodrun.kernels.H, K, B, J, THETA0)
        self.consts = np.array([rod.h, rod.k, rod.b, rod.J, rod.base[2]])
        self._base = rod.base
        self.node_mass = np.ascontiguousarray(rod.node_mass)
        self.act = np.array(rod.actuators, dtype=np.int64) - 1  # 0-based actuated links

    @cached_property
    def pack(self):
        """The rod in the planar kernel set's record (rodrun.kernels.rods contract)."""
        return _kern.PlanarRod(self.consts, self.node_mass, self.gravity_force, self.B, np.array(self._base))


def _singular(info: int) -> np.linalg.LinAlgError:
    return np.linalg.LinAlgError(f"KKT matrix is singular (pivot of link {info} is not positive)")


class KKTFactor:
    """O(N) factorization of the KKT matrix of eq. (11) at theta; solve() takes several right-hand sides.

    ``implicit`` = c adds (c b + c^2 k) Kt to the theta-theta block: the
    linearly-implicit treatment of stiffness and damping over a step of size c.
    ``fac`` (N, kernels.NF) holds the recursion's per-link factors (rodrun.kernels).
    """

    __slots__ = ("rod", "theta", "implicit", "fac")

    def __init__(self, rod: RodParams, theta: np.ndarray, implicit: float = 0.0) -> None:
        st = rod.structure
        self.rod = rod
        self.theta = theta = _vector_arg(rod, theta)
        self.implicit = implicit
        self.fac = np.empty((rod.N, _kern.NF))
        info = _kern.kkt_factor(theta, st.consts, st.node_mass, _implicit_weight(rod, implicit), self.fac)
        if info != 0:
            raise _singular(info)

    @classmethod
    def _wrap(cls, rod: RodParams, theta: np.ndarray, implicit: float, fac: np.ndarray) -> "KKTFactor":
        """A factor a fused kernel already computed into fac (e.g. ros2_advance's stage-1 sweep)."""
        self = object.__new__(cls)
        self.rod, self.theta, self.implicit, self.fac = rod, theta, implicit, fac
        return self

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """Solve for (5N,) or (5N, k) right-hand sides in the interleaved ordering (never in place)."""
        rhs = np.asarray(rhs, dtype=np.float64)
        n = 5 * self.rod.N
        if rhs.ndim not in (1, 2) or rhs.shape[0] != n:
            raise ValueError(f"KKTFactor.solve: right-hand side must have {n} rows, got shape {rhs.shape}")
        X = rhs.reshape(1, n).copy() if rhs.ndim == 1 else rhs.T.copy()  # (k, 5N): one contiguous RHS per row
        _kern.kkt_solve(self.fac, X)
        return X[0] if rhs.ndim == 1 else X.T

    def solve_theta(self, b: np.ndarray) -> np.ndarray:
        """theta-part of the solution for a right-hand side b (N,) or (N, k) on the theta rows only.

        Returns (M_eff + P)^{-1} b with P the implicit theta-theta term.
        """
        b = np.asarray(b, dtype=np.float64)
        N = self.rod.N
        k = 1 if b.ndim == 1 else b.shape[1]
        X = np.zeros((k, N, 5))
        X[:, :, 4] = b.reshape(N, k).T
        X = X.reshape(k, 5 * N)
        _kern.kkt_solve(self.fac, X)
        th = X[:, 4::5]
        return th[0].copy() if b.ndim == 1 else th.T.copy()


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
    st = rod.structure
    ua, fa, la, ea = _load_args(rod, u, f_ext, l_ext, theta_extra)
    r = np.empty(st.n)
    _kern.kkt_rhs(_vector_arg(rod, theta), _vector_arg(rod, theta_dot), st.consts, st.gravity_force, st.B,
                  ua, fa, la, ea, r)
    return r


class Accelerations:
    """Solution of eq. (11): theta_ddot (N,) rad/s^2, p_ddot (N, 2) m/s^2 of nodes 1..N,
    lam (N, 2) N (internal link forces, n_i = -lam_i): views of the interleaved solution
    ``z`` (N, 5), taken when read (constructing this costs one attribute)."""

    __slots__ = ("z",)

    def __init__(self, z: np.ndarray) -> None:
        self.z = z

    @property
    def theta_ddot(self) -> np.ndarray:
        return self.z[:, 4]

    @property
    def p_ddot(self) -> np.ndarray:
        return self.z[:, 2:4]

    @property
    def lam(self) -> np.ndarray:
        return self.z[:, 0:2]


def unpack(rod: RodParams, z: np.ndarray) -> Accelerations:
    """The interleaved solution z (5N,) as Accelerations."""
    return Accelerations(z.reshape(rod.N, 5))


def accelerations(rod: RodParams, theta, theta_dot, u=None, f_ext=None, l_ext=None) -> Accelerations:
    """Forward dynamics: the O(N) solve of eq. (11) (rhs, factorization and solve in one kernel call)."""
    st = rod.structure
    ua, fa, la, _ = _load_args(rod, u, f_ext, l_ext)
    zz = _kern.accelerations(_vector_arg(rod, theta), _vector_arg(rod, theta_dot), st.consts, st.node_mass,
                             st.gravity_force, st.B, ua, fa, la)
    if zz.shape[0] == 0:
        raise np.linalg.LinAlgError("KKT matrix is singular (a pivot of the O(N) elimination is not positive)")
    return Accelerations(zz)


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
