"""Reference trajectories: analytic derivatives, paper tasks, splines, CSV, ramp-in, validation."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest
from fd_oracle import assert_derivatives_match_central_differences, fd_error_slopes
from numpy.testing import assert_allclose, assert_array_equal

from rodrun.errors import ParameterError
from rodrun.references import (
    REFERENCES,
    Circle,
    CsvTrajectory,
    Line,
    Lissajous,
    RampIn,
    Reference,
    Setpoint,
    Waypoints,
    smoothstep5,
)

PAPER_CENTER = (0.0, 0.24)  # m
PAPER_AMPLITUDE = 0.03  # m
PAPER_F = 5.0  # Hz
OMEGA = 2.0 * np.pi * PAPER_F  # rad/s


@pytest.fixture(autouse=True)
def _loud_numerics():
    with np.errstate(all="raise"):
        yield


def _paper_circle(**kw) -> Circle:
    return Circle(PAPER_CENTER, PAPER_AMPLITUDE, PAPER_F, **kw)


# Each case: a reference and times (s) at which it is smooth over [t - 2h, t + 2h]
# (away from spline knots, the spline's end points and the ramp's end points).
WAYPOINTS = Waypoints(times=[0.0, 0.15, 0.35, 0.5],
                      points=[[0.0, 0.275], [0.02, 0.25], [-0.03, 0.23], [0.0, 0.24]])
CASES = {
    "circle": (_paper_circle(), np.linspace(0.0, 0.2, 9)),
    "circle_cw_phase": (Circle((0.01, 0.2), 0.05, 3.0, phase=0.7, direction=-1), np.linspace(0, 0.3, 7)),
    "line_x": (Line(PAPER_CENTER, PAPER_AMPLITUDE, PAPER_F), np.linspace(0.0, 0.2, 9)),
    "line_oblique": (Line((0.0, 0.2), 0.02, 7.0, direction=(1.0, -2.0), phase=0.3), np.linspace(0, 0.2, 7)),
    "figure_eight": (Lissajous(PAPER_CENTER, (0.03, 0.015), (5.0, 10.0)), np.linspace(0.0, 0.2, 9)),
    "lissajous_phase": (Lissajous((0.0, 0.2), (0.01, 0.02), (3.0, 2.0), phase=(0.4, -1.0)),
                        np.linspace(0.0, 0.5, 7)),
    "setpoint": (Setpoint((0.01, 0.25)), np.array([0.0, 0.3, 2.0])),
    "waypoints": (WAYPOINTS, np.array([0.05, 0.1, 0.2, 0.3, 0.4, 0.45])),
    "waypoints_natural": (Waypoints([0.0, 0.2, 0.5], [[0.0, 0.27], [0.02, 0.25], [0.0, 0.24]],
                                    bc="natural"), np.array([0.05, 0.15, 0.3, 0.45])),
    "ramp_circle": (RampIn(_paper_circle(), start=(0.0, 0.275), duration=0.1),
                    np.array([0.01, 0.03, 0.05, 0.07, 0.09, 0.15])),
    "ramp_pose": (RampIn(Line(PAPER_CENTER, 0.03, 5.0, angle=1.2), start=(0.0, 0.275, np.pi / 2),
                         duration=0.05), np.array([0.005, 0.02, 0.04, 0.3])),
    "circle_with_angle": (_paper_circle(angle=0.4), np.linspace(0.0, 0.2, 5)),
}


@pytest.mark.parametrize("name", CASES)
def test_analytic_derivatives_match_central_differences(name):
    """r_dot vs central FD of r, r_ddot vs central FD of r_dot, at h = 1e-6 s.

    Error budget of a central difference: truncation h^2/6 |f'''| plus rounding
    ~eps |f| / h. The fastest content here is 10 Hz with amplitude <= 0.05 m
    (|r'''| <= A w^3 ~ 1.2e4 m/s^3, the ramp's quintic adds ~60 |offset| / T^3)
    so truncation is <~ 1e-9 of the derivative's scale and rounding ~1e-10:
    a tolerance of 1e-7 x scale leaves >100x margin, while any wrong factor,
    sign or missing product-rule term shows up at O(1) x scale.
    """
    ref, times = CASES[name]
    assert_derivatives_match_central_differences(ref, times, h=1e-6, rel=1e-7)


@pytest.mark.parametrize("name", ["circle", "line_oblique", "figure_eight", "ramp_circle"])
def test_finite_differences_converge_to_analytic_at_second_order(name):
    """If the analytic derivative were wrong the FD error would plateau, not fall as h^2."""
    ref, times = CASES[name]
    hs = np.array([4e-3, 2e-3, 1e-3]) * (0.25 if name == "ramp_circle" else 1.0)
    slopes = fd_error_slopes(ref, times, hs)
    assert_allclose(slopes, 2.0, atol=0.1)


@pytest.mark.parametrize("name", CASES)
def test_evaluate_many_matches_evaluate(name):
    """Two code paths (vectorized numpy vs the scalar per-tick path) agree to rounding."""
    ref, times = CASES[name]
    # hold regions, and spline knots exactly (the scalar path picks the piece itself)
    knots = getattr(ref, "times", getattr(getattr(ref, "base", None), "times", ()))
    times = np.concatenate([[-0.5, 0.0], times, knots, [0.5, 3.0]])
    many = ref.evaluate_many(times)
    m = ref.m
    for k, t in enumerate(times):
        single = ref.evaluate(float(t))
        for a, b in zip(single, many):
            assert a.shape == (m,) and a.dtype == np.float64
            # to rounding: numpy's SIMD sin/cos may differ by an ulp with array length
            assert_allclose(a, b[k], rtol=1e-14, atol=1e-15)
    assert all(a.shape == (times.size, m) for a in many)


def test_paper_circle_values():
    """center (0, 0.24) m, radius 0.03 m, 5 Hz: period 0.2 s, counter-clockwise from +x."""
    ref = _paper_circle()
    expected = {0.0: (0.03, 0.24), 0.05: (0.0, 0.27), 0.1: (-0.03, 0.24), 0.15: (0.0, 0.21),
                0.2: (0.03, 0.24)}
    for t, xy in expected.items():
        assert_allclose(ref.evaluate(t)[0], xy, atol=1e-15)
    r, r_dot, r_ddot = ref.evaluate(0.0)
    assert_allclose(r_dot, (0.0, 0.03 * OMEGA), atol=1e-15)  # 0.3 pi m/s, tangential
    assert_allclose(r_ddot, (-0.03 * OMEGA**2, 0.0), atol=1e-12)  # centripetal, 3 pi^2 m/s^2
    speed = np.linalg.norm(ref.evaluate_many(np.linspace(0, 0.2, 17))[1], axis=1)
    assert_allclose(speed, 0.3 * np.pi, rtol=1e-14)
    cw = _paper_circle(direction=-1)
    assert_allclose(cw.evaluate(0.05)[0], (0.0, 0.21), atol=1e-15)


def test_paper_line_values():
    ref = Line(PAPER_CENTER, PAPER_AMPLITUDE, PAPER_F)
    expected = {0.0: (0.0, 0.24), 0.05: (0.03, 0.24), 0.1: (0.0, 0.24), 0.15: (-0.03, 0.24)}
    for t, xy in expected.items():
        assert_allclose(ref.evaluate(t)[0], xy, atol=1e-15)
    assert_allclose(ref.evaluate(0.0)[1], (0.03 * OMEGA, 0.0), atol=1e-15)
    assert_allclose(ref.evaluate(0.05)[2], (-0.03 * OMEGA**2, 0.0), atol=1e-12)
    r = ref.evaluate_many(np.linspace(0, 1, 101))[0]
    assert_array_equal(r[:, 1], 0.24)  # stays on the line


def test_line_direction_is_normalized():
    ref = Line((0.0, 0.2), 0.03, 5.0, direction=(0.0, -4.0))
    assert ref.direction == (0.0, -1.0)
    assert_allclose(ref.evaluate(0.05)[0], (0.0, 0.17), atol=1e-15)


def test_lissajous_figure_eight():
    ref = Lissajous(PAPER_CENTER, (0.03, 0.015), (5.0, 10.0))
    t = np.linspace(0.0, 0.1, 11)
    r = ref.evaluate_many(t)[0]
    r_half = ref.evaluate_many(t + 0.1)[0]  # half the x period later
    assert_allclose(r_half[:, 0] - 0.0, -(r[:, 0] - 0.0), atol=1e-15)  # mirrored in x
    assert_allclose(r_half[:, 1], r[:, 1], atol=1e-15)  # same y: the two lobes
    assert_allclose(ref.evaluate(0.05)[0], (0.03, 0.24), atol=1e-15)  # x extreme, y at center


def test_angle_adds_a_constant_third_component():
    for cls_args in [(Circle, (PAPER_CENTER, 0.03, 5.0)), (Line, (PAPER_CENTER, 0.03, 5.0)),
                     (Lissajous, (PAPER_CENTER, (0.03, 0.01), (5.0, 10.0))),
                     (Setpoint, (PAPER_CENTER,)), (Waypoints, ([0, 1], [[0, 0.27], [0, 0.24]]))]:
        cls, args = cls_args
        plain, posed = cls(*args), cls(*args, angle=1.25)
        assert plain.m == 2 and posed.m == 3
        t = np.array([-0.1, 0.0, 0.013, 0.5, 2.0])
        for a, b in zip(plain.evaluate_many(t), posed.evaluate_many(t)):
            assert_array_equal(b[:, :2], a)
        r, r_dot, r_ddot = posed.evaluate_many(t)
        assert_array_equal(r[:, 2], 1.25)
        assert_array_equal(r_dot[:, 2], 0.0)
        assert_array_equal(r_ddot[:, 2], 0.0)


# --------------------------------------------------------------------- splines
def test_waypoints_pass_through_points_with_zero_end_velocity():
    ref = WAYPOINTS
    for t, p in zip(ref.times, ref.points):
        assert_allclose(ref.evaluate(t)[0], p, rtol=0, atol=1e-15)
    assert_allclose(ref.evaluate(ref.times[0])[1], 0.0, atol=1e-14)
    assert_allclose(ref.evaluate(ref.times[-1])[1], 0.0, atol=1e-14)


def test_waypoints_are_c2_at_knots():
    """r, r_dot, r_ddot continuous at interior knots; r''' is not (a cubic spline)."""
    ref = WAYPOINTS
    d = 1e-9
    r_ddot_scale = np.abs(ref.evaluate_many(np.linspace(0, 0.5, 51))[2]).max()
    third_jump = []
    for tk in ref.times[1:-1]:
        left, right = ref.evaluate(tk - d), ref.evaluate(tk + d)
        for k, (a, b) in enumerate(zip(left, right)):
            # a C0 quantity moves by <= |next derivative| * 2d over the gap
            assert np.abs(a - b).max() <= 1e-6 * max(r_ddot_scale, 1.0), (tk, k)
        jerk = lambda t: (ref.evaluate(t + 1e-6)[2] - ref.evaluate(t - 1e-6)[2]) / 2e-6  # noqa: E731
        third_jump.append(np.abs(jerk(tk - 1e-4) - jerk(tk + 1e-4)).max())
    assert max(third_jump) > 1.0  # the check above is not vacuous: r''' does jump


