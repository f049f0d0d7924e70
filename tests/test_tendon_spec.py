"""model.tendons / plant.tendons in the experiment schema (issue 20, CLARIFICATIONS "Tendons")."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from rodrun import tendons as td
from rodrun.cli import app
from rodrun.errors import ParameterError, SpecError
from rodrun.spec import parse_spec
from rodrun.model import node_positions

OPEN = {"kind": "open_loop", "torque": {"kind": "constant", "level": [0.0]}}


def experiment(tendons, plant=None, controller=OPEN, N=10, sim=None, **model):
    return parse_spec({"model": {"N": N, "tendons": tendons, **model}, "plant": plant or {}, "controller": controller,
                       **({} if sim is None else {"sim": sim})})


def test_tendons_are_the_inputs_in_list_order():
    exp = experiment([{"offset": 0.01, "limits": [0.5, 20.0]},
                      {"offset": -0.01, "end": "mid", "routing": {"kind": "converging", "end_offset": -0.004}},
                      {"start": 2, "end": 8, "routing": {"kind": "table", "offset": [0.0, 0.005, 0.0]}}],
                     controller={**OPEN, "torque": {"kind": "constant", "level": [1.0, 2.0, 0.0]}})
    res = exp.resolved
    R = res.tendons_model
    assert res.m == 3 and R.m == 3
    np.testing.assert_array_equal(R.first, [0, 0, 2])
    np.testing.assert_array_equal(R.last, [10, 5, 8])
    np.testing.assert_allclose(R.offsets[1, :6], np.linspace(-0.01, -0.004, 6), rtol=1e-15)
    np.testing.assert_allclose(R.offsets[2, 2:9], [0, 1 / 600, 1 / 300, 0.005, 1 / 300, 1 / 600, 0], atol=1e-17)
    np.testing.assert_array_equal(R.limits, [[0.5, 20.0], [0.0, np.inf], [0.0, np.inf]])
    summary = res.summary()
    assert summary["model.tendons"][0] == {"points": "0..10", "offsets_m": [0.01] * 11, "limits_N": [0.5, 20.0],
                                            "drive": "tension"}
    assert summary["model.actuators"] == "the tendons"


def test_plant_has_the_model_tendons_at_the_same_fractions_unless_it_says_otherwise():
    tendons = [{"offset": 0.01, "start": 2, "end": 8}, {"offset": -0.01, "end": 0.5}]
    res = experiment(tendons, plant={"N": 20}, controller={**OPEN, "torque": {"kind": "constant", "level": [1.0, 1.0]}}).resolved
    np.testing.assert_array_equal(res.tendons_plant.first, [4, 0])
    np.testing.assert_array_equal(res.tendons_plant.last, [16, 10])
    res = experiment(tendons, plant={"tendons": [{"offset": 0.012, "end": 9}, {"offset": -0.01}]},
                     controller={**OPEN, "torque": {"kind": "constant", "level": [1.0, 1.0]}}).resolved
    np.testing.assert_array_equal(res.tendons_plant.last, [9, 10])
    assert res.tendons_plant.offsets[0, 3] == 0.012


def test_segments_shorthand_expands_segment_major():
    res = experiment([{"kind": "segments", "segments": [0.5, "tip"], "offsets": [0.01, -0.01], "limits": [1.0, 30.0]}],
                     controller={**OPEN, "torque": {"kind": "constant", "level": [0.0]}}).resolved
    R = res.tendons_model
    np.testing.assert_array_equal(R.last, [5, 5, 10, 10])
    np.testing.assert_array_equal(R.first, [0, 0, 0, 0])
    np.testing.assert_array_equal(R.offsets[:, 1], [0.01, -0.01, 0.01, -0.01])
    np.testing.assert_array_equal(R.limits[:, 0], 1.0)


def test_segments_shorthand_refuses_segment_ends_out_of_order():
    for segments in (["tip", "mid"], [0.5, 0.5]):
        with pytest.raises(SpecError, match=r"model.tendons\[0\].segments: the segment ends must run base to tip"):
            experiment([{"kind": "segments", "segments": segments, "offsets": [0.01]}],
                       controller={**OPEN, "torque": {"kind": "constant", "level": [0.0]}})


@pytest.mark.parametrize("tendons, plant, message", [
    ([{"offset": 0.01, "routing": {"kind": "helical", "turns": 1.0}}], None,
     "model.tendons[0].routing: helical routing needs a spatial rod"),
    ([{"offset": 0.01, "angle": 0.5}], None, "model.tendons[0].angle: the angle is for spatial rods"),
    ([{"offset": 0.01, "start": 6, "end": 4}], None, "model.tendons[0]: start 6 must lie before end 4"),
    ([{"offset": 0.01, "end": "base"}], None, "model.tendons[0].end: 'base' is only a start"),
    ([{"offset": 0.01, "end": 12}], None, "model.tendons[0].end: 12 is not in 1..N = 1..10"),
    ([{"routing": {"kind": "straight"}}], None, "offset: straight routing needs an offset"),
    ([{"offset": 0.01, "routing": {"kind": "table", "offset": [0.0, 0.1]}}], None, "table routing takes its offsets"),
    ([{"offset": 0.01, "limits": [5.0, 2.0]}], None, "T_max 2.0 N must exceed T_min 5.0 N"),
    ([{"offset": 0.01, "limits": [-1.0, 2.0]}], None, "greater than or equal to 0"),
    ([{"offset": 0.01}], {"tendons": [{"offset": 0.01}, {"offset": -0.01}]}, "plant.tendons: 2 tendons but model.tendons has 1"),
])
def test_bad_tendons_name_the_field(tendons, plant, message):
    with pytest.raises(SpecError, match=message.replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")):
        experiment(tendons, plant)


def test_torque_limits_do_not_apply_to_tendons_and_profiles_count_tendons():
    with pytest.raises(SpecError, match="tendon inputs have their own limits"):
        experiment([{"offset": 0.01}], controller={**OPEN, "torque_limit": 1.0})
    with pytest.raises(SpecError, match="level has 3 values, the rod has 1 actuators"):  # one per tendon
        experiment([{"offset": 0.01}], controller={**OPEN, "torque": {"kind": "constant", "level": [1.0, 2.0, 3.0]}})


def test_plant_statics_from_the_spec_routing():
    """The resolved plant routing plugs into the tendon statics: the arc of curvature T r / EI."""
    res = experiment([{"offset": 0.01}], N=40, EI=0.14, L=0.275).resolved
    th = td.tendon_statics(res.plant, res.tendons_plant, tensions=[10.0])
    np.testing.assert_allclose(np.diff(th, prepend=res.plant.base[2]), 10.0 * 0.01 / res.plant.k, rtol=2e-3)
    assert node_positions(res.plant, th)[-1][0] < 0  # counterclockwise from the +y base: toward -x


def test_actuator_statics_takes_the_inputs_in_actuator_order():
    res = experiment([{"offset": 0.01}, {"offset": -0.01, "end": "mid"}], N=20,
                     controller={**OPEN, "torque": {"kind": "constant", "level": [0.0, 0.0]}}).resolved
    th = td.actuator_statics(res.plant, [4.0, 2.0], res.tendons_plant)
    np.testing.assert_array_equal(th, td.tendon_statics(res.plant, res.tendons_plant, tensions=[4.0, 2.0]))
    np.testing.assert_array_equal(td.actuator_statics(res.plant, None, res.tendons_plant), res.plant.base[2])
    with pytest.raises(ParameterError, match="tensions must be >= 0 N"):
        td.actuator_statics(res.plant, [4.0, -2.0], res.tendons_plant)
    with pytest.raises(ParameterError, match="needs 2 finite values"):
        td.actuator_statics(res.plant, [4.0], res.tendons_plant)
    moments = parse_spec({"model": {"N": 20}}).resolved  # point moments: tip and mid
    th = td.actuator_statics(moments.plant, [0.01, 0.0])
    np.testing.assert_allclose(np.diff(th, prepend=moments.plant.base[2]), 0.01 / moments.plant.k, rtol=1e-9)


def test_a_tendon_rod_without_a_controller_runs_open_loop_with_zero_tensions():
    exp = parse_spec({"model": {"N": 10, "tendons": [{"offset": 0.01}, {"offset": -0.01}]}})
    assert exp.controller.kind == "open_loop" and exp.reference is None
    np.testing.assert_array_equal(exp.resolved.torque_profile.sample(np.array([0.0, 1.0])), 0.0)
    with pytest.raises(SpecError, match="controller.beta: must be > 0 with tendon inputs"):
        parse_spec({"model": {"tendons": [{"offset": 0.01}, {"offset": -0.01}]}, "controller": {"beta": 0.0}})


def test_set_walks_into_tendons(tmp_path):
    from rodrun.spec import load

    spec = tmp_path / "t.yaml"
    spec.write_text("model:\n  N: 10\n  tendons:\n    - {offset: 0.01}\n    - {kind: segments, segments: [mid], "
                    "offsets: [0.01, -0.01]}\ncontroller: {kind: open_loop, torque: {kind: constant, level: [0.0]}}\n")
    exp, _ = load(spec, ["model.tendons[0].routing.kind=converging", "model.tendons[0].routing.end_offset=0.002",
                         "model.tendons[1].offsets=[0.02, -0.02]"])
    R = exp.resolved.tendons_model
    np.testing.assert_allclose(R.offsets[0], np.linspace(0.01, 0.002, 11), rtol=1e-15)
    np.testing.assert_array_equal(R.offsets[1:, 1], [0.02, -0.02])
    with pytest.raises(SpecError, match=r"model\.tendons\[0\]\.foo is not a spec field"):
        load(spec, ["model.tendons[0].foo=1"])


def test_validate_prints_the_routing_and_sim_runs_one_tendon_with_two_outputs(tmp_path):
    spec = tmp_path / "t.yaml"
    spec.write_text("model:\n  N: 4\n  tendons:\n    - {offset: 0.01, end: 3}\ncontroller:\n  kind: open_loop\n"
                    "  torque: {kind: constant, level: [1.0]}\nsim: {duration: 0.01}\n")
    out = CliRunner().invoke(app, ["validate", str(spec)], catch_exceptions=False)
    assert out.exit_code == 0, out.output
    assert "#   - points: 0..3\n#     offsets_m: [0.01, 0.01, 0.01, 0.01]\n" in out.output
    run_dir = tmp_path / "run"  # one tendon (nu = 1), output tip_position (m = 2): the channel table has both sizes
    out = CliRunner().invoke(app, ["sim", str(spec), "--out", str(run_dir)], catch_exceptions=False)
    assert out.exit_code == 0, out.output
    from rodrun.log import read_run

    run = read_run(run_dir / "run.mcap")
    assert run.info.inputs == 1 and run.info.m == 2
    assert run.channels["/control"]["u"].shape == (100, 1) and run.channels["/control"]["J"].shape == (100, 2)
    assert np.all(run.channels["/control"]["u"] == 1.0)


# ------------------------------------------------------------------ tendon rods in the closed loop (rodrun.stepper)
TWO = {"N": 20, "tendons": [{"offset": 0.01, "limits": [0.5, 40.0]}, {"offset": 0.01, "end": "mid", "limits": [0.0, 40.0]}]}


def test_open_loop_tendon_run_matches_the_time_exact_dynamics():
    """The compiled tick's plant with tendon inputs against Radau on the spacer-disk loads; negative profile
    values reach the plant as T_min (logged as an active lower bound)."""
    from scipy.integrate import solve_ivp

    from rodrun.model import accelerations
    from rodrun.sim import simulate

    errors = []
    for dt in (1e-4, 5e-5):
        exp = parse_spec({"model": TWO, "controller": {**OPEN, "torque": {"kind": "constant", "level": [5.0, -3.0]}},
                          "sim": {"duration": 0.05, "dt": dt}})
        ch = simulate(exp).channels
        np.testing.assert_array_equal(ch["/control"]["u"], [[5.0, 0.0]] * len(ch["/control"]["u"]))
        np.testing.assert_array_equal(ch["/control"]["active"][:, 1], -1.0)
        rod, R = exp.resolved.plant, exp.resolved.tendons_plant
        N = rod.N

        def rhs(t, y):
            f, mom = td.loads(rod, R, y[:N], [5.0, 0.0])
            return np.concatenate([y[N:], accelerations(rod, y[:N], y[N:], f_ext=f, l_ext=mom).theta_ddot])

        t_end = ch["/plant"]["t"][-1]
        ref = solve_ivp(rhs, (0.0, t_end), np.concatenate([np.full(N, rod.base[2]), np.zeros(N)]), method="Radau",
                        rtol=1e-10, atol=1e-12).y[:N, -1]
        tip = np.array([ch["/plant"]["x"][-1, -1], ch["/plant"]["y"][-1, -1]])
        errors.append(np.linalg.norm(tip - node_positions(rod, ref)[-1]))
    assert errors[0] < 1e-7 and errors[1] < errors[0] / 3, errors  # second order in dt (measured 3.1e-8, 7.8e-9)


def _closed(point, duration=0.6):
    return parse_spec({"model": TWO, "controller": {"kind": "task_space", "outer": {"kind": "pd", "kp": 400.0, "kd": 40.0}},
                       "reference": {"kind": "setpoint", "point": [float(point[0]), float(point[1])]},
                       "observer": {"sensed_nodes": ["tip", "mid"]}, "sim": {"duration": duration}})


def test_closed_loop_allocates_bounded_tensions():
    """A reachable set-point (the statics at T = [3, 2] N) is tracked with tensions inside their limits; one that
    needs a tendon to push keeps the inputs at their bounds (logged per tick)."""
    from rodrun.sim import simulate

    rod = _closed((0.0, 0.2)).resolved.model
    target = node_positions(rod, td.tendon_statics(rod, _closed((0.0, 0.2)).resolved.tendons_model,
                                                   tensions=[3.0, 2.0]))[-1]
    ch = simulate(_closed(target, 1.0)).channels  # measured: 0.21 mm at 1 s, still falling
    u, active = ch["/control"]["u"], ch["/control"]["active"]
    assert np.all(u[:, 0] >= 0.5) and np.all(u[:, 1] >= 0.0) and np.all(u <= 40.0)
    assert np.linalg.norm(ch["/output"]["error"][-1]) < 1e-3
    np.testing.assert_array_equal(active[:, 0] == -1, u[:, 0] == 0.5)
    ch = simulate(_closed((0.05, 0.25), 0.2)).channels  # to the right: only a pushing tendon gets there
    u, active = ch["/control"]["u"], ch["/control"]["active"]
    assert np.all(u[:, 0] >= 0.5) and np.all(u[:, 1] >= 0.0)
    assert np.any(active != 0, axis=1).mean() > 0.9
    assert np.linalg.norm(ch["/output"]["error"][-1]) > 0.05


def test_tendon_tick_compiled_equals_python_engine():
    from rodrun.sim import simulate

    exp = parse_spec({"model": TWO, "controller": {"kind": "task_space"}, "reference": {"kind": "setpoint",
                      "point": [-0.02, 0.26]}, "sim": {"duration": 0.02}})
    a, b = simulate(exp, engine="compiled"), simulate(exp, engine="python")
    for name, fields in a.channels.items():
        for f, x in fields.items():
            np.testing.assert_array_equal(x, b.channels[name][f], err_msg=f"{name}.{f}")


def test_three_tendons_track_two_outputs_with_the_bounded_allocation():
    """nu = 3 tendons, m = 2 outputs (a rectangular J, 2 x 3): the loop runs, every tension within its limits
    and at least one tendon slack at its pretension at some tick (one-sided inputs)."""
    from rodrun.sim import simulate

    exp = parse_spec({"model": {"N": 10, "tendons": [{"offset": 0.01, "limits": [0.5, 50.0]},
                                                     {"offset": -0.01, "limits": [0.5, 50.0]},
                                                     {"offset": 0.01, "end": 5, "limits": [0.5, 50.0]}]},
                      "reference": {"kind": "setpoint", "point": [0.02, 0.26]}, "sim": {"duration": 0.05}})
    res = simulate(exp)
    assert res.end.status == "completed", res.end.message
    u, J = res.channels["/control"]["u"], res.channels["/control"]["J"]
    assert u.shape[1] == 3 and J.shape[1] == 6
    assert np.all(u >= 0.5) and np.all(u <= 50.0)
    assert np.any(res.channels["/control"]["active"] == -1)




# ------------------------------------------------------------------ displacement drives (model.tendons[k].drive)
DISP = {"kind": "displacement", "k_t": 2.0e4, "pretension": 1.5}


def test_displacement_drive_resolves_k_t_and_pretension_and_validate_prints_it():
    exp = experiment([{"offset": 0.01, "drive": DISP},
                      {"offset": -0.01, "end": "mid", "drive": {"kind": "displacement", "E": 200e9, "area": 7.07e-8}}],
                     sim={"method": "euler"}, controller={**OPEN, "torque": {"kind": "constant", "level": [0.0, 0.0]}})
    res = exp.resolved
    assert res.tendons_model.drive == res.tendons_plant.drive == "displacement"
    drive = res.drive_model
    l0 = td.straight_lengths(res.model, res.tendons_model)
    np.testing.assert_array_equal(drive.l0, l0)
    # straight rod, straight routing: l0 is the routed length of the rod (0.55 m and 0.275 m, the paper's L)
    np.testing.assert_allclose(l0, [res.model.L, res.model.L / 2], rtol=1e-14)
    np.testing.assert_array_equal(drive.k_t, [2.0e4, 200e9 * 7.07e-8 / l0[1]])
    np.testing.assert_array_equal(drive.T0, [1.5, 0.0])
    rows = res.summary()["model.tendons"]
    assert rows[0]["drive"] == {"kind": "displacement", "k_t_N_per_m": 2.0e4, "pretension_N": 1.5, "l0_m": l0[0]}
    assert experiment([{"offset": 0.01}]).resolved.drive_model is None


def test_plant_inherits_the_model_drive_unless_plant_tendons_says_otherwise():
    res = experiment([{"offset": 0.01, "drive": DISP}], plant={"N": 20}, sim={"method": "euler"}).resolved
    np.testing.assert_array_equal(res.drive_plant.k_t, [2.0e4])
    res = experiment([{"offset": 0.01, "drive": DISP}], plant={"tendons": [{"offset": 0.012}]}, sim={"method": "euler"}).resolved
    np.testing.assert_array_equal(res.drive_plant.T0, [1.5])  # no drive given: the model's tendon's
    res = experiment([{"offset": 0.01, "drive": DISP}], sim={"method": "euler"},
                     plant={"tendons": [{"offset": 0.012, "drive": {**DISP, "k_t": 3.0e4}}]}).resolved
    np.testing.assert_array_equal(res.drive_plant.k_t, [3.0e4])
    np.testing.assert_array_equal(res.drive_model.k_t, [2.0e4])


def test_segments_shorthand_carries_its_drive():
    res = experiment([{"kind": "segments", "segments": [0.5, "tip"], "offsets": [0.01, -0.01], "drive": DISP}],
                     sim={"method": "euler"}).resolved
    np.testing.assert_array_equal(res.drive_model.k_t, [2.0e4] * 4)


@pytest.mark.parametrize("tendons, plant, message", [
    ([{"offset": 0.01, "drive": {"kind": "displacement", "k_t": -1.0}}], None,
     "model.tendons[0].drive.k_t: Input should be greater than 0"),
    ([{"offset": 0.01, "drive": {"kind": "displacement", "k_t": 1e4, "E": 1e9, "area": 1e-8}}], None,
     "model.tendons[0].drive: k_t: give k_t or E and area"),
    ([{"offset": 0.01, "drive": {"kind": "displacement", "E": 1e9}}], None,
     "model.tendons[0].drive: k_t: a displacement drive needs k_t (N/m), or E (Pa) and area"),
    ([{"offset": 0.01, "drive": {"kind": "displacement", "k_t": 1e4, "pretension": -1.0}}], None,
     "model.tendons[0].drive.pretension: Input should be greater than or equal to 0"),
    ([{"offset": 0.01, "drive": DISP}, {"offset": -0.01}], None,
     "model.tendons[1].drive: all tendons of a rod share one drive kind; tendon 0 is displacement-driven"),
    ([{"offset": 0.01, "drive": DISP}], {"tendons": [{"offset": 0.01, "drive": {"kind": "tension"}}]},
     "plant.tendons[0].drive: the plant's tendons are tension-driven, the model's displacement-driven"),
    ([{"offset": 0.01, "drive": DISP, "limits": [1.0, 5.0]}], None,
     "model.tendons[0].limits: tension limits are for tension-driven tendons"),
])
def test_bad_drives_name_the_field(tendons, plant, message):
    with pytest.raises(SpecError) as err:
        experiment(tendons, plant, sim={"method": "euler"}).resolved
    assert message in str(err.value) and "\n" not in str(err.value)


def test_displacement_drives_run_open_loop_with_the_euler_step():
    with pytest.raises(SpecError, match=r"sim.method: displacement-driven tendons \(model.tendons\[0\].drive\) step "
                       "with euler"):
        experiment([{"offset": 0.01, "drive": DISP}], sim={"method": "ros2"}).resolved
    assert experiment([{"offset": 0.01, "drive": DISP}]).sim.method == "euler"  # the default for drives
    closed = {"kind": "task_space"}
    with pytest.raises(SpecError, match=r"model.tendons\[0\].drive: a closed loop on displacement-driven tendons is "
                       "not supported"):
        parse_spec({"model": {"N": 10, "tendons": [{"offset": 0.01, "drive": DISP}]}, "sim": {"method": "euler"},
                    "controller": closed, "reference": {"kind": "circle"}}).resolved
