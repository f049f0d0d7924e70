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
