"""Stiff time integration (issue 3): order, stability, energy, consistency of the step's output map."""

from __future__ import annotations

import numpy as np
import pytest

from rodrun.errors import ParameterError
from rodrun.experiment import Output
from rodrun.integrate import (
    METHODS,
    check_step,
    get_integrator,
    integrate_fixed,
    reference_solution,
)
from rodrun.model import RodParams, energy, node_positions
from rodrun.outputs import OutputMap

PAPER = RodParams()  # Table I, actuators on links 20 and 10
U_CONST = np.array([0.02, -0.03])  # N m on links 20 and 10, held
T_ORDER = 0.2  # s: long enough for the first mode (3 Hz) to move the tip by centimetres


def bent(rod: RodParams, tip_angle: float = 0.5) -> np.ndarray:
    return rod.base[2] + tip_angle * np.arange(rod.N) / (rod.N - 1)


@pytest.fixture(scope="module")
def reference_tip():
    """Tip path of the released-from-bent response under constant torques, adaptive Radau at rtol 1e-10."""
    t_eval = np.linspace(0.0, T_ORDER, 41)
    theta, _ = reference_solution(PAPER, bent(PAPER), np.zeros(PAPER.N), t_eval, U_CONST, rtol=1e-10, atol=1e-12)
    return t_eval, np.array([node_positions(PAPER, th)[-1] for th in theta])


@pytest.mark.parametrize("name", ["euler", "ros2"])
def test_convergence_order(name, reference_tip):
    """Max tip error vs the reference over 4 step sizes: log-log slope within 0.3 of the nominal order."""
    t_eval, tip_ref = reference_tip
    integ = get_integrator(name)
    dts = np.array([1e-3, 5e-4, 2.5e-4, 1.25e-4])  # asymptotic range (2e-3 is not, for ros2)
    errors = []
    for dt in dts:
        t, theta, _ = integrate_fixed(integ, PAPER, bent(PAPER), np.zeros(PAPER.N), dt, T_ORDER, U_CONST)
        idx = np.round(t_eval / dt).astype(int)
        tip = np.array([node_positions(PAPER, th)[-1] for th in theta[idx]])
        errors.append(np.abs(tip - tip_ref).max())
    errors = np.array(errors)
    # the smallest error must stay well above the reference's own error (rtol 1e-10 on cm motion)
    assert errors.min() > 1e-8
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert abs(slope - integ.order) < 0.3, (name, slope, errors)


@pytest.mark.parametrize("N", [20, 80, 320])
@pytest.mark.parametrize("dt", [1e-3, 1e-4])
def test_stable_and_dissipative(N, dt):
    """2 s of damped free response from a bent rod: finite, and energy never increases (to round-off)."""
    rod = RodParams(N=N, actuators=(N,))
    integ = get_integrator("ros2")
    th, w = bent(rod), np.zeros(N)
    E = [energy(rod, th, w)]
    for _ in range(int(round(2.0 / dt))):
        th, w = integ.begin(rod, th, w, dt).advance()
        E.append(energy(rod, th, w))
    E = np.array(E)
    assert np.all(np.isfinite(th)) and np.all(np.isfinite(w))
    # round-off allowance: 1e-12 of the initial energy per step
    assert np.diff(E).max() <= 1e-12 * E[0]
    assert E[-1] < 1e-3 * E[0]  # and it decays (first mode: zeta 0.2 at 3 Hz)


def test_euler_stable_and_dissipative():
    rod = RodParams(N=80, actuators=(80,))
    integ = get_integrator("euler")
    th, w = bent(rod), np.zeros(rod.N)
    E = [energy(rod, th, w)]
    for _ in range(2000):
        th, w = integ.begin(rod, th, w, 1e-3).advance()
        E.append(energy(rod, th, w))
    assert np.diff(E).max() <= 1e-12 * E[0]


def _ros2_amplification(z):
    """Stability function R(z) of ROS2 on y' = lambda y with the exact Jacobian, z = lambda dt."""
    g = 1.0 + 1.0 / np.sqrt(2.0)
    d = 1.0 / (1.0 - g * z)
    return 1.0 + 1.5 * z * d + 0.5 * d * z * (1.0 + z * d - 2.0 * d)


