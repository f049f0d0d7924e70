"""Regression baselines: `rodrun check SPEC --baseline` passes on the committed configs and
catches a real regression (a detuned sliding-mode controller) with exit 1.

Each check runs the spec shortened as the baseline's "set" says (0.6 s), about
10-15 s on one free core; the four runs together stay well under two minutes.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rodrun.cli import app
from rodrun.log import read_run
from rodrun.metrics import load_baseline, metrics_from_run

ROOT = Path(__file__).resolve().parents[1]
BASELINES = ("circle", "line", "circle_pd")


def run_check(tmp_path: Path, name: str, *extra: str):
    out = tmp_path / "run"
    args = ["check", str(ROOT / "configs" / f"{name}.yaml"), "--baseline", str(ROOT / "baselines" / f"{name}.json"),
            "--out", str(out), *extra]
    return CliRunner().invoke(app, args), out


@pytest.mark.parametrize("name", BASELINES)
def test_baseline_file_is_valid_and_explains_every_tolerance(name):
    base = load_baseline(ROOT / "baselines" / f"{name}.json")
    assert base["spec"] == f"configs/{name}.yaml"
    assert any(s.startswith("sim.duration=") for s in base["set"])
    assert {"status", "tip_error_rms", "torque_rms", "estimation_error_rms"} <= set(base["metrics"])
    assert all(len(e["why"]) > 20 for e in base["metrics"].values())


@pytest.mark.parametrize("name", BASELINES)
def test_check_passes_on_the_committed_config(tmp_path, name):
    res, out = run_check(tmp_path, name)
    assert res.exit_code == 0, res.output
    assert "PASS" in res.stdout
    # what check used is what the log says: metrics.json == recomputed from the MCAP
    written = json.loads((out / "metrics.json").read_text())
    assert metrics_from_run(read_run(out / "run.mcap")) == written


def test_detuned_sliding_mode_fails_the_circle_baseline(tmp_path):
    """k = 10 m/s^2, c = 4 s/m (Table II: 80, 40) tracks ~100x worse: a regression, exit 1."""
    res, out = run_check(tmp_path, "circle", "--set", "controller.outer.k=10", "--set", "controller.outer.c=4")
    assert res.exit_code == 1, res.output
    assert "REGRESSION" in res.stdout and "tip_error_rms" in res.stdout.split("REGRESSION", 1)[1]
    now = json.loads((out / "metrics.json").read_text())
    base = load_baseline(ROOT / "baselines" / "circle.json")["metrics"]["tip_error_rms"]["value"]
    assert now["tip_error_rms"] > 10 * base
