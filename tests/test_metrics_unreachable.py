"""unreachable_ticks / unreachable_fraction (issue 20, "count ticks where the requested acceleration was not
reachable") on real closed-loop runs: planar tendons with a tight and a loose T_max, the spatial tendon robot,
torque-limited moments; every number against the independent oracle (tests/metrics_oracle.py), which is told
the allocation's (beta, u_ref) by the test, not by rodrun."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import ROOT
from metrics_oracle import oracle_metrics
from rodrun.log import read_run
from rodrun.metrics import NO_BOUNDS, metric_settings, metrics_from_log
from rodrun.runner import run_sim
from rodrun.spec import load_spec, parse_spec
from test_metrics_streaming import assert_agree


def _planar_tendons(t_max: float, **extra):
    """Two antagonistic full-length tendons (offsets +-1 cm, T_min 0.5 N), sliding mode, a set-point step."""
    return parse_spec({"name": f"tendons_{t_max:g}",
                       "model": {"N": 10, "tendons": [{"offset": 0.01, "limits": [0.5, t_max]},
                                                      {"offset": -0.01, "limits": [0.5, t_max]}]},
                       "controller": {"kind": "task_space", "beta": 0.1},
                       "reference": {"kind": "setpoint", "point": [0.02, 0.26]},
                       "sim": {"duration": 0.3}, "metrics": {"window": [0.0, None]}, **extra})


def _run(spec, tmp_path, allocation, kind="planar"):
    """(metrics.json of the streamed run, the oracle's metrics) after checking the log recompute equals it."""
    outcome = run_sim(spec, out=tmp_path / spec.name)
    mcap = outcome.run_dir / "run.mcap"
    written = json.loads((outcome.run_dir / "metrics.json").read_text())
    assert written == json.loads(json.dumps(metrics_from_log(mcap)))
    run = read_run(mcap)
    window, threshold, hold = metric_settings(spec)
    ref = oracle_metrics(run.channels, run.end, window, settle_threshold=threshold, settle_hold=hold, kind=kind,
                         allocation=allocation)
    assert_agree(written, ref)
    return written, run


def test_a_tight_tension_limit_makes_ticks_unreachable_and_a_loose_one_none(tmp_path):
    """T_max = 5 N: the step asks for more than 5 N of one tendon (u reaches the bound) and the bound costs
    ~20-30 % of the request on most ticks (measured); T_max = 40 N: u stays below 38 N, the lower bound
    (the slack antagonist at T_min) is active on every tick but costs < 1e-6 of the request: none counted."""
    tight, run = _run(_planar_tendons(5.0), tmp_path, (0.1, [0.5, 0.5]))
    assert run.channels["/control"]["u"].max() == 5.0
    assert tight["unreachable_ticks"] > 0.5 * tight["window_samples"]
    assert tight["unreachable_fraction"] == tight["unreachable_ticks"] / tight["window_samples"]
    loose, run = _run(_planar_tendons(40.0), tmp_path, (0.1, [0.5, 0.5]))
    active = run.channels["/control"]["active"]
    assert np.all(np.any(active != 0, axis=1)) and run.channels["/control"]["u"].max() < 40.0
    assert loose["unreachable_ticks"] == 0 and loose["unreachable_fraction"] == 0.0
    # why the comparison is the unbounded damped allocation, not r itself: the two tendons' columns of J are
    # nearly antiparallel (rank ~1 for 2 outputs), so even unbounded |J u - r| is 13-100 % of |r| (measured) on
    # every tick; "misses r by over 1 %" alone would count them all
    c = run.channels["/control"]
    r = c["a"] - c["ydd0"]
    miss = np.linalg.norm(np.einsum("kri,ki->kr", c["J"].reshape(-1, 2, 2), c["u_cmd"]) - r, axis=1)
    assert np.all(miss > 0.1 * np.linalg.norm(r, axis=1))


def test_torque_limited_moments_count_with_the_same_definition(tmp_path):
    """Point moments clipped to controller.torque_limit: u_ref = 0 (the damped pseudo-inverse, eq. 13); a limit
    of 1 N m cuts the start-up request (count > 0), the shipped 5 N m none after the transient."""
    spec = load_spec(ROOT / "configs" / "torque_limited.yaml",
                     ["sim.duration=0.3", "metrics.window=[0.0, null]", "controller.torque_limit=1.0", "name=limit1"])
    tight, _ = _run(spec, tmp_path, (0.1, np.zeros(2)))
    assert tight["unreachable_ticks"] > 0
    spec = load_spec(ROOT / "configs" / "torque_limited.yaml", ["sim.duration=0.3", "metrics.window=[0.1, null]"])
    shipped, _ = _run(spec, tmp_path, (0.1, np.zeros(2)))
    assert shipped["unreachable_ticks"] == 0


def test_the_spatial_tendon_robot_gives_a_count(tmp_path):
    spec = load_spec(ROOT / "configs" / "spatial" / "tdcr_circle.yaml", ["sim.duration=0.05", "metrics.window=[0.0, null]"])
    m, run = _run(spec, tmp_path, (1e-4, np.full(6, 0.5)), kind="spatial")
    assert isinstance(m["unreachable_ticks"], int) and 0 <= m["unreachable_ticks"] <= m["window_samples"]
    assert np.any(run.channels["/control"]["active"] != 0)  # slack tendons at T_min: the bounds do act


@pytest.mark.parametrize("config, sets, why", [
    ("circle.yaml", [], NO_BOUNDS),
    ("spatial/tdcr_circle.yaml", ["controller.kind=open_loop", "controller.torque.kind=constant",
                                  "controller.torque.level=1.0"], "open loop"),
])
def test_runs_without_a_request_or_bounds_are_null_with_the_reason(tmp_path, config, sets, why):
    spec = load_spec(ROOT / "configs" / config, ["sim.duration=0.01", "metrics.window=[0.0, null]", *sets])
    outcome = run_sim(spec, out=tmp_path / "r")
    m = json.loads((outcome.run_dir / "metrics.json").read_text())
    assert m["unreachable_ticks"] is None and m["unreachable_fraction"] is None
    assert m["reasons"]["unreachable_ticks"].startswith(why)
