"""3D references (issue 21): analytic derivatives vs finite differences, circle/helix geometry exactly,
the shipped task's circle, splines and CSV, ramp-in, reach, validation."""

from __future__ import annotations

import dataclasses
import math
import pickle

import numpy as np
import pytest
from fd_oracle import assert_derivatives_match_central_differences, fd_error_slopes
from numpy.testing import assert_allclose, assert_array_equal
from pydantic import TypeAdapter

from rodrun import references as planar
from rodrun.errors import ParameterError, SpecError
from rodrun.experiment import union_of
from rodrun.references import RampIn, Reference, check_reachable
from rodrun.references_spatial import (
    SPATIAL_REFERENCES,
    TASK_AXES,
    Circle,
    CsvTrajectory,
    Helix,
    Line,
    Lissajous,
    Setpoint,
    Waypoints,
    plane_axes,
)

C30, S30 = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
TASK_V = (0.0, C30, S30)


@pytest.fixture(autouse=True)
def _loud_numerics():
    with np.errstate(all="raise"):
        yield


# Each case: a reference and times (s) at which it is smooth over [t - 2h, t + 2h]
# (away from spline knots and end points and from the ramp's end points).
WAYPOINTS = Waypoints(times=[0.0, 0.15, 0.35, 0.5],
                      points=[[0.0, 0.0, 0.275], [0.02, -0.01, 0.25], [-0.03, 0.02, 0.23], [0.0, 0.0, 0.24]])
CASES = {
    "task_circle": (Circle(), np.linspace(0.0, 0.2, 9)),
    "circle_normal_cw": (Circle((0.01, 0.02, 0.2), 0.05, 3.0, phase=0.7, direction=-1, normal=(1.0, 2.0, -0.5)),
                         np.linspace(0.0, 0.3, 7)),
    "helix": (Helix((0.0, 0.0, 0.2), 0.02, 4.0, pitch=0.01, axes=((0, 1, 0), (0, 0, 2))), np.linspace(0, 0.3, 7)),
    "helix_cw_negative_pitch": (Helix(radius=0.01, frequency=7.0, direction=-1, pitch=-0.004, phase=-1.0),
                                np.linspace(0.0, 0.3, 7)),
    "line_oblique": (Line((0.0, 0.01, 0.2), 0.02, 7.0, direction=(1.0, -2.0, 0.5), phase=0.3),
                     np.linspace(0.0, 0.2, 7)),
    "lissajous": (Lissajous((0.0, 0.0, 0.24), (0.03, 0.015, 0.01), (5.0, 10.0, 2.5), phase=(0.4, -1.0, 0.2)),
                  np.linspace(0.0, 0.5, 7)),
    "setpoint": (Setpoint((0.01, 0.02, 0.25)), np.array([0.0, 0.3, 2.0])),
    "waypoints": (WAYPOINTS, np.array([0.05, 0.1, 0.2, 0.3, 0.4, 0.45])),
    "waypoints_natural": (Waypoints([0.0, 0.2, 0.5], [[0.0, 0.0, 0.27], [0.02, 0.01, 0.25], [0.0, 0.0, 0.24]],
                                    bc="natural"), np.array([0.05, 0.15, 0.3, 0.45])),
    "ramp_task_circle": (RampIn(Circle(), start=(0.0, 0.0, 0.275), duration=0.1),
                         np.array([0.01, 0.03, 0.05, 0.07, 0.09, 0.15])),
}


@pytest.mark.parametrize("name", CASES)
def test_analytic_derivatives_match_central_differences(name):
    """r_dot vs central FD of r, r_ddot vs central FD of r_dot, at h = 1e-6 s.

    Error of a central difference: truncation h^2/6 |f'''| plus rounding ~eps |f| / h. The fastest content
    is 10 Hz with amplitude <= 0.05 m (|r'''| <= A w^3 ~ 1.2e4 m/s^3; the ramp's quintic adds
    ~60 |offset| / T^3), so truncation is <~ 1e-9 of the derivative's scale and rounding ~1e-10: a tolerance
    of 1e-7 x scale leaves > 100x margin; a wrong factor, sign or product-rule term is O(1) x scale.
    """
    ref, times = CASES[name]
    assert_derivatives_match_central_differences(ref, times, h=1e-6, rel=1e-7)


