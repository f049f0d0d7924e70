"""Fits of spatial rods (rodrun fit on 3D marker data, issue 21) and the spatial robustness sweep.

Synthetic data come from the spatial plant itself: open-loop simulations of a rod with known
constants (EI 0.12, BI 0.004, rhoA 0.9; GJ, BJ, rhoJ derived as the spec derives them) against a model
section that says 0.14 / 0.003 / 0.8, driven by a 1 -> 25 Hz chirp about the tip's d1 and a
25 -> 1 Hz chirp about its d2 (through the first two bending pairs, 2.6 and 16 Hz at N = 6: the
motion leaves every plane). Kept short for the default suite: N = 6, 0.5 s at 1 kHz, model step 1 ms
(recovery is judged against the same model, so the step only has to be the same on both sides).
Independent data paths: `rodrun sim` of a spatial open-loop spec (the stepper's tick, not the fit's
loop), read from its export CSV and its run.mcap.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import yaml

from conftest import ROOT, invoke, one_line
from rodrun import fit as F
from rodrun.errors import DataError, ParameterError
from rodrun.fit import bias as B
from rodrun.profiles import Chirp, Constant, Stack
from rodrun.spatial.spec import MomentActuator, SpatialModel

N = 6
SPEC = SpatialModel(N=N, EI=0.14, BI=0.003, rhoA=0.8, rhoI=2e-5)  # the model's spec section
TRUTH = {"model.EI": 0.12, "model.BI": 0.004, "model.rhoA": 0.9}
THREE = "model.EI,model.BI,model.rhoA"
DT = 1e-3
T = np.round(np.arange(0.0, 0.5 + 1e-12, 1e-3), 12)
CHIRPS = Stack((Chirp(f0=1.0, f1=25.0, duration=0.5, amplitude=[0.02]),
                Chirp(f0=25.0, f1=1.0, duration=0.5, amplitude=[0.015]), Constant(level=[0.0, 0.0])))
TIP = [F.Marker(str(N), node=N)]
NOISE = 1e-4  # m: 0.1 mm per coordinate


def true_section(n: int = N, **kw) -> SpatialModel:
    return SpatialModel(N=n, **{"EI": 0.12, "BI": 0.004, "rhoA": 0.9, "rhoI": 2e-5, **kw})


@pytest.fixture(scope="module")
def clean() -> F.MeasuredData:
    return F.open_loop_data(true_section().rod(), CHIRPS, T, TIP, dt=DT)


def noisy(data: F.MeasuredData, rng: np.random.Generator, sigma: float = NOISE) -> F.MeasuredData:
    return F.MeasuredData(data.source, data.t, data.u, data.markers,
                          data.positions + sigma * rng.standard_normal(data.positions.shape), data.measured)


def fit(data, names=THREE, section=SPEC, discretization=False, **kw) -> F.FitResult:
    rod = section.rod()
    return F.fit_model(rod, data, F.parse_parameters(names, rod, data), dt=DT, discretization=discretization,
                       section=section, **kw)


def truth(names=THREE) -> np.ndarray:
    return np.array([TRUTH[n] for n in names.split(",")])


def test_chirps_sweep_through_two_bending_pairs_in_3d(clean):
    from rodrun.spatial.statics import modal_analysis

    freqs, _ = modal_analysis(true_section().rod())
    assert 1.0 < freqs[0] <= freqs[1] < freqs[2] <= freqs[3] < 25.0  # 2.6 Hz and 16 Hz pairs
    assert np.all(np.ptp(clean.positions[:, 0], axis=0) > 2e-5)  # the tip moves along x, y and z


# ---------------------------------------------------------------- the simulation
def test_open_loop_is_the_spatial_library_integration():
    """On a uniform grid the fit's loop (one integrate_fixed call per data interval, 10 steps each) gives
    the markers of one rodrun.spatial.integrate.integrate_fixed run over the whole span (the same steps,
    the same arithmetic) and its node positions (rodrun.spatial.model.node_positions): to round-off."""
    from rodrun.spatial.integrate import integrate_fixed
    from rodrun.spatial.model import arc_state, node_positions

    rod = SPEC.rod()
    q0, om0 = arc_state(rod, (0.3, 0.8, 0.0), 0.4)
    u = np.array([0.01, -0.02, 0.005, 0.0])
    t = np.round(np.arange(0.0, 0.05 + 1e-12, 1e-3), 12)
    markers = [F.Marker(str(N), node=N), F.Marker("@0.5", fraction=0.5), F.Marker("@0.25", fraction=0.25)]
    model = F.ModelState(rod, np.ones(4), np.zeros(4))
    out, div = F.simulate_markers(model, F.integrator_for(rod, "ros2"), q0, om0, t, np.tile(u, (len(t), 1)),
                                  markers, 1e-4)
    assert div is None and out.shape == (len(t), 3, 3)
    _, qs, _ = integrate_fixed(rod, q0, om0, 1e-3, 0.05, "ros2", u=u, substeps=10)
    nodes = np.array([node_positions(rod, q) for q in qs])  # (T, N+1, 3)
    # @0.25 of N = 6 links: s = 1.5, halfway between nodes 1 and 2
    expected = np.stack([nodes[:, N], nodes[:, N // 2], 0.5 * (nodes[:, 1] + nodes[:, 2])], axis=1)
    # 1e-15 m: the same states (the same compiled steps), positions summed in the same order
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-15)


# ---------------------------------------------------------------- recovery
def test_noise_free_recovery_through_csv_and_the_derived_constants(tmp_path, clean):
    path = F.write_csv(clean, tmp_path / "data.csv")
    assert path.read_text().splitlines()[0] == f"t,u1,u2,u3,u4,x{N},y{N},z{N}"
    data = F.load_data(path)
    np.testing.assert_array_equal(data.positions, clean.positions)  # 17 digits: the file is exact
    res = fit(data)
    assert res.converged, res.message
    # 1e-6 relative as in the plane: zero-residual Gauss-Newton, the FD Jacobian's ~1e-8 and the tolerances
    np.testing.assert_allclose(res.value, truth(), rtol=1e-6)
    assert res.rms_residual < 1e-9 < res.rms_initial
    # the fitted model is the one the spec derives: GJ = EI / 1.3, BJ = BI GJ / EI, rhoJ = 2 rhoI follow
    fitted = F.apply_parameters(SPEC.rod(), res.params, res.value, SPEC).rod
    plant = true_section().rod()
    for name in ("EI1", "EI2", "GJ", "BI", "BJ", "rhoA", "rhoI", "rhoJ", "L"):
        assert getattr(fitted, name) == pytest.approx(getattr(plant, name), rel=1e-6), name


def test_noisy_data_within_three_standard_errors(clean, rng):
    res = fit(noisy(clean, rng))
    assert res.converged, res.message
    err = res.value - truth()
    assert np.all(np.abs(err) <= 3.0 * res.stderr), err / res.stderr
    assert np.all(res.stderr < 0.01 * truth())  # well identified (measured 0.3-0.5 %)
    # sigma from the residual estimates the noise (1503 residuals: ~2 % sampling spread)
    assert res.sigma == pytest.approx(NOISE, rel=0.1)


def _z_scores(seeds, names=THREE) -> np.ndarray:
    clean = F.open_loop_data(true_section().rod(), CHIRPS, T, TIP, dt=DT)
    z = []
    for seed in seeds:
        res = fit(noisy(clean, np.random.default_rng(seed)), names)
        assert res.converged, res.message
        z.append((res.value - truth(names)) / res.stderr)
    return np.array(z)


def _chi2_bounds(n: int, p: float = 1e-3) -> tuple[float, float]:
    from scipy.stats import chi2

    return chi2.ppf(p / 2, n), chi2.ppf(1 - p / 2, n)


def test_standard_errors_are_consistent_over_seeds():
    """8 seeds: per parameter, sum z^2 (z = error / stderr) is chi^2 with 8 degrees of freedom when the
    standard errors are right; the two-sided 99.9 % interval [1.34, 26.1] (a stderr off by a factor of
    2 either way leaves it with high probability)."""
    z = _z_scores(range(100, 108))
    lo, hi = _chi2_bounds(len(z))
    s = np.sum(z * z, axis=0)
    assert np.all((lo <= s) & (s <= hi)), (s, lo, hi)


@pytest.mark.slow
def test_standard_errors_are_calibrated_over_20_seeds():
    z = _z_scores(range(200, 220))
    lo, hi = _chi2_bounds(len(z))
    s = np.sum(z * z, axis=0)
    assert np.all((lo <= s) & (s <= hi)), (s, lo, hi)
    assert np.all(np.abs(np.mean(z, axis=0)) <= 3.3 / np.sqrt(len(z)))  # no bias beyond 3.3 sigma of the mean


def test_bending_pair_and_marker_frame_offset(tmp_path):
    """An anisotropic plant (EI 0.10 about d1, 0.15 about d2) measured in a frame shifted by (2, -1, 3) mm:
    model.EI1, model.EI2 and markers.offset.x|y|z recover it from noise-free data; fitted.yaml has the pair."""
    plant = true_section(EI=(0.10, 0.15)).rod()
    shift = np.array([0.002, -0.001, 0.003])
    data = F.open_loop_data(plant, CHIRPS, T, TIP, dt=DT)
    data = F.MeasuredData(data.source, data.t, data.u, data.markers, data.positions + shift, data.measured)
    spec = SpatialModel(N=N, EI=(0.12, 0.13), BI=0.004, rhoA=0.9, rhoI=2e-5)
    names = "model.EI1,model.EI2,markers.offset.x,markers.offset.y,markers.offset.z"
    res = fit(data, names, section=spec)
    assert res.converged, res.message
    np.testing.assert_allclose(res.value[:2], [0.10, 0.15], rtol=1e-6)
    np.testing.assert_allclose(res.value[2:], shift, rtol=0, atol=1e-9)
    raw = {"name": "pair", "model": {"kind": "spatial", "N": N, "EI": [0.12, 0.13], "BI": 0.004, "rhoA": 0.9,
                                     "rhoI": 2e-5}}
    out = F.fitted_spec_data(raw, res.params, res.value, spec.rod())
    assert out["model"]["EI"] == pytest.approx([0.10, 0.15], rel=1e-6) and "EI1" not in out["model"]
    with pytest.raises(ParameterError, match=r"model.EI: the model's bending stiffness is a pair .* model.EI1"):
        F.parse_parameters("model.EI", spec.rod(), data)
    with pytest.raises(ParameterError, match="overlap"):
        F.parse_parameters("model.EI,model.EI2", SPEC.rod(), data)


def test_torsional_stiffness_from_a_follower_twist():
    """GJ shows in tip positions once the rod is bent: a constant d1 moment bends it, a chirp about d3
    (through the first torsion mode, ~40 Hz) twists it, and the follower bending moment turns with the
    twist. Noise-free: GJ recovered to 1e-6; with noise within 3 stderr."""
    acts = (MomentActuator(at="tip", axes=("d1", "d2", "d3")),)
    spec = SpatialModel(N=N, EI=0.14, BI=0.003, rhoA=0.8, rhoI=2e-5, GJ=0.1, actuators=acts)
    plant = spec.model_copy(update={"GJ": 0.08}).rod()
    prof = Stack((Constant(level=[0.04]), Constant(level=[0.0]),
                  Chirp(f0=1.0, f1=60.0, duration=0.5, amplitude=[0.03])))
    data = F.open_loop_data(plant, prof, T, TIP, dt=DT)
    res = fit(data, "model.GJ,model.EI", section=spec)
    assert res.converged, res.message
    np.testing.assert_allclose(res.value, [0.08, 0.14], rtol=1e-6)
    res = fit(noisy(data, np.random.default_rng(5)), "model.GJ,model.EI", section=spec)
    assert res.converged and np.all(np.abs(res.value - [0.08, 0.14]) <= 3 * res.stderr), res.value
    assert res.stderr[0] < 0.05 * 0.08


# ---------------------------------------------------------------- discretization bias
@pytest.fixture(scope="module")
def fine_fit():
    plant = true_section(3 * N).rod()  # a finer plant: the N = 6 model's values are effective ones
    data = F.open_loop_data(plant, CHIRPS, T, [F.Marker("@1.0", fraction=1.0)], dt=DT, noise=NOISE,
                            rng=np.random.default_rng(3))
    return data, fit(data, discretization=True)


def test_discretization_bias_refits_at_2N(fine_fit):
    """As in the plane: the N = 6 fit of an N = 18 plant is off by far more than its stderr, and the
    bias estimate (re-fit at 2N = 12) explains the offset: bias (1 - 6/18), measured 0.94-1.07 of it."""
    _, res = fine_fit
    assert res.converged, res.message
    offset = res.value - truth()
    assert np.all(np.abs(offset) > 10 * res.stderr)
    disc = res.discretization
    assert disc is not None and disc.converged and (disc.model_N, disc.finer_N) == (6, 12)
    expected = disc.bias * (1 - N / (3 * N))
    assert np.all(np.abs(offset - expected) <= 0.1 * np.abs(expected) + 3 * res.stderr), (offset, expected)
    assert len([w for w in res.warnings if "discretization bias" in w]) == 3
    assert res.as_dict()["discretization"]["finer_N"] == 12


def test_chord_equals_a_full_refit_at_2N(fine_fit):
    data, res = fine_fit
    rod = SPEC.rod()
    fine = B.finer_rod(rod)  # follower moments on link a -> 2a, the same body axes
    assert fine.N == 12 and [(a, ax) for a, ax in fine.actuators] == [(2 * a, ax) for a, ax in rod.actuators]
    full = F.fit_model(fine, data, F.parse_parameters(THREE, fine, data), dt=DT, discretization=False, section=SPEC)
    np.testing.assert_allclose(res.discretization.shift, full.value - res.value,
                               rtol=0.01, atol=0.1 * float(np.max(full.stderr)))


def test_finer_initial_repeats_quaternions_and_rates():
    from rodrun.spatial.model import arc_state, node_positions

    rod = SPEC.rod()
    q, om = arc_state(rod, (0.0, 1.0, 0.0), 0.5)
    init = F.InitialState("explicit", quat=tuple(q.ravel()), omega=tuple(np.arange(3.0 * N)))
    fine = B.finer_initial(init)
    frod = B.finer_rod(rod)
    qf, omf = fine.state(F.ModelState(frod, np.ones(4), np.zeros(4)), np.zeros(4))
    assert qf.shape == (2 * N, 4) and np.array_equal(omf[::2], omf[1::2])
    np.testing.assert_allclose(node_positions(frod, qf)[::2], node_positions(rod, q), rtol=0, atol=1e-15)


# ---------------------------------------------------------------- the command on real spatial runs
PLANT_YAML = """\
name: sp_chirp
model: {kind: spatial, N: 6, EI: 0.12, BI: 0.004, rhoA: 0.9, rhoI: 2.0e-5}
observer: {sensed_nodes: [tip]}
controller:
  kind: open_loop
  torque:
    - {kind: chirp, f0: 1.0, f1: 25.0, duration: 0.3, amplitude: [0.02]}
    - {kind: chirp, f0: 25.0, f1: 1.0, duration: 0.3, amplitude: [0.015]}
    - {kind: constant, level: [0.0, 0.0]}
