"""Quasi-static fits (`rodrun fit --static`, issue 20; rodrun.fit.static).

The data are written from the closed form of the planar rod's equilibrium under point moments
(no gravity): joint j carries the sum of the moments on links j..N, so the link angles are
theta_j = theta_0 + (h / EI) sum_{i <= j} sum_{l >= i} u_l and the nodes follow eq. (6) -- an oracle
independent of rodrun.analysis's Newton continuation. Markers in millimetres (the header says so),
offset by a constant mocap frame shift (3, -2) mm.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import rodrun
from rodrun import fit as F
from rodrun.errors import DataError, ParameterError
from rodrun.model import RodParams

N = 10
TRUE = RodParams(EI=0.12, N=N, actuators=(N, N // 2))
SPEC = "name: st\nmodel: {EI: 0.14, N: 10, actuators: [10, 5]}\nobserver: {sensed_nodes: [10]}\n"
SHIFT = np.array([3e-3, -2e-3])  # m
PARAMS = "model.EI,markers.offset.x,markers.offset.y"


def closed_form(rod: RodParams, u: np.ndarray) -> np.ndarray:
    """(T, N + 1, 2) node positions of the equilibrium for moments u (T, 2) on links N and N/2."""
    moments = np.zeros((len(u), rod.N))
    for k, link in enumerate(rod.actuators):
        moments[:, link - 1] += u[:, k]
    joint = np.cumsum(moments[:, ::-1], axis=1)[:, ::-1]  # joint j: moments of links j..N
    theta = rod.base[2] + np.cumsum(joint * rod.h / rod.EI, axis=1)
    x = np.concatenate([np.zeros((len(u), 1)), rod.h * np.cumsum(np.cos(theta), axis=1)], axis=1)
    y = np.concatenate([np.zeros((len(u), 1)), rod.h * np.cumsum(np.sin(theta), axis=1)], axis=1)
    return np.stack([x, y], axis=2)


def write(path, u, unit="[mm]"):
    p = closed_form(TRUE, u) + SHIFT
    lines = [f"u1,u2,x10{unit},y10{unit},x5{unit},y5{unit}"]
    f = 1e3 if unit == "[mm]" or unit == "" else 1.0
    for row, q in zip(u, p):
        lines.append(",".join(repr(float(v)) for v in (*row, *(f * q[10]), *(f * q[5]))))
    path.write_text("\n".join(lines) + "\n")
    return path


def slow_motion(n: int, phase: float = 0.0) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    return np.stack([0.02 * np.sin(2 * np.pi * s + phase), 0.01 * np.cos(2 * np.pi * s + phase)], axis=1)


def test_static_fit_recovers_stiffness_and_marker_offset(tmp_path):
    data = F.load_static_data(write(tmp_path / "d.csv", slow_motion(40)))
    assert data.static and np.allclose(data.positions[0, 0], (closed_form(TRUE, slow_motion(1))[0, 10] + SHIFT))
    spec = RodParams(EI=0.14, N=N, actuators=(N, N // 2))
    params = F.parse_parameters(PARAMS, spec, data)
    res = F.fit_model(spec, data, params, predict=F.static.predictor(data.u))
    assert res.converged, res.message
    np.testing.assert_allclose(res.value, [0.12, *SHIFT], rtol=1e-7, atol=1e-10)
    assert res.rms_residual < 1e-10 and res.discretization is not None
    val = F.load_static_data(write(tmp_path / "v.csv", slow_motion(15, phase=1.0)))
    v = F.static.validate(spec, params, res.value, val)
    assert v["rows"] == 15 and v["tip_marker"] == "10" and v["tip_rmse"] < 1e-9 and v["failed_row"] is None
    v0 = F.static.validate(spec, params, np.array([0.14, 0.0, 0.0]), val)  # the unfitted model is mm off
    assert v0["tip_rmse"] > 1e-3


def test_cli_static_fit_with_validation(tmp_path):
    spec = tmp_path / "s.yaml"
    spec.write_text(SPEC)
    data, val = write(tmp_path / "d.csv", slow_motion(30)), write(tmp_path / "v.csv", slow_motion(10, 2.0))
    proc = rodrun("fit", "--static", spec, data, "--params", PARAMS, "--validate", val, "--out", tmp_path / "f",
                  cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "validation on" in proc.stdout and "tip RMSE" in proc.stdout
    report = json.loads((tmp_path / "f" / "fit.json").read_text())
    assert report["parameters"]["model.EI"]["value"] == pytest.approx(0.12, rel=1e-7)
    assert report["validation"]["tip_rmse"] < 1e-9 and report["data"]["kind"].startswith("static")
    assert "markers.offset.x" in (tmp_path / "f" / "fitted.yaml").read_text()  # reported in the header


def test_units_are_never_guessed(tmp_path):
    bare = write(tmp_path / "bare.csv", slow_motion(5), unit="")
    with pytest.raises(DataError, match=r"column x10 has no unit: write it in the header .* --units mm\|m"):
        F.load_static_data(bare)
    a = F.load_static_data(bare, units="mm")
    b = F.load_static_data(write(tmp_path / "mm.csv", slow_motion(5)))
    np.testing.assert_array_equal(a.positions, b.positions)
    with pytest.raises(DataError, match="unlike --units m"):
        F.load_static_data(tmp_path / "mm.csv", units="m")
    with pytest.raises(DataError, match="static data have no time column"):
        (tmp_path / "t.csv").write_text("t,u1,u2,x10[m],y10[m]\n0,0,0,0,0.275\n")
        F.load_static_data(tmp_path / "t.csv")


def test_parameters_the_statics_cannot_see_are_refused():
    rod = RodParams(N=N, actuators=(N, N // 2))
    for name, needle in (("model.BI", "does not enter the statics"), ("model.rhoA", "only through gravity")):
        with pytest.raises(ParameterError, match=needle):
            F.static.check_static_parameters(F.parse_parameters(name, rod), rod)
    F.static.check_static_parameters(F.parse_parameters("model.rhoA", rod.replace(gravity=(0.0, -9.81))),
                                     rod.replace(gravity=(0.0, -9.81)))


def test_the_warm_start_follows_the_same_equilibria_as_cold_solves():
    """Rows solved warm (each from the previous one) equal the closed form (no gravity) to 1e-12 m."""
    u = slow_motion(20)
    model = F.ModelState(TRUE, np.ones(2), np.zeros(2))
    pos, failed = F.static.static_markers(model, u, [F.Marker("10", node=10), F.Marker("@0.55", fraction=0.55)])
    exact = closed_form(TRUE, u)
    assert failed is None
    np.testing.assert_allclose(pos[:, 0], exact[:, 10], rtol=0, atol=1e-12)
    np.testing.assert_allclose(pos[:, 1], 0.5 * (exact[:, 5] + exact[:, 6]), rtol=0, atol=1e-12)


def test_the_static_budget_refuses_huge_fits_unless_forced():
    rows = F.MeasuredData("big", np.arange(10_000.0), np.zeros((10_000, 2)), (F.Marker("10", node=10),),
                          np.zeros((10_000, 1, 2)), np.ones(10_000, dtype=bool), static=True)
    with pytest.raises(Exception, match=r"equilibria, more than the limit of 2e\+06 .*or --force"):
        F.budget.check_static_budget(rows, 3, 100)
    assert F.budget.check_static_budget(rows, 3, 100, force=True) == 413 * 10_000
