"""Displacement-driven tendons (issue 20): the spatial length gradient, statics with pulls, the kernel sets'
implicit drive stiffness, open-loop runs, and `rodrun statics --input` with pulls.

Independent references: finite differences of the path lengths, the tension statics at the tensions the
pulls give (a second solve of other equations), the library's planar Euler step (scipy's banded KKT, its own
Woodbury), the plain tension step at the step's end tension (the Woodbury identity read backwards), finite
differences of the drive's tension along the step, and the Newton statics a run settles to.
"""

from __future__ import annotations

import json
from types import SimpleNamespace as NS

import numpy as np
import pytest
import yaml

from conftest import ROOT, invoke
from conftest import one_line as assert_one_line_error
from rodrun import tendons as td
from rodrun.kernels import rods, uncompiled
from rodrun.kernels import spatial as ks
from rodrun.model import RodParams
from rodrun.spatial import model as sm
from rodrun.spatial.model import SpatialRod
from rodrun.spatial.statics import static_equilibrium, tendon_gradients, tendon_lengths
from test_spatial_model import random_state

SERVO = ROOT / "configs" / "tendon" / "two_segment_servo.yaml"
py_step = uncompiled(rods.rod_step)
py_applied = uncompiled(rods.rod_applied)
py_work = uncompiled(rods.rod_work_size)
py_geometry = uncompiled(rods.rod_geometry)
EI = 200e9 * np.pi * 1e-3**4 / 4  # issue 20's arc rod: E 200 GPa, radius 1 mm


def tendon(offset, angle=0.0, kind="straight", **routing):
    return NS(offset=offset, angle=angle, routing=NS(kind=kind, **routing), limits=(0.0, None))


def spatial_rod(N=8, **kw):
    kw.setdefault("gravity", (0.4, -9.81, 1.3))
    return SpatialRod(N=N, EI1=0.14, EI2=0.1, GJ=0.09, BI=0.003, BJ=0.002, rhoI=2e-5, rhoJ=3e-5, **kw)


def spatial_routing(N):
    """A helical tendon from the base and a table tendon from link 2 to 6."""
    return td.spatial_routing(N, [tendon(0.01, 0.3, "helical", turns=0.5),
                                  NS(offset=None, angle=0.0, limits=(0.0, None),
                                     routing=NS(kind="table", offset=(0.004, 0.012, 0.006), angle=(1.0, 2.5)))],
                              [0, 2], [N, N - 2])


def _rotate(q, j, axis, eps):
    out = q.copy()
    out[j] = sm.quat_mul(q[j:j + 1], sm.quat_from_rotvec(eps * np.eye(3)[axis][None]))[0]
    return out


# ------------------------------------------------------------------ the spatial path-length gradient
def test_spatial_length_gradient_matches_finite_differences_and_is_minus_the_loads(rng):
    """dl/d(delta) (tendon_gradients: minus the generalized forces of the loads per newton) against central
    differences of the path lengths in each body rotation; the kernel's power of the loads (the drive step's
    G . x) is minus the same gradient times x."""
    rod = spatial_rod()
    R = spatial_routing(rod.N)
    q, om = random_state(rod, rng, spread=0.2)
    ln, grad = tendon_gradients(rod, R, q)
    eps = 1e-6
    fd = np.empty_like(grad)
    for j in range(rod.N):
        for a in range(3):
            fd[:, j, a] = (tendon_lengths(rod, R, _rotate(q, j, a, eps)) - tendon_lengths(rod, R, _rotate(q, j, a, -eps))) / (2 * eps)
    assert np.abs(grad).max() > 1e-3
    np.testing.assert_allclose(grad, fd, rtol=0, atol=1e-9)  # truncation ~eps^2 l''' ~1e-13, round-off ~1e-10
    # the table tendon starts on link 2: turning link 1 moves all its points rigidly (only round-off is left)
    assert np.abs(grad[1, 0]).max() < 1e-15
    K = td.kernel_record(rod, R, td.displacement_drive(rod, R, 1e4))
    fac = np.empty((rod.N, ks.SPATIAL_NF))
    py_geometry(K, q.ravel(), fac)
    uncompiled(ks._tendon_columns)(K, q.ravel())
    np.testing.assert_allclose(K.ln, ln, rtol=1e-14)  # the kernel's own frames and nodes: the last bits differ
    x = om.ravel()
    for k in range(R.m):
        power = uncompiled(ks._tendon_power)(K, fac, k, x, 0, 3)
        assert power == pytest.approx(-grad[k].ravel() @ x, rel=1e-12)


