"""Open-loop torque profiles u(t) (N m) for the m actuators of a rod.

The unit is the inputs' (the field docs below say N m, the point moments'): a rod with tendons takes
tensions, N, in tendon list order, and with displacement-driven tendons (``model.tendons[k].drive``)
pulls, m (the kernels compute the tensions from the drive every step).

Every profile is a frozen dataclass with

``evaluate(t) -> (m,)``
    ``t`` a float (s); the moments applied to the actuated links at time t, N m,
    in the order of ``RodParams.actuators`` (column j is the torque tau_{j+1} of
    the matrix B of eq. 11).
``sample(t) -> (T, m)``
    ``t`` a ``(T,)`` array (s); row k equal to ``evaluate(t[k])`` (vectorized).
``m``
    the number of actuators the profile drives.

Per-actuator fields (``level``, ``amplitude``, ``offset``, ...) take one value per
actuator, e.g. ``amplitude: [0.02, 0.0]`` for a chirp on the tip actuator only; a
single number is one value for every actuator. A profile's ``m`` is the length of
its longest per-actuator field (all must have that length or length 1);
:meth:`resolve` fixes it for a rod, ``profile.resolve(rod.m)``, broadcasting the
length-1 fields and failing (naming the field) when the lengths disagree.
Times and frequencies are shared by all actuators; a different profile per
actuator is a :class:`Stack` (a YAML list of profiles, one per actuator).

Validation happens once, in ``__post_init__``: a bad field raises
:class:`rodrun.errors.ParameterError` naming the class, the field and the value
(``Chirp.f0 must be > 0 Hz for method 'log', got 0.0``). Field docs below give the
unit of every field, ready to be copied into the spec's pydantic descriptions.

Registry: :data:`PROFILES` maps the YAML ``kind`` to the class; the spec schema
(:mod:`rodrun.experiment`, ``controller.torque``) validates these classes directly, a YAML
list of them being a :class:`Stack` (:func:`stack`).

:func:`read_csv_table` is the one numeric-CSV reader of this module and of
``rodrun.fit`` (measured data): header required, rows of finite numbers, strictly
increasing ``t``; errors name the file, the data row, the line and the column.
"""

from __future__ import annotations

import csv
import math
import numbers
import re
from dataclasses import MISSING, dataclass, field, fields, replace
from pathlib import Path
from typing import Annotated, Callable, ClassVar, Literal, Protocol, Sequence, Union, runtime_checkable

import numpy as np
from pydantic import ConfigDict, Field, with_config

from .errors import ParameterError
from .references import _scalar  # the one finite-number check of the r(t) and u(t) classes
from .safeio import MiB, excerpt, read_user_text

#: largest CSV file read (torque table or measured data; 1 kHz x 10 columns x 1 h is ~0.6 GiB,
#: a 10-minute record at 1 kHz with 8 columns ~100 MiB)
CSV_MAX_BYTES = 256 * MiB

INTERPOLATIONS = ("linear", "zoh")
#: The spec schema validates these dataclasses directly (rodrun.experiment): unknown fields are errors.
_CONFIG = ConfigDict(extra="forbid")
PerActuator = Union[float, tuple[float, ...]]  # one value for every actuator, or one per actuator


def _d(text: str):
    """A field's description for the schema (unit last, as everywhere in the spec)."""
    return Field(description=text)
CHIRP_METHODS = ("linear", "log")


@runtime_checkable
class TorqueProfile(Protocol):
    """What an open-loop controller needs from a torque profile (shapes: module docstring)."""

    @property
    def m(self) -> int: ...

    def evaluate(self, t: float) -> np.ndarray: ...

    def sample(self, t: np.ndarray) -> np.ndarray: ...

    def resolve(self, m: int) -> "TorqueProfile": ...


