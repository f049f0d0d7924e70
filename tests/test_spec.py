"""Experiment spec: round trip, configs, --set overrides, derived values, errors (one line each, all listed)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from rodrun.errors import SpecError
from rodrun.control import PD, SlidingMode
from rodrun.experiment import Arc, Experiment, Straight, place
from rodrun.model import RodParams, node_positions
from rodrun.references import Line, RampIn, Waypoints
from rodrun.spec import apply_overrides, dump_resolved, json_schema, load, load_spec, parse_spec, spec_hash

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.yaml"))
CONFIG_IDS = [p.stem for p in CONFIGS]


def write(tmp_path: Path, text: str, name: str = "spec.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# ------------------------------------------------------------------ round trip
@pytest.mark.parametrize("config", CONFIGS, ids=CONFIG_IDS)
def test_every_config_round_trips_and_builds(config, tmp_path):
    spec = load_spec(config)
    text = dump_resolved(spec)
    again = load_spec(write(tmp_path, text, "resolved.yaml"))
    assert again == spec
    assert dump_resolved(again) == text
    assert spec_hash(again) == spec_hash(spec)
    assert again.resolved == spec.resolved


def test_round_trip_of_defaults_and_of_every_option(tmp_path):
    data = {
        "name": "everything",
        "seed": 7,
        "model": {"N": 12, "actuators": [12, 6, 3], "gravity": [0.0, -9.81], "base": {"x": 0.01, "theta": 1.0}},
        "plant": {"N": 24, "EI": 0.2, "scale": {"density": 1.2}, "initial": {"shape": "explicit", "theta": [1.0] * 24}},
        "observer": {"sensed_nodes": [12, 6], "initial": {"shape": "arc", "tip_angle": -0.2, "theta_dot": [0.1] * 12}},
        "controller": {"output": "tip_pose", "outer": {"kind": "sliding_mode", "smoothing": "tanh"},
                       "rate_hz": 5000.0, "torque_limit": [1.0, 2.0, 3.0], "actuator_lag": 0.002,
                       "linearization": "instantaneous"},
        "sensors": {"position_noise": 1e-4, "velocity_noise": 5e-3, "rate_hz": 2500.0},
        "disturbances": [{"node": 24, "force": [0.1, 0.0], "t_start": 0.5, "t_end": 0.6}],
        "reference": {"kind": "lissajous", "ramp_in": 0.1, "angle": 1.2},
        "sim": {"duration": 0.5, "dt": 1e-4, "method": "euler", "divergence_bound": 500.0},
        "metrics": {"window": [0.1, 0.4]},
        "log": {"every": 5},
        "rerun": {"fps": 30.0},
    }
    spec = parse_spec(data)
    assert load_spec(write(tmp_path, dump_resolved(spec))) == spec
    assert parse_spec({}) == Experiment()
    res = spec.resolved
    assert res.plant.actuators == (24, 12, 6)  # same arc-length fractions as the model's 12, 6, 3
    assert res.plant.EI == 0.2 and res.plant.rhoA == pytest.approx(0.96)
    assert res.sensed_model == (12, 6) and res.sensed_plant == (24, 12)
    assert spec.log.every == 5 and spec.sim.method == "euler" and spec.seed == 7
    assert res.disturbance_nodes == (24,) and spec.disturbances[0].force == (0.1, 0.0)
    assert isinstance(res.reference, RampIn) and len(res.reference.start) == 3
    assert (res.substeps, res.sensor_every, res.n_ticks) == (2, 2, 2500)


def test_file_stem_is_the_default_name(tmp_path):
    assert load_spec(write(tmp_path, "", "my-task.yaml")).name == "my-task"
    assert load_spec(write(tmp_path, "name: other\n", "my-task.yaml")).name == "other"


# ----------------------------------------------------- the paper's configs
def test_circle_config_is_the_paper_task():
    exp = load_spec(CONFIGS[CONFIG_IDS.index("circle")])
    res = exp.resolved
    assert res.model == RodParams()  # Table I, base at origin, theta_0 = pi/2, actuators 20 and 10
    np.testing.assert_allclose(node_positions(res.model, np.full(20, math.pi / 2))[-1], [0.0, 0.275], atol=1e-15)
    p = res.plant
    assert (p.EI, p.BI, p.rhoA, p.rhoI) == pytest.approx((0.14 * 0.9, 0.003 * 0.9, 0.8 * 1.1, 0.0))
    assert (p.N, p.L, p.actuators, p.base) == (20, 0.275, (20, 10), res.model.base)
    assert exp.controller.outer == SlidingMode(alpha=40.0, k=80.0, c=40.0, smoothing="erf")  # Table II
    assert exp.controller.beta == 0.1 and exp.controller.rate_hz is None and exp.controller.torque_limit is None
    assert (exp.observer.Lp, exp.observer.Ld, res.sensed_model) == (0.5, 0.1, (20,))
    assert exp.plant.initial == Straight() and exp.observer.initial == Arc(tip_angle=0.3)
    assert exp.sensors.position_noise == 0.0 and exp.sensors.velocity_noise == 0.0
    assert (exp.sim.duration, exp.sim.dt) == (2.0, 1e-4)
    t = np.linspace(0.0, 2.0, 101)
    r, _, _ = res.reference.evaluate_many(t)
    w = 2 * np.pi * 5.0
    np.testing.assert_allclose(r, np.stack([0.03 * np.cos(w * t), 0.24 + 0.03 * np.sin(w * t)], 1), atol=1e-15)
    assert load_spec(CONFIGS[CONFIG_IDS.index("circle")]).metrics.window == (0.3, None)


def test_line_and_pd_configs():
    line = load_spec(CONFIGS[CONFIG_IDS.index("line")])
    t = np.linspace(0.0, 2.0, 101)
    r, _, _ = line.reference.evaluate_many(t)
    np.testing.assert_allclose(r, np.stack([0.03 * np.sin(2 * np.pi * 5 * t), np.full_like(t, 0.24)], 1), atol=1e-15)
    pd = load_spec(CONFIGS[CONFIG_IDS.index("circle_pd")])
    assert pd.controller.outer == PD(kp=1600.0, kd=80.0)
    circle = load_spec(CONFIGS[CONFIG_IDS.index("circle")])
    assert pd.plant == circle.plant and pd.reference == circle.reference and pd.model == circle.model


def test_beyond_the_paper_configs():
    get = lambda stem: load_spec(CONFIGS[CONFIG_IDS.index(stem)])  # noqa: E731
    noisy = get("noisy_sampled")
    assert (noisy.sensors.position_noise, noisy.sensors.velocity_noise, noisy.controller.rate_hz) == (1e-4, 5e-3, 5000.0)
    limited = get("torque_limited").resolved
    assert limited.torque_limit == (5.0, 5.0)  # the scalar limit applies to every actuator
    assert isinstance(limited.reference, RampIn) and limited.reference.duration == 0.1
    np.testing.assert_allclose(limited.reference.evaluate(0.0)[0], [0.0, 0.275], atol=1e-15)  # the straight tip
    fine = get("fine_plant").resolved
    assert (fine.plant.N, fine.plant.actuators, fine.model.N) == (60, (60, 30), 20)
    grav = get("gravity").resolved
    assert grav.model.gravity == grav.plant.gravity == (0.0, -9.81)
    assert isinstance(get("waypoints").reference, Waypoints)


# -------------------------------------------------------------- overrides
def test_set_nested_and_yaml_typed_values():
    spec = load_spec(CONFIGS[CONFIG_IDS.index("circle")], [
        "model.base.theta=0",
        "model.actuators=[20, 5]",
        "controller.rate_hz=5000",
        "controller.torque_limit=null",
        "sim.dt=2e-4",  # YAML reads 2e-4 as a string; pydantic parses the number
        "reference.center=[0.01, 0.2]",
        "name=renamed",
        "controller.outer={kind: pd, kp: 100, kd: 20}",
        "controller.outer.kd=25",
        "plant.initial.shape=arc",
        "plant.initial.tip_angle=0.1",
    ])
    assert spec.model.base.theta == 0.0 and spec.model.actuators == (20, 5)
    assert spec.controller.rate_hz == 5000.0 and spec.sim.dt == 2e-4
    assert spec.reference.center == (0.01, 0.2) and spec.name == "renamed"
    assert spec.controller.outer.kind == "pd" and (spec.controller.outer.kp, spec.controller.outer.kd) == (100, 25)
    assert spec.plant.initial.shape == "arc" and spec.plant.initial.tip_angle == 0.1


def test_set_into_sections_the_file_does_not_have_and_into_lists():
    data: dict = {}
    apply_overrides(data, ["sensors.position_noise=1e-3", "disturbances=[{node: 20, force: [0.1, 0], t_end: 1}]",
                           "disturbances.0.node=10", "disturbances[0].force=[0, 0.2]"])
    spec = parse_spec(data)
    assert spec.sensors.position_noise == 1e-3
    assert (spec.disturbances[0].node, spec.disturbances[0].force) == (10, (0.0, 0.2))


def test_set_a_field_of_a_section_the_file_leaves_out_keeps_the_default_kind():
    """observer.initial defaults to an arc; --set of its tip_angle alone must set the arc's field, not fail
    because the walk took the union's first member (straight)."""
    data: dict = {}
    apply_overrides(data, ["observer.initial.tip_angle=0.7"])
    spec = parse_spec(data)
    assert isinstance(spec.observer.initial, Arc) and spec.observer.initial.tip_angle == 0.7
    assert isinstance(spec.plant.initial, Straight)  # the plant's default kind is untouched
    with pytest.raises(SpecError, match="switch first"):  # the plant starts straight: an arc field needs the switch
        apply_overrides({}, ["plant.initial.tip_angle=0.7"])


