"""Fits of planar tendon robots (rodrun fit with model.tendons, issue 20 "Statics and fitting"; rodrun.fit.tendon).

Synthetic data from the plant itself, with known constants: a rod of N = 8 links (EI 0.12, BI 0.004,
rhoA 0.9) with two straight tendons (offsets +12 mm to the tip, -9 mm to the mid link), driven open loop
by a 1 -> 20 Hz chirp and a 7 Hz sine of tension (clamped at zero by the plant: a tendon never pushes),
control at 1 kHz with 10 plant steps of 0.1 ms per tick. Dynamic data: `rodrun sim` of that spec and
its export (the stepper's tick); static rows: rodrun.statics.solve with the routing. Tension gains are
tested by dividing the data's tensions by known gains (the plant then received g u).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from conftest import invoke, one_line
from rodrun import fit as F
from rodrun.errors import DataError, ParameterError

TRUTH = {"model.EI": 0.12, "model.tendons.1.offset": 0.012, "model.tendons.2.offset": -0.009,
         "actuators.gain.1": 1.25, "actuators.gain.2": 0.8}
PLANT = """name: tplant
model:
  N: 8
  EI: 0.12
  BI: 0.004
  rhoA: 0.9
  tendons:
    - {offset: 0.012}
    - {offset: -0.009, end: mid}
controller:
  kind: open_loop
  rate_hz: 1000.0
  torque:
    - {kind: chirp, f0: 1.0, f1: 20.0, duration: 0.3, amplitude: [2.0]}
    - {kind: sine, frequency: 7.0, amplitude: [1.5]}
