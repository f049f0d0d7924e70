"""Control laws (eqs. 13-16) against their definitions."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import erf

from rodrun.control import damped_pseudo_inverse, observer_forces, outer_loop, smooth_sign
from rodrun.control import PD, SlidingMode


@pytest.mark.parametrize("m", [2, 3])
def test_damped_pseudo_inverse_matches_normal_equations(m, rng):
    for _ in range(20):
        J = rng.normal(size=(m, m)) * 10 ** rng.uniform(-2, 3)
        r = rng.normal(size=m)
        beta = 10 ** rng.uniform(-3, 1)
        expected = np.linalg.solve(J.T @ J + beta * np.eye(m), J.T @ r)  # eq. (13)
        np.testing.assert_allclose(damped_pseudo_inverse(J, r, beta), expected, rtol=1e-9, atol=1e-12)


def test_damped_pseudo_inverse_is_bounded_at_a_singular_jacobian():
    J = np.array([[1.0, 2.0], [0.0, 0.0]])  # no authority along y (the straight rod's tip)
    u = damped_pseudo_inverse(J, np.array([0.0, 100.0]), 0.1)
    np.testing.assert_allclose(u, 0.0, atol=1e-12)


def test_smooth_signs():
    x = np.linspace(-1, 1, 11)
    np.testing.assert_allclose(smooth_sign(x, 40.0, "erf"), erf(40 * x))
    np.testing.assert_allclose(smooth_sign(x, 40.0, "tanh"), np.tanh(40 * x))
    np.testing.assert_allclose(smooth_sign(x, 2.0, "sat"), np.clip(2 * x, -1, 1))
    np.testing.assert_array_equal(smooth_sign(x, 1.0, "none"), np.sign(x))
    with pytest.raises(ValueError, match="smoothing"):
        smooth_sign(x, 1.0, "cubic")


def test_outer_loops_follow_eqs_14_and_15():
    e, ed, rdd = np.array([1e-3, -2e-3]), np.array([0.1, 0.05]), np.array([3.0, -4.0])
    a, s = outer_loop(PD(kp=1600.0, kd=80.0), e, ed, rdd)
    np.testing.assert_allclose(a, rdd - 80 * ed - 1600 * e)
    np.testing.assert_array_equal(s, 0.0)
    smc = SlidingMode(alpha=40.0, k=80.0, c=40.0)
    a, s = outer_loop(smc, e, ed, rdd)
    np.testing.assert_allclose(s, ed + 40 * e)
    np.testing.assert_allclose(a, rdd - 40 * ed - 80 * erf(40 * s))
    with pytest.raises(TypeError, match="no outer-loop law"):
        outer_loop(object(), e, ed, rdd)


def test_observer_forces_are_springs_and_dampers_on_sensed_nodes():
    N = 5
    est_pos = np.zeros((N + 1, 2))
    est_vel = np.zeros((N + 1, 2))
    z_pos = np.array([[0.01, 0.0], [0.0, -0.02]])
    z_vel = np.array([[0.0, 0.5], [0.1, 0.0]])
    f = observer_forces(N, np.array([2, 5]), est_pos, est_vel, z_pos, z_vel, Lp=0.5, Ld=0.1)  # eq. (16)
    assert f.shape == (N, 2)
    np.testing.assert_allclose(f[1], 0.1 * z_vel[0] + 0.5 * z_pos[0])
    np.testing.assert_allclose(f[4], 0.1 * z_vel[1] + 0.5 * z_pos[1])
    np.testing.assert_array_equal(f[[0, 2, 3]], 0.0)