@pytest.mark.parametrize("name", ["task_circle", "helix", "lissajous", "ramp_task_circle"])
def test_finite_differences_converge_to_analytic_at_second_order(name):
    """A wrong analytic r_ddot would make the FD error plateau instead of falling as h^2."""
    ref, times = CASES[name]
    hs = np.array([4e-3, 2e-3, 1e-3]) * (0.25 if name == "ramp_task_circle" else 1.0)
    slopes = fd_error_slopes(ref, times, hs)
    assert_allclose(slopes, 2.0, atol=0.1)


@pytest.mark.parametrize("name", CASES)
def test_evaluate_is_the_row_of_evaluate_many_and_shapes_are_3(name):
    ref, times = CASES[name]
    assert isinstance(ref, Reference)
    many = ref.evaluate_many(times)
    for k, t in enumerate(times):
        one = ref.evaluate(float(t))
        for a, b in zip(one, many):
            assert a.shape == (3,) and a.dtype == np.float64
            # the same order of operations; libm's vs numpy's sin/cos (splines: Horner vs scipy's PPoly)
            # differ in the last bits: a few ulp of the largest magnitude
            assert_allclose(a, b[k], rtol=0, atol=8 * np.finfo(float).eps * max(np.abs(b).max(), 1.0))
    assert all(m.shape == (times.shape[0], 3) for m in many)


def test_the_task_circle_is_issue_21s():
    """Center 0.24 m along d3, radius 0.03 m, 5 Hz, in the plane of d1 and d2 cos 30 + d3 sin 30: checked
    against the circle's own definition at quarter periods, not against the implementation's formula."""
    c = Circle()
    center = np.array([0.0, 0.0, 0.24])
    d1, v = np.array([1.0, 0.0, 0.0]), np.array(TASK_V)
    quarter = np.array([0.0, 0.05, 0.1, 0.15, 0.2])  # 1 / (4 * 5 Hz) apart
    r = c.evaluate_many(quarter)[0]
    expected = center + 0.03 * np.array([d1, v, -d1, -v, d1])
    assert_allclose(r, expected, rtol=0, atol=1e-17 + 1e-15 * 0.24)
    # the same circle from the compact forms a spec would use
    yaml_axes = Circle((0.0, 0.0, 0.24), 0.03, 5.0, axes=((1, 0, 0), (0, C30, S30)))
    yaml_normal = Circle((0.0, 0.0, 0.24), 0.03, 5.0, normal=(0.0, -S30, C30))
    t = np.linspace(0.0, 2.0, 2001)
    for other in (yaml_axes, yaml_normal):
        for a, b in zip(other.evaluate_many(t), c.evaluate_many(t)):
            assert_allclose(a, b, rtol=0, atol=1e-15)


def test_circle_radius_plane_and_period_exactly():
    c = CASES["circle_normal_cw"][0]
    u, v, n = c.plane
    assert_allclose([u @ u, v @ v, n @ n, u @ v, u @ n, v @ n], [1, 1, 1, 0, 0, 0], atol=1e-15)
    assert_allclose(n, np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5]), atol=1e-15)
    t = np.linspace(0.0, 1.0, 1001)
    r, r_dot, r_ddot = c.evaluate_many(t)
    rel = r - np.array(c.center)
    assert_allclose(np.linalg.norm(rel, axis=1), 0.05, rtol=1e-14)
    assert_allclose(rel @ n, 0.0, atol=1e-16)  # in the plane
    assert_allclose(r_dot @ n, 0.0, atol=1e-14)
    assert_allclose(np.linalg.norm(r_dot, axis=1), 0.05 * 2 * np.pi * 3.0, rtol=1e-14)
    assert_allclose(r_ddot, -(2 * np.pi * 3.0) ** 2 * rel, rtol=0, atol=1e-12)  # centripetal
    r_next = c.evaluate_many(t + 1.0 / 3.0)[0]  # one period later
    assert_allclose(r_next, r, rtol=0, atol=1e-15)
    # direction -1 runs clockwise about n: (r - c) x r_dot is anti-parallel to n
    assert np.all(np.cross(rel, r_dot) @ n < 0)
    task = Circle()  # direction +1: counter-clockwise about n = d1 x (d2 cos 30 + d3 sin 30)
    r, r_dot, _ = task.evaluate_many(t)
    assert np.all(np.cross(r - np.array(task.center), r_dot) @ task.plane[2] > 0)
    assert_allclose(task.plane[2], [0.0, -S30, C30], atol=1e-16)