def test_waypoints_hold_outside_the_interval():
    ref = WAYPOINTS
    r, r_dot, r_ddot = ref.evaluate_many(np.array([-1.0, -1e-12, 0.5 + 1e-12, 7.0]))
    assert_array_equal(r[:2], [ref.points[0]] * 2)
    assert_array_equal(r[2:], [ref.points[-1]] * 2)
    assert_array_equal(r_dot, 0.0)
    assert_array_equal(r_ddot, 0.0)


def test_two_waypoints_and_natural_ends():
    two = Waypoints([1.0, 2.0], [[0.0, 0.2], [0.1, 0.3]])
    assert_allclose(two.evaluate(1.5)[0], (0.05, 0.25), atol=1e-15)  # symmetric Hermite midpoint
    assert_allclose(two.evaluate(1.0)[1], 0.0, atol=1e-15)
    natural = CASES["waypoints_natural"][0]
    assert_allclose(natural.evaluate(0.0)[2], 0.0, atol=1e-12)
    assert_allclose(natural.evaluate(0.5)[2], 0.0, atol=1e-12)


def _write_csv(path, data, header=None, extra_lines=()):
    with open(path, "w", encoding="utf-8") as fh:
        if header is not None:
            fh.write(header + "\n")
        for line in extra_lines:
            fh.write(line + "\n")
        np.savetxt(fh, data, delimiter=",", fmt="%.17g")


