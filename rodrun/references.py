"""Reference trajectories r(t) for the task-space outer loop (eqs. 14-15).

Every reference is a frozen dataclass with

``evaluate(t) -> (r, r_dot, r_ddot)``
    ``t`` a float (s); three ``(m,)`` float64 arrays: the reference output
    (m), and its *analytic* first (m/s) and second (m/s^2) time derivatives,
    which the outer loop uses as feed-forward (``r_ddot`` in eq. 14/15).
``evaluate_many(t) -> (r, r_dot, r_ddot)``
    ``t`` a ``(T,)`` array (s); three ``(T, m)`` arrays, row ``k`` equal to
    ``evaluate(t[k])`` (for plots and metrics).

``m = 2`` (tip x, y in the base frame, m) unless ``angle`` is given: every
reference in :data:`REFERENCES` accepts a keyword ``angle: float | None``
(rad) which appends a *constant* tip-angle set-point as a third component,
with zero rate and acceleration, for the ``tip_pose`` output (m = 3). The
angle is the tip link's absolute angle theta_N, the same quantity the output
``y = C q`` picks from q (the straight rod at the default base points up:
theta = pi/2).

:class:`RampIn` wraps any reference so the loop starts from where the tip is
(a smooth C2 blend over ``[0, duration]``), instead of demanding a jump.

Validation happens once, in ``__post_init__``: a bad field raises
:class:`rodrun.errors.ParameterError` naming the class, the field and the
value. Inputs given as lists/arrays are stored as tuples (hashable, YAML
friendly); derived numerical objects (unit vectors as arrays, the spline) are
cached as plain attributes, not dataclass fields, so ``dataclasses.asdict``
gives exactly the constructor parameters (plus, for :class:`CsvTrajectory`,
the loaded samples).
"""

from __future__ import annotations

import bisect
import csv
import math
import numbers
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal, Protocol, runtime_checkable

import numpy as np
from pydantic import ConfigDict, Field, with_config

if TYPE_CHECKING:
    from scipy.interpolate import CubicSpline  # imported where a spline is built: ~0.9 s of start-up otherwise

from .errors import ParameterError, SpecError
from .safeio import MiB, excerpt, read_user_text

#: largest CSV trajectory file read (a reference of 1e5 rows is ~3 MiB)
CSV_MAX_BYTES = 16 * MiB

Triple = tuple[np.ndarray, np.ndarray, np.ndarray]

BOUNDARY_CONDITIONS = ("clamped", "natural", "not-a-knot")

#: The spec schema validates these dataclasses directly (rodrun.experiment): unknown fields are errors.
_CONFIG = ConfigDict(extra="forbid")


@runtime_checkable
class Reference(Protocol):
    """What the closed loop needs from a reference (see the module docstring for shapes)."""

    def evaluate(self, t: float) -> Triple: ...

    def evaluate_many(self, t: np.ndarray) -> Triple: ...


# ------------------------------------------------------------------ validation
def _scalar(owner: str, name: str, value: object, *, lower: float | None = None,
            strict: bool = False, unit: str = "") -> float:
    """A finite real number, optionally > lower (strict) or >= lower."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ParameterError(f"{owner}.{name} must be a real number{unit}, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ParameterError(f"{owner}.{name} must be finite{unit}, got {value!r}")
    if lower is not None and (x <= lower if strict else x < lower):
        op = ">" if strict else ">="
        raise ParameterError(f"{owner}.{name} must be {op} {lower:g}{unit}, got {value!r}")
    return x


def _vector(owner: str, name: str, value: object, n: int, unit: str = "") -> tuple[float, ...]:
    """A finite vector of length n, returned as a tuple of floats."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(f"{owner}.{name} must be {n} real numbers{unit}, got {value!r}") from None
    if arr.shape != (n,):
        raise ParameterError(
            f"{owner}.{name} must have shape ({n},){unit}, got shape {arr.shape}: {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{owner}.{name} must be finite{unit}, got {value!r}")
    return tuple(float(v) for v in arr)