def test_circle_in_the_xy_plane_is_the_planar_circle():
    """Same fields, axes = [x, y]: the planar circle with z = 0 (the same arithmetic, so bit for bit)."""
    t = np.linspace(0.0, 0.7, 301)
    p = planar.Circle((0.01, 0.2), 0.05, 3.0, phase=0.7, direction=-1)
    s = Circle((0.01, 0.2, 0.0), 0.05, 3.0, phase=0.7, direction=-1, axes=((1, 0, 0), (0, 1, 0)))
    for a, b in zip(p.evaluate_many(t), s.evaluate_many(t)):
        assert_array_equal(a, b[:, :2])
        assert_array_equal(b[:, 2], 0.0)
    for tk in t[::50]:  # the per-tick scalar path too
        for a, b in zip(p.evaluate(tk), s.evaluate(tk)):
            assert_array_equal(a, b[:2])
    assert_array_equal(s.plane[0], plane_axes("Circle", None, (0.0, 0.0, 1.0))[0])  # normal +z: u = x, v = y


def test_helix_pitch_radius_and_axis():
    h = CASES["helix"][0]  # axes (y, z): normal x; 4 Hz, pitch 0.01 m
    u, v, n = h.plane
    assert_allclose(n, [1.0, 0.0, 0.0], atol=1e-16)
    t = np.linspace(0.0, 0.5, 501)
    r, r_dot, _ = h.evaluate_many(t)
    r_turn = h.evaluate_many(t + 0.25)[0]  # one revolution later
    assert_allclose(r_turn - r, np.broadcast_to(0.01 * n, r.shape), rtol=0, atol=1e-15)
    rel = r - np.array(h.center)
    axial = rel @ n
    assert_allclose(axial, 0.01 * 4.0 * t, rtol=0, atol=1e-16)  # advance pitch * f * t along n
    assert_allclose(np.linalg.norm(rel - axial[:, None] * n, axis=1), 0.02, rtol=1e-14)
    assert_allclose(r_dot @ n, 0.04, rtol=1e-14)
    # a zero pitch is the circle
    circle_fields = {f.name: getattr(h, f.name) for f in dataclasses.fields(Circle) if f.name != "kind"}
    for a, b in zip(Helix(**circle_fields, pitch=0.0).evaluate_many(t), Circle(**circle_fields).evaluate_many(t)):
        assert_array_equal(a, b)


def test_waypoints_pass_through_points_and_hold_outside():
    r, r_dot, r_ddot = WAYPOINTS.evaluate_many(np.array(WAYPOINTS.times))
    assert_allclose(r, np.array(WAYPOINTS.points), rtol=0, atol=1e-16)
    assert_allclose(r_dot[[0, -1]], 0.0, atol=1e-15)  # clamped
    for t, p in ((-1.0, WAYPOINTS.points[0]), (9.0, WAYPOINTS.points[-1])):
        for one in (WAYPOINTS.evaluate(t), [x[0] for x in WAYPOINTS.evaluate_many(np.array([t]))]):
            assert_array_equal(one[0], p)
            assert_array_equal(one[1], 0.0)
            assert_array_equal(one[2], 0.0)


def test_waypoints_axis_by_axis_is_the_planar_spline():
    """Each pair of coordinates is the planar waypoint spline through those coordinates (scipy per axis)."""
    pts = np.array(WAYPOINTS.points)
    t = np.linspace(-0.1, 0.6, 141)
    s = WAYPOINTS.evaluate_many(t)
    for cols in ((0, 1), (1, 2)):
        p = planar.Waypoints(WAYPOINTS.times, pts[:, cols].tolist()).evaluate_many(t)
        for a, b in zip(p, s):
            assert_array_equal(a, b[:, cols])