@pytest.mark.parametrize("header", [None, "t,x,y", " T , X , Y "])
def test_csv_round_trip(tmp_path, header):
    times = np.array([0.0, 0.1, 0.25, 0.4])
    points = np.array([[0.0, 0.275], [0.01, 0.26], [-0.02, 0.25], [0.0, 0.24]])
    path = tmp_path / "traj.csv"
    _write_csv(path, np.column_stack([times, points]), header=header,
               extra_lines=("# recorded by hand", ""))
    ref = CsvTrajectory(path)
    assert ref.path == str(path)
    assert_array_equal(ref.times, times)
    assert_array_equal(ref.points, points)
    same = Waypoints(times, points)
    t = np.linspace(-0.1, 0.5, 61)
    for a, b in zip(ref.evaluate_many(t), same.evaluate_many(t)):
        assert_array_equal(a, b)
    assert ref.as_waypoints() == same
    assert ref.evaluate(0.0)[0].tolist() == [0.0, 0.275]


def test_csv_header_in_another_order(tmp_path):
    path = tmp_path / "yxt.csv"
    _write_csv(path, np.array([[0.27, 0.0, 0.0], [0.25, 0.01, 0.2]]), header="y,x,t")
    ref = CsvTrajectory(str(path), angle=0.3)
    assert ref.times == (0.0, 0.2)
    assert ref.points == ((0.0, 0.27), (0.01, 0.25))
    assert ref.m == 3


