"""The spatial (3D) discrete Kirchhoff rod (issue 19): constants, state helpers and the KKT solve.

The model and its conventions are in rodrun.spatial.kernels' docstring (the one implementation of
its arithmetic); this module validates the constants, shapes arguments and results. State: unit
quaternions ``q`` (N, 4), (w, x, y, z), body -> world, and body angular velocities ``om`` (N, 3)
(components in each link's material frame d1, d2, d3). Links 1..N, nodes 0..N as in the paper;
arrays are 0-based.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..errors import ParameterError
from ..model import _is_whole, _non_negative, _positive, lumped_node_mass
from . import kernels as _k

#: Body axes of the default actuators: both bending axes (d1, d2) at the tip link and the mid link.
BENDING_AXES = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))


def _vec3(name: str, value) -> tuple[float, float, float]:
    v = tuple(float(x) for x in np.ravel(np.asarray(value, dtype=float)))
    if len(v) != 3 or not all(np.isfinite(v)):
        raise ParameterError(f"{name} must be a finite 3-vector [x, y, z], got {value!r}")
    return v


def default_normal(direction) -> np.ndarray:
    """The documented default material d1 for a base tangent: +z made perpendicular to it, or +x when
    the tangent is within ~26 deg of the z axis (|t_z| > 0.9). +x gives d1 = +z: in-plane bending of a
    rod in the x-y plane is about d1."""
    t = np.asarray(direction, float) / np.linalg.norm(direction)
    ref = np.array([1.0, 0.0, 0.0]) if abs(t[2]) > 0.9 else np.array([0.0, 0.0, 1.0])
    n = ref - (ref @ t) * t
    return n / np.linalg.norm(n)


def quat_from_matrix(Rm) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    Rm = np.asarray(Rm, float)
    tr = np.trace(Rm)
    i = int(np.argmax([tr, Rm[0, 0], Rm[1, 1], Rm[2, 2]]))
    if i == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [0.25 * s, (Rm[2, 1] - Rm[1, 2]) / s, (Rm[0, 2] - Rm[2, 0]) / s, (Rm[1, 0] - Rm[0, 1]) / s]
    elif i == 1:
        s = 2.0 * np.sqrt(1.0 + Rm[0, 0] - Rm[1, 1] - Rm[2, 2])
        q = [(Rm[2, 1] - Rm[1, 2]) / s, 0.25 * s, (Rm[0, 1] + Rm[1, 0]) / s, (Rm[0, 2] + Rm[2, 0]) / s]
    elif i == 2:
        s = 2.0 * np.sqrt(1.0 - Rm[0, 0] + Rm[1, 1] - Rm[2, 2])
        q = [(Rm[0, 2] - Rm[2, 0]) / s, (Rm[0, 1] + Rm[1, 0]) / s, 0.25 * s, (Rm[1, 2] + Rm[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 - Rm[0, 0] - Rm[1, 1] + Rm[2, 2])
        q = [(Rm[1, 0] - Rm[0, 1]) / s, (Rm[0, 2] + Rm[2, 0]) / s, (Rm[1, 2] + Rm[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_matrix(q) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4)."""
    q = np.asarray(q, float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def quat_mul(a, b) -> np.ndarray:
    a, b = np.asarray(a, float), np.asarray(b, float)
    a0, a1, a2, a3 = np.moveaxis(a, -1, 0)
    b0, b1, b2, b3 = np.moveaxis(b, -1, 0)
    return np.stack([a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3, a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
                     a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1, a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0], -1)


def quat_from_rotvec(v) -> np.ndarray:
    v = np.asarray(v, float)
    t = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(t > 1e-12, np.sin(0.5 * t) / np.where(t > 0, t, 1.0), 0.5)
    return np.concatenate([np.cos(0.5 * t), s * v], -1)


@dataclass(frozen=True)
class SpatialRod:
    """Constants of one spatial discrete rod; validated on construction.

    EI1, EI2 (bending about d1, d2), GJ (torsion): N m^2; BI, BJ: N m^2 s (Kelvin-Voigt); rhoA kg/m;
    rhoI, rhoJ: kg m (rotary inertia per length about a bending axis and about the tangent; rhoJ > 0);
    L m; N links. base_position (3,) m, base_direction (3,) the clamped tangent d3, base_normal (3,)
    the base's d1 (made perpendicular to the tangent; None = :func:`default_normal`). gravity (3,)
    m/s^2. actuators: follower point moments, ((link 1..N, (a1, a2, a3) unit axis in the link's
    frame), ...); None = both bending axes at the tip and the mid link (link round(N/2), ties up),
    in the order tip d1, tip d2, mid d1, mid d2.
    """

    EI1: float = 0.14
    EI2: float = 0.14
    GJ: float = 0.14 / 1.3
    BI: float = 0.003
    BJ: float = 0.003 / 1.3
    rhoA: float = 0.8
    rhoI: float = 1e-6
    rhoJ: float = 2e-6
    L: float = 0.275
    N: int = 20
    base_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    base_normal: tuple[float, float, float] | None = None
    gravity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    actuators: tuple | None = None

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen)
        if not _is_whole(self.N) or int(self.N) < 1:
            raise ParameterError(f"N must be an integer >= 1, got {self.N!r}")
        set_("N", int(self.N))
        for name in ("EI1", "EI2", "GJ", "rhoA", "L"):
            set_(name, _positive(name, getattr(self, name)))
        for name in ("BI", "BJ", "rhoI"):
            set_(name, _non_negative(name, getattr(self, name)))
        rhoJ = float(self.rhoJ)
        if not np.isfinite(rhoJ) or rhoJ <= 0:
            raise ParameterError(f"rhoJ must be > 0 (twist has no other inertia; give rhoJ or rhoI), got {self.rhoJ!r}")
        set_("rhoJ", rhoJ)
        set_("base_position", _vec3("base.position", self.base_position))
        d = np.array(_vec3("base.direction", self.base_direction))
        if np.linalg.norm(d) < 1e-12:
            raise ParameterError(f"base.direction must be a non-zero vector, got {self.base_direction!r}")
        set_("base_direction", tuple(d / np.linalg.norm(d)))
        if self.base_normal is None:
            n = default_normal(d)
        else:
            n = np.array(_vec3("base.normal", self.base_normal))
            t = d / np.linalg.norm(d)
            n = n - (n @ t) * t
            if np.linalg.norm(n) < 1e-9 * max(1.0, np.linalg.norm(self.base_normal)):
                raise ParameterError(f"base.normal must not be parallel to base.direction, got {self.base_normal!r}")
            n /= np.linalg.norm(n)
        set_("base_normal", tuple(n))
        set_("gravity", _vec3("gravity", self.gravity))
        if self.actuators is None:
            links = (self.N, (self.N + 1) // 2) if self.N > 1 else (1,)
            acts = tuple((lk, ax) for lk in links for ax in BENDING_AXES)
        else:
            acts = tuple(self.actuators)
        if len(acts) < 1:
            raise ParameterError("actuators must name at least one (link, axis), got []")
        clean = []
        for a in acts:
            try:
                link, axis = a
            except (TypeError, ValueError):
                raise ParameterError(f"actuators: each entry is (link, [a1, a2, a3]), got {a!r}") from None
            if not _is_whole(link) or not 1 <= int(link) <= self.N:
                raise ParameterError(f"actuators: link {link!r} is not in 1..N = 1..{self.N}")
            ax = np.array(_vec3("actuators axis", axis))
            if np.linalg.norm(ax) < 1e-12:
                raise ParameterError(f"actuators: axis of link {link} must be non-zero, got {axis!r}")
            clean.append((int(link), tuple(ax / np.linalg.norm(ax))))
        set_("actuators", tuple(clean))

    @classmethod
    def isotropic(cls, EI: float = 0.14, **kw) -> "SpatialRod":
        """EI1 = EI2 = EI; GJ = EI / 1.3 and BJ = BI GJ / EI unless given."""
        GJ = kw.pop("GJ", EI / 1.3)
        BI = kw.pop("BI", 0.003)
        BJ = kw.pop("BJ", BI * GJ / EI)
        return cls(EI1=EI, EI2=EI, GJ=GJ, BI=BI, BJ=BJ, **kw)

    # ---- derived constants
    @cached_property
    def h(self) -> float:
        return self.L / self.N

    @cached_property
    def m(self) -> int:
        return len(self.actuators)

    @cached_property
    def node_mass(self) -> np.ndarray:
        """(N,) kg, nodes 1..N: h rhoA, half at the tip."""
        return lumped_node_mass(self.N, self.h, self.rhoA)

    @cached_property
    def inertia(self) -> np.ndarray:
        """(3,) kg m^2: the link's rotary inertia diag(rhoI h, rhoI h, rhoJ h) in its material frame."""
        return self.h * np.array([self.rhoI, self.rhoI, self.rhoJ])

    @cached_property
    def stiffness(self) -> np.ndarray:
        """K = diag(EI1, EI2, GJ) (N m^2) on the components of phi (material frame)."""
        return np.array([self.EI1, self.EI2, self.GJ])

    @cached_property
    def damping(self) -> np.ndarray:
        """D = diag(BI, BI, BJ) (N m^2 s) on the relative angular velocity in the outboard link's frame."""
        return np.array([self.BI, self.BI, self.BJ])

    @cached_property
    def base_matrix(self) -> np.ndarray:
        """R_b = [d1 d2 d3] of the clamped base."""
        d3 = np.array(self.base_direction)
        d1 = np.array(self.base_normal)
        return np.stack([d1, np.cross(d3, d1), d3], axis=1)

    @cached_property
    def structure(self) -> "_Structure":
        return _Structure(self)

    def replace(self, **changes) -> "SpatialRod":
        from dataclasses import replace

        return replace(self, **changes)


class _Structure:
    """The rod's constants in the kernels' packed form."""

    def __init__(self, rod: SpatialRod) -> None:
        h = rod.h
        self.consts = np.concatenate([[h], rod.stiffness / h, rod.damping / h, rod.inertia])
        self.node_mass = np.ascontiguousarray(rod.node_mass)
        self.gravity_force = np.ascontiguousarray(np.outer(rod.node_mass, rod.gravity))
        self.qb = quat_from_matrix(rod.base_matrix)
        self.p0 = np.array(rod.base_position)
        self.act = np.array([lk - 1 for lk, _ in rod.actuators], dtype=np.int64)
        self.axes = np.ascontiguousarray(np.array([ax for _, ax in rod.actuators], dtype=float).reshape(-1, 3))
        B = np.zeros((rod.N, 3, rod.m))
        for col, (lk, ax) in enumerate(rod.actuators):
            B[lk - 1, :, col] = ax
        self.B = B  # (N, 3, m): body-moment rows of the actuation matrix


# ------------------------------------------------------------------ argument shaping
def _f64(x) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64)