def test_csv_round_trip(tmp_path):
    rows = np.array([[0.0, 0.0, 0.0, 0.275], [0.1, 0.01, -0.02, 0.25], [0.25, -0.03, 0.02, 0.23],
                     [0.4, 0.0, 0.0, 0.24]])
    path = tmp_path / "path.csv"
    path.write_text("# tip path\nz,t,y,x\n" + "".join(f"{z},{t},{y},{x}\n" for t, x, y, z in rows.tolist())
                    + "\n")
    ref = CsvTrajectory(str(path), ramp_in=0.05)
    assert_array_equal(ref.times, rows[:, 0])
    assert_array_equal(ref.points, rows[:, 1:])
    wp = Waypoints(rows[:, 0], rows[:, 1:], ramp_in=0.05)
    assert ref.as_waypoints() == wp
    t = np.linspace(-0.1, 0.5, 61)
    for a, b in zip(ref.evaluate_many(t), wp.evaluate_many(t)):
        assert_array_equal(a, b)
    for tk in (0.03, 0.2, 0.39):
        for a, b in zip(ref.evaluate(tk), wp.evaluate(tk)):
            assert_array_equal(a, b)
    # a 4-column file without a header reads the same
    plain = tmp_path / "plain.csv"
    plain.write_text("".join(",".join(repr(v) for v in row) + "\n" for row in rows.tolist()))
    assert CsvTrajectory(str(plain)).points == ref.points


@pytest.mark.parametrize("text, message", [
    ("t,x,y\n0,0,0\n1,0,0\n", r"^CsvTrajectory\.path '.*' line 1: header must name the columns t, x, y, z, got 't,x,y'$"),
    ("0,0,0\n1,0,0\n", r"^CsvTrajectory\.path '.*' line 1: expected 4 columns t, x, y, z, got 3: '0,0,0'$"),
    ("0,0,0,nan\n1,0,0,0\n", r"^CsvTrajectory\.path '.*' line 1: values must be finite"),
    ("0,0,0,0\n", r"^CsvTrajectory\.path '.*': needs at least 2 data rows t, x, y, z, got 1$"),
    ("1,0,0,0\n0,0,0,0\n", r"^CsvTrajectory\.path '.*' line 2: times must be strictly increasing"),
])
def test_csv_bad_input_names_the_field_and_line(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ParameterError, match=message):
        CsvTrajectory(str(path))


def test_csv_is_read_through_the_safe_reader(tmp_path):
    """Missing files and directories are refused by rodrun.safeio's reader, naming the field."""
    with pytest.raises(ParameterError, match=r"^CsvTrajectory\.path '.*missing\.csv': cannot read: file not found$"):
        CsvTrajectory(str(tmp_path / "missing.csv"))
    with pytest.raises(ParameterError, match=r"^CsvTrajectory\.path '.*': cannot read: a directory"):
        CsvTrajectory(str(tmp_path))


def test_ramp_in_is_c2_into_the_task_circle():
    base, start, T = Circle(), (0.0, 0.0, 0.275), 0.1
    ramp = RampIn(base, start=start, duration=T)
    r0 = ramp.evaluate(0.0)
    assert_array_equal(r0[0], start)
    assert_array_equal(r0[1], 0.0)
    assert_array_equal(r0[2], 0.0)
    for t in (T, T + 0.013, 0.5):  # from the end of the ramp on: exactly the base
        for a, b in zip(ramp.evaluate(t), base.evaluate(t)):
            assert_array_equal(a, b)
    # C2 across t = 0 and t = T: over 2 eps the change of r, r_dot, r_ddot is at most 2 eps times the sup of
    # the next derivative near there (|r_dot| <= a w = 0.94 m/s, |r_ddot| <= a w^2 = 30 m/s^2, the jerk
    # <= a w^3 + 60 |offset| / T^3 ~ 4e3 m/s^3), with 1.5x margin; a C1-only blend would jump r_ddot by O(30 m/s^2)
    eps = 1e-9
    for tk in (0.0, T):
        before, after = ramp.evaluate(tk - eps), ramp.evaluate(tk + eps)
        for (a, b), sup in zip(zip(before, after), (0.95, 30.0, 4e3)):
            assert np.abs(a - b).max() < 1.5 * 2 * eps * sup