@pytest.mark.parametrize("content, where", [
    ("t,x,y\n0,0,0\n1,0\n", "line 3: expected 3 columns"),
    ("0,0,0\n1,0,0,4\n", "line 2: expected 3 columns"),
    ("0,0,0\n0.1,abc,0\n", "line 2: not a number"),
    ("0,0,0\n0.2,0,0\n0.1,0,0\n", "line 3: times must be strictly increasing"),
    ("0,0,0\n\n0,1,1\n", "line 3: times must be strictly increasing"),
    ("0,0,0\n1,nan,0\n", "line 2: values must be finite"),
    ("time,x,y\n0,0,0\n1,1,1\n", "line 1: header must name the columns t, x, y"),
    ("t,x,y\n0,0,0\n", "needs at least 2 data rows"),
    ("", "needs at least 2 data rows"),
])
def test_csv_errors_name_file_and_row(tmp_path, content, where):
    path = tmp_path / "bad.csv"
    path.write_text(content, encoding="utf-8")
    with pytest.raises(ParameterError, match="bad.csv") as info:
        CsvTrajectory(path)
    assert where in str(info.value)


def test_csv_unreadable_files(tmp_path):
    with pytest.raises(ParameterError, match="missing.csv.*cannot read"):
        CsvTrajectory(tmp_path / "missing.csv")
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"\xff\xfe\x00t,x,y")
    with pytest.raises(ParameterError, match="binary.csv.*cannot read"):
        CsvTrajectory(binary)
    with pytest.raises(ParameterError, match="cannot read"):
        CsvTrajectory(tmp_path)  # a directory


# --------------------------------------------------------------------- ramp-in
def test_smoothstep_end_conditions():
    w, dw, ddw = smoothstep5(np.array([-1.0, 0.0, 1.0, 2.0]))
    assert_array_equal(w, [0.0, 0.0, 1.0, 1.0])
    assert_array_equal(dw, 0.0)
    assert_array_equal(ddw, 0.0)


@pytest.mark.parametrize("name", ["ramp_circle", "ramp_pose"])
def test_ramp_in_starts_at_rest_and_becomes_the_base(name):
    ramp = CASES[name][0]
    for t in (-0.3, 0.0):
        r, r_dot, r_ddot = ramp.evaluate(t)
        assert_array_equal(r, ramp.start)
        assert_array_equal(r_dot, 0.0)
        assert_array_equal(r_ddot, 0.0)
    after = np.array([ramp.duration, ramp.duration + 1e-3, 0.3, 1.7])
    for a, b in zip(ramp.evaluate_many(after), ramp.base.evaluate_many(after)):
        assert_array_equal(a, b)  # exactly, not approximately
    # continuous into the base at t = duration (C2 blend): no jump in acceleration
    just_before = ramp.evaluate(ramp.duration - 1e-9)
    at = ramp.base.evaluate(ramp.duration)
    scale = np.abs(at[2]).max() + 1.0
    for a, b in zip(just_before, at):
        assert np.abs(a - b).max() <= 1e-5 * scale


def test_ramp_in_of_a_ramp_and_of_a_spline():
    inner = RampIn(WAYPOINTS, start=(0.0, 0.27), duration=0.05)
    outer = RampIn(inner, start=(0.0, 0.275), duration=0.1)
    assert_array_equal(outer.evaluate(0.0)[0], (0.0, 0.275))
    assert_array_equal(outer.evaluate(0.2)[0], WAYPOINTS.evaluate(0.2)[0])


