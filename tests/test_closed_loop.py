"""Closed loop (issue 4): the paper's experiments reproduced, and the loop's options.

Paper runs are 2 s at dt = 1e-4 (20,000 ticks); each is simulated once per
session (module-scoped fixtures) and shared by the assertions.
Bounds (issue 4): tip error RMS over [0.3, 2] s <= 0.5 mm, max <= 1.0 mm.
"""

from __future__ import annotations

import numpy as np
import pytest

from rodrun.control import PD, SlidingMode
from rodrun.errors import SpecError
from rodrun.experiment import Disturbance, Explicit, Output, Sensors, replace
from rodrun.model import RodParams
from rodrun.paper import paper_experiment
from rodrun.references import Circle, Setpoint
from rodrun.sim import simulate

WINDOW = 0.3
PD_PAPER = PD(kp=1600.0, kd=80.0)  # critically damped at 40 rad/s


def tip_error(res, t0=WINDOW):
    t = res.channels["/output"]["t"]
    e = np.linalg.norm(res.channels["/output"]["error"], axis=1)
    w = t >= t0
    return t, e, w


def rms_max(res, t0=WINDOW):
    _, e, w = tip_error(res, t0)
    return float(np.sqrt(np.mean(e[w] ** 2))), float(e[w].max())


@pytest.fixture(scope="module")
def circle():
    return simulate(paper_experiment("circle"))


@pytest.fixture(scope="module")
def line():
    return simulate(paper_experiment("line"))


@pytest.mark.parametrize("task", ["circle", "line"])
def test_paper_tracking(task, circle, line):
    res = {"circle": circle, "line": line}[task]
    assert res.end.status == "completed"
    assert res.end.sim_time == pytest.approx(2.0)
    rms, mx = rms_max(res)
    print(f"{task}: RMS {rms * 1e3:.3f} mm, max {mx * 1e3:.3f} mm")
    assert rms <= 0.5e-3
    assert mx <= 1.0e-3
    # the error stays below 1 mm after 0.3 s (checked at every tick, not just on average)
    _, e, w = tip_error(res)
    assert np.all(e[w] < 1e-3)


def test_result_carries_every_channel(circle):
    ch = circle.channels
    T = len(ch["/plant"]["t"])
    assert T == 20000
    assert ch["/plant"]["x"].shape == (T, 21)
    assert ch["/estimate"]["theta"].shape == (T, 20)
    assert ch["/control"]["J"].shape == (T, 4)
    assert ch["/sensors"]["position"].shape == (T, 2)
    # the sensors see the plant tip, noiselessly
    np.testing.assert_array_equal(ch["/sensors"]["position"][:, 0], ch["/plant"]["x"][:, -1])
    # torque peak of the transient is visible in the log (consistent form: large, brief)
    u = np.abs(ch["/control"]["u"])
    assert u.max() > 20.0


def test_observer_bounded_not_vanishing_under_mismatch(circle):
    """Paper: the estimate does not converge under mismatch, but stays bounded."""
    ch = circle.channels
    d = np.hypot(ch["/plant"]["x"] - ch["/estimate"]["x"], ch["/plant"]["y"] - ch["/estimate"]["y"])
    late = ch["/plant"]["t"] >= 1.0
    assert np.all(np.isfinite(d))
    assert d[late].max() < 0.05  # bounded: well below the rod length (0.275 m)
    assert d[late].mean() > 1e-4  # but not vanishing: > 0.1 mm on average


