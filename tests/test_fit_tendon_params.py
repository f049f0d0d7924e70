"""A tendon's own fit parameters beyond a straight offset (rodrun.fit.tendon_params, issue 20 "Statics and
fitting"): converging and table routing offsets, and the k_t and pretension of displacement-driven tendons.

Synthetic static rows of a planar rod (N = 10, EI 0.12, rhoA 0.9, gravity along -y: the stiffness is then
seen apart from the tendons' moments) with two tendons, the second a straight one (-9 mm to the mid link),
along a slow closed loop of inputs; markers at the tip, the mid node and node 3. The plant's rows come from
the library's statics (rodrun.statics.solve with the routing, or rodrun.tendons.tendon_statics with the
pulls), each from the straight rod; the fit warm-starts every row from the previous one.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from conftest import invoke, one_line
from rodrun import fit as F

BASE = """name: troute
model:
  N: 10
  EI: 0.12
  rhoA: 0.9
  gravity: [0.0, -9.81]
  tendons:
    - TENDON
    - {offset: -0.009, end: mid}
"""
CONVERGING = "{offset: 0.015, routing: {kind: converging, end_offset: 0.006}}"
TABLE = "{routing: {kind: table, offset: [0.012, 0.016, 0.010, 0.007]}}"
DRIVE = "drive: {kind: displacement, k_t: 2000.0, pretension: 2.0}"
DISPLACEMENT = BASE.replace("- TENDON", "- {offset: 0.012, " + DRIVE + "}").replace(
    "- {offset: -0.009, end: mid}", "- {offset: -0.009, end: mid, drive: {kind: displacement, k_t: 1500.0}}")
NOISE = 1e-4  # m per coordinate


def spec_rod(text: str):
    from rodrun.spec import parse_spec

    return F.model_rod(parse_spec(yaml.safe_load(text), "test", rods_only=True), yaml.safe_load(text))


def inputs(n: int, scale=(3.0, 2.0), phase: float = 0.0) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n) + phase
    return np.stack([scale[0] * (1 - np.cos(2 * np.pi * s)), scale[1] * np.abs(np.sin(np.pi * s))], axis=1)


def plant_nodes(text: str, u: np.ndarray) -> np.ndarray:
    """(n, N+1, 2) node positions of each row's equilibrium: tensions through rodrun.statics.solve, pulls
    through rodrun.tendons.tendon_statics; each from the straight rod."""
    from rodrun.model import node_positions
    from rodrun.statics import solve
    from rodrun.tendons import tendon_statics

    rod = spec_rod(text)
    out = []
    for row in u:
        if rod.drive is None:
            sol = solve(rod.rod, u=row, routing=rod.routing)
            assert sol["converged"] and sol["residual"] < 1e-9
            out.append(sol["nodes"])
        else:
            out.append(node_positions(rod.rod, tendon_statics(rod.rod, rod.routing, displacements=row, drive=rod.drive)))
    return np.array(out)


def rows(u, nodes, noise: float = 0.0, rng=None) -> F.MeasuredData:
    N = nodes.shape[1] - 1
    markers = tuple(F.Marker(str(k), node=k) for k in (N, N // 2, 3))
    pos = nodes[:, [N, N // 2, 3]]
    if noise:
        pos = pos + noise * rng.standard_normal(pos.shape)
    return F.MeasuredData("rows", np.arange(len(u), dtype=float), u, markers, pos, np.ones(len(u), dtype=bool),
                          static=True)


def fit(text: str, data: F.MeasuredData, names: str, **kw) -> F.FitResult:
    rod = spec_rod(text)
    return F.fit_model(rod, data, F.parse_parameters(names, rod, data), predict=F.static.predictor(data.u),
                       discretization=kw.pop("discretization", False), **kw)


def write_rows(path, data: F.MeasuredData, input_unit: str = "", scale_u: float = 1.0) -> None:
    names = [f"u{k + 1}{input_unit}" for k in range(data.m)] + [f"{a}{m.label}[mm]" for m in data.markers
                                                                for a in "xy"]
    lines = [",".join(names)] + [",".join(repr(float(v)) for v in (*(scale_u * u), *(1e3 * p.ravel())))
                                 for u, p in zip(data.u, data.positions)]
    path.write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------- converging routing
CONV_PLANT = BASE.replace("TENDON", CONVERGING)
CONV_MODEL = BASE.replace("TENDON", "{offset: 0.012, routing: {kind: converging, end_offset: 0.008}}").replace(
    "EI: 0.12", "EI: 0.14")
BOTH = "model.EI,model.tendons.1.offset,model.tendons.1.routing.end_offset"


@pytest.fixture(scope="module")
def converging():
    u = inputs(20)
    return u, plant_nodes(CONV_PLANT, u)


@pytest.mark.parametrize("names, truth", [(BOTH, [0.12, 0.015, 0.006]),
                                          ("model.EI,model.tendons.1.routing.end_offset", [0.12, 0.006])])
def test_converging_offsets_recovered_without_noise(converging, names, truth):
    """Both end offsets of the linear profile (or only the one named, the other right in the model) and EI,
    to 1e-6 relative: the internal moment T r(s) changes along the rod, so the markers see both ends."""
    text = CONV_MODEL if "1.offset" in names else CONV_MODEL.replace("offset: 0.012", "offset: 0.015")
    res = fit(text, rows(*converging), names)
    assert res.converged, res.message
    np.testing.assert_allclose(res.value, truth, rtol=1e-6)


def test_converging_noise_within_three_standard_errors():
    rng = np.random.default_rng(5)
    u = inputs(40)
    res = fit(CONV_MODEL, rows(u, plant_nodes(CONV_PLANT, u), NOISE, rng), BOTH)
    assert res.converged, res.message
    assert np.all(np.abs(res.value - [0.12, 0.015, 0.006]) < 3.0 * res.stderr), (res.value, res.stderr)


def test_cli_writes_the_converging_offsets_and_reports_the_bias(converging, tmp_path):
    write_rows(tmp_path / "rows.csv", rows(*converging))
    (tmp_path / "m.yaml").write_text(CONV_MODEL)
    r = invoke("fit", "--static", tmp_path / "m.yaml", tmp_path / "rows.csv", "--params", BOTH, "--out",
               tmp_path / "fit")
    assert r.exit_code == 0, r.output
    report = json.loads((tmp_path / "fit" / "fit.json").read_text())
    assert report["parameters"]["model.tendons.1.routing.end_offset"]["unit"] == "m"
    assert report["discretization"]["finer_N"] == 20
    from rodrun.spec import load_rods

    t = load_rods(tmp_path / "fit" / "fitted.yaml").model.tendons[0]
    assert t.routing.kind == "converging"
    np.testing.assert_allclose([t.offset, t.routing.end_offset], [0.015, 0.006], rtol=1e-6)


# ---------------------------------------------------------------- table routing
TABLE_PLANT = BASE.replace("TENDON", TABLE)


@pytest.fixture(scope="module")
def table():
    u = inputs(20)
    return u, plant_nodes(TABLE_PLANT, u)


def test_table_scale_recovered_and_written_back(table, tmp_path):
    """A table drawn 10 % small (every entry x 0.9): offset_scale 1/0.9 with EI to 1e-6, and fitted.yaml holds
    the plant's table."""
    small = TABLE_PLANT.replace("[0.012, 0.016, 0.010, 0.007]", "[0.0108, 0.0144, 0.009, 0.0063]").replace(
        "EI: 0.12", "EI: 0.14")
    write_rows(tmp_path / "rows.csv", rows(*table))
    (tmp_path / "m.yaml").write_text(small)
    names = "model.EI,model.tendons.1.routing.offset_scale"
    r = invoke("fit", "--static", tmp_path / "m.yaml", tmp_path / "rows.csv", "--params", names, "--out",
               tmp_path / "fit")
    assert r.exit_code == 0, r.output
    report = json.loads((tmp_path / "fit" / "fit.json").read_text())
    np.testing.assert_allclose([report["parameters"][n]["value"] for n in names.split(",")], [0.12, 1 / 0.9],
                               rtol=1e-6)
    from rodrun.spec import load_rods

    got = load_rods(tmp_path / "fit" / "fitted.yaml").model.tendons[0].routing.offset
    np.testing.assert_allclose(got, [0.012, 0.016, 0.010, 0.007], rtol=1e-6)