# ------------------------------------------------------------------ statics with pulls
def test_spatial_displacement_statics_is_the_tension_statics_at_its_tensions():
    """Pulls d give tensions T (the drive's law at the equilibrium's path lengths); the tension statics at
    those T gives the same shape (both at the solver's tolerance 1e-10 EI/L). A tendon pulled out (d < 0)
    is slack: T = 0 exactly."""
    rod = SpatialRod.isotropic(EI=EI, GJ=EI / 1.3, N=30, L=0.5, rhoI=1e-6, rhoJ=2e-6)
    R = td.spatial_routing(rod.N, [tendon(0.015, 0.4), tendon(0.012, 2.0, end=20)], [0, 0], [rod.N, 20])
    drive = td.displacement_drive(rod, R, k_t=[5000.0, 8000.0], T0=[1.0, 0.0])
    d = np.array([0.004, -0.01])
    res = static_equilibrium(rod, routing=R, displacements=d, drive=drive)
    assert res.converged
    T = res.tensions
    np.testing.assert_array_equal(T, drive.tensions(tendon_lengths(rod, R, res.q), d))
    assert 1.0 < T[0] < 1.0 + 5000.0 * 0.004 and T[1] == 0.0
    ref = static_equilibrium(rod, routing=R, tensions=T)
    assert ref.converged
    assert np.linalg.norm(res.nodes[-1] - [0.0, 0.0, 0.5]) > 0.05  # a real bend
    np.testing.assert_allclose(res.nodes, ref.nodes, rtol=0, atol=1e-10)


@pytest.mark.parametrize("kind", ["planar", "spatial"])
def test_slack_tendons_give_zero_tension_and_the_straight_rod(kind):
    """Every tendon pulled out and no pretension: T = 0 exactly and the straight rod (no gravity)."""
    if kind == "planar":
        rod = RodParams(N=12, L=0.3, gravity=(0.0, 0.0))
        R = td.planar_routing(rod.N, [tendon(0.01), tendon(-0.008)], [0, 3], [rod.N, 9])
    else:
        rod = SpatialRod.isotropic(EI=EI, GJ=EI / 1.3, N=12, L=0.3)
        R = td.spatial_routing(rod.N, [tendon(0.01, 0.5), tendon(0.008, 2.0)], [0, 3], [rod.N, 9])
    from rodrun.statics import solve

    drive = td.displacement_drive(rod, R, k_t=[3000.0, 4000.0], T0=0.0)
    out = solve(rod, [-1e-3, -2e-5], routing=R, drive=drive)
    assert out["converged"] and out["tensions"] == [0.0, 0.0] and out["slack"] == [0, 1]
    straight = np.asarray(out["nodes"])[0] + np.outer(out["s"], straight_axis(rod))
    np.testing.assert_allclose(out["nodes"], straight, rtol=0, atol=1e-15)


def straight_axis(rod):
    return np.array(rod.base_direction) if isinstance(rod, SpatialRod) else np.array([np.cos(rod.base[2]),
                                                                                       np.sin(rod.base[2])])


# ------------------------------------------------------------------ the kernel sets' drive step
def _scratch(K, q, v, m):
    N = K.node_mass.shape[0]
    nf = 60 if isinstance(K, ks.SpatialRodK) else 13
    return (np.empty((N, nf)), np.empty((N, nf)), np.empty(py_work(K, m)), np.empty_like(q), np.empty_like(v))


def _step(K, q, v, h, u, method=1):
    fac, fac2, work, q1, v1 = _scratch(K, q, v, u.shape[0])
    width = 6 if isinstance(K, ks.SpatialRodK) else 3
    assert py_step(K, method, fac, 0, q, v, h, 0.0, u, np.empty((0, width)), q1, v1, work, fac2) == 0
    return q1, v1