def _times_array(t: object) -> np.ndarray:
    arr = np.asarray(t, dtype=np.float64)
    if arr.ndim != 1:
        raise ParameterError(f"evaluate_many: t must be a 1-D array of times (s), got shape {arr.shape}")
    return arr


def _check_bc(owner: str, bc: object) -> str:
    if bc not in BOUNDARY_CONDITIONS:
        raise ParameterError(f"{owner}.bc must be one of {', '.join(BOUNDARY_CONDITIONS)}, got {bc!r}")
    return str(bc)


# ------------------------------------------------------------------ base class
#: the ``ramp_in`` field of every reference, planar and spatial (rodrun.references_spatial)
RampInField = Annotated[float | None, Field(description="Blend in from the plant's initial output over this long "
                                            "(C2, RampIn), s; null = none.")]


def _set_ramp_in(ref: object) -> None:
    """Validate a reference's ``ramp_in`` in place (frozen dataclass): None or a duration > 0 s."""
    if ref.ramp_in is not None:
        object.__setattr__(ref, "ramp_in", _scalar(type(ref).__name__, "ramp_in", ref.ramp_in, lower=0.0,
                                                   strict=True, unit=" (s)"))


@dataclass(frozen=True)
class _Planar:
    """Shared machinery: subclasses implement ``_xy(t (T,)) -> three (T, 2)``
    (vectorized, for evaluate_many) and ``_xy1(t float) -> three (2,)`` (the
    closed loop calls evaluate once per tick, so it avoids array overhead).

    ``angle`` (rad, keyword-only) appends a constant third component.
    """

    angle: Annotated[float | None, Field(description="Constant tip-angle set-point theta_N, rad, the third "
                                         "component for output tip_pose; null = none.")] = field(default=None, kw_only=True)
    ramp_in: RampInField = field(default=None, kw_only=True)

    def __post_init__(self) -> None:
        if self.angle is not None:
            object.__setattr__(
                self, "angle", _scalar(type(self).__name__, "angle", self.angle, unit=" (rad)"))
        _set_ramp_in(self)

    @property
    def m(self) -> int:
        """Number of output components (2, or 3 with a tip-angle set-point)."""
        return 2 if self.angle is None else 3

    def _xy(self, t: np.ndarray) -> Triple:  # pragma: no cover - abstract
        raise NotImplementedError

    def _xy1(self, t: float) -> Triple:  # pragma: no cover - abstract
        raise NotImplementedError

    def evaluate_many(self, t: np.ndarray) -> Triple:
        """t: (T,) s -> r, r_dot, r_ddot: (T, m) in m, m/s, m/s^2 (angle: rad, 0, 0)."""
        t = _times_array(t)
        r, r_dot, r_ddot = self._xy(t)
        if self.angle is None:
            return r, r_dot, r_ddot
        zeros = np.zeros((t.shape[0], 1))
        return (np.hstack([r, np.full((t.shape[0], 1), self.angle)]),
                np.hstack([r_dot, zeros]), np.hstack([r_ddot, zeros]))

    def evaluate(self, t: float) -> Triple:
        """t: s -> r, r_dot, r_ddot: (m,) each."""
        r, r_dot, r_ddot = self._xy1(float(t))
        if self.angle is None:
            return r, r_dot, r_ddot
        return np.append(r, self.angle), np.append(r_dot, 0.0), np.append(r_ddot, 0.0)


