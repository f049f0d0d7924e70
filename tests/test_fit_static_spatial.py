"""Quasi-static fits of spatial rods (rodrun fit --static, issue 20 "Statics and fitting"; rodrun.fit.rows).

Synthetic rows from the plant's own statics, solved independently of the fit's row solver: every row by
rodrun.statics.solve (rodrun.spatial.statics.static_equilibrium's load continuation from the straight rod),
a spatial rod of N = 8 links (EI 0.12, L 0.275 m, rhoA 0.9, gravity sideways along -y so that the stiffness
is seen apart from the tendons' moments T r) with three tendons at 90, -30 and 210 deg (the third to the
mid link), their tensions moving slowly along a closed loop. The model starts at EI 0.14 and tendon 1 at
10 mm (plant 12 mm); the mocap frame is shifted by (2, -1, 3) mm.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from conftest import invoke, one_line
from rodrun import fit as F
from rodrun.fit.rows import RowSolver

PLANT = """name: spstatic
model:
  kind: spatial
  N: 8
  EI: 0.12
  rhoA: 0.9
  rhoI: 2.0e-5
  gravity: [0.0, -9.81, 0.0]
  tendons:
    - {offset: 0.012, angle: 1.5707963267948966}
    - {offset: 0.010, angle: -0.5235987755982988}
    - {offset: 0.010, angle: 3.6651914291880923, end: mid}
"""
MODEL = PLANT.replace("EI: 0.12", "EI: 0.14").replace("offset: 0.012", "offset: 0.010")
TRUTH = {"model.EI": 0.12, "model.tendons.1.offset": 0.012, "markers.offset.x": 2e-3, "markers.offset.y": -1e-3,
         "markers.offset.z": 3e-3}
NAMES = "model.EI,model.tendons.1.offset"
FRAME = ",markers.offset.x,markers.offset.y,markers.offset.z"
NOISE = 1e-4  # m per coordinate


def spec_rod(text: str):
    from rodrun.spec import parse_spec

    return F.model_rod(parse_spec(yaml.safe_load(text), "test", rods_only=True), yaml.safe_load(text))


def truth(names: str) -> np.ndarray:
    return np.array([TRUTH[n] for n in names.split(",")])


def tensions(n: int, phase: float = 0.0) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n) + phase
    return np.stack([3.0 * (1 - np.cos(2 * np.pi * s)), 2.0 * np.abs(np.sin(np.pi * s)),
                     1.5 * np.sin(np.pi * s) ** 2], axis=1)


def plant_nodes(u: np.ndarray, text: str = PLANT) -> np.ndarray:
    """(n, N+1, 3): every row's equilibrium by rodrun.statics.solve (continuation from straight)."""
    from rodrun.statics import solve

    rod = spec_rod(text)
    out = []
    for T in u:
        sol = solve(rod.rod, u=T, routing=rod.routing)
        assert sol["converged"]
        out.append(sol["nodes"])
    return np.array(out)


