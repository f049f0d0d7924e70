"""Static loads (top-level ``loads``) and disturbance moments in the closed loop (rodrun.stepper), both rod kinds.

Independent references: the static equilibrium of rodrun.statics (Newton on the static equations, a different
code path from the time integration) that a damped open-loop run with the same loads must settle to; and, for
the same arithmetic, a disturbance with the same force and moment over the whole run.
"""

from __future__ import annotations

import numpy as np
import pytest

from rodrun.spec import parse_spec
from rodrun.sim import simulate
from rodrun.statics import solve

OPEN = {"kind": "open_loop", "torque": {"kind": "constant", "level": [0.0]}}
PLANAR = {"N": 10, "BI": 0.02}  # heavier damping than the paper's rod: it settles within the run


def _settled(channels):
    pl = channels["/plant"]
    d = 3 if pl["z"].shape[1] else 2
    return np.stack([pl["x"][-1], pl["y"][-1]] + ([pl["z"][-1]] if d == 3 else []), axis=1)


def test_planar_static_loads_settle_to_the_statics_solution():
    loads = [{"at": "tip", "force": [0.4, 0.0], "moment": 0.01}, {"at": "mid", "force": [0.0, -0.3]}]
    exp = parse_spec({"model": PLANAR, "controller": OPEN, "reference": None, "loads": loads,
                      "sim": {"duration": 1.5, "dt": 1e-4}, "log": {"every": 100}})
    res = simulate(exp)
    assert res.end.status == "completed", res.end.message
    f, lm = exp.resolved.loads
    ref = solve(exp.resolved.plant, f_ext=f, l_ext=lm)
    assert ref["converged"]
    tip_def = np.linalg.norm(ref["nodes"][-1] - ref["nodes"][0] - [0.0, exp.resolved.plant.L])
    assert tip_def > 0.05 * exp.resolved.plant.L  # a real deflection, not the straight rod
    # residual motion after 1.5 s of the slowest mode's decay: well below 1e-6 m (measured 2e-9)
    assert np.max(np.abs(_settled(res.channels) - ref["nodes"])) < 1e-6


def test_a_load_is_a_disturbance_over_the_whole_run_bit_for_bit():
    """The same load rows through the two mechanisms of the tick: the same arithmetic."""
    load = {"force": [0.2, -0.1], "moment": 0.005}
    common = {"model": PLANAR, "controller": OPEN, "reference": None, "sim": {"duration": 0.02}}
    a = simulate(parse_spec({**common, "loads": [{"at": 7, **load}]})).channels
    b = simulate(parse_spec({**common, "disturbances": [{"node": 7, **load, "t_end": 1.0}]})).channels
    for fld in ("theta", "theta_dot", "x", "y"):
        assert np.array_equal(a["/plant"][fld], b["/plant"][fld]), fld
    assert not np.allclose(a["/plant"]["theta"][-1], a["/plant"]["theta"][0])


@pytest.mark.parametrize("bad, needle", [
    ({"force": [0.1, 0.0, 0.0]}, "disturbances[0].force: a planar rod takes 2 components"),
    ({"force": [0.1, 0.0], "moment": [0.0, 0.0, 1.0]}, "disturbances[0].moment: a planar rod takes a scalar"),
])
def test_planar_disturbance_shapes_are_checked(bad, needle):
    from rodrun.errors import SpecError

    with pytest.raises(SpecError) as e:
        parse_spec({"disturbances": [{"node": "tip", "t_end": 0.1, **bad}]})
    assert needle in str(e.value)


# ------------------------------------------------------------------ spatial rods in the closed-loop tick
SPATIAL = {"kind": "spatial", "N": 8, "rhoI": 2e-5, "BI": 0.02}


def test_spatial_open_loop_run_is_the_library_integration_bit_for_bit():
    """rodrun sim's tick (the rod-kernel contract) against rodrun.spatial.integrate.integrate_fixed (the
    library loop): the same step arithmetic, so equal bits over the whole run, with moments and a load."""
    from rodrun.spatial.integrate import integrate_fixed
    from rodrun.spatial.model import straight_state

    u = [0.02, -0.01, 0.004, 0.0]
    for method in ("ros2", "euler"):
        exp = parse_spec({"model": SPATIAL, "controller": {"kind": "open_loop", "torque": {"kind": "constant",
                                                                                         "level": u}},
                          "loads": [{"at": "tip", "force": [0.1, 0.0, -0.2], "moment": [0.0, 0.01, 0.003]}],
                          "sim": {"duration": 0.02, "method": method}})
        res = simulate(exp)
        assert res.end.status == "completed"
        rod = exp.resolved.plant
        f, lm = exp.resolved.loads
        q0, om0 = straight_state(rod)
        _, qs, oms = integrate_fixed(rod, q0, om0, 1e-4, 0.02, method, u=u, f_ext=f, l_ext=lm)
        pl = res.channels["/plant"]
        T = pl["quat"].shape[0]
        assert np.array_equal(pl["quat"], qs[:T].reshape(T, -1)), method
        assert np.array_equal(pl["omega"], oms[:T].reshape(T, -1)), method
        assert pl["theta"].shape == (T, 0)


def test_spatial_static_loads_settle_to_the_statics_solution():
    loads = [{"at": "tip", "force": [0.3, -0.2, 0.0], "moment": [0.0, 0.0, 0.004]}, {"at": "mid", "force": [0, 0.2, 0]}]
    exp = parse_spec({"model": {**SPATIAL, "gravity": [0.0, 0.0, -9.81]}, "loads": loads,
                      "sim": {"duration": 1.5}, "log": {"every": 100}})
    res = simulate(exp)
    assert res.end.status == "completed", res.end.message
    f, lm = exp.resolved.loads
    ref = solve(exp.resolved.plant, f_ext=f, l_ext=lm)
    assert ref["converged"]
    assert np.linalg.norm(ref["nodes"][-1] - [0.0, 0.0, exp.resolved.plant.L]) > 0.05 * exp.resolved.plant.L
    assert np.max(np.abs(_settled(res.channels) - ref["nodes"])) < 1e-6


@pytest.mark.parametrize("bad, needle", [
    ({"force": [0.1, 0.0]}, "disturbances[0].force: a spatial rod takes 3 components"),
    ({"force": [0.1, 0.0, 0.0], "moment": 1.0}, "disturbances[0].moment: a spatial rod takes [mx, my, mz]"),
])
def test_spatial_disturbance_shapes_are_checked(bad, needle):
    from rodrun.errors import SpecError

    with pytest.raises(SpecError) as e:
        parse_spec({"model": SPATIAL, "controller": {}, "disturbances": [{"node": "tip", "t_end": 0.1, **bad}]})
    assert needle in str(e.value)
