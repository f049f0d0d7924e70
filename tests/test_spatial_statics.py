"""Spatial statics and modes (issue 19) against independent solutions: the exact discrete and the
continuous helix of a dead end moment, a static Kirchhoff BVP solved by shooting (scipy), the
cantilever's bending and torsion frequencies."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve
from scipy.spatial.transform import Rotation

from rodrun.spatial import model as sm
from rodrun.spatial.model import SpatialRod
from rodrun.spatial.statics import modal_analysis, static_equilibrium, static_residual

L = 0.275
EI = 0.14


def end_moment_case(N, GJ):
    rod = SpatialRod.isotropic(EI=EI, GJ=GJ, N=N, L=L, rhoI=1e-5, rhoJ=2e-5, base_direction=(0.0, 0.0, 1.0))
    M = np.array([0.25, -0.18, 0.12])  # world frame, dead, on the tip link
    M *= 1.25 * EI / (L * np.linalg.norm(M))  # |M| L / EI = 1.25 rad of turning: ~55 % L tip deflection
    l_ext = np.zeros((N, 3))
    l_ext[-1] = M
    return rod, M, l_ext


def helix_nodes(M, s, t0=np.array([0.0, 0.0, 1.0])):
    """Continuous Kirchhoff solution: t(s) = Rot(M/|M|, |M| s / EI) t0, integrated exactly."""
    m = np.linalg.norm(M)
    a = M / m
    k = m / EI
    par = (a @ t0) * a
    perp = t0 - par
    # integral of Rot(a, k s) t0 ds: par s + (sin(ks) perp + (1 - cos ks) a x perp) / k
    return (np.outer(s, par) + (np.outer(np.sin(k * s), perp) + np.outer(1 - np.cos(k * s), np.cross(a, perp))) / k)


def test_end_moment_gives_the_exact_discrete_helix():
    """GJ = EI (K = EI I): every joint carries the world moment M = EI R_{i-1} phi_i / h, so
    R_i = Rot(M, h |M| / EI) R_{i-1} and link i's tangent is Rot(M/|M|, i h |M| / EI) t0 exactly.
    Newton finds it to 1e-9 m. (For GJ != EI the torsional part of M meets GJ: the discrete shape
    only approaches the helix, next test.)"""
    N = 40
    rod, M, l_ext = end_moment_case(N, EI)
    res = static_equilibrium(rod, l_ext=l_ext)
    assert res.converged
    m = np.linalg.norm(M)
    h = rod.h
    t = np.array([Rotation.from_rotvec(M / m * (i * h * m / EI)).apply([0.0, 0.0, 1.0]) for i in range(1, N + 1)])
    exact = np.vstack([np.zeros(3), h * np.cumsum(t, axis=0)])
    assert np.abs(res.nodes - exact).max() < 1e-9
    assert res.residual < 1e-8


@pytest.mark.parametrize("GJ", [EI / 1.3, 0.3 * EI, 3.0 * EI])
def test_end_moment_helix_converges_like_h(GJ):
    """Tip error vs the continuous helix t(s) = Rot(M/|M|, |M| s / EI) t0 (any GJ) falls like h
    (slope ~ -1) and is < 0.5 % L at N = 160, for a ~55 % L tip deflection."""
    errs = []
    Ns = [20, 40, 80, 160]
    for N in Ns:
        rod, M, l_ext = end_moment_case(N, GJ)
        res = static_equilibrium(rod, l_ext=l_ext)
        assert res.converged
        exact = helix_nodes(M, np.array([L]))[0]
        errs.append(np.linalg.norm(res.nodes[-1] - exact))
        if N == 160:
            deflection = np.linalg.norm(exact - np.array([0, 0, L]))
            assert 0.5 * L < deflection < 0.65 * L
    slope = np.polyfit(np.log(Ns), np.log(errs), 1)[0]
    assert -1.2 < slope < -0.8, (slope, errs)
    assert errs[-1] < 0.005 * L


# ------------------------------------------------------------------ Kirchhoff BVP by shooting
def kirchhoff_bvp(rod, F_mid, M_mid, F_tip, M_tip, s_mid, m0_guess):
    """Static Kirchhoff rod, inextensible, unshearable, clamped at s = 0: r' = d3,
    R' = R hat(kappa), kappa = K^{-1} R^T m, n' = -rhoA g, m' = -d3 x n (world frame internal force n and
    moment m exerted by the distal part), with n(L) = F_tip, m(L) = M_tip and jumps n -= F_mid,
    m -= M_mid crossing s_mid. Shooting on n(0), m(0) (fsolve), solve_ivp at rtol 1e-11; m0_guess starts
    the shooting (only a guess: the BVP's own residual decides)."""
    K = np.array([rod.EI1, rod.EI2, rod.GJ])
    f = rod.rhoA * np.array(rod.gravity)

    def rhs(s, y):
        R = y[3:12].reshape(3, 3)
        n, m = y[12:15], y[15:18]
        kap = (R.T @ m) / K
        hat = np.array([[0, -kap[2], kap[1]], [kap[2], 0, -kap[0]], [-kap[1], kap[0], 0]])
        d3 = R[:, 2]
        return np.concatenate([d3, (R @ hat).ravel(), -f, -np.cross(d3, n)])

    def shoot(x, dense=False):
        y0 = np.concatenate([rod.base_position, rod.base_matrix.ravel(), x[:3], x[3:]])
        s1 = solve_ivp(rhs, (0, s_mid), y0, rtol=1e-11, atol=1e-13, dense_output=dense)
        y1 = s1.y[:, -1].copy()
        y1[12:15] -= F_mid
        y1[15:18] -= M_mid
        s2 = solve_ivp(rhs, (s_mid, rod.L), y1, rtol=1e-11, atol=1e-13, dense_output=dense)
        return s1, s2

    def miss(x):
        _, s2 = shoot(x)
        y = s2.y[:, -1]
        return np.concatenate([y[12:15] - F_tip, y[15:18] - M_tip])

    n0 = F_tip + F_mid + f * rod.L  # exact: the force balance of the whole rod
    x = fsolve(miss, np.concatenate([n0, m0_guess]), xtol=1e-13, full_output=False)
    assert np.abs(miss(x)).max() < 1e-9
    return shoot(x, dense=True)


def bvp_positions(sol, s, s_mid):
    s1, s2 = sol
    return np.array([(s1.sol(x) if x <= s_mid else s2.sol(x))[:3] for x in s])


def bvp_case(N):
    rod = SpatialRod.isotropic(EI=EI, GJ=EI / 1.3, N=N, L=L, rhoA=0.8, rhoI=1e-5, rhoJ=2e-5, gravity=(0.0, -9.81, 0.0),
                               base_direction=(1.0, 0.0, 0.0)).replace(EI2=1.6 * EI)
    k = 7.0  # ~80 % L tip displacement
    F_tip = k * np.array([0.0, -1.2, 1.5])
    M_tip = k * np.array([0.05, 0.08, 0.03])
    F_mid = k * np.array([0, -0.5, 0.4])
    M_mid = k * np.array([0.03, -0.04, 0.03])
    mid = N // 2
    f = np.zeros((N, 3))
    f[-1] += F_tip
    f[mid - 1] += F_mid  # node N/2 at s = L/2
    lm = np.zeros((N, 3))
    lm[-1] = M_tip
    lm[mid] = M_mid  # link N/2 + 1: starts at s = L/2
    return rod, f, lm, (F_mid, M_mid, F_tip, M_tip)


def test_statics_against_kirchhoff_bvp():
    """Gravity + dead point forces and moments at mid and tip in 3D, anisotropic bending, tip deflection
    ~80 % L: node error vs the BVP < 1 % L at N = 160 and falling with N."""
    errs = []
    sol = None
    for N in [20, 40, 80, 160]:
        rod, f, lm, loads = bvp_case(N)
        res = static_equilibrium(rod, f_ext=f, l_ext=lm)
        assert res.converged
        if sol is None:  # the shooting's starting guess: the moment about the base of the N = 20 shape
            p = res.nodes
            m0 = np.sum(np.cross(p[1:] - p[0], f + np.outer(rod.node_mass, rod.gravity)), axis=0) + lm.sum(axis=0)
            sol = kirchhoff_bvp(rod, *loads, s_mid=L / 2, m0_guess=m0)
        s = rod.h * np.arange(N + 1)
        exact = bvp_positions(sol, s, L / 2)
        errs.append(np.abs(res.nodes - exact).max())
        defl = np.linalg.norm(exact[-1] - np.array([L, 0, 0]))
    print("bvp errors", errs, "deflection / L", defl / L)
    assert 0.7 * L < defl < 0.9 * L
    assert errs[-1] < 0.01 * L
    assert all(b < a for a, b in zip(errs, errs[1:]))


@pytest.mark.parametrize("N", [20, 160])
def test_statics_converges_past_85_percent_deflection(N):
    """The BVP case's loads x 1.3 and an end moment turning the tip by 2 rad: tip displacement > 85 % L, converged."""
    rod, f, lm, _ = bvp_case(N)
    res = static_equilibrium(rod, f_ext=1.3 * f, l_ext=1.3 * lm)
    assert res.converged and np.linalg.norm(res.nodes[-1] - [L, 0, 0]) > 0.85 * L
    rod, M, l_ext = end_moment_case(N, EI / 1.3)
    M = np.array([EI * 2.0 / L, 0.0, 0.0])  # perpendicular to the tangent: 2 rad of turning
    l_ext[-1] = M
    res = static_equilibrium(rod, l_ext=l_ext)
    assert res.converged and np.linalg.norm(res.nodes[-1] - [0, 0, L]) > 0.85 * L


def test_statics_reports_non_convergence():
    """A load far past any reachable equilibrium by continuation within the increment floor: converged False."""
    rod = SpatialRod.isotropic(N=10, rhoJ=1e-5)
    res = static_equilibrium(rod, u=np.array([50.0, 50.0, -80.0, 80.0]), max_iter=3)
    assert not res.converged and res.load < 1.0


def test_follower_moment_equilibrium_residual():
    """At the equilibrium of follower tip moments the static residual is zero; the tip link's bend is
    about its own d1 (a follower moment turns with the link: a circle, constant curvature M/EI)."""
    N = 40
    rod = SpatialRod.isotropic(N=N, rhoJ=1e-5, base_direction=(1.0, 0.0, 0.0), actuators=((N, (1.0, 0.0, 0.0)),))
    Mu = 0.5 * np.pi * EI / L
    res = static_equilibrium(rod, u=np.array([Mu]))
    assert res.converged
    assert np.abs(static_residual(rod, res.q, u=np.array([Mu]))).max() < 1e-8
    phi = sm.joint_rotations(rod, res.q)
    assert np.allclose(phi[:, 0], rod.h * Mu / EI, rtol=1e-9) and np.abs(phi[:, 1:]).max() < 1e-10


# ------------------------------------------------------------------ modes
def test_modes_bending_pair_and_torsion():
    """First bending pair (EI1 != EI2) and first torsion frequency (1/4L) sqrt(GJ/rhoJ) within 1 % at
    N = 160, error slope ~ -1 or better. Lumped rhoI = 0 in bending (the Euler-Bernoulli value
    1.8751^2 / (2 pi L^2) sqrt(EI/rhoA))."""
    EI1, EI2, GJ, rhoA, rhoJ = 0.14, 0.3, 0.1, 0.8, 4e-5
    exact = {"b1": 1.8751041 ** 2 / (2 * np.pi * L ** 2) * np.sqrt(EI1 / rhoA),
             "b2": 1.8751041 ** 2 / (2 * np.pi * L ** 2) * np.sqrt(EI2 / rhoA),
             "t": np.sqrt(GJ / rhoJ) / (4 * L)}
    errs = {k: [] for k in exact}
    Ns = [20, 40, 80, 160]
    for N in Ns:
        rod = SpatialRod(EI1=EI1, EI2=EI2, GJ=GJ, BI=0.003, BJ=0.002, rhoA=rhoA, rhoI=0.0, rhoJ=rhoJ, L=L, N=N)
        f, z = modal_analysis(rod)
        assert np.all(np.diff(f) >= 0)
        b1 = f[np.argmin(np.abs(f - exact["b1"]))]
        b2 = f[np.argmin(np.abs(f - exact["b2"]))]
        t = f[np.argmin(np.abs(f - exact["t"]))]
        for k, v in zip(exact, (b1, b2, t)):
            errs[k].append(abs(v / exact[k] - 1))
        assert f[0] == pytest.approx(b1) and f[1] == pytest.approx(b2)
    for k in exact:
        assert errs[k][-1] < 0.01, (k, errs[k])
        slope = np.polyfit(np.log(Ns), np.log(errs[k]), 1)[0]
        assert slope < -0.9, (k, slope, errs[k])