def _state_arg(rod: SpatialRod, x, cols: int, what: str) -> np.ndarray:
    a = _f64(x)
    if a.shape != (rod.N, cols):
        raise ValueError(f"{what} must have shape ({rod.N}, {cols}), got {a.shape}")
    return a


def _load_args(rod: SpatialRod, u, f_ext, l_ext):
    """u (m,), node forces (N, 3) world, link moments (N, 3) world as kernel arguments (empty when absent)."""
    if u is None:
        ua = _k.EMPTY1
    else:
        ua = _f64(u)
        if ua.shape != (rod.m,):
            raise ValueError(f"u must hold {rod.m} actuator moments, got shape {ua.shape}")
    fa = _k.EMPTY2 if f_ext is None else _f64(np.broadcast_to(np.asarray(f_ext, float), (rod.N, 3)))
    la = _k.EMPTY2 if l_ext is None else _f64(np.broadcast_to(np.asarray(l_ext, float), (rod.N, 3)))
    return ua, fa, la


# ------------------------------------------------------------------ states
def straight_state(rod: SpatialRod) -> tuple[np.ndarray, np.ndarray]:
    """Every link along the base frame, at rest: q (N, 4), om (N, 3)."""
    return np.tile(rod.structure.qb, (rod.N, 1)), np.zeros((rod.N, 3))