def test_set_below_a_bare_string_output_kind():
    """controller.output: tip_position (the shorthand of configs/circle.yaml) still takes output.kind / .node."""
    data = {"controller": {"output": "tip_position"}, "reference": {"kind": "setpoint", "point": [0.0, 0.13]}}
    apply_overrides(data, ["controller.output.kind=node_position", "controller.output.node=10"])
    assert parse_spec(data).controller.output.model_dump() == {"kind": "node_position", "node": 10}
    circle = next(p for p in CONFIGS if p.stem == "circle")
    spec = load_spec(circle, ["controller.output.kind=node_position", "controller.output.node=10",
                              "reference={kind: setpoint, point: [0.0, 0.13]}"])
    assert (spec.controller.output.kind, spec.controller.output.node) == ("node_position", 10)
    with pytest.raises(SpecError, match="controller.output.node: only used with kind node_position, not tip_position"):
        load_spec(None, ["controller.output.node=10"])


# ------------------------------------------ the traps of issue 10, each a test
CIRCLE = CONFIGS[CONFIG_IDS.index("circle")]


@pytest.mark.parametrize("N", [10, 40, 80])
def test_changing_N_keeps_the_papers_task(N):
    """--set model.N=40 moved the actuators mid-rod and the sensor to the midpoint; now it stays the task."""
    res = load_spec(CIRCLE, [f"model.N={N}"]).resolved
    assert res.model.actuators == (N, N // 2) and res.plant.actuators == (N, N // 2)
    assert res.sensed_model == (N,) and res.sensed_plant == (N,) and res.output_node_model == N


def test_placements_tip_mid_fraction_and_number():
    assert place("tip", 40, "x") == 40 and place("mid", 40, "x") == 20 and place("mid", 7, "x") == 4  # tie -> tip
    assert place(0.25, 40, "x") == 10 and place(1.0, 40, "x") == 40 and place(0.0, 40, "x") == 1
    assert place(0.125, 20, "x") == 3  # 2.5 -> 3: ties toward the tip
    assert place(7, 40, "x") == 7
    for bad, msg in [(41, "41 is not in 1..N = 1..40"), (1.5, "fraction 1.5 is not in [0, 1]"), ("base", "not a placement")]:
        with pytest.raises(SpecError, match=re.escape(msg)):
            place(bad, 40, "x")
    res = parse_spec({"model": {"N": 40, "actuators": [1.0, 0.5]}, "observer": {"sensed_nodes": ["mid", 0.75, 40]},
                      "controller": {"output": {"kind": "node_position", "node": 0.75}},
                      "reference": {"kind": "setpoint", "point": [0.0, 0.2]},
                      "disturbances": [{"node": "mid", "force": [0.1, 0], "t_end": 0.1}], "plant": {"N": 80}}).resolved
    assert res.model.actuators == (40, 20) and res.plant.actuators == (80, 40)
    assert res.sensed_model == (20, 30, 40) and res.sensed_plant == (40, 60, 80)
    assert (res.output_node_model, res.output_node_plant) == (30, 60)
    assert res.disturbance_nodes == (40,)


@pytest.mark.parametrize("value", ["true", "'20'", "20.0", "base"])
def test_N_and_nodes_reject_booleans_strings_and_floats(value):
    with pytest.raises(SpecError, match=r"^model\.N: Input should be a valid integer"):
        load_spec(None, [f"model.N={value}"])
    if value in ("true", "'20'", "base"):
        with pytest.raises(SpecError, match=r"observer\.sensed_nodes\[0\]"):
            load_spec(None, [f"observer.sensed_nodes=[{value}]"])


def test_seed_is_an_integer_and_a_date_name_is_its_text(tmp_path):
    with pytest.raises(SpecError, match=r"^seed: Input should be a valid integer"):
        load_spec(None, ["seed=true"])
    assert load_spec(write(tmp_path, "name: 2024-01-01\n")).name == "2024-01-01"


def test_kind_switch_drops_the_old_kinds_fields_and_says_so():
    exp, notes = load(CIRCLE, ["controller.outer={kind: sliding_mode, alpha: 30, k: 60, c: 40, smoothing: tanh}",
                               "controller.outer.kind=pd"])
    assert exp.controller.outer == PD()  # the new kind with its defaults
    assert notes == ["controller.outer: kind sliding_mode -> pd drops alpha, k, c, smoothing "
                     "(not valid fields of pd; its defaults apply)"]
    exp, notes = load(CIRCLE, ["reference.kind=lissajous"])
    assert exp.reference.kind == "lissajous" and exp.reference.center == (0.0, 0.24)  # a shared field stays
    assert exp.reference.frequency == (2.5, 5.0) and "radius, frequency" in notes[0]
    # left to right: fields of the new kind set after the switch apply
    exp, _ = load(CIRCLE, ["controller.outer.kind=pd", "controller.outer.kp=900"])
    assert exp.controller.outer == PD(kp=900.0)
    with pytest.raises(SpecError, match=r"kp is a field of controller.outer.kind pd, not of sliding_mode \(switch first"):
        load(CIRCLE, ["controller.outer.kp=900"])


def test_null_resets_a_field_to_its_default_unless_null_is_a_value():
    exp, notes = load(CIRCLE, ["reference.radius=0.05", "reference.radius=null"])
    assert exp.reference.radius == 0.03 and notes == ["reference.radius: reset to its default 0.03"]
    exp, _ = load(CONFIGS[CONFIG_IDS.index("torque_limited")], ["controller.torque_limit=null"])
    assert exp.resolved.torque_limit is None  # null is a value here: unlimited
    exp, notes = load(None, ["model.N=null"])
    assert exp.model.N == 20 and notes == ["model.N: reset to its default 20"]


def test_scalar_torque_limit_applies_to_every_actuator():
    assert load_spec(CIRCLE, ["controller.torque_limit=2"]).resolved.torque_limit == (2.0, 2.0)
    assert load_spec(CIRCLE, ["controller.torque_limit=[2, 3]"]).resolved.torque_limit == (2.0, 3.0)


def test_list_index_sets_an_element_where_a_list_exists():
    assert load_spec(CIRCLE, ["observer.sensed_nodes[0]=mid"]).resolved.sensed_model == (10,)
    assert load_spec(None, ["model.actuators[1]=0.25"]).resolved.model.actuators == (20, 5)  # the default list
    with pytest.raises(SpecError, match=r"observer.sensed_nodes\[3\] does not exist \(the spec has 1 elements\)"):
        load_spec(CIRCLE, ["observer.sensed_nodes[3]=5"])


def test_every_error_is_listed_one_line_each():
    with pytest.raises(SpecError) as info:
        parse_spec({"model": {"N": 0, "EI": -1}, "sim": {"dt": 0}, "seed": True})
    lines = str(info.value).split("\n")
    assert lines == ["model.EI: Input should be greater than 0 (got -1)",
                     "model.N: Input should be greater than or equal to 1 (got 0)",
                     "seed: Input should be a valid integer (got True)",
                     "sim.dt: Input should be greater than 0 (got 0)"] or sorted(lines) == sorted([
                     "model.EI: Input should be greater than 0 (got -1)",
                     "model.N: Input should be greater than or equal to 1 (got 0)",
                     "seed: Input should be a valid integer (got True)",
                     "sim.dt: Input should be greater than 0 (got 0)"])
    with pytest.raises(SpecError) as info:  # cross-field errors are listed together too
        parse_spec({"model": {"N": 5}, "observer": {"sensed_nodes": [7]}, "controller": {"torque_limit": [1, 2, 3]},
                    "disturbances": [{"node": 9, "force": [0, 0], "t_end": 1}]})
    lines = str(info.value).split("\n")
    assert "observer.sensed_nodes[0]: 7 is not in 1..N = 1..5" in lines
    assert "controller.torque_limit: needs 1 or 2 values (one per actuator), got [1.0, 2.0, 3.0]" in lines
    assert "disturbances[0].node: 9 is not in 1..N = 1..5" in lines


def test_error_list_is_capped():
    data = {"disturbances": [{"node": 99, "force": [0, 0], "t_end": 1}] * 30}
    with pytest.raises(SpecError) as info:
        parse_spec(data)
    lines = str(info.value).split("\n")
    assert len(lines) == 21 and lines[-1] == "(+10 more)"


def test_unreachable_reference_is_bad_input_with_time_and_distance():
    with pytest.raises(SpecError, match=r"^reference: leaves the reachable disc at t = 0\.05 s: \|r - base\| = 0\.74 m "
                                        r"> 0\.275 m"):
        load_spec(CIRCLE, ["reference.radius=0.5"])


def test_non_collocated_output_is_a_warning():
    res = load_spec(CIRCLE, ["controller.output={kind: node_position, node: mid}",
                             "reference={kind: setpoint, point: [0.0, 0.13]}"]).resolved
    assert res.warnings and "actuator links [20] lie distal of the output node 10" in res.warnings[0]
    assert load_spec(CIRCLE).resolved.warnings == ()


def test_disturbance_node_is_checked_before_anything_is_written(tmp_path):
    """simulate() used to check it after the sinks started, leaving an unfinalized run.mcap behind."""
    from typer.testing import CliRunner

    from rodrun.cli import app

    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["sim", str(CIRCLE), "--out", str(out), "--set",
                                      "disturbances=[{node: 99, force: [0.1, 0], t_end: 0.1}]"])
    assert result.exit_code == 2
    assert "disturbances[0].node: 99 is not in 1..N = 1..20" in result.output
    assert not (out / "run.mcap").exists() and not (out / "spec.resolved.yaml").exists()