def test_observer_converges_without_mismatch():
    """Same model in plant and observer, no control input: the virtual springs pull the estimate in."""
    exp = paper_experiment("circle", mismatch=False, duration=1.0)
    exp = replace(exp, reference=Setpoint(point=(0.0, 0.275)), controller=replace(exp.controller, torque_limit=1e-12))
    res = simulate(exp)
    ch = res.channels
    d = np.hypot(ch["/plant"]["x"] - ch["/estimate"]["x"], ch["/plant"]["y"] - ch["/estimate"]["y"]).max(axis=1)
    assert d[0] > 0.01  # starts 0.3 rad off: centimetres at the tip
    assert d[-1] < 0.05 * d[0]
    # and monotone on average: each 0.2 s window is better than the last
    blocks = d[: len(d) // 5 * 5].reshape(5, -1).mean(axis=1)
    assert np.all(np.diff(blocks) < 0)


def test_pd_is_much_worse_or_unstable(circle):
    """Paper III-C: FBL + PD is not robust to the 10 % mismatch; SMC is (>= 10x better or PD diverges)."""
    smc_rms, _ = rms_max(circle)
    for form in ("consistent", "instantaneous"):
        res = simulate(paper_experiment("circle", outer=PD_PAPER, linearization=form))
        if res.end.status == "diverged":
            print(f"PD, {form}: diverged ({res.end.message})")
            continue
        rms, _ = rms_max(res)
        print(f"PD, {form}: RMS {rms * 1e3:.2f} mm = {rms / smc_rms:.0f}x SMC")
        assert rms >= 10 * smc_rms


def test_zoh_sampled_control_is_deterministic_and_held():
    exp = paper_experiment("circle", duration=0.05, rate_hz=2000.0)
    a, b = simulate(exp), simulate(exp)
    u = a.channels["/control"]["u"]
    assert len(a.channels["/control"]["t"]) == 100  # one sample per control tick (5 plant steps each)
    np.testing.assert_array_equal(u, b.channels["/control"]["u"])
    assert a.end.steps == 500


def test_torque_limit_and_lag():
    exp = paper_experiment("circle", duration=0.1, torque_limit=(5.0, 5.0), actuator_lag=0.01)
    res = simulate(exp)
    u_cmd, u = res.channels["/control"]["u_cmd"], res.channels["/control"]["u"]
    assert np.abs(u_cmd).max() <= 5.0 + 1e-12
    assert np.abs(u_cmd).max() == pytest.approx(5.0)  # the limit is reached in the transient
    assert np.all(u[0] == 0.0)  # lag: the actuator starts from rest
    assert np.abs(u - u_cmd).max() > 0.1


def test_noise_is_seeded():
    exp = replace(paper_experiment("circle", duration=0.02), sensors=Sensors(position_noise=1e-4, velocity_noise=5e-3))
    a, b = simulate(exp), simulate(exp)
    c = simulate(replace(exp, seed=1))
    za, zb, zc = (r.channels["/sensors"]["position"] for r in (a, b, c))
    np.testing.assert_array_equal(za, zb)
    assert not np.array_equal(za, zc)
    noise = za[:, 0] - a.channels["/plant"]["x"][:, -1]
    assert 0.5e-4 < noise.std() < 2e-4


def test_disturbance_moves_plant():
    base = paper_experiment("circle", duration=0.05)
    pushed = replace(base, disturbances=(Disturbance(node="tip", force=(0.5, 0.0), t_start=0.0, t_end=0.05),))
    a, b = simulate(base), simulate(pushed)
    assert np.abs(a.channels["/plant"]["x"][-1] - b.channels["/plant"]["x"][-1]).max() > 1e-5


def test_finer_plant_than_model():
    """A plant with N = 60 controlled by the N = 20 model; actuators at the same arc-length fractions."""
    exp = paper_experiment("circle", duration=0.3)
    res = simulate(replace(exp, plant=replace(exp.plant, N=60)))
    assert exp.resolved.plant.N == 20 and replace(exp, plant=replace(exp.plant, N=60)).resolved.plant.actuators == (60, 30)
    assert res.end.status == "completed"
    assert res.channels["/plant"]["x"].shape[1] == 61
    assert res.info.sensed_nodes_plant == (60,)


def test_tip_pose_output_three_actuators():
    exp = paper_experiment("circle", duration=0.05, mismatch=False)
    ref = Circle(center=(0.0, 0.24), radius=0.03, frequency=5.0, angle=np.pi / 2)
    exp = replace(exp, model=replace(exp.model, actuators=(20, 14, 7)), reference=ref,
                  controller=replace(exp.controller, output=Output(kind="tip_pose")))
    res = simulate(exp)
    assert res.end.status == "completed"
    assert res.channels["/control"]["J"].shape[1] == 9


def test_divergence_stops_cleanly():
    """An absurd gain blows the loop up: the run ends with status diverged and a time, no exception."""
    exp = paper_experiment("circle", duration=0.5, outer=SlidingMode(alpha=4e4, k=8e6, c=4e4))
    res = simulate(exp)
    assert res.end.status == "diverged"
    assert 0 < res.end.sim_time < 0.5
    assert "t =" in res.end.message
    for fields in res.channels.values():
        assert all(np.all(np.isfinite(v)) for v in fields.values())


def test_stop_callable_interrupts():
    """stop() is polled between blocks of ticks (rodrun.sim.BLOCK_SECONDS of simulated time each)."""
    from rodrun import sim

    calls = iter(range(10**9))
    res = simulate(paper_experiment("circle", duration=0.5), stop=lambda: next(calls) >= 3, record=True)
    assert res.end.status == "interrupted"
    assert len(res.channels["/plant"]["t"]) == 3 * round(sim.BLOCK_SECONDS / 1e-4)


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(rate_hz=3000.0), "whole number of plant steps"),
        (dict(rate_hz=-1.0), "rate_hz"),
        (dict(torque_limit=(0.0, 1.0)), "torque_limit"),
        (dict(actuator_lag=0.0), "actuator_lag"),
        (dict(output=Output(kind="tip_pose")), "tip_pose has 3 components but model.actuators has 2 links"),
        (dict(output=Output(kind="node_position", node=25)), "output.node"),
    ],
)
def test_invalid_controller_settings(change, match):
    """Every check runs when the experiment is built, before simulate() could start a sink."""
    exp = paper_experiment("circle", duration=0.01)
    with pytest.raises(SpecError, match=match):
        replace(exp, controller={**dict(exp.controller), **change})