# ------------------------------------------------------------------ validation
INVALID = [
    (lambda: Circle((0.0,), 0.03, 5.0), "Circle.center", "(0.0,)"),
    (lambda: Circle((np.nan, 0.2), 0.03, 5.0), "Circle.center", "nan"),
    (lambda: Circle((0, 0.2), 0.0, 5.0), "Circle.radius", "0.0"),
    (lambda: Circle((0, 0.2), -0.03, 5.0), "Circle.radius", "-0.03"),
    (lambda: Circle((0, 0.2), "big", 5.0), "Circle.radius", "'big'"),
    (lambda: Circle((0, 0.2), 0.03, 0.0), "Circle.frequency", "0.0"),
    (lambda: Circle((0, 0.2), 0.03, np.inf), "Circle.frequency", "inf"),
    (lambda: Circle((0, 0.2), 0.03, 5.0, phase=np.nan), "Circle.phase", "nan"),
    (lambda: Circle((0, 0.2), 0.03, 5.0, direction=0), "Circle.direction", "0"),
    (lambda: Circle((0, 0.2), 0.03, 5.0, direction=2), "Circle.direction", "2"),
    (lambda: Circle((0, 0.2), 0.03, 5.0, direction=True), "Circle.direction", "True"),
    (lambda: Circle((0, 0.2), 0.03, 5.0, angle=np.inf), "Circle.angle", "inf"),
    (lambda: Circle((0, 0.2), 0.03, 5.0, angle="up"), "Circle.angle", "'up'"),
    (lambda: Line((0, 0.2), 0.0, 5.0), "Line.amplitude", "0.0"),
    (lambda: Line((0, 0.2), 0.03, -5.0), "Line.frequency", "-5.0"),
    (lambda: Line((0, 0.2), 0.03, 5.0, direction=(0.0, 0.0)), "Line.direction", "(0.0, 0.0)"),
    (lambda: Line((0, 0.2), 0.03, 5.0, direction=(1, 2, 3)), "Line.direction", "(1, 2, 3)"),
    (lambda: Line([[0, 0.2]], 0.03, 5.0), "Line.center", "[[0, 0.2]]"),
    (lambda: Line((0, 0.2), 0.03, 5.0, phase=np.inf), "Line.phase", "inf"),
    (lambda: Lissajous((0, 0.2), (-0.1, 0.1), (1, 2)), "Lissajous.amplitude", "(-0.1, 0.1)"),
    (lambda: Lissajous((0, 0.2), (0.1, 0.1), (1, -2)), "Lissajous.frequency", "(1, -2)"),
    (lambda: Lissajous((0, 0.2), (0.1, 0.1), (1, 2), phase=(0,)), "Lissajous.phase", "(0,)"),
    (lambda: Lissajous(None, (0.1, 0.1), (1, 2)), "Lissajous.center", "None"),
    (lambda: Setpoint((1.0, 2.0, 3.0)), "Setpoint.point", "(1.0, 2.0, 3.0)"),
    (lambda: Setpoint("ab"), "Setpoint.point", "'ab'"),
    (lambda: Waypoints([0.0], [[0, 0]]), "Waypoints.times", "(1,)"),
    (lambda: Waypoints([[0.0, 1.0]], [[0, 0], [1, 1]]), "Waypoints.times", "(1, 2)"),
    (lambda: Waypoints([0.0, 1.0, 1.0], [[0, 0], [1, 1], [2, 2]]), "Waypoints.times", "times[2]=1.0"),
    (lambda: Waypoints([0.0, 2.0, 1.0], [[0, 0], [1, 1], [2, 2]]), "Waypoints.times", "times[2]=1.0"),
    (lambda: Waypoints([0.0, np.nan], [[0, 0], [1, 1]]), "Waypoints.times", "nan"),
    (lambda: Waypoints([0.0, 1.0], [[0, 0], [1, 1], [2, 2]]), "Waypoints.points", "(3, 2)"),
    (lambda: Waypoints([0.0, 1.0], [[0, 0], [1, np.inf]]), "Waypoints.points", "inf"),
    (lambda: Waypoints([0.0, 1.0], [[0, 0], [1, 1]], bc="periodic"), "Waypoints.bc", "'periodic'"),
    (lambda: CsvTrajectory(""), "CsvTrajectory.path", "''"),
    (lambda: CsvTrajectory(None), "CsvTrajectory.path", "None"),
    (lambda: RampIn(object(), (0, 0), 0.1), "RampIn.base", "object"),
    (lambda: RampIn(_paper_circle(), (0.0, 0.275, 1.5), 0.1), "RampIn.start", "(0.0, 0.275, 1.5)"),
    (lambda: RampIn(_paper_circle(angle=1.5), (0.0, 0.275), 0.1), "RampIn.start", "(0.0, 0.275)"),
    (lambda: RampIn(_paper_circle(), (0.0, np.nan), 0.1), "RampIn.start", "nan"),
    (lambda: RampIn(_paper_circle(), (0.0, 0.275), 0.0), "RampIn.duration", "0.0"),
    (lambda: RampIn(_paper_circle(), (0.0, 0.275), -1.0), "RampIn.duration", "-1.0"),
    (lambda: RampIn(_paper_circle(), (0.0, 0.275), np.nan), "RampIn.duration", "nan"),
]