# ------------------------------------------------------------ hostile input
def test_alias_bomb_fails_fast(tmp_path):
    bomb = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n" for p, c in zip("abcdefgh", "bcdefghi"))
    path = write(tmp_path, "name: x\nmodel:\n  EI: " + bomb.replace("\n", "\n  ").split("\n", 1)[0] + "\n")
    path = write(tmp_path, bomb + "model: {EI: *i}\n")
    import time

    t0 = time.perf_counter()
    with pytest.raises(SpecError, match=r"more than 100 YAML aliases|expands to more than"):
        load_spec(path)
    assert time.perf_counter() - t0 < 5.0  # a hang would be the bug; the bound is generous on purpose
    few = "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n" for p, c in zip("abcde", "bcdef"))
    with pytest.raises(SpecError, match="expands to more than 200000 values"):
        load_spec(write(tmp_path, few + "model: {EI: *f}\n", "few.yaml"))


def test_spec_size_is_limited(tmp_path):
    big = write(tmp_path, "name: x\n" + "# padding\n" * 120_000)
    with pytest.raises(SpecError, match=r"larger than the 1 MiB limit"):
        load_spec(big)
    with pytest.raises(SpecError, match=r"only regular files are read"):
        load_spec(Path("/dev/zero"))


def test_error_messages_never_serialize_more_than_they_print():
    from rodrun.spec import preview

    shared = ["x" * 10]
    for _ in range(40):
        shared = [shared, shared]  # 2^40 leaves if expanded
    text = preview(shared)
    assert len(text) <= 60 and text.endswith("...")


