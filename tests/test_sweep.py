"""rodrun sweep: sweep files -> validated points -> in-process / local pool / Dask -> summary.

The executors are checked against each other (identical summaries apart from the timing
columns) and against an independent `run_sim` of the same point; resume, divergence, raising
points, invalid points and SIGINT through real subprocesses.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from conftest import CIRCLE, ENV, rodrun
from rodrun.log import read_run
from rodrun.runner import run_sim
from rodrun.spec import load_spec
from rodrun.sweep import (
    TIMING_COLUMNS,
    SweepError,
    load_sweep,
    read_summary,
    resume_sweep,
    run_sweep,
    validate_points,
    yaml_value,
)

SHORT = {"sim.duration": 0.05, "metrics.window": [0.01, None]}  # 500 plant steps per point


def write_sweep(tmp_path: Path, body: dict, name: str = "small.yaml") -> Path:
    data = {"base": str(CIRCLE), "set": dict(SHORT), **body}
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def comparable(rows: list[dict]) -> list[dict]:
    """Summary rows without the columns that may differ between executors (timing, paths, hosts)."""
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


# ------------------------------------------------------------- sweep files
@pytest.mark.parametrize("value", [0.1, 1e-05, 5e-05, 1e20, -2.5e-300, 0.0, 3, True, None, "pd", "1.0", "yes",
                                   "null", [0.01, None], {"kind": "pd", "kp": 1600.0}])
def test_yaml_value_reads_back_exactly(value):
    assert yaml.safe_load(yaml_value(value)) == value
    assert type(yaml.safe_load(yaml_value(value))) is type(value)


def test_expansion_order_labels_seeds_and_generators(tmp_path):
    path = write_sweep(tmp_path, {
        "name": "study",
        "grid": {"plant.scale.stiffness": {"logspace": [0.1, 10, 3]}, "controller.outer.kind": ["sliding_mode", "pd"]},
        "zip": {"controller.rate_hz": [1000, 5000], "sensors.rate_hz": [500, 1000]},
        "repeats": 2,
    })
    sw = load_sweep(path)
    assert [a.path for a in sw.axes] == ["plant.scale.stiffness", "controller.outer.kind", "controller.rate_hz",
                                         "sensors.rate_hz"]
    assert sw.axes[0].values == (0.1, 1.0, 10.0)  # geomspace keeps the endpoints exact; 1.0 to rounding
    assert len(sw.points) == 3 * 2 * 2 * 2
    p = sw.points[5]  # stiffness 0.1, kind pd, zip row 0, repeat 1 (repeats innermost)
    assert p.values == {"plant.scale.stiffness": 0.1, "controller.outer.kind": "pd", "controller.rate_hz": 1000,
                        "sensors.rate_hz": 500, "repeat": 1, "seed": 1}  # circle.yaml has seed 0
    assert p.label.startswith("0005-stiffness_0.1-kind_pd-")
    assert len({q.label for q in sw.points}) == len(sw.points)
    specs = validate_points(sw)
    assert specs[5].controller.outer.kind == "pd" and specs[5].seed == 1
    assert specs[5].plant.scale.stiffness == 0.1 and specs[5].controller.rate_hz == 1000
    assert specs[5].name == f"study.{p.label}"
    assert specs[5].sim.duration == 0.05  # the fixed `set`


def test_random_axes_are_reproducible_and_in_range(tmp_path):
    body = {"random": {"n": 50, "seed": 7, "axes": {"plant.scale.density": {"uniform": [0.9, 1.3]},
                                                    "plant.scale.stiffness": {"log_uniform": [0.1, 10]}}}}
    a, b = load_sweep(write_sweep(tmp_path, body, "a.yaml")), load_sweep(write_sweep(tmp_path, body, "b.yaml"))
    da = [p.values["plant.scale.density"] for p in a.points]
    assert da == [p.values["plant.scale.density"] for p in b.points]
    assert len(da) == 50 and all(0.9 <= v < 1.3 for v in da)
    ks = [p.values["plant.scale.stiffness"] for p in a.points]
    assert all(0.1 <= v < 10 for v in ks) and min(ks) < 0.5 and max(ks) > 2  # spread over the decades
    body["random"]["seed"] = 8
    assert [p.values["plant.scale.density"] for p in load_sweep(write_sweep(tmp_path, body, "c.yaml")).points] != da


@pytest.mark.parametrize("body, needle", [
    ({"grid": {"plant.scale.stiffness": []}}, "grid.plant.scale.stiffness: List should have at least 1 item"),
    ({"zip": {"controller.rate_hz": [1000, 2000], "sim.dt": [1.0e-4]}}, "zip: lists must have equal lengths"),
    ({"grid": {"sim.duration": [0.1]}}, "grid.sim.duration: the field is already set by set"),
    ({"grid": {"seed": [1, 2]}, "repeats": 3}, "repeats: repeats set the seed"),
    ({"grids": {}}, "grids: not a sweep key"),
    ({"random": {"n": 3, "axes": {"plant.scale.density": {"gauss": [1, 2]}}}}, "random.axes.plant.scale.density"),
    ({"grid": {"plant.scale.stiffness": {"logspace": [0, 10, 3]}}}, "logspace needs start and stop > 0"),
    ({"base": "missing.yaml"}, "missing.yaml': cannot read: file not found"),
    ({"grid": {"plant.scale.stiffness": {"linspace": [0.5, 1.5, 1000]}, "plant.scale.density": {"linspace": [0.5, 1.5, 1000]}}},
     "1000000 points is over the limit of 100000"),
    ({"random": {"n": 10**9, "axes": {"plant.scale.density": {"uniform": [1, 2]}}}}, "random.n: Input should be less than or equal to 100000 (got 1000000000)"),
])
def test_malformed_sweep_files_name_the_key(tmp_path, body, needle):
    with pytest.raises(SweepError, match=None) as err:
        load_sweep(write_sweep(tmp_path, body))
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_hostile_sweep_files_fail_fast(tmp_path):
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{chr(98 + i)}: &{chr(98 + i)} [*{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}]\n" for i in range(12)))
    with pytest.raises(SweepError, match="sweep .*bomb.yaml"):  # refused by the alias limit, not expanded
        load_sweep(bomb)
    dup = tmp_path / "dup.yaml"
    dup.write_text(f"base: {CIRCLE}\nrepeats: 2\nrepeats: 3\n")
    with pytest.raises(SweepError, match="repeats"):
        load_sweep(dup)


def test_invalid_point_rejects_the_sweep_before_anything_runs(tmp_path):
    path = write_sweep(tmp_path, {"grid": {"plant.scale.stiffness": [1.0, -0.5, 2.0, -1.0]}})
    out = tmp_path / "out"
    proc = rodrun("sweep", path, "--out", out, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "point 1 (plant.scale.stiffness=-0.5)" in lines[0] and "plant.scale.stiffness" in lines[0]
    assert "also invalid: point 3" in lines[0] and "checked 4 of 4 points; nothing was run" in lines[0]
    assert not out.exists() and not (tmp_path / "runs").exists()
    # an axis over a field that does not exist: the same, naming the path
    bad = write_sweep(tmp_path, {"grid": {"plant.scale.stifness": [1.0]}}, "typo.yaml")
    proc = rodrun("sweep", bad, "--out", out, cwd=tmp_path)
    assert proc.returncode == 2 and "point 0" in proc.stderr and "stifness" in proc.stderr
    assert not out.exists()


# --------------------------------------------------------------- executors
@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory):
    """4 points: stiffness x outer-loop kind (a kind switch: the SMC's alpha/k/c are dropped for PD)."""
    d = tmp_path_factory.mktemp("small")
    return write_sweep(d, {"name": "small", "grid": {"plant.scale.stiffness": [0.5, 1.0],
                                                     "controller.outer.kind": ["sliding_mode", "pd"]}})


@pytest.fixture(scope="module")
def serial(small_sweep, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial") / "sweep"
    outcome = run_sweep(load_sweep(small_sweep), out, workers=1)
    return outcome, read_summary(out)


def test_serial_sweep_matches_an_independent_run_of_each_point(serial, tmp_path):
    outcome, rows = serial
    assert outcome.exit_code == 0 and outcome.counts() == {"completed": 4}
    assert [r["controller.outer.kind"] for r in rows] == ["sliding_mode", "pd", "sliding_mode", "pd"]
    assert [r["plant.scale.stiffness"] for r in rows] == [0.5, 0.5, 1.0, 1.0]
    # the same point run on its own (the `rodrun sim --set` path) gives the same metrics
    point = outcome.sweep.points[3]
    alone = run_sim(load_spec(CIRCLE, [f"{k}={yaml_value(v)}" for k, v in SHORT.items()]
                              + ["plant.scale.stiffness=1.0", "controller.outer.kind=pd"]), out=tmp_path / "alone")
    assert rows[3]["tip_error_rms"] == alone.metrics["tip_error_rms"]
    assert rows[3]["torque_rms"] == alone.metrics["torque_rms"]
    assert rows[3]["status"] == "completed" and rows[3]["steps"] == 500
    # the point's own run directory: a normal run (log, resolved spec, metrics)
    run_dir = outcome.out_dir / point.label
    assert json.loads((run_dir / "metrics.json").read_text())["tip_error_rms"] == rows[3]["tip_error_rms"]
    logged = read_run(run_dir / "run.mcap")
    assert logged.end.status == "completed" and logged.info.name == f"small.{point.label}"
    assert load_spec(run_dir / "spec.resolved.yaml").controller.outer.kind == "pd"
    # the CSV says the same as the parquet file
    with open(outcome.out_dir / "summary.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert [float(r["tip_error_rms"]) for r in table] == [r["tip_error_rms"] for r in rows]
    # every metric is a column, the newer ones too (null here: moments without torque limits)
    assert rows[3]["unreachable_ticks"] is None and table[3]["unreachable_ticks"] == ""
    assert (outcome.out_dir / "sweep.yaml").read_text() == Path(outcome.sweep.source).read_text()


@pytest.mark.parametrize("start", ["fork", "forkserver"])
def test_local_pool_gives_the_same_summary(serial, small_sweep, tmp_path, monkeypatch, start):
    import threading

    from rodrun.sweep_executors import pool_context

    if start == "forkserver":  # what a process with other threads (a notebook, a Dask client) uses
        monkeypatch.setattr(threading, "active_count", lambda: 2)
    elif threading.active_count() > 1 or not sys.platform.startswith("linux"):
        pytest.skip("fork is used only by a single-threaded process on Linux")
    assert pool_context()[1] == start
    out = tmp_path / "pool"
    outcome = run_sweep(load_sweep(small_sweep), out, workers=2)
    assert outcome.executor == "2 local processes" and outcome.exit_code == 0
    assert comparable(read_summary(out)) == comparable(serial[1])


def test_dask_cluster_gives_the_same_summary(serial, small_sweep, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(processes=True, n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        outcome = run_sweep(load_sweep(small_sweep), tmp_path / "dask", scheduler=cluster.scheduler_address)
        with distributed.Client(cluster.scheduler_address) as client:
            worker_pids = set(client.run(os.getpid).values())
        # a stop request reaches the points running on the cluster (a distributed.Event): they end
        # "interrupted" with finalized logs, queued ones never start
        # point 0 is short, the others long (20 s simulated, seconds of wall time): point 1 is running when 0 ends
        longer = write_sweep(tmp_path, {"set": {"metrics.window": [0.01, None]},
                                        "grid": {"sim.duration": [0.05, 20.0, 20.1, 20.2, 20.3]}}, "long.yaml")
        seen = []
        stopped = run_sweep(load_sweep(longer), tmp_path / "stopped", scheduler=cluster.scheduler_address,
                            on_result=seen.append, stop=lambda: len(seen) >= 1)
    assert outcome.executor.startswith("dask") and outcome.exit_code == 0
    assert os.getpid() not in worker_pids and len(worker_pids) == 2  # separate processes ran the points
    assert comparable(read_summary(tmp_path / "dask")) == comparable(serial[1])
    assert stopped.exit_code == 130
    rows = read_summary(tmp_path / "stopped")
    assert rows[0]["status"] == "completed" and rows[1]["index"] == 1 and rows[1]["status"] == "interrupted"
    assert len(rows) <= 3 and {r["status"] for r in rows[1:]} == {"interrupted"}
    for r in rows:
        assert read_run(stopped.out_dir / r["point"] / "run.mcap").end.status == r["status"]
    assert {d.name for d in stopped.out_dir.iterdir() if d.is_dir()} == {r["point"] for r in rows}


def test_no_logs_keeps_only_metrics_with_the_same_values(serial, small_sweep, tmp_path):
    outcome = run_sweep(load_sweep(small_sweep), tmp_path / "nolog", workers=1, logs=False)
    for p in outcome.sweep.points:
        d = outcome.out_dir / p.label
        assert sorted(f.name for f in d.iterdir()) == ["metrics.json", "spec.resolved.yaml"]
    assert comparable(read_summary(tmp_path / "nolog")) == comparable(serial[1])


# ------------------------------------------------- results that are not "completed"
def test_diverging_and_raising_points_are_results(tmp_path, monkeypatch):
    # a tiny divergence bound: the transient from the straight start exceeds it within a few ticks
    path = write_sweep(tmp_path, {"grid": {"sim.divergence_bound": [1.0e5, 1.0], "plant.scale.density": [1.0, 1.2]}})
    import rodrun.runner as runner

    original = runner.run_sim

    def flaky(spec, **kwargs):  # the point with density 1.2 and the large bound raises an unexpected error
        if spec.plant.scale.density == 1.2 and spec.sim.divergence_bound == 1.0e5:
            raise RuntimeError("disk on fire")
        return original(spec, **kwargs)

    monkeypatch.setattr(runner, "run_sim", flaky)
    outcome = run_sweep(load_sweep(path), tmp_path / "out", workers=1)
    rows = read_summary(tmp_path / "out")
    assert [r["status"] for r in rows] == ["completed", "error", "diverged", "diverged"]
    assert rows[1]["message"] == "RuntimeError: disk on fire" and rows[1]["tip_error_rms"] is None
    assert "state left the bound |theta_dot| <= 1 rad/s" in rows[2]["message"]
    assert rows[2]["sim_time"] < 0.05
    assert outcome.exit_code == 1  # a point raised
    assert read_run(outcome.out_dir / outcome.sweep.points[2].label / "run.mcap").end.status == "diverged"


def test_resume_runs_only_the_unfinished_points(tmp_path):
    path = write_sweep(tmp_path, {"grid": {"plant.scale.stiffness": [0.8, 0.9, 1.0, 1.1]}})
    out = tmp_path / "out"
    finished = []
    first = run_sweep(load_sweep(path), out, workers=1, on_result=lambda r: finished.append(r["index"]),
                      stop=lambda: len(finished) >= 2)
    assert first.exit_code == 130 and finished == [0, 1]
    assert [r["index"] for r in read_summary(out)] == [0, 1]  # a consistent summary of what finished
    stamps = {i: (out / first.sweep.points[i].label / "metrics.json").stat().st_mtime_ns for i in (0, 1)}
    (out / first.sweep.points[2].label).mkdir()  # a half-made directory of a point that never finished
    with open(out / "results.jsonl", "a") as f:
        f.write('{"index": 2, "point": "00')  # a record cut by a kill mid-write
    (out / first.sweep.points[2].label / "run.mcap").write_bytes(b"junk")
    ran = []
    second = resume_sweep(out, on_result=lambda r: ran.append(r["index"]), workers=1)
    assert ran == [2, 3] and second.skipped == 2 and second.exit_code == 0
    rows = read_summary(out)
    assert [r["index"] for r in rows] == [0, 1, 2, 3] and {r["status"] for r in rows} == {"completed"}
    assert {i: (out / first.sweep.points[i].label / "metrics.json").stat().st_mtime_ns for i in (0, 1)} == stamps
    assert read_run(out / first.sweep.points[2].label / "run.mcap").end.status == "completed"
    again = resume_sweep(out, workers=1)  # nothing left to do (the records after the torn line were read)
    assert again.ran == 0 and again.skipped == 4


def test_resume_refuses_a_changed_base_spec(tmp_path):
    base = tmp_path / "base.yaml"
    base.write_text(CIRCLE.read_text())
    path = write_sweep(tmp_path, {"base": str(base), "grid": {"plant.scale.stiffness": [0.9, 1.0]}})
    out = tmp_path / "out"
    run_sweep(load_sweep(path), out, workers=1)
    base.write_text(CIRCLE.read_text().replace("radius: 0.03", "radius: 0.02"))
    with pytest.raises(SweepError, match="point 0 .* was run from a different spec"):
        resume_sweep(out, workers=1)


def test_out_must_be_new_or_empty_and_resume_needs_a_sweep_dir(tmp_path):
    path = write_sweep(tmp_path, {"grid": {"plant.scale.stiffness": [1.0]}})
    used = tmp_path / "used"
    used.mkdir()
    (used / "x").write_text("x")
    proc = rodrun("sweep", path, "--out", used, cwd=tmp_path)
    assert proc.returncode == 2 and "not empty" in proc.stderr
    proc = rodrun("sweep", "--resume", tmp_path / "nowhere", cwd=tmp_path)
    assert proc.returncode == 2 and "not a sweep directory" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


# ------------------------------------------------------------------ Ctrl-C
@pytest.mark.parametrize("workers", ["1", "2"])
def test_sigint_leaves_a_readable_summary_and_finalized_logs(tmp_path, workers):
    # 20 s simulated per point (seconds of wall time even at the compiled loop's speed): the next point
    # is surely running 1 s after one finished (0.3 s was too short for a worker under load to start one)
    path = write_sweep(tmp_path, {"set": {"sim.duration": 20.0, "metrics.window": [0.01, None]},
                                  "grid": {"plant.scale.stiffness": [0.8, 0.9, 1.0, 1.1, 1.2, 1.3]}})
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "rodrun", "sweep", str(path), "--out", str(out), "-j", workers],
                            cwd=tmp_path, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    journal = out / "results.jsonl"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and not (journal.exists() and journal.read_text().count("\n") >= 1):
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    time.sleep(1.0)  # the next point(s) are running now
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert f"interrupted: rodrun sweep --resume {out}" in stderr and "--resume" not in stdout
    rows = read_summary(out)
    with open(out / "summary.csv", newline="") as f:
        assert [int(r["index"]) for r in csv.DictReader(f)] == [r["index"] for r in rows]
    assert 1 <= len(rows) < 6
    done = [r for r in rows if r["status"] == "completed"]  # with 2 workers point 1 may finish before point 0
    assert done and all(math.isfinite(r["tip_error_rms"]) for r in done), rows
    stopped = [r for r in rows if r["status"] == "interrupted"]
    assert stopped, rows  # the point(s) running at the signal ended cleanly, not lost
    for r in stopped:
        logged = read_run(out / r["point"] / "run.mcap")  # finalized: the strict reader accepts it
        assert logged.end.status == "interrupted" and logged.end.sim_time < 20.0  # stopped before its end
    finished = {r["point"] for r in rows}
    started = {d.name for d in out.iterdir() if d.is_dir() and d.name != "figures"}
    assert started == finished  # no directory of a point that is not in the summary


# ----------------------------------------------------------------- figures
def test_plot_sweep_figures(serial, tmp_path):
    from rodrun.sweep_plot import plot_sweep

    # one numeric axis (stiffness) and a categorical one (kind): lines, one per kind
    paths = plot_sweep(serial[0].out_dir, out=tmp_path / "lines")
    assert [p.name for p in paths] == ["tip_error_rms_lines.png"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # two numeric axes, with diverged cells: a heatmap; SVG by --format through the CLI
    path = write_sweep(tmp_path, {"grid": {"plant.scale.stiffness": [0.5, 1.0], "sim.divergence_bound": [1.0, 1.0e5]}})
    out = tmp_path / "grid"
    run_sweep(load_sweep(path), out, workers=1)
    proc = rodrun("plot", out, "--format", "svg", "--metric", "torque_rms", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()) == out / "figures" / "torque_rms_heatmap.svg"
    assert "<svg" in (out / "figures" / "torque_rms_heatmap.svg").read_text()[:500]
    # random samples: the metric against the sampled field
    path = write_sweep(tmp_path, {"random": {"n": 3, "seed": 1, "axes": {"plant.scale.density": {"uniform": [0.9, 1.3]}}}},
                       "random.yaml")
    run_sweep(load_sweep(path), tmp_path / "random", workers=1)
    assert [p.name for p in plot_sweep(tmp_path / "random", fmt="pdf")] == ["tip_error_rms_scatter.pdf"]
    assert (tmp_path / "random" / "figures" / "tip_error_rms_scatter.pdf").read_bytes()[:5] == b"%PDF-"
    proc = rodrun("plot", out, "--metric", "tip_eror_rms", cwd=tmp_path)
    assert proc.returncode == 2 and "tip_eror_rms" in proc.stderr and "tip_error_rms" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


# ------------------------------------------------------------ perturbations
def test_perturbed_points_move_the_fields_by_ulps(tmp_path):
    import numpy as np

    path = write_sweep(tmp_path, {"grid": {"plant.scale.stiffness": [0.9, 1.5]},
                                  "perturb": {"fields": ["plant.scale.stiffness", "observer.initial.tip_angle"],
                                              "ulps": [-2, 1]}})
    sw = load_sweep(path)
    assert len(sw.points) == 2 * (1 + 2 * 2)
    assert [p.cell for p in sw.points] == [0] * 5 + [5] * 5
    assert [p.nominal for p in sw.points[:5]] == [True, False, False, False, False]
    specs = validate_points(sw)
    # an independent ulp step: numpy's nextafter, applied twice for -2
    down2 = np.nextafter(np.nextafter(1.5, -np.inf), -np.inf)
    assert specs[6].plant.scale.stiffness == down2 and specs[6].observer.initial.tip_angle == 0.3
    assert specs[7].plant.scale.stiffness == np.nextafter(1.5, np.inf)
    # an unswept field of a tagged section (the observer's arc): the base's value moved, the arc kept
    assert specs[9].plant.scale.stiffness == 1.5 and specs[9].observer.initial.shape == "arc"
    assert specs[9].observer.initial.tip_angle == np.nextafter(0.3, np.inf)
    assert specs[5].plant.scale.stiffness == 1.5 and specs[5].observer.initial.tip_angle == 0.3
    assert sw.points[9].values["perturbation"] == "observer.initial.tip_angle+1ulp"
    assert sw.points[9].label == "0009-stiffness_1.5-tip_angle_up1ulp"


@pytest.mark.parametrize("perturb, needle", [
    ({"fields": ["plant.scale.damping"], "ulps": [0]}, "perturb: ulps: 0 is the point itself"),
    ({"fields": ["sim.duration"]}, "sim.duration is fixed by set"),
    ({"fields": ["controller.outer.kind"]}, "controller.outer.kind is not a number field of the base spec"),
    ({"fields": ["plant.scale.nope"]}, "plant.scale.nope is not a number field"),
    ({"fields": ["model.N"]}, "model.N is an integer field"),
    ({"fields": []}, "perturb.fields: Tuple should have at least 1 item"),
    ({"fields": ["plant.scale.damping"], "ulps": [1, 1]}, "ulps: duplicate entries"),
])
def test_malformed_perturbations_name_the_key(tmp_path, perturb, needle):
    with pytest.raises(SweepError) as err:
        load_sweep(write_sweep(tmp_path, {"grid": {"plant.scale.stiffness": [1.0]}, "perturb": perturb}))
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_sensitive_cells_compare_outcome_and_branch():
    from rodrun.sweep_file import Point, Sweep
    from rodrun.sweep_summary import outcome, sensitive_cells
    from rodrun.sweep_file import Perturb

    pts = [Point(i, f"p{i}", {"perturbation": "" if i % 3 == 0 else "x+1ulp"}, (), 3 * (i // 3)) for i in range(9)]
    sw = Sweep("s", Path("s.yaml"), "", Path("b.yaml"), (), [], 1, pts, perturb=Perturb(fields=("x",)))

    def rec(status, err=None, branch=None):
        return {"status": status, "metrics": {"tip_error_rms": err, "shape_branch": branch}}

    results = {0: rec("completed", 2e-4, "mid-left"), 1: rec("completed", 3e-4, "mid-left"),
               2: rec("completed", 9e-4, "mid-left"),  # cell 0: all track on one branch
               3: rec("completed", 2e-4, "mid-left"), 4: rec("completed", 2e-4, "mid-right"),
               5: rec("completed", 2e-4, "mid-left"),  # cell 3: a branch changes
               6: rec("completed", 5e-4, "mid-left"), 7: rec("diverged")}  # cell 6: 8 has not run
    assert sensitive_cells(sw, results) == {0: False, 3: True, 6: None}
    results[8] = rec("completed", 1.2e-3, "mid-left")  # misses the 1 mm band: another outcome
    assert sensitive_cells(sw, results)[6] is True
    assert [outcome(results[i]) for i in (0, 7, 8)] == ["tracks", "diverged", "misses"]
    assert outcome({"status": "completed", "metrics": {"tip_error_rms": None}}) == "completed"


def test_perturbed_sweep_marks_cells_in_summary_report_and_figures(tmp_path):
    from rodrun.sweep_plot import plot_sweep

    path = write_sweep(tmp_path, {"grid": {"plant.scale.stiffness": [0.9, 1.0], "plant.scale.density": [1.0, 1.1]},
                                  "perturb": {"fields": ["observer.initial.tip_angle"], "ulps": [1]}})
    outcome = run_sweep(load_sweep(path), tmp_path / "out", workers=1)
    rows = read_summary(tmp_path / "out")
    assert len(rows) == 8 and outcome.exit_code == 0
    cols = list(rows[0])
    assert cols.index("status") < cols.index("outcome") < cols.index("sensitive") < cols.index("tip_error_rms")
    for nominal, moved in zip(rows[::2], rows[1::2]):
        assert nominal["perturbation"] == "" and moved["perturbation"] == "observer.initial.tip_angle+1ulp"
        changed = (nominal["outcome"], nominal["shape_branch"]) != (moved["outcome"], moved["shape_branch"])
        assert nominal["sensitive"] is moved["sensitive"] is changed
    hits = [r["point"] for r in rows[::2] if r["sensitive"]]
    line = outcome.report()[-1]
    assert line.startswith(f"perturbed (+1 ulp of observer.initial.tip_angle): {len(hits)} of 4 cells change")
    assert all(h in line for h in hits)


def test_sweep_figures_mark_the_sensitive_cells(tmp_path):
    """Synthetic results (no runs): one cell's perturbed copy changes branch; the heatmap hatches
    that cell only, the lines plot rings it, and the perturbed rows are not plotted as points."""
    import json as _json

    from rodrun.sweep_plot import plot_sweep
    from rodrun.sweep_summary import write_summary

    def figure(body, flip):
        sw = load_sweep(write_sweep(tmp_path, {**body, "perturb": {"fields": ["plant.scale.stiffness"], "ulps": [1]}},
                                    f"fig{len(body['grid'])}{flip}.yaml"))
        out = tmp_path / f"fig{len(body['grid'])}{flip}"
        out.mkdir()
        (out / "sweep.json").write_text(_json.dumps(sw.to_json()))
        results = {}
        for p in sw.points:
            branch = "mid-right" if flip and p.cell == 0 and not p.nominal else "mid-left"
            results[p.index] = {"index": p.index, "point": p.label, "values": p.values, "status": "completed",
                                "message": "", "run": p.label, "elapsed": 0.0,
                                "metrics": {"tip_error_rms": 1e-4 * (1 + p.cell), "shape_branch": branch}}
        write_summary(out, sw, results)
        assert [r["sensitive"] for r in read_summary(out)][:2] == [flip, flip]
        return plot_sweep(out, fmt="svg")[0].read_text()

    grid2 = {"grid": {"plant.scale.stiffness": [0.9, 1.0], "plant.scale.density": [1.0, 1.1]}}
    assert "<pattern" in figure(grid2, True) and "<pattern" not in figure(grid2, False)  # hatch = an SVG pattern
    grid1 = {"grid": {"plant.scale.stiffness": [0.9, 1.0, 1.1]}}
    with_ring, without = figure(grid1, True), figure(grid1, False)
    assert with_ring.count("<path") > without.count("<path")  # the ring and its legend entry


# ------------------------------------------------------ hostile input (issue 18)
def invoke(*args):
    """The CLI in this process (typer's CliRunner): the same exit code and stderr, without a process start."""
    from typer.testing import CliRunner

    from rodrun.cli import app

    return CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)


def one_line_exit(proc, code: int = 2) -> str:
    returncode = getattr(proc, "returncode", getattr(proc, "exit_code", None))
    assert returncode == code, (returncode, proc.stderr)
    assert "Traceback" not in proc.stderr and "Warning" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


@pytest.mark.parametrize("body, needle", [
    ({"grid": {"plant.scale.stiffness": {"linspace": [0.5, 1.5, float("nan")]}}}, "linspace[2]"),
    ({"grid": {"plant.scale.stiffness": {"logspace": [0.5, 1.5, float("inf")]}}}, "logspace[2]"),
    ({"grid": {"plant.scale.stiffness": {"linspace": [0.5, float("inf"), 3]}}}, "finite number"),
    ({"grid": {"plant.scale.stiffness": {"linspace": [-1e308, 1e308, 5]}}}, "the values overflow a float"),
    ({"random": {"n": 2, "axes": {"plant.scale.density": {"uniform": [0, float("inf")]}}}}, "finite number"),
    ({"random": {"n": 2, "axes": {"plant.scale.density": {"uniform": [-1e308, 1e308]}}}}, "high - low overflows"),
    ({"random": {"n": 2, "axes": {"plant.scale.density": {"log_uniform": [1, float("inf")]}}}}, "finite number"),
    ({"grid": {"plant.scale.stiffness": [1.0, 0.5, 1.0]}}, "value 1.0 occurs twice"),
    ({"grid": {"plant.scale.stiffness": {"linspace": [1.0, 1.0, 3]}}}, "value 1.0 occurs twice"),
    ({"zip": {"plant.scale.stiffness": [1.0, 1.0, 2.0], "plant.scale.density": [1.0, 1.0, 1.0]}},
     "zip: row [1.0, 1.0] occurs twice"),
    ({"base": "~nosuchuser_rodrun/circle.yaml"}, "base: cannot expand"),
    ({"set": "sim.duration=1"}, "set: expected a mapping {path: value} or a list"),
])
def test_bad_numbers_and_paths_exit_2_in_one_line(tmp_path, body, needle):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a numpy RuntimeWarning would fail here
        line = one_line_exit(invoke("sweep", write_sweep(tmp_path, body), "--out", tmp_path / "out"))
    assert needle in line and "internal error" not in line
    assert not (tmp_path / "out").exists()


def test_base_of_another_kind_is_named_not_not_found(tmp_path):
    loop = tmp_path / "loop.yaml"
    loop.symlink_to(tmp_path / "loop.yaml")
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    for base, needle in [(loop, "base:"), (fifo, "a FIFO"), (tmp_path, "a directory"), ("/dev/zero", "character device")]:
        line = one_line_exit(invoke("sweep", write_sweep(tmp_path, {"base": str(base)})))
        assert needle in line and "not found" not in line, line
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes(f"base: {CIRCLE}\nname: caf\xe9\n".encode("latin-1"))
    assert "not UTF-8" in one_line_exit(invoke("sweep", bad))


def test_first_invalid_point_of_a_huge_sweep_stops_validation(tmp_path):
    # 100,000 points whose first ones are invalid (negative stiffness): refused after 21 checks,
    # not after validating all of them
    path = write_sweep(tmp_path, {"grid": {"plant.scale.stiffness": {"linspace": [-1.0, 1.0, 100000]}}})
    with pytest.raises(SweepError) as err:
        validate_points(load_sweep(path))
    text = str(err.value)
    assert text.startswith(f"sweep {path}: point 0 (plant.scale.stiffness=-1.0): plant.scale.stiffness")
    assert "also invalid: points 1, 2; checked 3 of 100000 points; nothing was run" in text


def test_disk_estimate_is_said_before_the_start(tmp_path):
    from rodrun.runner import estimate_run_bytes

    path = write_sweep(tmp_path, {"grid": {"plant.scale.stiffness": [0.9, 1.0, 1.1]}})
    proc = invoke("sweep", path, "--out", tmp_path / "out", "-j", "1")
    assert proc.exit_code == 0, proc.stderr
    ticks, per_tick = estimate_run_bytes(load_spec(CIRCLE, [f"{k}={yaml_value(v)}" for k, v in SHORT.items()]))
    mib = 3 * ticks * per_tick / 2**20
    assert f"sweep: disk: up to {mib:.3g} MiB of logs for 3 points" in proc.stderr
    assert "ran 3 in " in proc.stdout and " s in-process" in proc.stdout and "on in-process" not in proc.stdout
    logged = sum(f.stat().st_size for f in (tmp_path / "out").glob("*/run.mcap"))
    assert logged <= 3 * ticks * per_tick  # the estimate is an upper bound of what the logs took
    quiet = invoke("sweep", path, "--out", tmp_path / "out2", "-j", "1", "--no-logs")
    assert quiet.exit_code == 0 and "disk" not in quiet.stderr


@pytest.fixture(scope="module")
def finished_sweep(tmp_path_factory):
    d = tmp_path_factory.mktemp("finished")
    path = write_sweep(d, {"grid": {"plant.scale.stiffness": [0.9, 1.0]}})
    run_sweep(load_sweep(path), d / "out", workers=1, logs=False)
    return d / "out"


def _copy_sweep(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst, symlinks=True)
    return dst


@pytest.mark.parametrize("target", ["zero", "fifo", "types", "json_nest"])
def test_resume_reads_the_journal_safely(finished_sweep, tmp_path, target):
    out = _copy_sweep(finished_sweep, tmp_path / "out")
    journal = out / "results.jsonl"
    journal.unlink()
    if target == "zero":
        journal.symlink_to("/dev/zero")
    elif target == "fifo":
        os.mkfifo(journal)
    elif target == "types":
        journal.write_text('{"index": 0, "point": 7, "values": "x", "status": "completed"}\n{"index": 1}\n')
    else:
        journal.write_text("[" * 100000 + "\n" + '{"index": 0}\n')
    line = one_line_exit(invoke("sweep", "--resume", out))
    needle = {"zero": "character device", "fifo": "a FIFO", "types": "line 1: point", "json_nest": "line 1"}[target]
    assert "results.jsonl" in line and needle in line, line


@pytest.mark.parametrize("meta", ['{"base": 5}', '{"base": "/x", "perturb": [1]}', "[1, 2]", "fifo", '{"base": "/x"'])
def test_resume_reads_sweep_json_safely(finished_sweep, tmp_path, meta):
    out = _copy_sweep(finished_sweep, tmp_path / "out")
    (out / "sweep.json").unlink()
    if meta == "fifo":
        os.mkfifo(out / "sweep.json")
    else:
        (out / "sweep.json").write_text(meta)
    line = one_line_exit(invoke("sweep", "--resume", out))
    assert "sweep.json" in line and "internal error" not in line


def test_summary_and_description_are_read_safely_by_plot(finished_sweep, tmp_path):
    out = _copy_sweep(finished_sweep, tmp_path / "out")
    (out / "summary.parquet").unlink()
    os.mkfifo(out / "summary.parquet")
    line = one_line_exit(invoke("plot", out))
    assert "summary.parquet" in line and "FIFO" in line
    (out / "summary.parquet").unlink()
    (out / "summary.parquet").symlink_to("/dev/zero")
    assert "character device" in one_line_exit(invoke("plot", out))


def test_resume_reruns_a_point_whose_resolved_spec_was_deleted(finished_sweep, tmp_path):
    out = _copy_sweep(finished_sweep, tmp_path / "out")
    sw = load_sweep(out / "sweep.yaml", base=CIRCLE)
    (out / sw.points[1].label / "spec.resolved.yaml").unlink()
    ran = []
    again = resume_sweep(out, workers=1, logs=False, on_result=lambda r: ran.append(r["index"]))
    assert ran == [1] and again.exit_code == 0 and again.skipped == 1
    assert (out / sw.points[1].label / "spec.resolved.yaml").is_file()


# ------------------------------------------------------- processes that die
def _children(pid: int) -> list[int]:
    kids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()
            if int(fields[1]) == pid and fields[0] != "Z":
                kids.append(int(entry.name))
    return kids


def _running(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_pool_workers_die_with_a_killed_sweep_and_leave_no_lock(tmp_path):
    import fcntl

    # 20 s simulated per point: seconds of wall time, so both workers are mid-point at the kill
    path = write_sweep(tmp_path, {"set": {"sim.duration": 20.0, "metrics.window": [0.01, None]},
                                  "grid": {"plant.scale.stiffness": [0.8, 0.9, 1.0, 1.1]}})
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "rodrun", "sweep", str(path), "--out", str(out), "-j", "2"],
                            cwd=tmp_path, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(out.glob("*/run.mcap"))) < 2:
        time.sleep(0.05)
    workers = _children(proc.pid)
    assert proc.poll() is None and len(workers) >= 2, (workers, proc.poll())
    proc.kill()
    proc.wait(timeout=10)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(map(_running, workers)):
        time.sleep(0.05)
    assert not any(map(_running, workers)), "orphaned pool workers still run"
    assert "results.jsonl" not in {f.name for f in out.iterdir()} or not (out / "results.jsonl").read_text()
    fd = os.open(out / ".lock", os.O_RDWR)
    try:  # nothing holds the directory's lock any more: --resume may take it
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    finally:
        os.close(fd)
    assert (out / ".lock").read_text().strip() == str(proc.pid)


# -------------------------------------------------------- Dask, the hard way
def test_scheduler_addresses_are_checked_and_completed():
    from rodrun.sweep_executors import scheduler_address

    assert scheduler_address("127.0.0.1") == "tcp://127.0.0.1:8786"  # Dask's default scheme and port
    assert scheduler_address("tcp://[::1]:9000") == "tcp://[::1]:9000"
    for bad in ("tcp://[::1", "tcp://host:0", "tcp://host:70000", "http://host:8786", "a b", "inproc://x"):
        with pytest.raises(SweepError, match="--scheduler"):
            scheduler_address(bad)


def test_a_scheduler_that_is_not_dask_fails_in_one_line(tmp_path):
    import socket
    import threading

    pytest.importorskip("distributed")
    path = write_sweep(tmp_path, {"grid": {"plant.scale.stiffness": [1.0]}})
    servers, held = [], []

    def serve(reply: bytes) -> str:  # a TCP service that accepts and then is silent, or answers nonsense
        srv = socket.create_server(("127.0.0.1", 0))
        servers.append(srv)

        def loop() -> None:
            while True:
                try:
                    conn, _ = srv.accept()
                except OSError:
                    return
                held.append(conn)
                if reply:
                    conn.sendall(reply)

        threading.Thread(target=loop, daemon=True).start()
        return f"tcp://127.0.0.1:{srv.getsockname()[1]}"

    silent = serve(b"")
    foreign = serve(b"\x01" + b"\x00" * 7 + b"\xff" * 8 + b"HTTP/1.1 400 Bad Request\r\n\r\n")  # a 2**64-1 frame length
    procs = {a: subprocess.Popen([sys.executable, "-m", "rodrun", "sweep", str(path), "--scheduler", a,
                                  "--out", str(tmp_path / f"out{i}")], cwd=tmp_path, env=ENV, text=True,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for i, a in enumerate((silent, foreign, "tls://127.0.0.1:1"))}
    try:
        done = {a: (p.wait(timeout=90), p.communicate()[1]) for a, p in procs.items()}
    finally:
        for p in procs.values():
            p.kill()
        for s in servers + held:
            s.close()
    for address, (code, stderr) in done.items():
        lines = stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in stderr and "Exception ignored" not in stderr, stderr
        assert code == (2 if address.startswith("tls") else 1), (address, code, stderr)
        assert address in lines[0]
        assert not (tmp_path / "out0").exists()  # nothing written before the cluster answered
    assert "no answer" in done[silent][1]
    assert "does not speak the Dask protocol" in done[foreign][1] and "out of memory" not in done[foreign][1]
    assert "TLS needs certificates" in done["tls://127.0.0.1:1"][1]


def _dask_process(*args: str, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", *args], cwd=cwd, env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def test_a_lost_scheduler_ends_the_sweep_with_cluster_lost(tmp_path):
    pytest.importorskip("distributed")
    info = tmp_path / "scheduler.json"
    scheduler = _dask_process("distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                              "--no-dashboard", "--scheduler-file", str(info), cwd=tmp_path)
    worker = sweep = None
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (info.exists() and info.read_text().strip().endswith("}")):
            time.sleep(0.1)
        address = json.loads(info.read_text())["address"]
        worker = _dask_process("distributed.cli.dask_worker", address, "--nthreads", "1", "--no-nanny",
                               "--no-dashboard", "--host", "127.0.0.1", cwd=tmp_path)
        path = write_sweep(tmp_path, {"set": {"sim.duration": 20.0, "metrics.window": [0.01, None]},
                                      "grid": {"plant.scale.stiffness": [0.9, 1.0]}})
        out = tmp_path / "out"
        sweep = subprocess.Popen([sys.executable, "-m", "rodrun", "sweep", str(path), "--scheduler", address,
                                  "--out", str(out)], cwd=tmp_path, env=ENV, text=True,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not list(out.glob("*/run.mcap")) and sweep.poll() is None:
            time.sleep(0.05)
        assert sweep.poll() is None, sweep.communicate()
        scheduler.kill()
        code, stderr = sweep.wait(timeout=90), sweep.communicate()[1]
    finally:
        for p in (scheduler, worker, sweep):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    assert code == 1, stderr
    lines = stderr.strip().splitlines()
    assert "cluster lost" in lines[-1] and "Traceback" not in stderr, stderr
    assert (out / "summary.csv").is_file()  # the finished points (none here) are kept


def test_a_point_retried_after_its_worker_died_reclaims_its_directory(tmp_path):
    import threading

    distributed = pytest.importorskip("distributed")
    path = write_sweep(tmp_path, {"set": {"sim.duration": 12.0, "metrics.window": [0.01, None]},
                                  "grid": {"plant.scale.stiffness": [1.0]}})
    out = tmp_path / "out"
    with distributed.LocalCluster(processes=True, n_workers=1, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster.scheduler_address) as client:
        sw = load_sweep(path)
        box = {}
        runner = threading.Thread(target=lambda: box.update(outcome=run_sweep(sw, out, scheduler=cluster.scheduler_address)))
        runner.start()
        log = out / sw.points[0].label / "run.mcap"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not log.exists():
            time.sleep(0.05)
        assert log.exists()
        (pid,) = client.run(os.getpid).values()
        os.kill(pid, signal.SIGKILL)  # the worker dies mid-point; its nanny starts another, Dask retries the task
        runner.join(timeout=180)
    outcome = box["outcome"]
    rows = read_summary(out)
    assert rows[0]["status"] == "completed", rows[0]["message"]
    assert outcome.exit_code == 0 and read_run(log).end.status == "completed"
    assert not list(out.glob(".*.attempt"))  # the attempt's marker is gone with the finished point


def test_a_sweep_file_that_is_not_one_is_named_never_quoted(tmp_path):
    kube = tmp_path / "kubeconfig.yaml"
    kube.write_text("apiVersion: v1\nclusters: []\nusers:\n- name: admin\n  user: {token: AKIAIOSFODNN7EXAMPLEhunter2}\n")
    shadow = tmp_path / "shadow"
    shadow.write_text("root:*:20228:0:99999:7:::\nuser0:$6$salt$hash:20228:0:99999:7:::\n")
    for path in (kube, shadow):
        line = one_line_exit(invoke("sweep", path, "--out", tmp_path / "never"))
        assert str(path) in line and "not a rodrun sweep file" in line
        for leak in ("hunter2", "AKIA", "root:", "user0", "$6$", "apiVersion"):
            assert leak not in line, line
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parents[1] / "configs" / "sweeps").glob("*.yaml")),
                         ids=lambda p: p.name)
def test_shipped_sweep_files_are_valid(path):
    sw = load_sweep(path)
    assert len(validate_points(sw)) == len(sw.points)
    if sw.name == "robustness_edges":  # 13 cells x (the value, 1 ulp down, 1 ulp up)
        assert len(sw.points) == 39 and sw.points[25].values["perturbation"] == "plant.scale.stiffness-1ulp"


def test_perturb_option_on_the_command_line_is_kept_for_resume(tmp_path):
    path = write_sweep(tmp_path, {"grid": {"plant.scale.stiffness": [1.0]}})
    out = tmp_path / "out"
    res = invoke("sweep", path, "--out", out, "-j", "1", "--no-logs", "--perturb", "plant.scale.density")
    assert res.exit_code == 0, res.stderr
    assert "perturbed (-1, +1 ulp of plant.scale.density): " in res.stdout
    rows = read_summary(out)
    assert [r["perturbation"] for r in rows] == ["", "plant.scale.density-1ulp", "plant.scale.density+1ulp"]
    again = resume_sweep(out, workers=1, logs=False)  # the stored sweep keeps its perturbations
    assert again.ran == 0 and again.skipped == 3 and len(again.sweep.points) == 3
    res = invoke("sweep", "--resume", out, "--perturb", "plant.scale.density")
    assert res.exit_code == 2 and "--perturb and --resume" in res.stderr


def test_a_tampered_sweep_json_base_is_named_never_quoted(finished_sweep, tmp_path):
    out = _copy_sweep(finished_sweep, tmp_path / "out")
    kube = tmp_path / "kubeconfig.yaml"
    kube.write_text("apiVersion: v1\nusers:\n- name: admin\n  user: {token: AKIAIOSFODNN7EXAMPLEhunter2}\n")
    meta = json.loads((out / "sweep.json").read_text())
    (out / "sweep.json").write_text(json.dumps({**meta, "base": str(kube)}))
    line = one_line_exit(invoke("sweep", "--resume", out))
    assert str(kube) in line and "not a rodrun spec" in line
    assert "hunter2" not in line and "AKIA" not in line and "apiVersion" not in line
