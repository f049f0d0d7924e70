"""rodrun runs / compare / export: the runs a user accumulates.

export is checked against the in-memory result of the run (SimResult.channels, which never went
through the MCAP file), compare against relative differences computed by hand.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from conftest import CIRCLE, ENV, rodrun
from rodrun.channels import CHANNELS
from rodrun.runner import run_sim
from rodrun.runs import RunsError, compare, export_run, list_runs
from rodrun.spec import load_spec

SHORT = ["sim.duration=0.02", "metrics.window=[0.0, null]"]


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    a = run_sim(load_spec(CIRCLE, SHORT), runs_root=root)
    b = run_sim(load_spec(CIRCLE, [*SHORT, "controller.beta=0.2"]), runs_root=root)
    return root, a, b


def test_export_csv_and_parquet_hold_every_channel_scalar_exactly(two_runs, tmp_path):
    _, a, _ = two_runs
    memory = a.result.channels  # what the simulator produced, before any file
    expected = ["t"] + [f"{ch.strip('/')}.{f}.{i}" for ch in CHANNELS for f in CHANNELS[ch]
                        for i in range(np.asarray(memory[ch][f]).reshape(len(memory[ch]["t"]), -1).shape[1])]
    assert "plant.theta.0" in expected and "control.J.3" in expected
    csv_path = export_run(a.run_dir, "csv", tmp_path / "a.csv")
    pq_path = export_run(a.run_dir / "run.mcap", "parquet", tmp_path)
    assert pq_path == tmp_path / "run.parquet"
    table = pq.read_table(pq_path)
    assert table.column_names == expected
    with open(csv_path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        values = np.array([[float(x) for x in row] for row in reader])
    assert header == expected
    n = len(memory["/plant"]["t"])
    assert values.shape == (n, len(expected)) and table.num_rows == n == 200  # 0.02 s / 1e-4 s ticks
    for k, name in enumerate(expected):
        if name == "t":
            ref = memory["/plant"]["t"]
        else:
            ch, f, i = name.split(".")
            ref = np.asarray(memory["/" + ch][f]).reshape(n, -1)[:, int(i)]
        np.testing.assert_array_equal(values[:, k], ref, err_msg=name)  # %.17g round-trips float64
        np.testing.assert_array_equal(table.column(name).to_numpy(), ref, err_msg=name)


def test_export_defaults_beside_the_run_and_bad_requests(two_runs, tmp_path):
    _, a, _ = two_runs
    proc = rodrun("export", a.run_dir, "--to", "csv", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()) == a.run_dir / "run.csv" and (a.run_dir / "run.csv").stat().st_size > 0
    proc = rodrun("export", a.run_dir, "--to", "xlsx", cwd=tmp_path)
    assert proc.returncode == 2 and "--to 'xlsx'" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = rodrun("export", empty, cwd=tmp_path)
    assert proc.returncode == 2 and "without run.mcap" in proc.stderr and "Traceback" not in proc.stderr


def test_compare_relative_differences(tmp_path):
    one, two = tmp_path / "one.json", tmp_path / "two.json"
    one.write_text(json.dumps({"status": "completed", "tip_error_rms": 2.0e-3, "torque_rms": 0.5, "steps": 100,
                               "settle_time": None}))
    two.write_text(json.dumps({"status": "diverged", "tip_error_rms": 3.0e-3, "torque_rms": 0.25, "steps": 100,
                               "settle_time": 0.4}))
    result = compare([one, two])
    m = result["metrics"]
    assert m["tip_error_rms"]["values"] == [2.0e-3, 3.0e-3]
    assert m["tip_error_rms"]["relative"][1] == pytest.approx(0.5, rel=1e-12)
    assert m["torque_rms"]["relative"][1] == pytest.approx(-0.5, rel=1e-12)
    assert m["steps"]["relative"] == [None, 0.0]
    assert m["settle_time"]["relative"] == [None, None]  # no reference value
    assert m["status"]["values"] == ["completed", "diverged"]
    proc = rodrun("compare", one, two, "--json", cwd=tmp_path)
    assert proc.returncode == 0 and json.loads(proc.stdout) == json.loads(json.dumps(result))
    proc = rodrun("compare", one, two, cwd=tmp_path)
    assert "+50 %" in proc.stdout and "-50 %" in proc.stdout
    with pytest.raises(RunsError, match="no such run"):
        compare([one, tmp_path / "missing"])


def test_compare_runs_by_directory_and_log(two_runs):
    _, a, b = two_runs
    result = compare([a.run_dir, b.run_dir / "run.mcap"])
    assert result["metrics"]["tip_error_rms"]["values"] == [a.metrics["tip_error_rms"], b.metrics["tip_error_rms"]]
    rel = result["metrics"]["tip_error_rms"]["relative"][1]
    assert rel == pytest.approx((b.metrics["tip_error_rms"] - a.metrics["tip_error_rms"]) / a.metrics["tip_error_rms"])


def test_runs_lists_runs_with_what_differs(two_runs, tmp_path):
    root, a, b = two_runs
    rows = list_runs(root)
    assert [r.path for r in rows] == [str(a.run_dir), str(b.run_dir)]
    assert all(r.name == "circle" and r.status == "completed" for r in rows)
    assert rows[0].tip_error_rms == a.metrics["tip_error_rms"] and rows[1].wall_time == b.metrics["wall_time"]
    assert "controller.beta=0.2" in rows[1].changes and "controller.beta" not in rows[0].changes
    assert "sim.duration=0.02" in rows[0].changes  # differs from the defaults (2 s)
    proc = rodrun("runs", root, "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert [r["path"] for r in json.loads(proc.stdout)] == [str(a.run_dir), str(b.run_dir)]
    proc = rodrun("runs", tmp_path / "nothing-here", cwd=tmp_path)
    assert proc.returncode == 2 and "no such directory" in proc.stderr


def test_a_sweep_point_shows_its_base_differences_and_its_swept_values(tmp_path):
    """Issue 18 item 15: a sweep point listed only its swept values (a default among them) as "what
    differs" and missed its base spec's real differences (density 1.1, damping 0.9, duration)."""
    from rodrun.spec import dump_resolved

    sweep = tmp_path / "sweep"
    point = sweep / "p000"
    point.mkdir(parents=True)
    # a base of circle.yaml (plant density 1.1, damping 0.9) at 0.02 s; swept k = 80, the default
    (point / "spec.resolved.yaml").write_text(dump_resolved(load_spec(CIRCLE, [*SHORT, "controller.outer.k=80.0"])))
    (point / "metrics.json").write_text(json.dumps({"status": "completed", "tip_error_rms": 1e-4}))
    (sweep / "sweep.json").write_text(json.dumps({"points": [{"label": "p000", "values": {"controller.outer.k": 80.0}}]}))
    [row] = list_runs(tmp_path)
    for diff in ("plant.scale.density=1.1", "plant.scale.damping=0.9", "sim.duration=0.02"):
        assert diff in row.changes, row.changes
    assert "controller.outer.k" not in row.changes  # the default value is no difference ...
    assert row.swept == "controller.outer.k=80.0"  # ... but it is what the sweep set
    proc = rodrun("runs", tmp_path, cwd=tmp_path, env={**ENV, "COLUMNS": "300"})
    assert proc.returncode == 0 and "swept: controller.outer.k=80.0" in proc.stdout, proc.stdout


def test_runs_and_compare_never_read_a_fifo_or_a_device(tmp_path):
    """Issue 18 item 6: a FIFO metrics.json hung `runs` and `compare`; /dev/zero took `compare` to 24 GB.
    The listing shows such a run as unfinished; compare refuses it (exit 2, one line), at once."""
    import os

    from rodrun.spec import dump_resolved

    for name, make in (("fifo", lambda p: os.mkfifo(p)), ("zero", lambda p: p.symlink_to("/dev/zero")),
                       ("deep", lambda p: p.write_text("[" * 100_000 + "]" * 100_000))):
        d = tmp_path / "runs" / name
        d.mkdir(parents=True)
        (d / "spec.resolved.yaml").write_text(dump_resolved(load_spec(CIRCLE, SHORT)))
        make(d / "metrics.json")
        (d / "run.mcap").write_bytes(b"")  # so the directory counts as a run
    rows = list_runs(tmp_path / "runs")
    assert [r.status for r in rows] == ["unfinished (no metrics.json)"] * 3
    for name in ("fifo", "zero", "deep"):
        proc = rodrun("compare", tmp_path / "runs" / name / "metrics.json", cwd=tmp_path, timeout=60)
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and "metrics.json" in proc.stderr, proc.stderr