def rows(u, nodes, shift=(0.0, 0.0, 0.0), noise=0.0, rng=None) -> F.MeasuredData:
    N = nodes.shape[1] - 1
    markers = (F.Marker(str(N), node=N), F.Marker(str(N // 2), node=N // 2))
    pos = nodes[:, [N, N // 2]] + np.asarray(shift)
    if noise:
        pos = pos + noise * rng.standard_normal(pos.shape)
    return F.MeasuredData("rows", np.arange(len(u), dtype=float), u, markers, pos, np.ones(len(u), dtype=bool),
                          static=True)


def write_rows(path, data: F.MeasuredData, mm: bool = True) -> None:
    unit = "[mm]" if mm else ""
    names = [f"u{k + 1}" for k in range(data.m)] + [f"{a}{m.label}{unit}" for m in data.markers for a in "xyz"]
    lines = [",".join(names)]
    for u, p in zip(data.u, data.positions):
        lines.append(",".join(repr(float(v)) for v in (*u, *((1e3 if mm else 1.0) * p.ravel()))))
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def clean():
    u = tensions(16)
    return u, plant_nodes(u)


def test_the_row_solver_is_the_library_statics(clean):
    """rodrun.fit.rows (chord Newton along the rows from the previous row's shape and Jacobian) finds the
    equilibria of rodrun.statics.solve (continuation from straight, every row): to 1e-10 m (the library's
    tolerance 1e-10 EI / L on the moments, times the compliance ~L^2 / EI), and with fewer Jacobians than rows."""
    u, nodes = clean
    rod = spec_rod(PLANT)
    model = F.ModelState(rod, np.ones(3), np.zeros(3))
    solver = RowSolver(rod.rod)
    qs, failed = F.static.spatial_rows(model, F.static.inputs_for(rod), u, solver=solver)
    assert failed is None and solver.counts["fallbacks"] == 1  # the first row only (from the straight rod)
    assert solver.counts["jacobians"] < len(u) + 4
    from rodrun.spatial.model import node_positions

    got = np.array([node_positions(rod.rod, q) for q in qs])
    assert np.ptp(got[:, -1], axis=0)[:2].min() > 2e-3  # the tip moves millimetres in x and y
    np.testing.assert_allclose(got, nodes, rtol=0, atol=1e-10)


def test_cli_recovers_a_spatial_tendon_robot_from_static_rows(clean, tmp_path):
    """rodrun fit --static on millimetre rows with a mocap frame shift: EI, tendon 1's offset and the 3D shift
    from EI 0.14, 10 mm, 0 to 1e-6 relative; --validate on other rows of the same motion: tip RMSE < 1e-9 m."""
    u, nodes = clean
    write_rows(tmp_path / "rows.csv", rows(u, nodes, truth(FRAME[1:])))
    u_val = tensions(6, phase=0.37)
    write_rows(tmp_path / "val.csv", rows(u_val, plant_nodes(u_val), truth(FRAME[1:])))
    (tmp_path / "m.yaml").write_text(MODEL)
    names = NAMES + FRAME
    r = invoke("fit", "--static", tmp_path / "m.yaml", tmp_path / "rows.csv", "--params", names, "--out",
               tmp_path / "fit", "--validate", tmp_path / "val.csv")
    assert r.exit_code == 0, r.output
    report = json.loads((tmp_path / "fit" / "fit.json").read_text())
    got = np.array([report["parameters"][n]["value"] for n in names.split(",")])
    np.testing.assert_allclose(got, truth(names), rtol=1e-6)
    assert report["validation"]["tip_rmse"] < 1e-9 and report["validation"]["rows"] == 6
    assert report["discretization"]["finer_N"] == 16
    assert "validation" in r.output and "tip RMSE" in r.output


@pytest.mark.slow  # 13 s: the planar static fit's noise test stays in the default suite
def test_noisy_rows_within_three_standard_errors_and_validation_at_the_noise(tmp_path):
    """0.1 mm per coordinate on two markers, 30 rows: EI, the offset and the 3D shift within 3 stderr; the
    held-out tip RMSE (Euclidean) is the noise's sqrt(3) sigma (the fitted model's own error is far below)."""
    rng = np.random.default_rng(21)
    u = tensions(30)
    data = rows(u, plant_nodes(u), truth(FRAME[1:]), NOISE, rng)
    rod = spec_rod(MODEL)
    names = NAMES + FRAME
    plist = F.parse_parameters(names, rod, data)
    res = F.fit_model(rod, data, plist, predict=F.static.predictor(data.u), discretization=False)
    assert res.converged, res.message
    assert np.all(np.abs(res.value - truth(names)) < 3.0 * res.stderr), (res.value, res.stderr)
    assert res.sigma == pytest.approx(NOISE, rel=0.15)
    u_val = tensions(40, phase=0.21)
    val = rows(u_val, plant_nodes(u_val), truth(FRAME[1:]), NOISE, rng)
    report = F.static.validate(rod, plist, res.value, val)
    assert report["failed_row"] is None
    # 40 rows: the RMS of |e| with e ~ N(0, sigma^2 I_3) is sqrt(3) sigma to ~11 % (1 / sqrt(2 x 40))
    assert report["tip_rmse"] == pytest.approx(np.sqrt(3) * NOISE, rel=0.25)


def test_the_bias_model_is_the_plant_at_2N():
    """Rows of an N = 16 plant (the same spec) fitted at N = 8: the fit's offset from the plant's values is the
    shift of its own discretization estimate (the chord re-fit at 2N: p_8 - p_16 = -shift), to 1e-3."""
    u = tensions(12)
    data = rows(u, plant_nodes(u, PLANT.replace("N: 8", "N: 16")))
    data = F.MeasuredData(data.source, data.t, data.u, tuple(F.Marker(m.label, node=int(m.label) // 2)
                                                             for m in data.markers), data.positions, data.measured,
                          static=True)  # nodes 16, 8 of the plant are nodes 8, 4 of the model
    rod = spec_rod(MODEL)
    res = F.fit_model(rod, data, F.parse_parameters(NAMES, rod, data), predict=F.static.predictor(data.u))
    assert res.converged and res.discretization.converged, res.message
    offset = res.value - truth(NAMES)
    assert np.all(np.abs(offset) > 1e-4 * np.abs(truth(NAMES)))  # a real bias
    np.testing.assert_allclose(offset, -res.discretization.shift, rtol=2e-3)


@pytest.mark.parametrize("params, needles", [
    ("model.BJ", ("model.BJ", "does not enter the statics")),
    ("model.rhoJ", ("model.rhoJ", "does not enter the statics")),
    ("markers.offset.w", ("'markers.offset.w'", "not a fittable parameter")),
])
def test_spatial_static_refusals_exit_2(clean, tmp_path, params, needles):
    u, nodes = clean
    write_rows(tmp_path / "rows.csv", rows(u, nodes))
    (tmp_path / "m.yaml").write_text(MODEL)
    r = invoke("fit", "--static", tmp_path / "m.yaml", tmp_path / "rows.csv", "--params", params, "--out",
               tmp_path / "fit")
    assert r.exit_code == 2, r.output
    one_line(r.stderr, *needles)
    assert not (tmp_path / "fit").exists()


def test_planar_rows_for_a_spatial_rod_exit_2(clean, tmp_path):
    u, nodes = clean
    lines = ["u1,u2,u3,x8[mm],y8[mm]"] + [",".join(repr(float(v)) for v in (*row, *(1e3 * p[-1, :2])))
                                           for row, p in zip(u, nodes)]
    (tmp_path / "flat.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "m.yaml").write_text(MODEL)
    r = invoke("fit", "--static", tmp_path / "m.yaml", tmp_path / "flat.csv", "--params", "model.EI", "--out",
               tmp_path / "fit")
    assert r.exit_code == 2, r.output
    one_line(r.stderr, "spatial rod", "x8,y8,z8")


MOMENTS = PLANT.split("  tendons:")[0].replace("spstatic", "spmoments")  # the rod with its default actuators
CONVERGING = PLANT.replace("{offset: 0.012, angle: 1.5707963267948966}",
                           "{offset: 0.012, angle: 1.5707963267948966, routing: {kind: converging, end_offset: 0.006}}")


@pytest.mark.parametrize("plant, model, names, truth, m", [
    (MOMENTS, MOMENTS.replace("EI: 0.12", "EI: 0.14"), "model.EI" + FRAME, [0.12, 2e-3, -1e-3, 3e-3], 4),
    (CONVERGING, CONVERGING.replace("EI: 0.12", "EI: 0.14").replace("end_offset: 0.006", "end_offset: 0.008"),
     "model.EI,model.tendons.1.offset,model.tendons.1.routing.end_offset", [0.12, 0.012, 0.006], 3),
])
def test_spatial_rows_of_moments_and_of_converging_tendons(plant, model, names, truth, m):
    """Follower moments on the default actuators (tip and mid, about d1 and d2; with the 3D frame shift), and a
    converging tendon's two end offsets: recovered from static rows of rodrun.statics.solve to 1e-6."""
    from rodrun.spec import parse_spec
    from rodrun.statics import solve

    s = np.linspace(0.0, 1.0, 14)
    if m == 4:
        u = 0.02 * np.stack([np.sin(2 * np.pi * s), np.cos(2 * np.pi * s) - 1, np.sin(np.pi * s), 0.5 * s], axis=1)
        rod = parse_spec(yaml.safe_load(plant), "t", rods_only=True).resolved.model
        fit_rod = parse_spec(yaml.safe_load(model), "t", rods_only=True).resolved.model
        section = parse_spec(yaml.safe_load(model), "t", rods_only=True).model
        nodes = np.array([solve(rod, u=row)["nodes"] for row in u])
        data = rows(u, nodes, truth[1:])
    else:
        u = tensions(14)
        data = rows(u, plant_nodes(u, plant))
        fit_rod, section = spec_rod(model), parse_spec(yaml.safe_load(model), "t", rods_only=True).model
    res = F.fit_model(fit_rod, data, F.parse_parameters(names, fit_rod, data), predict=F.static.predictor(data.u),
                      discretization=False, section=section)
    assert res.converged, res.message
    np.testing.assert_allclose(res.value, truth, rtol=1e-6)


DRIVEN = PLANT.replace("}\n", ", drive: {kind: displacement, k_t: 2000.0, pretension: 1.0}}\n")
D_NAMES = "model.tendons.1.drive.k_t,model.tendons.1.drive.pretension"


def test_spatial_pulls_rows_and_k_t_pretension_recovered():
    """Displacement-driven tendons on the spatial rod: the row solver (the drive's rank-m Jacobian part by
    Woodbury) finds rodrun.statics.solve's equilibria (continuation from straight, every row) to 1e-10 m, with
    tendon 3 slack on some rows; tendon 1's k_t and pretension recovered from 2600 N/m, 0.6 N to 1e-6."""
    from rodrun.spatial.model import node_positions
    from rodrun.statics import solve

    rod = spec_rod(DRIVEN)
    assert rod.drive is not None and rod.routing.spatial
    s = np.linspace(0.0, 1.0, 12)
    u = np.stack([4e-3 * (1 - np.cos(2 * np.pi * s)), 2e-3 * s, 2e-3 * np.sin(2 * np.pi * s)], axis=1)
    sols = [solve(rod.rod, u=row, routing=rod.routing, drive=rod.drive) for row in u]
    assert all(x["converged"] for x in sols) and 0 < sum(2 in x["slack"] for x in sols) < len(u)
    nodes = np.array([x["nodes"] for x in sols])
    qs, failed = F.static.spatial_rows(F.ModelState(rod, np.ones(3), np.zeros(3)), F.static.inputs_for(rod), u)
    assert failed is None
    np.testing.assert_allclose(np.array([node_positions(rod.rod, q) for q in qs]), nodes, rtol=0, atol=1e-10)
    model = spec_rod(DRIVEN.replace("k_t: 2000.0, pretension: 1.0}}\n    - {offset: 0.010, angle: -0.5",
                                    "k_t: 2600.0, pretension: 0.6}}\n    - {offset: 0.010, angle: -0.5", 1))
    assert model.drive.k_t[0] == 2600.0 and model.drive.k_t[1] == 2000.0
    data = rows(u, nodes)
    res = F.fit_model(model, data, F.parse_parameters(D_NAMES, model, data), predict=F.static.predictor(data.u),
                      discretization=False)
    assert res.converged, res.message
    np.testing.assert_allclose(res.value, [2000.0, 1.0], rtol=1e-6)
