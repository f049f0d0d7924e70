"""The array implementation of rodrun.metrics.compute_metrics before it became streaming (issue 11):
every metric over whole (T, ...) arrays at once. Kept verbatim as the test oracle of the streaming
accumulator (rodrun.metrics.MetricsAccumulator), which must agree with it to round-off of the
summation order."""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from rodrun.channels import RunEnd
from rodrun.fmt import seconds as _seconds
from rodrun.metrics import (DEFAULT_WINDOW, SETTLE_HOLD_FRACTION, SETTLE_THRESHOLD, _as_2d, _field, _rms, _times,
                            _window_mask, estimation_error, mid_offsets, normalize_window, settle, shape_branch)


def oracle_metrics(channels: Mapping, end: RunEnd, window=DEFAULT_WINDOW, *, settle_threshold: float = SETTLE_THRESHOLD,
                   settle_hold: float | None = None) -> dict:
    window = normalize_window(window)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _compute(channels, end, window, settle_threshold, settle_hold)


def _compute(channels: Mapping, end: RunEnd, window: tuple[float, float | None], settle_threshold: float,
             settle_hold: float | None) -> dict:
    out: dict[str, Any] = {}
    reasons: dict[str, str] = {}

    def put(name: str, value: float | None, why: str | None = None) -> None:
        if value is not None and not math.isfinite(value):
            why, value = why or f"non-finite value ({value!r})", None
        out[name] = value
        if value is None:
            reasons[name] = why or "not computed"

    window_txt = f"[{window[0]!r}, {'end' if window[1] is None else repr(window[1])}] s"

    def windowed(name: str, fld: str) -> tuple[np.ndarray | None, str]:
        """(T_w, k) samples of a channel field inside the window, or None and the reason."""
        a, t = _field(channels, name, fld), _times(channels, name)
        if a is None or t is None:
            return None, f"channel {name}.{fld} not logged"
        a = _as_2d(a)
        mask = _window_mask(t[: a.shape[0]], window)
        if not mask.any():
            last = _seconds(t[-1]) if t.size else "no samples"
            return None, f"no samples in window {window_txt} (last sample {last}, status {end.status})"
        w = a[: mask.size][mask]
        if not np.all(np.isfinite(w)) and name == "/output" and np.all(np.isnan(a)):
            return None, "no reference to track (an open-loop run without one logs r and the error as NaN)"
        if not np.all(np.isfinite(w)):
            return None, f"non-finite samples of {name}.{fld} in window {window_txt}"
        return w, ""

    # -- tracking error (position part of /output.error)
    err, why = windowed("/output", "error")
    if err is not None:
        norm = np.sqrt(np.sum(np.square(err[:, :2]), axis=1))
        put("tip_error_rms", float(np.sqrt(np.mean(np.square(norm)))))
        put("tip_error_max", float(np.max(norm)))
        samples = int(norm.size)
        if err.shape[1] >= 3:  # tip_pose: (x, y, angle)
            angle = np.abs(err[:, 2])
            put("tip_angle_error_rms", float(np.sqrt(np.mean(np.square(angle)))))
            put("tip_angle_error_max", float(np.max(angle)))
        else:
            for name in ("tip_angle_error_rms", "tip_angle_error_max"):
                put(name, None, "the output has no angle (only controller.output tip_pose has one)")
    else:
        for name in ("tip_error_rms", "tip_error_max", "tip_angle_error_rms", "tip_angle_error_max"):
            put(name, None, why)
        samples = 0

    e_all, t_all = _field(channels, "/output", "error"), _times(channels, "/output")
    if e_all is None or t_all is None or e_all.shape[0] == 0:
        put("settle_time", None, "channel /output.error not logged or empty")
    else:
        e_all = _as_2d(e_all)
        t_all = t_all[: e_all.shape[0]]
        keep = t_all <= window[1] if window[1] is not None else np.ones(t_all.size, bool)  # up to the window end
        norm_all = np.sqrt(np.sum(np.square(e_all[keep, :2]), axis=1))
        t_keep = t_all[keep]
        if not np.all(np.isfinite(norm_all)):
            put("settle_time", None, "no reference to track" if np.all(np.isnan(e_all)) else
                "non-finite samples of /output.error")
        elif t_keep.size == 0 or t_keep[-1] < window[0]:
            put("settle_time", None, f"no samples in window {window_txt} (status {end.status})")
        else:
            t_end = float(t_keep[-1]) if window[1] is None else float(window[1])
            hold = settle_hold if settle_hold is not None else SETTLE_HOLD_FRACTION * (t_end - window[0])
            st, why = settle(t_keep, norm_all, settle_threshold, hold)
            put("settle_time", st, why)

    # -- torques (pooled over actuators: symmetric under mirror images)
    u, why = windowed("/control", "u")
    if u is not None:
        put("torque_rms", _rms(u))
        put("torque_max", float(np.max(np.abs(u))))
        tu = _times(channels, "/control")
        tu = tu[: _as_2d(_field(channels, "/control", "u")).shape[0]]
        tw = tu[_window_mask(tu, window)]
        if u.shape[0] >= 2:
            dt = np.diff(tw)
            if np.any(dt <= 0):
                put("torque_rate_rms", None, "non-increasing /control times in window")
            else:
                put("torque_rate_rms", _rms(np.diff(u, axis=0) / dt[:, None]))
        else:
            put("torque_rate_rms", None, f"fewer than 2 samples in window {window_txt}")
    else:
        for name in ("torque_rms", "torque_max", "torque_rate_rms"):
            put(name, None, why)

    u_all, tu_all = _field(channels, "/control", "u"), _times(channels, "/control")
    if u_all is None or tu_all is None or u_all.shape[0] == 0:
        put("torque_peak", None, "channel /control.u not logged or empty")
        put("torque_peak_time", None, "channel /control.u not logged or empty")
    else:
        mag = np.max(np.abs(_as_2d(u_all)), axis=1)
        if not np.all(np.isfinite(mag)):
            put("torque_peak", None, "non-finite samples of /control.u")
            put("torque_peak_time", None, "non-finite samples of /control.u")
        else:
            k = int(np.argmax(mag))
            put("torque_peak", float(mag[k]))
            put("torque_peak_time", float(tu_all[k]))

    # -- state estimation
    est = estimation_error(channels)
    if est is None:
        put("estimation_error_rms", None, "channels /plant or /estimate x, y not logged")
    else:
        t_e, d2 = est
        mask = _window_mask(t_e, window)
        if not mask.any():
            put("estimation_error_rms", None, f"no samples in window {window_txt} (status {end.status})")
        elif not np.all(np.isfinite(d2[mask])):
            put("estimation_error_rms", None, f"non-finite node positions in window {window_txt}")
        else:
            put("estimation_error_rms", float(np.sqrt(np.mean(d2[mask]))))

    # -- sliding variable
    s, why = windowed("/control", "s")
    put("sliding_rms", _rms(s) if s is not None else None, why)

    # -- which steady shape (S-shape branch) the plant took
    if "mid_offset" in channels.get("/derived", {}):  # per-tick series of a log read in chunks (rodrun.log.series)
        px, why = windowed("/derived", "mid_offset")
        lengths, why_y = windowed("/derived", "polyline_length")
        py = px
    else:
        px, why = windowed("/plant", "x")
        py, why_y = windowed("/plant", "y")
        lengths = None
    if px is None or py is None or (lengths is None and px.shape[1] < 3):
        reason = why or why_y or "the plant has fewer than 2 links: no mid point"
        put("mid_offset", None, reason)
        out["shape_branch"] = None
        reasons["shape_branch"] = reason
    else:
        if lengths is None:
            offsets = mid_offsets(px, py)
            length = float(np.sum(np.hypot(np.diff(px[0]), np.diff(py[0]))))
        else:
            offsets, length = px[:, 0], float(lengths[0, 0])
        put("mid_offset", float(np.mean(offsets)))
        out["shape_branch"] = shape_branch(offsets, length) if out["mid_offset"] is not None else None
        if out["shape_branch"] is None:
            reasons["shape_branch"] = reasons["mid_offset"]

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