def test_planar_kernel_drive_step_is_the_library_euler_step(rng):
    """The planar kernel set's Euler step with a drive == rodrun.tendons.euler_step (scipy's banded KKT
    and its own Woodbury solve: another implementation of the same step) to round-off, taut and slack
    tendons alike; rod_applied gives the tensions euler_step applied."""
    rod = RodParams(N=12)
    R = td.planar_routing(rod.N, [tendon(0.01), tendon(-0.01), tendon(0.006)], [0, 0, 2], [rod.N, 6, 10])
    drive = td.displacement_drive(rod, R, k_t=[2e4, 5e4, 1e4], T0=[0.5, 0.0, 0.2])
    th = rod.base[2] + np.cumsum(rng.normal(0.0, 0.05, rod.N))
    w = rng.normal(0.0, 1.0, rod.N)
    d = np.array([0.003, 0.002, -0.01])  # the third slack
    K = td.kernel_record(rod, R, drive)
    th1, w1 = _step(K, th, w, 1e-4, d)
    ref_th, ref_w, T = td.euler_step(rod, R, th, w, 1e-4, displacements=d, drive=drive)
    assert T[0] > 0 and T[1] > 0 and T[2] == 0.0
    np.testing.assert_allclose(w1, ref_w, rtol=0, atol=1e-11 * np.abs(ref_w).max())
    np.testing.assert_allclose(th1, ref_th, rtol=0, atol=1e-14)
    u = d.copy()
    py_applied(K, th, u)
    np.testing.assert_allclose(u, T, rtol=1e-14)


def _planar_case(rng):
    rod = RodParams(N=12)
    R = td.planar_routing(rod.N, [tendon(0.01), tendon(-0.01)], [0, 0], [rod.N, 6])
    drive = td.displacement_drive(rod, R, k_t=[2e4, 5e4], T0=[0.5, 0.0])
    th = rod.base[2] + np.cumsum(rng.normal(0.0, 0.05, rod.N))
    return rod, R, drive, th, rng.normal(0.0, 1.0, rod.N), lambda q: td.path_lengths(rod, R, q)[0]


def _spatial_case(rng):
    rod = spatial_rod()
    R = spatial_routing(rod.N)
    drive = td.displacement_drive(rod, R, k_t=[2e4, 5e4], T0=[0.5, 0.0])
    q, om = random_state(rod, rng, spread=0.1, rate=1.0)
    return rod, R, drive, q.ravel(), om.ravel(), lambda x: tendon_lengths(rod, R, x.reshape(-1, 4))


@pytest.mark.parametrize("case", [_planar_case, _spatial_case], ids=["planar", "spatial"])
def test_the_drive_stiffness_is_implicit_the_step_is_the_tension_step_at_its_end_tension(case, rng):
    """The Euler step with the drive's stiffness implicit applies the tension of the step's end linearized,
    T* = T_n + h k_t l_dot(v1) (l_dot = -G . v1, G the loads per newton): the plain tension step at T* lands
    on the same state (to round-off), and T* is the drive's tension at the step's end (finite differences
    along the step) up to second order in the step, far closer than the tension frozen at the start."""
    rod, R, drive, q, v, lengths = case(rng)
    d = np.array([0.003, 0.002])
    h = 1e-4
    K = td.kernel_record(rod, R, drive)
    q1, v1 = _step(K, q, v, h, d)
    T0 = drive.tensions(lengths(q), d)
    assert np.all(T0 > 0)
    # l_dot at v1 from the step's own geometry (q): the finite difference of l along the rotation by h v1
    if isinstance(rod, SpatialRod):
        fac = np.empty((rod.N, ks.SPATIAL_NF))
        py_geometry(K, q, fac)
        uncompiled(ks._tendon_columns)(K, q)
        ldot = np.array([-uncompiled(ks._tendon_power)(K, fac, k, v1, 0, 3) for k in range(R.m)])
    else:
        ldot = td.path_lengths(rod, R, q)[1] @ v1
    T_star = T0 + h * drive.k_t * ldot
    plain = td.kernel_record(rod, R)
    q2, v2 = _step(plain, q, v, h, T_star)
    np.testing.assert_allclose(v2, v1, rtol=0, atol=1e-12 * np.abs(v1).max())
    np.testing.assert_allclose(q2, q1, rtol=0, atol=1e-15)
    T_end = drive.tensions(lengths(q1), d)
    assert np.abs(T_end - T0).min() > 1e-4  # the step moves the tensions
    assert np.abs(T_star - T_end).max() < 1e-3 * np.abs(T_end - T0).max()


