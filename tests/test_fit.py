"""Model identification (rodrun.fit, `rodrun fit`).

Synthetic data come from open-loop simulations of a plant with known parameters
(EI 0.12, BI 0.004, rhoA 0.9) against a model that says 0.14 / 0.003 / 0.8, driven by a
chirp on the tip actuator that sweeps through the first two modes (2.4 Hz and 15 Hz at
N = 10, `rodrun modes`). Kept short for the default suite: N = 10, 0.5 s at 1 kHz, model
step 1 ms (recovery is judged against the same model, so the step size only has to be
the same on both sides). An independent data path is a closed-loop run of rodrun's own
simulate() (sim.py, another code path than the fit's open-loop loop), read back from its
run.mcap.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from conftest import ENV, ROOT, rodrun
from rodrun import fit as F
from rodrun.errors import DataError, ParameterError
from rodrun.model import RodParams, node_positions
from rodrun.profiles import Chirp


TRUTH = {"model.EI": 0.12, "model.BI": 0.004, "model.rhoA": 0.9}
TRUE_ROD = RodParams(EI=0.12, BI=0.004, rhoA=0.9, N=10, actuators=(10, 5))
SPEC_ROD = RodParams(EI=0.14, BI=0.003, rhoA=0.8, N=10, actuators=(10, 5))
DT = 1e-3  # model step of the short tests (s)
T = np.round(np.arange(0.0, 0.5 + 1e-12, 1e-3), 12)  # 1 kHz, 0.5 s
CHIRP = Chirp(f0=1.0, f1=25.0, duration=0.5, amplitude=[0.02, 0.0])
TIP = [F.Marker("10", node=10)]
THREE = "model.EI,model.BI,model.rhoA"
NOISE = 1e-4  # m: 0.1 mm marker noise

SPEC_YAML = """\
name: fit10
model: {EI: 0.14, BI: 0.003, rhoA: 0.8, N: 10, actuators: [10, 5]}
observer: {sensed_nodes: [10]}
sim: {duration: 0.5, dt: 1.0e-3}
"""


@pytest.fixture(scope="module")
def clean() -> F.MeasuredData:
    return F.open_loop_data(TRUE_ROD, CHIRP, T, TIP, dt=DT)


def noisy(data: F.MeasuredData, rng: np.random.Generator, sigma: float = NOISE) -> F.MeasuredData:
    return F.MeasuredData(data.source, data.t, data.u, data.markers,
                          data.positions + sigma * rng.standard_normal(data.positions.shape), data.measured)


def fit(data, names=THREE, rod=SPEC_ROD, discretization=False, **kw) -> F.FitResult:
    """A fit of the short tests (without the discretization bias estimate: tests/test_fit_bias.py)."""
    return F.fit_model(rod, data, F.parse_parameters(names, rod, data), dt=DT, discretization=discretization, **kw)


def truth(names=THREE) -> np.ndarray:
    return np.array([TRUTH[n] for n in names.split(",")])


def test_chirp_sweeps_through_the_first_two_modes():
    from rodrun.analysis import modal_analysis

    freqs, _ = modal_analysis(TRUE_ROD)
    assert CHIRP.f0 < freqs[0] < freqs[1] < CHIRP.f1  # 2.4 Hz and 15 Hz inside 1..25 Hz


# ---------------------------------------------------------------- recovery
def test_noise_free_recovery_through_csv(tmp_path, clean):
    path = F.write_csv(clean, tmp_path / "data.csv")
    data = F.load_data(path)
    np.testing.assert_array_equal(data.positions, clean.positions)  # 17 digits: the file is exact
    res = fit(data)
    assert res.converged, res.message
    # 1e-6 relative: Gauss-Newton on zero-residual data converges fast; what is left is the
    # finite-difference Jacobian's ~1e-8 relative error and the stopping tolerances
    np.testing.assert_allclose(res.value, truth(), rtol=1e-6)
    assert res.rms_residual < 1e-9 < res.rms_initial
    assert res.iterations >= 2 and res.counter.simulations >= res.iterations * 4


def _closed_loop_run(tmp_path, extra: str = "", duration: float = 0.1):
    """A closed-loop rodrun sim of the N = 10 plant at the true parameters (model at the spec's)."""
    from rodrun.runner import run_sim
    from rodrun.spec import load_spec

    spec = tmp_path / "cl.yaml"
    spec.write_text("name: cl\nmodel: {EI: 0.14, BI: 0.003, rhoA: 0.8, N: 10, actuators: [10, 5]}\n"
                    "plant: {EI: 0.12, BI: 0.004, rhoA: 0.9}\nobserver: {sensed_nodes: [10, 5]}\n"
                    f"{extra}sim: {{duration: {duration}, dt: 1.0e-4}}\n")
    outcome = run_sim(load_spec(spec), out=tmp_path / "run")
    assert outcome.result.end.status == "completed"
    return tmp_path / "run"


def test_recovers_the_plant_of_a_closed_loop_run_log(tmp_path):
    """Data from rodrun sim (the closed loop of sim.py with a plant at the true parameters),
    markers at tip and mid node, sensed at 2 kHz (sample-and-hold over 5 control ticks):
    the fit of the model recovers the plant to 1e-6."""
    run = _closed_loop_run(tmp_path, "sensors: {rate_hz: 2000}\n", duration=0.2)
    data = F.load_data(run / "run.mcap")
    assert [m.label for m in data.markers] == ["@1.0", "@0.5"]
    assert data.samples == 400 and len(data.t) == 2000  # held sensor rows count once
    rod = SPEC_ROD
    res = F.fit_model(rod, data, F.parse_parameters(THREE, rod, data), dt=1e-4)
    assert res.converged, res.message
    np.testing.assert_allclose(res.value, truth(), rtol=1e-6)


def test_noisy_data_within_two_percent_and_three_standard_errors(clean, rng):
    res = fit(noisy(clean, rng))
    assert res.converged, res.message
    err = res.value - truth()
    assert np.all(np.abs(err) <= 0.02 * truth()), err / truth()
    assert np.all(np.abs(err) <= 3.0 * res.stderr), err / res.stderr
    # sigma from the residual estimates the noise (n = 1002 residuals: ~2 % sampling spread)
    assert res.sigma == pytest.approx(NOISE, rel=0.1)


def _coverage(clean, seeds):
    z = []
    for seed in seeds:
        res = fit(noisy(clean, np.random.default_rng(seed)))
        assert res.converged, (seed, res.message)
        z.append((res.value - truth()) / res.stderr)
    return np.array(z)  # (seeds, 3)


def test_standard_errors_calibrated_small(clean):
    """6 seeds: each parameter's 95 % interval covers the truth in >= 4 of 6 (a calibrated
    stderr fails this with probability 0.2 % per parameter), and the z-scores' RMS over the
    18 values lies in [0.6, 1.45] (the chi-square 99 % range for 18 degrees of freedom: an
    error estimate off by 1.5x in either direction fails)."""
    z = _coverage(clean, range(100, 106))
    covered = (np.abs(z) < 1.96).sum(axis=0)
    assert np.all(covered >= 4), (covered, z)
    rms = float(np.sqrt(np.mean(z * z)))
    assert 0.6 <= rms <= 1.45, (rms, z)


@pytest.mark.slow
def test_standard_errors_calibrated_20_seeds(clean):
    """The issue's check: over 20 noise seeds the 95 % intervals cover the truth in 16..20."""
    z = _coverage(clean, range(20))
    covered = (np.abs(z) < 1.96).sum(axis=0)
    assert np.all((16 <= covered) & (covered <= 20)), (covered, z)


def test_rotary_inertia_is_not_identifiable_from_tip_data(clean, rng):
    """rhoI from tip positions: its standard error dwarfs any plausible value (rhoA h^2/12, the
    scale of a link's own inertia, is 5e-5 kg m here; a solid 1 cm rod has rhoA r^2/4 ~ 2e-5),
    the report warns, and the other three stay identified."""
    res = fit(noisy(clean, rng), names=THREE + ",model.rhoI")
    assert res.converged, res.message
    plausible = SPEC_ROD.rhoA * SPEC_ROD.h**2 / 12
    assert res.stderr[3] > plausible, res.stderr
    assert any("model.rhoI" in w and "poorly identified" in w for w in res.warnings), res.warnings
    assert np.all(res.stderr[:3] / res.value[:3] < 0.02)
    report = res.as_dict()
    assert report["parameters"]["model.rhoI"]["stderr"] == pytest.approx(res.stderr[3])


def test_from_data_initial_state(clean):
    """A record that starts at rest under a held torque: --initial from-data (static equilibrium
    under the first torque row) recovers the plant; the straight start cannot."""
    prof = Chirp(f0=1.0, f1=25.0, duration=0.5, amplitude=[0.02, 0.0], offset=[0.01, -0.005])
    data = F.open_loop_data(TRUE_ROD, prof, T, TIP, dt=DT, initial=F.InitialState("from-data"))
    good = fit(data, initial=F.InitialState("from-data"))
    assert good.converged and good.rms_residual < 1e-9
    np.testing.assert_allclose(good.value, truth(), rtol=1e-6)
    bad = fit(data, initial=F.InitialState("straight"))
    assert bad.rms_residual > 1e-4  # a straight start is 3 mm off the bent rod at t_0


def test_actuator_gain_and_offset(clean):
    """Tip torques recorded as commands of a motor with torque constant 0.8 and a -2 mN m bias."""
    u = clean.u.copy()
    u[:, 0] = (u[:, 0] + 0.002) / 0.8
    d = F.MeasuredData("motor", clean.t, u, clean.markers, clean.positions, clean.measured)
    rod = TRUE_ROD.replace(EI=0.14)
    names = "model.EI,actuators.gain.1,actuators.offset.1"
    res = F.fit_model(rod, d, F.parse_parameters(names, rod, d), dt=DT)
    assert res.converged, res.message
    np.testing.assert_allclose(res.value, [0.12, 0.8, -0.002], rtol=1e-6)


def test_markers_by_fraction():
    rod = SPEC_ROD
    theta = np.pi / 2 + 0.3 * np.sin(np.arange(rod.N))
    p = node_positions(rod, theta)
    assert F.Marker("@0.5", fraction=0.5).position_on(rod) == (5, 0.0)
    assert F.Marker("@1", fraction=1.0).position_on(rod) == (9, 1.0)
    assert F.Marker("10", node=10).position_on(rod) == (9, 1.0)
    lo, w = F.Marker("@0.55", fraction=0.55).position_on(rod)
    assert lo == 5 and w == pytest.approx(0.5)
    with pytest.raises(DataError, match=r"node 11 is not a node of the model \(0..N = 0..10\)"):
        F.Marker("11", node=11).position_on(rod)
    # the simulated marker is the point on the polyline
    model = F.ModelState(rod, np.ones(2), np.zeros(2))
    mk = [F.Marker("@0.55", fraction=0.55), F.Marker("5", node=5)]
    out, _ = F.simulate_markers(model, __import__("rodrun.integrate").integrate.get_integrator("ros2"), theta,
                                np.zeros(rod.N), np.array([0.0, 1e-3]), np.zeros((2, 2)), mk, DT)
    np.testing.assert_allclose(out[0], [0.5 * (p[5] + p[6]), p[5]], rtol=0, atol=1e-15)


def test_not_converged_says_why(clean):
    res = fit(clean, max_nfev=2)
    assert not res.converged and res.status == 0
    assert "limit of 2 residual evaluations" in res.message


def test_a_diverging_simulation_is_held_and_reported():
    """A trial whose state blows up ends there; the markers are held (finite residuals)."""

    class Exploding:
        def begin(self, rod, th, w, dt):
            class Ctx:
                def advance(self, u=None, f_ext=None, l_ext=None):
                    return th + dt, w * 0 + 1e6

            return Ctx()

    model = F.ModelState(SPEC_ROD, np.ones(2), np.zeros(2))
    th0 = np.full(10, np.pi / 2)
    out, div = F.simulate_markers(model, Exploding(), th0, np.zeros(10), T[:40], np.zeros((40, 2)), TIP, DT)
    assert div == T[15]  # the bound is checked every 16 samples (overflow would raise at once)
    assert np.all(np.isfinite(out)) and np.all(out == out[0])  # held from the initial, last checked, state


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "text, message",
    [
        ("u1,u2,x10,y10\n0,0,0,0.275\n", "missing column t"),
        ("t,x10,y10\n0,0,0.275\n0.1,0,0.275\n", "missing torque columns u1..um"),
        ("t,u2,x10,y10\n0,0,0,0.275\n", "missing column u1"),
        ("t,u1,u2\n0,0,0\n", "no marker columns"),
        ("t,u1,u2,x10\n0,0,0,0\n", "missing column y10 (column x10 needs it)"),
        ("t,u1,u2,x@1.5,y@1.5\n0,0,0,0,0.275\n", "column x@1.5: the arc-length fraction must be in (0, 1]"),
        ("t,u1,u2,x10,y10,pressure\n0,0,0,0,0.275,1\n", "column 6 ('pressure') is not one of t, u<j>"),  # names it
        ("t,u1,u2,x10,y10,root:x:0:0\n0,0,0,0,0.275,1\n", "column 6 (<10 characters, not shown>) is not one of"),
        ("t,control.u.0,u1,x10,y10\n0,0,0,0,0.275\n", "column u1 gives the torque of actuator 1 like column 2"),
        ("t,u1,u2,plant.x.0,plant.y.0,plant.x.2,plant.y.2\n0,0,0,0,0,0,0.275\n", "missing column plant.x.1"),
        ("t,u1,u2,x10,y10,x010\n0,0,0,0,0.275,0\n", "column x010 measures the same marker as column 4"),
        ("t,u1,u2,x@0.5,y@0.5,x@.5\n0,0,0,0,0.1,0\n", "column x@.5 measures the same marker as column 4"),
        ("t,u1,u2,x10,y10\n0,0,0,0,0.275\n0.002,0,0,0,0.275\n0.001,0,0,0,0.275\n",
         "row 3 (line 4), column t: times must increase strictly"),
        ("t,u1,u2,x10,y10\n0,0,0,0,0.275\n0.001,0,0,nan,0.275\n", "row 2 (line 3), column x10: must be finite"),
        ("t,u1,u2,x10,y10\n0,0,0,0,0.275\n0.001,0,,0,0.275\n", "row 2 (line 3), column u2: not a number: empty"),
        ("t,u1,u2,x10,y10\n0,0,0,0,0.275\n", "needs at least 2 data rows"),
    ],
)
def test_bad_csv_data_names_file_row_and_column(tmp_path, text, message):
    path = tmp_path / "d.csv"
    path.write_text(text)
    with pytest.raises(DataError) as info:
        F.load_data(path)
    assert message in str(info.value) and str(path) in str(info.value) and "\n" not in str(info.value)


