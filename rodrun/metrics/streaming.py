"""Streaming metrics: :class:`MetricsAccumulator` reduces a run's per-tick series block by block.

``rodrun sim`` feeds it while the run streams (rodrun.log.series.MetricsRecorder), ``rodrun metrics
RUN`` one MCAP chunk at a time (:func:`metrics_from_log`), :func:`compute_metrics` and
:func:`metrics_from_run` whole arrays at once; none keeps a per-tick array of the run. Sums go over
fixed groups of GROUP_ROWS rows, so the numbers do not depend on how the run was split
(bit-identical across the three paths). The result is assembled from the metrics table
(rodrun.metrics.definitions.METRICS): each metric's reducer applied to its source.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ..channels import RunEnd
from ..errors import RodrunError
from ..fmt import seconds as _seconds
from ..geometry import as_2d
from ..log.series import estimation_error, series_of
from .definitions import (DEFAULT_WINDOW, METRICS, SETTLE_HOLD_FRACTION, SETTLE_THRESHOLD, STRAIGHT_FRACTION,
                          UNREACHABLE_RTOL, error_parts, normalize_window, units)

#: rows per summation group of :class:`MetricsAccumulator` (sums are formed per group, then added in
#: order, so the result does not depend on how the run was split into blocks or chunks)
GROUP_ROWS = 4096

#: the per-tick series a metric's ``source`` names: (channel, field of the metric series it comes from)
SOURCES: dict[str, tuple[str, str]] = {
    "tip_error": ("/output", "error"),  # |e| of the position part (definitions.error_parts)
    "tip_angle_error": ("/output", "error"),  # |e_a|, tip_pose only
    "torque": ("/control", "u"),
    "torque_rate": ("/control", "u"),  # forward differences of consecutive window samples
    "sliding": ("/control", "s"),
    "estimation_d2": ("/derived", "estimation_d2"),
    "mid_offset": ("/derived", "mid_offset"),
    "unreachable": ("/control", "J"),  # with u_cmd, a, ydd0, active (ALLOCATION_FIELDS)
}

#: the /control fields unreachable_ticks is formed from
ALLOCATION_FIELDS = ("J", "u_cmd", "a", "ydd0", "active")
#: why unreachable_ticks is null when a run's allocation is not given (rodrun.metrics.allocation_of: None)
NO_BOUNDS = "no bounded inputs (point moments without controller.torque_limit), or the run's spec is unknown"

__all__ = ["ALLOCATION_FIELDS", "GROUP_ROWS", "NO_BOUNDS", "SOURCES", "MetricsAccumulator", "MetricsRecorder",
           "allocation_of", "compute_metrics", "estimation_error", "experiment_of", "input_kind", "metric_settings",
           "metrics_from_log", "metrics_from_run", "metrics_json", "reference_period", "run_units", "settle",
           "settle_time", "shape_branch", "unreachable"]


def _window_mask(t: np.ndarray, window: tuple[float, float | None]) -> np.ndarray:
    t0, t1 = window
    mask = t >= t0
    if t1 is not None:
        mask &= t <= t1
    return mask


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
        return _held(float(t[0]), float(t[-1]), threshold, hold)
    k = int(above[-1])
    if k == t.size - 1:
        return None, _not_settled_at_end(float(t[k]), float(err_norm[k]), threshold)
    return _held(_crossing((float(t[k]), float(err_norm[k])), (float(t[k + 1]), float(err_norm[k + 1])), threshold),
                 float(t[-1]), threshold, hold)


def _crossing(above: tuple[float, float], after: tuple[float, float], threshold: float) -> float:
    (t0, n0), (t1, n1) = above, after
    frac = (n0 - threshold) / (n0 - n1)  # n0 > threshold >= n1, so 0 < frac <= 1
    return float(t0 + frac * (t1 - t0))


def _not_settled_at_end(t_k: float, n_k: float, threshold: float) -> str:
    return (f"error norm {n_k:.3g} m above the threshold {threshold!r} m at the window's last sample "
            f"(t = {_seconds(t_k)}): not settled")


def _held(ts: float, t_last: float, threshold: float, hold: float) -> tuple[float | None, str]:
    if t_last - ts < hold * (1.0 - 1e-9):  # relative slack: t on a float grid
        return None, (f"error norm below {threshold!r} m only from t = {_seconds(ts)} to the window end "
                      f"{_seconds(t_last)}, less than the required hold of {_seconds(hold)} (one reference period, "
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


def shape_branch(offsets: np.ndarray, rod_length: float) -> str:
    """mid-left / mid-right / straight / mixed from per-sample mid offsets (m) of the window (the table's
    shape_branch)."""
    return _branch(float(np.mean(offsets)), float(np.max(offsets)), float(np.min(offsets)), rod_length)


def _branch(mean: float, highest: float, lowest: float, rod_length: float) -> str:
    band = STRAIGHT_FRACTION * rod_length
    if highest > band and lowest < -band:
        return "mixed"
    if abs(mean) <= band:
        return "straight"
    return "mid-left" if mean > 0 else "mid-right"


def unreachable(J: np.ndarray, u_cmd: np.ndarray, a: np.ndarray, ydd0: np.ndarray, active: np.ndarray,
                beta: float, u_ref: np.ndarray, rtol: float = UNREACHABLE_RTOL) -> np.ndarray:
    """(T,) bool: the ticks whose requested output acceleration was not reachable (the table's unreachable_ticks).

    J (T, my*nu) row-major, u_cmd, active (T, nu), a, ydd0 (T, my) as /control logs them; beta > 0 the
    allocation's damping, u_ref (nu,) its reference (T_min for tendons, 0 for moments). A tick is unreachable
    when an input is at a bound and the commanded input misses r = a - ydd0 by more than the unbounded damped
    solution u* = u_ref + (J^T J + beta I)^-1 J^T (r - J u_ref) does, by over ``rtol`` |r|. Row by row (one
    row's numbers do not depend on the others)."""
    T, nu = u_cmd.shape
    J = J.reshape(T, -1, nu)
    r = a - ydd0
    H = np.sum(J[:, :, :, None] * J[:, :, None, :], axis=1) + beta * np.eye(nu)
    rhs = np.sum(J * (r - np.sum(J * u_ref, axis=2))[:, :, None], axis=1)
    u_star = u_ref + np.linalg.solve(H, rhs[:, :, None])[:, :, 0]
    miss = np.sqrt(np.sum(np.square(np.sum(J * u_cmd[:, None, :], axis=2) - r), axis=1))
    miss_star = np.sqrt(np.sum(np.square(np.sum(J * u_star[:, None, :], axis=2) - r), axis=1))
    return np.any(active != 0, axis=1) & (miss - miss_star > rtol * np.sqrt(np.sum(np.square(r), axis=1)))


# ------------------------------------------------------------------ main entry
def compute_metrics(
    channels: Mapping[str, Mapping[str, np.ndarray]],
    end: RunEnd,
    window: tuple[float, float | None] = DEFAULT_WINDOW,
    *,
    settle_threshold: float = SETTLE_THRESHOLD,
    settle_hold: float | None = None,
    kind: str = "planar",
    allocation: tuple[float, np.ndarray] | str | None = None,
) -> dict:
    """Metrics of one run (every definition in rodrun.metrics.definitions.METRICS).

    channels: ``channels[name][field] -> (T, ...)`` float arrays with ``"t"``
    (T,) s per channel (layout of :mod:`rodrun.channels`), or the metric series
    of :mod:`rodrun.log.series` (``/derived``). end: how the run ended. window:
    (t0, t1) s, t1 None = end. settle_threshold (m) and settle_hold (s; None =
    10 % of the window length) define settle_time, see :func:`settle`. kind: the rod
    kind of the run (RunInfo.kind: planar or spatial). allocation: (beta, u_ref) of its bounded inputs,
    or why it has none (:func:`allocation_of`; None: :data:`NO_BOUNDS`). Returns a
    flat dict of floats, ints, strings and None, plus ``reasons`` {metric: why it
    is None}. Never raises on a short, diverged or non-finite run.
    """
    acc = MetricsAccumulator(window, settle_threshold=settle_threshold, settle_hold=settle_hold, kind=kind,
                             allocation=allocation)
    acc.add(series_of(channels, kind))
    return acc.result(end)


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
        cols = {f: as_2d(np.array(part[f], dtype=np.float64)) for f in self.fields if f in part}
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
    """Streaming reductions of one series over the metrics window: count, finiteness, sum of squares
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


#: the window reducers of the metrics table, over a source's _Window
_WINDOW_REDUCERS: dict[str, Callable[[_Window], float]] = {
    "rms": lambda w: math.sqrt(w.sum_sq / w.entries),
    "max": lambda w: w.max_abs,
    "mean": lambda w: w.sum / w.rows,
    "sqrt_mean": lambda w: math.sqrt(w.sum / w.rows),
}


class MetricsAccumulator:
    """Every metric of the table, accumulated from blocks of the metric series.

    ``add(part)`` takes ``part[channel][field]`` arrays of consecutive rows in the
    layout of :func:`rodrun.log.series.series_of` (``/output``: t, error;
    ``/control``: t, u, s; ``/derived``: t, estimation_d2, mid_offset,
    polyline_length) of a run of rod ``kind`` (RunInfo.kind: which columns of the
    error are the position, rodrun.metrics.definitions.error_parts; mid_offset and
    shape_branch are planar only), any number of rows per call; ``allocation`` (beta, u_ref) of its
    bounded inputs or why it has none (:func:`allocation_of`; None: :data:`NO_BOUNDS`) for
    unreachable_ticks (/control J, u_cmd, a, ydd0, active); ``result(end)`` returns the
    metrics dict. Memory is O(GROUP_ROWS), whatever the run's length: per source of
    :data:`SOURCES` a :class:`_Window`, the settle state (last sample above the
    threshold and the one after it), the torque peak and its time, the previous
    window sample of u for the rates.
    """

    def __init__(self, window: tuple[float, float | None] | Any = DEFAULT_WINDOW, *,
                 settle_threshold: float = SETTLE_THRESHOLD, settle_hold: float | None = None,
                 kind: str = "planar", allocation: tuple[float, np.ndarray] | str | None = None) -> None:
        if kind not in ("planar", "spatial"):
            raise ValueError(f"rod kind must be planar or spatial, got {kind!r}")
        self.window = normalize_window(window)
        self.kind = kind
        self.threshold = float(settle_threshold)
        self.hold = settle_hold
        self._alloc = allocation if allocation is not None else NO_BOUNDS
        if not isinstance(self._alloc, str):
            self._alloc = (float(self._alloc[0]), np.asarray(self._alloc[1], dtype=np.float64).ravel())
        self._unreach = [0, 0, True]  # window rows, unreachable rows, all finite
        self._streams = {"/output": _Stream(("error",)), "/control": _Stream(("u", "s", *ALLOCATION_FIELDS)),
                         "/derived": _Stream(("estimation_d2", "mid_offset", "polyline_length"))}
        self._seen: dict[str, set[str]] = {ch: set() for ch in self._streams}
        self._fns = {"/output": self._output, "/control": self._control, "/derived": self._derived}
        self._src = {name: _Window() for name in SOURCES}
        self._err_all = _Window()  # finiteness of every error component in the window
        self._length = _Window()  # the plant polyline's length (its first window row: the shape band)
        self._err_cols = 0
        self._no_reference = True  # every error sample NaN so far: r is NaN, an open-loop run without one
        self._settle_rows = 0
        self._settle_finite = True
        self._settle_first_t: float | None = None
        self._settle_last_t: float | None = None
        self._above: tuple[float, float] | None = None  # (t_k, |e|_k) of the last sample above the threshold
        self._after: tuple[float, float] | None = None  # the sample after it
        self._rate_ok = True
        self._u_prev: tuple[float, np.ndarray] | None = None  # previous window sample (t, u)
        self._u_all_rows = 0
        self._peak_finite = True
        self._peak: tuple[float, float] | None = None  # (max |u|, its first time)

    # ---------------------------------------------------------------- feeding
    def add(self, part: Mapping[str, Mapping[str, np.ndarray]]) -> None:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            for ch, stream in self._streams.items():
                fields = part.get(ch)
                if fields is None or "t" not in fields:
                    continue
                self._seen[ch].update(f for f in stream.fields if f in fields)
                stream.add(fields, self._fns[ch])

    def _output(self, g: dict[str, np.ndarray]) -> None:
        if "error" not in g:
            return
        t, err = g["t"], g["error"]
        self._err_cols = err.shape[1]
        self._no_reference = self._no_reference and bool(np.all(np.isnan(err)))
        w = err[_window_mask(t, self.window)]
        self._err_all.add(w, squares=False)
        pos, angle = error_parts(self.kind, err.shape[1])
        if self._err_all.finite and w.shape[0]:
            norm = np.sqrt(np.sum(np.square(w[:, :pos]), axis=1))
            self._src["tip_error"].add(norm[:, None])
            if angle is not None:
                self._src["tip_angle_error"].add(np.abs(w[:, angle:angle + 1]))
        # settle: every sample up to the window end
        keep = t <= self.window[1] if self.window[1] is not None else np.ones(t.size, bool)
        tk = t[keep]
        if tk.size == 0:
            return
        norm_all = np.sqrt(np.sum(np.square(err[keep, :pos]), axis=1))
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
        mask = _window_mask(t, self.window)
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
            torque = self._src["torque"]
            torque.add(w)
            if torque.finite and w.shape[0]:
                if self._u_prev is not None:
                    w2, tw2 = np.concatenate([self._u_prev[1][None, :], w]), np.concatenate([[self._u_prev[0]], tw])
                else:
                    w2, tw2 = w, tw
                if w2.shape[0] >= 2:
                    dt = np.diff(tw2)
                    if np.any(dt <= 0):
                        self._rate_ok = False
                    elif self._rate_ok:
                        self._src["torque_rate"].add(np.diff(w2, axis=0) / dt[:, None])
                self._u_prev = (float(tw[-1]), w[-1].copy())
        if "s" in g:
            self._src["sliding"].add(g["s"][mask])
        if not isinstance(self._alloc, str) and all(f in g for f in ALLOCATION_FIELDS) and mask.any():
            w = {f: g[f][mask] for f in ALLOCATION_FIELDS}
            self._unreach[0] += int(mask.sum())
            if self._unreach[2] and not all(np.all(np.isfinite(v)) for v in w.values()):
                self._unreach[2] = False
            if self._unreach[2]:
                hit = unreachable(**w, beta=self._alloc[0], u_ref=self._alloc[1])
                self._unreach[1] += int(np.count_nonzero(hit))

    def _derived(self, g: dict[str, np.ndarray]) -> None:
        mask = _window_mask(g["t"], self.window)
        for name in ("estimation_d2", "mid_offset"):
            if name in g:
                self._src[name].add(g[name][mask], squares=False, values=True)
        if "polyline_length" in g:
            self._length.add(g["polyline_length"][mask], squares=False)

    # ---------------------------------------------------------------- result
    def result(self, end: RunEnd) -> dict:
        """The metrics dict: every metric of the table, in its order, then ``message`` (if the end record has
        one) and ``reasons`` {metric: why it is null}. Call once, after the last block."""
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

    def _window_txt(self) -> str:
        return f"[{self.window[0]!r}, {'end' if self.window[1] is None else repr(self.window[1])}] s"

    def _why_window(self, ch: str, fld: str, acc: _Window, status: str) -> str:
        """'' if the window reduction of ch.fld is usable, else the reason."""
        if fld not in self._seen[ch]:
            return f"channel {ch}.{fld} not logged"
        if acc.rows == 0:
            last = self._streams[ch].last_t
            last_txt = _seconds(last) if last is not None else "no samples"
            return f"no samples in window {self._window_txt()} (last sample {last_txt}, status {status})"
        if not acc.finite and ch == "/output" and self._no_reference:
            return "no reference to track (an open-loop run without one logs r and the error as NaN)"
        if not acc.finite:
            return f"non-finite samples of {ch}.{fld} in window {self._window_txt()}"
        return ""

    def _why(self, source: str, status: str) -> str:
        """'' if the window series ``source`` (of SOURCES) is usable, else why its metrics are null."""
        ch, fld = SOURCES[source]
        if ch == "/output":
            why = self._why_window(ch, fld, self._err_all, status)
            if not why and source == "tip_angle_error" and error_parts(self.kind, self._err_cols)[1] is None:
                why = "the output has no angle (only the planar controller.output tip_pose has one)"
            return why
        if source == "estimation_d2":
            if fld not in self._seen[ch]:
                return f"channels /plant or /estimate {'x, y, z' if self.kind == 'spatial' else 'x, y'} not logged"
            if self._src[source].rows == 0:
                return f"no samples in window {self._window_txt()} (status {status})"
            return "" if self._src[source].finite else f"non-finite node positions in window {self._window_txt()}"
        if source == "mid_offset":
            if self.kind == "spatial":
                return "planar only (a spatial rod's mid point has no side of the base-to-tip chord)"
            if "mid_offset" in self._seen[ch]:
                return (self._why_window(ch, fld, self._src[source], status)
                        or self._why_window(ch, "polyline_length", self._length, status))
            return ("the plant has fewer than 2 links: no mid point" if "polyline_length" in self._seen[ch]
                    else "channel /plant.x not logged")
        if source == "unreachable":
            if isinstance(self._alloc, str):
                return self._alloc
            missing = [f for f in ALLOCATION_FIELDS if f not in self._seen[ch]]
            if missing:
                return f"channel /control.{missing[0]} not logged"
            if self._unreach[0] == 0:
                return f"no samples in window {self._window_txt()} (status {status})"
            return "" if self._unreach[2] else f"non-finite samples of /control in window {self._window_txt()}"
        if source == "torque_rate":
            why = self._why_window(ch, fld, self._src["torque"], status)
            if not why and self._src["torque"].rows < 2:
                why = f"fewer than 2 samples in window {self._window_txt()}"
            if not why and not self._rate_ok:
                why = "non-increasing /control times in window"
            return why
        return self._why_window(ch, fld, self._src[source], status)

    def _result(self, end: RunEnd) -> dict:
        out: dict[str, Any] = {}
        reasons: dict[str, str] = {}

        def put(name: str, value: Any, why: str = "") -> None:
            if isinstance(value, float) and not math.isfinite(value):
                why, value = why or f"non-finite value ({value!r})", None
            out[name] = value
            if value is None:
                reasons[name] = why or "not computed"

        status = str(end.status)
        for m in METRICS:
            if m.reducer in _WINDOW_REDUCERS:
                why = self._why(m.source, status)
                put(m.name, None if why else _WINDOW_REDUCERS[m.reducer](self._src[m.source]), why)
            elif m.reducer == "count":
                out[m.name] = 0 if self._why(m.source, status) else self._src[m.source].rows
            elif m.reducer in ("unreachable", "unreachable_fraction"):
                why = self._why(m.source, status)
                rows, count = self._unreach[0], self._unreach[1]
                put(m.name, None if why else (count if m.reducer == "unreachable" else count / rows), why)
            elif m.reducer == "settle":
                put(m.name, *self._settle_time(status))
            elif m.reducer in ("peak", "peak_time"):
                why = self._why_peak()
                put(m.name, None if why else self._peak[0 if m.reducer == "peak" else 1], why)
            elif m.reducer == "branch":
                mean = out.get(m.source)
                if mean is None:
                    put(m.name, None, reasons.get(m.source) or self._why(m.source, status))
                else:
                    acc = self._src[m.source]
                    out[m.name] = _branch(mean, acc.max, acc.min, float(self._length.first[0]))
            elif m.reducer == "end":
                value = getattr(end, m.source)
                if isinstance(value, str) or m.name == "steps":
                    out[m.name] = str(value) if isinstance(value, str) else int(value)
                else:
                    put(m.name, float(value))
            elif m.reducer == "ratio":
                put(m.name, float(end.sim_time) / float(end.wall_time) if end.wall_time > 0 else None,
                    "" if end.wall_time > 0 else "wall_time is 0")
            elif m.reducer == "window":
                out[m.name] = [self.window[0], self.window[1]]
            else:  # pragma: no cover - METRICS names only the reducers above
                raise AssertionError(f"no reduction for metric {m.name} ({m.reducer})")
        if end.message:
            out["message"] = str(end.message)
        out["reasons"] = reasons
        return out

    def _why_peak(self) -> str:
        if "u" not in self._seen["/control"] or self._u_all_rows == 0:
            return "channel /control.u not logged or empty"
        return "" if self._peak_finite else "non-finite samples of /control.u"

    def _settle_time(self, status: str) -> tuple[float | None, str]:
        """:func:`settle` over the streamed samples up to the window end (same arithmetic)."""
        window = self.window
        if "error" not in self._seen["/output"] or self._streams["/output"].rows == 0:
            return None, "channel /output.error not logged or empty"
        if not self._settle_finite:
            return None, "no reference to track" if self._no_reference else "non-finite samples of /output.error"
        if self._settle_rows == 0 or self._settle_last_t < window[0]:
            return None, f"no samples in window {self._window_txt()} (status {status})"
        t_end = self._settle_last_t if window[1] is None else float(window[1])
        hold = self.hold if self.hold is not None else SETTLE_HOLD_FRACTION * (t_end - window[0])
        if self._above is None:
            return _held(self._settle_first_t, self._settle_last_t, self.threshold, hold)
        if self._after is None:
            return None, _not_settled_at_end(*self._above, self.threshold)
        return _held(_crossing(self._above, self._after, self.threshold), self._settle_last_t, self.threshold, hold)


class MetricsRecorder:
    """Sink: the run's metrics accumulated while it streams (``series_of`` of every block fed to a
    :class:`MetricsAccumulator`), so ``rodrun sim`` keeps no per-tick array of the
    run -- memory O(one block), whatever its length -- and reads nothing back.

    window, settle_threshold, settle_hold: as :func:`metric_settings` gives them
    for the experiment; ``metrics(end)`` after the run.
    """

    def __init__(self, window, settle_threshold: float, settle_hold: float | None,
                 allocation: tuple[float, np.ndarray] | str | None = None) -> None:
        self._settings = (window, settle_threshold, settle_hold)
        self._allocation = allocation
        self._acc: MetricsAccumulator | None = None
        self._layout = None
        self._kind = "planar"

    def start(self, info) -> None:
        from ..channels import layout

        self._layout = layout(info)
        self._kind = info.kind
        window, threshold, hold = self._settings
        self._acc = MetricsAccumulator(window, settle_threshold=threshold, settle_hold=hold, kind=info.kind,
                                       allocation=self._allocation)

    def write_block(self, t: np.ndarray, data: np.ndarray) -> None:
        chans = self._layout.view(data)
        for ch in chans.values():
            ch["t"] = t
        self._acc.add(series_of(chans, self._kind))

    def finish(self, end) -> None:
        pass

    def metrics(self, end) -> dict:
        """The metrics dict (:func:`compute_metrics`) of the run that ended with ``end``."""
        return self._acc.result(end)


def experiment_of(run: Any):
    """The resolved Experiment recorded with a run (its attached spec), or None if absent or invalid."""
    text = getattr(run.info, "spec_yaml", "") or ""
    return _experiment_of_text(text) if text else None


@functools.lru_cache(maxsize=32)
def _experiment_of_text(text: str):
    """Validating and resolving a spec once per text: plots and metrics ask for the same run's several
    times (an Experiment is frozen, so the one object can be shared)."""
    from ..spec import experiment_from_yaml

    try:
        return experiment_from_yaml(text)
    except RodrunError:
        return None


def input_kind(exp: Any) -> str:
    """What a run's inputs are (a key of rodrun.metrics.definitions.INPUT_UNITS): "tensions" when its rod has
    tendons, else "moments" (also when the experiment is unknown, None)."""
    resolved = getattr(exp, "resolved", None) if exp is not None else None
    return "tensions" if getattr(resolved, "tendons_model", None) is not None else "moments"


def run_units(path: str | Path) -> dict[str, str]:
    """{metric: unit} of a run log: the torque metrics in N for a rod with tendons (its recorded spec), else
    N m (also when the log has no readable head or spec)."""
    from ..errors import LogError
    from ..log.series import read_head

    try:
        return units(input_kind(experiment_of(read_head(Path(path)))))
    except LogError:
        return units()


def allocation_of(exp: Any) -> tuple[float, np.ndarray] | str | None:
    """(beta, u_ref) of a run's bounded inputs (unreachable_ticks): tendons (T_min, the bounded allocation's
    reference) or moments with controller.torque_limit (0: the damped pseudo-inverse, clipped); the reason
    when an open-loop run has bounds; None (:data:`NO_BOUNDS`) without bounds or an experiment."""
    res = getattr(exp, "resolved", None) if exp is not None else None
    if res is None:
        return None
    tendons = getattr(res, "tendons_model", None)
    if tendons is None and res.torque_limit is None:
        return None
    if getattr(exp.controller, "kind", "task_space") == "open_loop":
        return "open loop: the inputs come from a profile, nothing is requested of the outputs"
    u_ref = np.asarray(tendons.limits[:, 0], float) if tendons is not None else np.zeros(len(res.torque_limit))
    return float(exp.controller.beta), u_ref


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
    exp = experiment_of(run)
    window, threshold, hold = metric_settings(exp, window)
    acc = MetricsAccumulator(window, settle_threshold=threshold, settle_hold=hold, kind=run.info.kind,
                             allocation=allocation_of(exp))
    acc.add(series_of(run.channels, run.info.kind))
    return acc.result(_end_of(run.end, acc.last_time()))


def metrics_from_log(path: str | Path, window: tuple[float, float | None] | None = None, *,
                     allow_truncated: bool = False) -> dict:
    """Metrics of a run log recomputed one MCAP chunk at a time (no per-tick array of the whole run).

    A log without a summary (a killed run) is read whole (``read_run(allow_truncated=True)``) when
    allowed; otherwise LogError as :func:`rodrun.log.read_run` raises it.
    """
    from ..errors import LogError
    from ..log import read_run
    from ..log.series import iter_chunks, read_head

    try:
        head = read_head(Path(path))
    except LogError:
        return metrics_from_run(read_run(path, allow_truncated=allow_truncated), window)
    exp = experiment_of(head)
    window, threshold, hold = metric_settings(exp, window)
    acc = MetricsAccumulator(window, settle_threshold=threshold, settle_hold=hold, kind=head.info.kind,
                             allocation=allocation_of(exp))
    for chunk in iter_chunks(path):
        acc.add(series_of(chunk, head.info.kind))
    return acc.result(_end_of(head.end, acc.last_time()))


def metrics_json(metrics: Mapping) -> str:
    """Strict JSON text of a metrics dict (floats as repr: exact round-trip; no NaN)."""
    return json.dumps(metrics, indent=2, allow_nan=False) + "\n"