def arc_state(rod: SpatialRod, axis, tip_angle: float) -> tuple[np.ndarray, np.ndarray]:
    """Constant-curvature arc about the world axis: link i turned by tip_angle (i - 1)/(N - 1), at rest."""
    ax = np.asarray(axis, float)
    ax = ax / np.linalg.norm(ax)
    frac = np.arange(rod.N) / max(rod.N - 1, 1)
    rot = quat_from_rotvec(np.outer(frac * float(tip_angle), ax))
    return quat_mul(rot, rod.structure.qb), np.zeros((rod.N, 3))


def node_positions(rod: SpatialRod, q) -> np.ndarray:
    """(N+1, 3) m: p_0 = base, p_i = p_{i-1} + h d3_i."""
    out = np.empty((rod.N + 1, 3))
    _k.node_positions(_state_arg(rod, q, 4, "q"), rod.structure.p0, rod.h, out)
    return out


def node_velocities(rod: SpatialRod, q, om) -> np.ndarray:
    """(N+1, 3) m/s, base at rest."""
    out = np.empty((rod.N + 1, 3))
    _k.node_velocities(_state_arg(rod, q, 4, "q"), _state_arg(rod, om, 3, "om"), rod.h, out)
    return out


# ------------------------------------------------------------------ KKT system
def kkt_rhs(rod: SpatialRod, q, om, u=None, f_ext=None, l_ext=None, extra=None) -> np.ndarray:
    """Interleaved right-hand side (9N,): per link [rc (3), node force (3), body moment (3)];
    extra (N, 3): body moments added to the moment rows."""
    st = rod.structure
    ua, fa, la = _load_args(rod, u, f_ext, l_ext)
    ea = _k.EMPTY2 if extra is None else _state_arg(rod, extra, 3, "extra")
    out = np.empty(9 * rod.N)
    _k.kkt_rhs(_state_arg(rod, q, 4, "q"), st.qb, _state_arg(rod, om, 3, "om"), st.consts, st.gravity_force,
               st.act, st.axes, ua, fa, la, ea, np.empty((rod.N, _k.NF)), out)
    return out