# ------------------------------------------------------------------ open-loop runs
def _planar_run(duration, profile, log_every=100):
    from rodrun.spec import parse_spec

    drive = {"kind": "displacement", "k_t": 3000.0, "pretension": 0.2}
    return parse_spec({"model": {"N": 10, "L": 0.3, "EI": 0.05, "BI": 0.007, "gravity": [0.0, -9.81],
                                 "tendons": [{"offset": 0.01, "drive": drive}, {"offset": -0.01, "end": "mid", "drive": drive}]},
                       "controller": {"kind": "open_loop", "torque": profile},
                       "sim": {"method": "euler", "dt": 1e-4, "duration": duration}, "log": {"every": log_every}})


@pytest.mark.slow  # 2.5 s of simulation; the drive tick itself: test_drive_runs_compiled_equal_the_python_engine
def test_open_loop_planar_run_with_constant_pulls_settles_to_the_displacement_statics():
    """A planar rod with two displacement-driven tendons, constant pulls (one slack): the run's last state
    is the Newton statics of the pulls; /control u logs the drive's tensions, u_cmd the pulls."""
    from rodrun.sim import simulate
    from rodrun.statics import solve

    exp = _planar_run(2.5, {"kind": "constant", "level": [0.002, -0.003]})
    run = simulate(exp)
    assert run.end.status == "completed", run.end.message
    res = exp.resolved
    ref = solve(res.plant, [0.002, -0.003], routing=res.tendons_plant, drive=res.drive_plant)
    assert ref["converged"] and ref["slack"] == [1]
    pl, ctl = run.channels["/plant"], run.channels["/control"]
    nodes = np.stack([pl["x"][-1], pl["y"][-1]], axis=1)
    assert np.abs(ref["nodes"][-1] - ref["nodes"][0]).min() > 0.01
    assert np.max(np.abs(nodes - ref["nodes"])) < 1e-9  # the decay left after 2.5 s: 1.6e-10 m (library step)
    np.testing.assert_array_equal(ctl["u_cmd"][-1], [0.002, -0.003])
    np.testing.assert_allclose(ctl["u"][-1], ref["tensions"], rtol=1e-7)
    assert ctl["u"][-1][1] == 0.0


def test_drive_runs_compiled_equal_the_python_engine():
    """The drive's step and logging in the compiled tick and its uncompiled twin: the same bits (a sine pull
    that takes the second tendon through slack and taut, 300 ticks)."""
    from rodrun.sim import simulate
    from test_stepper import _assert_identical

    exp = _planar_run(0.03, {"kind": "sine", "amplitude": [0.002, 0.004], "frequency": 30.0}, log_every=1)
    a, b = simulate(exp, engine="compiled"), simulate(exp, engine="python")
    assert a.end.status == "completed"
    T = a.channels["/control"]["u"]
    assert np.any(T[:, 1] == 0.0) and np.any(T[:, 1] > 0.0)
    _assert_identical(a, b)