# ------------------------------------------------------------- periodic paths
@with_config(_CONFIG)
@dataclass(frozen=True)
class Circle(_Planar):
    """r = center + radius (cos(2 pi f t + phase), direction sin(2 pi f t + phase)).

    center: (2,) m; radius: m > 0; frequency: Hz > 0; phase: rad;
    direction: +1 counter-clockwise, -1 clockwise.
    The paper's circle task (sec. IV): ``Circle((0.0, 0.24), 0.03, 5.0)``.
    """

    center: Annotated[tuple[float, float], Field(description="Circle center, m.")] = (0.0, 0.24)
    radius: Annotated[float, Field(description="Radius, m (> 0).")] = 0.03
    frequency: Annotated[float, Field(description="Revolutions per second, Hz (> 0).")] = 5.0
    phase: Annotated[float, Field(description="Phase at t = 0, rad.")] = 0.0
    direction: Annotated[int, Field(description="+1 counter-clockwise, -1 clockwise.")] = 1
    kind: Literal["circle"] = field(default="circle", kw_only=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen)
        set_("center", _vector("Circle", "center", self.center, 2, " (m)"))
        set_("radius", _scalar("Circle", "radius", self.radius, lower=0.0, strict=True, unit=" (m)"))
        set_("frequency", _scalar("Circle", "frequency", self.frequency, lower=0.0, strict=True,
                                  unit=" (Hz)"))
        set_("phase", _scalar("Circle", "phase", self.phase, unit=" (rad)"))
        if isinstance(self.direction, bool) or self.direction not in (1, -1):
            raise ParameterError(f"Circle.direction must be +1 or -1, got {self.direction!r}")
        set_("direction", int(self.direction))

    def _xy(self, t: np.ndarray) -> Triple:
        omega = 2.0 * np.pi * self.frequency
        phi = omega * t + self.phase
        c, s = np.cos(phi), np.sin(phi)
        d = self.direction
        unit = np.stack([c, d * s], axis=1)  # (T, 2)
        tangent = np.stack([-s, d * c], axis=1)  # d(unit)/d(phi)
        r = np.asarray(self.center) + self.radius * unit
        return r, self.radius * omega * tangent, -self.radius * omega**2 * unit

    def _xy1(self, t: float) -> Triple:
        omega = 2.0 * math.pi * self.frequency
        phi = omega * t + self.phase
        c, s, d, a = math.cos(phi), math.sin(phi), self.direction, self.radius
        return (np.array([self.center[0] + a * c, self.center[1] + a * d * s]),
                np.array([-a * omega * s, a * omega * d * c]),
                np.array([-a * omega**2 * c, -a * omega**2 * d * s]))


@with_config(_CONFIG)
@dataclass(frozen=True)
class Line(_Planar):
    """r = center + amplitude sin(2 pi f t + phase) u, u = direction / |direction|.

    center: (2,) m; amplitude: m > 0; frequency: Hz > 0; direction: (2,) non-zero
    (stored normalized); phase: rad.
    The paper's line task (sec. IV): ``Line((0.0, 0.24), 0.03, 5.0)`` (along x).
    """

    center: Annotated[tuple[float, float], Field(description="Midpoint of the segment, m.")] = (0.0, 0.24)
    amplitude: Annotated[float, Field(description="Half-length of the segment, m (> 0).")] = 0.03
    frequency: Annotated[float, Field(description="Oscillation frequency, Hz (> 0).")] = 5.0
    direction: Annotated[tuple[float, float], Field(description="Direction of the line (stored normalized), dimensionless.")] = (1.0, 0.0)
    phase: Annotated[float, Field(description="Phase at t = 0, rad.")] = 0.0
    kind: Literal["line"] = field(default="line", kw_only=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen)
        set_("center", _vector("Line", "center", self.center, 2, " (m)"))
        set_("amplitude", _scalar("Line", "amplitude", self.amplitude, lower=0.0, strict=True,
                                  unit=" (m)"))
        set_("frequency", _scalar("Line", "frequency", self.frequency, lower=0.0, strict=True,
                                  unit=" (Hz)"))
        set_("phase", _scalar("Line", "phase", self.phase, unit=" (rad)"))
        d = np.asarray(_vector("Line", "direction", self.direction, 2))
        norm = float(np.hypot(d[0], d[1]))
        if norm == 0.0:
            raise ParameterError(f"Line.direction must be a non-zero vector, got {self.direction!r}")
        set_("direction", tuple(float(v) for v in d / norm))

    def _xy(self, t: np.ndarray) -> Triple:
        omega = 2.0 * np.pi * self.frequency
        phi = (omega * t + self.phase)[:, None]
        u = np.asarray(self.direction)
        r = np.asarray(self.center) + self.amplitude * np.sin(phi) * u
        return (r, self.amplitude * omega * np.cos(phi) * u,
                -self.amplitude * omega**2 * np.sin(phi) * u)

    def _xy1(self, t: float) -> Triple:
        omega = 2.0 * math.pi * self.frequency
        phi = omega * t + self.phase
        ux, uy = self.direction
        x, v, acc = (self.amplitude * math.sin(phi), self.amplitude * omega * math.cos(phi),
                     -self.amplitude * omega**2 * math.sin(phi))
        return (np.array([self.center[0] + x * ux, self.center[1] + x * uy]),
                np.array([v * ux, v * uy]), np.array([acc * ux, acc * uy]))