def test_table_entries_recovered(table):
    """Two entries of the table (the start's and the termination's) and EI from wrong starts, to 1e-6."""
    text = TABLE_PLANT.replace("[0.012, 0.016, 0.010, 0.007]", "[0.010, 0.016, 0.010, 0.009]").replace(
        "EI: 0.12", "EI: 0.14")
    names = "model.EI,model.tendons.1.routing.offset.1,model.tendons.1.routing.offset.4"
    res = fit(text, rows(*table), names)
    assert res.converged, res.message
    np.testing.assert_allclose(res.value, [0.12, 0.012, 0.007], rtol=1e-6)


# ---------------------------------------------------------------- displacement-driven tendons
D_MODEL = DISPLACEMENT.replace("k_t: 2000.0, pretension: 2.0", "k_t: 2600.0, pretension: 1.5").replace(
    "EI: 0.12", "EI: 0.14")
D_NAMES = "model.EI,model.tendons.1.drive.k_t,model.tendons.1.drive.pretension"


def pull_inputs(n: int, phase: float = 0.0) -> np.ndarray:
    """Pulls (m): tendon 1 0..8 mm, tendon 2 +-3 mm (released far enough to go slack)."""
    s = np.linspace(0.0, 1.0, n) + phase
    return np.stack([4e-3 * (1 - np.cos(2 * np.pi * s)), 3e-3 * np.sin(2 * np.pi * s)], axis=1)


