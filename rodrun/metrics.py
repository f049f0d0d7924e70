"""Run metrics from logged channels, and regression checks against baselines.

Pure core: :func:`compute_metrics` takes the ``channels[name][field]`` arrays
of :mod:`rodrun.channels` (an in-memory ``SimResult`` or a log read back by
``rodrun.log.read_run`` -- the same layout) and a :class:`RunEnd`, and returns a
flat, JSON-ready dict. ``rodrun sim`` and ``rodrun metrics`` both go through
:func:`metrics_from_run`, so recomputing from the MCAP gives exactly the
numbers in ``metrics.json`` (float64 arithmetic, Python floats that round-trip
through JSON with ``repr``).

Every metric's definition, unit and window is in :data:`METRIC_DOCS` (printed by
``rodrun metrics --explain``, and the README's table). "window" = samples with
``t0 <= t <= t1`` (``spec.metrics.window``; ``t1`` None = the end of the run), by
default (0.3 s, end), i.e. after the start-up transient. Every metric is an
aggregate of per-tick series (``/output.error``, ``/control.u`` and ``.s``, the
plant and estimate node positions): sums, maxima, a mean and, for settle_time,
the last threshold crossing, so each is accumulated block by block
(:class:`MetricsAccumulator`): ``rodrun sim`` while the run streams, ``rodrun
metrics RUN`` one MCAP chunk at a time (:func:`metrics_from_log`); neither keeps
a per-tick array of the run. Sums go over fixed groups of GROUP_ROWS rows, so
the numbers do not depend on how the run was split (bit-identical across the
three paths); the former whole-array implementation is the tests' oracle
(tests/metrics_oracle.py, equal to round-off of the summation order).

Baselines (``rodrun check``): the circle task has two steady S-shape branches
(the mid-rod bulges left or right of the base-to-tip chord) and round-off at the
1-ulp level picks one; they differ by 3-26 % in the tracking and torque metrics
while each branch reproduces to <= 0.1 % (benchmarks/baseline_variation.py).
So a baseline keeps per-branch ``values`` and :func:`check` compares a run with
the values of the branch it took (``shape_branch``), which lets the tolerances
be the round-off spread (0.1-0.3 %) instead of the branch gap.

Every aggregate over actuators is symmetric (pooled squares, max of absolute
values), so a run and its mirror image (u -> -u, actuators swapped) have the
same torque metrics. A metric that cannot be computed (empty window after a
diverged or short run, non-finite samples) is ``None`` and ``reasons[name]``
says why; nothing raises on a bad run.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .channels import RunEnd
from .errors import RodrunError
from .fmt import seconds as _seconds

DEFAULT_WINDOW: tuple[float, float | None] = (0.3, None)
SETTLE_THRESHOLD = 1e-3  # m, the default of spec.metrics.settle_threshold
SETTLE_HOLD_FRACTION = 0.1  # of the window length: the hold of settle_time when the reference has no period
STRAIGHT_FRACTION = 0.01  # |mid_offset| up to this fraction of the rod length: no S-shape branch ("straight")

#: (name, unit, window, definition) of every metric: `rodrun metrics --explain`, the README table.
METRIC_DOCS: tuple[tuple[str, str, str, str], ...] = (
    ("tip_error_rms", "m", "window",
     "sqrt(mean |e|^2) over the window samples; e = position part (first two components) of /output.error "
     "= y_true - r, the true output (no sensor noise) minus the reference: the tip for tip_position and "
     "tip_pose, the chosen node for node_position"),
    ("tip_error_max", "m", "window", "max |e| over the window samples (e as for tip_error_rms)"),
    ("tip_angle_error_rms", "rad", "window",
     "sqrt(mean e_a^2) over the window samples; e_a = angle component of /output.error (tip link angle minus "
     "reference angle, as the controller sees it, not wrapped); tip_pose output only, null otherwise"),
    ("tip_angle_error_max", "rad", "window", "max |e_a| over the window samples (tip_pose output only)"),
    ("settle_time", "s", "run start to window end",
     "first time t_s after which |e| stays <= metrics.settle_threshold (default 1 mm) up to the window end, "
     "linearly interpolated at the last crossing; it must stay below for at least one reference period "
     "(10 % of the window length when the reference has no period) before the window end, else null with "
     "the reason; 0 when |e| never exceeds the threshold"),
    ("torque_rms", "N m", "window",
     "sqrt(mean u_j^2) over the window samples and all actuators j (pooled); u = /control.u, the torque "
     "applied to the plant (after limit and lag)"),
    ("torque_max", "N m", "window",
     "max |u_j| over the window samples and actuators: the steady-state peak (compare torque_peak)"),
    ("torque_peak", "N m", "whole run",
     "max |u_j| over the whole run and all actuators, the start-up transient included"),
    ("torque_peak_time", "s", "whole run", "first time torque_peak is reached"),
    ("torque_rate_rms", "N m/s", "window",
     "sqrt(mean ((u_j,k+1 - u_j,k) / (t_k+1 - t_k))^2): forward differences between consecutive logged "
     "window samples (so it depends on log.every), pooled over actuators"),
    ("estimation_error_rms", "m", "window",
     "sqrt(mean over window samples and model nodes j = 1..Nm of |p_plant(j/Nm) - p_est,j|^2): every "
     "estimated node, not only the sensed ones, against the plant polyline interpolated at the same "
     "arc-length fraction (Np may differ from Nm); the shared base node 0 is left out"),
    ("sliding_rms", "m/s", "window",
     "sqrt(mean s_i^2) over the window samples and outputs; s = /control.s = e_dot + alpha e of the sliding-"
     "mode loop (eq. 15; rad/s for the angle of tip_pose); 0 for PD, which logs s as zeros"),
    ("mid_offset", "m", "window",
     "mean over the window samples of the signed distance of the plant's mid-arc point (arc-length fraction "
     "0.5) from the base-to-tip chord, > 0 when it lies to the left looking from base to tip"),
    ("shape_branch", "", "window",
     "the steady shape the run took: mid-left / mid-right by the sign of mid_offset; straight when "
     "|mid_offset| <= 1 % of the rod length; mixed when the per-sample offset is beyond that band on both "
     "sides inside the window (the run changed branch); `rodrun check` compares each branch with its own values"),
    ("status", "", "run", "completed, diverged or interrupted (how the run ended)"),
    ("sim_time", "s", "run", "simulated time reached"),
    ("wall_time", "s", "run", "wall-clock time of the run loop, the sinks' work and finishing the log"),
    ("realtime_factor", "", "run", "sim_time / wall_time (null if wall_time is 0)"),
    ("steps", "", "run", "plant integration steps taken"),
    ("window", "s", "", "[t0, t1] as used (t1 null = end of the run)"),
    ("window_samples", "", "window", "number of logged samples in the window"),
)

#: Numeric metric names that a baseline may check (besides "status").
NUMERIC_METRICS: tuple[str, ...] = (
    "tip_error_rms",
    "tip_error_max",
    "tip_angle_error_rms",
    "tip_angle_error_max",
    "settle_time",
    "torque_rms",
    "torque_max",
    "torque_peak",
    "torque_peak_time",
    "torque_rate_rms",
    "estimation_error_rms",
    "sliding_rms",
    "mid_offset",
    "sim_time",
    "wall_time",
    "realtime_factor",
    "steps",
    "window_samples",
)
UNITS: dict[str, str] = {name: unit for name, unit, _, _ in METRIC_DOCS}


class BaselineError(RodrunError, ValueError):
    """A missing, unreadable or malformed baseline file (names the file and the field)."""

    exit_code = 2


# ------------------------------------------------------------------ helpers
def _field(channels: Mapping, name: str, fld: str) -> np.ndarray | None:
    ch = channels.get(name)
    if ch is None or fld not in ch:
        return None
    return np.asarray(ch[fld], dtype=np.float64)


def _times(channels: Mapping, name: str) -> np.ndarray | None:
    return _field(channels, name, "t")


def _rms(values: np.ndarray) -> float:
    """sqrt of the mean of squares over all entries (time and components)."""
    return float(np.sqrt(np.mean(np.square(values))))


def _window_mask(t: np.ndarray, window: tuple[float, float | None]) -> np.ndarray:
    t0, t1 = window
    mask = t >= t0
    if t1 is not None:
        mask &= t <= t1
    return mask


def _as_2d(a: np.ndarray) -> np.ndarray:
    return a.reshape(a.shape[0], -1)


def normalize_window(window: Any) -> tuple[float, float | None]:
    """(t0, t1) from a sequence of 1-2 numbers (t1 None or missing = end of run); validated."""
    if window is None:
        return DEFAULT_WINDOW
    try:
        items = list(window)
    except TypeError:
        raise BaselineError(f"window must be [t0, t1] in s, got {window!r}") from None
    if not 1 <= len(items) <= 2:
        raise BaselineError(f"window must be [t0, t1] in s, got {window!r}")
    try:
        t0 = float(items[0])
        t1 = None if len(items) == 1 or items[1] is None else float(items[1])
    except (TypeError, ValueError):
        raise BaselineError(f"window must be numbers [t0, t1] in s, got {window!r}") from None
    if not math.isfinite(t0) or t0 < 0 or (t1 is not None and (not math.isfinite(t1) or t1 < t0)):
        raise BaselineError(f"window must satisfy 0 <= t0 <= t1 (s), got {window!r}")
    return (t0, t1)


# ------------------------------------------------------------------ pieces
def settle(t: np.ndarray, err_norm: np.ndarray, threshold: float = SETTLE_THRESHOLD,
           hold: float = 0.0) -> tuple[float | None, str]:
    """(settle time s or None, why None) of an error norm series ending at the window end.

    t: (T,) s increasing, from the run start to the end of the metrics window;
    err_norm: (T,) m. The settle time t_s is the first time after which the
    norm stays <= ``threshold`` up to ``t[-1]``: between the last exceeding
    sample k and sample k+1 the crossing is linearly interpolated; t[0] if the
    norm never exceeds the threshold. It counts only if the norm then stays
    below for at least ``hold`` s (one reference period, CLARIFICATIONS), i.e.
    ``t[-1] - t_s >= hold``; otherwise None with the reason.
    """
    if t.size == 0:
        return None, "no samples up to the window end"
    above = np.flatnonzero(err_norm > threshold)
    if above.size == 0:
        ts = float(t[0])
    else:
        k = int(above[-1])
        if k == t.size - 1:
            return None, (f"error norm {float(err_norm[k]):.3g} m above the threshold {threshold!r} m at the "
                          f"window's last sample (t = {_seconds(t[k])}): not settled")
        n0, n1 = err_norm[k], err_norm[k + 1]
        frac = (n0 - threshold) / (n0 - n1)  # n0 > threshold >= n1, so 0 < frac <= 1
        ts = float(t[k] + frac * (t[k + 1] - t[k]))
    if float(t[-1]) - ts < hold * (1.0 - 1e-9):  # relative slack: t on a float grid
        return None, (f"error norm below {threshold!r} m only from t = {_seconds(ts)} to the window end "
                      f"{_seconds(t[-1])}, less than the required hold of {_seconds(hold)} (one reference period, "
                      f"or 10 % of the window): not settled")
    return ts, ""


def settle_time(t: np.ndarray, err_norm: np.ndarray, threshold: float = SETTLE_THRESHOLD,
                hold: float = 0.0) -> float | None:
    """The settle time of :func:`settle` (s), or None when it did not settle."""
    return settle(t, err_norm, threshold, hold)[0]


def reference_period(exp: Any) -> float | None:
    """Period (s) of an experiment's reference: 1 / its lowest positive frequency, or None (not periodic)."""
    freq = getattr(getattr(exp, "reference", None), "frequency", None) if exp is not None else None
    if freq is None:
        return None
    freqs = np.ravel(np.asarray(freq, dtype=float))
    freqs = freqs[np.isfinite(freqs) & (freqs > 0)]
    return float(1.0 / freqs.min()) if freqs.size else None


