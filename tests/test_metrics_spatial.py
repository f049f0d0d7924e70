"""Metrics, check, export, runs and compare on runs of spatial rods (issues 19 and 21), and planar logs
written before the rod kind was recorded.

Pure functions against hand-computed cases (rodrun.geometry in 3D, error_parts); the metrics of
synthetic and of real spatial runs against the independent oracle (tests/metrics_oracle.py, which
imports no metric code) and against the plant's tip read straight from /plant; export against the log
read back by the real reader; check against a baseline written from the same run.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from conftest import ROOT, invoke
from metrics_oracle import oracle_metrics
from rodrun.channels import CHANNELS, RunEnd
from rodrun.geometry import interpolate_points, node_distances_sq, points, polyline_lengths
from rodrun.log import read_run
from rodrun.log.series import series_of
from rodrun.metrics import (CONDITIONS, NotComparableError, assert_comparable, compute_metrics, error_parts,
                            input_kind, metric_settings, metrics_from_log, metrics_from_run, units)
from rodrun.runner import run_sim
from rodrun.runs import compare, export_run, list_runs
from rodrun.spec import load_spec, parse_spec
from test_metrics_streaming import assert_agree

SPATIAL_CIRCLE = ROOT / "configs" / "spatial" / "circle.yaml"
SHORT = ["sim.duration=0.05", "metrics.window=[0.01, null]"]
#: a planar run logged by rodrun before RunInfo had kind and n_u, and /plant had z, quat, omega
#: (commit 8c2bcd5: configs/circle.yaml, sim.duration=0.004, metrics.window=[0.0, null], log.every=2)
OLD_PLANAR = ROOT / "tests" / "data" / "planar_before_kind.mcap"


# ---------------------------------------------------------------- geometry in 3D (hand-computed)
def test_points_in_space_interpolate_measure_and_compare():
    # nodes (0,0,0) (1,0,0) (1,2,0) (1,2,2): links of length 1, 2, 2 (not equal: the formula is per node index)
    p = points((np.array([[0.0, 1, 1, 1]]), np.array([[0.0, 0, 2, 2]]), np.array([[0.0, 0, 0, 2]])))
    assert p.shape == (1, 4, 3)
    q = interpolate_points(p, np.array([0.0, 1 / 6, 0.5, 5 / 6, 1.0]))
    np.testing.assert_allclose(q[0], [[0, 0, 0], [0.5, 0, 0], [1, 1, 0], [1, 2, 1], [1, 2, 2]], atol=1e-15)
    assert polyline_lengths(p)[0] == 5.0
    # an estimate with Nm = 2: nodes 1, 2 at fractions 1/2, 1 of p: (1, 1, 0) and (1, 2, 2); put them 3 and 4 off
    e = points((np.array([[0.0, 1, 1]]), np.array([[0.0, 1, 2]]), np.array([[0.0, 3, -2]])))
    assert node_distances_sq(p, e)[0] == pytest.approx((3.0 ** 2 + 4.0 ** 2) / 2, rel=1e-15)
    assert node_distances_sq(p, e[:, :1])[0] == 0.0  # no link: nothing to compare


def test_a_polyline_in_a_plane_of_space_gives_the_planar_numbers_bit_for_bit():
    rng = np.random.default_rng(3)
    x, y = rng.normal(size=(5, 9)), rng.normal(size=(5, 9))
    ex, ey = rng.normal(size=(5, 5)), rng.normal(size=(5, 5))
    flat, space = points((x, y)), points((x, y, np.zeros_like(x)))
    e2, e3 = points((ex, ey)), points((ex, ey, np.zeros_like(ex)))
    assert np.array_equal(polyline_lengths(flat), polyline_lengths(space))
    assert np.array_equal(node_distances_sq(flat, e2), node_distances_sq(space, e3))
    np.testing.assert_array_equal(interpolate_points(space, np.array([0.3]))[..., :2],
                                  interpolate_points(flat, np.array([0.3])))
    with pytest.raises(ValueError, match="2 or 3"):
        points((x,))


@pytest.mark.parametrize("d", [2, 3])
def test_per_row_geometry_does_not_depend_on_how_the_rows_are_split(d):
    """The metric series are reduced chunk by chunk from a log and whole in memory: bit-identical rows."""
    rng = np.random.default_rng(d)
    p, e = rng.normal(size=(2500, 21, d)), rng.normal(size=(2500, 21, d))
    parts = [(0, 1000), (1000, 2000), (2000, 2500), (2500, 2500)]
    for fn in (lambda a, b: node_distances_sq(a, b), lambda a, b: polyline_lengths(a)):
        whole = fn(p, e)
        assert np.array_equal(whole, np.concatenate([fn(p[i:j], e[i:j]) for i, j in parts]))
        assert np.array_equal(whole[:7], [fn(p[i:i + 1], e[i:i + 1])[0] for i in range(7)])


def test_error_parts_decide_position_and_angle_by_the_rod_kind():
    assert error_parts("planar", 2) == (2, None)  # tip_position, node_position
    assert error_parts("planar", 3) == (2, 2)  # tip_pose: x, y, angle
    assert error_parts("spatial", 3) == (3, None)  # x, y, z


def test_units_of_tendon_runs_are_newtons():
    u = units("tensions")
    assert (u["torque_rms"], u["torque_max"], u["torque_peak"], u["torque_rate_rms"]) == ("N", "N", "N", "N/s")
    assert u["torque_peak_time"] == "s" and u["tip_error_rms"] == "m" and units()["torque_rms"] == "N m"
    tendons = parse_spec({"model": {"N": 10, "tendons": [{"offset": 0.01}]},
                          "controller": {"kind": "open_loop", "torque": {"kind": "constant", "level": [1.0]}}})
    assert input_kind(tendons) == "tensions"
    assert input_kind(load_spec(None)) == input_kind(None) == "moments"


# ---------------------------------------------------------------- synthetic spatial channels
def spatial_channels(T=900, Np=6, Nm=3, dt=1e-3, seed=5):
    """A spatial run's channels (the rodrun.channels layout): a rod bent in space, its estimate off by noise,
    a 3D error whose z part is the largest."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * dt
    s = np.linspace(0.0, 0.2, Np + 1)
    wobble = 0.01 * np.sin(2 * np.pi * 3 * t)[:, None]
    px, py, pz = 0.3 * s ** 2 + wobble * s, 0.2 * s ** 2 - wobble * s, np.tile(s, (T, 1)) * 0.99
    se = np.linspace(0.0, 0.2, Nm + 1)
    noise = rng.normal(size=(3, T, Nm + 1)) * 1e-3
    ex, ey, ez = 0.3 * se ** 2 + noise[0], 0.2 * se ** 2 + noise[1], se * 0.99 + noise[2]
    err = np.column_stack([1e-3 * np.exp(-t / 0.1), 2e-4 * np.ones(T), 3e-3 * np.exp(-t / 0.2)])
    u = rng.normal(size=(T, 4))
    z3 = np.zeros((T, 3))
    empty = np.zeros((T, 0))
    return {
        "/plant": {"t": t, "theta": empty, "theta_dot": empty, "x": px, "y": py, "z": pz,
                   "quat": np.tile([1.0, 0, 0, 0], (T, Np)), "omega": np.zeros((T, 3 * Np))},
        "/estimate": {"t": t, "theta": empty, "theta_dot": empty, "x": ex, "y": ey, "z": ez,
                      "quat": np.tile([1.0, 0, 0, 0], (T, Nm)), "omega": np.zeros((T, 3 * Nm))},
        "/output": {"t": t, "y": err, "y_dot": z3, "y_true": err, "error": err},
        "/control": {"t": t, "u": u, "u_cmd": u, "a": z3, "s": rng.normal(size=(T, 3)), "ydd0": z3,
                     "J": np.zeros((T, 12)), "active": np.zeros((T, 4))},
    }


