"""An independent oracle of the run metrics: each metric of the README's table written again in plain
numpy over the whole logged arrays (``/output.error``, ``/control.u`` and ``.s``, ``/plant`` and
``/estimate`` x, y, and z of a spatial rod), with no rodrun metric code (no accumulator, series, geometry
or settle helper). ``kind`` is the run's rod kind as the test knows it (planar: the error's position is
x, y and a third component is tip_pose's angle; spatial: x, y, z, no angle, no mid offset).

The streaming accumulator (rodrun.metrics.MetricsAccumulator) must agree with it to round-off of
the summation order (tests/test_metrics_streaming.py). Where the definition is a formula on the
same samples (a norm, a maximum, the settle crossing t_k + (n_k - thr)/(n_k - n_k+1) (t_k+1 - t_k))
it is written the same way, so those numbers agree exactly; the polyline points at an arc-length
fraction come from ``np.interp`` over the node index (a different arithmetic, ~1e-16 relative).
The null reasons are part of the metrics dict, so their texts are reproduced too.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from rodrun.channels import RunEnd
from rodrun.fmt import seconds

WINDOW = (0.3, None)  # the documented default window
THRESHOLD = 1e-3  # m, the documented default settle threshold
HOLD_FRACTION = 0.1  # of the window: the settle hold without a reference period
STRAIGHT = 0.01  # of the rod length: the band of the "straight" shape
UNREACHABLE_RTOL = 0.01  # of |a - ydd0|: how much more than the unbounded allocation a bounded tick may miss
NO_BOUNDS = "no bounded inputs (point moments without controller.torque_limit), or the run's spec is unknown"


def oracle_metrics(channels: Mapping, end: RunEnd, window=WINDOW, *, settle_threshold: float = THRESHOLD,
                   settle_hold: float | None = None, kind: str = "planar", allocation=None) -> dict:
    """allocation: (beta, u_ref) of the run's bounded inputs as the test knows them (tendons: u_ref = T_min;
    torque limits: 0), or the reason unreachable_ticks is null (None: no bounds)."""
    assert kind in ("planar", "spatial")
    t0 = float(window[0])
    t1 = None if len(window) < 2 or window[1] is None else float(window[1])
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        out = _metrics(channels, end, t0, t1, settle_threshold, settle_hold, kind == "spatial")
        count, why = _unreachable(channels, end, t0, t1, allocation)
        extra = {"unreachable_ticks": None if why else count[0], "unreachable_fraction": None if why else count[0] / count[1]}
        if why:
            out["reasons"].update(unreachable_ticks=why, unreachable_fraction=why)
    # the table's order: the unreachable metrics come before status
    keys = list(out)
    at = keys.index("status")
    return {**{k: out[k] for k in keys[:at]}, **extra, **{k: out[k] for k in keys[at:]}}


def _unreachable(channels, end, t0, t1, allocation):
    """((unreachable count, window samples) or None, why None): per window sample of /control, an input at a
    bound and |J u_cmd - r| above the unbounded damped allocation's miss by more than UNREACHABLE_RTOL |r|,
    r = a - ydd0. The unbounded solution: least squares of the stacked system [J; sqrt(beta) I] u =
    [r; sqrt(beta) u_ref] (numpy lstsq, not the normal equations)."""
    if allocation is None or isinstance(allocation, str):
        return None, allocation or NO_BOUNDS
    beta, u_ref = float(allocation[0]), np.asarray(allocation[1], dtype=np.float64)
    got = {f: _arr(channels, "/control", f) for f in ("t", "J", "u_cmd", "a", "ydd0", "active")}
    for f, v in got.items():
        if v is None:
            return None, f"channel /control.{f} not logged"
    t = got["t"][:, 0]
    m = (t >= t0) & (t <= t1) if t1 is not None else t >= t0
    win_txt = f"[{t0!r}, {'end' if t1 is None else repr(t1)}] s"
    if not m.any():
        return None, f"no samples in window {win_txt} (status {end.status})"
    if not all(np.isfinite(v[m]).all() for v in got.values()):
        return None, f"non-finite samples of /control in window {win_txt}"
    nu = got["u_cmd"].shape[1]
    count = 0
    for k in np.flatnonzero(m):
        J = got["J"][k].reshape(-1, nu)
        r = got["a"][k] - got["ydd0"][k]
        A = np.vstack([J, math.sqrt(beta) * np.eye(nu)])
        b = np.concatenate([r, math.sqrt(beta) * u_ref])
        u_star = np.linalg.lstsq(A, b, rcond=None)[0]
        excess = np.linalg.norm(J @ got["u_cmd"][k] - r) - np.linalg.norm(J @ u_star - r)
        count += bool(np.any(got["active"][k] != 0) and excess > UNREACHABLE_RTOL * np.linalg.norm(r))
    return (count, int(m.sum())), ""


def _arr(channels, ch, fld):
    if ch not in channels or fld not in channels[ch]:
        return None
    a = np.asarray(channels[ch][fld], dtype=np.float64)
    return a.reshape(a.shape[0], -1)


def _at_fraction(*coords_and_s) -> tuple[np.ndarray, ...]:
    """Points (T,) per coordinate of the polylines (T, n+1) each at arc-length fraction s (the last argument):
    nodes are equally spaced in arc length."""
    *coords, s = coords_and_s
    idx = np.arange(coords[0].shape[1], dtype=np.float64)
    pos = s * (coords[0].shape[1] - 1)
    return tuple(np.array([np.interp(pos, idx, row) for row in c]) for c in coords)


def _position_norm(e: np.ndarray, spatial: bool) -> np.ndarray:
    """|position part| of error rows: x, y (planar), x, y, z (spatial)."""
    if spatial:
        return np.sqrt(e[:, 0] ** 2 + e[:, 1] ** 2 + e[:, 2] ** 2)
    return np.sqrt(e[:, 0] ** 2 + e[:, 1] ** 2)


def _metrics(channels, end, t0, t1, thr, hold, spatial) -> dict:
    out: dict[str, Any] = {}
    reasons: dict[str, str] = {}
    win_txt = f"[{t0!r}, {'end' if t1 is None else repr(t1)}] s"

    def put(name, value, why=""):
        if value is not None and not math.isfinite(value):
            why, value = why or f"non-finite value ({value!r})", None
        out[name] = value
        if value is None:
            reasons[name] = why or "not computed"

    def in_window(t):
        return (t >= t0) & (t <= t1) if t1 is not None else t >= t0

    def windowed(ch, fld):
        a, t = _arr(channels, ch, fld), _arr(channels, ch, "t")
        if a is None or t is None:
            return None, f"channel {ch}.{fld} not logged"
        t = t[:, 0][: a.shape[0]]
        m = in_window(t)
        if not m.any():
            last = seconds(t[-1]) if t.size else "no samples"
            return None, f"no samples in window {win_txt} (last sample {last}, status {end.status})"
        w = a[m]
        if not np.isfinite(w).all():
            if ch == "/output" and np.isnan(a).all():
                return None, "no reference to track (an open-loop run without one logs r and the error as NaN)"
            return None, f"non-finite samples of {ch}.{fld} in window {win_txt}"
        return (w, t[m]), ""

    # tracking error: |e| of the position part, e_a the angle
    got, why = windowed("/output", "error")
    samples = 0
    if got is None:
        for name in ("tip_error_rms", "tip_error_max", "tip_angle_error_rms", "tip_angle_error_max"):
            put(name, None, why)
    else:
        e = got[0]
        norm = _position_norm(e, spatial)
        samples = norm.size
        put("tip_error_rms", math.sqrt(float(np.mean(norm ** 2))))
        put("tip_error_max", float(norm.max()))
        if not spatial and e.shape[1] >= 3:
            put("tip_angle_error_rms", math.sqrt(float(np.mean(e[:, 2] ** 2))))
            put("tip_angle_error_max", float(np.abs(e[:, 2]).max()))
        else:
            for name in ("tip_angle_error_rms", "tip_angle_error_max"):
                put(name, None, "the output has no angle (only the planar controller.output tip_pose has one)")

    # settle time: every sample from the start to the window end
    e, t = _arr(channels, "/output", "error"), _arr(channels, "/output", "t")
    if e is None or t is None or e.shape[0] == 0:
        put("settle_time", None, "channel /output.error not logged or empty")
    else:
        t = t[:, 0][: e.shape[0]]
        keep = t <= t1 if t1 is not None else np.ones(t.size, bool)
        tk, nk = t[keep], _position_norm(e[keep], spatial)
        if not np.isfinite(nk).all():
            put("settle_time", None, "no reference to track" if np.isnan(e).all() else "non-finite samples of /output.error")
        elif tk.size == 0 or tk[-1] < t0:
            put("settle_time", None, f"no samples in window {win_txt} (status {end.status})")
        else:
            t_end = float(tk[-1]) if t1 is None else t1
            need = hold if hold is not None else HOLD_FRACTION * (t_end - t0)
            above = [k for k in range(tk.size) if nk[k] > thr]
            if above and above[-1] == tk.size - 1:
                k = above[-1]
                put("settle_time", None, f"error norm {float(nk[k]):.3g} m above the threshold {thr!r} m at the "
                    f"window's last sample (t = {seconds(tk[k])}): not settled")
            else:
                if not above:
                    ts = float(tk[0])
                else:
                    k = above[-1]
                    ts = float(tk[k] + (nk[k] - thr) / (nk[k] - nk[k + 1]) * (tk[k + 1] - tk[k]))
                if float(tk[-1]) - ts < need * (1.0 - 1e-9):
                    put("settle_time", None, f"error norm below {thr!r} m only from t = {seconds(ts)} to the window "
                        f"end {seconds(tk[-1])}, less than the required hold of {seconds(need)} (one reference "
                        "period, or 10 % of the window): not settled")
                else:
                    put("settle_time", ts)

    # torques, pooled over actuators; rates by forward differences of consecutive window samples
    got, why = windowed("/control", "u")
    if got is None:
        for name in ("torque_rms", "torque_max", "torque_rate_rms"):
            put(name, None, why)
    else:
        u, tu = got
        put("torque_rms", math.sqrt(float(np.mean(u ** 2))))
        put("torque_max", float(np.abs(u).max()))
        if u.shape[0] < 2:
            put("torque_rate_rms", None, f"fewer than 2 samples in window {win_txt}")
        elif (np.diff(tu) <= 0).any():
            put("torque_rate_rms", None, "non-increasing /control times in window")
        else:
            rate = (u[1:] - u[:-1]) / (tu[1:] - tu[:-1])[:, None]
            put("torque_rate_rms", math.sqrt(float(np.mean(rate ** 2))))
    u, tu = _arr(channels, "/control", "u"), _arr(channels, "/control", "t")
    if u is None or tu is None or u.shape[0] == 0:
        for name in ("torque_peak", "torque_peak_time"):
            put(name, None, "channel /control.u not logged or empty")
    else:
        mag = np.abs(u).max(axis=1)
        if not np.isfinite(mag).all():
            for name in ("torque_peak", "torque_peak_time"):
                put(name, None, "non-finite samples of /control.u")
        else:
            k = int(np.flatnonzero(mag == mag.max())[0])
            put("torque_peak", float(mag[k]))
            put("torque_peak_time", float(tu[k, 0]))

    # estimation error: model nodes j = 1..Nm against the plant at fraction j/Nm, in x, y (and z in space)
    names = ("x", "y", "z") if spatial else ("x", "y")
    pc = [_arr(channels, "/plant", c) for c in names]
    ec = [_arr(channels, "/estimate", c) for c in names]
    te = _arr(channels, "/estimate", "t")
    te = te if te is not None else _arr(channels, "/plant", "t")
    if any(a is None for a in pc + ec) or te is None:
        put("estimation_error_rms", None, f"channels /plant or /estimate {', '.join(names)} not logged")
    else:
        T = min(pc[0].shape[0], ec[0].shape[0], te.shape[0])
        m = in_window(te[:T, 0])
        nm = ec[0].shape[1] - 1
        d2 = np.zeros(int(m.sum()))
        for j in range(1, nm + 1):
            q = _at_fraction(*(a[:T][m] for a in pc), j / nm)
            d2 += sum((q[c] - ec[c][:T][m][:, j]) ** 2 for c in range(len(names))) / nm
        if not m.any():
            put("estimation_error_rms", None, f"no samples in window {win_txt} (status {end.status})")
        elif not np.isfinite(d2).all():
            put("estimation_error_rms", None, f"non-finite node positions in window {win_txt}")
        else:
            put("estimation_error_rms", math.sqrt(float(np.mean(d2))))

    got, why = windowed("/control", "s")
    put("sliding_rms", None if got is None else math.sqrt(float(np.mean(got[0] ** 2))), why)

    # the S-shape branch: the mid-arc point's signed distance from the base-to-tip chord (planar only)
    gx, why_x = windowed("/plant", "x")
    gy, why_y = windowed("/plant", "y")
    if spatial:
        why = "planar only (a spatial rod's mid point has no side of the base-to-tip chord)"
        put("mid_offset", None, why)
        out["shape_branch"] = None
        reasons["shape_branch"] = why
    elif gx is None or gy is None or gx[0].shape[1] < 3:
        why = why_x or why_y or "the plant has fewer than 2 links: no mid point"
        put("mid_offset", None, why)
        out["shape_branch"] = None
        reasons["shape_branch"] = why
    else:
        x, y = gx[0], gy[0]
        mx, my = _at_fraction(x, y, 0.5)
        cx, cy = x[:, -1] - x[:, 0], y[:, -1] - y[:, 0]
        offsets = (cx * (my - y[:, 0]) - cy * (mx - x[:, 0])) / np.sqrt(cx ** 2 + cy ** 2)
        put("mid_offset", float(np.mean(offsets)))
        if out["mid_offset"] is None:
            out["shape_branch"] = None
            reasons["shape_branch"] = reasons["mid_offset"]
        else:
            band = STRAIGHT * float(np.sum(np.sqrt(np.diff(x[0]) ** 2 + np.diff(y[0]) ** 2)))
            mean = out["mid_offset"]
            out["shape_branch"] = ("mixed" if offsets.max() > band and offsets.min() < -band else
                                   "straight" if abs(mean) <= band else "mid-left" if mean > 0 else "mid-right")

    out["status"] = str(end.status)
    put("sim_time", float(end.sim_time))
    put("wall_time", float(end.wall_time))
    put("realtime_factor", end.sim_time / end.wall_time if end.wall_time > 0 else None,
        "" if end.wall_time > 0 else "wall_time is 0")
    out["steps"] = int(end.steps)
    out["window"] = [t0, t1]
    out["window_samples"] = samples
    if end.message:
        out["message"] = str(end.message)
    out["reasons"] = reasons
    return out