# -------------------------------------------------------- plant derivation
def test_plant_scales_multiply_the_model():
    spec = parse_spec({"model": {"EI": 0.2, "BI": 0.01, "rhoA": 1.0, "rhoI": 1e-5},
                       "plant": {"scale": {"density": 1.5, "stiffness": 0.5, "damping": 2.0}}})
    p = spec.resolved.plant
    assert (p.EI, p.BI, p.rhoA, p.rhoI) == pytest.approx((0.1, 0.02, 1.5, 1.5e-5))
    assert (p.N, p.L, p.actuators, p.gravity) == (20, 0.275, (20, 10), (0.0, 0.0))


def test_plant_outright_overrides():
    spec = parse_spec({"plant": {"L": 0.3, "gravity": [0, -9.81], "base": {"theta": 0.0}, "actuators": [19, 11],
                                 "BI": 0.004}})
    p = spec.resolved.plant
    assert (p.L, p.gravity, p.base, p.actuators, p.BI) == (0.3, (0.0, -9.81), (0.0, 0.0, 0.0), (19, 11), 0.004)


@pytest.mark.parametrize("n_plant, expected", [(60, (60, 30)), (40, (40, 20)), (30, (30, 15)), (10, (10, 5)),
                                               (20, (20, 10)), (7, (7, 4))])