def test_invalid_initial_and_sensing():
    exp = paper_experiment("circle", duration=0.01)
    with pytest.raises(SpecError, match="plant.initial.theta"):
        replace(exp, plant=replace(exp.plant, initial=Explicit(theta=(1.0, 2.0))))
    with pytest.raises(SpecError, match="sensed_nodes"):
        replace(exp, observer=replace(exp.observer, sensed_nodes=(0,)))


@pytest.mark.parametrize("N", [40, 80])
def test_finer_models_track_with_consistent_form(N):
    """Acceptance: the circle with model N = 40 and 80 at default settings meets the bounds."""
    res = simulate(paper_experiment("circle", N=N))
    rms, mx = rms_max(res)
    print(f"N = {N}: RMS {rms * 1e3:.3f} mm, max {mx * 1e3:.3f} mm")
    assert rms <= 0.5e-3 and mx <= 1.0e-3


def test_instantaneous_form_needs_smaller_steps_as_N_grows():
    """The paper's instantaneous linearization at N = 40, dt = 1e-4: loses the bounds (measured ~5.7 mm RMS),
    where the integrator-consistent form tracks at 0.055 mm (test above). Known fact of issue 4."""
    res = simulate(paper_experiment("circle", N=40, linearization="instantaneous"))
    rms, _ = rms_max(res)
    print(f"N = 40 instantaneous, dt = 1e-4: RMS {rms * 1e3:.2f} mm")
    assert rms > 1e-3


@pytest.mark.slow
def test_instantaneous_form_recovers_at_small_step():
    """... and recovers with a 4x smaller step (issue 4: 2.5e-5 s for ~0.1 mm)."""
    res = simulate(paper_experiment("circle", N=40, linearization="instantaneous", dt=2.5e-5))
    rms, mx = rms_max(res)
    print(f"N = 40 instantaneous, dt = 2.5e-5: RMS {rms * 1e3:.3f} mm")
    assert rms <= 0.5e-3 and mx <= 1e-3


def test_node_position_output_tracks_a_setpoint():
    """y = position of node 15 (not the tip), actuators on links 15 and 7, 10 % mismatch: the loop holds
    node 15 on a set-point 2 cm aside. (With an actuator distal of the output node, links 20 and 10,
    the same task diverges within 10 ms: a non-collocated output, whose zero dynamics the paper's
    passivity argument does not cover.)"""
    from rodrun.model import node_positions

    exp = paper_experiment("circle", duration=1.0)
    exp = replace(exp, model=replace(exp.model, actuators=(15, 7)))
    start = node_positions(exp.resolved.plant, np.full(20, np.pi / 2))[15]
    target = start + np.array([0.02, -0.005])
    exp = replace(exp, reference=Setpoint(point=tuple(target)),
                  controller=replace(exp.controller, output=Output(kind="node_position", node=15)),
                  observer=replace(exp.observer, sensed_nodes=(15, 20)))
    res = simulate(exp)
    assert res.end.status == "completed"
    y = res.channels["/output"]["y_true"]
    np.testing.assert_allclose(y[-1], target, atol=5e-5)
    np.testing.assert_array_equal(res.channels["/plant"]["x"][:, 15], y[:, 0])