def test_data_must_match_the_model(tmp_path, clean):
    one = F.MeasuredData("d.csv", clean.t, clean.u[:, :1], clean.markers, clean.positions, clean.measured)
    with pytest.raises(DataError, match=r"has 1 torque column\(s\) u1..u1 but the model has 2 actuator"):
        F.check_data(one, SPEC_ROD)
    far = F.MeasuredData("d.csv", clean.t, clean.u, (F.Marker("12", node=12),), clean.positions, clean.measured)
    with pytest.raises(DataError, match="node 12 is not a node of the model"):
        F.check_data(far, SPEC_ROD)


@pytest.mark.parametrize(
    "names, message",
    [
        ("", "name at least one parameter"),
        ("model.EI,model.EI", "model.EI is given twice"),
        ("model.E", "'model.E' is not a fittable parameter"),
        ("model.N", "'model.N' is not a fittable parameter"),
        ("actuators.gain.3", "actuator 3 is not in 1..m = 1..2"),
    ],
)
def test_bad_parameter_names(names, message):
    with pytest.raises(ParameterError, match=message.replace(".", r"\.")):
        F.parse_parameters(names, SPEC_ROD)


def test_parameter_scales_and_bounds(clean):
    ps = {p.path: p for p in F.parse_parameters(
        "model.EI,model.BI,model.rhoI,model.gravity.y,model.base.theta,actuators.gain.2,actuators.offset.1",
        SPEC_ROD, clean)}
    assert ps["model.EI"].scale == 0.14 and ps["model.EI"].lower == 0.0
    assert ps["model.rhoI"].scale == pytest.approx(0.8 * (0.275 / 10) ** 2 / 12)
    assert ps["model.gravity.y"].scale == 9.81 and ps["model.gravity.y"].lower == -np.inf
    assert ps["model.base.theta"].scale == pytest.approx(np.pi / 2)
    assert ps["actuators.gain.2"].spec_value == 1.0 and ps["actuators.gain.2"].lower == 0.0
    assert ps["actuators.offset.1"].scale == pytest.approx(0.1 * np.max(np.abs(clean.u[:, 0])))


