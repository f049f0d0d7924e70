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

from conftest import CIRCLE, rodrun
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
