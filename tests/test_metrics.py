"""Metrics on synthetic channels with known answers; baselines: check, update, bad files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import invoke
from rodrun.channels import RunEnd
from rodrun.errors import RodrunError
from rodrun.metrics import (
    BaselineError,
    check,
    compute_metrics,
    interpolate_polyline,
    load_baseline,
    metrics_json,
    METRIC_DOCS,
    NUMERIC_METRICS,
    mid_offsets,
    new_baseline,
    settle,
    settle_time,
    update_baseline,
    validate_baseline,
)

DT = 1e-3  # s, synthetic control period


def straight_rod(N: int, L: float, T: int, bend: float = 0.0):
    """(T, N+1) node x, y of a straight vertical rod from the origin (bend tilts it by angle bend)."""
    s = np.linspace(0.0, L, N + 1)
    x = np.tile(np.sin(bend) * s, (T, 1))
    y = np.tile(np.cos(bend) * s, (T, 1))
    return x, y


def synthetic(error: np.ndarray, u: np.ndarray | None = None, s: np.ndarray | None = None, *, Np=4, Nm=4, dt=DT):
    """Channels in the rodrun.channels layout, one sample per control tick t = k dt."""
    T = error.shape[0]
    t = np.arange(T) * dt
    m = error.shape[1]
    u = np.zeros((T, m)) if u is None else u
    s = np.zeros((T, m)) if s is None else s
    px, py = straight_rod(Np, 0.2, T)
    ex, ey = straight_rod(Nm, 0.2, T)
    zeros = np.zeros((T, m))
    return {
        "/plant": {"t": t, "theta": np.zeros((T, Np)), "theta_dot": np.zeros((T, Np)), "x": px, "y": py},
        "/estimate": {"t": t, "theta": np.zeros((T, Nm)), "theta_dot": np.zeros((T, Nm)), "x": ex, "y": ey},
        "/reference": {"t": t, "r": zeros, "r_dot": zeros, "r_ddot": zeros},
        "/output": {"t": t, "y": error, "y_dot": zeros, "y_true": error, "error": error},
        "/control": {"t": t, "u": u, "u_cmd": u, "a": zeros, "s": s, "ydd0": zeros, "J": np.zeros((T, m * m)),
                     "active": zeros},
    }


def end_for(channels, status="completed", wall=0.5):
    t = channels["/output"]["t"]
    return RunEnd(status=status, sim_time=float(t[-1]), wall_time=wall, steps=int(t.size) * 10)


# ---------------------------------------------------------------- known answers
def test_constant_error_rms_equals_max():
    T = 1001
    err = np.tile([0.6e-3, 0.8e-3], (T, 1))  # |e| = 1 mm everywhere
    ch = synthetic(err)
    m = compute_metrics(ch, end_for(ch))
    assert m["tip_error_rms"] == pytest.approx(1e-3, rel=1e-12)
    assert m["tip_error_max"] == pytest.approx(1e-3, rel=1e-12)
    assert m["window"] == [0.3, None]
    assert m["window_samples"] == 701  # t = 0.300 .. 1.000 s
    assert m["status"] == "completed"
    assert m["realtime_factor"] == pytest.approx(1.0 / 0.5)
    # only the angle metrics (a tip_position output has no angle) and the unreachable ones (no allocation given)
    # are missing, each with its reason
    assert set(m["reasons"]) == {"tip_angle_error_rms", "tip_angle_error_max", "unreachable_ticks",
                                 "unreachable_fraction"}
    assert m["tip_angle_error_rms"] is None and "no angle" in m["reasons"]["tip_angle_error_rms"]


def test_rms_and_max_of_a_known_signal_in_window():
    T = 1001
    t = np.arange(T) * DT
    err = np.zeros((T, 2))
    err[:, 0] = 2e-3 * np.where(t >= 0.5, 1.0, 0.5)  # 1 mm on [0.3, 0.5), 2 mm on [0.5, 0.8]
    m = compute_metrics(synthetic(err), end_for(synthetic(err)), window=(0.3, 0.8))
    n1, n2 = 200, 301  # samples at 1 mm and 2 mm
    assert m["tip_error_rms"] == pytest.approx(math.sqrt((n1 * 1e-6 + n2 * 4e-6) / (n1 + n2)), rel=1e-12)
    assert m["tip_error_max"] == pytest.approx(2e-3, rel=1e-12)
    assert m["window_samples"] == n1 + n2


def test_settle_time_of_exponential_decay():
    """|e| = 10 mm exp(-t/tau) drops below 1 mm at tau ln 10; linear interpolation is O(dt^2)."""
    tau = 0.05
    T = 1001
    t = np.arange(T) * DT
    err = np.zeros((T, 2))
    err[:, 1] = 10e-3 * np.exp(-t / tau)
    ch = synthetic(err)
    m = compute_metrics(ch, end_for(ch))
    assert m["settle_time"] == pytest.approx(tau * math.log(10.0), abs=DT**2 / tau)
    assert m["tip_error_max"] < 1e-3


def test_settle_time_zero_when_never_above_and_none_when_never_settled():
    t = np.arange(100) * DT
    assert settle_time(t, np.full(100, 0.5e-3)) == 0.0
    assert settle_time(t, np.full(100, 2e-3)) is None
    norm = np.where(t < 0.0405, 2e-3, 0.0)  # last exceedance at t = 0.040, next sample 0
    assert settle_time(t, norm) == pytest.approx(0.040 + 0.5 * DT)
    ch = synthetic(np.full((1001, 2), 5e-3))
    m = compute_metrics(ch, end_for(ch))
    assert m["settle_time"] is None and "not settled" in m["reasons"]["settle_time"]


def test_settle_time_needs_a_hold_of_one_period():
    """CLARIFICATIONS: below the threshold to the window end AND for at least one reference period."""
    t = np.arange(1001) * DT  # 0 .. 1 s
    # the PD circle: the error swings between 0.2 and 8 mm and dips below 1 mm only at the end
    swing = 4.1e-3 + 3.9e-3 * np.sin(2 * np.pi * 5.0 * t)
    swing[-1] = 0.5e-3
    assert settle_time(t, swing, 1e-3, hold=0.2) is None
    value, why = settle(t, swing, 1e-3, hold=0.2)
    assert value is None and "less than the required hold" in why and "0.2 s" in why
    # settles at 0.25 s and stays: 0.75 s >= one period of 0.2 s
    step = np.where(t < 0.2505, 2e-3, 0.5e-3)
    assert settle_time(t, step, 1e-3, hold=0.2) == pytest.approx(0.250 + DT * 2 / 3)  # (2 - 1) / (2 - 0.5) of a step
    # settles at 0.9 s: only 0.1 s left, less than the period
    late = np.where(t < 0.9005, 2e-3, 0.5e-3)
    assert settle_time(t, late, 1e-3, hold=0.2) is None
    assert settle_time(t, late, 1e-3, hold=0.05) == pytest.approx(0.900 + DT * 2 / 3)
    # just over one period left counts, just under does not
    assert settle_time(t, np.where(t < 0.7995, 2e-3, 0.5e-3), 1e-3, hold=0.2) == pytest.approx(0.799 + DT * 2 / 3)
    assert settle_time(t, np.where(t < 0.8005, 2e-3, 0.5e-3), 1e-3, hold=0.2) is None


def test_settle_time_window_end_and_default_hold():
    """Only samples up to the window end count; without a period the hold is 10 % of the window."""
    T = 1001
    t = np.arange(T) * DT
    err = np.zeros((T, 2))
    err[:, 0] = np.where(t < 0.4, 5e-3, 1e-4)
    err[t > 0.9, 0] = 5e-3  # out of the window (0.3, 0.9): ignored
    ch = synthetic(err)
    m = compute_metrics(ch, end_for(ch), window=(0.3, 0.9))
    assert m["settle_time"] == pytest.approx(0.399 + DT * 4e-3 / 4.9e-3)
    # the whole run: above at the last sample
    m = compute_metrics(ch, end_for(ch))
    assert m["settle_time"] is None and "last sample" in m["reasons"]["settle_time"]
    # window (0.3, 0.45): settled at ~0.4, 0.05 s left < hold 10 % x 0.15 s? no: 0.05 >= 0.015 -> settled
    m = compute_metrics(ch, end_for(ch), window=(0.3, 0.45))
    assert m["settle_time"] == pytest.approx(0.399 + DT * 4e-3 / 4.9e-3)
    m = compute_metrics(ch, end_for(ch), window=(0.3, 0.45), settle_hold=0.2)
    assert m["settle_time"] is None and "required hold of 0.2 s" in m["reasons"]["settle_time"]
    # a threshold above every sample: settled from the start
    m = compute_metrics(ch, end_for(ch), window=(0.3, 0.9), settle_threshold=6e-3)
    assert m["settle_time"] == 0.0


def test_tip_angle_metrics_of_a_tip_pose_output():
    T = 1001
    t = np.arange(T) * DT
    err = np.zeros((T, 3))
    err[:, 0] = 1e-4
    err[:, 2] = 0.2 * np.sin(2 * np.pi * 5.0 * t)  # rad
    ch = synthetic(err)
    m = compute_metrics(ch, end_for(ch), window=(0.2, 1.0))  # 4 whole periods (+1 sample)
    assert m["tip_error_rms"] == pytest.approx(1e-4)  # the angle is not part of the position error
    assert m["tip_angle_error_rms"] == pytest.approx(0.2 / math.sqrt(2), rel=2e-3)
    assert m["tip_angle_error_max"] == pytest.approx(0.2, rel=1e-6)
    assert "tip_angle_error_rms" not in m["reasons"]


def s_rod(T: int, side: float, N: int = 8, L: float = 0.2, amp: float = 0.3):
    """(T, N+1) node x, y of an S-ish rod from the origin upwards whose middle bulges to the left (side +1)."""
    s = np.arange(1, N + 1) / N
    theta = np.pi / 2 + side * amp * np.cos(np.pi * s)  # turns left first, then right: tip back near the axis
    x = np.concatenate([[0.0], np.cumsum(L / N * np.cos(theta))])
    y = np.concatenate([[0.0], np.cumsum(L / N * np.sin(theta))])
    return np.tile(x, (T, 1)), np.tile(y, (T, 1))


def test_mid_offset_sign_and_shape_branch():
    x = np.array([[0.0, -0.1, 0.0]])
    y = np.array([[0.0, 0.5, 1.0]])
    np.testing.assert_allclose(mid_offsets(x, y), [0.1])  # left of the upward chord
    np.testing.assert_allclose(mid_offsets(-x, y), [-0.1])
    T = 1001
    for side, name in ((1.0, "mid-left"), (-1.0, "mid-right")):
        ch = synthetic(np.zeros((T, 2)))
        ch["/plant"]["x"], ch["/plant"]["y"] = s_rod(T, side)
        m = compute_metrics(ch, end_for(ch))
        assert m["shape_branch"] == name
        assert np.sign(m["mid_offset"]) == side and abs(m["mid_offset"]) > 0.01 * 0.2
    ch = synthetic(np.zeros((T, 2)))  # straight rod
    m = compute_metrics(ch, end_for(ch))
    assert m["shape_branch"] == "straight" and m["mid_offset"] == pytest.approx(0.0, abs=1e-15)
    # a branch change inside the window
    xl, yl = s_rod(T, 1.0)
    xr, yr = s_rod(T, -1.0)
    half = np.arange(T) < 700
    ch["/plant"]["x"], ch["/plant"]["y"] = np.where(half[:, None], xl, xr), np.where(half[:, None], yl, yr)
    assert compute_metrics(ch, end_for(ch))["shape_branch"] == "mixed"
    # no plant channel: null with the reason
    del ch["/plant"]
    m = compute_metrics(ch, end_for(ch))
    assert m["shape_branch"] is None and "not logged" in m["reasons"]["shape_branch"]


def test_torque_metrics_of_known_signals():
    T = 2001
    dt = 1e-4
    t = np.arange(T) * dt
    w = 2 * np.pi * 5.0
    u = np.stack([0.3 * np.sin(w * t), 0.4 * np.ones(T)], axis=1)
    ch = synthetic(np.zeros((T, 2)), u=u, dt=dt)
    m = compute_metrics(ch, end_for(ch), window=(0.0, None))  # 0.2 s = one full period of 5 Hz
    # mean over time of sin^2 over whole periods is 1/2; pooled over two actuators
    assert m["torque_rms"] == pytest.approx(math.sqrt((0.3**2 / 2 + 0.4**2) / 2), rel=1e-3)
    assert m["torque_max"] == pytest.approx(0.4)
    assert m["torque_peak"] == pytest.approx(0.4)
    assert m["torque_peak_time"] == 0.0
    # du/dt = 0.3 w cos(w t) on actuator 1, 0 on actuator 2
    assert m["torque_rate_rms"] == pytest.approx(math.sqrt((0.3 * w) ** 2 / 2 / 2), rel=1e-3)


def test_torque_metrics_invariant_under_mirror_image():
    """Mirror image: u -> -u and the actuators swapped must not change any torque metric."""
    rng = np.random.default_rng(1)
    T = 800
    u = rng.normal(size=(T, 2)) * [0.1, 0.3]
    err = rng.normal(size=(T, 2)) * 1e-3
    a = compute_metrics(synthetic(err, u=u), end_for(synthetic(err)))
    b = compute_metrics(synthetic(err * [-1, 1], u=-u[:, ::-1]), end_for(synthetic(err)))
    for name in ("torque_rms", "torque_max", "torque_peak", "torque_peak_time", "torque_rate_rms", "tip_error_rms"):
        assert a[name] == pytest.approx(b[name], rel=1e-14), name


def test_sliding_rms():
    T = 1001
    s = np.tile([3e-3, -4e-3], (T, 1))
    ch = synthetic(np.zeros((T, 2)), s=s)
    m = compute_metrics(ch, end_for(ch))
    assert m["sliding_rms"] == pytest.approx(math.sqrt((9e-6 + 16e-6) / 2))


def test_estimation_error_with_different_N():
    """Plant N=7 straight, estimate N=3 identical shape: interpolated error 0; shifted by 2 mm: 2 mm."""
    T = 500
    ch = synthetic(np.zeros((T, 2)), Np=7, Nm=3)
    m = compute_metrics(ch, end_for(ch), window=(0.0, None))
    assert m["estimation_error_rms"] == pytest.approx(0.0, abs=1e-15)
    ch["/estimate"]["x"] = ch["/estimate"]["x"] + 2e-3
    m = compute_metrics(ch, end_for(ch), window=(0.0, None))
    assert m["estimation_error_rms"] == pytest.approx(2e-3, rel=1e-12)


def test_interpolate_polyline_at_fractions():
    x = np.array([[0.0, 1.0, 3.0]])
    y = np.array([[0.0, 0.0, 2.0]])
    ix, iy = interpolate_polyline(x, y, np.array([0.0, 0.25, 0.5, 0.75, 1.0]))
    np.testing.assert_allclose(ix, [[0.0, 0.5, 1.0, 2.0, 3.0]])
    np.testing.assert_allclose(iy, [[0.0, 0.0, 0.0, 1.0, 2.0]])


# ---------------------------------------------------------------- bad runs
def test_diverged_short_run_gives_none_with_reasons_not_a_crash():
    T = 120  # ends at 0.119 s, before the window opens
    err = np.full((T, 2), 1e-2)
    err[-1] = np.nan
    ch = synthetic(err)
    m = compute_metrics(ch, end_for(ch, status="diverged"))
    for name in ("tip_error_rms", "tip_error_max", "torque_rms", "estimation_error_rms", "sliding_rms"):
        assert m[name] is None and "no samples in window" in m["reasons"][name]
    assert m["settle_time"] is None and "non-finite" in m["reasons"]["settle_time"]
    assert m["status"] == "diverged"
    text = metrics_json(m)  # strict JSON: None -> null, never NaN
    assert "NaN" not in text and json.loads(text)["tip_error_rms"] is None


def test_nonfinite_samples_in_window_are_reported():
    err = np.zeros((1000, 2))
    err[900] = np.inf
    ch = synthetic(err)
    m = compute_metrics(ch, end_for(ch))
    assert m["tip_error_rms"] is None and "non-finite" in m["reasons"]["tip_error_rms"]


def test_zero_wall_time_and_bad_window():
    ch = synthetic(np.zeros((500, 2)))
    m = compute_metrics(ch, RunEnd("completed", 0.499, 0.0, 10))
    assert m["realtime_factor"] is None
    with pytest.raises(BaselineError):
        compute_metrics(ch, RunEnd("completed", 0.499, 0.0, 10), window=(0.5, 0.1))


def test_json_round_trip_is_exact():
    rng = np.random.default_rng(3)
    ch = synthetic(rng.normal(size=(1000, 2)) * 1e-3, u=rng.normal(size=(1000, 2)))
    m = compute_metrics(ch, end_for(ch, wall=0.123456789))
    assert json.loads(metrics_json(m)) == m


# ---------------------------------------------------------------- baselines
def baseline_for(metrics, **tols):
    entries = {"status": {"value": metrics["status"], "why": "exact"}}
    for name, (a, r) in tols.items():
        entries[name] = {"value": metrics[name], "abs_tol": a, "rel_tol": r, "why": "test"}
    return {"spec": "configs/circle.yaml", "set": ["sim.duration=1.0"], "metrics": entries}


@pytest.fixture
def run_metrics():
    T = 1001
    err = np.tile([0.6e-3, 0.8e-3], (T, 1))
    ch = synthetic(err, u=np.full((T, 2), 0.2))
    return compute_metrics(ch, end_for(ch))


def test_check_pass_fail_and_tolerance_rule(run_metrics):
    base = baseline_for(run_metrics, tip_error_rms=(1e-6, 0.1), torque_rms=(0.0, 0.0))
    rep = check(run_metrics, base)
    assert rep.passed and len(rep.rows) == 3
    row = next(r for r in rep.rows if r.metric == "tip_error_rms")
    assert row.tolerance == pytest.approx(1e-4)  # max(1e-6, 0.1 * 1e-3)
    worse = dict(run_metrics, tip_error_rms=run_metrics["tip_error_rms"] * 1.11)
    rep = check(worse, base)
    assert not rep.passed and [r.metric for r in rep.failures] == ["tip_error_rms"]
    just_in = dict(run_metrics, tip_error_rms=run_metrics["tip_error_rms"] * 1.09)
    assert check(just_in, base).passed
    # abs_tol wins when the value is tiny
    base2 = baseline_for(run_metrics, tip_error_rms=(5e-3, 0.0))
    assert check(dict(run_metrics, tip_error_rms=5.5e-3), base2).passed


def test_check_status_exact_and_none_values(run_metrics):
    base = baseline_for(run_metrics, tip_error_rms=(1.0, 1.0))
    assert not check(dict(run_metrics, status="diverged"), base).passed
    assert not check(dict(run_metrics, tip_error_rms=None), base).passed
    assert not check({k: v for k, v in run_metrics.items() if k != "tip_error_rms"}, base).passed
    none_base = baseline_for(dict(run_metrics, settle_time=None), settle_time=(1e-3, 0.0))
    assert check(dict(run_metrics, settle_time=None), none_base).passed
    assert not check(dict(run_metrics, settle_time=0.1), none_base).passed


def test_load_and_update_baseline_keeps_tolerances(tmp_path, run_metrics):
    path = tmp_path / "b.json"
    base = baseline_for(run_metrics, tip_error_rms=(1e-6, 0.05), steps=(0, 0))
    base["metrics"]["tip_error_rms"]["why"] = "measured spread x3"
    path.write_text(json.dumps(base))
    assert load_baseline(path) == base
    new = dict(run_metrics, tip_error_rms=2.5e-3, steps=77)
    update_baseline(path, new)
    back = load_baseline(path)
    assert back["metrics"]["tip_error_rms"] == {"value": 2.5e-3, "abs_tol": 1e-6, "rel_tol": 0.05, "why": "measured spread x3"}
    assert back["metrics"]["steps"]["value"] == 77
    assert back["spec"] == base["spec"] and back["set"] == base["set"]
    assert check(new, back).passed and not check(run_metrics, back).passed


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda b: b["metrics"].pop("status"), "metrics.status is missing"),
        (lambda b: b["metrics"]["tip_error_rms"].pop("value"), "metrics.tip_error_rms: value is missing"),
        (lambda b: b["metrics"]["tip_error_rms"].pop("abs_tol"), "metrics.tip_error_rms.abs_tol is missing"),
        (lambda b: b["metrics"]["tip_error_rms"].update(rel_tol=-1), "metrics.tip_error_rms.rel_tol: Input should be greater than or equal to 0"),
        (lambda b: b["metrics"]["tip_error_rms"].update(value="big"), "metrics.tip_error_rms.value: Input should be a valid number"),
        (lambda b: b["metrics"]["tip_error_rms"].update(why=""), "metrics.tip_error_rms.why: String should have at least 1 character"),
        (lambda b: b["metrics"].update(tip_eror_rms=dict(b["metrics"]["tip_error_rms"])), "unknown metric"),
        (lambda b: b.update(metrics={}), "metrics: Dictionary should have at least 1 item"),
        (lambda b: b.update(set="sim.duration=1"), "set: Input should be a valid list"),
    ],
)
def test_malformed_baseline_is_a_one_line_error(tmp_path, run_metrics, mutate, words):
    base = baseline_for(run_metrics, tip_error_rms=(1e-6, 0.05))
    mutate(base)
    path = tmp_path / "b.json"
    path.write_text(json.dumps(base))
    with pytest.raises(BaselineError) as exc:
        load_baseline(path)
    assert words in str(exc.value) and "\n" not in str(exc.value)
    assert isinstance(exc.value, RodrunError) and exc.value.exit_code == 2


def test_missing_and_non_json_baseline(tmp_path):
    with pytest.raises(BaselineError, match="not found"):
        load_baseline(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(BaselineError, match="not valid JSON"):
        load_baseline(bad)


def test_overflowing_diverged_run_is_reported_not_raised():
    err = np.zeros((1000, 2))
    err[800:] = 1e200  # squares overflow
    ch = synthetic(err)
    m = compute_metrics(ch, end_for(ch, status="diverged"))
    assert m["tip_error_rms"] is None and "non-finite" in m["reasons"]["tip_error_rms"]
    assert m["settle_time"] is None


# ---------------------------------------------------------------- from the MCAP log
def write_mcap(path, channels, end, spec_yaml=""):
    """Log synthetic channels with the real McapSink (one sample per row)."""
    from rodrun.channels import CHANNELS, RunInfo
    from rodrun.log import McapSink

    Np = channels["/plant"]["theta"].shape[1]
    Nm = channels["/estimate"]["theta"].shape[1]
    info = RunInfo(name="synthetic", seed=0, N_plant=Np, N_model=Nm, L_plant=0.2, L_model=0.2,
                   base=(0.0, 0.0, np.pi / 2), actuators_plant=(Np, 1), actuators_model=(Nm, 1),
                   sensed_nodes_plant=(Np,), sensed_nodes_model=(Nm,), output="tip_position", m=2,
                   dt=1e-4, control_dt=DT, duration=float(channels["/output"]["t"][-1]), method="ros2",
                   spec_yaml=spec_yaml)
    T = channels["/output"]["t"].size
    full = dict(channels)
    full["/sensors"] = {"t": channels["/output"]["t"], "position": np.zeros((T, 2)), "velocity": np.zeros((T, 2))}
    for c in CHANNELS:  # the fields of the other rod kind (spatial z, quat, omega): empty
        full[c] = {**{f: np.zeros((T, 0)) for f in CHANNELS[c]}, **full[c]}
    with McapSink(path) as sink:
        sink.start(info)
        for k in range(T):
            sink.write(float(full["/output"]["t"][k]), {c: {f: full[c][f][k] for f in CHANNELS[c]} for c in CHANNELS})
        sink.finish(end)
        sink.write_metrics(compute_metrics(channels, end))
    return path


def test_metrics_from_mcap_equal_in_memory_exactly(tmp_path):
    from rodrun.log import read_run
    from rodrun.metrics import metrics_from_run

    rng = np.random.default_rng(7)
    T = 600
    err = 1e-3 * np.exp(-np.arange(T) * DT / 0.1)[:, None] * rng.normal(size=(T, 2))
    ch = synthetic(err, u=rng.normal(size=(T, 2)), s=rng.normal(size=(T, 2)), Np=9, Nm=4)
    ch["/estimate"]["x"] = ch["/estimate"]["x"] + rng.normal(size=ch["/estimate"]["x"].shape) * 1e-3
    end = RunEnd("completed", float(ch["/output"]["t"][-1]), 0.0123456789, 6000)
    run = read_run(write_mcap(tmp_path / "run.mcap", ch, end))
    again = metrics_from_run(run)
    assert again == compute_metrics(ch, end)  # exact, not approx
    assert json.loads(metrics_json(again)) == run.metrics  # what was logged at the end of the run
    # window: explicit beats the spec; the spec's metrics.window beats the default
    assert metrics_from_run(run, window=(0.1, 0.2))["window"] == [0.1, 0.2]
    spec = "name: s\nmetrics:\n  window: [0.2, 0.5]\n"
    run2 = read_run(write_mcap(tmp_path / "run2.mcap", ch, end, spec_yaml=spec))
    assert metrics_from_run(run2)["window"] == [0.2, 0.5]
    assert metrics_from_run(run2) == compute_metrics(ch, end, (0.2, 0.5))


# ---------------------------------------------------------------- CLI: metrics, check
@pytest.fixture
def logged(tmp_path):
    """A synthetic run logged with the real McapSink: 1 mm constant error after a decay."""
    T = 800
    t = np.arange(T) * DT
    err = np.zeros((T, 2))
    err[:, 0] = 1e-3 + 9e-3 * np.exp(-t / 0.02)
    ch = synthetic(err, u=np.tile([0.2, -0.1], (T, 1)))
    end = RunEnd("completed", float(t[-1]), 0.25, 8000)
    return write_mcap(tmp_path / "run.mcap", ch, end), compute_metrics(ch, end)


def test_cli_metrics_json_table_and_window(logged):
    path, expected = logged
    res = invoke("metrics", path, "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout) == expected
    res = invoke("metrics", path)
    assert res.exit_code == 0 and "tip_error_rms" in res.stdout and "N m" in res.stdout
    res = invoke("metrics", path, "--json", "--window", "0.1", "inf")
    assert res.exit_code == 0 and json.loads(res.stdout)["window"] == [0.1, None]


def test_cli_check_pass_regress_update(tmp_path, logged):
    path, m = logged
    base = tmp_path / "b.json"
    entries = baseline_for(m, tip_error_rms=(1e-6, 0.02), torque_rms=(1e-6, 0.02), settle_time=(3e-3, 0.0))
    base.write_text(json.dumps(entries))
    res = invoke("check", path, "--baseline", base)
    assert res.exit_code == 0, res.output
    assert "PASS" in res.stdout and "tip_error_rms" in res.stdout
    # tighten the baseline 10 % away from the run: a regression, exit 1
    entries["metrics"]["tip_error_rms"]["value"] = m["tip_error_rms"] * 0.9
    base.write_text(json.dumps(entries))
    res = invoke("check", path, "--baseline", base)
    assert res.exit_code == 1 and "REGRESSION: tip_error_rms" in res.stdout
    # --update rewrites the value from the run, keeps tolerances; then it passes
    res = invoke("check", path, "--baseline", base, "--update")
    assert res.exit_code == 0, res.output
    back = load_baseline(base)
    assert back["metrics"]["tip_error_rms"]["value"] == m["tip_error_rms"]
    assert back["metrics"]["tip_error_rms"]["rel_tol"] == 0.02
    assert invoke("check", path, "--baseline", base).exit_code == 0


def test_cli_bad_inputs_exit_nonzero_with_one_line(tmp_path, logged):
    path, m = logged
    good = tmp_path / "good.json"
    good.write_text(json.dumps(baseline_for(m, tip_error_rms=(1e-6, 0.02))))
    not_mcap = tmp_path / "fake.mcap"
    not_mcap.write_text("hello")
    bad_base = tmp_path / "bad.json"
    bad_base.write_text(json.dumps({"metrics": {"status": {"value": "completed", "why": "x"},
                                                "tip_error_rms": {"abs_tol": 1, "rel_tol": 0, "why": "x"}}}))
    cases = [
        (("metrics", tmp_path / "missing.mcap"), "not found"),
        (("metrics", not_mcap), "not an MCAP file"),
        (("check", tmp_path / "missing.mcap", "--baseline", good), "not found"),
        (("check", not_mcap, "--baseline", good), "not an MCAP file"),
        (("check", path, "--baseline", tmp_path / "nobase.json"), "baseline file not found"),
        (("check", path, "--baseline", bad_base), "metrics.tip_error_rms: value is missing"),
        (("check", path, "--baseline", good, "--set", "sim.dt=1e-4"), "--set applies to a SPEC"),
        (("check", path, "--baseline", good, "--out", tmp_path / "never"), "--out applies to a SPEC"),
        (("plot", not_mcap), "not an MCAP file"),
    ]
    for args, words in cases:
        res = invoke(*args)
        assert res.exit_code == 2, (args, res.output)
        assert words in res.stderr and len(res.stderr.strip().splitlines()) == 1, (args, res.stderr)
        assert "Traceback" not in res.output


# ---------------------------------------------------------------- per-branch baselines
def branched_baseline(values_by_branch, rel=0.01):
    return {"spec": "configs/circle.yaml", "set": [], "branches": {b: "test" for b in values_by_branch},
            "metrics": {"status": {"value": "completed", "why": "exact"},
                        "tip_error_rms": {"values": values_by_branch, "abs_tol": 0.0, "rel_tol": rel, "why": "test"}}}


def test_check_compares_each_branch_with_its_own_values(run_metrics):
    v = run_metrics["tip_error_rms"]  # 1 mm
    base = validate_baseline(branched_baseline({"mid-left": v, "mid-right": 1.2 * v}))
    left = dict(run_metrics, shape_branch="mid-left")
    right = dict(run_metrics, shape_branch="mid-right")
    rep = check(left, base)
    assert rep.passed and rep.branch == "mid-left" and rep.known_branches == ("mid-left", "mid-right")
    assert rep.rows[0].metric == "shape_branch" and rep.rows[0].now == "mid-left"
    assert not check(right, base).passed  # 1 mm is 17 % below the mid-right value
    assert check(dict(right, tip_error_rms=1.2 * v * 1.009), base).passed
    assert not check(dict(left, tip_error_rms=v * 1.011), base).passed  # a 1.1 % change with 1 % tolerance
    # a branch the baseline does not know, or no branch at all: fail, saying so
    rep = check(dict(run_metrics, shape_branch="straight"), base)
    assert not rep.passed and "no values for" in rep.rows[0].note
    rep = check({k: x for k, x in run_metrics.items() if k != "shape_branch"}, base)
    assert not rep.passed and "no shape_branch" in rep.rows[0].note


def test_report_table_names_the_branch(run_metrics):
    from rich.console import Console

    from rodrun.metrics import report_table

    v = run_metrics["tip_error_rms"]
    rep = check(dict(run_metrics, shape_branch="mid-right"), branched_baseline({"mid-left": v, "mid-right": v}))
    console = Console(width=200, record=True)
    console.print(report_table(rep))
    text = console.export_text()
    assert "the run took mid-right" in text and "mid-left | mid-right" in text


def test_update_creates_a_baseline_by_the_documented_rule(tmp_path, run_metrics):
    path = tmp_path / "new.json"
    m = dict(run_metrics, shape_branch="mid-left", mid_offset=0.04)
    data, notes = update_baseline(path, m, spec="configs/circle.yaml", sets=["sim.duration=0.6"], source="run A")
    assert "created" in notes[0]
    back = load_baseline(path)
    assert back == data and back["spec"] == "configs/circle.yaml" and back["set"] == ["sim.duration=0.6"]
    e = back["metrics"]["tip_error_rms"]
    assert e["values"] == {"mid-left": m["tip_error_rms"]} and e["rel_tol"] == 0.01 and e["abs_tol"] == 0.0
    assert back["metrics"]["settle_time"]["rel_tol"] == 0.1
    assert back["metrics"]["steps"] == {"value": m["steps"], "abs_tol": 0, "rel_tol": 0.0, "why": back["metrics"]["steps"]["why"]}
    assert not set(back["metrics"]) & {"torque_peak", "torque_peak_time", "wall_time", "realtime_factor"}
    assert "rule" in back and "rel_tol 0.01" in back["rule"]
    assert check(m, back).passed
    assert not check(dict(m, tip_error_rms=m["tip_error_rms"] * 1.1), back).passed
    # the other branch fails until an update with a run on it adds its values; mid-left's are kept
    other = dict(m, shape_branch="mid-right", tip_error_rms=m["tip_error_rms"] * 1.05)
    assert not check(other, back).passed
    data, notes = update_baseline(path, other, source="run B")
    assert "branch mid-right" in notes[0] and "kept those of mid-left" in notes[0]
    back = load_baseline(path)
    assert back["metrics"]["tip_error_rms"]["values"] == {"mid-left": m["tip_error_rms"],
                                                         "mid-right": other["tip_error_rms"]}
    assert check(other, back).passed and check(m, back).passed
    assert set(back["branches"]) == {"mid-left", "mid-right"}


def test_new_baseline_without_a_branch_uses_plain_values(run_metrics):
    data = new_baseline(dict(run_metrics, shape_branch=None))
    assert "value" in data["metrics"]["tip_error_rms"] and "branches" not in data


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda b: b["metrics"]["tip_error_rms"].update(value=1.0), "not both"),
        (lambda b: b["metrics"]["tip_error_rms"].update(values={}), "values: Dictionary should have at least 1 item"),
        (lambda b: b["metrics"]["tip_error_rms"].update(values={"mid-left": "x"}), "values.mid-left: Input should be a valid number"),
        (lambda b: b.update(branches=["mid-left"]), "branches: Input should be a valid dictionary"),
    ],
)
def test_malformed_branched_baseline(tmp_path, mutate, words):
    base = branched_baseline({"mid-left": 1e-3})
    mutate(base)
    with pytest.raises(BaselineError, match=words):
        validate_baseline(base, "b.json")


def test_metric_docs_cover_every_metric():
    T = 1001
    ch = synthetic(np.tile([0.6e-3, 0.8e-3], (T, 1)))
    m = compute_metrics(ch, end_for(ch))
    documented = [name for name, *_ in METRIC_DOCS]
    assert documented == [k for k in m if k != "reasons"]  # the result is assembled in the table's order
    assert set(NUMERIC_METRICS) <= set(documented)
    for name, unit, window, text in METRIC_DOCS:
        assert len(text) > 20, name


def test_cli_metrics_explain():
    res = invoke("metrics", "--explain")
    assert res.exit_code == 0, res.output
    for name, *_ in METRIC_DOCS:
        assert name in res.stdout
    assert "torque_peak" in res.stdout and "whole run" in res.stdout
    res = invoke("metrics", "--explain", "--json")
    docs = json.loads(res.stdout)
    assert [d["metric"] for d in docs] == [n for n, *_ in METRIC_DOCS]
    from rodrun.metrics import METRICS

    assert [(d["unit"], d["window"], d["reducer"]) for d in docs] == [(m.unit, m.window, m.reducer) for m in METRICS]
    res = invoke("metrics")
    assert res.exit_code == 2 and "--explain" in res.stderr


def test_cli_check_from_metrics_json_and_update_creates(tmp_path, logged):
    path, m = logged
    (tmp_path / "metrics.json").write_text(metrics_json(m))
    new = tmp_path / "new.json"
    res = invoke("check", path, "--baseline", new)
    assert res.exit_code == 2 and "baseline file not found" in res.stderr and "--update" in res.stderr
    res = invoke("check", tmp_path / "metrics.json", "--baseline", new, "--update")
    assert res.exit_code == 0, res.output
    assert "created" in res.stdout
    assert load_baseline(new)["metrics"]["tip_error_rms"]["values"] == {m["shape_branch"]: m["tip_error_rms"]}
    for target in (path, tmp_path / "metrics.json", tmp_path):  # log, metrics.json, run directory
        res = invoke("check", target, "--baseline", new)
        assert res.exit_code == 0, (target, res.output)
        assert f"PASS (branch {m['shape_branch']})" in res.stdout


def test_cli_metrics_allow_truncated(tmp_path, logged):
    path, m = logged
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    res = invoke("metrics", cut, "--json")
    assert res.exit_code == 2 and "--allow-truncated" in res.stderr
    res = invoke("metrics", cut, "--json", "--allow-truncated")
    assert res.exit_code == 0, res.output
    got = json.loads(res.stdout)
    assert got["status"] == "interrupted"


def test_readme_metrics_table_is_the_generated_one():
    """The README's metrics table is explain_markdown() of the one metrics table, character for character."""
    from conftest import ROOT
    from rodrun.metrics import METRICS, explain_markdown

    text = (ROOT / "README.md").read_text(encoding="utf-8")
    begin = text.index("<!-- metrics table: generated from rodrun.metrics.METRICS")
    table = text[text.index("\n", begin) + 1:text.index("<!-- end of the metrics table -->")]
    assert table == explain_markdown()
    assert [line.split("`")[1] for line in table.splitlines()[2:]] == [m.name for m in METRICS]