@pytest.fixture(scope="module")
def pulls():
    u = pull_inputs(24)
    return u, plant_nodes(DISPLACEMENT, u)


def test_displacement_rows_are_the_tension_equilibria(pulls):
    """The plant's rows are what the drive says (an independent path): each pull's equilibrium is the
    tension-driven equilibrium at T = max(0, T0 + k_t (d + l - l0)) of its own shape, to 1e-9 m; the second
    tendon goes slack on some rows and the first is taut on all."""
    from rodrun.statics import solve
    from rodrun.tendons import path_lengths

    u, nodes = pulls
    rod = spec_rod(DISPLACEMENT)
    slack = 0
    for row, p in zip(u, nodes):
        theta = np.arctan2(np.diff(p[:, 1]), np.diff(p[:, 0]))
        T = rod.drive.tensions(path_lengths(rod.rod, rod.routing, theta)[0], row)
        slack += T[1] == 0.0
        assert T[0] > 0.1
        np.testing.assert_allclose(solve(rod.rod, u=T, routing=rod.routing)["nodes"], p, rtol=0, atol=1e-9)
    assert 0 < slack < len(u)


def test_k_t_and_pretension_recovered_without_noise(pulls):
    res = fit(D_MODEL, rows(*pulls), D_NAMES)
    assert res.converged, res.message
    np.testing.assert_allclose(res.value, [0.12, 2000.0, 2.0], rtol=1e-6)


def test_k_t_noise_within_three_standard_errors_and_validation_at_the_noise():
    """0.1 mm on three markers, 40 rows: EI, k_t, pretension within 3 stderr; on 40 held-out noisy rows the
    tip RMSE (Euclidean, 2D) is the noise's sqrt(2) sigma to 25 %."""
    rng = np.random.default_rng(11)
    u = pull_inputs(40)
    res = fit(D_MODEL, rows(u, plant_nodes(DISPLACEMENT, u), NOISE, rng), D_NAMES)
    assert res.converged, res.message
    assert np.all(np.abs(res.value - [0.12, 2000.0, 2.0]) < 3.0 * res.stderr), (res.value, res.stderr)
    u_val = pull_inputs(40, phase=0.29)
    val = rows(u_val, plant_nodes(DISPLACEMENT, u_val), NOISE, rng)
    rod = spec_rod(D_MODEL)
    report = F.static.validate(rod, F.parse_parameters(D_NAMES, rod), res.value, val)
    assert report["tip_rmse"] == pytest.approx(np.sqrt(2) * NOISE, rel=0.25)