def test_reach_check_refuses_a_path_leaving_the_ball_and_names_the_field():
    base, reach = (0.0, 0.0, 0.0), 0.275  # the paper's rod: L = 0.275 m, output at the tip
    check_reachable(Circle(), base, reach, 20, 2.0, 1e-3)  # max |r| = sqrt(0.24^2 + 0.03^2 + 2 0.24 0.03 sin 30)
    # a helix climbing 0.01 m per revolution at 5 Hz leaves it: |r| from its own geometry, not the code
    h = Helix(pitch=0.01)
    with pytest.raises(SpecError) as info:
        check_reachable(h, base, reach, 20, 2.0, 1e-3)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("reference: leaves the reachable ball at t = ")
    assert msg.endswith("> 0.275 m (arc length of plant node 20); move reference.center or shrink it")
    t_exit = float(msg.split("t = ")[1].split(" s")[0])  # the farthest sample
    r = h.evaluate(t_exit)[0]
    assert np.linalg.norm(r) > reach
    assert f"|r - base| = {np.linalg.norm(r):.6g} m" in msg
    # a set point exactly at the reach passes, just beyond it fails; base offset counts
    check_reachable(Setpoint((0.0, 0.3, 0.0)), (0.0, 0.025, 0.0), reach, 20, 0.1, 1e-3)
    with pytest.raises(SpecError, match="reachable ball"):
        check_reachable(Setpoint((0.0, 0.3 + 1e-9, 0.0)), (0.0, 0.025, 0.0), reach, 20, 0.1, 1e-3)


def test_reach_check_samples_the_tick_grid():
    """A path outside the ball only between ticks is not refused; one outside at a tick is."""
    # lissajous along z only: |r| = 0.2 + 0.1 sin(2 pi 5 t) peaks at t = 0.05 s = 50 ticks of 1 ms
    ref = Lissajous((0.0, 0.0, 0.2), (0.0, 0.0, 0.1), (0.0, 0.0, 5.0))
    with pytest.raises(SpecError, match=r"at t = 0\.05 s: \|r - base\| = 0\.3 m > 0\.29 m"):
        check_reachable(ref, (0.0, 0.0, 0.0), 0.29, 20, 0.2, 1e-3)
    check_reachable(ref, (0.0, 0.0, 0.0), 0.30000001, 20, 0.2, 1e-3)


def test_planar_reach_message_is_unchanged():
    with pytest.raises(SpecError, match=r"^reference: leaves the reachable disc at t = 0\.05 s: \|r - base\| = "
                                        r"0\.74 m > 0\.275 m \(arc length of plant node 20\)"):
        check_reachable(planar.Circle(radius=0.5), (0.0, 0.0), 0.275, 20, 2.0, 1e-3)


