"""Regression baselines: `rodrun check SPEC --baseline` passes on the committed configs, catches a
10 % change of the tip RMS (issue 13), and compares a run that lands on the other S-shape branch
with that branch's values, naming it.

Each check runs the spec shortened as the baseline's "set" says (0.6 s), about 3-7 s on one free
core; the tolerances are those of baselines/*.json, derived by benchmarks/baseline_variation.py from
the measured round-off spread (rodrun.metrics.TOLERANCE_RULE). The unchanged circle must pass under
+-8 ulp perturbations of model.base.theta and plant.scale.density (a sample of them here: every one
is checked by the script that derives the baseline) and fail for what a user would call a change.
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
from rodrun.metrics import CONDITIONS, TOLERANCE_RULE, load_baseline, metrics_from_run, tolerance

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
    assert base["rule"] == TOLERANCE_RULE and base["branches"]
    assert set(base["conditions"]) == set(CONDITIONS)  # a run under other conditions is refused
    # tolerances small enough to catch a 10 % change of the tracking and torque metrics
    for metric in ("tip_error_rms", "tip_error_max", "torque_rms", "torque_max", "estimation_error_rms"):
        entry = base["metrics"][metric]
        assert set(entry["values"]) == set(base["branches"])
        for branch, value in entry["values"].items():
            assert tolerance(entry, value, branch) <= 0.05 * abs(value), (metric, branch)
        assert entry["abs_tol"] == 0.0, metric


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


@pytest.mark.parametrize("override, caught", [("controller.outer.k=70", "tip_error_rms"),
                                             ("controller.outer.alpha=30", "tip_error_rms"),
                                             ("plant.scale.stiffness=0.855", "torque_rms")])
def test_what_a_user_calls_a_change_fails(tmp_path, override, caught):
    """k = 70 (Table II: 80), alpha = 30 (40), a 5 % softer plant (stiffness 0.9 -> 0.855) are regressions
    (exit 1) on whichever branch the run takes: each moves a metric by more than 5x its round-off tolerance."""
    res, out = run_check(tmp_path, "circle", "--set", override)
    now = json.loads((out / "metrics.json").read_text())
    entry = load_baseline(ROOT / "baselines" / "circle.json")["metrics"][caught]
    ref = entry["values"][now["shape_branch"]]
    assert abs(now[caught] - ref) > 5 * tolerance(entry, ref, now["shape_branch"])  # the premise: a real change
    assert res.exit_code == 1, res.output
    assert caught in regressed(res)
    assert f"branch {now['shape_branch']}" in res.stdout


@pytest.mark.parametrize("field, k", [("model.base.theta", -8), ("model.base.theta", 5),
                                      ("plant.scale.density", 8), ("plant.scale.density", -3)])
def test_round_off_perturbations_pass(tmp_path, field, k):
    """The unchanged circle with one input moved by k ulp (what another CPU's round-off does to a run) passes
    the committed baseline, on whichever branch it lands."""
    from rodrun.spec import load_spec

    x = load_spec(ROOT / "configs" / "circle.yaml")
    for part in field.split("."):
        x = getattr(x, part)
    x = float(x)
    res, out = run_check(tmp_path, "circle", "--set", f"{field}={ulp(x, k)!r}")
    assert res.exit_code == 0, res.output
    branch = json.loads((out / "metrics.json").read_text())["shape_branch"]
    assert f"PASS (branch {branch})" in res.stdout


@pytest.mark.parametrize("override, field", [("sim.duration=0.5", "sim.duration"), ("model.N=10", "model.N"),
                                             ("plant.N=30", "plant.N"), ("metrics.window=[0.2, null]", "metrics.window"),
                                             ("sim.dt=5e-05", "sim.dt")])
def test_a_run_under_other_conditions_is_not_comparable(tmp_path, override, field):
    """Another duration, N, step or window: exit 2 naming the field, before anything runs (not a regression)."""
    res, out = run_check(tmp_path, "circle", "--set", override)
    assert res.exit_code == 2, res.output
    line = res.stderr.strip()
    assert "\n" not in line and "not comparable" in line and f"{field} is " in line, line
    assert not out.exists()  # refused before the run


def test_a_finished_run_under_other_conditions_is_not_comparable(tmp_path):
    """The same for a run directory, its run.mcap and its metrics.json."""
    from rodrun.runner import run_sim
    from rodrun.spec import load_spec

    run_sim(load_spec(ROOT / "configs" / "circle.yaml", ["sim.duration=0.05"]), out=tmp_path / "r")
    for target in (tmp_path / "r", tmp_path / "r" / "run.mcap", tmp_path / "r" / "metrics.json"):
        res = CliRunner().invoke(app, ["check", str(target), "--baseline", str(ROOT / "baselines" / "circle.json")])
        assert res.exit_code == 2, (target, res.output)
        assert "not comparable" in res.stderr and "sim.duration is 0.05 in the run, 0.6 in the baseline" in res.stderr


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
    assert abs(a - b) > 10 * tolerance(base, a, branch0)


def test_detuned_sliding_mode_fails_the_circle_baseline(tmp_path):
    """k = 10 m/s^2, c = 4 s/m (Table II: 80, 40) tracks ~100x worse: a regression, exit 1."""
    res, out = run_check(tmp_path, "circle", "--set", "controller.outer.k=10", "--set", "controller.outer.c=4")
    assert res.exit_code == 1, res.output
    assert "tip_error_rms" in regressed(res)
    now = json.loads((out / "metrics.json").read_text())
    values = load_baseline(ROOT / "baselines" / "circle.json")["metrics"]["tip_error_rms"]["values"]
    assert now["tip_error_rms"] > 10 * max(values.values())


# ------------------------------------------------------------ the files check reads and writes
@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """A 0.05 s circle run and a baseline made from it by check --update."""
    from rodrun.runner import run_sim
    from rodrun.spec import load_spec

    root = tmp_path_factory.mktemp("check")
    run_sim(load_spec(ROOT / "configs" / "circle.yaml", ["sim.duration=0.05", "metrics.window=[0.0, null]"]),
            out=root / "run")
    res = CliRunner().invoke(app, ["check", str(root / "run"), "--baseline", str(root / "base.json"), "--update"])
    assert res.exit_code == 0, res.output
    return root


def test_update_is_atomic_and_a_write_error_names_the_file(short_run, tmp_path):
    """Issue 18 item 3: `check --update` under `ulimit -f` cut a baseline to invalid JSON, naming no file.
    Now the old baseline stays whole and the one stderr line names it (exit 1)."""
    import resource
    import subprocess
    import sys

    from conftest import ENV

    base = tmp_path / "base.json"
    data = json.loads((short_run / "base.json").read_text())
    for entry in data["metrics"].values():  # other values, so an update has something to write
        if "values" in entry:
            entry["values"] = {b: (None if v is None else 2.0 * v) for b, v in entry["values"].items()}
    text = json.dumps(data, indent=2) + "\n"
    base.write_text(text)
    limit = len(text) // 2
    proc = subprocess.run([sys.executable, "-m", "rodrun", "check", str(short_run / "run" / "metrics.json"),
                           "--baseline", str(base), "--update"], capture_output=True, text=True, timeout=300, env=ENV,
                          preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)))
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"cannot write {base}" in lines[0] and "File too large" in lines[0], lines
    assert base.read_text() == text  # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["base.json"]  # no temporary left behind


@pytest.mark.parametrize("kind", ["fifo", "dev_zero", "deep", "directory"])
def test_baselines_and_metrics_that_are_not_files_or_too_deep_are_exit_2(short_run, tmp_path, kind):
    """Issue 18 items 6 and 10: a FIFO hung `check`, /dev/zero took `compare` to 24 GB, deeply nested JSON
    was an internal error. Now each is one line, exit 2, at once (both as the baseline and as the metrics)."""
    import os

    bad = tmp_path / "bad.json"
    if kind == "fifo":
        os.mkfifo(bad)
    elif kind == "dev_zero":
        bad.symlink_to("/dev/zero")
    elif kind == "deep":
        bad.write_text("[" * 100_000 + "]" * 100_000)
    else:
        bad.mkdir()
    good_metrics, good_base = short_run / "run" / "metrics.json", short_run / "base.json"
    for args in (["check", good_metrics, "--baseline", bad], ["check", bad, "--baseline", good_base],
                 ["compare", good_metrics, bad]):
        if kind == "directory" and args[1] == bad:
            continue  # a directory TARGET is a run directory (its own message)
        res = CliRunner().invoke(app, [str(a) for a in args])
        assert res.exit_code == 2, (args, res.output)
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and str(bad) in lines[0] and "Traceback" not in res.stderr, (args, lines)


# ------------------------------------------------------------------ the spatial tasks (issue 21)
SPATIAL = {"spatial_circle": "configs/spatial/circle.yaml", "tdcr_circle": "configs/spatial/tdcr_circle.yaml"}


@pytest.mark.parametrize("name", SPATIAL)
def test_spatial_baseline_is_of_the_shipped_config_and_passes(tmp_path, name):
    """Baselines of the configs as shipped (no overrides), tolerances by the round-off rule (no S-shape
    branches on these tasks: plain values); an unchanged build passes."""
    base = load_baseline(ROOT / "baselines" / f"{name}.json")
    assert base["spec"] == SPATIAL[name] and base["set"] == [] and base["rule"] == TOLERANCE_RULE
    assert base["conditions"]["model.kind"] == "spatial"
    for metric in ("tip_error_rms", "tip_error_max", "torque_rms", "estimation_error_rms"):
        entry = base["metrics"][metric]
        assert 0 < tolerance(entry, entry["value"], None) <= 0.05 * abs(entry["value"]), metric
    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["check", str(ROOT / SPATIAL[name]), "--baseline",
                                   str(ROOT / "baselines" / f"{name}.json"), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert metrics_from_run(read_run(out / "run.mcap")) == json.loads((out / "metrics.json").read_text())


def test_a_detuned_spatial_loop_fails_its_baseline(tmp_path):
    res = CliRunner().invoke(app, ["check", str(ROOT / SPATIAL["spatial_circle"]), "--baseline",
                                   str(ROOT / "baselines" / "spatial_circle.json"), "--out", str(tmp_path / "r"),
                                   "--set", "controller.outer.k=70"])
    assert res.exit_code == 1, res.output
    assert "tip_error_rms" in regressed(res)