@with_config(_CONFIG)
@dataclass(frozen=True)
class Lissajous(_Planar):
    """r_k = center_k + amplitude_k sin(2 pi frequency_k t + phase_k), k = x, y.

    center: (2,) m; amplitude: (2,) m >= 0; frequency: (2,) Hz >= 0; phase: (2,) rad.
    A figure-eight when frequency = (f, 2 f) and phase = (0, 0).
    """

    center: Annotated[tuple[float, float], Field(description="Center, m.")] = (0.0, 0.24)
    amplitude: Annotated[tuple[float, float], Field(description="Amplitudes (ax, ay), m (>= 0).")] = (0.03, 0.03)
    frequency: Annotated[tuple[float, float], Field(description="Frequencies (fx, fy), Hz (>= 0; (f, 2 f) with zero phases: a figure eight).")] = (2.5, 5.0)
    phase: Annotated[tuple[float, float], Field(description="Phases (px, py), rad.")] = (0.0, 0.0)
    kind: Literal["lissajous"] = field(default="lissajous", kw_only=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen)
        set_("center", _vector("Lissajous", "center", self.center, 2, " (m)"))
        for name, unit in (("amplitude", " (m)"), ("frequency", " (Hz)")):
            vec = _vector("Lissajous", name, getattr(self, name), 2, unit)
            if min(vec) < 0.0:
                raise ParameterError(f"Lissajous.{name} must be >= 0{unit}, got {getattr(self, name)!r}")
            set_(name, vec)
        set_("phase", _vector("Lissajous", "phase", self.phase, 2, " (rad)"))

    def _xy(self, t: np.ndarray) -> Triple:
        omega = 2.0 * np.pi * np.asarray(self.frequency)  # (2,)
        amp = np.asarray(self.amplitude)
        phi = t[:, None] * omega + np.asarray(self.phase)  # (T, 2)
        s = np.sin(phi)
        return (np.asarray(self.center) + amp * s, amp * omega * np.cos(phi), -amp * omega**2 * s)

    def _xy1(self, t: float) -> Triple:
        r, r_dot, r_ddot = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
        for k in range(2):
            omega = 2.0 * math.pi * self.frequency[k]
            phi = omega * t + self.phase[k]
            a = self.amplitude[k]
            r[k] = self.center[k] + a * math.sin(phi)
            r_dot[k] = a * omega * math.cos(phi)
            r_ddot[k] = -a * omega**2 * math.sin(phi)
        return np.array(r), np.array(r_dot), np.array(r_ddot)


@with_config(_CONFIG)
@dataclass(frozen=True)
class Setpoint(_Planar):
    """Constant r = point (2,) m, zero derivatives."""

    point: Annotated[tuple[float, float], Field(description="Target position, m.")] = (0.0, 0.24)
    kind: Literal["setpoint"] = field(default="setpoint", kw_only=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "point", _vector("Setpoint", "point", self.point, 2, " (m)"))

    def _xy(self, t: np.ndarray) -> Triple:
        zeros = np.zeros((t.shape[0], 2))
        return np.broadcast_to(np.asarray(self.point), (t.shape[0], 2)).copy(), zeros, zeros.copy()

    def _xy1(self, t: float) -> Triple:
        return np.array(self.point), np.zeros(2), np.zeros(2)