def test_cli_fits_pulls_in_millimetres_and_writes_the_drive(pulls, tmp_path):
    """Pulls in mm by the header's unit (u1[mm]) or by --units mm; fitted.yaml carries k_t and the pretension
    (k_t given as E and area in the model becomes k_t)."""
    data = rows(*pulls)
    write_rows(tmp_path / "h.csv", data, "[mm]", 1e3)
    write_rows(tmp_path / "plain.csv", data, "", 1e3)
    model = D_MODEL.replace("k_t: 2600.0", "E: 2.0e+9, area: 3.0e-10")  # k_t = E area / l0, ~2200 N/m
    (tmp_path / "m.yaml").write_text(model)
    k0 = 2.0e9 * 3.0e-10 / spec_rod(model).drive.l0[0]
    for csv, extra in (("h.csv", ()), ("plain.csv", ("--units", "mm"))):
        out = tmp_path / f"fit_{csv}"
        r = invoke("fit", "--static", tmp_path / "m.yaml", tmp_path / csv, "--params", D_NAMES, "--out", out, *extra)
        assert r.exit_code == 0, r.output
        report = json.loads((out / "fit.json").read_text())
        assert report["parameters"]["model.tendons.1.drive.k_t"]["initial"] == pytest.approx(k0, rel=1e-12)
        got = [report["parameters"][n]["value"] for n in D_NAMES.split(",")]
        np.testing.assert_allclose(got, [0.12, 2000.0, 2.0], rtol=1e-6)
        from rodrun.spec import load_rods

        drive = load_rods(out / "fitted.yaml").model.tendons[0].drive
        assert drive.E is None and drive.area is None
        np.testing.assert_allclose([drive.k_t, drive.pretension], [2000.0, 2.0], rtol=1e-6)


# ---------------------------------------------------------------- refusals
@pytest.mark.parametrize("text, params, needles", [
    (TABLE_PLANT, "model.tendons.1.offset", ("model.tendons.1.offset", "table routing",
                                             "model.tendons.1.routing.offset.<j>")),
    (TABLE_PLANT, "model.tendons.1.routing.offset.5", ("model.tendons.1.routing.offset.5", "entries 1..4")),
    (TABLE_PLANT, "model.tendons.1.routing.offset_scale,model.tendons.1.routing.offset.2", ("overlap",)),
    (CONV_PLANT, "model.tendons.1.routing.offset_scale", ("offset_scale", "converging routing")),
    (CONV_PLANT, "model.tendons.2.drive.pretension", ("model.tendons.2.drive.pretension", "tension-driven")),
    (DISPLACEMENT, "model.tendons.2.drive.stiffness", ("model.tendons.2.drive.stiffness",
                                                       "not a fittable tendon parameter")),
])
def test_bad_tendon_parameters_exit_2_in_one_line(converging, tmp_path, text, params, needles):
    u, nodes = converging
    write_rows(tmp_path / "rows.csv", rows(u, nodes), "[mm]" if "displacement" in text else "", 1.0)
    (tmp_path / "m.yaml").write_text(text)
    r = invoke("fit", "--static", tmp_path / "m.yaml", tmp_path / "rows.csv", "--params", params, "--out",
               tmp_path / "fit")
    assert r.exit_code == 2, r.output
    one_line(r.stderr, *needles)
    assert not (tmp_path / "fit").exists()


@pytest.mark.parametrize("header, extra, needles", [
    ("", (), ("u1", "pull (a length) without a unit", "never guessed")),
    ("[mm]", ("--units", "m"), ("[mm] says its unit in the header", "unlike --units m")),
])
def test_pulls_without_units_exit_2(pulls, tmp_path, header, extra, needles):
    write_rows(tmp_path / "rows.csv", rows(*pulls), header, 1e3)
    (tmp_path / "m.yaml").write_text(D_MODEL)
    r = invoke("fit", "--static", tmp_path / "m.yaml", tmp_path / "rows.csv", "--params", D_NAMES, "--out",
               tmp_path / "fit", *extra)
    assert r.exit_code == 2, r.output
    one_line(r.stderr, *needles)


def test_a_length_unit_on_tensions_exits_2(converging, tmp_path):
    write_rows(tmp_path / "rows.csv", rows(*converging), "[mm]", 1.0)
    (tmp_path / "m.yaml").write_text(CONV_MODEL)
    r = invoke("fit", "--static", tmp_path / "m.yaml", tmp_path / "rows.csv", "--params", "model.EI", "--out",
               tmp_path / "fit")
    assert r.exit_code == 2, r.output
    one_line(r.stderr, "u1[mm]", "tensions (N)", "not lengths")
