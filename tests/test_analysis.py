"""rodrun.analysis against continuum references (../shared/reference) and the dynamic model.

Modes: Euler-Bernoulli clamped-free beam; first-order convergence in 1/N.
Statics: the inextensible elastica under a dead tip load (elastica_tip_load.csv),
the small-deflection cantilever under its own weight, and exact discrete
solutions under point moments.
"""

from __future__ import annotations

import csv
import math
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import eigh

from rodrun.analysis import modal_analysis, static_equilibrium
from rodrun.model import RodParams, accelerations, node_positions

# The project's copy of ../shared/reference/elastica_tip_load.csv (so the suite runs from any clone);
# test_reference_copy_is_current checks it against the shared original when that is present.
REFERENCE = Path(__file__).resolve().parent / "data"
SHARED_REFERENCE = Path(__file__).resolve().parents[1] / ".." / "shared" / "reference"
BETA_L = (1.8751040687, 4.6940911330, 7.8547574382, 10.9955407349)  # clamped-free roots
MODE_SIZES = (20, 40, 80, 160)


def euler_bernoulli_hz(rod: RodParams, n: int) -> float:
    """f_n = (beta_n L)^2 / (2 pi) sqrt(EI / (rhoA L^4)) (reference/README.md), n 0-based."""
    return BETA_L[n] ** 2 / (2 * math.pi) * math.sqrt(rod.EI / (rod.rhoA * rod.L**4))