# -------------------------------------------------------------- spline paths
def _spline_xy(spline: CubicSpline, times: tuple[float, ...], points: tuple[tuple[float, float], ...],
               t: np.ndarray) -> Triple:
    """Spline inside [t0, tn]; outside, exactly the first/last point with zero derivatives."""
    t0, tn = times[0], times[-1]
    tc = np.clip(t, t0, tn)
    before, after = (t < t0)[:, None], (t > tn)[:, None]
    inside = ~(before | after)
    r = np.where(before, np.asarray(points[0]), np.where(after, np.asarray(points[-1]), spline(tc)))
    return r, np.where(inside, spline(tc, 1), 0.0), np.where(inside, spline(tc, 2), 0.0)


def _spline_xy1(coef: list, times: tuple[float, ...],
                points: tuple[tuple[float, ...], ...], t: float) -> Triple:
    """Scalar :func:`_spline_xy`: Horner on the piece's coefficients (PPoly's interval rule).

    coef: nested list [piece][axis] -> (c0, c1, c2, c3), the spline's ``c``
    reordered; plain floats because per-tick numpy calls on (m,) arrays cost more
    than the arithmetic. Any number of axes (2 in the plane, 3 in space).
    """
    if t < times[0] or t > times[-1]:
        p = points[0] if t < times[0] else points[-1]
        return np.array(p), np.zeros(len(p)), np.zeros(len(p))
    i = min(bisect.bisect_right(times, t) - 1, len(times) - 2)
    dt = t - times[i]
    piece = coef[i]  # per axis: a dt^3 + b dt^2 + c dt + d
    return (np.array([((a * dt + b) * dt + c) * dt + d for a, b, c, d in piece]),
            np.array([(3.0 * a * dt + 2.0 * b) * dt + c for a, b, c, _ in piece]),
            np.array([6.0 * a * dt + 2.0 * b for a, b, _, _ in piece]))


def _cache_spline(ref: object, t: np.ndarray, p: np.ndarray) -> None:
    # Caches, not fields: they stay out of eq/hash/repr/asdict.
    from scipy.interpolate import CubicSpline

    spline = CubicSpline(t, p, axis=0, bc_type=ref.bc)
    object.__setattr__(ref, "_spline", spline)
    object.__setattr__(ref, "_coef", np.transpose(spline.c, (1, 2, 0)).tolist())


#: how the error messages name one point of each dimension
_POINT_NAMES = {2: "(x, y) pairs", 3: "(x, y, z) triples"}