# ---------------------------------------------------------------- command line


@pytest.fixture()
def files(tmp_path, clean, rng):
    spec = tmp_path / "spec.yaml"
    spec.write_text(SPEC_YAML)
    data = F.write_csv(noisy(clean, rng), tmp_path / "data.csv")
    return spec, data


def test_cli_fit_writes_report_fitted_spec_and_figure(tmp_path, files):
    spec, data = files
    out = tmp_path / "fit"
    proc = rodrun("fit", spec, data, "--params", THREE, "--out", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0] == str(out)
    assert "converged" in proc.stdout
    report = json.loads((out / "fit.json").read_text())
    for key in ("parameters", "correlation", "rms_residual", "samples", "iterations", "wall_time"):
        assert key in report
    assert set(report["parameters"]) == set(TRUTH)
    for name, true in TRUTH.items():
        entry = report["parameters"][name]
        assert abs(entry["value"] - true) <= 3 * entry["stderr"]
    assert report["correlation"]["model.EI"]["model.EI"] == 1.0
    assert report["correlation"]["model.EI"]["model.rhoA"] == report["correlation"]["model.rhoA"]["model.EI"]
    assert report["samples"] == len(T) and report["converged"] is True
    # fitted.yaml: the input with the fitted values written in, valid for rodrun sim
    from rodrun.spec import load_spec

    fitted = load_spec(out / "fitted.yaml")
    assert fitted.resolved.model.EI == report["parameters"]["model.EI"]["value"]
    assert fitted.resolved.model.rhoA == report["parameters"]["model.rhoA"]["value"]
    raw = yaml.safe_load((out / "fitted.yaml").read_text())
    assert raw["observer"] == {"sensed_nodes": [10]} and raw["name"] == "fit10"  # the rest as written
    assert (out / "fit.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_bad_data_exit_2_one_line_nothing_written(tmp_path, files):
    spec, _ = files
    bad = tmp_path / "bad.csv"
    bad.write_text("t,u1,u2,x10,y10\n0,0,0,0,0.275\n0.001,0,0,0,oops\n")
    out = tmp_path / "fit"
    proc = rodrun("fit", spec, bad, "--params", THREE, "--out", out, cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith("data error:") and str(bad) in lines[0] and "row 2 (line 3), column y10" in lines[0]
    assert not out.exists()
    for args, needle in ((["--params", "model.EJ"], "'model.EJ' is not a fittable parameter"),
                         (["--params", THREE, "--initial", "bent"], "--initial must be one of spec, straight, from-data"),
                         (["--params", THREE, "--set", "model.N=0"], "model.N")):
        proc = rodrun("fit", spec, files[1], *args, "--out", out, cwd=tmp_path)
        assert proc.returncode == 2 and needle in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
        assert not out.exists()


def test_cli_not_converged_exit_3_without_fitted_spec(tmp_path, files):
    spec, data = files
    out = tmp_path / "fit"
    proc = rodrun("fit", spec, data, "--params", THREE, "--out", out, "--max-evaluations", "1", cwd=tmp_path)
    assert proc.returncode == 3, proc.stderr
    assert "NOT CONVERGED" in proc.stdout
    report = json.loads((out / "fit.json").read_text())
    assert report["converged"] is False and "limit of 1 residual evaluations" in report["message"]
    assert not (out / "fitted.yaml").exists() and (out / "fit.png").exists()


def test_cli_refuses_a_used_out_directory(tmp_path, files):
    spec, data = files
    out = tmp_path / "fit"
    out.mkdir()
    (out / "fit.json").write_text("{}")
    proc = rodrun("fit", spec, data, "--params", THREE, "--out", out, cwd=tmp_path)
    assert proc.returncode == 2 and "--out" in proc.stderr


@pytest.mark.slow
def test_fitted_spec_tracks_in_closed_loop(tmp_path):
    """The issue's end-to-end check on the paper's rod (N = 20, circle task): a 1 s chirp on a
    plant at the true parameters, fitted from configs/circle.yaml's model (Table I), then the
    fitted spec run closed-loop against that plant. Measured: tip error RMS 0.017 mm fitted,
    0.053 mm for the paper's own 10 % mismatch case, 0.068 mm for the unfitted model."""
    from rodrun.runner import run_sim
    from rodrun.spec import load_spec

    true = RodParams(EI=0.12, BI=0.004, rhoA=0.9)
    t = np.round(np.arange(0.0, 1.0 + 1e-12, 1e-3), 12)
    chirp = Chirp(f0=1.0, f1=30.0, duration=1.0, amplitude=[0.03, 0.0])
    data = F.open_loop_data(true, chirp, t, [F.Marker("20", node=20)], dt=1e-4, noise=NOISE,
                            rng=np.random.default_rng(5))
    F.write_csv(data, tmp_path / "chirp.csv")
    circle = ROOT / "configs" / "circle.yaml"
    at_truth = ["plant.scale.density=1.0", "plant.scale.stiffness=1.0", "plant.scale.damping=1.0",
                "plant.EI=0.12", "plant.BI=0.004", "plant.rhoA=0.9", "sim.duration=1.0"]
    outcome = F.run_fit(circle, tmp_path / "chirp.csv", THREE, out=tmp_path / "fit", overrides=at_truth)
    assert outcome.result.converged, outcome.result.message
    np.testing.assert_allclose(outcome.result.value, truth(), rtol=0.02)

    def tip_error(spec, name):
        run = run_sim(spec, out=tmp_path / name)
        assert run.result.end.status == "completed"
        return run.metrics["tip_error_rms"]

    fitted = tip_error(load_spec(tmp_path / "fit" / "fitted.yaml"), "fitted")
    paper = tip_error(load_spec(circle, ["sim.duration=1.0"]), "paper")
    unfitted = tip_error(load_spec(circle, at_truth), "unfitted")
    assert fitted <= paper and fitted < unfitted, (fitted, paper, unfitted)


def test_csv_round_trip_keeps_fraction_markers(tmp_path, clean):
    mk = (F.Marker("@0.123456789", fraction=0.123456789), F.Marker("10", node=10))
    d = F.MeasuredData("x", clean.t[:5], clean.u[:5], mk, np.zeros((5, 2, 2)), np.ones(5, dtype=bool))
    back = F.load_data(F.write_csv(d, tmp_path / "d.csv"))
    assert back.markers == mk
    assert (tmp_path / "d.csv").read_text().splitlines()[0] == "t,u1,u2,x@0.123456789,y@0.123456789,x10,y10"


def test_fitted_spec_data_writes_every_model_kind():
    from rodrun.spec import parse_spec

    raw = yaml.safe_load(SPEC_YAML)
    names = "model.EI,model.base.theta,model.gravity.y,model.L,actuators.gain.1"
    ps = F.parse_parameters(names, SPEC_ROD)
    out = F.fitted_spec_data(raw, ps, np.array([0.125, 1.5, -9.7, 0.28, 0.9]), SPEC_ROD)
    assert raw["model"] == yaml.safe_load(SPEC_YAML)["model"]  # the input is not modified
    model = parse_spec(out).resolved.model
    assert (model.EI, model.base[2], model.gravity, model.L) == (0.125, 1.5, (0.0, -9.7), 0.28)
    assert "gain" not in yaml.safe_dump(out)  # no spec field for it (reported in fitted.yaml's header)


# ---------------------------------------------------------------- exported runs, units, closed loop
def test_an_exported_run_is_fit_input_without_renaming(tmp_path):
    """`rodrun export RUN --to csv` writes t, plant.x.<k>, plant.y.<k> (plant nodes 0..Np),
    control.u.<i> (actuator i + 1) beside every other channel: the fit reads it as it is, takes
    the plant nodes as markers (fractions k / Np), ignores the rest, and recovers the plant to
    1e-6 as from the run log; the data come from a closed-loop run, and the report says so."""
    from rodrun.runs import export_run

    run = _closed_loop_run(tmp_path)
    csv_path = export_run(run, "csv")
    header = csv_path.read_text().splitlines()[0].split(",")
    assert {"t", "control.u.0", "control.u.1", "plant.x.10", "plant.y.0"} <= set(header)
    data = F.load_data(csv_path)
    assert [m.label for m in data.markers] == ["0"] + [f"@{k / 10!r}" for k in range(1, 11)]
    assert data.m == 2 and data.samples == 1000 and data.closed_loop is not None
    res = F.fit_model(SPEC_ROD, data, F.parse_parameters(THREE, SPEC_ROD, data), dt=1e-4, discretization=False)
    assert res.converged, res.message
    np.testing.assert_allclose(res.value, truth(), rtol=1e-6)
    assert any("closed-loop run" in w for w in res.warnings), res.warnings
    from_log = F.load_data(run / "run.mcap")
    assert from_log.closed_loop is not None and "task_space" in from_log.closed_loop


def test_an_exported_open_loop_run_with_nan_references_is_read(tmp_path):
    """An open-loop run logs no reference (NaN columns in its export): unused columns are not parsed,
    and nothing calls it closed-loop."""
    from rodrun.runner import run_sim
    from rodrun.runs import export_run
    from rodrun.spec import load_spec

    spec = tmp_path / "ol.yaml"
    spec.write_text("name: ol\nmodel: {N: 10, actuators: [10, 5]}\nobserver: {sensed_nodes: [10]}\n"
                    "controller: {kind: open_loop, torque: {kind: chirp, f0: 1.0, f1: 20.0, duration: 0.05, "
                    "amplitude: [0.02, 0.0]}}\nsim: {duration: 0.05, dt: 1.0e-4}\n")
    assert run_sim(load_spec(spec), out=tmp_path / "run").result.end.status == "completed"
    csv_path = export_run(tmp_path / "run", "csv")
    assert "nan" in csv_path.read_text().splitlines()[1]
    data = F.load_data(csv_path)
    assert data.closed_loop is None and len(data.markers) == 11
    assert F.load_data(tmp_path / "run" / "run.mcap").closed_loop is None


def test_markers_in_millimetres_are_refused(tmp_path, clean):
    """Data in mm put the tip ~275 units from the base: out of the rod's reach (exit 2), no fit."""
    mm = F.MeasuredData("mm.csv", clean.t, clean.u, clean.markers, 1e3 * clean.positions, clean.measured)
    path = F.write_csv(mm, tmp_path / "mm.csv")
    with pytest.raises(DataError, match=r"row 1, marker x10,y10: .* out of the rod's reach .*millimetres"):
        F.check_data(F.load_data(path), SPEC_ROD)
    spec = tmp_path / "spec.yaml"
    spec.write_text(SPEC_YAML)
    proc = rodrun("fit", spec, path, "--params", THREE, "--out", tmp_path / "fit", cwd=tmp_path)
    assert proc.returncode == 2 and "out of the rod's reach" in proc.stderr and not (tmp_path / "fit").exists()


# ---------------------------------------------------------------- bounded, interruptible (issue 18 items 7, 10)
def test_absurd_times_are_refused_not_diverged(tmp_path, files):
    """t = 1e300 needs 1e303 steps per simulation: bad data (exit 2), not a diverging fit (3)."""
    spec, _ = files
    bad = tmp_path / "t.csv"
    bad.write_text("t,u1,u2,x10,y10\n0,0,0,0,0.275\n1e300,0,0,0,0.275\n")
    proc = rodrun("fit", spec, bad, "--params", THREE, "--out", tmp_path / "fit", "--force", cwd=tmp_path)
    assert proc.returncode == 2 and "no fit could end" in proc.stderr and "column t" in proc.stderr, proc.stderr
    assert not (tmp_path / "fit").exists()


def test_the_step_budget_refuses_long_fits_unless_forced(tmp_path, clean, files):
    spec, data = files
    long = F.MeasuredData("long", np.array([0.0, 1e6]), clean.u[:2], clean.markers, clean.positions[:2],
                          np.ones(2, dtype=bool))
    with pytest.raises(Exception, match=r"more than the limit of 2e\+08 .*or --force"):
        F.budget.check_budget(long, SPEC_ROD, 3, DT, 100)
    n, total = F.budget.check_budget(clean, SPEC_ROD, 3, DT, 100)
    assert n == len(T) - 1 and total == n * (100 * 4 + 1 + 12)
    proc = rodrun("fit", spec, data, "--params", THREE, "--set", "sim.dt=1e-12", "--out", tmp_path / "fit",
                  cwd=tmp_path)
    assert proc.returncode == 2 and "integration steps, more than the limit" in proc.stderr, proc.stderr
    assert not (tmp_path / "fit").exists()


def test_data_rows_are_capped(tmp_path, clean, monkeypatch):
    path = F.write_csv(clean, tmp_path / "d.csv")
    monkeypatch.setattr(F.data, "MAX_ROWS", 100)
    with pytest.raises(DataError, match=r"fit data .*: more than 100 data rows \(line 102\), the limit of this input"):
        F.load_data(path)


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_stops_the_fit_with_nothing_written(tmp_path, files, sig):
    import signal
    import subprocess
    import sys
    import time

    spec, data = files
    out = tmp_path / "fit"
    proc = subprocess.Popen([sys.executable, "-m", "rodrun", "fit", str(spec), str(data), "--params", THREE,
                             "--set", "sim.dt=2e-6", "--out", str(out)], cwd=tmp_path, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while not (out / ".fit.claim").exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.5)  # inside the fit's simulations
        proc.send_signal(getattr(signal, sig))
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    assert stderr.strip().startswith("interrupted:") and len(stderr.strip().splitlines()) == 1, stderr
    assert not out.exists()  # the directory the fit made is gone: no "{}" fit.json, no claim


def test_force_replaces_a_previous_fit(tmp_path, files):
    spec, data = files
    out = tmp_path / "fit"
    out.mkdir()
    (out / "fit.json").write_text("{}")
    (out / "fitted.yaml").write_text("stale: true\n")
    (out / "notes.txt").write_text("mine")
    proc = rodrun("fit", spec, data, "--params", THREE, "--out", out, "--max-evaluations", "1", "--force",
                  cwd=tmp_path)
    assert proc.returncode == 3, proc.stderr
    assert json.loads((out / "fit.json").read_text())["converged"] is False
    assert not (out / "fitted.yaml").exists() and (out / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == ["fit.json", "fit.png", "notes.txt"]


def test_a_long_file_is_refused_before_it_is_parsed(tmp_path, monkeypatch):
    """More rows than the limit (here 1,000 for 20,000 lines): refused by counting lines, without the
    whole file's cells parsed (a 1e7-row CSV took 60 s and 7.5 GB; now 6.6 s and 0.53 GB, measured)."""
    import rodrun.profiles as P

    path = tmp_path / "long.csv"
    path.write_text("t,u1,u2,x10,y10\n" + "".join(f"{i * 1e-3!r},0,0,0,0.275\n" for i in range(20_000)))
    monkeypatch.setattr(F.data, "MAX_ROWS", 1_000)
    parsed = []
    monkeypatch.setattr(P, "_number", lambda cell: parsed.append(cell) or float(cell))
    with pytest.raises(DataError, match=r"more than 1000 data rows \(line 1002\)"):
        F.load_data(path)
    assert not parsed