def paper_rod(N: int, **changes) -> RodParams:
    """The paper's Table I rod with N links, actuated at the tip and midpoint links."""
    return RodParams(N=N, actuators=(N, (N + 1) // 2), **changes)


@lru_cache(maxsize=None)
def unloaded_modes(N: int) -> tuple[np.ndarray, np.ndarray]:
    return modal_analysis(paper_rod(N))


def elastica_rows() -> dict[float, dict[str, float]]:
    with open(REFERENCE / "elastica_tip_load.csv", newline="") as fh:
        rows = csv.DictReader(line for line in fh if not line.startswith("#"))
        return {float(r["alpha"]): {k: float(v) for k, v in r.items()} for r in rows}


# ------------------------------------------------------------------ modes
def test_reference_frequencies_of_the_prototype():
    """The formula and roots above reproduce the README's f_1..f_3 (guards the transcription)."""
    rod = paper_rod(20)
    assert euler_bernoulli_hz(rod, 0) == pytest.approx(3.0955, abs=5e-5)
    assert euler_bernoulli_hz(rod, 1) == pytest.approx(19.399, abs=5e-4)
    assert euler_bernoulli_hz(rod, 2) == pytest.approx(54.317, abs=5e-4)


@pytest.mark.parametrize("mode", [0, 1])
def test_frequencies_converge_to_euler_bernoulli_at_first_order(mode):
    rod = paper_rod(20)
    f_ref = euler_bernoulli_hz(rod, mode)
    errors = np.array([abs(unloaded_modes(N)[0][mode] - f_ref) / f_ref for N in MODE_SIZES])
    assert np.all(np.diff(errors) < 0), errors
    slope = np.polyfit(np.log(MODE_SIZES), np.log(errors), 1)[0]
    assert abs(slope - (-1.0)) < 0.15, slope
    assert errors[-1] < 0.01
    # and against the README's rounded figures at N = 160
    assert unloaded_modes(160)[0][mode] == pytest.approx((3.0955, 19.399)[mode], rel=0.01)


def exact_unloaded_frequencies(rod: RodParams) -> np.ndarray:
    """Natural frequencies (Hz) of the straight unloaded rod from the exact linearization.

    K = k Kt, the Hessian of the elastic energy of eq. (10); M_eff = T^T M T with,
    for the straight rod, M_eff[i, j] = h^2 sum_{n >= max(i, j)} m_n + J delta_ij.
    """
    N, h = rod.N, rod.h
    Kt = 2 * np.eye(N) - np.eye(N, k=1) - np.eye(N, k=-1)
    Kt[-1, -1] = 1.0
    distal_mass = np.cumsum(rod.node_mass[::-1])[::-1]  # sum_{n >= i} m_n
    idx = np.arange(N)
    Meff = h**2 * distal_mass[np.maximum.outer(idx, idx)] + rod.J * np.eye(N)
    w2 = eigh(rod.k * Kt, Meff, eigvals_only=True)
    return np.sqrt(w2) / (2 * math.pi)


@pytest.mark.parametrize("N", [20, 160])
def test_frequencies_equal_exact_linearization(N):
    """modal_analysis solves the exact linearized problem; 1e-6 leaves room for the
    eigensolver's conditioning (~ N^4 eps) and catches a finite-difference stiffness
    (its error grows like step^2 N^4: 8e-5 at N = 160 with step 1e-6)."""
    rod = paper_rod(N)
    np.testing.assert_allclose(unloaded_modes(N)[0][:3], exact_unloaded_frequencies(rod)[:3], rtol=1e-6)


@pytest.mark.parametrize("N", [20, 160])
def test_damping_ratios_are_stiffness_proportional(N):
    """Kelvin-Voigt damping D = (BI/EI) K on the unloaded rod: zeta_n = (BI/EI) omega_n / 2."""
    f, zeta = unloaded_modes(N)
    rod = paper_rod(N)
    omega = 2 * math.pi * f
    assert np.all(omega > 0)
    np.testing.assert_allclose(zeta, rod.BI / rod.EI * omega / 2, rtol=1e-6)


def test_damping_ratio_holds_with_rotary_inertia_and_other_damping():
    rod = paper_rod(20, rhoI=2e-5, BI=0.01)
    f, zeta = modal_analysis(rod)
    np.testing.assert_allclose(zeta, rod.BI / rod.EI * 2 * math.pi * f / 2, rtol=1e-6)
    # rotary inertia only lowers the frequencies (Rayleigh quotient with a larger mass)
    assert np.all(f < unloaded_modes(20)[0])


def state_space_jacobian(rod: RodParams, theta_eq: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """d(theta_dot, theta_ddot)/d(theta, theta_dot) (2N, 2N) by central differences of accelerations.

    Exact in theta_dot (gamma is even in theta_dot); in theta the truncation error grows
    like step^2 N^4 relative to the first mode (~2e-8 at N = 20, step = 1e-6).
    """
    N = rod.N
    Jac = np.zeros((2 * N, 2 * N))
    Jac[:N, N:] = np.eye(N)
    zero = np.zeros(N)
    for j in range(N):
        e = np.zeros(N)
        e[j] = step
        Jac[N:, j] = (
            accelerations(rod, theta_eq + e, zero).theta_ddot - accelerations(rod, theta_eq - e, zero).theta_ddot
        ) / (2 * step)
        Jac[N:, N + j] = (
            accelerations(rod, theta_eq, e).theta_ddot - accelerations(rod, theta_eq, -e).theta_ddot
        ) / (2 * step)
    return Jac


def test_state_space_eigenvalues_match_modal_analysis():
    """Eigenvalues of the full linearization: -zeta w +- w sqrt(zeta^2 - 1) for each mode."""
    N = 20
    rod = paper_rod(N)
    f, zeta = unloaded_modes(N)
    omega = 2 * math.pi * f
    lam = np.linalg.eigvals(state_space_jacobian(rod, np.full(N, rod.base[2])))
    underdamped = lam[lam.imag > 0]
    # only the first mode is underdamped (zeta_1 ~ 0.2, zeta_2 ~ 1.24)
    assert zeta[0] < 1 < zeta[1]
    assert underdamped.size == 1
    first = underdamped[0]
    assert abs(first) == pytest.approx(omega[0], rel=1e-6)
    assert -first.real / abs(first) == pytest.approx(zeta[0], rel=1e-6)
    # the overdamped second mode: two real roots of s^2 + 2 zeta w s + w^2
    real = np.sort(lam[np.abs(lam.imag) == 0].real)
    for root in omega[1] * (-zeta[1] + np.array([1, -1]) * math.sqrt(zeta[1] ** 2 - 1)):
        assert np.min(np.abs(real - root)) <= 1e-6 * abs(root)


# ------------------------------------------------------------------ statics
def cantilever_along_x(N: int, **changes) -> RodParams:
    """Clamped at the origin along +x (base = (0, 0, 0))."""
    return paper_rod(N, base=(0.0, 0.0, 0.0), **changes)


def tip_load(rod: RodParams, alpha: float) -> np.ndarray:
    """Dead load P = alpha EI / L^2 on the tip node, perpendicular (+y) to the undeformed axis."""
    f_ext = np.zeros((rod.N, 2))
    f_ext[-1, 1] = alpha * rod.EI / rod.L**2
    return f_ext


@pytest.mark.parametrize("alpha", [1.0, 3.0, 10.0])
def test_tip_load_matches_elastica_and_converges(alpha):
    ref = elastica_rows()[alpha]
    errors = []
    for N in (25, 50, 100, 200):
        rod = cantilever_along_x(N)
        # continuation: at alpha = 10 a single Newton solve can land on another (looped) branch
        theta = static_equilibrium(rod, f_ext=tip_load(rod, alpha), load_steps=10)
        tip = node_positions(rod, theta)[-1] / rod.L
        errors.append(math.hypot(tip[0] - ref["x_over_L"], tip[1] - ref["y_over_L"]))
    assert np.all(np.diff(errors) < 0), errors
    assert errors[-1] < 0.005, errors


@pytest.mark.parametrize("loading", ["tip_load", "gravity"])
def test_static_solution_has_zero_accelerations(loading):
    """The equilibrium of analysis is a rest point of the dynamic model (eq. 11).

    Units: a_ref = |load| / tip mass; theta_ddot is measured in a_ref / h. The
    straight, unloaded-shape start is far from rest in these units (checked).
    """
    N = 200
    if loading == "tip_load":
        rod = cantilever_along_x(N)
        f_ext = tip_load(rod, 3.0)
        a_ref = np.abs(f_ext).max() / rod.node_mass[-1]
    else:
        rod = cantilever_along_x(N, gravity=(0.0, -9.81))
        f_ext = None
        a_ref = 9.81
    theta = static_equilibrium(rod, f_ext=f_ext, load_steps=4)
    rest = accelerations(rod, theta, np.zeros(N), f_ext=f_ext)
    start = accelerations(rod, np.zeros(N), np.zeros(N), f_ext=f_ext)
    assert np.abs(start.theta_ddot).max() * rod.h / a_ref > 1e-3
    assert np.abs(rest.theta_ddot).max() * rod.h / a_ref < 1e-8
    assert np.abs(rest.p_ddot).max() / a_ref < 1e-8


def test_small_gravity_deflection_matches_beam_theory():
    """Own weight q = rhoA g on a horizontal cantilever: tip deflection q L^4/(8 EI), slope q L^3/(6 EI)."""
    g = 0.1  # m/s^2: deflection ~ 1.5e-3 L, geometric nonlinearity ~ 1e-6
    rod = cantilever_along_x(200, gravity=(0.0, -g))
    theta = static_equilibrium(rod)
    q = rod.rhoA * g
    tip = node_positions(rod, theta)[-1]
    assert -tip[1] == pytest.approx(q * rod.L**4 / (8 * rod.EI), rel=0.02)
    assert -theta[-1] == pytest.approx(q * rod.L**3 / (6 * rod.EI), rel=0.02)


@pytest.mark.parametrize("N", [1, 7, 20])
def test_point_moments_bend_joints_exactly(rng, N):
    """Moments tau_1 on the tip link and tau_2 on the midpoint link (eq. 11 B u), no gravity:
    every joint j carries the moment of the links distal to it, k (theta_j - theta_{j-1})."""
    rod = RodParams(N=N, actuators=(N,) if N == 1 else (N, (N + 1) // 2), base=(0.0, 0.0, 0.3))
    u = rng.normal(0.0, 0.01, rod.m)
    theta = static_equilibrium(rod, u=u)
    links = np.arange(1, N + 1)
    carried = sum(tau * (links <= a) for tau, a in zip(u, rod.actuators))
    np.testing.assert_allclose(np.diff(theta, prepend=rod.base[2]) * rod.EI / rod.h, carried, rtol=1e-10, atol=1e-14)


def test_statics_default_continuation_follows_the_connected_branch():
    """alpha = 10 at N = 25 with default settings: the cantilever branch (not the looped equilibrium a
    single full-load Newton solve finds), within 3 % of L of the elastica at this coarse N."""
    from rodrun.analysis import static_equilibrium
    from rodrun.model import RodParams, node_positions

    rod = RodParams(N=25, base=(0.0, 0.0, 0.0), actuators=(25,))
    f = np.zeros((25, 2))
    f[-1, 1] = -10.0 * rod.EI / rod.L**2
    tip = node_positions(rod, static_equilibrium(rod, f_ext=f))[-1] / rod.L
    np.testing.assert_allclose(np.abs(tip), [0.445004, 0.810609], atol=0.03)


def test_reference_copy_is_current():
    shared = SHARED_REFERENCE / "elastica_tip_load.csv"
    if not shared.exists():
        pytest.skip("../shared/reference is not beside this clone")
    assert (REFERENCE / "elastica_tip_load.csv").read_bytes() == shared.read_bytes()