def test_plant_N_keeps_actuators_at_the_same_arc_length(n_plant, expected):
    assert parse_spec({"plant": {"N": n_plant}}).resolved.plant.actuators == expected


def test_integer_actuators_map_by_arc_length_rounding_and_clipping():
    res = parse_spec({"model": {"actuators": [20, 10, 1]}, "plant": {"N": 7},
                      "controller": {"output": "tip_pose"}, "reference": {"angle": 1.5}}).resolved
    assert res.plant.actuators == (7, 4, 1)  # 10 * 7 / 20 = 3.5 -> 4 (toward the tip); 1 * 7 / 20 -> 0 -> 1


def test_plant_override_and_scale_of_the_same_field_conflict():
    with pytest.raises(SpecError, match=r"plant\.EI: set outright \(0\.2\) while plant\.scale\.stiffness = 0\.9"):
        parse_spec({"plant": {"EI": 0.2, "scale": {"stiffness": 0.9}}})


def test_plant_actuator_count_must_match_the_model():
    with pytest.raises(SpecError, match=r"plant\.actuators: \[20\] has 1 links but model\.actuators has 2"):
        parse_spec({"plant": {"actuators": [20]}})


def test_ramp_in_starts_at_the_plant_initial_tip():
    spec = parse_spec({"plant": {"N": 30, "initial": {"shape": "arc", "tip_angle": 0.4}},
                       "reference": {"kind": "line", "ramp_in": 0.2}})
    res = spec.resolved
    theta = math.pi / 2 + 0.4 * np.arange(30) / 29
    tip = node_positions(res.plant, theta)[-1]
    assert isinstance(res.reference, RampIn) and isinstance(res.reference.base, Line)
    np.testing.assert_allclose(res.reference.evaluate(0.0)[0], tip, rtol=0, atol=1e-15)
    np.testing.assert_allclose(res.reference.evaluate(0.25)[0], res.reference.base.evaluate(0.25)[0], atol=1e-15)


def test_csv_reference_path_is_relative_to_the_spec(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "traj.csv").write_text("t,x,y\n0,0,0.275\n0.5,0.02,0.25\n1.0,0,0.24\n")
    spec = load_spec(write(tmp_path / "sub", "reference: {kind: csv, path: traj.csv}\n"))
    assert spec.reference.path == str((tmp_path / "sub" / "traj.csv").resolve())
    np.testing.assert_allclose(spec.resolved.reference.evaluate(0.5)[0], [0.02, 0.25], atol=1e-15)