def _validated_samples(owner: str, times: object, points: object,
                       dim: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """times (n,) strictly increasing, n >= 2, and points (n, dim), all finite."""
    try:
        t = np.asarray(times, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(f"{owner}.times must be real numbers (s), got {times!r}") from None
    if t.ndim != 1 or t.shape[0] < 2:
        raise ParameterError(f"{owner}.times must be a 1-D sequence of at least 2 times (s), "
                             f"got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ParameterError(f"{owner}.times must be finite (s), got {times!r}")
    bad = np.flatnonzero(np.diff(t) <= 0.0)
    if bad.size:
        k = int(bad[0]) + 1
        raise ParameterError(f"{owner}.times must be strictly increasing, got times[{k}]={float(t[k])!r} "
                             f"after times[{k - 1}]={float(t[k - 1])!r}")
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(f"{owner}.points must be real {_POINT_NAMES[dim]} (m), got {points!r}") from None
    if p.shape != (t.shape[0], dim):
        raise ParameterError(f"{owner}.points must have shape ({t.shape[0]}, {dim}) to match times, "
                             f"got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ParameterError(f"{owner}.points must be finite (m), got {points!r}")
    return t, p


@with_config(_CONFIG)
@dataclass(frozen=True)
class Waypoints(_Planar):
    """C2 cubic spline through ``points`` (n, 2) m at ``times`` (n,) s, n >= 2.

    bc: spline end conditions (``scipy.interpolate.CubicSpline`` bc_type):
    ``"clamped"`` (default) = zero velocity at t0 and tn, so holding the end
    points outside [t0, tn] keeps r and r_dot continuous; ``"natural"`` /
    ``"not-a-knot"`` leave a velocity jump at t0 and tn. Outside [t0, tn] the
    reference is held at the first/last point with zero derivatives. The
    acceleration is C0 inside (t0, tn) but in general jumps at t0 and tn.
    """

    times: Annotated[tuple[float, ...], Field(description="Time of each waypoint, s (strictly increasing, at least 2).")]
    points: Annotated[tuple[tuple[float, float], ...], Field(description="Waypoints (x, y), m, one per time.")]
    bc: Annotated[str, Field(description="Spline end conditions: clamped (at rest at the ends), natural, not-a-knot.")] = "clamped"
    kind: Literal["waypoints"] = field(default="waypoints", kw_only=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        t, p = _validated_samples("Waypoints", self.times, self.points)
        object.__setattr__(self, "times", tuple(float(v) for v in t))
        object.__setattr__(self, "points", tuple((float(x), float(y)) for x, y in p))
        object.__setattr__(self, "bc", _check_bc("Waypoints", self.bc))
        _cache_spline(self, t, p)

    def _xy(self, t: np.ndarray) -> Triple:
        return _spline_xy(self._spline, self.times, self.points, t)

    def _xy1(self, t: float) -> Triple:
        return _spline_xy1(self._coef, self.times, self.points, t)


def _read_csv(path: Path, owner: str = "CsvTrajectory",
              columns: tuple[str, ...] = ("t", "x", "y")) -> tuple[np.ndarray, np.ndarray]:
    """Rows of ``columns`` (t in s, then coordinates in m); optional header naming them in any order.

    Returns times (n,) and points (n, len(columns) - 1). Blank lines and lines
    starting with '#' are skipped. Errors name ``owner``.path, the file and its
    1-based line number.
    """
    where = f"{owner}.path {str(path)!r}"
    # regular files only, at most CSV_MAX_BYTES, content never echoed beyond a sanitized excerpt
    text = read_user_text(path, f"{owner}.path", ParameterError, max_bytes=CSV_MAX_BYTES)
    n, names_ = len(columns), ", ".join(columns)
    order = tuple(range(n))  # column index of each of ``columns``
    rows: list[tuple[float, ...]] = []
    lines: list[int] = []
    first = True
    for lineno, fields in enumerate(csv.reader(text.splitlines()), start=1):
        fields = [f.strip() for f in fields]
        if not fields or all(f == "" for f in fields) or fields[0].startswith("#"):
            continue
        values = []
        for f in fields:
            try:
                values.append(float(f))
            except ValueError:
                values.append(None)
        if first and all(v is None for v in values):  # a header: every field is a name
            first = False
            names = [f.lower() for f in fields]
            if sorted(names) != sorted(columns):
                raise ParameterError(f"{where} line {lineno}: header must name the columns {names_}, "
                                     f"got {excerpt(','.join(fields))}")
            order = tuple(names.index(c) for c in columns)
            continue
        first = False
        if len(fields) != n:
            raise ParameterError(f"{where} line {lineno}: expected {n} columns {names_}, "
                                 f"got {len(fields)}: {excerpt(','.join(fields))}")
        if any(v is None for v in values):
            raise ParameterError(f"{where} line {lineno}: not a number in {excerpt(','.join(fields))}")
        if not all(math.isfinite(v) for v in values):
            raise ParameterError(f"{where} line {lineno}: values must be finite, got {excerpt(','.join(fields))}")
        row = tuple(values[k] for k in order)
        if rows and row[0] <= rows[-1][0]:
            raise ParameterError(f"{where} line {lineno}: times must be strictly increasing, "
                                 f"got t={row[0]!r} after t={rows[-1][0]!r} (line {lines[-1]})")
        rows.append(row)
        lines.append(lineno)
    if len(rows) < 2:
        raise ParameterError(f"{where}: needs at least 2 data rows {names_}, got {len(rows)}")
    data = np.array(rows, dtype=np.float64)
    return data[:, 0].copy(), data[:, 1:].copy()


@with_config(_CONFIG)
@dataclass(frozen=True)
class CsvTrajectory(_Planar):
    """The :class:`Waypoints` spline through the rows ``t, x, y`` (s, m, m) of a CSV file.

    A header row (``t,x,y`` in any order) is optional and detected. The file is
    read once, at construction; the loaded samples are kept as ``times`` and
    ``points`` (not constructor arguments) so a resolved spec or a log can
    reproduce the reference without the file (see :meth:`as_waypoints`).
    ``path`` is used as given (a spec loader resolves it relative to the spec).
    """

    path: Annotated[str, Field(description="CSV file of rows t, x, y (s, m, m); a relative path is resolved against the spec file's directory.")]
    bc: Annotated[str, Field(description="Spline end conditions: clamped, natural, not-a-knot.")] = "clamped"
    kind: Literal["csv"] = field(default="csv", kw_only=True)
    times: tuple[float, ...] = field(init=False)
    points: tuple[tuple[float, float], ...] = field(init=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.path, (str, Path)) or str(self.path) == "":
            raise ParameterError(f"CsvTrajectory.path must be a file path, got {self.path!r}")
        object.__setattr__(self, "path", str(self.path))
        object.__setattr__(self, "bc", _check_bc("CsvTrajectory", self.bc))
        t, p = _read_csv(Path(self.path))
        object.__setattr__(self, "times", tuple(float(v) for v in t))
        object.__setattr__(self, "points", tuple((float(x), float(y)) for x, y in p))
        _cache_spline(self, t, p)

    def as_waypoints(self) -> Waypoints:
        """The identical reference as :class:`Waypoints` (no file needed)."""
        return Waypoints(self.times, self.points, bc=self.bc, angle=self.angle)

    def _xy(self, t: np.ndarray) -> Triple:
        return _spline_xy(self._spline, self.times, self.points, t)

    def _xy1(self, t: float) -> Triple:
        return _spline_xy1(self._coef, self.times, self.points, t)


# ------------------------------------------------------------------- ramp-in
def smoothstep5(s: np.ndarray) -> Triple:
    """Quintic smooth step w(s) = 10 s^3 - 15 s^4 + 6 s^5 on s clipped to [0, 1].

    Returns w, dw/ds, d2w/ds2. w' and w'' vanish at s = 0 and s = 1 (C2), and
    w(1) = 1 exactly in floating point.
    """
    s = np.clip(s, 0.0, 1.0)
    w = s**3 * (10.0 + s * (-15.0 + 6.0 * s))
    dw = 30.0 * s**2 * (1.0 - s) ** 2
    ddw = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s)
    return w, dw, ddw


@dataclass(frozen=True)
class RampIn:
    """Blend from a fixed ``start`` into ``base`` over t in [0, duration] s.

    r = start + w(t) (r_b - start), w = smoothstep5(t / duration), so by the
    product rule
        r_dot  = w' (r_b - start) + w r_b_dot,
        r_ddot = w'' (r_b - start) + 2 w' r_b_dot + w r_b_ddot
    (w', w'' time derivatives). At t <= 0, r = start with zero velocity and
    acceleration; at t >= duration, r, r_dot, r_ddot equal the base's exactly.
    ``start`` (m,) is the output where the loop starts (the initial tip
    position, plus the tip angle when the base has an ``angle``); its length
    must equal the base's output size m. RampIn takes no ``angle`` of its own.
    """

    base: Reference
    start: tuple[float, ...]
    duration: float

    def __post_init__(self) -> None:
        if not isinstance(self.base, Reference):
            raise ParameterError(f"RampIn.base must be a reference (evaluate/evaluate_many), "
                                 f"got {self.base!r}")
        m = int(np.shape(self.base.evaluate(0.0)[0])[0])
        object.__setattr__(self, "start", _vector("RampIn", "start", self.start, m,
                                                  " (the base reference's output size)"))
        object.__setattr__(self, "duration", _scalar("RampIn", "duration", self.duration,
                                                     lower=0.0, strict=True, unit=" (s)"))

    @property
    def m(self) -> int:
        return len(self.start)

    def evaluate_many(self, t: np.ndarray) -> Triple:
        """t: (T,) s -> r, r_dot, r_ddot: (T, m)."""
        t = _times_array(t)
        rb, rb_dot, rb_ddot = self.base.evaluate_many(t)
        w, dw, ddw = smoothstep5(t / self.duration)
        w = w[:, None]
        w_dot = dw[:, None] / self.duration
        w_ddot = ddw[:, None] / self.duration**2
        start = np.asarray(self.start)
        offset = rb - start
        # (1 - w) start + w r_b rather than start + w offset: exact at w = 0 and w = 1.
        r = (1.0 - w) * start + w * rb
        r_dot = w_dot * offset + w * rb_dot
        r_ddot = w_ddot * offset + 2.0 * w_dot * rb_dot + w * rb_ddot
        return r, r_dot, r_ddot

    def evaluate(self, t: float) -> Triple:
        """t: s -> r, r_dot, r_ddot: (m,) each."""
        rb, rb_dot, rb_ddot = self.base.evaluate(t)
        s = min(max(t / self.duration, 0.0), 1.0)
        w = s**3 * (10.0 + s * (-15.0 + 6.0 * s))
        w_dot = 30.0 * s**2 * (1.0 - s) ** 2 / self.duration
        w_ddot = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / self.duration**2
        start = np.asarray(self.start)
        offset = rb - start
        return ((1.0 - w) * start + w * rb, w_dot * offset + w * rb_dot,
                w_ddot * offset + 2.0 * w_dot * rb_dot + w * rb_ddot)


# ------------------------------------------------------------------- reach
def check_reachable(reference: Reference, base: object, reach: float, node: int, duration: float,
                    dt: float) -> None:
    """A position reference must stay within the output node's reach: |r - base| <= reach on [0, duration].

    ``base`` (d,) m is the clamped base's position (d = 2 in the plane, 3 in
    space; the reference's first d components are its position, a planar
    ``angle`` after them is ignored); ``reach`` m is the arc length of the
    output node ``node`` (named in the message). Sampled on the tick grid
    t = 0, dt, ... (at most 200 001 samples evenly over [0, duration]).
    Raises :class:`rodrun.errors.SpecError` naming ``reference``.
    """
    base = np.asarray(base, dtype=np.float64)
    d = base.shape[0]
    n = int(duration / dt) + 1
    t = np.linspace(0.0, duration, min(n, 200_001))
    r = reference.evaluate_many(t)[0][:, :d]
    dist = np.hypot(r[:, 0] - base[0], r[:, 1] - base[1]) if d == 2 else np.linalg.norm(r - base, axis=1)
    k = int(np.argmax(dist))
    if not dist[k] <= reach * (1 + 1e-12):  # also refuses NaN
        region = "disc" if d == 2 else "ball"
        raise SpecError(
            f"reference: leaves the reachable {region} at t = {t[k]:.6g} s: |r - base| = {dist[k]:.6g} m > "
            f"{reach:.6g} m (arc length of plant node {node}); move reference.center or shrink it")


REFERENCES: dict[str, type] = {
    "circle": Circle,
    "line": Line,
    "lissajous": Lissajous,
    "setpoint": Setpoint,
    "waypoints": Waypoints,
    "csv": CsvTrajectory,
}
"""YAML ``reference.kind`` -> class; the remaining keys are constructor keywords."""