@pytest.mark.slow  # 3 s of the spatial robot plus its own stepper's compile: ~65 s from empty caches
def test_the_servo_robot_settles_to_its_displacement_statics():
    """configs/tendon/two_segment_servo.yaml (the spatial two-segment robot, steel tendons pulled by servos):
    its open-loop run settles to `rodrun statics --input` of its pulls; the tensions logged are the statics'."""
    from rodrun.sim import simulate
    from rodrun.spec import load_spec
    from rodrun.statics import solve

    exp = load_spec(SERVO, [])
    run = simulate(exp)
    assert run.end.status == "completed", run.end.message
    res = exp.resolved
    ctl = run.channels["/control"]
    ref = solve(res.plant, ctl["u_cmd"][-1], routing=res.tendons_plant, drive=res.drive_plant)
    assert ref["converged"]
    pl = run.channels["/plant"]
    nodes = np.stack([pl["x"][-1], pl["y"][-1], pl["z"][-1]], axis=1)
    assert np.linalg.norm(ref["nodes"][-1] - [0.0, 0.0, 0.4]) > 0.01
    assert np.max(np.abs(nodes - ref["nodes"])) < 1e-9  # measured 3e-11 m after 3 s
    np.testing.assert_allclose(ctl["u"][-1], ref["tensions"], rtol=1e-6)


# ------------------------------------------------------------------ rodrun statics --input with pulls
def _planar_spec(tmp_path, drive):
    """Two tendons, the first with this drive, the second with a good one."""
    good = {"kind": "displacement", "k_t": 4000.0, "pretension": 0.5}
    data = {"name": "servo", "model": {"N": 12, "L": 0.3, "gravity": [0.0, 0.0],
                                       "tendons": [{"offset": 0.01, "drive": drive}, {"offset": -0.01, "drive": good}]}}
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_statics_cli_takes_pulls_and_reports_tensions_and_slack(tmp_path):
    spec = _planar_spec(tmp_path, {"kind": "displacement", "k_t": 4000.0, "pretension": 0.5})
    out = invoke("statics", spec, "--input", "0.002,-0.01", "--json")
    assert out.exit_code == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["converged"] and data["slack"] == [1] and data["tensions"][1] == 0.0
    from rodrun.spec import load_rods
    from rodrun.statics import solve

    res = load_rods(spec, []).resolved
    ref = solve(res.plant, [0.002, -0.01], routing=res.tendons_plant, drive=res.drive_plant)
    assert data["tensions"] == ref["tensions"] and data["nodes"] == np.asarray(ref["nodes"]).tolist()
    text = invoke("statics", spec, "--input", "0.002,-0.01")
    assert "tendon tensions:" in text.stdout and "slack: tendons [1]" in text.stdout
    assert "pull displacements m of displacement-driven tendons" in " ".join(invoke("statics", "--help").stdout.split())


@pytest.mark.parametrize("drive, inputs, needles", [
    ({"kind": "displacement", "k_t": 4000.0}, "0.002", ("--input", "needs 2 finite values", "pull displacements")),
    ({"kind": "displacement", "k_t": -4000.0}, "0.002,0.0", ("model.tendons[0].drive.k_t", "greater than 0")),
    ({"kind": "displacement", "k_t": 4000.0, "E": 2e11, "area": 7e-8}, "0.002,0.0",
     ("model.tendons[0].drive", "give k_t or E and area")),
])
def test_statics_cli_refuses_bad_pulls_and_drives_in_one_line(tmp_path, drive, inputs, needles):
    out = invoke("statics", _planar_spec(tmp_path, drive), "--input", inputs)
    assert out.exit_code == 2
    assert_one_line_error(out.stderr, *needles)


def test_a_rod_sections_only_drive_spec_is_valid_with_euler_and_an_explicit_ros2_is_refused(tmp_path):
    """CLARIFICATIONS: a spec with only rod sections is valid for every rod kind; displacement drives step
    with Euler only, so that is their default method, and asking for ros2 is one line naming sim.method."""
    from rodrun.spec import load_spec

    spec = _planar_spec(tmp_path, {"kind": "displacement", "k_t": 4000.0, "pretension": 0.5})
    exp = load_spec(spec, [])
    assert exp.sim.method == "euler" and exp.controller.kind == "open_loop"
    out = invoke("validate", spec, "--set", "sim.method=ros2")
    assert out.exit_code == 2
    assert_one_line_error(out.stderr, "sim.method", "euler", "ros2")
    assert invoke("validate", spec).exit_code == 0