# ------------------------------------------------------------- bad inputs
@pytest.mark.parametrize(
    "data, message",
    [
        ({"model": {"N": 0}}, "model.N: Input should be greater than or equal to 1 (got 0)"),
        ({"model": {"foo": 1}}, "model.foo: unknown field (expected one of: kind, EI, BI, rhoA, rhoI, L, N, base, actuators, gravity, tendons)"),
        ({"model": {"EI": "stiff"}}, "model.EI: Input should be a valid number (got 'stiff')"),
        ({"model": {"actuators": [25, 10]}}, "model.actuators[0]: 25 is not in 1..N = 1..20"),
        ({"model": {"actuators": [10, 10]}}, "model.actuators: [10, 10] map to the same link/node twice on N = 20"),
        ({"plant": {"N": 1}}, "plant.actuators: ['tip', 'mid'] map to the same link/node twice on N = 1: [1, 1]"),
        ({"plant": {"actuators": [61, 10]}}, "plant.actuators[0]: 61 is not in 1..N = 1..20"),
        ({"plant": {"scale": {"density": 0}}}, "plant.scale.density: Input should be greater than 0 (got 0)"),
        ({"plant": {"initial": {"shape": "blob"}}}, "plant.initial.shape: unknown shape 'blob' (expected one of: 'straight', 'arc', 'explicit')"),
        ({"plant": {"initial": {"shape": "explicit", "theta": [1.0, 2.0]}}}, "plant.initial.theta: needs 20 values (one per link), got 2"),
        ({"observer": {"sensed_nodes": [21]}}, "observer.sensed_nodes[0]: 21 is not in 1..N = 1..20"),
        ({"observer": {"sensed_nodes": [0]}}, "observer.sensed_nodes[0]: 0 is not in 1..N = 1..20"),
        ({"observer": {"sensed_nodes": ["tip", 20]}}, "observer.sensed_nodes: ['tip', 20] map to the same link/node twice on N = 20: [20, 20]"),
        ({"controller": {"outer": {"kind": "lqr"}}}, "controller.outer.kind: unknown kind 'lqr'"),
        ({"controller": {"outer": {"kind": "pd", "kp": -1}}}, "controller.outer.kp: Input should be greater than or equal to 0 (got -1)"),
        ({"controller": {"output": "tip_pose"}}, "controller.output: tip_pose has 3 components but model.actuators has 2 links"),
        ({"controller": {"output": {"kind": "node_position", "node": 30}}}, "controller.output.node: 30 is not in 1..N = 1..20"),
        ({"controller": {"torque_limit": [5.0]}}, "controller.torque_limit: needs 1 or 2 values (one per actuator), got [5.0]"),
        ({"controller": {"torque_limit": [5.0, -1]}}, "controller.torque_limit"),
        ({"controller": {"rate_hz": 3000}}, "controller.rate_hz: period 1/3000 s is not a whole number of plant steps"),
        ({"controller": {"rate_hz": 20000}}, "controller.rate_hz: period 1/20000 s is not a whole number of plant steps"),
        ({"sensors": {"rate_hz": 20000}}, "sensors.rate_hz: 20000 Hz must divide the control rate 10000 Hz"),
        ({"sensors": {"position_noise": -1e-3}}, "sensors.position_noise: Input should be greater than or equal to 0 (got -0.001)"),
        ({"disturbances": [{"node": 21, "force": [0, 1], "t_end": 1}]}, "disturbances[0].node: 21 is not in 1..N = 1..20"),
        ({"disturbances": [{"node": 2, "force": [0, 1], "t_start": 1, "t_end": 0.5}]}, "disturbances[0]: t_end 0.5 s must be after t_start = 1.0 s"),
        ({"disturbances": [{"node": 2, "force": [0, 1], "t_end": 1, "f": 2}]}, "disturbances[0].f: unknown field (expected one of: node, force, moment, t_start, t_end)"),
        ({"reference": {"kind": "spiral"}}, "reference.kind: unknown kind 'spiral'"),
        ({"reference": {"kind": "circle", "radius": 0}}, "reference: Circle.radius must be > 0 (m), got 0"),
        ({"reference": {"kind": "circle", "radius": 0.03, "foo": 1}}, "reference.foo: unknown field (expected one of: angle, ramp_in, center, radius, frequency, phase, direction, kind)"),
        ({"reference": {"kind": "line", "direction": [0, 0]}}, "Line.direction must be a non-zero vector"),
        ({"reference": {"kind": "circle", "angle": 1.0}}, "reference.angle: only used with output tip_pose"),
        ({"reference": {"kind": "waypoints", "times": [0, 1, 2], "points": [[0, 0], [0, 1]]}}, "Waypoints.points must have shape (3, 2) to match times"),
        ({"reference": {"kind": "waypoints", "times": [0, 1, 1], "points": [[0, 0], [0, 1], [1, 1]]}}, "Waypoints.times must be strictly increasing"),
        ({"reference": {"kind": "csv", "path": "/no/such.csv"}}, "/no/such.csv"),
        ({"sim": {"dt": 0}}, "sim.dt: Input should be greater than 0 (got 0)"),
        ({"sim": {"duration": float("inf")}}, "sim.duration: Input should be a finite number"),
        ({"sim": {"dt": 1.0, "duration": 0.5}}, "sim.dt: step 1 s is longer than sim.duration = 0.5 s"),
        ({"sim": {"duration": 0.00015}}, "sim.duration: 0.00015 s is not a whole number of steps"),
        ({"sim": {"method": "rk4"}}, "sim.method: unknown integrator 'rk4' (expected one of: "),
        ({"metrics": {"window": [0.5, 0.2]}}, "metrics.window: end 0.2 s must be after start 0.5 s"),
        ({"log": {"every": 0}}, "log.every: Input should be greater than or equal to 1 (got 0)"),
        ({"log": {"compression": "gzip"}}, "log.compression: Input should be 'none', 'zstd' or 'lz4' (got 'gzip')"),
        ({"name": "../escape"}, "name: String should match pattern"),
        ({"seed": "x"}, "seed: Input should be a valid integer"),
    ],
)
def test_bad_specs_name_field_and_value(data, message):
    with pytest.raises(SpecError) as info:
        parse_spec(data)
    assert message in str(info.value)


