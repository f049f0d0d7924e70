"""Experiment spec: round trip, configs, --set overrides, plant derivation, one-line errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from rodrun.errors import SpecError
from rodrun.experiment import PD, Arc, SlidingMode, Straight
from rodrun.model import RodParams, node_positions
from rodrun.references import Line, RampIn, Waypoints
from rodrun.spec import (
    ExperimentSpec,
    apply_overrides,
    build_experiment,
    build_plant,
    dump_resolved,
    json_schema,
    load_spec,
    parse_spec,
    plant_actuators,
    spec_hash,
)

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
    exp = build_experiment(spec)
    assert exp.duration == spec.sim.duration and exp.dt == spec.sim.dt


def test_round_trip_of_defaults_and_of_every_option(tmp_path):
    data = {
        "name": "everything",
        "seed": 7,
        "model": {"N": 12, "actuators": [12, 6, 3], "gravity": [0.0, -9.81], "base": {"x": 0.1, "theta": 1.0}},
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
    assert parse_spec({}) == ExperimentSpec()
    exp = build_experiment(spec)
    assert exp.plant.actuators == (24, 12, 6)  # same arc-length fractions as the model's 12, 6, 3
    assert exp.plant.EI == 0.2 and exp.plant.rhoA == pytest.approx(0.96)
    assert exp.observer.sensed_nodes == (12, 6)
    assert exp.log_every == 5 and exp.method == "euler" and exp.seed == 7
    assert exp.disturbances[0].node == 24 and exp.disturbances[0].force == (0.1, 0.0)
    assert isinstance(exp.reference, RampIn) and len(exp.reference.start) == 3


def test_file_stem_is_the_default_name(tmp_path):
    assert load_spec(write(tmp_path, "", "my-task.yaml")).name == "my-task"
    assert load_spec(write(tmp_path, "name: other\n", "my-task.yaml")).name == "other"


# ----------------------------------------------------- the paper's configs
def test_circle_config_is_the_paper_task():
    exp = build_experiment(load_spec(CONFIGS[CONFIG_IDS.index("circle")]))
    assert exp.model == RodParams()  # Table I, base at origin, theta_0 = pi/2, actuators 20 and 10
    np.testing.assert_allclose(node_positions(exp.model, np.full(20, math.pi / 2))[-1], [0.0, 0.275], atol=1e-15)
    p = exp.plant
    assert (p.EI, p.BI, p.rhoA, p.rhoI) == pytest.approx((0.14 * 0.9, 0.003 * 0.9, 0.8 * 1.1, 0.0))
    assert (p.N, p.L, p.actuators, p.base) == (20, 0.275, (20, 10), exp.model.base)
    assert exp.controller.outer == SlidingMode(alpha=40.0, k=80.0, c=40.0, smoothing="erf")  # Table II
    assert exp.controller.beta == 0.1 and exp.controller.rate_hz is None and exp.controller.torque_limit is None
    assert (exp.observer.Lp, exp.observer.Ld, exp.observer.sensed_nodes) == (0.5, 0.1, (20,))
    assert exp.plant_initial == Straight() and exp.observer_initial == Arc(tip_angle=0.3)
    assert exp.sensors.position_noise == 0.0 and exp.sensors.velocity_noise == 0.0
    assert (exp.duration, exp.dt) == (2.0, 1e-4)
    t = np.linspace(0.0, 2.0, 101)
    r, _, _ = exp.reference.evaluate_many(t)
    w = 2 * np.pi * 5.0
    np.testing.assert_allclose(r, np.stack([0.03 * np.cos(w * t), 0.24 + 0.03 * np.sin(w * t)], 1), atol=1e-15)
    assert load_spec(CONFIGS[CONFIG_IDS.index("circle")]).metrics.window == (0.3, None)


def test_line_and_pd_configs():
    line = build_experiment(load_spec(CONFIGS[CONFIG_IDS.index("line")]))
    t = np.linspace(0.0, 2.0, 101)
    r, _, _ = line.reference.evaluate_many(t)
    np.testing.assert_allclose(r, np.stack([0.03 * np.sin(2 * np.pi * 5 * t), np.full_like(t, 0.24)], 1), atol=1e-15)
    pd = build_experiment(load_spec(CONFIGS[CONFIG_IDS.index("circle_pd")]))
    assert pd.controller.outer == PD(kp=1600.0, kd=80.0)
    circle = build_experiment(load_spec(CONFIGS[CONFIG_IDS.index("circle")]))
    assert pd.plant == circle.plant and pd.reference == circle.reference and pd.model == circle.model


def test_beyond_the_paper_configs():
    get = lambda stem: build_experiment(load_spec(CONFIGS[CONFIG_IDS.index(stem)]))  # noqa: E731
    noisy = get("noisy_sampled")
    assert (noisy.sensors.position_noise, noisy.sensors.velocity_noise, noisy.controller.rate_hz) == (1e-4, 5e-3, 5000.0)
    limited = get("torque_limited")
    assert limited.controller.torque_limit == (5.0, 5.0)
    assert isinstance(limited.reference, RampIn) and limited.reference.duration == 0.1
    np.testing.assert_allclose(limited.reference.evaluate(0.0)[0], [0.0, 0.275], atol=1e-15)  # the straight tip
    fine = get("fine_plant")
    assert (fine.plant.N, fine.plant.actuators, fine.model.N) == (60, (60, 30), 20)
    grav = get("gravity")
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
    data = apply_overrides({}, ["sensors.position_noise=1e-3", "disturbances=[{node: 20, force: [0.1, 0], t_end: 1}]",
                                "disturbances.0.node=10", "disturbances.0.force=[0, 0.2]"])
    spec = parse_spec(data)
    assert spec.sensors.position_noise == 1e-3
    assert (spec.disturbances[0].node, spec.disturbances[0].force) == (10, (0.0, 0.2))


def test_set_below_a_bare_string_output_kind():
    """controller.output: tip_position (the shorthand of configs/circle.yaml) still takes output.kind / .node."""
    data = apply_overrides({"controller": {"output": "tip_position"}},
                           ["controller.output.kind=node_position", "controller.output.node=10"])
    assert parse_spec(data).controller.output.model_dump() == {"kind": "node_position", "node": 10}
    circle = next(p for p in CONFIGS if p.stem == "circle")
    spec = load_spec(circle, ["controller.output.kind=node_position", "controller.output.node=10"])
    assert (spec.controller.output.kind, spec.controller.output.node) == ("node_position", 10)
    with pytest.raises(SpecError, match="node is only used with kind node_position, not tip_position"):
        parse_spec(apply_overrides({"controller": {"output": "tip_position"}}, ["controller.output.node=10"]))


@pytest.mark.parametrize(
    "override, expected",
    [
        ("model.nope=1", "--set model.nope: model.nope is not a spec field"),
        ("nope.N=1", "--set nope.N: nope is not a spec field"),
        ("model.N.x=1", "model.N is a value, not a section"),
        ("controller.outer.kp=3", "controller.outer.kp is not a spec field (expected one of: kind, alpha, k, c, smoothing)"),
        ("disturbances.0.node=3", "disturbances[0] does not exist"),
        ("model.N", "expected PATH=VALUE"),
        ("model.N=[1", "--set model.N: value '[1' is not valid YAML"),
    ],
)
def test_set_errors_name_the_path(override, expected):
    with pytest.raises(SpecError) as info:
        load_spec(None, [override])
    assert expected in str(info.value)
    assert "\n" not in str(info.value)


def test_set_value_is_validated_like_the_file():
    with pytest.raises(SpecError, match=r"^model\.N: Input should be greater than or equal to 1 \(got 0\)$"):
        load_spec(None, ["model.N=0"])


# -------------------------------------------------------- plant derivation
def test_plant_scales_multiply_the_model():
    spec = parse_spec({"model": {"EI": 0.2, "BI": 0.01, "rhoA": 1.0, "rhoI": 1e-5},
                       "plant": {"scale": {"density": 1.5, "stiffness": 0.5, "damping": 2.0}}})
    p = build_plant(spec)
    assert (p.EI, p.BI, p.rhoA, p.rhoI) == pytest.approx((0.1, 0.02, 1.5, 1.5e-5))
    assert (p.N, p.L, p.actuators, p.gravity) == (20, 0.275, (20, 10), (0.0, 0.0))


def test_plant_outright_overrides():
    spec = parse_spec({"plant": {"L": 0.3, "gravity": [0, -9.81], "base": {"theta": 0.0}, "actuators": [19, 11],
                                 "BI": 0.004}})
    p = build_plant(spec)
    assert (p.L, p.gravity, p.base, p.actuators, p.BI) == (0.3, (0.0, -9.81), (0.0, 0.0, 0.0), (19, 11), 0.004)


@pytest.mark.parametrize("n_plant, expected", [(60, (60, 30)), (40, (40, 20)), (30, (30, 15)), (10, (10, 5)),
                                               (20, (20, 10))])
def test_plant_N_keeps_actuators_at_the_same_arc_length(n_plant, expected):
    assert build_plant(parse_spec({"plant": {"N": n_plant}})).actuators == expected


def test_actuator_mapping_rounds_and_clips():
    assert plant_actuators((20, 10, 1), 20, 7) == (7, 4, 1)  # 10 * 7 / 20 = 3.5 -> 4; 1 * 7 / 20 -> 0 -> clipped to 1
    assert plant_actuators((3,), 3, 100) == (100,)


def test_plant_override_and_scale_of_the_same_field_conflict():
    with pytest.raises(SpecError, match=r"plant\.EI: set outright \(0\.2\) while plant\.scale\.stiffness = 0\.9"):
        build_plant(parse_spec({"plant": {"EI": 0.2, "scale": {"stiffness": 0.9}}}))


def test_plant_actuator_count_must_match_the_model():
    with pytest.raises(SpecError, match=r"plant\.actuators: \[20\] has 1 links but model\.actuators has 2"):
        build_plant(parse_spec({"plant": {"actuators": [20]}}))


def test_ramp_in_starts_at_the_plant_initial_tip():
    spec = parse_spec({"plant": {"N": 30, "initial": {"shape": "arc", "tip_angle": 0.4}},
                       "reference": {"kind": "line", "ramp_in": 0.2}})
    exp = build_experiment(spec)
    theta = math.pi / 2 + 0.4 * np.arange(30) / 29
    tip = node_positions(exp.plant, theta)[-1]
    assert isinstance(exp.reference, RampIn) and isinstance(exp.reference.base, Line)
    np.testing.assert_allclose(exp.reference.evaluate(0.0)[0], tip, rtol=0, atol=1e-15)
    np.testing.assert_allclose(exp.reference.evaluate(0.25)[0], exp.reference.base.evaluate(0.25)[0], atol=1e-15)


def test_csv_reference_path_is_relative_to_the_spec(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "traj.csv").write_text("t,x,y\n0,0,0.275\n0.5,0.02,0.25\n1.0,0,0.24\n")
    spec = load_spec(write(tmp_path / "sub", "reference: {kind: csv, path: traj.csv}\n"))
    assert spec.reference.path == str((tmp_path / "sub" / "traj.csv").resolve())
    exp = build_experiment(spec)
    np.testing.assert_allclose(exp.reference.evaluate(0.5)[0], [0.02, 0.25], atol=1e-15)


# ------------------------------------------------------------- bad inputs
@pytest.mark.parametrize(
    "data, message",
    [
        ({"model": {"N": 0}}, "model.N: Input should be greater than or equal to 1 (got 0)"),
        ({"model": {"foo": 1}}, "model.foo: unknown field (expected one of: EI, BI, rhoA, rhoI, L, N, base, actuators, gravity) (got 1)"),
        ({"model": {"EI": "stiff"}}, "model.EI: Input should be a valid number, unable to parse string as a number (got 'stiff')"),
        ({"model": {"actuators": [25, 10]}}, "model.actuators: link 25 is not in 1..N = 1..20"),
        ({"model": {"actuators": [10, 10]}}, "model.actuators: duplicate links in [10, 10]"),
        ({"plant": {"N": 1}}, "plant.actuators: duplicate links in [1, 1] (model.actuators [20, 10] mapped to plant.N = 1)"),
        ({"plant": {"actuators": [61, 10]}}, "plant.actuators: link 61 is not in 1..N = 1..20"),
        ({"plant": {"scale": {"density": 0}}}, "plant.scale.density: Input should be greater than 0 (got 0)"),
        ({"plant": {"initial": {"shape": "blob"}}}, "plant.initial.shape: unknown shape 'blob' (expected one of: 'straight', 'arc', 'explicit')"),
        ({"plant": {"initial": {"shape": "explicit", "theta": [1.0, 2.0]}}}, "plant.initial.theta: needs 20 values (one per link), got 2"),
        ({"observer": {"sensed_nodes": [21]}}, "observer.sensed_nodes: node 21 is not in 1..N = 1..20"),
        ({"observer": {"sensed_nodes": [0]}}, "observer.sensed_nodes: node 0 is not in 1..N = 1..20"),
        ({"controller": {"outer": {"kind": "lqr"}}}, "controller.outer.kind: unknown kind 'lqr'"),
        ({"controller": {"outer": {"kind": "pd", "kp": -1}}}, "controller.outer.kp: Input should be greater than or equal to 0 (got -1)"),
        ({"controller": {"output": "tip_pose"}}, "controller.output: tip_pose has 3 components but model.actuators has 2 links"),
        ({"controller": {"output": {"kind": "node_position", "node": 30}}}, "controller.output.node: node 30 is not in 1..N = 1..20"),
        ({"controller": {"torque_limit": [5.0]}}, "controller.torque_limit: needs 2 values (one per actuator), got [5.0]"),
        ({"controller": {"torque_limit": [5.0, -1]}}, "controller.torque_limit[1]: Input should be greater than 0 (got -1)"),
        ({"controller": {"rate_hz": 3000}}, "controller.rate_hz: period 1/3000 s is not a whole number of plant steps"),
        ({"controller": {"rate_hz": 20000}}, "controller.rate_hz: period 1/20000 s is not a whole number of plant steps"),
        ({"sensors": {"rate_hz": 20000}}, "sensors.rate_hz: 20000 Hz is faster than the control rate 10000 Hz"),
        ({"sensors": {"position_noise": -1e-3}}, "sensors.position_noise: Input should be greater than or equal to 0 (got -0.001)"),
        ({"disturbances": [{"node": 21, "force": [0, 1], "t_end": 1}]}, "disturbances[0].node: node 21 is not in 1..N = 1..20 (plant)"),
        ({"disturbances": [{"node": 2, "force": [0, 1], "t_start": 1, "t_end": 0.5}]}, "disturbances[0]: t_end (0.5) must be after t_start (1.0)"),
        ({"disturbances": [{"node": 2, "force": [0, 1], "t_end": 1, "f": 2}]}, "disturbances[0].f: unknown field (expected one of: node, force, t_start, t_end) (got 2)"),
        ({"reference": {"kind": "spiral"}}, "reference.kind: unknown kind 'spiral'"),
        ({"reference": {"kind": "circle", "radius": 0}}, "reference.radius: Input should be greater than 0 (got 0)"),
        ({"reference": {"kind": "line", "direction": [0, 0]}}, "reference.direction: must be a non-zero vector, got (0.0, 0.0)"),
        ({"reference": {"kind": "circle", "angle": 1.0}}, "reference.angle: only used with output tip_pose"),
        ({"reference": {"kind": "waypoints", "times": [0, 1], "points": [[0, 0]]}}, "reference.points: Tuple should have at least 2 items after validation, not 1 (got [[0, 0]])"),
        ({"reference": {"kind": "waypoints", "times": [0, 1, 2], "points": [[0, 0], [0, 1]]}}, "reference.points: must have shape (3, 2) to match times, got shape (2, 2)"),
        ({"reference": {"kind": "waypoints", "times": [0, 1, 1], "points": [[0, 0], [0, 1], [1, 1]]}}, "reference.times: must be strictly increasing, got times[2]=1.0 after times[1]=1.0"),
        ({"reference": {"kind": "csv", "path": "/no/such.csv"}}, "reference.path: '/no/such.csv': cannot read file"),
        ({"sim": {"dt": 0}}, "sim.dt: Input should be greater than 0 (got 0)"),
        ({"sim": {"duration": float("inf")}}, "sim.duration: Input should be a finite number"),
        ({"sim": {"dt": 1.0, "duration": 0.5}}, "sim.dt: step 1 s is longer than sim.duration = 0.5 s"),
        ({"sim": {"method": "rk4"}}, "sim.method: unknown integrator 'rk4' (expected one of: euler, ros2, radau)"),
        ({"metrics": {"window": [0.5, 0.2]}}, "metrics.window: must satisfy 0 <= start < end (s) (got [0.5, 0.2])"),
        ({"log": {"every": 0}}, "log.every: Input should be greater than or equal to 1 (got 0)"),
        ({"name": "../escape"}, "name: String should match pattern"),
        ({"seed": "x"}, "seed: Input should be a valid integer"),
    ],
)
def test_bad_specs_give_one_line_naming_field_and_value(data, message):
    with pytest.raises(SpecError) as info:
        build_experiment(parse_spec(data))
    text = str(info.value)
    assert message in text
    assert "\n" not in text


def test_several_errors_still_make_one_line():
    with pytest.raises(SpecError) as info:
        parse_spec({"model": {"N": 0, "EI": -1}, "sim": {"dt": 0}})
    assert str(info.value).endswith("(+2 more)") and "\n" not in str(info.value)


@pytest.mark.parametrize(
    "content, message",
    [
        ("model: {N: [1, 2\n", "not valid YAML (line 2"),
        ("- 1\n- 2\n", "expected a mapping of spec fields at the top level, got list"),
        ("just a string\n", "expected a mapping of spec fields at the top level, got str"),
    ],
)
def test_unparseable_files_name_the_file(tmp_path, content, message):
    path = write(tmp_path, content)
    with pytest.raises(SpecError) as info:
        load_spec(path)
    assert str(path) in str(info.value) and message in str(info.value)


def test_unreadable_files_name_the_file(tmp_path):
    with pytest.raises(SpecError, match=r"cannot read spec .*missing\.yaml: No such file"):
        load_spec(tmp_path / "missing.yaml")
    with pytest.raises(SpecError, match=r"cannot read spec .*: Is a directory"):
        load_spec(tmp_path)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(SpecError, match=r"binary\.yaml: not a text file"):
        load_spec(binary)


# ------------------------------------------------------------------ schema
def test_schema_documents_every_field():
    schema = json_schema()
    missing = []
    for model_name, definition in schema["$defs"].items():
        for field_name, prop in definition.get("properties", {}).items():
            if not prop.get("description"):
                missing.append(f"{model_name}.{field_name}")
    for field_name, prop in schema["properties"].items():
        if not prop.get("description"):
            missing.append(f"ExperimentSpec.{field_name}")
    assert missing == []


def test_every_field_has_a_default_except_data_that_has_none():
    """Only the data of explicit states, waypoints, CSV files and disturbances is required."""
    required = {name: d.get("required", []) for name, d in json_schema()["$defs"].items() if d.get("required")}
    assert required == {
        "ExplicitSpec": ["theta"],
        "WaypointsSpec": ["times", "points"],
        "CsvSpec": ["path"],
        "DisturbanceSpec": ["node", "force", "t_end"],
    }


def test_frozen_and_extra_forbidden():
    spec = ExperimentSpec()
    with pytest.raises(Exception):
        spec.seed = 3  # type: ignore[misc]
    assert yaml.safe_load(dump_resolved(spec))["plant"]["scale"] == {"density": 1.0, "stiffness": 1.0, "damping": 1.0}


def test_duplicate_key_is_rejected_naming_it(tmp_path):
    from rodrun.errors import SpecError
    from rodrun.spec import load_spec

    p = tmp_path / "dup.yaml"
    p.write_text("name: x\nmodel:\n  N: 20\n  N: 40\n")
    with pytest.raises(SpecError, match=r"line 4: duplicate key 'N'"):
        load_spec(p)
