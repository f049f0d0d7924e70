"""Reference trajectories r(t) in 3D for the task-space loop on spatial rods (issue 21).

The same contract as :mod:`rodrun.references`: every reference is a frozen
dataclass with ``evaluate(t) -> (r, r_dot, r_ddot)``, three ``(3,)`` float64
arrays (m, m/s, m/s^2, analytic), and ``evaluate_many(t)``, three ``(T, 3)``
arrays whose row k equals ``evaluate(t[k])`` to round-off. As in the plane,
``evaluate`` (once per control tick) is scalar code with libm's sin/cos (the
same value on every CPU; ~8x faster than numpy on one sample), written in the
same order of operations as the vectorized formula. Coordinates
are world coordinates (the spatial base at its default pose, position 0,
direction +z, d1 = +x, makes them the base frame: x = d1, y = d2, z = d3).

``ramp_in`` (s) and :class:`rodrun.references.RampIn` work as in the plane;
the planar validation helpers, spline evaluation and CSV reader are shared
(one description each). There is no ``angle``: a spatial output is a position.

Plane of a circle or helix (fields ``axes`` or ``normal``, at most one):

- ``axes: [u, v]``: two non-zero, orthogonal vectors (any lengths; stored
  normalized); ``|u.v| / (|u| |v|)`` must be <= 1e-9 (v is then made exactly
  orthogonal to u). The normal is n = u x v.
- ``normal: n`` (non-zero): u = the world x axis made perpendicular to n
  (the world y axis instead when |n_x| > 0.9 |n|), v = n x u; so
  ``normal: [0, 0, 1]`` is the planar x-y convention (u = x, v = y).
- neither: :data:`TASK_AXES`, the plane of issue 21's shipped circle.

Convention: phi = 2 pi frequency t + phase, r = center + radius (cos phi u +
direction sin phi v). At t = 0 with phase 0 the point is center + radius u and
it moves toward +v: counter-clockwise about n for ``direction = +1``
(right-hand rule), clockwise for -1. A :class:`Circle` with ``axes = [x, y]``
and center (cx, cy, 0) is the planar :class:`rodrun.references.Circle` with
the same fields, with a zero z component.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, with_config

from .errors import ParameterError
from .references import (_CONFIG, RampInField, Triple, _check_bc, _read_csv, _scalar, _set_ramp_in, _spline_xy,
                         _spline_xy1, _times_array, _validated_samples, _vector, _cache_spline)

Vec3 = tuple[float, float, float]

_C30, _S30 = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
#: issue 21's circle plane (configs/spatial/circle.yaml): d1 and d2 cos 30 deg + d3 sin 30 deg
TASK_AXES: tuple[Vec3, Vec3] = ((1.0, 0.0, 0.0), (0.0, _C30, _S30))
#: issue 21's circle center: 0.24 m along the base direction d3 (= +z at the default base)
TASK_CENTER: Vec3 = (0.0, 0.0, 0.24)
#: largest |cos| between two circle axes accepted as orthogonal
ORTHOGONAL_TOL = 1e-9


# ------------------------------------------------------------------ validation
def _nonzero_unit(owner: str, name: str, value: object) -> np.ndarray:
    v = np.asarray(_vector(owner, name, value, 3))
    norm = float(np.linalg.norm(v))
    if norm == 0.0:
        raise ParameterError(f"{owner}.{name} must be a non-zero vector, got {value!r}")
    return v / norm


def plane_axes(owner: str, axes: object, normal: object) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal in-plane axes (u, v), each (3,), from ``axes`` or ``normal`` (module docstring)."""
    if axes is not None and normal is not None:
        raise ParameterError(f"{owner}.axes: give axes or normal, not both (got normal {normal!r})")
    if normal is not None:
        n = _nonzero_unit(owner, "normal", normal)
        e = np.array([0.0, 1.0, 0.0]) if abs(n[0]) > 0.9 else np.array([1.0, 0.0, 0.0])
        u = e - (e @ n) * n
        u /= np.linalg.norm(u)
        return u, np.cross(n, u)
    if axes is None:
        return np.array(TASK_AXES[0]), np.array(TASK_AXES[1])
    try:
        a = np.asarray(axes, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(f"{owner}.axes must be two 3-vectors [u, v], got {axes!r}") from None
    if a.shape != (2, 3):
        raise ParameterError(f"{owner}.axes must be two 3-vectors [u, v] (shape (2, 3)), got shape {a.shape}: "
                             f"{axes!r}")
    u = _nonzero_unit(owner, "axes[0]", a[0])
    v = _nonzero_unit(owner, "axes[1]", a[1])
    cos = float(u @ v)
    if abs(cos) > ORTHOGONAL_TOL:
        raise ParameterError(f"{owner}.axes must be orthogonal, got cos(angle) = {cos:.3g} between "
                             f"{tuple(a[0])} and {tuple(a[1])}")
    v = v - cos * u
    return u, v / np.linalg.norm(v)


def _vec3(owner: str, name: str, value: object, unit: str) -> Vec3:
    return _vector(owner, name, value, 3, unit)  # type: ignore[return-value]


def _tuple3(v: np.ndarray) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


# ------------------------------------------------------------------ base class
@dataclass(frozen=True)
class _Spatial:
    """Shared machinery: subclasses implement ``_xyz(t (T,)) -> three (T, 3)`` (vectorized, for evaluate_many)
    and ``_xyz1(t float) -> three (3,)`` (scalar, for evaluate)."""

    ramp_in: RampInField = field(default=None, kw_only=True)

    def __post_init__(self) -> None:
        _set_ramp_in(self)

    @property
    def m(self) -> int:
        """Number of output components: 3 (tip x, y, z)."""
        return 3

    def _xyz(self, t: np.ndarray) -> Triple:  # pragma: no cover - abstract
        raise NotImplementedError

    def _xyz1(self, t: float) -> Triple:  # pragma: no cover - abstract
        raise NotImplementedError

    def evaluate_many(self, t: np.ndarray) -> Triple:
        """t: (T,) s -> r, r_dot, r_ddot: (T, 3) in m, m/s, m/s^2."""
        return self._xyz(_times_array(t))

    def evaluate(self, t: float) -> Triple:
        """t: s -> r, r_dot, r_ddot: (3,) each (the row of :meth:`evaluate_many`, to round-off)."""
        return self._xyz1(float(t))


def _set(ref: object, name: str, value: object) -> None:
    object.__setattr__(ref, name, value)  # frozen dataclass


# ------------------------------------------------------------- periodic paths
@dataclass(frozen=True)
class _Revolving(_Spatial):
    """Fields and arithmetic shared by :class:`Circle` and :class:`Helix` (module docstring: the plane)."""

    center: Annotated[Vec3, Field(description="Circle center (helix: at t = 0), m.")] = TASK_CENTER
    radius: Annotated[float, Field(description="Radius, m (> 0).")] = 0.03
    frequency: Annotated[float, Field(description="Revolutions per second, Hz (> 0).")] = 5.0
    phase: Annotated[float, Field(description="Phase at t = 0, rad (0: the point center + radius u).")] = 0.0
    direction: Annotated[int, Field(description="+1 from u toward v (counter-clockwise about n = u x v), "
                                                "-1 clockwise.")] = 1
    axes: Annotated[tuple[Vec3, Vec3] | None, Field(
        description="In-plane axes [u, v] (non-zero, orthogonal; stored normalized); null: from normal, or "
                    "both null: [d1, d2 cos 30 deg + d3 sin 30 deg] (issue 21's circle).")] = None
    normal: Annotated[Vec3 | None, Field(
        description="Plane normal n (non-zero; stored normalized) instead of axes: u = x made perpendicular "
                    "to n (y when |n_x| > 0.9 |n|), v = n x u.")] = None

    def __post_init__(self) -> None:
        super().__post_init__()
        owner = type(self).__name__
        _set(self, "center", _vec3(owner, "center", self.center, " (m)"))
        _set(self, "radius", _scalar(owner, "radius", self.radius, lower=0.0, strict=True, unit=" (m)"))
        _set(self, "frequency", _scalar(owner, "frequency", self.frequency, lower=0.0, strict=True,
                                        unit=" (Hz)"))
        _set(self, "phase", _scalar(owner, "phase", self.phase, unit=" (rad)"))
        if isinstance(self.direction, bool) or self.direction not in (1, -1):
            raise ParameterError(f"{owner}.direction must be +1 or -1, got {self.direction!r}")
        _set(self, "direction", int(self.direction))
        u, v = plane_axes(owner, self.axes, self.normal)
        if self.axes is not None:
            _set(self, "axes", (_tuple3(u), _tuple3(v)))
        if self.normal is not None:
            _set(self, "normal", _tuple3(np.cross(u, v)))
        # caches, not fields: out of eq/hash/repr/asdict (arrays for evaluate_many, floats for evaluate)
        for name, vec in (("u", u), ("v", self.direction * v), ("n", np.cross(u, v))):
            _set(self, "_" + name, vec)
            _set(self, "_" + name + "1", _tuple3(vec))

    @property
    def plane(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, v, n): the in-plane axes as used (v times direction) and the normal u x v (before direction)."""
        return self._u.copy(), self._v.copy(), self._n.copy()

    def _circle(self, t: np.ndarray) -> Triple:
        omega = 2.0 * np.pi * self.frequency
        phi = (omega * t + self.phase)[:, None]
        c, s = np.cos(phi), np.sin(phi)
        unit = c * self._u + s * self._v  # (T, 3)
        tangent = -s * self._u + c * self._v  # d(unit)/d(phi)
        return (np.asarray(self.center) + self.radius * unit, self.radius * omega * tangent,
                -self.radius * omega**2 * unit)

    def _circle1(self, t: float) -> tuple[list[float], list[float], list[float]]:
        omega = 2.0 * math.pi * self.frequency
        phi = omega * t + self.phase
        c, s = math.cos(phi), math.sin(phi)
        a, (cx, cy, cz), u, v = self.radius, self.center, self._u1, self._v1
        unit = [c * u[0] + s * v[0], c * u[1] + s * v[1], c * u[2] + s * v[2]]
        tangent = [-s * u[0] + c * v[0], -s * u[1] + c * v[1], -s * u[2] + c * v[2]]
        aw, aww = a * omega, -a * omega**2
        return ([cx + a * unit[0], cy + a * unit[1], cz + a * unit[2]], [aw * x for x in tangent],
                [aww * x for x in unit])


@with_config(_CONFIG)
@dataclass(frozen=True)
class Circle(_Revolving):
    """r = center + radius (cos phi u + direction sin phi v), phi = 2 pi frequency t + phase.

    center: (3,) m; radius: m > 0; frequency: Hz > 0; phase: rad; the plane
    from ``axes`` or ``normal`` (module docstring). ``Circle()`` is issue 21's
    task: center 0.24 m along d3, radius 0.03 m, 5 Hz, in the plane of d1 and
    d2 cos 30 deg + d3 sin 30 deg, starting at center + 0.03 d1.
    """

    kind: Literal["circle"] = field(default="circle", kw_only=True)

    def _xyz(self, t: np.ndarray) -> Triple:
        return self._circle(t)

    def _xyz1(self, t: float) -> Triple:
        r, r_dot, r_ddot = self._circle1(t)
        return np.array(r), np.array(r_dot), np.array(r_ddot)


@with_config(_CONFIG)
@dataclass(frozen=True)
class Helix(_Revolving):
    """The :class:`Circle` advancing along its normal: r = circle(t) + pitch frequency t n, n = u x v.

    pitch: m per revolution along n (any sign; 0 is the circle). ``direction``
    flips the sense of rotation, not the advance. Its distance from the base
    grows without bound, so the reach check limits the run's duration.
    """

    pitch: Annotated[float, Field(description="Advance along the normal n = u x v per revolution, m.")] = 0.01
    kind: Literal["helix"] = field(default="helix", kw_only=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        _set(self, "pitch", _scalar("Helix", "pitch", self.pitch, unit=" (m)"))

    def _xyz(self, t: np.ndarray) -> Triple:
        r, r_dot, r_ddot = self._circle(t)
        speed = self.pitch * self.frequency  # m/s along n
        return r + (speed * t)[:, None] * self._n, r_dot + speed * self._n, r_ddot

    def _xyz1(self, t: float) -> Triple:
        r, r_dot, r_ddot = self._circle1(t)
        speed, n = self.pitch * self.frequency, self._n1
        st = speed * t
        return (np.array([r[k] + st * n[k] for k in range(3)]), np.array([r_dot[k] + speed * n[k] for k in range(3)]),
                np.array(r_ddot))


@with_config(_CONFIG)
@dataclass(frozen=True)
class Line(_Spatial):
    """r = center + amplitude sin(2 pi frequency t + phase) w, w = direction / |direction|.

    center: (3,) m; amplitude: m > 0; frequency: Hz > 0; direction: (3,) non-zero (stored normalized); phase: rad.
    """

    center: Annotated[Vec3, Field(description="Midpoint of the segment, m.")] = TASK_CENTER
    amplitude: Annotated[float, Field(description="Half-length of the segment, m (> 0).")] = 0.03
    frequency: Annotated[float, Field(description="Oscillation frequency, Hz (> 0).")] = 5.0
    direction: Annotated[Vec3, Field(description="Direction of the line (stored normalized).")] = (1.0, 0.0, 0.0)
    phase: Annotated[float, Field(description="Phase at t = 0, rad.")] = 0.0
    kind: Literal["line"] = field(default="line", kw_only=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        _set(self, "center", _vec3("Line", "center", self.center, " (m)"))
        _set(self, "amplitude", _scalar("Line", "amplitude", self.amplitude, lower=0.0, strict=True, unit=" (m)"))
        _set(self, "frequency", _scalar("Line", "frequency", self.frequency, lower=0.0, strict=True, unit=" (Hz)"))
        _set(self, "phase", _scalar("Line", "phase", self.phase, unit=" (rad)"))
        _set(self, "direction", _tuple3(_nonzero_unit("Line", "direction", self.direction)))

    def _xyz(self, t: np.ndarray) -> Triple:
        omega = 2.0 * np.pi * self.frequency
        phi = (omega * t + self.phase)[:, None]
        w = np.asarray(self.direction)
        a = self.amplitude
        return (np.asarray(self.center) + a * np.sin(phi) * w, a * omega * np.cos(phi) * w,
                -a * omega**2 * np.sin(phi) * w)

    def _xyz1(self, t: float) -> Triple:
        omega = 2.0 * math.pi * self.frequency
        phi = omega * t + self.phase
        a, w, c = self.amplitude, self.direction, self.center
        x, v, acc = a * math.sin(phi), a * omega * math.cos(phi), -a * omega**2 * math.sin(phi)
        return (np.array([c[k] + x * w[k] for k in range(3)]), np.array([v * w[k] for k in range(3)]),
                np.array([acc * w[k] for k in range(3)]))


@with_config(_CONFIG)
@dataclass(frozen=True)
class Lissajous(_Spatial):
    """r_k = center_k + amplitude_k sin(2 pi frequency_k t + phase_k), k = x, y, z (world axes).

    center: (3,) m; amplitude: (3,) m >= 0; frequency: (3,) Hz >= 0; phase: (3,) rad.
    """

    center: Annotated[Vec3, Field(description="Center, m.")] = TASK_CENTER
    amplitude: Annotated[Vec3, Field(description="Amplitudes (ax, ay, az), m (>= 0).")] = (0.03, 0.03, 0.01)
    frequency: Annotated[Vec3, Field(description="Frequencies (fx, fy, fz), Hz (>= 0).")] = (2.5, 5.0, 5.0)
    phase: Annotated[Vec3, Field(description="Phases (px, py, pz), rad.")] = (0.0, 0.0, 0.0)
    kind: Literal["lissajous"] = field(default="lissajous", kw_only=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        _set(self, "center", _vec3("Lissajous", "center", self.center, " (m)"))
        for name, unit in (("amplitude", " (m)"), ("frequency", " (Hz)")):
            vec = _vec3("Lissajous", name, getattr(self, name), unit)
            if min(vec) < 0.0:
                raise ParameterError(f"Lissajous.{name} must be >= 0{unit}, got {getattr(self, name)!r}")
            _set(self, name, vec)
        _set(self, "phase", _vec3("Lissajous", "phase", self.phase, " (rad)"))

    def _xyz(self, t: np.ndarray) -> Triple:
        omega = 2.0 * np.pi * np.asarray(self.frequency)
        amp = np.asarray(self.amplitude)
        phi = t[:, None] * omega + np.asarray(self.phase)  # (T, 3)
        s = np.sin(phi)
        return np.asarray(self.center) + amp * s, amp * omega * np.cos(phi), -amp * omega**2 * s

    def _xyz1(self, t: float) -> Triple:
        r, r_dot, r_ddot = [0.0] * 3, [0.0] * 3, [0.0] * 3
        for k in range(3):
            omega = 2.0 * math.pi * self.frequency[k]
            phi = t * omega + self.phase[k]
            a = self.amplitude[k]
            s = math.sin(phi)
            r[k] = self.center[k] + a * s
            r_dot[k] = a * omega * math.cos(phi)
            r_ddot[k] = -a * omega**2 * s
        return np.array(r), np.array(r_dot), np.array(r_ddot)


@with_config(_CONFIG)
@dataclass(frozen=True)
class Setpoint(_Spatial):
    """Constant r = point (3,) m, zero derivatives."""

    point: Annotated[Vec3, Field(description="Target position, m.")] = TASK_CENTER
    kind: Literal["setpoint"] = field(default="setpoint", kw_only=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        _set(self, "point", _vec3("Setpoint", "point", self.point, " (m)"))

    def _xyz(self, t: np.ndarray) -> Triple:
        zeros = np.zeros((t.shape[0], 3))
        return np.broadcast_to(np.asarray(self.point), (t.shape[0], 3)).copy(), zeros, zeros.copy()

    def _xyz1(self, t: float) -> Triple:
        return np.array(self.point), np.zeros(3), np.zeros(3)


# -------------------------------------------------------------- spline paths
@dataclass(frozen=True)
class _Spline(_Spatial):
    """The planar spline evaluation (rodrun.references) on (n, 3) points; ``evaluate`` uses its Horner form."""

    def _xyz(self, t: np.ndarray) -> Triple:
        return _spline_xy(self._spline, self.times, self.points, t)

    def _xyz1(self, t: float) -> Triple:
        return _spline_xy1(self._coef, self.times, self.points, t)

    def _store(self, t: np.ndarray, p: np.ndarray) -> None:
        _set(self, "times", tuple(float(v) for v in t))
        _set(self, "points", tuple(_tuple3(row) for row in p))
        _cache_spline(self, t, p)


@with_config(_CONFIG)
@dataclass(frozen=True)
class Waypoints(_Spline):
    """C2 cubic spline through ``points`` (n, 3) m at ``times`` (n,) s, n >= 2.

    ``bc`` and the behaviour outside [t0, tn] are those of the planar
    :class:`rodrun.references.Waypoints` (clamped: at rest at both ends).
    """

    times: Annotated[tuple[float, ...], Field(description="Time of each waypoint, s (strictly increasing, at least 2).")]
    points: Annotated[tuple[Vec3, ...], Field(description="Waypoints (x, y, z), m, one per time.")]
    bc: Annotated[str, Field(description="Spline end conditions: clamped (at rest at the ends), natural, not-a-knot.")] = "clamped"
    kind: Literal["waypoints"] = field(default="waypoints", kw_only=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        _set(self, "bc", _check_bc("Waypoints", self.bc))
        self._store(*_validated_samples("Waypoints", self.times, self.points, dim=3))


@with_config(_CONFIG)
@dataclass(frozen=True)
class CsvTrajectory(_Spline):
    """The :class:`Waypoints` spline through the rows ``t, x, y, z`` (s, m, m, m) of a CSV file.

    Read as the planar :class:`rodrun.references.CsvTrajectory` (optional header
    in any order, '#' comments, rodrun.safeio's size-limited reader); the loaded
    samples are kept as ``times`` and ``points``.
    """

    path: Annotated[str, Field(description="CSV file of rows t, x, y, z (s, m, m, m); a relative path is resolved against the spec file's directory.")]
    bc: Annotated[str, Field(description="Spline end conditions: clamped, natural, not-a-knot.")] = "clamped"
    kind: Literal["csv"] = field(default="csv", kw_only=True)
    times: tuple[float, ...] = field(init=False)
    points: tuple[Vec3, ...] = field(init=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.path, (str, Path)) or str(self.path) == "":
            raise ParameterError(f"CsvTrajectory.path must be a file path, got {self.path!r}")
        _set(self, "path", str(self.path))
        _set(self, "bc", _check_bc("CsvTrajectory", self.bc))
        self._store(*_read_csv(Path(self.path), "CsvTrajectory", ("t", "x", "y", "z")))

    def as_waypoints(self) -> Waypoints:
        """The identical reference as :class:`Waypoints` (no file needed)."""
        return Waypoints(self.times, self.points, bc=self.bc, ramp_in=self.ramp_in)


SPATIAL_REFERENCES: dict[str, type] = {
    "circle": Circle,
    "helix": Helix,
    "line": Line,
    "lissajous": Lissajous,
    "setpoint": Setpoint,
    "waypoints": Waypoints,
    "csv": CsvTrajectory,
}
"""YAML ``reference.kind`` -> class for a spatial rod (the same kinds as the plane, plus helix)."""