@pytest.mark.parametrize(
    "override, expected",
    [
        ("model.nope=1", "--set model.nope: model.nope is not a spec field"),
        ("nope.N=1", "--set nope.N: nope is not a spec field"),
        ("model.N.x=1", "model.N is a value, not a section"),
        ("disturbances.0.node=3", "disturbances[0] does not exist"),
        ("model.N", "expected PATH=VALUE"),
        ("model.N=[1", "--set model.N: not valid YAML"),
    ],
)
def test_set_errors_name_the_path(override, expected):
    with pytest.raises(SpecError) as info:
        load_spec(None, [override])
    assert expected in str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    "content, message",
    [
        ("model: {N: [1, 2\n", "not valid YAML (line 2"),
        ("- 1\n- 2\n", "not a rodrun spec: expected a mapping of fields at the top level, got list"),
        ("just a string\n", "not a rodrun spec: expected a mapping of fields at the top level, got str"),
    ],
)
def test_unparseable_files_name_the_file(tmp_path, content, message):
    path = write(tmp_path, content)
    with pytest.raises(SpecError) as info:
        load_spec(path)
    assert str(path) in str(info.value) and message in str(info.value)


def test_unreadable_files_name_the_file(tmp_path):
    with pytest.raises(SpecError, match=r"spec '.*missing\.yaml': cannot read: file not found"):
        load_spec(tmp_path / "missing.yaml")
    with pytest.raises(SpecError, match=r"a directory"):
        load_spec(tmp_path)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(SpecError, match=r"binary\.yaml': cannot read: not a text file"):
        load_spec(binary)


# ------------------------------------------------------------------ schema
def test_schema_documents_every_field():
    schema = json_schema()
    missing = []
    for model_name, definition in schema["$defs"].items():
        for field_name, prop in definition.get("properties", {}).items():
            if not prop.get("description") and field_name != "kind":
                missing.append(f"{model_name}.{field_name}")
    for field_name, prop in schema["properties"].items():
        if not prop.get("description"):
            missing.append(f"Experiment.{field_name}")
    assert missing == []


def shipped_specs() -> list[tuple[str, dict]]:
    """(where, data) of every shipped spec: configs/**/*.yaml that are not sweep files, and every YAML
    example in README.md and docs/*.md that is a spec (a sweep file has a base and axes)."""
    import re

    from rodrun.yamlio import parse_yaml

    root = Path(__file__).resolve().parents[1]
    found = [(str(p.relative_to(root)), p.read_text(encoding="utf-8")) for p in sorted((root / "configs").rglob("*.yaml"))]
    for doc in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        for k, block in enumerate(re.findall(r"```ya?ml\n(.*?)```", doc.read_text(encoding="utf-8"), re.S)):
            found.append((f"{doc.name} yaml block {k + 1}", block))
    specs = [(where, parse_yaml(text, where)) for where, text in found]
    return [(where, data) for where, data in specs if isinstance(data, dict) and "base" not in data]


def test_every_shipped_spec_validates_against_the_emitted_json_schema():
    """Issue 18 item 13: the schema refused the documented shorthand `controller.output: tip_position`
    (7 of the 9 configs failed in an editor). Every shipped spec passes Draft 2020-12 validation of the
    schema `rodrun schema` prints, and the schema still refuses what rodrun refuses."""
    jsonschema = pytest.importorskip("jsonschema")

    schema = json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    validator = jsonschema.Draft202012Validator(schema)
    specs = shipped_specs()
    assert len([w for w, _ in specs if w.startswith("configs")]) >= 9
    for where, data in specs:
        parse_spec(data, where)  # rodrun accepts it ...
        errors = [f"{'.'.join(map(str, e.absolute_path))}: {e.message[:120]}" for e in validator.iter_errors(data)]
        assert errors == [], where  # ... and so does an editor with the schema
    for bad in ({"controller": {"output": "tip_posture"}}, {"controller": {"output": 3}}, {"modle": {}}):
        assert not validator.is_valid(bad), bad
        with pytest.raises(SpecError):
            parse_spec(bad)
    assert validator.is_valid({"controller": {"output": "tip_pose"}})
    assert validator.is_valid({"controller": {"output": {"kind": "node_position", "node": "mid"}}})
    for model in ({"N": 20}, {"tendons": [{"offset": 0.01}]}):  # no kind: the planar rod only (oneOf: exactly one)
        assert validator.is_valid({"model": model}) and not validator.is_valid({"model": {**model, "kind": "spatial",
                                                                                         "base": {"x": 0.0}}})