def test_synthetic_spatial_metrics_equal_the_oracle_and_use_z():
    ch = spatial_channels()
    end = RunEnd("completed", float(ch["/output"]["t"][-1]), 0.5, 9000)
    m = compute_metrics(ch, end, kind="spatial")
    assert_agree(m, oracle_metrics(ch, end, kind="spatial"))
    w = ch["/output"]["t"] >= 0.3
    e = ch["/output"]["error"][w]
    assert m["tip_error_max"] == float(np.sqrt(e[:, 0] ** 2 + e[:, 1] ** 2 + e[:, 2] ** 2).max())  # z counted
    assert m["tip_angle_error_rms"] is None and "no angle" in m["reasons"]["tip_angle_error_rms"]
    for name in ("mid_offset", "shape_branch"):
        assert m[name] is None and m["reasons"][name].startswith("planar only")
    assert m["estimation_error_rms"] > 1e-3  # the estimate's z noise is in it
    # the same channels taken as planar are refused, not silently reduced to x, y
    with pytest.raises(ValueError, match="spatial run"):
        series_of(ch)


def test_spatial_baseline_keeps_plain_values_and_planar_baselines_are_not_comparable():
    from rodrun.metrics import check, new_baseline

    ch = spatial_channels()
    end = RunEnd("completed", float(ch["/output"]["t"][-1]), 0.5, 9000)
    m = compute_metrics(ch, end, kind="spatial")
    base = new_baseline(m, conditions={"model.kind": "spatial"})
    assert "value" in base["metrics"]["tip_error_rms"] and "values" not in base["metrics"]["tip_error_rms"]
    assert check(m, base).passed
    changed = {**m, "torque_rms": m["torque_rms"] * 1.05}
    assert [r.metric for r in check(changed, base).failures] == ["torque_rms"]
    assert CONDITIONS[0] == "model.kind"
    old = {"conditions": {"sim.duration": 0.6}, "metrics": base["metrics"]}  # written before model.kind: planar
    with pytest.raises(NotComparableError, match="model.kind is spatial in the run, planar in the baseline"):
        assert_comparable(old, {"model.kind": "spatial", "sim.duration": 0.6}, run="r", source="b")
    assert_comparable(old, {"model.kind": "planar", "sim.duration": 0.6}, run="r", source="b")
    assert_comparable({}, {"model.kind": "spatial"}, run="r", source="b")  # check --update creating one