sim: {duration: 0.3, dt: 1.0e-4}
"""
#: the model the fit starts from: EI 0.14, tendon 1 at 10 mm
MODEL = PLANT.replace("EI: 0.12", "EI: 0.14").replace("offset: 0.012", "offset: 0.010").replace("tplant", "tmodel")
#: a straight tendon's tension gain and offset act through their product T r (nearly: the spacer-disk chords
#: differ at second order): gains are fitted against a model with the right offsets (MODEL_G), not beside them
MODEL_G = MODEL.replace("offset: 0.010", "offset: 0.012")
OFFSETS = "model.EI,model.tendons.1.offset,model.tendons.2.offset"
GAINS = "model.EI,actuators.gain.1,actuators.gain.2"
NOISE = 1e-4  # m per coordinate


def truth(names: str) -> np.ndarray:
    return np.array([TRUTH[n] for n in names.split(",")])


def spec_rod(text: str):
    """(parsed spec, TendonRod) of a spec text."""
    from rodrun.spec import parse_spec

    raw = yaml.safe_load(text)
    spec = parse_spec(yaml.safe_load(text), "test")
    return spec, F.model_rod(spec, raw)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """`rodrun sim` of the plant spec, its export, the model's spec, and the export with the tensions
    divided by the gains of TRUTH (u1, u2 columns)."""
    d = tmp_path_factory.mktemp("tendon_run")
    (d / "plant.yaml").write_text(PLANT)
    (d / "model.yaml").write_text(MODEL)
    (d / "model_g.yaml").write_text(MODEL_G)
    assert invoke("sim", d / "plant.yaml", "--out", d / "run", "-q").exit_code == 0
    assert invoke("export", d / "run", "-o", d / "run.csv").exit_code == 0
    data = F.load_data(d / "run.csv")
    gains = np.array([TRUTH["actuators.gain.1"], TRUTH["actuators.gain.2"]])
    F.write_csv(F.MeasuredData("g", data.t, data.u / gains, data.markers, data.positions, data.measured),
                d / "gains.csv")
    return d


def test_the_exported_tensions_drive_the_plant(run):
    """The data are what the tests say: 300 ticks, tensions >= 0 (clamped: the sine's negative half is 0),
    the tip moves by millimetres."""
    data = F.load_data(run / "run.csv")
    assert data.u.shape == (300, 2) and np.all(data.u >= 0) and np.any(data.u[:, 1] == 0) and data.u.max() > 1.4
    assert np.ptp(data.positions[:, -1, 0]) > 2e-3


def test_the_fit_simulation_is_the_sim_plant(run):
    """At the plant's own parameters the fit's open loop (rodrun.fit.tendon.TickLoop) gives the exported
    plant nodes (the same compiled tick): to 1e-15 m (the nodes summed by marker_positions vs the kernels)."""
    spec, rod = spec_rod(PLANT)
    data = F.load_data(run / "run.csv")
    model = F.ModelState(rod, np.ones(2), np.zeros(2))
    th0, om0 = F.InitialState("straight").state(model, data.u[0])
    pos, div = F.simulate_markers(model, F.integrator_for(rod, "ros2"), th0, om0, data.t, data.u, data.markers,
                                  spec.sim.dt)
    assert div is None
    np.testing.assert_allclose(pos, data.positions, rtol=0, atol=1e-15)


def test_the_tick_loop_is_the_tendon_library_step():
    """Against a second arithmetic: rodrun.tendons.euler_step (numpy; the tendons' generalized forces as
    loads of the library's Euler step), 20 steps of 0.1 ms from rest at constant tensions, one row per step:
    the same states to 1e-12 m (different arithmetic over a horizon too short for round-off to grow)."""
    from rodrun.model import node_positions
    from rodrun.tendons import euler_step

    spec, rod = spec_rod(PLANT.replace("sim: {duration: 0.3", "sim: {method: euler, duration: 0.3"))
    t = np.round(np.arange(21) * 1e-4, 12)
    u = np.tile([2.0, 1.0], (21, 1))
    markers = [F.Marker(str(k), node=k) for k in range(rod.N + 1)]
    model = F.ModelState(rod, np.ones(2), np.zeros(2))
    th = np.full(rod.N, rod.base[2])
    pos, div = F.simulate_markers(model, F.integrator_for(rod, "euler"), th, np.zeros(rod.N), t, u, markers, 1e-4)
    assert div is None
    w = np.zeros(rod.N)
    expected = [node_positions(rod.rod, th)]
    for _ in range(20):
        th, w, _ = euler_step(rod.rod, rod.routing, th, w, 1e-4, tensions=u[0])
        expected.append(node_positions(rod.rod, th))
    assert np.abs(pos[-1] - pos[0]).max() > 1e-7  # it moved
    np.testing.assert_allclose(pos, np.array(expected), rtol=0, atol=1e-12)


# ---------------------------------------------------------------- dynamic recovery
@pytest.mark.parametrize("spec, data, names", [("model.yaml", "run.csv", OFFSETS), ("model_g.yaml", "gains.csv", GAINS)])
def test_cli_recovers_offsets_and_gains_without_noise(run, tmp_path, spec, data, names):
    """rodrun fit on the export: EI with the routing offsets, or with the tension gains, to 1e-6 relative
    (zero-residual Gauss-Newton, the finite-difference Jacobian's ~1e-8 and the tolerances); fitted.yaml
    carries the offsets in model.tendons and is a valid spec."""
    out = tmp_path / "fit"
    r = invoke("fit", run / spec, run / data, "--params", names, "--out", out)
    assert r.exit_code == 0, r.output
    report = json.loads((out / "fit.json").read_text())
    got = np.array([report["parameters"][n]["value"] for n in names.split(",")])
    np.testing.assert_allclose(got, truth(names), rtol=1e-6)
    assert report["rms_residual"] < 1e-9 < report["rms_residual_initial"]
    assert report["discretization"]["finer_N"] == 16
    unit = {n: report["parameters"][n]["unit"] for n in names.split(",")}
    assert unit.get("model.tendons.1.offset", "m") == "m"
    from rodrun.spec import load_spec

    fitted = load_spec(out / "fitted.yaml")
    if names == OFFSETS:
        offsets = [t.offset for t in fitted.model.tendons]
        np.testing.assert_allclose(offsets, [TRUTH["model.tendons.1.offset"], TRUTH["model.tendons.2.offset"]],
                                   rtol=1e-6)
    assert fitted.resolved.model.EI == pytest.approx(TRUTH["model.EI"], rel=1e-6)


def test_the_bias_model_is_the_plant_at_2N(tmp_path):
    """The discretization bias re-fits at 2N with every tendon's start and end at the same arc length: for
    data of an N = 16 plant (the same spec at 16 links) the N = 8 fit's offset from the plant's values is
    the shift of its own bias estimate (p_N - p_16 = bias / 2, to the chord's 1e-3 settling)."""
    (tmp_path / "p16.yaml").write_text(PLANT.replace("N: 8", "N: 16"))
    assert invoke("sim", tmp_path / "p16.yaml", "--out", tmp_path / "run", "-q").exit_code == 0
    assert invoke("export", tmp_path / "run", "-o", tmp_path / "run.csv").exit_code == 0
    spec, rod = spec_rod(MODEL)
    data = F.load_data(tmp_path / "run.csv")
    res = F.fit_model(rod, data, F.parse_parameters(OFFSETS, rod, data), dt=spec.sim.dt)
    assert res.converged and res.discretization.converged, res.message
    offset = res.value - truth(OFFSETS)
    assert np.all(np.abs(offset) > 5e-3 * np.abs(truth(OFFSETS)))  # a real bias: +12 %, +1.0 %, -1.9 %
    np.testing.assert_allclose(offset, -res.discretization.shift, rtol=1e-3)


def test_noisy_markers_within_three_standard_errors(run):
    """0.1 mm marker noise on all 9 nodes: EI and both offsets within 3 standard errors of the plant's."""
    spec, rod = spec_rod(MODEL)
    data = F.load_data(run / "run.csv")
    rng = np.random.default_rng(20)
    noisy = F.MeasuredData("noisy", data.t, data.u, data.markers,
                           data.positions + NOISE * rng.standard_normal(data.positions.shape), data.measured)
    res = F.fit_model(rod, noisy, F.parse_parameters(OFFSETS, rod, noisy), dt=spec.sim.dt, discretization=False)
    assert res.converged, res.message
    err = (res.value - truth(OFFSETS)) / res.stderr
    assert np.all(np.abs(err) < 3.0), (res.value, res.stderr)
    assert np.all(res.stderr < 0.05 * np.abs(res.value))  # well identified
    assert res.sigma == pytest.approx(NOISE, rel=0.05)


# ---------------------------------------------------------------- statics
STATIC_PLANT = """name: tstatic
model:
  N: 10
  EI: 0.12
  rhoA: 0.9
  gravity: [0.0, -9.81]
  base: {x: 0.0, y: 0.0, theta: 0.0}
  tendons:
    - {offset: 0.012}
    - {offset: -0.009, end: mid}
"""


def static_rows(gains=(1.0, 1.0), n: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """(tensions as the data give them (n, 2), node positions (n, N+1, 2)) of the plant's equilibria
    (rodrun.statics.solve with the routing) along a slow motion; the plant received gains * u."""
    from rodrun.statics import solve

    _, rod = spec_rod(STATIC_PLANT)
    s = np.linspace(0.0, 1.0, n)
    tensions = np.stack([3.0 * (1 - np.cos(2 * np.pi * s)), 2.0 * s], axis=1)
    nodes = []
    for T in tensions:
        sol = solve(rod.rod, u=T, routing=rod.routing)
        assert sol["converged"] and sol["residual"] < 1e-9
        nodes.append(sol["nodes"])
    return tensions / np.asarray(gains), np.array(nodes)


def static_data(u, nodes, noise: float = 0.0, rng=None) -> F.MeasuredData:
    N = nodes.shape[1] - 1
    markers = (F.Marker(str(N), node=N), F.Marker(str(N // 2), node=N // 2), F.Marker("3", node=3))
    pos = nodes[:, [N, N // 2, 3]]
    if noise:
        pos = pos + noise * rng.standard_normal(pos.shape)
    return F.MeasuredData("rows", np.arange(len(u), dtype=float), u, markers, pos, np.ones(len(u), dtype=bool),
                          static=True)


def static_fit(data, names, **kw) -> F.FitResult:
    text = STATIC_PLANT.replace("EI: 0.12", "EI: 0.14")
    spec, rod = spec_rod(text if names == GAINS else text.replace("offset: 0.012", "offset: 0.010"))
    return F.fit_model(rod, data, F.parse_parameters(names, rod, data), predict=F.static.predictor(data.u),
                       discretization=False, **kw)


@pytest.mark.parametrize("names, gains", [(OFFSETS, (1.0, 1.0)), (GAINS, (1.25, 0.8))])
def test_static_rows_recover_offsets_and_gains_without_noise(names, gains):
    """Gravity sets the stiffness apart from the tendons' moments T r: EI with the offsets, or with the
    gains, to 1e-6 relative."""
    res = static_fit(static_data(*static_rows(gains)), names)
    assert res.converged, res.message
    np.testing.assert_allclose(res.value, truth(names), rtol=1e-6)
    # sub-nanometre: the parameters' ~1e-8 of the tolerances times sensitivities ~0.1 m per unit
    assert res.rms_residual < 1e-9


def test_static_rows_with_noise_within_three_standard_errors():
    res = static_fit(static_data(*static_rows(n=40), noise=NOISE, rng=np.random.default_rng(7)), OFFSETS)
    assert res.converged, res.message
    assert np.all(np.abs(res.value - truth(OFFSETS)) < 3.0 * res.stderr), (res.value, res.stderr)


def test_cli_static_tendon_fit_with_a_marker_offset(tmp_path):
    """rodrun fit --static on a CSV in millimetres with a mocap frame shift: EI, the offsets and the shift."""
    u, nodes = static_rows()
    shift = np.array([2e-3, -1e-3])
    lines = ["u1,u2,x10[mm],y10[mm],x5[mm],y5[mm]"]
    for row, p in zip(u, nodes + shift):
        lines.append(",".join(repr(float(v)) for v in (*row, *(1e3 * p[10]), *(1e3 * p[5]))))
    (tmp_path / "rows.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "m.yaml").write_text(STATIC_PLANT.replace("EI: 0.12", "EI: 0.14").replace("offset: 0.012",
                                                                                            "offset: 0.010"))
    names = OFFSETS + ",markers.offset.x,markers.offset.y"
    r = invoke("fit", "--static", tmp_path / "m.yaml", tmp_path / "rows.csv", "--params", names, "--out",
               tmp_path / "fit", "--validate", tmp_path / "rows.csv")
    assert r.exit_code == 0, r.output
    report = json.loads((tmp_path / "fit" / "fit.json").read_text())
    got = np.array([report["parameters"][n]["value"] for n in names.split(",")])
    # the markers' millimetre digits (17 significant) limit it: 1e-6 relative
    np.testing.assert_allclose(got, [*truth(OFFSETS), *shift], rtol=1e-6)
    assert report["validation"]["tip_rmse"] < 1e-9  # the same rows held out: the fitted model reproduces them


# ---------------------------------------------------------------- refusals
@pytest.mark.parametrize("edit, params, needles", [
    (None, "model.tendons.3.offset", ("model.tendons.3.offset", "tendon 3 is not in 1..2")),
    (None, "model.tendons.1.routing.end_offset", ("model.tendons.1.routing.end_offset", "straight routing",
                                                  "model.tendons.1.offset")),
    (None, "model.tendons.1.drive.k_t", ("model.tendons.1.drive.k_t", "tension-driven")),
    (None, "model.tendons.1.angle", ("model.tendons.1.angle", "not a fittable tendon parameter")),
    (("    - {offset: 0.010}\n    - {offset: -0.009, end: mid}\n",
      "    - {kind: segments, segments: [mid, tip], offsets: [0.01]}\n"),
     "model.tendons.1.offset", ("model.tendons.1.offset", "segments shorthand")),
    (("  tendons:\n    - {offset: 0.010}\n    - {offset: -0.009, end: mid}\n", "  actuators: [tip, mid]\n"),
     "model.tendons.1.offset", ("model.tendons.1.offset", "the model has no tendons")),
    (None, "actuators.gain.3", ("actuators.gain.3", "not in 1..m = 1..2")),
])
def test_unsupported_parameters_exit_2_in_one_line(run, tmp_path, edit, params, needles):
    text = MODEL if edit is None else MODEL.replace(*edit)
    (tmp_path / "m.yaml").write_text(text)
    r = invoke("fit", tmp_path / "m.yaml", run / "run.csv", "--params", params, "--out", tmp_path / "fit")
    assert r.exit_code == 2, r.output
    one_line(r.stderr, *needles)
    assert not (tmp_path / "fit").exists()


def test_data_off_the_tick_grid_or_with_other_inputs_exit_2(run, tmp_path):
    data = F.load_data(run / "run.csv")
    t = data.t.copy()
    t[5:] += 3e-5  # not a whole number of sim.dt steps
    F.write_csv(F.MeasuredData("x", t, data.u, data.markers, data.positions, data.measured), tmp_path / "off.csv")
    r = invoke("fit", run / "model.yaml", tmp_path / "off.csv", "--params", "model.EI", "--out", tmp_path / "a")
    assert r.exit_code == 2
    one_line(r.stderr, "uniformly spaced by a whole number of sim.dt")
    F.write_csv(F.MeasuredData("x", data.t, data.u[:, :1], data.markers, data.positions, data.measured),
                tmp_path / "one.csv")
    r = invoke("fit", run / "model.yaml", tmp_path / "one.csv", "--params", "model.EI", "--out", tmp_path / "b")
    assert r.exit_code == 2
    one_line(r.stderr, "1 input column(s)", "2 tendon(s)")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_api_refusals_name_the_parameter():
    _, rod = spec_rod(MODEL)
    with pytest.raises(ParameterError, match="tendon 3 is not in 1..2"):
        F.parse_parameters("model.tendons.3.offset", rod)
    with pytest.raises(DataError, match="uniformly spaced"):
        F.tendon.check_grid(np.array([0.0, 1e-3, 2.5e-3]), 1e-4)
    assert F.tendon.check_grid(np.round(np.arange(5) * 1e-3, 12), 1e-4) == 10


# ---------------------------------------------------------------- spatial tendon robots
SPATIAL = """name: sptendon
model:
  kind: spatial
  N: 6
  EI: 0.12
  BI: 0.004
  rhoA: 0.9
  rhoI: 2.0e-5
  tendons:
    - {offset: 0.012, angle: 1.5707963267948966}
    - {offset: 0.010, angle: -0.5235987755982988}
    - {offset: 0.010, angle: 3.6651914291880923, end: mid}
controller:
  kind: open_loop
  rate_hz: 1000.0
  torque:
    - {kind: chirp, f0: 1.0, f1: 20.0, duration: 0.2, amplitude: [2.0]}
    - {kind: sine, frequency: 7.0, amplitude: [1.5]}
    - {kind: sine, frequency: 11.0, amplitude: [1.0]}
sim: {duration: 0.2, dt: 1.0e-4}
"""
SPATIAL_NAMES = "model.EI,model.tendons.1.offset,actuators.gain.3"


@pytest.fixture(scope="module")
def spatial_run(tmp_path_factory):
    """`rodrun sim` of a spatial rod with three tendons at 90, -30, 210 deg (the third to the mid link), its
    export with tendon 3's tensions divided by 1.25, and a model spec (EI 0.14, tendon 1 at 10 mm)."""
    d = tmp_path_factory.mktemp("spatial_tendon_run")
    (d / "plant.yaml").write_text(SPATIAL)
    (d / "model.yaml").write_text(SPATIAL.replace("EI: 0.12", "EI: 0.14").replace("offset: 0.012", "offset: 0.010"))
    assert invoke("sim", d / "plant.yaml", "--out", d / "run", "-q").exit_code == 0
    assert invoke("export", d / "run", "-o", d / "run.csv").exit_code == 0
    data = F.load_data(d / "run.csv")
    F.write_csv(F.MeasuredData("g", data.t, data.u / np.array([1.0, 1.0, 1.25]), data.markers, data.positions,
                               data.measured), d / "gains.csv")
    return d


def test_spatial_fit_simulation_is_the_sim_plant(spatial_run):
    spec, rod = spec_rod(SPATIAL)
    assert rod.spatial and rod.routing.spatial
    data = F.load_data(spatial_run / "run.csv")
    assert data.d == 3 and np.ptp(data.positions[:, -1, :2], axis=0).min() > 1e-3  # the tip bends in x and y
    model = F.ModelState(rod, np.ones(3), np.zeros(3))
    q0, om0 = F.InitialState("straight").state(model, data.u[0])
    pos, div = F.simulate_markers(model, F.integrator_for(rod, "ros2"), q0, om0, data.t, data.u, data.markers,
                                  spec.sim.dt)
    assert div is None
    np.testing.assert_allclose(pos, data.positions, rtol=0, atol=1e-15)


def test_cli_recovers_a_spatial_tendon_robot(spatial_run, tmp_path):
    """EI, tendon 1's offset and tendon 3's tension gain (1.25) to 1e-6; fitted.yaml keeps the angle."""
    out = tmp_path / "fit"
    r = invoke("fit", spatial_run / "model.yaml", spatial_run / "gains.csv", "--params", SPATIAL_NAMES, "--out", out)
    assert r.exit_code == 0, r.output
    report = json.loads((out / "fit.json").read_text())
    got = np.array([report["parameters"][n]["value"] for n in SPATIAL_NAMES.split(",")])
    np.testing.assert_allclose(got, [0.12, 0.012, 1.25], rtol=1e-6)
    assert report["discretization"]["finer_N"] == 12
    from rodrun.spec import load_spec

    tendon = load_spec(out / "fitted.yaml").model.tendons[0]
    assert tendon.offset == pytest.approx(0.012, rel=1e-6) and tendon.angle == pytest.approx(np.pi / 2)


@pytest.mark.parametrize("text", [STATIC_PLANT, SPATIAL])
def test_initial_from_data_is_the_tendon_equilibrium(text):
    """--initial from-data: at rest in the equilibrium under the first row's tensions (gain 1.25 applied),
    the shape rodrun.statics.solve gives for those tensions (to its Newton tolerance)."""
    from rodrun.spatial.model import node_positions as spatial_nodes
    from rodrun.model import node_positions
    from rodrun.statics import solve

    _, rod = spec_rod(text)
    u0 = np.array([2.0, 1.0, 0.5])[:rod.m]
    model = F.ModelState(rod, np.full(rod.m, 1.25), np.zeros(rod.m))
    q, rate = F.InitialState("from-data").state(model, u0)
    assert not np.any(rate)
    nodes = (spatial_nodes if rod.spatial else node_positions)(rod.rod, q)
    expected = solve(rod.rod, u=1.25 * u0, routing=rod.routing)["nodes"]
    assert np.abs(nodes[-1] - nodes[0]).max() > 1e-3
    np.testing.assert_allclose(nodes, expected, rtol=0, atol=1e-10)