def mid_offsets(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Signed distance (T,) m of the mid-arc point of polylines (T, n+1) from their base-to-tip chord.

    > 0 when the mid point lies to the left of the chord looking from node 0 to
    node n (the z component of chord x (mid - base), over |chord|). The sign
    tells the two S-shape branches of a rod whose tip circles above its base.
    """
    mx, my = interpolate_polyline(x, y, np.array([0.5]))
    cx, cy = x[:, -1] - x[:, 0], y[:, -1] - y[:, 0]
    bx, by = mx[:, 0] - x[:, 0], my[:, 0] - y[:, 0]
    return (cx * by - cy * bx) / np.hypot(cx, cy)


def shape_branch(offsets: np.ndarray, rod_length: float) -> str:
    """mid-left / mid-right / straight / mixed from per-sample mid offsets (m) of the window (see METRIC_DOCS)."""
    band = STRAIGHT_FRACTION * rod_length
    mean = float(np.mean(offsets))
    if np.any(offsets > band) and np.any(offsets < -band):
        return "mixed"
    if abs(mean) <= band:
        return "straight"
    return "mid-left" if mean > 0 else "mid-right"


def interpolate_polyline(x: np.ndarray, y: np.ndarray, fractions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points of the polylines (T, n+1) at arc-length fractions (k,) in [0, 1] -> (T, k) each.

    The nodes of a discrete rod are equally spaced in arc length (links of
    length h = L/N, eq. 6), so node i sits at fraction i/N and a point at
    fraction s lies on link ceil(s N) at the linear position s N - floor(s N).
    """
    n = x.shape[1] - 1
    pos = np.asarray(fractions, dtype=np.float64) * n
    k = np.clip(np.floor(pos).astype(int), 0, max(n - 1, 0))
    w = pos - k
    if n == 0:
        return x[:, [0] * len(pos)], y[:, [0] * len(pos)]
    return (1.0 - w) * x[:, k] + w * x[:, k + 1], (1.0 - w) * y[:, k] + w * y[:, k + 1]


def estimation_error(channels: Mapping) -> tuple[np.ndarray, np.ndarray] | None:
    """(t (T,), per-sample mean squared node distance (T,) m^2) between plant and estimate.

    Compared at the model's nodes 1..Nm (arc-length fractions j/Nm) with the
    plant polyline interpolated there, so Np != Nm is fine. None if either
    channel is absent.
    """
    derived = channels.get("/derived", {})  # precomputed per tick (rodrun.log.series, a log read in chunks)
    if "estimation_d2" in derived:
        return derived["t"], derived["estimation_d2"]
    px, py = _field(channels, "/plant", "x"), _field(channels, "/plant", "y")
    ex, ey = _field(channels, "/estimate", "x"), _field(channels, "/estimate", "y")
    t = _times(channels, "/estimate")
    if t is None:
        t = _times(channels, "/plant")
    if px is None or py is None or ex is None or ey is None or t is None:
        return None
    px, py, ex, ey = _as_2d(px), _as_2d(py), _as_2d(ex), _as_2d(ey)
    T = min(px.shape[0], ex.shape[0], t.shape[0])
    px, py, ex, ey, t = px[:T], py[:T], ex[:T], ey[:T], t[:T]
    nm = ex.shape[1] - 1
    if nm < 1:
        return t, np.zeros(T)
    fractions = np.arange(1, nm + 1) / nm
    ix, iy = interpolate_polyline(px, py, fractions)
    d2 = np.square(ix - ex[:, 1:]) + np.square(iy - ey[:, 1:])
    return t, np.mean(d2, axis=1)


# ------------------------------------------------------------------ main entry
def compute_metrics(
    channels: Mapping[str, Mapping[str, np.ndarray]],
    end: RunEnd,
    window: tuple[float, float | None] = DEFAULT_WINDOW,
    *,
    settle_threshold: float = SETTLE_THRESHOLD,
    settle_hold: float | None = None,
) -> dict:
    """Metrics of one run (see the module docstring for every definition).

    channels: ``channels[name][field] -> (T, ...)`` float arrays with ``"t"``
    (T,) s per channel (layout of :mod:`rodrun.channels`), or the metric series
    of :mod:`rodrun.log.series` (``/derived``). end: how the run ended. window:
    (t0, t1) s, t1 None = end. settle_threshold (m) and settle_hold (s; None =
    10 % of the window length) define settle_time, see :func:`settle`. Returns a
    flat dict of floats, ints, strings and None, plus ``reasons`` {metric: why it
    is None}. Never raises on a short, diverged or non-finite run.

    The same :class:`MetricsAccumulator` a streaming run uses, fed the whole
    arrays at once: its sums go over fixed groups of rows, so any split of the
    run into blocks gives bit-identical metrics.
    """
    from .log.series import series_of

    acc = MetricsAccumulator(window, settle_threshold=settle_threshold, settle_hold=settle_hold)
    acc.add(series_of(channels))
    return acc.result(end)


#: rows per summation group of :class:`MetricsAccumulator` (sums are formed per group, then added in
#: order, so the result does not depend on how the run was split into blocks or chunks)
GROUP_ROWS = 4096


class _Stream:
    """Rows of one channel of the metric series, regrouped into GROUP_ROWS-row groups."""

    def __init__(self, fields: tuple[str, ...]) -> None:
        self.fields = fields
        self.parts: list[dict[str, np.ndarray]] = []
        self.pending = 0
        self.rows = 0  # rows handed to the group function so far
        self.last_t: float | None = None

    def add(self, part: Mapping[str, np.ndarray], fn) -> None:
        # copies: a sink's block is only valid during its write_block call
        t = np.array(part["t"], dtype=np.float64)
        cols = {f: _as_2d(np.array(part[f], dtype=np.float64)) for f in self.fields if f in part}
        n = min([t.shape[0], *(c.shape[0] for c in cols.values())])
        if n == 0:
            return
        self.parts.append({"t": t[:n], **{f: c[:n] for f, c in cols.items()}})
        self.pending += n
        self.last_t = float(t[n - 1])
        while self.pending >= GROUP_ROWS:
            self._flush(GROUP_ROWS, fn)

    def close(self, fn) -> None:
        while self.pending:
            self._flush(min(self.pending, GROUP_ROWS), fn)

    def _flush(self, k: int, fn) -> None:
        if len(self.parts) == 1 or self.parts[0]["t"].shape[0] >= k:
            first = self.parts[0]
            group = {f: v[:k] for f, v in first.items()}
            rest = {f: v[k:] for f, v in first.items()}
            self.parts = ([rest] if rest["t"].shape[0] else []) + self.parts[1:]
        else:
            keys = [f for f in self.parts[0] if all(f in p for p in self.parts)]
            joined = {f: np.concatenate([p[f] for p in self.parts]) for f in keys}
            group = {f: v[:k] for f, v in joined.items()}
            rest = {f: v[k:] for f, v in joined.items()}
            self.parts = [rest] if rest["t"].shape[0] else []
        self.pending -= k
        self.rows += k
        fn(group)


class _Window:
    """Streaming reductions of one field over the metrics window: count, finiteness, sum of squares
    (or of values), max |x|, min and max; each group summed by numpy, the group sums added in order."""

    def __init__(self) -> None:
        self.rows = 0
        self.entries = 0
        self.finite = True
        self.sum_sq = 0.0
        self.sum = 0.0
        self.max_abs = -math.inf
        self.max = -math.inf
        self.min = math.inf
        self.first: np.ndarray | None = None  # the window's first row

    def add(self, w: np.ndarray, *, squares: bool = True, values: bool = False) -> None:
        if w.shape[0] == 0:
            return
        if self.first is None:
            self.first = w[0].copy()
        self.rows += w.shape[0]
        self.entries += w.size
        if self.finite and not np.all(np.isfinite(w)):
            self.finite = False  # the sums go on: inf and nan propagate as in a sum over the whole window
        if squares:
            self.sum_sq += float(np.sum(np.square(w)))
            self.max_abs = max(self.max_abs, float(np.max(np.abs(w))))
        if values:
            self.sum += float(np.sum(w))
            self.max = max(self.max, float(np.max(w)))
            self.min = min(self.min, float(np.min(w)))

    def rms(self) -> float:
        return math.sqrt(self.sum_sq / self.entries)


class MetricsAccumulator:
    """Every metric of :func:`compute_metrics`, accumulated from blocks of the metric series.

    ``add(part)`` takes ``part[channel][field]`` arrays of consecutive rows in the
    layout of :func:`rodrun.log.series.series_of` (``/output``: t, error;
    ``/control``: t, u, s; ``/derived``: t, estimation_d2, mid_offset,
    polyline_length), any number of rows per call; ``result(end)`` returns the
    metrics dict. Memory is O(GROUP_ROWS), whatever the run's length: sums of
    squares, maxima, the window's first row, the settle state (last sample above
    the threshold and the one after it), the torque peak and its time, the
    previous window sample of u for the rates.
    """

    def __init__(self, window: tuple[float, float | None] | Any = DEFAULT_WINDOW, *,
                 settle_threshold: float = SETTLE_THRESHOLD, settle_hold: float | None = None) -> None:
        self.window = normalize_window(window)
        self.threshold = float(settle_threshold)
        self.hold = settle_hold
        self._streams = {"/output": _Stream(("error",)), "/control": _Stream(("u", "s")),
                         "/derived": _Stream(("estimation_d2", "mid_offset", "polyline_length"))}
        self._seen: dict[str, set[str]] = {ch: set() for ch in self._streams}
        self._fns = {"/output": self._output, "/control": self._control, "/derived": self._derived}
        # /output
        self._err, self._angle, self._err_all = _Window(), _Window(), _Window()
        self._err_cols = 0
        self._no_reference = True  # every error sample NaN so far: r is NaN, an open-loop run without one
        self._settle_rows = 0
        self._settle_finite = True
        self._settle_first_t: float | None = None
        self._settle_last_t: float | None = None
        self._above: tuple[float, float] | None = None  # (t_k, |e|_k) of the last sample above the threshold
        self._after: tuple[float, float] | None = None  # the sample after it
        # /control
        self._u, self._s, self._rate = _Window(), _Window(), _Window()
        self._rate_ok = True
        self._u_prev: tuple[float, np.ndarray] | None = None  # previous window sample (t, u)
        self._u_all_rows = 0
        self._peak_finite = True
        self._peak: tuple[float, float] | None = None  # (max |u|, its first time)
        # /derived
        self._d2, self._mid, self._length = _Window(), _Window(), _Window()

    # ---------------------------------------------------------------- feeding
    def add(self, part: Mapping[str, Mapping[str, np.ndarray]]) -> None:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            for ch, stream in self._streams.items():
                fields = part.get(ch)
                if fields is None or "t" not in fields:
                    continue
                self._seen[ch].update(f for f in stream.fields if f in fields)
                stream.add(fields, self._fns[ch])

    def _mask(self, t: np.ndarray) -> np.ndarray:
        return _window_mask(t, self.window)

    def _output(self, g: dict[str, np.ndarray]) -> None:
        if "error" not in g:
            return
        t, err = g["t"], g["error"]
        self._err_cols = err.shape[1]
        self._no_reference = self._no_reference and bool(np.all(np.isnan(err)))
        mask = self._mask(t)
        w = err[mask]
        self._err_all.add(w, squares=False)  # finiteness of every component in the window
        if self._err_all.finite and w.shape[0]:
            norm = np.sqrt(np.sum(np.square(w[:, :2]), axis=1))
            self._err.add(norm[:, None])
            if w.shape[1] >= 3:
                self._angle.add(np.abs(w[:, 2:3]))
        # settle: every sample up to the window end
        keep = t <= self.window[1] if self.window[1] is not None else np.ones(t.size, bool)
        tk = t[keep]
        if tk.size == 0:
            return
        norm_all = np.sqrt(np.sum(np.square(err[keep, :2]), axis=1))
        self._settle_rows += tk.size
        if self._settle_first_t is None:
            self._settle_first_t = float(tk[0])
        self._settle_last_t = float(tk[-1])
        if not np.all(np.isfinite(norm_all)):
            self._settle_finite = False
        if self._above is not None and self._after is None:
            self._after = (float(tk[0]), float(norm_all[0]))
        above = np.flatnonzero(norm_all > self.threshold)
        if above.size:
            k = int(above[-1])
            self._above = (float(tk[k]), float(norm_all[k]))
            self._after = (float(tk[k + 1]), float(norm_all[k + 1])) if k + 1 < tk.size else None

    def _control(self, g: dict[str, np.ndarray]) -> None:
        t = g["t"]
        mask = self._mask(t)
        if "u" in g:
            u = g["u"]
            # whole run: the peak and its first time
            self._u_all_rows += u.shape[0]
            mag = np.max(np.abs(u), axis=1)
            if not np.all(np.isfinite(mag)):
                self._peak_finite = False
            elif self._peak_finite:
                k = int(np.argmax(mag))
                if self._peak is None or mag[k] > self._peak[0]:
                    self._peak = (float(mag[k]), float(t[k]))
            w, tw = u[mask], t[mask]
            self._u.add(w)
            if self._u.finite and w.shape[0]:
                if self._u_prev is not None:
                    w2, tw2 = np.concatenate([self._u_prev[1][None, :], w]), np.concatenate([[self._u_prev[0]], tw])
                else:
                    w2, tw2 = w, tw
                if w2.shape[0] >= 2:
                    dt = np.diff(tw2)
                    if np.any(dt <= 0):
                        self._rate_ok = False
                    elif self._rate_ok:
                        self._rate.add(np.diff(w2, axis=0) / dt[:, None])
                self._u_prev = (float(tw[-1]), w[-1].copy())
        if "s" in g:
            self._s.add(g["s"][mask])

    def _derived(self, g: dict[str, np.ndarray]) -> None:
        mask = self._mask(g["t"])
        if "estimation_d2" in g:
            self._d2.add(g["estimation_d2"][mask], squares=False, values=True)
        if "mid_offset" in g:
            self._mid.add(g["mid_offset"][mask], squares=False, values=True)
        if "polyline_length" in g:
            self._length.add(g["polyline_length"][mask], squares=False)

    # ---------------------------------------------------------------- result
    def result(self, end: RunEnd) -> dict:
        """The metrics dict of :func:`compute_metrics` (call once, after the last block)."""
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            for ch, stream in self._streams.items():
                stream.close(self._fns[ch])
            return self._result(end)

    def last_time(self) -> float | None:
        """Time of the last sample seen of /control (else /output), None if none."""
        for ch in ("/control", "/output"):
            if self._streams[ch].last_t is not None:
                return self._streams[ch].last_t
        return None

    def _result(self, end: RunEnd) -> dict:
        window = self.window
        out: dict[str, Any] = {}
        reasons: dict[str, str] = {}

        def put(name: str, value: float | None, why: str | None = None) -> None:
            if value is not None and not math.isfinite(value):
                why, value = why or f"non-finite value ({value!r})", None
            out[name] = value
            if value is None:
                reasons[name] = why or "not computed"

        window_txt = f"[{window[0]!r}, {'end' if window[1] is None else repr(window[1])}] s"

        def why_not(ch: str, fld: str, acc: _Window) -> str:
            """'' if the window reduction of ch.fld is usable, else the reason."""
            if fld not in self._seen[ch]:
                return f"channel {ch}.{fld} not logged"
            if acc.rows == 0:
                last = self._streams[ch].last_t
                last_txt = _seconds(last) if last is not None else "no samples"
                return f"no samples in window {window_txt} (last sample {last_txt}, status {end.status})"
            if not acc.finite and ch == "/output" and self._no_reference:
                return "no reference to track (an open-loop run without one logs r and the error as NaN)"
            if not acc.finite:
                return f"non-finite samples of {ch}.{fld} in window {window_txt}"
            return ""

        # -- tracking error (position part of /output.error)
        why = why_not("/output", "error", self._err_all)
        if not why:
            put("tip_error_rms", self._err.rms())
            put("tip_error_max", self._err.max_abs)
            samples = self._err.rows
            if self._err_cols >= 3:
                put("tip_angle_error_rms", self._angle.rms())
                put("tip_angle_error_max", self._angle.max_abs)
            else:
                for name in ("tip_angle_error_rms", "tip_angle_error_max"):
                    put(name, None, "the output has no angle (only controller.output tip_pose has one)")
        else:
            for name in ("tip_error_rms", "tip_error_max", "tip_angle_error_rms", "tip_angle_error_max"):
                put(name, None, why)
            samples = 0

        if "error" not in self._seen["/output"] or self._streams["/output"].rows == 0:
            put("settle_time", None, "channel /output.error not logged or empty")
        elif not self._settle_finite:
            put("settle_time", None, "no reference to track" if self._no_reference else "non-finite samples of /output.error")
        elif self._settle_rows == 0 or self._settle_last_t < window[0]:
            put("settle_time", None, f"no samples in window {window_txt} (status {end.status})")
        else:
            t_end = self._settle_last_t if window[1] is None else float(window[1])
            hold = self.hold if self.hold is not None else SETTLE_HOLD_FRACTION * (t_end - window[0])
            st, why = self._settle(hold)
            put("settle_time", st, why)

        # -- torques (pooled over actuators: symmetric under mirror images)
        why = why_not("/control", "u", self._u)
        if not why:
            put("torque_rms", self._u.rms())
            put("torque_max", self._u.max_abs)
            if self._u.rows >= 2:
                if not self._rate_ok:
                    put("torque_rate_rms", None, "non-increasing /control times in window")
                else:
                    put("torque_rate_rms", self._rate.rms())
            else:
                put("torque_rate_rms", None, f"fewer than 2 samples in window {window_txt}")
        else:
            for name in ("torque_rms", "torque_max", "torque_rate_rms"):
                put(name, None, why)

        if "u" not in self._seen["/control"] or self._u_all_rows == 0:
            put("torque_peak", None, "channel /control.u not logged or empty")
            put("torque_peak_time", None, "channel /control.u not logged or empty")
        elif not self._peak_finite:
            put("torque_peak", None, "non-finite samples of /control.u")
            put("torque_peak_time", None, "non-finite samples of /control.u")
        else:
            put("torque_peak", self._peak[0])
            put("torque_peak_time", self._peak[1])

        # -- state estimation
        if "estimation_d2" not in self._seen["/derived"]:
            put("estimation_error_rms", None, "channels /plant or /estimate x, y not logged")
        elif self._d2.rows == 0:
            put("estimation_error_rms", None, f"no samples in window {window_txt} (status {end.status})")
        elif not self._d2.finite:
            put("estimation_error_rms", None, f"non-finite node positions in window {window_txt}")
        else:
            put("estimation_error_rms", math.sqrt(self._d2.sum / self._d2.rows))

        # -- sliding variable
        why = why_not("/control", "s", self._s)
        put("sliding_rms", None if why else self._s.rms(), why or None)

        # -- which steady shape (S-shape branch) the plant took
        if "mid_offset" in self._seen["/derived"]:
            why = why_not("/derived", "mid_offset", self._mid) or why_not("/derived", "polyline_length", self._length)
        elif "polyline_length" in self._seen["/derived"]:
            why = "the plant has fewer than 2 links: no mid point"
        else:
            why = "channel /plant.x not logged"
        if why:
            put("mid_offset", None, why)
            out["shape_branch"] = None
            reasons["shape_branch"] = why
        else:
            mean = self._mid.sum / self._mid.rows
            put("mid_offset", mean)
            if out["mid_offset"] is None:
                out["shape_branch"] = None
                reasons["shape_branch"] = reasons["mid_offset"]
            else:
                band = STRAIGHT_FRACTION * float(self._length.first[0])
                if self._mid.max > band and self._mid.min < -band:
                    out["shape_branch"] = "mixed"
                elif abs(mean) <= band:
                    out["shape_branch"] = "straight"
                else:
                    out["shape_branch"] = "mid-left" if mean > 0 else "mid-right"

        # -- run facts
        out["status"] = str(end.status)
        put("sim_time", float(end.sim_time))
        put("wall_time", float(end.wall_time))
        if end.wall_time > 0:
            put("realtime_factor", float(end.sim_time) / float(end.wall_time))
        else:
            put("realtime_factor", None, "wall_time is 0")
        out["steps"] = int(end.steps)
        out["window"] = [window[0], window[1]]
        out["window_samples"] = samples
        if end.message:
            out["message"] = str(end.message)
        out["reasons"] = reasons
        return out

    def _settle(self, hold: float) -> tuple[float | None, str]:
        """:func:`settle` over the streamed samples up to the window end (same arithmetic)."""
        threshold = self.threshold
        t_last = self._settle_last_t
        if self._above is None:
            ts = self._settle_first_t
        elif self._after is None:
            t_k, n_k = self._above
            return None, (f"error norm {n_k:.3g} m above the threshold {threshold!r} m at the "
                          f"window's last sample (t = {_seconds(t_k)}): not settled")
        else:
            (t0, n0), (t1, n1) = self._above, self._after
            frac = (n0 - threshold) / (n0 - n1)  # n0 > threshold >= n1, so 0 < frac <= 1
            ts = float(t0 + frac * (t1 - t0))
        if t_last - ts < hold * (1.0 - 1e-9):  # relative slack: t on a float grid
            return None, (f"error norm below {threshold!r} m only from t = {_seconds(ts)} to the window end "
                          f"{_seconds(t_last)}, less than the required hold of {_seconds(hold)} (one reference "
                          f"period, or 10 % of the window): not settled")
        return ts, ""


def experiment_of(run: Any):
    """The resolved Experiment recorded with a run (its attached spec), or None if absent or invalid."""
    text = getattr(run.info, "spec_yaml", "") or ""
    return _experiment_of_text(text) if text else None


@functools.lru_cache(maxsize=32)
def _experiment_of_text(text: str):
    """Validating and resolving a spec once per text: plots and metrics ask for the same run's several
    times (an Experiment is frozen, so the one object can be shared)."""
    from .spec import experiment_from_yaml

    try:
        return experiment_from_yaml(text)
    except RodrunError:
        return None


def metric_settings(exp: Any, window: tuple[float, float | None] | None = None
                    ) -> tuple[tuple[float, float | None], float, float | None]:
    """(window, settle threshold m, settle hold s or None) of an experiment (None: the defaults).

    window None -> the experiment's ``metrics.window`` if given, else :data:`DEFAULT_WINDOW`; the
    threshold is ``metrics.settle_threshold``, the hold one period of its reference (None = 10 % of
    the window)."""
    if window is None:
        window = tuple(exp.metrics.window) if exp is not None else DEFAULT_WINDOW
    threshold = float(getattr(getattr(exp, "metrics", None), "settle_threshold", SETTLE_THRESHOLD))
    return normalize_window(window), threshold, reference_period(exp)


def _end_of(run_end: RunEnd | None, last: float | None) -> RunEnd:
    if run_end is not None:
        return run_end
    # a log that was never finalized: treat as interrupted at its last sample
    return RunEnd(status="interrupted", sim_time=last if last is not None else 0.0, wall_time=0.0, steps=0,
                  message="log has no end record")


def metrics_from_run(run: Any, window: tuple[float, float | None] | None = None) -> dict:
    """Metrics of a run: a ``LoggedRun`` (rodrun.log.read_run) or an in-memory ``SimResult``.

    window None -> the one recorded in the run's resolved spec
    (``metrics.window``) if present, else :data:`DEFAULT_WINDOW`; threshold and
    hold by :func:`metric_settings`. ``rodrun sim`` (streaming,
    :class:`rodrun.log.series.MetricsRecorder`), ``rodrun metrics`` (the log read
    chunk by chunk, :func:`metrics_from_log`) and this function give identical numbers.
    """
    from .log.series import series_of

    window, threshold, hold = metric_settings(experiment_of(run), window)
    acc = MetricsAccumulator(window, settle_threshold=threshold, settle_hold=hold)
    acc.add(series_of(run.channels))
    return acc.result(_end_of(run.end, acc.last_time()))


def metrics_from_log(path: str | Path, window: tuple[float, float | None] | None = None, *,
                     allow_truncated: bool = False) -> dict:
    """Metrics of a run log recomputed one MCAP chunk at a time (no per-tick array of the whole run).

    A log without a summary (a killed run) is read whole (``read_run(allow_truncated=True)``) when
    allowed; otherwise LogError as :func:`rodrun.log.read_run` raises it.
    """
    from .errors import LogError
    from .log import read_run
    from .log.series import _read_head, iter_chunks, series_of

    try:
        head = _read_head(Path(path))
    except LogError:
        return metrics_from_run(read_run(path, allow_truncated=allow_truncated), window)
    window, threshold, hold = metric_settings(experiment_of(head), window)
    acc = MetricsAccumulator(window, settle_threshold=threshold, settle_hold=hold)
    for chunk in iter_chunks(path):
        acc.add(series_of(chunk))
    return acc.result(_end_of(head.end, acc.last_time()))


def metrics_json(metrics: Mapping) -> str:
    """Strict JSON text of a metrics dict (floats as repr: exact round-trip; no NaN)."""
    return json.dumps(metrics, indent=2, allow_nan=False) + "\n"


# ------------------------------------------------------------------ baselines
#: Metrics whose baseline values are kept per S-shape branch (the run's ``shape_branch`` picks them).
#: The circle task has two steady branches and round-off picks one (benchmarks/baseline_variation.py).
BRANCHED_METRICS: tuple[str, ...] = (
    "tip_error_rms", "tip_error_max", "tip_angle_error_rms", "tip_angle_error_max", "settle_time",
    "torque_rms", "torque_max", "torque_rate_rms", "estimation_error_rms", "sliding_rms", "mid_offset",
)
#: Left out of a new baseline: the start-up transient's peak (chaotic: it moves tens of % with round-off)
#: and the machine-dependent timings.
UNCHECKED_METRICS: tuple[str, ...] = ("torque_peak", "torque_peak_time", "wall_time", "realtime_factor")
NEW_REL_TOL = 0.01
NEW_SETTLE_REL_TOL = 0.1
NEW_BASELINE_RULE = (
    "new-baseline rule (rodrun.metrics.new_baseline, one run, so no measured spread): status, steps and "
    "window_samples exact; sim_time to 1e-9 s; every other continuous metric per S-shape branch with "
    f"rel_tol {NEW_REL_TOL:g} (the within-branch round-off spread of the paper tasks is <= 0.3 %, "
    "benchmarks/baseline_variation.py, and a check must catch a 10 % change), settle_time "
    f"rel_tol {NEW_SETTLE_REL_TOL:g} (it is where the error last crosses the threshold during the transient: "
    "round-off moves it by up to 5 % on the circle); abs_tol 0 (an exact zero, e.g. sliding_rms of PD, stays "
    "exact); torque_peak, torque_peak_time, wall_time, realtime_factor not checked (start-up transient, "
    "machine). Replace them with measured ones: python benchmarks/baseline_variation.py SPEC --write FILE"
)


@dataclass(frozen=True)
class CheckRow:
    metric: str
    baseline: Any
    now: Any
    tolerance: float | None  # effective max(abs_tol, rel_tol |value|); None for exact matches
    verdict: str  # "pass" | "FAIL"
    note: str = ""


@dataclass(frozen=True)
class CheckReport:
    rows: tuple[CheckRow, ...] = field(default_factory=tuple)
    branch: str | None = None  # the run's shape_branch, when the baseline keeps per-branch values
    known_branches: tuple[str, ...] = ()

    @property
    def passed(self) -> bool:
        return all(r.verdict == "pass" for r in self.rows)

    @property
    def failures(self) -> tuple[CheckRow, ...]:
        return tuple(r for r in self.rows if r.verdict != "pass")


def tolerance(entry: Mapping, value: Any = None) -> float:
    """Effective tolerance max(abs_tol, rel_tol |value|) of one baseline entry (value: the branch's, if given)."""
    ref = entry.get("value") if value is None else value
    return max(float(entry["abs_tol"]), float(entry["rel_tol"]) * abs(float(ref)))


def baseline_branches(baseline: Mapping) -> tuple[str, ...]:
    """Branch names that a baseline has values for (union over its per-branch entries), in file order."""
    names: list[str] = []
    for entry in baseline["metrics"].values():
        for b in entry.get("values", {}) if isinstance(entry, Mapping) else ():
            if b not in names:
                names.append(b)
    return tuple(names)


def check(metrics: Mapping, baseline: Mapping) -> CheckReport:
    """Compare a metrics dict with a (validated) baseline.

    A numeric metric passes if ``|now - value| <= max(abs_tol, rel_tol * |value|)``;
    an entry with per-branch ``values`` is compared with the value of the branch
    the run took (its ``shape_branch``), and fails, saying so, if the baseline has
    no values for that branch. A baseline value of null passes only if the metric
    is null now too (and vice versa); ``status`` must match exactly. A metric
    missing from ``metrics`` fails.
    """
    rows = []
    known = baseline_branches(baseline)
    branch = metrics.get("shape_branch") if known else None
    if known:
        if branch is None:
            why = "shape_branch" not in metrics and "the run's metrics have no shape_branch (recompute them from its run.mcap)"
            note = why or str(metrics.get("reasons", {}).get("shape_branch", "no branch"))
            rows.append(CheckRow("shape_branch", " | ".join(known), None, None, "FAIL", note))
        elif branch not in known:
            rows.append(CheckRow("shape_branch", " | ".join(known), branch, None, "FAIL",
                                 f"the run took branch {branch}, which the baseline has no values for "
                                 "(check --update with this run adds them)"))
        else:
            rows.append(CheckRow("shape_branch", " | ".join(known), branch, None, "pass"))
    for name, entry in baseline["metrics"].items():
        if "values" in entry:
            if branch not in entry["values"]:
                rows.append(CheckRow(name, None, metrics.get(name), None, "FAIL",
                                     f"no baseline value for branch {branch}"))
                continue
            ref = entry["values"][branch]
        else:
            ref = entry.get("value")
        if name not in metrics:
            rows.append(CheckRow(name, ref, None, None, "FAIL", "metric missing from the run"))
            continue
        now = metrics[name]
        if name == "status" or isinstance(ref, str):
            ok = now == ref
            rows.append(CheckRow(name, ref, now, None, "pass" if ok else "FAIL"))
            continue
        tol = tolerance(entry, ref) if ref is not None else 0.0
        if ref is None or now is None:
            ok = ref is None and now is None
            note = "" if ok else str(metrics.get("reasons", {}).get(name, "undefined"))
            rows.append(CheckRow(name, ref, now, tol, "pass" if ok else "FAIL", note))
            continue
        diff = abs(float(now) - float(ref))
        ok = math.isfinite(diff) and diff <= tol
        rows.append(CheckRow(name, ref, now, tol, "pass" if ok else "FAIL"))
    return CheckReport(tuple(rows), branch=branch, known_branches=known)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def validate_baseline(data: Any, source: str = "baseline") -> dict:
    """Check the structure of a baseline dict; raises BaselineError naming the field."""
    if not isinstance(data, dict):
        raise BaselineError(f"{source}: top level must be a JSON object, got {type(data).__name__}")
    unknown = set(data) - {"spec", "set", "metrics", "note", "rule", "branches"}
    if unknown:
        raise BaselineError(f"{source}: unknown top-level key(s) {sorted(unknown)}")
    if "spec" in data and not isinstance(data["spec"], str):
        raise BaselineError(f"{source}: 'spec' must be a path string, got {data['spec']!r}")
    for key in ("note", "rule"):
        if key in data and not isinstance(data[key], str):
            raise BaselineError(f"{source}: '{key}' must be a string")
    branches = data.get("branches", {})
    if not isinstance(branches, dict) or not all(isinstance(v, str) for v in branches.values()):
        raise BaselineError(f"{source}: 'branches' must map branch names to how their values were obtained")
    sets = data.get("set", [])
    if not isinstance(sets, list) or not all(isinstance(s, str) for s in sets):
        raise BaselineError(f"{source}: 'set' must be a list of 'key=value' strings, got {sets!r}")
    metrics = data.get("metrics")
    if not isinstance(metrics, dict) or not metrics:
        raise BaselineError(f"{source}: 'metrics' must be a non-empty object, got {metrics!r}")
    if "status" not in metrics:
        raise BaselineError(f"{source}: metrics.status is missing (every baseline pins the run status)")
    for name, entry in metrics.items():
        where = f"{source}: metrics.{name}"
        if name != "status" and name not in NUMERIC_METRICS:
            raise BaselineError(f"{where}: unknown metric (known: status, {', '.join(NUMERIC_METRICS)})")
        if not isinstance(entry, dict):
            raise BaselineError(f"{where} must be an object with value/abs_tol/rel_tol/why, got {entry!r}")
        if "value" not in entry and "values" not in entry:
            raise BaselineError(f"{where}.value is missing (or per-branch values)")
        if "value" in entry and "values" in entry:
            raise BaselineError(f"{where}: give value or per-branch values, not both")
        why = entry.get("why")
        if not isinstance(why, str) or not why.strip():
            raise BaselineError(f"{where}.why must say how the tolerance was chosen, got {why!r}")
        if name == "status":
            if entry.get("value") not in ("completed", "diverged", "interrupted"):
                raise BaselineError(f"{where}.value must be completed/diverged/interrupted, got {entry.get('value')!r}")
            extra = set(entry) - {"value", "why"}
            if extra:
                raise BaselineError(f"{where}: status matches exactly, no {sorted(extra)}")
            continue
        extra = set(entry) - {"value", "values", "abs_tol", "rel_tol", "why"}
        if extra:
            raise BaselineError(f"{where}: unknown key(s) {sorted(extra)}")
        if "values" in entry:
            vals = entry["values"]
            if not isinstance(vals, dict) or not vals:
                raise BaselineError(f"{where}.values must map branch names to numbers, got {vals!r}")
            bad = next(((b, v) for b, v in vals.items() if v is not None and not _is_number(v)), None)
            if bad is not None:
                raise BaselineError(f"{where}.values.{bad[0]} must be a finite number or null, got {bad[1]!r}")
        elif entry["value"] is not None and not _is_number(entry["value"]):
            raise BaselineError(f"{where}.value must be a finite number or null, got {entry['value']!r}")
        for key in ("abs_tol", "rel_tol"):
            if key not in entry:
                raise BaselineError(f"{where}.{key} is missing")
            if not _is_number(entry[key]) or entry[key] < 0:
                raise BaselineError(f"{where}.{key} must be a finite number >= 0, got {entry[key]!r}")
    return data


def load_baseline(path: str | Path) -> dict:
    """Read and validate a baseline JSON file; BaselineError (one line) on any problem."""
    from .safeio import MiB, read_user_text

    path = Path(path)
    if not path.exists():
        raise BaselineError(f"baseline file not found: {path} (check --update creates it from a run)")
    text = read_user_text(path, "baseline", BaselineError, max_bytes=MiB)  # regular files only, content never echoed
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BaselineError(f"baseline {path} is not valid JSON: {exc.msg} at line {exc.lineno}") from None
    return validate_baseline(data, str(path))


def _number(value: Any) -> Any:
    return value if (value is None or isinstance(value, (str, int))) else float(value)


def new_baseline(metrics: Mapping, *, spec: str | None = None, sets: list[str] | tuple[str, ...] = (),
                 source: str = "") -> dict:
    """A baseline from one run's metrics, tolerances by :data:`NEW_BASELINE_RULE`.

    Continuous metrics get per-branch ``values`` keyed by the run's
    ``shape_branch`` (other branches are added by ``check --update`` with a run
    that takes them); a run without a branch (no plant shape) gets plain values.
    """
    branch = metrics.get("shape_branch")
    why = f"from {source or 'one run'}; {NEW_BASELINE_RULE}"
    entries: dict[str, dict] = {"status": {"value": str(metrics.get("status")), "why": "must match exactly"}}
    for name in NUMERIC_METRICS:
        if name not in metrics or name in UNCHECKED_METRICS:
            continue
        value = _number(metrics[name])
        if name in ("steps", "window_samples"):
            entries[name] = {"value": value, "abs_tol": 0, "rel_tol": 0.0, "why": "exact: " + why}
        elif name == "sim_time":
            entries[name] = {"value": value, "abs_tol": 1e-9, "rel_tol": 0.0, "why": "the run must reach it; "
                             "1e-9 s absorbs the summation of the step"}
        else:
            rel = NEW_SETTLE_REL_TOL if name == "settle_time" else NEW_REL_TOL
            entry: dict[str, Any] = {"abs_tol": 0.0, "rel_tol": rel, "why": why}
            if name in BRANCHED_METRICS and branch is not None:
                entry = {"values": {branch: value}, **entry}
            else:
                entry = {"value": value, **entry}
            entries[name] = entry
    data: dict[str, Any] = {}
    if spec is not None:
        data["spec"] = spec
    data["set"] = list(sets)
    data["note"] = f"created by rodrun check --update from {source or 'a run'}"
    data["rule"] = NEW_BASELINE_RULE
    if branch is not None:
        data["branches"] = {branch: f"values from {source or 'the first run'}"}
    data["metrics"] = entries
    return validate_baseline(data, "new baseline")


def update_baseline(path: str | Path, metrics: Mapping, *, spec: str | None = None,
                    sets: list[str] | tuple[str, ...] = (), source: str = "") -> tuple[dict, list[str]]:
    """Rewrite a baseline's values from ``metrics`` (creating the file if it does not exist).

    An existing baseline keeps its tolerances and whys; per-branch entries get
    the value of the run's branch (added if new), other branches are kept.
    Every metric the baseline lists must be present in ``metrics``. Returns the
    new baseline and notes of what was done (one line each).
    """
    path = Path(path)
    if not path.exists():
        data = new_baseline(metrics, spec=spec, sets=sets, source=source)
        notes = [f"created {path} ({len(data['metrics'])} metrics; tolerances by the new-baseline rule)"]
    else:
        data = load_baseline(path)
        branch = metrics.get("shape_branch")
        notes = []
        for name, entry in data["metrics"].items():
            if name not in metrics:
                raise BaselineError(f"cannot update {path}: metric {name!r} is not in the run's metrics")
            if "values" in entry:
                if branch is None:
                    raise BaselineError(f"cannot update {path}: metric {name!r} is kept per branch but the run "
                                        "has no shape_branch")
                entry["values"][branch] = _number(metrics[name])
            else:
                entry["value"] = _number(metrics[name])
        known = baseline_branches(data)
        if known:
            data.setdefault("branches", {})
            if branch not in data["branches"]:
                data["branches"][branch] = f"values from {source or 'a run'} (check --update)"
            others = [b for b in known if b != branch]
            notes.append(f"updated the values of branch {branch}" +
                         (f"; kept those of {', '.join(others)} (not re-measured by this run)" if others else ""))
        else:
            notes.append(f"updated {path}")
        validate_baseline(data, str(path))
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return data, notes


# ------------------------------------------------------------------ presentation (CLI tables)
def _fmt(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, tuple)):  # the window: [t0, t1], t1 None = end of run
        return "[" + ", ".join("end" if v is None else _fmt(v) for v in value) + "]"
    return str(value)