def test_every_field_has_a_default_except_data_that_has_none():
    """Only the data of explicit states, waypoints, CSV files and disturbances is required."""
    required = {name: d.get("required", []) for name, d in json_schema()["$defs"].items() if d.get("required")}
    assert required == {
        # the planar and the spatial references share class names: the schema qualifies them by module
        "rodrun__references__Waypoints": ["times", "points"], "rodrun__references__CsvTrajectory": ["path"],
        "rodrun__references_spatial__Waypoints": ["times", "points"],
        "rodrun__references_spatial__CsvTrajectory": ["path"],
        "Disturbance": ["node", "force", "t_end"],
        "OpenLoop": ["torque"],  # and the profiles' data (below): an experiment defines them
        "Step": ["time", "level"], "Ramp": ["t_end", "end"], "Sine": ["amplitude", "frequency"],
        "Chirp": ["f0", "f1", "duration", "amplitude"], "Multisine": ["frequencies", "amplitude"],
        "CsvProfile": ["path"],
        # a tendon routing's data: helical turns, converging end offset, the table, the shorthand's segments
        "HelicalRouting": ["turns"], "ConvergingRouting": ["end_offset"], "TableRouting": ["offset"],
        "TendonSegments": ["segments", "offsets"],
        # the spatial rod's data: a section's material and size, an actuator's link, a load's place and force
        "CrossSection": ["E", "density", "outer_radius"], "MomentActuator": ["at"], "Load": ["at", "force"],
        "SpatialModel": ["kind"],  # the tag of the non-default rod kind (absent: planar), for the schema's oneOf
    }


def test_markdown_reference_is_fresh_and_lists_every_kind():
    from rodrun.schema_doc import markdown_reference

    text = markdown_reference()
    doc = Path(__file__).resolve().parents[1] / "docs" / "spec.md"
    assert doc.read_text(encoding="utf-8") == text, "docs/spec.md is stale: rodrun schema --markdown > docs/spec.md"
    for kind in ("sliding_mode", "pd", "circle", "line", "lissajous", "setpoint", "waypoints", "csv", "task_space",
                 "open_loop", "constant", "step", "ramp", "sine", "chirp", "multisine", "straight", "helical",
                 "converging", "table"):
        assert f"(kind `{kind}`)" in text
    assert "| `EI` | float | `0.14` | Bending stiffness, N m^2. |" in text
    from rodrun.integrate import METHODS

    method_row = next(line for line in text.splitlines() if line.startswith("| `method` |") and "ros2" in line)
    for name in METHODS:  # radau was missing (issue 18 item 19)
        assert f"{name} (" in method_row, name


def test_frozen_and_extra_forbidden():
    spec = Experiment()
    with pytest.raises(Exception):
        spec.seed = 3  # type: ignore[misc]
    assert yaml.safe_load(dump_resolved(spec))["plant"]["scale"] == {"density": 1.0, "stiffness": 1.0, "damping": 1.0}


def test_duplicate_key_is_rejected_naming_it(tmp_path):
    p = tmp_path / "dup.yaml"
    p.write_text("name: x\nmodel:\n  N: 20\n  N: 40\n")
    with pytest.raises(SpecError, match=r"line 4: duplicate key 'N'"):
        load_spec(p)


def test_run_names_of_variants_are_short_readable_and_distinct():
    from rodrun.runner import run_name

    assert run_name("circle", []) == "circle"
    assert run_name("circle", ["model.N=40", "controller.outer.kind=pd"]) == "circle_N40_kind-pd"
    assert run_name("circle", ["model.N=40", "model.N=80"]) == "circle_N80"  # the value that runs
    long = ["controller.outer={kind: pd, kp: 100}", "plant.scale.stiffness=0.8", "plant.scale.density=1.3"]
    other = long[:-1] + ["plant.scale.density=1.4"]
    a, b = run_name("circle", long), run_name("circle", other)
    assert len(a) <= 48 and a != b and a.startswith("circle_outer-kind-pd")
    for name in (a, b, run_name("x", ["reference.center=[0.01, 0.2]"])):
        parse_spec({"name": name})  # every derived name is a valid run name


def test_sim_names_runs_with_overrides_and_by_name(tmp_path):
    from typer.testing import CliRunner

    from rodrun.cli import app

    runner = CliRunner()
    for args, expected in ((["--set", "controller.outer.kind=pd"], "circle_duration0.01_kind-pd"),
                           (["--name", "mine"], "mine"), ([], "circle_duration0.01")):
        out = tmp_path / expected
        result = runner.invoke(app, ["sim", str(CIRCLE), "--set", "sim.duration=0.01", *args, "--out", str(out), "-q"])
        assert result.exit_code == 0, result.output
        assert yaml.safe_load((out / "spec.resolved.yaml").read_text())["name"] == expected


def test_replace_on_a_section_names_the_field_of_that_section():
    """Error lines are walked from the class being validated (they said '(top level)' for a section)."""
    from rodrun.experiment import Experiment, replace

    exp = Experiment()
    with pytest.raises(SpecError, match=r"^dt: Input should be greater than 0 \(got -1.0\)$"):
        replace(exp.sim, dt=-1.0)
    with pytest.raises(SpecError, match=r"^name: String should match pattern"):
        exp.replace(name="a[0]")