@pytest.mark.parametrize("build, field_name, value", INVALID,
                         ids=[f"{f}={v}" for _, f, v in INVALID])
def test_invalid_fields_raise_parameter_error(build, field_name, value):
    with pytest.raises(ParameterError) as info:
        build()
    message = str(info.value)
    assert field_name in message and value in message, message
    assert "\n" not in message


def test_csv_bc_is_validated(tmp_path):
    path = tmp_path / "ok.csv"
    _write_csv(path, np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]))
    with pytest.raises(ParameterError, match="CsvTrajectory.bc.*'cubic'"):
        CsvTrajectory(path, bc="cubic")


def test_evaluate_many_rejects_non_vector_times():
    with pytest.raises(ParameterError, match=r"evaluate_many: t .*shape \(2, 2\)"):
        _paper_circle().evaluate_many(np.zeros((2, 2)))


# ------------------------------------------------------- registry and plumbing
def test_registry_builds_from_yaml_like_keywords(tmp_path):
    csv_path = tmp_path / "r.csv"
    _write_csv(csv_path, np.array([[0.0, 0.0, 0.27], [0.5, 0.01, 0.25]]), header="t,x,y")
    yaml_like = {
        "circle": {"center": [0.0, 0.24], "radius": 0.03, "frequency": 5},
        "line": {"center": [0.0, 0.24], "amplitude": 0.03, "frequency": 5, "direction": [1, 0]},
        "lissajous": {"center": [0.0, 0.24], "amplitude": [0.03, 0.015], "frequency": [5, 10]},
        "setpoint": {"point": [0.0, 0.25], "angle": 1.5},
        "waypoints": {"times": [0, 1], "points": [[0, 0.27], [0.01, 0.25]]},
        "csv": {"path": str(csv_path)},
    }
    assert set(yaml_like) == set(REFERENCES)
    for kind, kwargs in yaml_like.items():
        ref = REFERENCES[kind](**kwargs)
        assert isinstance(ref, Reference)
        r, r_dot, r_ddot = ref.evaluate(0.1)
        assert r.shape == r_dot.shape == r_ddot.shape == (ref.m,)
        assert np.all(np.isfinite(np.concatenate([r, r_dot, r_ddot])))
        # frozen, hashable, picklable (process-pool sweeps), equal to its copy
        with pytest.raises(dataclasses.FrozenInstanceError):
            ref.angle = 0.0
        clone = pickle.loads(pickle.dumps(ref))
        assert clone == ref and hash(clone) == hash(ref)
        assert_array_equal(clone.evaluate(0.3)[0], ref.evaluate(0.3)[0])
    assert isinstance(RampIn(_paper_circle(), (0.0, 0.275), 0.1), Reference)


def test_asdict_gives_parameters_not_caches(tmp_path):
    assert dataclasses.asdict(WAYPOINTS) == {"angle": None, "ramp_in": None, "times": WAYPOINTS.times,
                                             "points": WAYPOINTS.points, "bc": "clamped", "kind": "waypoints"}
    path = tmp_path / "a.csv"
    _write_csv(path, np.array([[0.0, 0.0, 0.27], [0.5, 0.01, 0.25]]))
    as_dict = dataclasses.asdict(CsvTrajectory(path))
    assert as_dict == {"angle": None, "ramp_in": None, "path": str(path), "bc": "clamped", "kind": "csv", "times": (0.0, 0.5),
                       "points": ((0.0, 0.27), (0.01, 0.25))}
