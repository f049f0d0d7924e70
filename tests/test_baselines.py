"""Regression baselines: `rodrun check SPEC --baseline` passes on the committed configs, catches a
10 % change of the tip RMS (issue 13), and compares a run that lands on the other S-shape branch
with that branch's values, naming it.

Each check runs the spec shortened as the baseline's "set" says (0.6 s), about 3-7 s on one free
core; the tolerances are those of baselines/*.json, derived by benchmarks/baseline_variation.py.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rodrun.cli import app
from rodrun.log import read_run
from rodrun.metrics import load_baseline, metrics_from_run

ROOT = Path(__file__).resolve().parents[1]
BASELINES = ("circle", "line", "circle_pd")


def run_check(tmp_path: Path, name: str, *extra: str, out_name: str = "run"):
    out = tmp_path / out_name
    args = ["check", str(ROOT / "configs" / f"{name}.yaml"), "--baseline", str(ROOT / "baselines" / f"{name}.json"),
            "--out", str(out), *extra]
    return CliRunner().invoke(app, args), out


def regressed(res) -> list[str]:
    """Metric names after 'REGRESSION ...:' in the check output ([] if it passed)."""
    line = next((ln for ln in res.stdout.splitlines() if ln.startswith("REGRESSION")), None)
    return [] if line is None else [m.strip() for m in line.split(":", 1)[1].split(",")]


@pytest.mark.parametrize("name", BASELINES)
def test_baseline_file_is_valid_and_explains_every_tolerance(name):
    base = load_baseline(ROOT / "baselines" / f"{name}.json")
    assert base["spec"] == f"configs/{name}.yaml"
    assert any(s.startswith("sim.duration=") for s in base["set"])
    assert {"status", "tip_error_rms", "torque_rms", "estimation_error_rms"} <= set(base["metrics"])
    assert all(len(e["why"]) > 20 for e in base["metrics"].values())
    assert "rule" in base and base["branches"]
    # tolerances small enough to catch a 10 % change of the tracking and torque metrics
    for metric in ("tip_error_rms", "tip_error_max", "torque_rms", "torque_max", "estimation_error_rms"):
        entry = base["metrics"][metric]
        assert set(entry["values"]) == set(base["branches"])
        assert entry["rel_tol"] <= 0.01 and entry["abs_tol"] == 0.0, metric


@pytest.mark.parametrize("name", BASELINES)
def test_check_passes_on_the_committed_config(tmp_path, name):
    res, out = run_check(tmp_path, name)
    assert res.exit_code == 0, res.output
    written = json.loads((out / "metrics.json").read_text())
    assert f"PASS (branch {written['shape_branch']})" in res.stdout
    assert "the run took " + written["shape_branch"] in res.stdout  # the table says which branch
    # what check used is what the log says: metrics.json == recomputed from the MCAP
    assert metrics_from_run(read_run(out / "run.mcap")) == written


def test_rerun_passes_and_is_identical(tmp_path):
    a, out_a = run_check(tmp_path, "circle", out_name="a")
    b, out_b = run_check(tmp_path, "circle", out_name="b")
    assert a.exit_code == 0 and b.exit_code == 0, (a.output, b.output)
    ma, mb = (json.loads((o / "metrics.json").read_text()) for o in (out_a, out_b))
    for m in (ma, mb):
        m.pop("wall_time"), m.pop("realtime_factor")
    assert ma == mb


@pytest.mark.parametrize("override", ["controller.outer.alpha=30", "controller.outer.k=60"])
def test_a_ten_percent_change_of_the_tip_rms_fails(tmp_path, override):
    """Issue 13: alpha = 30 (Table II: 40) or k = 60 (80) change the tip RMS by >= 10 % on the branch
    the run takes; the old 35 % tolerances let it pass. Now it is a regression, exit 1."""
    res, out = run_check(tmp_path, "circle", "--set", override)
    now = json.loads((out / "metrics.json").read_text())
    base = load_baseline(ROOT / "baselines" / "circle.json")
    ref = base["metrics"]["tip_error_rms"]["values"][now["shape_branch"]]
    assert abs(now["tip_error_rms"] / ref - 1) >= 0.10  # the premise: a real >= 10 % change
    assert res.exit_code == 1, res.output
    assert "tip_error_rms" in regressed(res)
    assert f"branch {now['shape_branch']}" in res.stdout


def ulp(x: float, k: int) -> float:
    for _ in range(abs(k)):
        x = float(np.nextafter(x, math.inf if k > 0 else -math.inf))
    return x


def test_other_branch_passes_with_the_branch_named(tmp_path):
    """A round-off-sized change of the base angle (1-4 ulp, 2.2e-16 .. 8.9e-16 rad) lands the circle
    on either S-shape branch; the first candidate on the branch the committed config does not take
    must pass against that branch's own values, and the table must name it."""
    first, out = run_check(tmp_path, "circle", out_name="base")
    assert first.exit_code == 0, first.output
    branch0 = json.loads((out / "metrics.json").read_text())["shape_branch"]
    known = set(load_baseline(ROOT / "baselines" / "circle.json")["branches"])
    assert known == {"mid-left", "mid-right"} and branch0 in known
    theta = math.pi / 2
    for k in (2, 1, -1, -2, 3, -3, 4, -4):
        res, out = run_check(tmp_path, "circle", "--set", f"model.base.theta={ulp(theta, k)!r}", out_name=f"u{k}")
        branch = json.loads((out / "metrics.json").read_text())["shape_branch"]
        if branch != branch0:
            break
    else:
        pytest.fail(f"no base-angle change of 1-4 ulp left branch {branch0}")
    assert res.exit_code == 0, res.output
    assert f"PASS (branch {branch})" in res.stdout and f"the run took {branch}" in res.stdout
    # ... and that branch differs from the other one by more than the tolerance: the branch matters
    base = load_baseline(ROOT / "baselines" / "circle.json")["metrics"]["torque_max"]
    a, b = (base["values"][x] for x in (branch0, branch))
    assert abs(a - b) > 10 * base["rel_tol"] * abs(a)


def test_detuned_sliding_mode_fails_the_circle_baseline(tmp_path):
    """k = 10 m/s^2, c = 4 s/m (Table II: 80, 40) tracks ~100x worse: a regression, exit 1."""
    res, out = run_check(tmp_path, "circle", "--set", "controller.outer.k=10", "--set", "controller.outer.c=4")
    assert res.exit_code == 1, res.output
    assert "tip_error_rms" in regressed(res)
    now = json.loads((out / "metrics.json").read_text())
    values = load_baseline(ROOT / "baselines" / "circle.json")["metrics"]["tip_error_rms"]["values"]
    assert now["tip_error_rms"] > 10 * max(values.values())