def test_undamped_energy_drift_bounded():
    """BI = 0, dt = 1e-4, 2 s: the energy drift is bounded by, and equals, ROS2's modal dissipation.

    ROS2 is A-stable, |R(i omega dt)| <= 1, so the numerical energy can only
    fall; the arc start puts energy into every mode, and the highest ones
    (omega dt >> 1) are removed by L-stability. The bound is therefore the
    linear prediction sum_n E_n (1 - |R(i omega_n dt)|^(2 steps)), from the
    undamped modes of the straight rod (eigh(K, M_eff)) and the modal
    energies E_n of the start. In the small-amplitude start used here the
    prediction is sharp (measured -16.13 % vs -16.13 %); we require 2 % of it.
    At a 0.5 rad tip angle it still holds within 10 % (-14.7 % measured).
    """
    from scipy.linalg import eigh

    from rodrun.analysis import reduced_mass_matrix
    from rodrun.model import joint_matrix

    rod = RodParams(BI=0.0)
    dt, steps = 1e-4, 20000
    th, w = bent(rod, 0.05), np.zeros(rod.N)
    M = reduced_mass_matrix(rod, np.full(rod.N, rod.base[2]))
    w2, phi = eigh(rod.k * joint_matrix(rod.N), M)
    q = phi.T @ M @ (th - rod.base[2])
    E_modes = 0.5 * w2 * q**2
    predicted = -np.sum(E_modes * (1 - np.abs(_ros2_amplification(1j * np.sqrt(w2) * dt)) ** (2 * steps))) / E_modes.sum()

    integ = get_integrator("ros2")
    E0 = energy(rod, th, w)
    E = [E0]
    for _ in range(steps):
        th, w = integ.begin(rod, th, w, dt).advance()
        E.append(energy(rod, th, w))
    E = np.array(E)
    drift = (E[-1] - E0) / E0
    print(f"undamped energy drift over 2 s at dt = 1e-4: {drift:.4e} (modal prediction {predicted:.4e})")
    assert np.diff(E).max() <= 1e-12 * E0  # never increases
    assert drift == pytest.approx(predicted, rel=0.02)


@pytest.mark.parametrize("name", ["euler", "ros2"])
def test_output_map_matches_step(name):
    """(ydd0, J) of a step predict y_dot after that step: exactly for ydd0, to O(dt) for J (finite differences)."""
    rng = np.random.default_rng(3)
    rod = PAPER
    out = OutputMap.build(rod, Output())
    th = bent(rod, 0.4) + 0.01 * rng.standard_normal(rod.N)
    w = 0.5 * rng.standard_normal(rod.N)
    dt = 1e-4
    integ = get_integrator(name)
    ctx = integ.begin(rod, th, w, dt)
    ydd0, J = ctx.output_map(out)
    y0 = out.velocity(th, w)

    def ydd(u):
        th1, w1 = integ.begin(rod, th, w, dt).advance(u)
        return (out.velocity(th1, w1) - y0) / dt

    eps = 1e-3
    J_fd = np.column_stack([(ydd(eps * e) - ydd(-eps * e)) / (2 * eps) for e in np.eye(rod.m)])
    # J: the step's own sensitivity; euler's C q_ddot and ros2's frozen-geometry stage 2 agree to O(dt),
    # measured in the matrix max-norm (J's entries span three decades: tip link vs mid link)
    rel = np.abs(J - J_fd).max() / np.abs(J_fd).max()
    print(f"{name}: |J - J_fd| / |J_fd| = {rel:.2e}")
    assert rel < 1e-3
    # ydd0 is the step itself with u = 0 (velocity level, both methods)
    np.testing.assert_allclose(ydd0, ydd(np.zeros(rod.m)), rtol=1e-9, atol=1e-9)
    if name == "euler":  # the paper-style C q_ddot of the same implicit KKT system agrees to O(dt)
        ydd0_kkt, J_kkt = ctx.kkt_output_map(out)
        assert np.abs(J_kkt - J_fd).max() / np.abs(J_fd).max() < 1e-3
        np.testing.assert_allclose(ydd0_kkt, ydd0, rtol=2e-2, atol=1e-3 * np.abs(ydd0).max())


def test_no_constraint_drift():
    """Positions come from theta: every link keeps length h exactly, after any number of steps."""
    rod = PAPER
    th, w = bent(rod), np.zeros(rod.N)
    integ = get_integrator("ros2")
    for _ in range(200):
        th, w = integ.begin(rod, th, w, 1e-3).advance(U_CONST)
    p = node_positions(rod, th)
    np.testing.assert_allclose(np.linalg.norm(np.diff(p, axis=0), axis=1), rod.h, rtol=1e-14)


def test_substeps_driver():
    rod = PAPER
    t, th, _ = integrate_fixed(get_integrator("ros2"), rod, bent(rod), np.zeros(rod.N), 1e-3, 0.01, U_CONST, substeps=4)
    _, th4, _ = integrate_fixed(get_integrator("ros2"), rod, bent(rod), np.zeros(rod.N), 2.5e-4, 0.01, U_CONST)
    assert t.shape == (11,)
    np.testing.assert_allclose(th[-1], th4[-1], rtol=0, atol=1e-13)


@pytest.mark.parametrize(
    "dt, duration, match",
    [(0.0, 1.0, "sim.dt"), (-1e-4, 1.0, "sim.dt"), (float("nan"), 1.0, "sim.dt"), (2.0, 1.0, "exceeds sim.duration"), (1e-4, 0.0, "sim.duration"),
     (1e-4, 1.5e-4, "not a whole number of steps")],
)
def test_invalid_step_settings(dt, duration, match):
    with pytest.raises(ParameterError, match=match):
        check_step(dt, duration)


def test_unknown_method():
    with pytest.raises(ParameterError, match="sim.method: unknown integrator 'rk4'"):
        get_integrator("rk4")
    assert {"euler", "ros2", "radau"} <= set(METHODS)