@pytest.mark.parametrize("make, message", [
    (lambda: Circle(normal=(0.0, 0.0, 0.0)), r"^Circle\.normal must be a non-zero vector, got \(0\.0, 0\.0, 0\.0\)$"),
    (lambda: Circle(axes=((1, 0, 0), (0.1, 1, 0))), r"^Circle\.axes must be orthogonal, got cos\(angle\) = 0\.0995"),
    (lambda: Circle(axes=((1, 0, 0), (0, 0, 0))), r"^Circle\.axes\[1\] must be a non-zero vector"),
    (lambda: Circle(axes=((1, 0, 0),)), r"^Circle\.axes must be two 3-vectors \[u, v\] \(shape \(2, 3\)\)"),
    (lambda: Circle(axes=((1, 0, 0), (0, float("nan"), 1))), r"^Circle\.axes\[1\] must be finite"),
    (lambda: Circle(axes=((1, 0, 0), (0, 1, 0)), normal=(0, 0, 1)), r"^Circle\.axes: give axes or normal, not both"),
    (lambda: Circle(center=(0.0, float("nan"), 0.24)), r"^Circle\.center must be finite \(m\)"),
    (lambda: Circle(center=(0.0, 0.24)), r"^Circle\.center must have shape \(3,\) \(m\)"),
    (lambda: Circle(radius=0.0), r"^Circle\.radius must be > 0 \(m\)"),
    (lambda: Circle(direction=0), r"^Circle\.direction must be \+1 or -1, got 0$"),
    (lambda: Helix(pitch=float("nan")), r"^Helix\.pitch must be finite \(m\)"),
    (lambda: Helix(normal=(0.0, float("inf"), 1.0)), r"^Helix\.normal must be finite"),
    (lambda: Line(direction=(0, 0, 0)), r"^Line\.direction must be a non-zero vector"),
    (lambda: Line(amplitude=-1.0), r"^Line\.amplitude must be > 0 \(m\)"),
    (lambda: Lissajous(frequency=(1.0, -1.0, 0.0)), r"^Lissajous\.frequency must be >= 0 \(Hz\)"),
    (lambda: Setpoint((0.0, 0.1)), r"^Setpoint\.point must have shape \(3,\)"),
    (lambda: Waypoints([0, 1], [[0, 0], [1, 1]]), r"^Waypoints\.points must have shape \(2, 3\) to match times"),
    (lambda: Waypoints([0, 1], [[0, 0, 0], [1, float("nan"), 1]]), r"^Waypoints\.points must be finite \(m\)"),
    (lambda: Waypoints([0, 0], [[0, 0, 0], [1, 1, 1]]), r"^Waypoints\.times must be strictly increasing"),
    (lambda: Waypoints([0, 1], [[0, 0, 0], [1, 1, 1]], bc="periodic"), r"^Waypoints\.bc must be one of"),
    (lambda: Circle(ramp_in=0.0), r"^Circle\.ramp_in must be > 0 \(s\)"),
    (lambda: CsvTrajectory(""), r"^CsvTrajectory\.path must be a file path"),
])
def test_bad_input_fails_with_one_line_naming_the_field(make, message):
    with pytest.raises(ParameterError, match=message) as info:
        make()
    assert "\n" not in str(info.value)


def test_axes_are_stored_normalized_and_round_trip():
    c = Circle(axes=((2.0, 0.0, 0.0), (0.0, 3 * C30, 3 * S30)))
    assert_allclose(c.axes, TASK_AXES, atol=1e-16)
    for ref in (c, Circle(normal=(0.0, -2 * S30, 2 * C30)), Helix(pitch=0.002), Line(direction=(0, 0, 3)),
                WAYPOINTS, Lissajous(), Setpoint()):
        fields = {f.name: v for f, v in zip(dataclasses.fields(ref), dataclasses.astuple(ref)) if f.init}
        again = type(ref)(**fields)
        assert again == ref
        assert pickle.loads(pickle.dumps(ref)) == ref
        t = np.linspace(0.0, 0.3, 31)
        for a, b in zip(again.evaluate_many(t), ref.evaluate_many(t)):
            assert_array_equal(a, b)


def test_the_shipped_reference_in_the_spec_schema():
    """What configs/spatial/circle.yaml's reference section would say, through pydantic (unknown keys refused)."""
    from pydantic import ValidationError

    union = TypeAdapter(union_of(tuple(SPATIAL_REFERENCES.values()), "circle"))
    ref = union.validate_python({"kind": "circle", "center": [0, 0, 0.24], "radius": 0.03, "frequency": 5,
                                 "axes": [[1, 0, 0], [0, C30, S30]], "ramp_in": 0.1})
    assert isinstance(ref, Circle) and ref.ramp_in == 0.1
    for a, b in zip(ref.evaluate_many(np.linspace(0, 1, 11)), Circle().evaluate_many(np.linspace(0, 1, 11))):
        assert_allclose(a, b, rtol=0, atol=1e-15)
    assert isinstance(union.validate_python({"kind": "helix", "pitch": 0.01}), Helix)
    with pytest.raises(ValidationError, match="angle"):
        union.validate_python({"kind": "circle", "angle": 0.3})  # no planar tip angle in space
    assert set(SPATIAL_REFERENCES) == set(planar.REFERENCES) | {"helix"}
    schema = union.json_schema()  # what `rodrun schema` would print once the union is wired
    circle = schema["$defs"]["Circle"]["properties"]
    assert {"center", "radius", "frequency", "phase", "direction", "axes", "normal", "ramp_in", "kind"} == set(circle)