# ---------------------------------------------------------------- a real spatial run
@pytest.fixture(scope="module")
def spatial_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("spatial_runs")
    outcome = run_sim(load_spec(SPATIAL_CIRCLE, SHORT), out=root / "r")
    return root, outcome


def test_real_spatial_run_metrics_equal_the_oracle_and_the_plant_tip(spatial_run):
    _, outcome = spatial_run
    mcap = outcome.run_dir / "run.mcap"
    run = read_run(mcap)
    assert run.info.kind == "spatial" and run.info.m == 3 and run.info.inputs == 4
    written = json.loads((outcome.run_dir / "metrics.json").read_text())
    recomputed = metrics_from_log(mcap)  # one chunk at a time
    assert written == json.loads(json.dumps(recomputed)) == json.loads(json.dumps(metrics_from_run(run)))
    window, threshold, hold = metric_settings(load_spec(SPATIAL_CIRCLE, SHORT))
    ref = oracle_metrics(run.channels, run.end, window, settle_threshold=threshold, settle_hold=hold, kind="spatial")
    assert_agree(recomputed, ref)
    # independent of /output.error: the plant's tip node (x, y, z) minus the reference r
    ch = run.channels
    tip = np.column_stack([ch["/plant"][c][:, -1] for c in ("x", "y", "z")])
    w = ch["/plant"]["t"] >= window[0]
    d = np.linalg.norm(tip[w] - ch["/reference"]["r"][w], axis=1)
    assert recomputed["tip_error_max"] == pytest.approx(float(d.max()), rel=1e-12)
    assert recomputed["tip_error_rms"] == pytest.approx(float(np.sqrt(np.mean(d ** 2))), rel=1e-12)
    assert recomputed["mid_offset"] is None and recomputed["shape_branch"] is None
    for name in ("tip_error_rms", "torque_rms", "estimation_error_rms", "sliding_rms"):
        assert recomputed[name] is not None and recomputed[name] > 0, name