# ------------------------------------------------------------------ validation
def _per_actuator(owner: str, name: str, value: object, unit: str = " N m") -> tuple[float, ...]:
    """One finite number per actuator (a scalar is a 1-tuple, broadcast later)."""
    if isinstance(value, bool):
        raise ParameterError(f"{owner}.{name} must be a number or one number per actuator{unit}, got {value!r}")
    if isinstance(value, numbers.Real):
        value = (value,)
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ParameterError(f"{owner}.{name} must be a number or one number per actuator{unit}, got {value!r}")
    if len(value) < 1:
        raise ParameterError(f"{owner}.{name} must hold at least one value{unit}, got []")
    return tuple(_scalar(owner, f"{name}[{i}]", v, unit=unit) for i, v in enumerate(value))


def _choice(owner: str, name: str, value: object, allowed: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in allowed:
        raise ParameterError(f"{owner}.{name} must be one of {', '.join(allowed)}, got {value!r}")
    return value


def _times_array(t: object) -> np.ndarray:
    arr = np.asarray(t, dtype=np.float64)
    if arr.ndim != 1:
        raise ParameterError(f"sample: t must be a 1-D array of times (s), got shape {arr.shape}")
    return arr


# ------------------------------------------------------------------ base class
@dataclass(frozen=True)
class _Profile:
    """Shared machinery. Subclasses list their per-actuator fields in ``_PER_ACTUATOR`` and
    implement ``_sample(t (T,)) -> (T, m)``."""

    _PER_ACTUATOR: ClassVar[tuple[str, ...]] = ()

    def _check_lengths(self) -> None:
        owner = type(self).__name__
        lengths = {name: len(getattr(self, name)) for name in self._PER_ACTUATOR}
        m = max(lengths.values(), default=1)
        for name, n in lengths.items():
            if n not in (1, m):
                longest = max(lengths, key=lengths.get)
                raise ParameterError(f"{owner}.{name} has {n} values but {owner}.{longest} has {m} "
                                     f"(one value per actuator, or a single value for all)")

    @property
    def m(self) -> int:
        """Number of actuators driven (length of the longest per-actuator field)."""
        return max((len(getattr(self, name)) for name in self._PER_ACTUATOR), default=1)

    def resolve(self, m: int) -> "_Profile":
        """This profile for a rod with m actuators: length-1 fields broadcast to m; other lengths fail."""
        owner = type(self).__name__
        changes = {}
        for name in self._PER_ACTUATOR:
            v = getattr(self, name)
            if len(v) == m:
                continue
            if len(v) != 1:
                raise ParameterError(f"{owner}.{name} has {len(v)} values, the rod has {m} actuators")
            changes[name] = v * m
        return replace(self, **changes) if changes else self

    def _vec(self, name: str) -> np.ndarray:
        """Per-actuator field as a (1, m) row (broadcasting length-1 fields)."""
        v = np.asarray(getattr(self, name), dtype=np.float64)
        return np.broadcast_to(v, (self.m,))[None, :]

    def sample(self, t: np.ndarray) -> np.ndarray:
        """t: (T,) s -> u: (T, m) N m."""
        return np.ascontiguousarray(self._sample(_times_array(t)))

    def evaluate(self, t: float) -> np.ndarray:
        """t: s -> u: (m,) N m."""
        return self.sample(np.array([float(t)]))[0]

    def _sample(self, t: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


# ------------------------------------------------------------------ profiles
@with_config(_CONFIG)
@dataclass(frozen=True)
class Constant(_Profile):
    """u(t) = level.

    level: (m,) N m, torque per actuator.
    """

    level: Annotated[PerActuator, _d("Torque per actuator (one value for all, or one per actuator), N m.")] = (0.0,)
    kind: Literal["constant"] = field(default="constant", kw_only=True)
    _PER_ACTUATOR: ClassVar[tuple[str, ...]] = ("level",)

    def __post_init__(self) -> None:
        object.__setattr__(self, "level", _per_actuator("Constant", "level", self.level))
        self._check_lengths()

    def _sample(self, t):
        return np.repeat(self._vec("level"), t.shape[0], axis=0)


@with_config(_CONFIG)
@dataclass(frozen=True)
class Step(_Profile):
    """u(t) = initial for t < time, level for t >= time.

    time: s, instant of the step (>= 0).
    level: (m,) N m, torque from ``time`` on.
    initial: (m,) N m, torque before ``time`` (default 0).
    """

    time: Annotated[float, _d("Instant of the step (>= 0), s.")]
    level: Annotated[PerActuator, _d("Torque from `time` on, per actuator, N m.")]
    initial: Annotated[PerActuator, _d("Torque before `time`, per actuator, N m.")] = (0.0,)
    kind: Literal["step"] = field(default="step", kw_only=True)
    _PER_ACTUATOR: ClassVar[tuple[str, ...]] = ("level", "initial")

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", _scalar("Step", "time", self.time, lower=0.0, unit=" (s)"))
        object.__setattr__(self, "level", _per_actuator("Step", "level", self.level))
        object.__setattr__(self, "initial", _per_actuator("Step", "initial", self.initial))
        self._check_lengths()

    def _sample(self, t):
        return np.where((t >= self.time)[:, None], self._vec("level"), self._vec("initial"))


@with_config(_CONFIG)
@dataclass(frozen=True)
class Ramp(_Profile):
    """u(t) = start + (end - start) clip((t - t_start)/(t_end - t_start), 0, 1).

    t_end: s, end of the ramp (> t_start).
    end: (m,) N m, torque from ``t_end`` on.
    t_start: s, start of the ramp (>= 0, default 0).
    start: (m,) N m, torque up to ``t_start`` (default 0).
    """

    t_end: Annotated[float, _d("End of the ramp (> t_start), s.")]
    end: Annotated[PerActuator, _d("Torque from `t_end` on, per actuator, N m.")]
    t_start: Annotated[float, _d("Start of the ramp (>= 0), s.")] = 0.0
    start: Annotated[PerActuator, _d("Torque up to `t_start`, per actuator, N m.")] = (0.0,)
    kind: Literal["ramp"] = field(default="ramp", kw_only=True)
    _PER_ACTUATOR: ClassVar[tuple[str, ...]] = ("end", "start")

    def __post_init__(self) -> None:
        t0 = _scalar("Ramp", "t_start", self.t_start, lower=0.0, unit=" (s)")
        t1 = _scalar("Ramp", "t_end", self.t_end, unit=" (s)")
        if not t1 > t0:
            raise ParameterError(f"Ramp.t_end must be > Ramp.t_start = {t0:g} s, got {self.t_end!r}")
        object.__setattr__(self, "t_start", t0)
        object.__setattr__(self, "t_end", t1)
        object.__setattr__(self, "end", _per_actuator("Ramp", "end", self.end))
        object.__setattr__(self, "start", _per_actuator("Ramp", "start", self.start))
        self._check_lengths()

    def _sample(self, t):
        s = np.clip((t - self.t_start) / (self.t_end - self.t_start), 0.0, 1.0)[:, None]
        a, b = self._vec("start"), self._vec("end")
        return a + (b - a) * s


@with_config(_CONFIG)
@dataclass(frozen=True)
class Sine(_Profile):
    """u(t) = offset + amplitude sin(2 pi frequency t + phase).

    amplitude: (m,) N m.
    frequency: Hz (> 0).
    phase: (m,) rad (default 0).
    offset: (m,) N m (default 0).
    """

    amplitude: Annotated[PerActuator, _d("Amplitude per actuator, N m.")]
    frequency: Annotated[float, _d("Frequency (> 0), Hz.")]
    phase: Annotated[PerActuator, _d("Phase per actuator, rad.")] = (0.0,)
    offset: Annotated[PerActuator, _d("Offset per actuator, N m.")] = (0.0,)
    kind: Literal["sine"] = field(default="sine", kw_only=True)
    _PER_ACTUATOR: ClassVar[tuple[str, ...]] = ("amplitude", "phase", "offset")

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude", _per_actuator("Sine", "amplitude", self.amplitude))
        object.__setattr__(self, "frequency", _scalar("Sine", "frequency", self.frequency, lower=0.0, strict=True,
                                                      unit=" (Hz)"))
        object.__setattr__(self, "phase", _per_actuator("Sine", "phase", self.phase, unit=" (rad)"))
        object.__setattr__(self, "offset", _per_actuator("Sine", "offset", self.offset))
        self._check_lengths()

    def _sample(self, t):
        arg = 2.0 * np.pi * self.frequency * t[:, None] + self._vec("phase")
        return self._vec("offset") + self._vec("amplitude") * np.sin(arg)


@with_config(_CONFIG)
@dataclass(frozen=True)
class Chirp(_Profile):
    """Swept sine from f0 to f1 over [t_start, t_start + duration]; offset alone outside it.

    u(t) = offset + amplitude sin(phi(tau)), tau = t - t_start, with the instantaneous
    frequency phi'(tau) / (2 pi) going from f0 to f1:
    linear: phi = 2 pi (f0 tau + (f1 - f0) tau^2 / (2 duration));
    log (exponential sweep): phi = 2 pi f0 duration / ln(f1/f0) ((f1/f0)^(tau/duration) - 1).
    phi(0) = 0, so the torque starts continuously from the offset.

    f0: Hz, start frequency (>= 0; > 0 for log).
    f1: Hz, end frequency (>= 0; > 0 and != f0 for log).
    duration: s, sweep length (> 0).
    amplitude: (m,) N m, e.g. [0.02, 0.0] for the tip actuator only.
    method: 'linear' or 'log' (default linear).
    t_start: s, start of the sweep (>= 0, default 0).
    offset: (m,) N m, added throughout (default 0).
    """

    f0: Annotated[float, _d("Start frequency (>= 0; > 0 for log), Hz.")]
    f1: Annotated[float, _d("End frequency (>= 0; > 0 and != f0 for log), Hz.")]
    duration: Annotated[float, _d("Sweep length (> 0), s.")]
    amplitude: Annotated[PerActuator, _d("Amplitude per actuator, e.g. [0.02, 0.0] for the tip actuator only, N m.")]
    method: Annotated[str, _d("Sweep: linear or log (exponential).")] = "linear"
    t_start: Annotated[float, _d("Start of the sweep (>= 0), s.")] = 0.0
    offset: Annotated[PerActuator, _d("Offset added throughout, per actuator, N m.")] = (0.0,)
    kind: Literal["chirp"] = field(default="chirp", kw_only=True)
    _PER_ACTUATOR: ClassVar[tuple[str, ...]] = ("amplitude", "offset")

    def __post_init__(self) -> None:
        method = _choice("Chirp", "method", self.method, CHIRP_METHODS)
        strict = method == "log"
        f0 = _scalar("Chirp", "f0", self.f0, lower=0.0, strict=strict,
                     unit=" Hz for method 'log'" if strict else " (Hz)")
        f1 = _scalar("Chirp", "f1", self.f1, lower=0.0, strict=strict,
                     unit=" Hz for method 'log'" if strict else " (Hz)")
        if strict and f1 == f0:
            raise ParameterError(f"Chirp.f1 must differ from Chirp.f0 for method 'log' (a constant "
                                 f"frequency is kind: sine), got f0 = f1 = {f0:g} Hz")
        object.__setattr__(self, "method", method)
        object.__setattr__(self, "f0", f0)
        object.__setattr__(self, "f1", f1)
        object.__setattr__(self, "duration", _scalar("Chirp", "duration", self.duration, lower=0.0, strict=True,
                                                     unit=" (s)"))
        object.__setattr__(self, "t_start", _scalar("Chirp", "t_start", self.t_start, lower=0.0, unit=" (s)"))
        object.__setattr__(self, "amplitude", _per_actuator("Chirp", "amplitude", self.amplitude))
        object.__setattr__(self, "offset", _per_actuator("Chirp", "offset", self.offset))
        self._check_lengths()

    def phase(self, tau: np.ndarray) -> np.ndarray:
        """phi(tau) (rad) for tau = t - t_start in [0, duration]."""
        T, f0, f1 = self.duration, self.f0, self.f1
        if self.method == "linear":
            return 2.0 * np.pi * (f0 * tau + 0.5 * (f1 - f0) / T * tau * tau)
        k = math.log(f1 / f0)
        return 2.0 * np.pi * f0 * T / k * np.expm1(k * tau / T)

    def frequency(self, t: np.ndarray) -> np.ndarray:
        """Instantaneous frequency (Hz) at times t (s) inside the sweep."""
        s = (np.asarray(t, float) - self.t_start) / self.duration
        if self.method == "linear":
            return self.f0 + (self.f1 - self.f0) * s
        return self.f0 * (self.f1 / self.f0) ** s

    def _sample(self, t):
        tau = t - self.t_start
        inside = (tau >= 0.0) & (tau <= self.duration)
        wave = np.where(inside, np.sin(self.phase(np.clip(tau, 0.0, self.duration))), 0.0)
        return self._vec("offset") + self._vec("amplitude") * wave[:, None]


@with_config(_CONFIG)
@dataclass(frozen=True)
class Multisine(_Profile):
    """u(t) = offset + amplitude sum_k sin(2 pi f_k t + phi_k) (amplitude per component).

    frequencies: (K,) Hz, distinct, > 0.
    amplitude: (m,) N m, amplitude of each component (the peak of the sum is up to K times
        it; Schroeder phases keep it near sqrt(K/2) times it).
    phases: 'schroeder' (phi_k = -pi k (k - 1) / K, k = 1..K: low crest factor), 'zero', or
        (K,) rad explicitly.
    offset: (m,) N m (default 0).
    """

    frequencies: Annotated[tuple[float, ...], _d("Component frequencies (distinct, > 0), Hz.")]
    amplitude: Annotated[PerActuator, _d("Amplitude of each component, per actuator, N m.")]
    phases: Annotated[Union[str, tuple[float, ...]], _d("schroeder (low crest factor), zero, or one phase per component, rad.")] = "schroeder"
    offset: Annotated[PerActuator, _d("Offset per actuator, N m.")] = (0.0,)
    kind: Literal["multisine"] = field(default="multisine", kw_only=True)
    _PER_ACTUATOR: ClassVar[tuple[str, ...]] = ("amplitude", "offset")

    def __post_init__(self) -> None:
        if isinstance(self.frequencies, (str, bytes)) or not hasattr(self.frequencies, "__len__") \
                or len(self.frequencies) < 1:
            raise ParameterError(f"Multisine.frequencies must be a list of at least one frequency (Hz), "
                                 f"got {self.frequencies!r}")
        freqs = tuple(_scalar("Multisine", f"frequencies[{i}]", f, lower=0.0, strict=True, unit=" (Hz)")
                      for i, f in enumerate(self.frequencies))
        if len(set(freqs)) != len(freqs):
            raise ParameterError(f"Multisine.frequencies must be distinct, got {list(freqs)}")
        object.__setattr__(self, "frequencies", freqs)
        K = len(freqs)
        if isinstance(self.phases, str):
            _choice("Multisine", "phases", self.phases, ("schroeder", "zero"))
        else:
            ph = _per_actuator("Multisine", "phases", self.phases, unit=" (rad)")
            if len(ph) != K:
                raise ParameterError(f"Multisine.phases has {len(ph)} values but Multisine.frequencies has {K}")
            object.__setattr__(self, "phases", ph)
        object.__setattr__(self, "amplitude", _per_actuator("Multisine", "amplitude", self.amplitude))
        object.__setattr__(self, "offset", _per_actuator("Multisine", "offset", self.offset))
        self._check_lengths()

    def phase_values(self) -> np.ndarray:
        """(K,) rad, the component phases."""
        K = len(self.frequencies)
        if self.phases == "schroeder":
            k = np.arange(1, K + 1)
            return -np.pi * k * (k - 1) / K
        if self.phases == "zero":
            return np.zeros(K)
        return np.asarray(self.phases, float)

    def _sample(self, t):
        f = np.asarray(self.frequencies)
        wave = np.sin(2.0 * np.pi * t[:, None] * f[None, :] + self.phase_values()[None, :]).sum(axis=1)
        return self._vec("offset") + self._vec("amplitude") * wave[:, None]


_U_COLUMN = re.compile(r"^u([1-9][0-9]*)$")


@with_config(_CONFIG)
@dataclass(frozen=True)
class CsvProfile(_Profile):
    """Torques from a CSV file with a header ``t,u1,...,um`` (s, N m); rows in increasing t.

    path: file path (a spec loader resolves it relative to the spec file).
    interpolation: 'linear' (between rows) or 'zoh' (row i's torques over [t_i, t_{i+1}),
        the convention of measured data). Before the first row the first row's torques
        apply, after the last row the last row's.

    The file is read once, at construction; ``times`` (T,) s and ``values`` (T, m) N m keep
    the samples (not constructor arguments).
    """

    path: Annotated[str, _d("CSV file with the header t,u1..um (s, N m); a relative path is resolved against the spec file's directory.")]
    interpolation: Annotated[str, _d("Between rows: linear, or zoh (row i's torques over [t_i, t_{i+1})).")] = "linear"
    kind: Literal["csv"] = field(default="csv", kw_only=True)
    times: tuple[float, ...] = field(init=False)
    values: tuple[tuple[float, ...], ...] = field(init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.path, (str, Path)) or str(self.path) == "":
            raise ParameterError(f"CsvProfile.path must be a file path, got {self.path!r}")
        object.__setattr__(self, "path", str(self.path))
        object.__setattr__(self, "interpolation",
                           _choice("CsvProfile", "interpolation", self.interpolation, INTERPOLATIONS))
        table = read_csv_table(self.path, "CsvProfile.path", ParameterError)
        names = table.names
        if names[0] != "t" or len(names) < 2 or any(_U_COLUMN.match(n) is None for n in names[1:]) \
                or [int(_U_COLUMN.match(n).group(1)) for n in names[1:]] != list(range(1, len(names))):
            raise ParameterError(f"CsvProfile.path {self.path!r} line {table.header_line}: header must be "
                                 f"t,u1,...,um in this order, got {excerpt(','.join(names))}")
        if table.data.shape[0] < 1:
            raise ParameterError(f"CsvProfile.path {self.path!r}: no data rows")
        object.__setattr__(self, "times", tuple(float(v) for v in table.data[:, 0]))
        object.__setattr__(self, "values", tuple(tuple(float(v) for v in row) for row in table.data[:, 1:]))
        object.__setattr__(self, "_t", table.data[:, 0].copy())
        object.__setattr__(self, "_u", np.ascontiguousarray(table.data[:, 1:]))

    @property
    def m(self) -> int:
        return self._u.shape[1]

    def resolve(self, m: int) -> "CsvProfile":
        if m != self.m:
            raise ParameterError(f"CsvProfile.path {self.path!r} has {self.m} torque columns, "
                                 f"the rod has {m} actuators")
        return self

    def _sample(self, t):
        tt, uu = self._t, self._u
        if self.interpolation == "zoh":
            i = np.clip(np.searchsorted(tt, t, side="right") - 1, 0, len(tt) - 1)
            return uu[i]
        return np.stack([np.interp(t, tt, uu[:, j]) for j in range(uu.shape[1])], axis=1)


@dataclass(frozen=True)
class Stack(_Profile):
    """Profiles side by side: actuators 1..m_1 from parts[0], the next m_2 from parts[1], ...

    parts: a sequence of profiles (a YAML list of profile mappings, one per actuator).
    """

    parts: tuple

    def __post_init__(self) -> None:
        parts = self.parts
        if isinstance(parts, (str, bytes)) or not hasattr(parts, "__len__") or len(parts) < 1:
            raise ParameterError(f"Stack.parts must be a list of at least one torque profile, got {parts!r}")
        for i, p in enumerate(parts):
            if not isinstance(p, TorqueProfile):
                raise ParameterError(f"Stack.parts[{i}] is not a torque profile, got {p!r}")
        object.__setattr__(self, "parts", tuple(parts))

    @property
    def m(self) -> int:
        return sum(p.m for p in self.parts)

    def resolve(self, m: int) -> "Stack":
        if m != self.m:
            sizes = "+".join(str(p.m) for p in self.parts)
            raise ParameterError(f"the torque profiles drive {sizes} = {self.m} actuators, the rod has {m}")
        return self

    def _sample(self, t):
        return np.concatenate([p.sample(t) for p in self.parts], axis=1)


PROFILES: dict[str, type] = {
    "constant": Constant,
    "step": Step,
    "ramp": Ramp,
    "sine": Sine,
    "chirp": Chirp,
    "multisine": Multisine,
    "csv": CsvProfile,
}
"""YAML ``kind`` -> class; the remaining keys of the mapping are constructor keywords."""


def stack(parts) -> _Profile:
    """One profile, or a :class:`Stack` of a sequence of them (the YAML list form)."""
    return Stack(tuple(parts)) if isinstance(parts, (list, tuple)) else parts


# ------------------------------------------------------------------ CSV tables
@dataclass(frozen=True)
class CsvTable:
    """A numeric CSV file: column names (lower-cased, stripped), data (rows, columns) float64,
    and the 1-based file line of the header and of every data row."""

    path: str
    names: tuple[str, ...]
    data: np.ndarray
    header_line: int
    lines: np.ndarray

    def where(self, row: int, column: str | None = None) -> str:
        """'file 'd.csv' row 12 (line 14), column x20' for data row index `row` (0-based)."""
        col = f", column {column}" if column is not None else ""
        return f"{self.path!r} row {row + 1} (line {int(self.lines[row])}){col}"


def read_csv_table(path: str | Path, what: str, error: Callable[[str], Exception], *,
                   max_bytes: int = CSV_MAX_BYTES, select: Callable[[tuple[str, ...], int], Sequence[int]] | None = None,
                   max_rows: int | None = None) -> CsvTable:
    """Read a numeric CSV with a header row (the rules of rodrun.references' CSV reader).

    Regular files only, at most ``max_bytes`` (rodrun.safeio); blank lines and lines
    starting with '#' are skipped; the first other line is the header (column names,
    distinct); every data row has one finite number per column; a ``t`` column, if
    present, must increase strictly. Errors (raised as ``error(message)``) name ``what``,
    the file, the data row, its line and the column; file content is quoted only through
    ``safeio.excerpt``.

    ``select(names, header_line)``: the indices of the columns to keep (it may raise to refuse the
    header); the other columns' cells are neither parsed nor checked (e.g. the NaN reference columns
    of an exported open-loop run). ``max_rows``: more data rows than this is an error (checked
    before they are parsed).
    """
    path = str(path)
    text = read_user_text(path, what, error, max_bytes=max_bytes)
    if max_rows is not None and text.count("\n") > max_rows:  # maybe too long: count lazily before parsing
        _check_rows(text, max_rows, f"{what} {path!r}", error)
    header: list[str] | None = None
    header_line = 0
    rows: list[list[float]] = []
    lines: list[int] = []
    t_col = -1
    for lineno, cells in enumerate(csv.reader(text.splitlines()), start=1):
        cells = [c.strip() for c in cells]
        if not cells or all(c == "" for c in cells) or cells[0].startswith("#"):
            continue
        if header is None:
            names = [c.lower() for c in cells]
            bad = next((c for c in names if c == "" or _number(c) is not None), None)
            if bad is not None:
                raise error(f"{what} {path!r} line {lineno}: the first line must be a header naming the columns, "
                            f"got {excerpt(','.join(cells))}")
            dup = next((i for i, c in enumerate(names) if names.count(c) > 1), None)
            if dup is not None:
                raise error(f"{what} {path!r} line {lineno}: column {column_label(dup, names[dup])} appears "
                            f"twice in the header")
            header, header_line = names, lineno
            keep = list(range(len(names))) if select is None else [int(i) for i in select(tuple(names), lineno)]
            t_col = keep.index(names.index("t")) if "t" in names and names.index("t") in keep else -1
            continue
        row = len(rows)
        if max_rows is not None and row >= max_rows:
            raise error(f"{what} {path!r}: more than {max_rows} data rows (line {lineno}), the limit of this input")
        where = f"{what} {path!r} row {row + 1} (line {lineno})"
        if len(cells) != len(header):
            raise error(f"{where}: expected {len(header)} columns (as the header on line {header_line}), "
                        f"got {len(cells)}")
        values = []
        for col in keep:
            name, cell = header[col], cells[col]
            v = _number(cell)
            if v is None:
                raise error(f"{where}, column {column_label(col, name)}: not a number: "
                            f"{excerpt(cell) if cell else 'empty'}")
            if not math.isfinite(v):
                raise error(f"{where}, column {column_label(col, name)}: must be finite, got {excerpt(cell)}")
            values.append(v)
        if t_col >= 0 and rows and not values[t_col] > rows[-1][t_col]:
            raise error(f"{where}, column t: times must increase strictly, got t = {values[t_col]!r} s "
                        f"after t = {rows[-1][t_col]!r} s (line {lines[-1]})")
        rows.append(values)
        lines.append(lineno)
    if header is None:
        raise error(f"{what} {path!r}: empty (no header line)")
    data = np.array(rows, dtype=np.float64).reshape(len(rows), len(keep))
    return CsvTable(path=path, names=tuple(header[i] for i in keep), data=data, header_line=header_line,
                    lines=np.array(lines, dtype=np.int64))


#: column names quoted in errors as they are: the names rodrun's CSV files use (anything else is
#: named by its position, so a header line of a file that is not a CSV is never echoed)
_SAFE_NAME = re.compile(r"^(?:t|[uxy][0-9]{1,6}|[xy]@[0-9.eE+-]{1,12})$")


def _check_rows(text: str, max_rows: int, where: str, error: Callable[[str], Exception]) -> None:
    """Refuse more than ``max_rows`` data rows (after the header) without splitting the whole text:
    a 1e7-row file is refused after reading max_rows lines, not after parsing all of them."""
    rows, start, lineno = -1, 0, 0  # the header is the first counted line
    while start <= len(text):
        end = text.find("\n", start)
        end = len(text) if end < 0 else end
        lineno += 1
        cells = text[start:end].strip().strip(",; \t")
        if cells and not cells.startswith("#"):
            rows += 1
            if rows > max_rows:
                raise error(f"{where}: more than {max_rows} data rows (line {lineno}), the limit of this input")
        start = end + 1


def column_label(index: int, name: str) -> str:
    """'u1' for a column name of the rodrun forms, else its 1-based position ('3')."""
    return name if _SAFE_NAME.match(name) else str(index + 1)


def _number(cell: str) -> float | None:
    try:
        return float(cell)
    except ValueError:
        return None