def metrics_table(metrics: Mapping, title: str = "metrics"):
    """A rich Table of a metrics dict: metric, value, unit, note (why a value is null)."""
    from rich.table import Table

    table = Table(title=title)
    for col in ("metric", "value", "unit", "note"):
        table.add_column(col, justify="right" if col == "value" else "left")
    reasons = metrics.get("reasons", {})
    for name, value in metrics.items():
        if name == "reasons":
            continue
        table.add_row(name, _fmt(value), UNITS.get(name, ""), reasons.get(name, ""))
    return table


def report_table(report: CheckReport, title: str = "baseline check"):
    """A rich Table of a CheckReport: metric, baseline, now, tolerance, verdict."""
    from rich.table import Table

    table = Table(title=title)
    for col in ("metric", "baseline", "now", "tolerance", "verdict"):
        table.add_column(col, justify="left" if col in ("metric", "verdict") else "right")
    notes: list[str] = []
    for r in report.rows:
        verdict = "[green]pass[/green]" if r.verdict == "pass" else f"[bold red]{r.verdict}[/bold red]"
        tol = "one of" if r.metric == "shape_branch" else "exact" if r.tolerance is None else f"±{r.tolerance:.3g}"
        now = _fmt(r.now)
        if r.note:
            if r.note not in notes:
                notes.append(r.note)
            now += f" [{notes.index(r.note) + 1}]"
        table.add_row(r.metric, _fmt(r.baseline), now, tol, verdict)
    caption = []
    if report.known_branches:
        caption.append(f"branch: the run took {report.branch or 'no branch'}; per-branch values compared with "
                       f"the baseline's {report.branch if report.branch in report.known_branches else '(none)'} "
                       f"values (baseline branches: {', '.join(report.known_branches)})")
    caption += [f"[{i}] {n}" for i, n in enumerate(notes, 1)]
    if caption:
        table.caption = "\n".join(caption)
    return table


def explain_table(title: str = "metrics: definition, unit, window"):
    """A rich Table of :data:`METRIC_DOCS` (``rodrun metrics --explain``)."""
    from rich.table import Table

    table = Table(title=title, show_lines=True)
    for col in ("metric", "unit", "window", "definition"):
        table.add_column(col, overflow="fold")
    for name, unit, window, text in METRIC_DOCS:
        table.add_row(name, unit or "1", window or "-", text)
    table.caption = ("window = the spec's metrics.window [t0, t1] (default [0.3 s, end of run]); "
                     "a null metric comes with its reason in reasons[name]")
    return table


def explain_markdown() -> str:
    """:data:`METRIC_DOCS` as a Markdown table (the README's metrics section)."""
    lines = ["| metric | unit | window | definition |", "|---|---|---|---|"]
    for name, unit, window, text in METRIC_DOCS:
        lines.append(f"| `{name}` | {unit or '1'} | {window or '-'} | {text.replace('|', chr(92) + '|')} |")
    return "\n".join(lines) + "\n"
