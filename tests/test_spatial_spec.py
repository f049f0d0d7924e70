"""The spatial spec section (rodrun.spatial.spec) and the statics entry point for both kinds."""

import math

import numpy as np
import pytest
from pydantic import ValidationError

from rodrun.analysis import static_equilibrium as planar_equilibrium
from rodrun.errors import ConvergenceError, SpecError
from rodrun.model import RodParams, node_positions
from rodrun.spatial.spec import SpatialModel
from rodrun.statics import require_converged, solve


def test_defaults_follow_the_issue():
    m = SpatialModel(rhoI=1e-5)
    c = m.derived()
    assert c["EI1"] == c["EI2"] == RodParams().EI
    assert c["GJ"] == pytest.approx(c["EI1"] / 1.3)
    assert c["BJ"] == pytest.approx(c["BI"] * c["GJ"] / c["EI1"])
    assert c["rhoJ"] == pytest.approx(2e-5)
    rod = m.rod()
    assert rod.m == 4 and [lk for lk, _ in rod.actuators] == [20, 20, 10, 10]


def test_rhoJ_zero_names_it():
    with pytest.raises(SpecError, match="rhoJ"):
        SpatialModel().rod()  # planar default rhoI = 0, so rhoJ = 0
    with pytest.raises(SpecError, match="rhoJ"):
        SpatialModel(rhoI=1e-5, rhoJ=0.0).rod()


def test_section_derives_constants():
    sec = {"E": 2e6, "nu": 0.5 - 1e-9, "density": 1100.0, "outer_radius": 0.01, "inner_radius": 0.004}
    with pytest.raises(ValidationError):
        SpatialModel(section={**sec, "nu": 0.5})
    m = SpatialModel(section={"E": 2e6, "nu": 0.3, "density": 1100.0, "outer_radius": 0.01, "inner_radius": 0.004})
    c = m.derived()
    I = math.pi / 4 * (0.01 ** 4 - 0.004 ** 4)  # noqa: E741
    assert c["EI1"] == pytest.approx(2e6 * I)
    assert c["GJ"] == pytest.approx(2e6 / 2.6 * 2 * I)
    assert c["rhoA"] == pytest.approx(1100 * math.pi * (0.01 ** 2 - 0.004 ** 2))
    assert c["rhoJ"] == pytest.approx(2 * c["rhoI"])
    assert SpatialModel(section={"E": 2e6, "nu": 0.3, "density": 1100.0, "outer_radius": 0.01}, EI=0.5).derived()["EI1"] == 0.5
    with pytest.raises(SpecError, match="nu and G"):
        SpatialModel(section={"E": 2e6, "density": 1.0, "outer_radius": 0.01}).rod()


def test_pair_actuators_base():
    m = SpatialModel(EI=(0.1, 0.2), rhoI=1e-5, N=10, base={"direction": [1, 0, 0]},
                     actuators=[{"at": "tip", "axes": ["d3"]}, {"at": 0.5, "axes": [[0, 1, 1]]}])
    rod = m.rod()
    assert (rod.EI1, rod.EI2) == (0.1, 0.2)
    assert rod.actuators[0] == (10, (0.0, 0.0, 1.0)) and rod.actuators[1][0] == 5
    assert np.allclose(rod.base_matrix[:, 0], [0, 0, 1])
    with pytest.raises(ValidationError):
        SpatialModel(kind="spatial", bogus=1)
    with pytest.raises(SpecError, match="actuators"):
        SpatialModel(rhoI=1e-5, actuators=[{"at": 99}]).rod()


def test_statics_entry_point_both_kinds():
    planar = RodParams(N=20, gravity=(0.0, -9.81))
    r = require_converged(solve(planar, u=np.array([0.02, -0.01])))
    want = node_positions(planar, planar_equilibrium(planar, np.array([0.02, -0.01])))
    assert np.allclose(r["nodes"], want) and r["nodes"].shape == (21, 2) and r["residual"] < 1e-9
    assert r["iterations"] > 0 and np.allclose(r["s"], planar.h * np.arange(21))
    rod = SpatialModel(rhoI=1e-5, gravity=(0.0, -9.81, 0.0)).rod()
    r = require_converged(solve(rod, u=np.array([0.02, 0.0, -0.01, 0.0])))
    assert r["nodes"].shape == (21, 3) and r["residual"] < 1e-9
    bad = solve(SpatialModel(rhoI=1e-5, N=6).rod(), u=np.array([60.0, 60.0, -90.0, 90.0]))
    assert not bad["converged"] and bad["residual"] > 1.0  # the full-load equations are far from satisfied
    with pytest.raises(ConvergenceError, match="did not converge") as e:
        require_converged(bad)
    assert e.value.exit_code == 3


def test_loads_map_to_arrays_for_both_kinds():
    from rodrun.spatial.spec import Load, load_arrays

    rod = SpatialModel(rhoI=1e-5, N=10).rod()
    loads = [Load(at="tip", force=(0.0, 0.1, 0.2), moment=(0.01, 0.0, 0.0)), Load(at="mid", force=(1.0, 0.0, 0.0)),
             Load(at=1.0, force=(0.0, 0.0, 0.1))]
    f, lm = load_arrays(loads, rod)
    assert np.allclose(f[9], [0.0, 0.1, 0.3]) and np.allclose(f[4], [1.0, 0, 0]) and np.allclose(lm[9], [0.01, 0, 0])
    assert np.abs(f).sum() == pytest.approx(1.4) and np.abs(lm).sum() == pytest.approx(0.01)
    planar = RodParams(N=10)
    f2, l2 = load_arrays([Load(at=3, force=(0.5, -0.5), moment=0.02)], planar)
    assert f2.shape == (10, 2) and np.allclose(f2[2], [0.5, -0.5]) and l2[2] == 0.02 and l2.sum() == 0.02
    with pytest.raises(SpecError, match=r"loads\[0\].force"):
        load_arrays([Load(at="tip", force=(1.0, 2.0))], rod)
    with pytest.raises(SpecError, match=r"loads\[0\].moment"):
        load_arrays([Load(at="tip", force=(1.0, 2.0), moment=(0.0, 0.0, 1.0))], planar)
    # the statics of the mapped loads: a tip force and moment held by the rod
    res = require_converged(solve(rod, f_ext=f, l_ext=lm))
    assert res["residual"] < 1e-9 and res["nodes"][-1, 2] < rod.L