def _singular(info: int) -> np.linalg.LinAlgError:
    return np.linalg.LinAlgError(f"spatial KKT matrix is singular (pivot block of link {info} is not positive definite)")


class KKTFactor:
    """O(N) factorization of the spatial KKT matrix at q, with the implicit term G^T diag(w) G
    (w (3,), per unit of the joints' operator) on the moment-moment blocks; solve() takes several
    right-hand sides (9N,) or (9N, k)."""

    __slots__ = ("rod", "q", "w", "fac")

    def __init__(self, rod: SpatialRod, q, w=(0.0, 0.0, 0.0)) -> None:
        st = rod.structure
        self.rod = rod
        self.q = _state_arg(rod, q, 4, "q")
        self.w = _f64(w)
        self.fac = np.empty((rod.N, _k.NF))
        info = _k.kkt_factor(self.q, st.qb, st.consts, st.node_mass, self.w, self.fac)
        if info != 0:
            raise _singular(info)

    def solve(self, rhs) -> np.ndarray:
        rhs = np.asarray(rhs, dtype=np.float64)
        n = 9 * self.rod.N
        if rhs.ndim not in (1, 2) or rhs.shape[0] != n:
            raise ValueError(f"KKTFactor.solve: right-hand side must have {n} rows, got shape {rhs.shape}")
        X = rhs.reshape(1, n).copy() if rhs.ndim == 1 else rhs.T.copy()
        _k.kkt_solve(self.fac, self.rod.structure.consts, X)
        return X[0] if rhs.ndim == 1 else X.T


def accelerations(rod: SpatialRod, q, om, u=None, f_ext=None, l_ext=None) -> np.ndarray:
    """Forward dynamics: the solution (N, 9) per link [lambda (3) N, pdd (3) m/s^2, Omega_dot (3) rad/s^2]."""
    st = rod.structure
    ua, fa, la = _load_args(rod, u, f_ext, l_ext)
    z = np.empty(9 * rod.N)
    info = _k.accelerations(_state_arg(rod, q, 4, "q"), st.qb, _state_arg(rod, om, 3, "om"), st.consts,
                            st.node_mass, st.gravity_force, st.act, st.axes, ua, fa, la,
                            np.empty((rod.N, _k.NF)), z)
    if info != 0:
        raise _singular(info)
    return z.reshape(rod.N, 9)


def mass_times(rod: SpatialRod, q, X) -> np.ndarray:
    """M_eff(q) X for X (N, 3) or (k, N, 3): the reduced mass in body-frame link rates."""
    X = np.asarray(X, float)
    Xk = _f64(X.reshape(-1, rod.N, 3))
    out = np.empty(Xk.shape)
    st = rod.structure
    _k.mass_times(_state_arg(rod, q, 4, "q"), st.qb, st.consts, st.node_mass, Xk, np.empty((rod.N, _k.NF)), out)
    return out.reshape(X.shape)


def joint_times(rod: SpatialRod, q, g, X) -> np.ndarray:
    """G^T diag(g) G X: the joints' linear operator (g = K / h: the integrators' stiffness, D / h: damping)."""
    X = np.asarray(X, float)
    Xk = _f64(X.reshape(-1, rod.N, 3))
    out = np.empty(Xk.shape)
    _k.joint_times(_state_arg(rod, q, 4, "q"), rod.structure.qb, _f64(g), Xk, np.empty((rod.N, _k.NF)), out)
    return out.reshape(X.shape)


def joint_rotations(rod: SpatialRod, q) -> np.ndarray:
    """phi_j = log(R_{j-1}^T R_j) (N, 3) (j = 1: base frame to link 1), components in the link frames."""
    fac = np.empty((rod.N, _k.NF))
    _k.geometry(_state_arg(rod, q, 4, "q"), rod.structure.qb, fac)
    return fac[:, _k.PHI:_k.PHI + 3].copy()


def energy(rod: SpatialRod, q, om, f_ext=None) -> float:
    """Kinetic + elastic + gravitational (+ potential of dead node forces f_ext (N, 3)) energy, J."""
    v = node_velocities(rod, q, om)[1:]
    p = node_positions(rod, q)[1:]
    om = np.asarray(om, float)
    T = 0.5 * np.sum(rod.node_mass * np.sum(v * v, axis=1)) + 0.5 * np.sum(rod.inertia * om * om)
    phi = joint_rotations(rod, q)
    V = 0.5 * np.sum(phi * phi * rod.stiffness) / rod.h - np.sum(rod.node_mass * (p @ np.array(rod.gravity)))
    if f_ext is not None:
        V -= float(np.sum(np.broadcast_to(np.asarray(f_ext, float), p.shape) * p))
    return float(T + V)