def test_real_spatial_run_exports_its_3d_columns_exactly(spatial_run, tmp_path):
    _, outcome = spatial_run
    run = read_run(outcome.run_dir / "run.mcap")
    n = len(run.channels["/plant"]["t"])
    csv_path = export_run(outcome.run_dir, "csv", tmp_path / "s.csv")
    pq_path = export_run(outcome.run_dir / "run.mcap", "parquet", tmp_path / "s.parquet")
    with open(csv_path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        values = np.array([[float(x) for x in row] for row in reader])
    table = pq.read_table(pq_path)
    assert table.column_names == header
    Np, Nm = run.info.N_plant, run.info.N_model
    for rod, N in (("plant", Np), ("estimate", Nm)):
        for c in ("x", "y", "z"):
            assert [h for h in header if h.startswith(f"{rod}.{c}.")] == [f"{rod}.{c}.{k}" for k in range(N + 1)]
        assert sum(h.startswith(f"{rod}.quat.") for h in header) == 4 * N
        assert sum(h.startswith(f"{rod}.omega.") for h in header) == 3 * N
        assert not any(h.startswith((f"{rod}.theta.", f"{rod}.theta_dot.")) for h in header)  # empty: no columns
    assert sum(h.startswith("sensors.position.") for h in header) == 3  # tip only, x y z
    assert sum(h.startswith("control.u.") for h in header) == 4
    assert sum(h.startswith("control.J.") for h in header) == 12  # 3 outputs x 4 inputs
    assert values.shape == (n, len(header)) and table.num_rows == n
    for k, name in enumerate(header):
        if name == "t":
            ref = run.channels["/plant"]["t"]
        else:
            ch, fld, i = name.split(".")
            ref = np.asarray(run.channels["/" + ch][fld]).reshape(n, -1)[:, int(i)]
        np.testing.assert_array_equal(values[:, k], ref, err_msg=name)
        np.testing.assert_array_equal(table.column(name).to_numpy(), ref, err_msg=name)


def test_check_a_spatial_run_against_its_own_baseline_a_changed_one_and_a_planar_one(spatial_run, tmp_path):
    _, outcome = spatial_run
    base = tmp_path / "spatial.json"
    res = invoke("check", outcome.run_dir, "--baseline", base, "--update")
    assert res.exit_code == 0, res.output
    data = json.loads(base.read_text())
    assert data["conditions"]["model.kind"] == "spatial"
    assert data["metrics"]["mid_offset"]["value"] is None  # null stays null; plain values, no S-shape branches
    assert "values" not in data["metrics"]["tip_error_rms"] and "branches" not in data
    res = invoke("check", outcome.run_dir / "run.mcap", "--baseline", base)
    assert res.exit_code == 0 and "PASS" in res.stdout, res.output
    data["metrics"]["tip_error_rms"]["value"] *= 1.2
    changed = tmp_path / "changed.json"
    changed.write_text(json.dumps(data))
    res = invoke("check", outcome.run_dir, "--baseline", changed)
    assert res.exit_code == 1 and "REGRESSION: tip_error_rms" in res.stdout, res.output
    res = invoke("check", outcome.run_dir, "--baseline", ROOT / "baselines" / "circle.json")
    assert res.exit_code == 2 and "not comparable" in res.stderr and "model.kind is spatial" in res.stderr, res.output
    assert len(res.stderr.strip().splitlines()) == 1


def test_runs_and_compare_on_a_spatial_run(spatial_run):
    root, outcome = spatial_run
    rows = list_runs(root)
    assert [r.path for r in rows] == [str(outcome.run_dir)]
    changes = rows[0].changes
    # against the spatial defaults: what the spec sets, not every field a planar rod lacks
    assert "model.N=20" in changes and "sim.duration=0.05" in changes and "plant.scale.density=1.1" in changes
    assert "model.kind" not in changes and "model.L=null" not in changes and "model.GJ" not in changes
    result = compare([outcome.run_dir, outcome.run_dir / "run.mcap"])
    assert result["metrics"]["tip_error_rms"]["relative"] == [None, 0.0]
    assert result["metrics"]["mid_offset"]["values"] == [None, None]
    assert result["units"]["torque_rms"] == "N m" and result["units"]["tip_error_rms"] == "m"
    res = invoke("metrics", outcome.run_dir)
    assert res.exit_code == 0 and "planar only" in res.stdout


# ---------------------------------------------------------------- a planar log from before the rod kind
def test_a_planar_log_written_before_the_rod_kind_still_reads(tmp_path):
    run = read_run(OLD_PLANAR)
    assert run.info.kind == "planar" and run.info.n_u is None and run.info.inputs == run.info.m == 2
    assert "z" not in run.channels["/plant"]  # its schema predates the spatial fields
    again = metrics_from_log(OLD_PLANAR)
    logged = run.metrics  # what that version logged: the same numbers, to the last bit (reason texts have moved)
    newer = {"unreachable_ticks", "unreachable_fraction"}  # metrics added since (null: moments without limits)
    assert {k: v for k, v in json.loads(json.dumps(again)).items() if k not in ("reasons", *newer)} == \
        {k: v for k, v in logged.items() if k != "reasons"}
    assert again["reasons"].keys() == logged["reasons"].keys() | newer
    window, threshold, hold = metric_settings(None, (0.0, None))
    ref = oracle_metrics(run.channels, run.end, window, settle_threshold=threshold, settle_hold=hold)
    assert_agree(again, ref, series_of(run.channels)["/derived"]["mid_offset"])
    out = export_run(OLD_PLANAR, "csv", tmp_path / "old.csv")
    header = out.read_text().splitlines()[0].split(",")
    assert "plant.theta.0" in header and not any(".z." in h or ".quat." in h for h in header)
    assert len(header) == 1 + sum(np.asarray(run.channels[c][f]).reshape(len(run.channels[c]["t"]), -1).shape[1]
                                  for c in CHANNELS if c in run.channels for f in CHANNELS[c] if f in run.channels[c])
    res = invoke("check", OLD_PLANAR, "--baseline", ROOT / "baselines" / "circle.json")
    assert res.exit_code == 2 and "sim.duration is 0.004" in res.stderr  # comparable in kind, not in duration


def test_a_spatial_tendon_run_reports_tensions_in_newtons(tmp_path):
    spec = load_spec(ROOT / "configs" / "spatial" / "tdcr_circle.yaml",
                     ["sim.duration=0.02", "metrics.window=[0.0, null]"])
    outcome = run_sim(spec, out=tmp_path / "t")
    run = read_run(outcome.run_dir / "run.mcap")
    assert run.info.kind == "spatial" and run.info.inputs == 6  # two segments of three tendons
    window, threshold, hold = metric_settings(spec)
    assert_agree(metrics_from_log(outcome.run_dir / "run.mcap"),
                 oracle_metrics(run.channels, run.end, window, settle_threshold=threshold, settle_hold=hold,
                                kind="spatial", allocation=(1e-4, np.full(6, 0.5))))  # beta, T_min of the config
    res = invoke("metrics", outcome.run_dir)
    assert res.exit_code == 0
    rows = {line.split("│")[1].strip(): line.split("│")[3].strip() for line in res.stdout.splitlines()
            if line.count("│") >= 4}
    assert (rows["torque_rms"], rows["torque_rate_rms"], rows["tip_error_rms"]) == ("N", "N/s", "m")
    assert compare([outcome.run_dir])["units"]["torque_max"] == "N"


def test_a_derived_baseline_of_spatial_variants_keeps_plain_values():
    from rodrun.metrics import check, derive_baseline

    ch = spatial_channels()
    end = RunEnd("completed", float(ch["/output"]["t"][-1]), 0.5, 9000)
    variants = {}
    for k, scale in enumerate((1.0, 1.0 + 1e-6, 1.0 - 1e-6)):
        scaled = {**ch, "/output": {**ch["/output"], "error": ch["/output"]["error"] * scale}}
        variants[f"v{k}"] = compute_metrics(scaled, end, kind="spatial")
    base = derive_baseline(variants, control_dt=1e-3, conditions={"model.kind": "spatial"})
    entry = base["metrics"]["tip_error_rms"]
    assert "values" not in entry and "branches" not in base
    assert entry["value"] == pytest.approx(variants["v0"]["tip_error_rms"], rel=1e-6)
    assert entry["rel_tol"] == pytest.approx(1e-3)  # the floor: a spread of 1e-6 x 3 is below it
    assert check(variants["v1"], base).passed
    worse = {**variants["v0"], "tip_error_rms": variants["v0"]["tip_error_rms"] * 1.01}
    assert [r.metric for r in check(worse, base).failures] == ["tip_error_rms"]


def test_a_spatial_open_loop_run_without_a_reference(tmp_path):
    """The smallest spatial spec: open loop, zero inputs, no reference; the observer starts on an arc."""
    spec = parse_spec({"name": "ol", "model": {"kind": "spatial", "rhoI": 2e-5, "N": 8}, "sim": {"duration": 0.01},
                       "metrics": {"window": [0.0, None]}})
    outcome = run_sim(spec, out=tmp_path / "ol")
    run = read_run(outcome.run_dir / "run.mcap")
    m = metrics_from_log(outcome.run_dir / "run.mcap")
    window, threshold, hold = metric_settings(spec)
    assert_agree(m, oracle_metrics(run.channels, run.end, window, settle_threshold=threshold, settle_hold=hold,
                                   kind="spatial"))
    assert m["tip_error_rms"] is None and m["reasons"]["tip_error_rms"].startswith("no reference to track")
    assert m["torque_rms"] == 0.0
    # same N: the estimation error is the plain node distance over nodes 1..N, x y z
    P = np.stack([run.channels["/plant"][c] for c in "xyz"], axis=-1)
    E = np.stack([run.channels["/estimate"][c] for c in "xyz"], axis=-1)
    direct = np.sqrt(np.mean(np.sum((P[:, 1:] - E[:, 1:]) ** 2, axis=-1)))
    assert m["estimation_error_rms"] == pytest.approx(direct, rel=1e-12) and direct > 0.01
