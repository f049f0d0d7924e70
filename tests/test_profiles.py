"""Torque profiles (rodrun.profiles): values against closed forms, vectorized = pointwise,
per-actuator broadcasting, CSV tables and loud validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rodrun.errors import ParameterError
from rodrun.profiles import (
    PROFILES,
    Chirp,
    Constant,
    CsvProfile,
    Multisine,
    Ramp,
    Sine,
    Stack,
    Step,
    TorqueProfile,
)
from rodrun.errors import SpecError
from rodrun.spec import parse_spec


def _all_profiles(tmp_path):
    csv = tmp_path / "u.csv"
    csv.write_text("t,u1,u2\n0,0,1\n0.1,0.2,1\n0.3,-0.2,0\n")
    return [
        Constant([0.1, -0.2]),
        Step(time=0.05, level=[0.1, 0.0], initial=0.01),
        Ramp(t_end=0.2, end=[0.1, 0.3], t_start=0.05),
        Sine(amplitude=[0.02, 0.01], frequency=3.0, phase=[0.0, 1.0], offset=0.005),
        Chirp(f0=1.0, f1=30.0, duration=0.4, amplitude=[0.02, 0.0]),
        Chirp(f0=1.0, f1=30.0, duration=0.4, amplitude=[0.02, 0.0], method="log", t_start=0.1),
        Multisine(frequencies=[2.0, 5.0, 19.0], amplitude=[0.01, 0.02]),
        CsvProfile(str(csv)),
        CsvProfile(str(csv), interpolation="zoh"),
        Stack((Sine(amplitude=0.02, frequency=3.0), Constant(0.0))),
    ]


def test_registry_names_every_kind():
    assert set(PROFILES) == {"constant", "step", "ramp", "sine", "chirp", "multisine", "csv"}


def test_sample_equals_evaluate_and_has_shape(tmp_path):
    t = np.linspace(-0.05, 0.6, 57)
    for p in _all_profiles(tmp_path):
        assert isinstance(p, TorqueProfile)
        assert p.m == 2, p
        u = p.sample(t)
        assert u.shape == (t.size, 2), p
        for k in (0, 13, 30, 56):
            np.testing.assert_array_equal(p.evaluate(float(t[k])), u[k])


def test_step_ramp_sine_closed_forms():
    s = Step(time=0.5, level=[2.0, 3.0], initial=[1.0, 0.0])
    np.testing.assert_array_equal(s.sample(np.array([0.0, 0.4999, 0.5, 2.0])),
                                  [[1, 0], [1, 0], [2, 3], [2, 3]])
    r = Ramp(t_start=1.0, t_end=3.0, start=1.0, end=[3.0, -1.0]).resolve(2)
    np.testing.assert_allclose(r.sample(np.array([0.0, 1.0, 2.0, 3.0, 9.0])),
                               [[1, 1], [1, 1], [2, 0], [3, -1], [3, -1]], rtol=0, atol=1e-15)
    sn = Sine(amplitude=2.0, frequency=5.0, phase=0.3, offset=1.0)
    t = np.linspace(0, 1, 11)
    np.testing.assert_allclose(sn.sample(t)[:, 0], 1.0 + 2.0 * np.sin(2 * np.pi * 5.0 * t + 0.3), rtol=0, atol=1e-15)


@pytest.mark.parametrize("method", ["linear", "log"])
def test_chirp_instantaneous_frequency_and_window(method):
    c = Chirp(f0=2.0, f1=40.0, duration=1.5, amplitude=1.0, method=method, t_start=0.25)
    # the phase's derivative (central differences, error ~ h^2 phi''' ~ 1e-9 rad/s) is 2 pi f(t)
    tau = np.linspace(0.01, 1.49, 50)
    h = 1e-6
    dphi = (c.phase(tau + h) - c.phase(tau - h)) / (2 * h)
    np.testing.assert_allclose(dphi / (2 * np.pi), c.frequency(tau + 0.25), rtol=1e-7)
    assert c.frequency(np.array(0.25)) == pytest.approx(2.0) and c.frequency(np.array(1.75)) == pytest.approx(40.0)
    # starts continuously at the offset (phi(0) = 0), zero outside the sweep
    u = c.sample(np.array([0.0, 0.2499, 0.25, 1.7501, 5.0]))[:, 0]
    np.testing.assert_array_equal(u[[0, 1, 2, 3, 4]], [0.0, 0.0, 0.0, 0.0, 0.0])
    inside = c.sample(np.linspace(0.3, 1.7, 200))[:, 0]
    assert np.max(np.abs(inside)) <= 1.0 and np.max(np.abs(inside)) > 0.99


def test_chirp_log_sweep_closed_form():
    c = Chirp(f0=1.0, f1=8.0, duration=3.0, amplitude=1.0, method="log")
    # f(t) = f0 2^t here (f1/f0 = 8 over 3 s): a doubling per second
    np.testing.assert_allclose(c.frequency(np.array([0.0, 1.0, 2.0, 3.0])), [1, 2, 4, 8], rtol=1e-14)
    k = math.log(8.0)
    np.testing.assert_allclose(c.phase(np.array([3.0])), [2 * np.pi * 3.0 / k * 7.0], rtol=1e-14)


def test_multisine_components_and_schroeder_crest_factor():
    f = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
    t = np.linspace(0.0, 1.0, 20001)  # one common period
    zero = Multisine(frequencies=f, amplitude=1.0, phases="zero").sample(t)[:, 0]
    np.testing.assert_allclose(zero, np.sin(2 * np.pi * np.outer(t, f)).sum(axis=1), rtol=0, atol=1e-12)
    schroeder = Multisine(frequencies=f, amplitude=1.0).sample(t)[:, 0]
    crest = lambda u: np.max(np.abs(u)) / np.sqrt(np.mean(u * u))  # noqa: E731
    # same power (K/2 per unit amplitude); Schroeder's crest factor is ~1.7-1.9 for a flat spectrum
    # (measured 1.89 here) against 3.07 for zero phases
    assert np.mean(schroeder**2) == pytest.approx(len(f) / 2, rel=1e-3)
    assert crest(schroeder) < 2.0 and crest(schroeder) < 0.7 * crest(zero)
    explicit = Multisine(frequencies=[3.0, 7.0], amplitude=[0.5, 1.0], phases=[0.1, 0.2], offset=0.25)
    u = explicit.sample(np.array([0.3]))
    base = np.sin(2 * np.pi * 3.0 * 0.3 + 0.1) + np.sin(2 * np.pi * 7.0 * 0.3 + 0.2)
    np.testing.assert_allclose(u, [[0.25 + 0.5 * base, 0.25 + base]], rtol=1e-14)


def test_csv_profile_linear_and_zoh(tmp_path):
    path = tmp_path / "u.csv"
    path.write_text("# a comment\nt,u1,u2\n\n0.0,0.0,1.0\n0.1,0.2,1.0\n0.3,-0.2,0.0\n")
    lin = CsvProfile(str(path))
    zoh = CsvProfile(str(path), interpolation="zoh")
    t = np.array([-1.0, 0.0, 0.05, 0.1, 0.2, 0.2999, 0.3, 5.0])
    np.testing.assert_allclose(lin.sample(t)[:, 0], [0.0, 0.0, 0.1, 0.2, 0.0, -0.2 + 0.0001 * 0.4 / 0.2, -0.2, -0.2],
                               rtol=0, atol=1e-12)
    np.testing.assert_array_equal(zoh.sample(t)[:, 0], [0.0, 0.0, 0.0, 0.2, 0.2, 0.2, -0.2, -0.2])
    np.testing.assert_array_equal(zoh.sample(t)[:, 1], [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0])
    assert lin.times == (0.0, 0.1, 0.3) and lin.values[2] == (-0.2, 0.0)


def test_resolve_broadcasts_and_rejects_mismatch(tmp_path):
    c = Chirp(f0=1.0, f1=20.0, duration=1.0, amplitude=0.02)
    assert c.m == 1
    r = c.resolve(2)
    assert r.m == 2 and r.amplitude == (0.02, 0.02)
    np.testing.assert_array_equal(r.sample(np.array([0.3]))[0, 0], r.sample(np.array([0.3]))[0, 1])
    with pytest.raises(ParameterError, match=r"Chirp\.amplitude has 3 values, the rod has 2 actuators"):
        Chirp(f0=1.0, f1=20.0, duration=1.0, amplitude=[1, 2, 3]).resolve(2)
    with pytest.raises(ParameterError, match="torque profiles drive 1\\+1 = 2 actuators, the rod has 3"):
        Stack((Constant(0.0), Constant(1.0))).resolve(3)
    path = tmp_path / "u.csv"
    path.write_text("t,u1\n0,0\n1,1\n")
    with pytest.raises(ParameterError, match="has 1 torque columns, the rod has 2 actuators"):
        CsvProfile(str(path)).resolve(2)


def _open_loop(torque, **extra):
    return parse_spec({"controller": {"kind": "open_loop", "torque": torque}, **extra})


def test_the_spec_schema_builds_profiles_and_names_bad_keys():
    """controller: {kind: open_loop, torque: ...} validates these classes directly (one schema)."""
    exp = _open_loop({"kind": "chirp", "f0": 1.0, "f1": 30.0, "duration": 2.0, "amplitude": [0.02, 0.0]})
    p = exp.resolved.torque_profile
    assert isinstance(p, Chirp) and p.m == 2 and exp.reference is None and exp.resolved.reference is None
    parts = [{"kind": "sine", "amplitude": 0.01, "frequency": 3.5}, {"kind": "constant", "level": 0.0}]
    s = _open_loop(parts).resolved.torque_profile
    assert isinstance(s, Stack) and s.m == 2
    assert _open_loop({"kind": "constant", "level": 0.3}).resolved.torque_profile.level == (0.3, 0.3)  # broadcast
    with pytest.raises(SpecError, match=r"controller\.torque\[1\]\.kind: unknown kind 'wobble'"):
        _open_loop([{"kind": "constant"}, {"kind": "wobble"}])
    with pytest.raises(SpecError, match=r"controller\.torque\.freq: unknown field"):
        _open_loop({"kind": "sine", "amplitude": 1.0, "freq": 2.0})
    with pytest.raises(SpecError) as info:
        _open_loop({"kind": "chirp", "f0": 1.0})
    assert {"controller.torque.f1: required field is missing", "controller.torque.duration: required field is missing",
            "controller.torque.amplitude: required field is missing"} <= set(str(info.value).split("\n"))
    with pytest.raises(SpecError, match=r"Constant.level has 3 values, the rod has 2 actuators"):
        _open_loop({"kind": "constant", "level": [1, 2, 3]})
    with pytest.raises(SpecError, match=r"the torque profiles drive 1\+1\+1 = 3 actuators, the rod has 2"):
        _open_loop([{"kind": "constant"}] * 3)
    # a reference may still be given (then tracked as a metric); the task_space controller needs one
    assert _open_loop({"kind": "constant"}, reference={"kind": "circle"}).resolved.reference is not None
    with pytest.raises(SpecError, match="the task_space controller needs a reference"):
        parse_spec({"reference": None})


def test_open_loop_config_and_csv_profile_path_relative_to_the_spec(tmp_path):
    from pathlib import Path

    from rodrun.spec import dump_resolved, load_spec

    cfg = Path(__file__).resolve().parents[1] / "configs" / "openloop_chirp.yaml"
    exp = load_spec(cfg)
    assert exp.controller.kind == "open_loop" and exp.resolved.torque_profile.amplitude == (0.03, 0.0)
    assert load_spec(cfg, ["controller.torque.f1=20"]).controller.torque.f1 == 20.0
    again = tmp_path / "again.yaml"
    again.write_text(dump_resolved(exp))
    assert load_spec(again) == exp.replace(name="again") or load_spec(again).controller == exp.controller
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "u.csv").write_text("t,u1,u2\n0,0,0\n1,0.1,0\n")
    spec = tmp_path / "d" / "s.yaml"
    spec.write_text("controller: {kind: open_loop, torque: {kind: csv, path: u.csv, interpolation: zoh}}\n")
    exp = load_spec(spec)
    assert exp.controller.torque.path == str((tmp_path / "d" / "u.csv").resolve())
    np.testing.assert_allclose(exp.resolved.torque_profile.evaluate(0.5), [0.0, 0.0])


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: Chirp(f0=0.0, f1=10.0, duration=1.0, amplitude=1.0, method="log"), r"Chirp\.f0 must be > 0 Hz"),
        (lambda: Chirp(f0=5.0, f1=5.0, duration=1.0, amplitude=1.0, method="log"), r"Chirp\.f1 must differ"),
        (lambda: Chirp(f0=1.0, f1=10.0, duration=0.0, amplitude=1.0), r"Chirp\.duration must be > 0"),
        (lambda: Chirp(f0=1.0, f1=10.0, duration=1.0, amplitude=1.0, method="cubic"), r"Chirp\.method must be one of"),
        (lambda: Sine(amplitude=[1.0, float("nan")], frequency=1.0), r"Sine\.amplitude\[1\] must be finite"),
        (lambda: Sine(amplitude=1.0, frequency=-2.0), r"Sine\.frequency must be > 0"),
        (lambda: Sine(amplitude=[1.0, 2.0], frequency=1.0, offset=[0, 0, 0]),
         r"Sine\.amplitude has 2 values but Sine\.offset has 3"),
        (lambda: Step(time=-1.0, level=1.0), r"Step\.time must be >= 0"),
        (lambda: Step(time=0.1, level=True), r"Step\.level must be a number"),
        (lambda: Ramp(t_start=1.0, t_end=1.0, end=1.0), r"Ramp\.t_end must be > Ramp\.t_start"),
        (lambda: Multisine(frequencies=[1.0, 1.0], amplitude=1.0), r"Multisine\.frequencies must be distinct"),
        (lambda: Multisine(frequencies=[1.0, 2.0], amplitude=1.0, phases=[0.0]), r"Multisine\.phases has 1 values"),
        (lambda: Multisine(frequencies=[], amplitude=1.0), r"Multisine\.frequencies must be a list"),
        (lambda: CsvProfile("x.csv", interpolation="cubic"), r"CsvProfile\.interpolation must be one of"),
        (lambda: Stack(()), r"Stack\.parts must be a list"),
    ],
)
def test_validation_names_the_field(make, message):
    with pytest.raises(ParameterError, match=message):
        make()


@pytest.mark.parametrize(
    "text, message",
    [
        ("", r"empty \(no header line\)"),
        ("0,1,2\n1,2,3\n", r"line 1: the first line must be a header"),
        ("t,u2\n0,1\n", r"line 1: header must be t,u1,...,um"),
        ("t,u1\n0,1\n0,2\n", r"row 2 \(line 3\), column t: times must increase strictly"),
        ("t,u1\n0,1\n0.1,nan\n", r"row 2 \(line 3\), column u1: must be finite"),
        ("t,u1\n0,1\n0.1,abc\n", r"row 2 \(line 3\), column u1: not a number"),
        ("t,u1\n0,1\n0.1\n", r"row 2 \(line 3\): expected 2 columns"),
        ("t,u1,u1\n0,1,1\n", r"column u1 appears twice"),
        ("t,secret\n0,x\n", r"row 1 \(line 2\), column 2: not a number"),
        ("t,u1\n", r"no data rows"),
    ],
)
def test_csv_profile_bad_files(tmp_path, text, message):
    path = tmp_path / "u.csv"
    path.write_text(text)
    with pytest.raises(ParameterError, match=message) as info:
        CsvProfile(str(path))
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_csv_profile_missing_file_and_directory(tmp_path):
    with pytest.raises(ParameterError, match="file not found"):
        CsvProfile(str(tmp_path / "nope.csv"))
    with pytest.raises(ParameterError, match="directory"):
        CsvProfile(str(tmp_path))


def test_open_loop_run_metrics_say_there_is_no_reference(tmp_path):
    """An open-loop run without a reference has no tracking error (null, with the reason), but its
    torque and estimation metrics (how well tip sensing rebuilds the shape without feedback)."""
    from pathlib import Path

    from rodrun.runner import run_sim
    from rodrun.spec import load_spec

    cfg = Path(__file__).resolve().parents[1] / "configs" / "openloop_chirp.yaml"
    exp = load_spec(cfg, ["sim.duration=0.1", "metrics.window=[0.0, null]", "model.N=8"])
    outcome = run_sim(exp, out=tmp_path / "run")
    m = outcome.metrics
    assert m["status"] == "completed" and m["tip_error_rms"] is None and m["settle_time"] is None
    assert "no reference to track" in m["reasons"]["tip_error_rms"]
    u = outcome.result.channels["/control"]["u"]
    t = outcome.result.channels["/control"]["t"]
    np.testing.assert_allclose(u, exp.resolved.torque_profile.sample(t), rtol=0, atol=1e-15)  # open loop: u = profile
    assert m["torque_peak"] == pytest.approx(np.abs(u).max(), rel=1e-12) and m["estimation_error_rms"] > 0
