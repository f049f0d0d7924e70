"""The streaming metrics (rodrun.metrics.MetricsAccumulator, issue 11) against the array implementation.

tests/metrics_oracle.py is the former ``compute_metrics``, every metric over whole (T, ...) arrays.
The accumulator forms its sums over fixed groups of GROUP_ROWS rows and adds the group sums in
order, so it agrees with the oracle to round-off of the summation order: 1e-12 relative (sums of
<= 1e5 positive terms in float64 differ by ~1e-15 relative between orders; 1e-12 leaves room and
still catches any wrong term, which changes a sum by >= 1/T ~ 1e-5). mid_offset is a mean of terms
of both signs, so its tolerance is 1e-12 of the largest |term|, not of the (possibly ~0) mean.
Maxima, the peak time, settle_time and every string are exact. Any split of a run into blocks
gives bit-identical metrics (the runner's streaming sink, ``rodrun metrics`` reading the log in
chunks and the in-memory path all agree exactly).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from metrics_oracle import oracle_metrics
from rodrun.channels import RunEnd
from rodrun.log import read_run
from rodrun.log.series import series_of
from rodrun.metrics import (GROUP_ROWS, MetricsAccumulator, metric_settings, metrics_from_log, metrics_from_run)
from rodrun.sim import simulate
from rodrun.spec import load_spec

#: (config, overrides): the configs of the brief plus tip_pose (an angle output) and an open-loop run
CONFIGS = {
    "circle": ("configs/circle.yaml", []),
    "circle_pd": ("configs/circle_pd.yaml", []),
    "line": ("configs/line.yaml", []),
    "tip_pose": ("configs/circle.yaml", ["controller.output=tip_pose", "model.actuators=[tip, 0.75, mid]",
                                         "reference.angle=1.2"]),
    "noisy_sampled": ("configs/noisy_sampled.yaml", []),
    "torque_limited": ("configs/torque_limited.yaml", []),
    "waypoints": ("configs/waypoints.yaml", []),
    "open_loop": ("configs/openloop_chirp.yaml", []),
}
EXACT = ("tip_error_max", "tip_angle_error_max", "torque_max", "torque_peak", "torque_peak_time", "settle_time",
         "sim_time", "wall_time", "realtime_factor", "steps", "window_samples", "unreachable_ticks")


def assert_agree(new: dict, ref: dict, offsets: np.ndarray | None = None) -> None:
    assert new.keys() == ref.keys()
    assert new["reasons"].keys() == ref["reasons"].keys(), (new["reasons"], ref["reasons"])
    for k, v in ref.items():
        w = new[k]
        if k == "reasons" or v is None or isinstance(v, (str, list)) or k in EXACT:
            assert w == v, (k, w, v)
        elif k == "mid_offset":
            scale = float(np.max(np.abs(offsets))) if offsets is not None else abs(v)
            assert abs(w - v) <= 1e-12 * scale, (k, w, v)
        else:
            assert w == pytest.approx(v, rel=1e-12, abs=0.0), (k, w, v)


@pytest.fixture(scope="module", params=sorted(CONFIGS))
def run(request):
    path, sets = CONFIGS[request.param]
    # 0.9 s: 4,500-9,000 rows (more than one summation group), window from 0.3 s
    exp = load_spec(path, [*sets, "sim.duration=0.9"])
    return exp, simulate(exp, name=exp.name)


def test_streaming_metrics_equal_the_array_oracle(run):
    exp, res = run
    window, threshold, hold = metric_settings(exp)
    ref = oracle_metrics(res.channels, res.end, window, settle_threshold=threshold, settle_hold=hold)
    new = metrics_from_run(res)
    offsets = series_of(res.channels).get("/derived", {}).get("mid_offset")
    assert_agree(new, ref, offsets)
    assert res.channels["/control"]["t"].size > GROUP_ROWS
    if exp.reference is not None:
        assert new["window_samples"] > 0 and new["tip_error_rms"] is not None
    else:  # open loop without a reference: the error is NaN, the torque and shape metrics still defined
        assert new["tip_error_rms"] is None and new["torque_rms"] is not None


def test_any_split_into_blocks_gives_identical_metrics(run):
    exp, res = run
    window, threshold, hold = metric_settings(exp)
    whole = metrics_from_run(res)
    series = series_of(res.channels)
    T = series["/control"]["t"].shape[0]
    rng = np.random.default_rng(3)
    for sizes in ([1, 2, GROUP_ROWS - 3, 5], list(rng.integers(1, 700, 40)), [GROUP_ROWS, GROUP_ROWS]):
        acc = MetricsAccumulator(window, settle_threshold=threshold, settle_hold=hold)
        start = 0
        i = 0
        while start < T:
            stop = min(T, start + int(sizes[i % len(sizes)]))
            acc.add({ch: {f: v[start:stop] for f, v in fields.items()} for ch, fields in series.items()})
            # nothing of the run kept but at most one group of pending rows per channel
            assert all(s.pending < GROUP_ROWS for s in acc._streams.values())
            start, i = stop, i + 1
        assert acc.result(res.end) == whole


def test_streamed_run_log_recompute_agree_exactly(tmp_path):
    """metrics.json of `rodrun sim` (streamed), `rodrun metrics` (the log in chunks) and the whole log read."""
    from rodrun.runner import run_sim

    exp = load_spec("configs/circle.yaml", ["sim.duration=0.7", "observer.sensed_nodes=[tip, mid]", "log.every=2"])
    out = run_sim(exp, out=tmp_path / "r", record=False)
    written = json.loads((tmp_path / "r" / "metrics.json").read_text())
    chunked = metrics_from_log(tmp_path / "r" / "run.mcap")
    full = read_run(tmp_path / "r" / "run.mcap")
    assert written == json.loads(json.dumps(chunked)) == json.loads(json.dumps(metrics_from_run(full)))
    assert out.metrics == chunked
    window, threshold, hold = metric_settings(exp)
    ref = oracle_metrics(full.channels, full.end, window, settle_threshold=threshold, settle_hold=hold)
    assert_agree(chunked, ref, series_of(full.channels)["/derived"]["mid_offset"])


def _synthetic(T, rng, m=2):
    """Channels of a made-up run: error crossing the settle threshold, noisy torques, a random allocation record
    (J, u_cmd, a, ydd0, active: some ticks unreachable under ALLOCATION, most not)."""
    t = np.arange(T) * 1e-3
    err = np.column_stack([2e-3 * np.exp(-t / 0.5) * np.cos(40 * t), 1e-3 * np.exp(-t) + 1e-5 * rng.standard_normal(T)])
    u = rng.standard_normal((T, m))
    s = rng.standard_normal((T, m))
    x = np.tile(np.linspace(0, 0.2, 5), (T, 1)) * 0.1
    y = np.tile(np.linspace(0, 0.2, 5), (T, 1))
    x[:, 2] += 0.01 * np.sin(3 * t)
    J = rng.standard_normal((T, m * m))
    a, ydd0 = rng.standard_normal((T, m)), rng.standard_normal((T, m))
    u_star = np.stack([np.linalg.solve(J[k].reshape(m, m), a[k] - ydd0[k]) for k in range(T)])
    u_cmd = u_star + rng.uniform(0, 0.03, (T, 1)) * rng.standard_normal((T, m)) * np.abs(u_star).max(axis=1, keepdims=True)
    active = rng.integers(-1, 2, (T, m)).astype(float)
    return {"/output": {"t": t, "error": err},
            "/control": {"t": t, "u": u, "s": s, "J": J, "u_cmd": u_cmd, "a": a, "ydd0": ydd0, "active": active},
            "/plant": {"t": t, "x": x, "y": y}, "/estimate": {"t": t, "x": x + 1e-4, "y": y}}


@pytest.mark.parametrize("case", ["plain", "nan_late", "nan_before_window", "window_end", "short", "repeated_t"])
def test_edge_cases_equal_the_oracle(case):
    allocation = (1e-6, np.array([0.1, -0.2]))  # nearly undamped: u_cmd's 0-3 % perturbation misses by as much
    rng = np.random.default_rng(7)
    T = 3 * GROUP_ROWS + 17
    ch = _synthetic(T, rng)
    window = (0.3, None)
    if case == "nan_late":
        ch["/control"]["u"][T - 5, 1] = np.nan
        ch["/output"]["error"][T - 3, 0] = np.inf
        ch["/control"]["J"][T - 7, 3] = np.nan
    elif case == "nan_before_window":
        ch["/control"]["u"][10, 0] = np.nan  # the whole-run torque peak becomes undefined, the window metrics not
    elif case == "window_end":
        window = (0.3, 6.5)
    elif case == "short":
        window = (100.0, None)
    elif case == "repeated_t":
        ch["/control"]["t"] = ch["/control"]["t"].copy()
        ch["/control"]["t"][GROUP_ROWS + 1] = ch["/control"]["t"][GROUP_ROWS]  # across a group boundary
    end = RunEnd("completed", float(ch["/output"]["t"][-1]), 1.0, T)
    for hold in (None, 0.05, 20.0):
        ref = oracle_metrics(ch, end, window, settle_hold=hold, allocation=allocation)
        acc = MetricsAccumulator(window, settle_hold=hold, allocation=allocation)
        series = series_of(ch)
        for a in range(0, T, 999):
            acc.add({c: {f: v[a:a + 999] for f, v in fl.items()} for c, fl in series.items()})
        new = acc.result(end)
        assert_agree(new, ref, series["/derived"]["mid_offset"])
        if case == "plain" and hold != 20.0:  # every metric defined (no angle output): the sums are compared
            assert set(ref["reasons"]) == {"tip_angle_error_rms", "tip_angle_error_max"}
            assert 0.1 < ref["unreachable_fraction"] < 0.8  # both kinds of tick occur (measured 0.63)
            assert math.isfinite(ref["settle_time"]) and ref["settle_time"] > 0.3