sim: {duration: 0.3, dt: 1.0e-4}
"""


@pytest.fixture(scope="module")
def spatial_run(tmp_path_factory):
    """`rodrun sim` of a spatial open-loop chirp (the stepper's tick), its export, and the model's spec."""
    d = tmp_path_factory.mktemp("spatial_run")
    (d / "plant.yaml").write_text(PLANT_YAML)
    (d / "model.yaml").write_text(PLANT_YAML.replace("EI: 0.12, BI: 0.004, rhoA: 0.9", "EI: 0.14, BI: 0.003, "
                                                     "rhoA: 0.8").replace("sp_chirp", "sp_model"))
    assert invoke("sim", d / "plant.yaml", "--out", d / "run", "-q").exit_code == 0
    assert invoke("export", d / "run", "-o", d / "run.csv").exit_code == 0
    return d


@pytest.mark.parametrize("source", ["run.csv", "run/run.mcap"])
def test_cli_fits_a_spatial_run(spatial_run, source, tmp_path):
    """From the export (plant.x|y|z.<k> of all 7 nodes, control.u.<i>) and from the run log (the tip's
    /sensors position): the plant's constants to 1e-6, fit.json as CLARIFICATIONS says, and fitted.yaml's
    model is the fitted one (GJ, BJ, rhoJ derived from the fitted values)."""
    d = spatial_run
    out = tmp_path / "fit"
    r = invoke("fit", d / "model.yaml", d / source, "--params", THREE, "--out", out)
    assert r.exit_code == 0, r.output
    report = json.loads((out / "fit.json").read_text())
    for key in ("parameters", "correlation", "rms_residual", "samples", "iterations", "wall_time"):
        assert key in report
    got = np.array([report["parameters"][n]["value"] for n in THREE.split(",")])
    np.testing.assert_allclose(got, truth(), rtol=1e-6)
    assert report["discretization"]["finer_N"] == 12
    assert len(report["data"]["markers"]) == (7 if source == "run.csv" else 1)
    # every tick of the export; the log's repeated sensor rows count once (the tip still at rest at t = 1e-4:
    # the chirp starts at sin(0) = 0)
    assert report["samples"] == (3000 if source == "run.csv" else 2999)
    from rodrun.spec import load_spec

    fitted = load_spec(out / "fitted.yaml").resolved.model
    plant = load_spec(d / "plant.yaml").resolved.model
    for name in ("EI1", "EI2", "GJ", "BI", "BJ", "rhoA", "rhoJ"):
        assert getattr(fitted, name) == pytest.approx(getattr(plant, name), rel=1e-6), name


@pytest.mark.parametrize("spec, params, needle", [
    ("model.yaml", "model.base.theta", "model.base.theta is a planar rod's parameter; this spec's rod is spatial"),
    ("model.yaml", "model.gravity.x", "model.gravity.x is a planar rod's parameter"),
    ("planar.yaml", "model.GJ", "model.GJ is a spatial rod's parameter; this spec's rod is planar"),
    ("planar.yaml", "markers.offset.z", "markers.offset.z is a spatial rod's parameter"),
    ("model.yaml", "model.EI,model.EI1", "overlap"),
])
def test_parameters_of_the_other_rod_kind_exit_2_one_line(spatial_run, tmp_path, spec, params, needle):
    d = spatial_run
    (d / "planar.yaml").write_text("name: pl\nmodel: {N: 6, actuators: [6, 3]}\n")
    data = d / "run.csv"
    if spec == "planar.yaml":  # planar data, so that the parameter is what is refused
        data = tmp_path / "planar.csv"
        data.write_text("t,u1,u2,x6,y6\n0,0,0,0,0.275\n0.001,0,0,0,0.275\n0.002,0,0,0,0.275\n")
    r = invoke("fit", d / spec, data, "--params", params, "--out", tmp_path / "fit")
    assert r.exit_code == 2
    one_line(r.stderr, params.split(",")[-1], needle)
    assert not (tmp_path / "fit").exists()


def test_data_of_the_wrong_dimension_exit_2(spatial_run, tmp_path):
    d = spatial_run
    flat = tmp_path / "flat.csv"
    flat.write_text("t,u1,u2,u3,u4,x6,y6\n0,0,0,0,0,0,0\n0.001,0,0,0,0,0,0\n")
    r = invoke("fit", d / "model.yaml", flat, "--params", "model.EI", "--out", tmp_path / "a")
    assert r.exit_code == 2
    one_line(r.stderr, "spatial rod", "x6,y6,z6")
    partial = tmp_path / "partial.csv"
    partial.write_text("t,u1,u2,u3,u4,x6,y6,z6,x3,y3\n0,0,0,0,0,0,0,0.275,0,0\n0.001,0,0,0,0,0,0,0.275,0,0\n")
    r = invoke("fit", d / "model.yaml", partial, "--params", "model.EI", "--out", tmp_path / "b")
    assert r.exit_code == 2
    one_line(r.stderr, "missing column z3", "column z6 makes the markers 3D")
    (d / "planar.yaml").write_text("name: pl\nmodel: {N: 6, actuators: [6, 3]}\n")
    three = tmp_path / "three.csv"
    three.write_text("t,u1,u2,x6,y6,z6\n0,0,0,0,0.275,0\n0.001,0,0,0,0.275,0\n")
    r = invoke("fit", d / "planar.yaml", three, "--params", "model.EI", "--out", tmp_path / "c")
    assert r.exit_code == 2
    one_line(r.stderr, "z columns are a spatial rod's markers")
    r = invoke("fit", d / "model.yaml", d / "run.csv", "--params", "model.EI", "--static", "--out", tmp_path / "e")
    assert r.exit_code == 2
    one_line(r.stderr, "column t", "static data have no time column")  # --static takes spatial rods too
    two = tmp_path / "two.csv"
    two.write_text("t,u1,u2,x6,y6,z6\n0,0,0,0,0,0.275\n0.001,0,0,0,0,0.275\n")
    with pytest.raises(DataError, match=r"2 torque column\(s\) .* 4 actuator\(s\) \(inputs in the order of "
                                        r"model.actuators, link 6 d1, link 6 d2, link 3 d1, link 3 d2\)"):
        F.check_data(F.load_data(two), SPEC.rod())


# ---------------------------------------------------------------- the spatial robustness sweep
@pytest.fixture(scope="module")
def small_spatial_sweep(tmp_path_factory):
    """configs/sweeps/spatial_robustness.yaml at 2 x 2 points and 0.1 s, in-process and on two local processes."""
    from rodrun.sweep import load_sweep, run_sweep

    d = tmp_path_factory.mktemp("spatial_sweep")
    full = yaml.safe_load((ROOT / "configs" / "sweeps" / "spatial_robustness.yaml").read_text())
    assert full["base"] == "../spatial/circle.yaml" and len(full["grid"]) == 2
    small = {**full, "base": str(ROOT / "configs" / "spatial" / "circle.yaml"),
             "set": {"sim.duration": 0.1, "metrics.window": [0.05, 0.1]},
             "grid": {"plant.scale.stiffness": [0.9, 1.0], "plant.scale.density": [1.0, 1.1]}}
    path = d / "small.yaml"
    path.write_text(yaml.safe_dump(small, sort_keys=False))
    serial = run_sweep(load_sweep(path), d / "serial", workers=1)
    pool = run_sweep(load_sweep(path), d / "pool", workers=2)
    return serial, pool


def test_spatial_robustness_sweep_small_version(small_spatial_sweep):
    """A row per point, in grid order; the local pool's summary is the in-process one; each row's metrics
    are its point's run's (metrics.json of a spatial run)."""
    from rodrun.sweep import TIMING_COLUMNS, read_summary

    serial, pool = small_spatial_sweep
    assert serial.exit_code == 0 and pool.exit_code == 0 and pool.executor == "2 local processes"
    rows = read_summary(serial.out_dir)
    assert len(rows) == 4 and [(r["plant.scale.stiffness"], r["plant.scale.density"]) for r in rows] == \
        [(0.9, 1.0), (0.9, 1.1), (1.0, 1.0), (1.0, 1.1)]
    drop = lambda rs: [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rs]  # noqa: E731
    assert drop(read_summary(pool.out_dir)) == drop(rows)
    for point, row in zip(serial.sweep.points, rows):
        assert row["status"] == "completed" and 0 < row["tip_error_rms"] <= row["tip_error_max"] < 0.01
        metrics = json.loads((serial.out_dir / point.label / "metrics.json").read_text())
        assert row["tip_error_rms"] == metrics["tip_error_rms"] and row["torque_rms"] == metrics["torque_rms"]
    with open(serial.out_dir / "summary.csv", newline="") as f:
        assert len(list(csv.DictReader(f))) == 4


def test_spatial_sweep_tip_metrics_are_3d(small_spatial_sweep):
    """The summary's tip metrics of a spatial run are the RMS and max of the Euclidean norm of the logged
    x, y, z error (/output error = y_true - r) over the window."""
    from rodrun.log import read_run
    from rodrun.sweep import read_summary

    serial, _ = small_spatial_sweep
    for point, row in zip(serial.sweep.points, read_summary(serial.out_dir)):
        run = read_run(serial.out_dir / point.label / "run.mcap")
        assert run.info.kind == "spatial"
        out = run.channels["/output"]
        t, err = np.asarray(out["t"]), np.asarray(out["error"])
        assert err.shape[1] == 3
        norm = np.linalg.norm(err[(t >= 0.05 - 1e-12) & (t <= 0.1 + 1e-12)], axis=1)
        assert row["tip_error_rms"] == pytest.approx(float(np.sqrt(np.mean(norm ** 2))), rel=1e-9)
        assert row["tip_error_max"] == pytest.approx(float(norm.max()), rel=1e-9)


def test_initial_state_from_data_on_a_spatial_rod():
    """A robot held still under the first torque row before the record starts: --initial from-data (the
    spatial statics' equilibrium under u_0) fits it to 1e-6; a straight start cannot."""
    prof = Stack((Chirp(f0=1.0, f1=25.0, duration=0.5, amplitude=[0.01], offset=[0.02]),
                  Constant(level=[-0.01]), Constant(level=[0.0, 0.0])))
    init = F.InitialState("from-data")
    data = F.open_loop_data(true_section().rod(), prof, T, TIP, dt=DT, initial=init)
    start = F.InitialState("straight").state(F.ModelState(SPEC.rod(), np.ones(4), np.zeros(4)), data.u[0])
    assert not np.allclose(F.openloop.spatial_marker_positions(SPEC.rod(), start[0][None], TIP)[0], data.positions[0],
                           atol=1e-3)  # the held shape is not the straight rod
    good = fit(data, initial=init)
    assert good.converged and good.rms_residual < 1e-9, good.message
    np.testing.assert_allclose(good.value, truth(), rtol=1e-6)
    bad = fit(data, initial=F.InitialState("straight"))
    assert bad.rms_residual > 1e-4


def test_a_spatial_tendon_robot_takes_tensions_not_moments(spatial_run, tmp_path):
    """Its inputs are its six tensions (rodrun.fit.tendon): four moment columns are refused in one line."""
    r = invoke("fit", ROOT / "configs" / "spatial" / "tdcr_circle.yaml", spatial_run / "run.csv", "--params",
               "model.EI", "--out", tmp_path / "fit")
    assert r.exit_code == 2
    one_line(r.stderr, "4 input column(s)", "6 tendon(s)")
    assert not (tmp_path / "fit").exists()
