"""Routed tendons on the spatial rod (issue 20, spatial half): spec, statics, loads, CLI.

Independent references written here: the circular arc of curvature T r / EI, Rucker and Webster's
continuous tendon model (IEEE T-RO 27(6), 2011) in its Kirchhoff (inextensible, unshearable) form
solved as a boundary-value problem by shooting (scipy), a dense finite-difference Jacobian, and the
free-body balance of rod, tendon and base computed with numpy.
"""

from __future__ import annotations

import json
from types import SimpleNamespace as NS

import numpy as np
import pytest
import yaml
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve

from conftest import ROOT, invoke
from conftest import one_line as assert_one_line_error
from rodrun import tendons as td
from rodrun.errors import SpecError
from rodrun.spatial import model as sm
from rodrun.spatial.model import SpatialRod
from rodrun.spatial.statics import (_dense, routing_frames, static_equilibrium, static_jacobian, static_residual,
                                    tendon_loads)
from rodrun.spec import load_spec, parse_spec

# issue 20's arc: E 200 GPa, rod radius 1 mm, L 0.5 m, offset 15.06 mm, T 15 N -> kappa 1.438 1/m
EI_ARC = 200e9 * np.pi * 1e-3**4 / 4
L_ARC, R_ARC, T_ARC = 0.5, 15.06e-3, 15.0
TWO_SEGMENT = ROOT / "configs" / "tendon" / "two_segment.yaml"


def tendon(offset, angle=0.0, kind="straight", **routing):
    return NS(offset=offset, angle=angle, routing=NS(kind=kind, **routing), limits=(0.0, None))


def arc_rod(N, GJ=EI_ARC / 1.3):
    return SpatialRod.isotropic(EI=EI_ARC, GJ=GJ, N=N, L=L_ARC, rhoI=1e-6, rhoJ=2e-6)


def write(tmp_path, data, name="spec.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


# ------------------------------------------------------------------ the circular arc
def arc_tip(rod, kappa, angle):
    """Tip of the arc of curvature kappa bending toward the tendon's side cos(a) d1 + sin(a) d2 of the base."""
    d1, d3 = np.array(rod.base_normal), np.array(rod.base_direction)
    side = np.cos(angle) * d1 + np.sin(angle) * np.cross(d3, d1)
    L = rod.L
    return np.array(rod.base_position) + (np.sin(kappa * L) * d3 + (1 - np.cos(kappa * L)) * side) / kappa


@pytest.mark.parametrize("angle", [0.0, 2.2])
def test_straight_routing_gives_the_circular_arc(angle):
    """No gravity: the arc of curvature T r / EI (1.438 1/m) in the tendon's plane; tip within 0.5 % of L
    at N = 160, falling with N."""
    kappa = T_ARC * R_ARC / EI_ARC
    assert kappa == pytest.approx(1.438, abs=5e-4)
    errors = []
    for N in (20, 40, 80, 160):
        rod = arc_rod(N)
        res = static_equilibrium(rod, routing=td.spatial_routing(N, [tendon(R_ARC, angle)], [0], [N]), tensions=[T_ARC])
        assert res.converged
        errors.append(np.linalg.norm(res.nodes[-1] - arc_tip(rod, kappa, angle)) / L_ARC)
    assert errors[-1] < 5e-3, errors
    assert all(b < a for a, b in zip(errors, errors[1:])), errors


# ------------------------------------------------------------------ Rucker and Webster's continuous model
def hat(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rucker_webster(K, L, R0, tendons):
    """Node positions p(s) of the Kirchhoff rod (stiffness K = diag(EI1, EI2, GJ), length L, clamped with
    frame R0 at the origin) under tendons from the base: Rucker and Webster's continuous model with v = e3.

    Each tendon is (T, r, dr, ddr, s_end): tension N, its body-frame routing r(s) (m) with derivatives,
    and its termination (m; L: the tip). With body-frame force n and curvature u (m = K u), the tendon
    tangent q = e3 + u x r + r', tau = q / |q|, its distributed force on the rod f = T (u x tau +
    P (u' x r + u x r' + r'') / |q|) (P = I - tau tau^T) and moment r x f, the equilibrium
    n' = -u x n - f, K u' = -u x K u - e3 x n - r x f is linear in u' (solved at each s). Boundary
    values: R, p at 0; a termination's point load F = -T tau (and moment r x F) makes n and K u jump
    by -F and -r x F going outward, and at the tip n(L) = sum F, K u(L) = sum r x F. Shooting on
    (n(0), u(0)) with fsolve, integrated piecewise between terminations by solve_ivp (DOP853, rtol 1e-11)."""
    e3 = np.array([0.0, 0.0, 1.0])
    ends = sorted({t[4] for t in tendons})

    def rhs(s, y, active):
        Rm, n, u = y[3:12].reshape(3, 3), y[12:15], y[15:18]
        A = K.copy()
        b = -np.cross(u, K @ u) - np.cross(e3, n)
        fs = []
        for T, r, dr, ddr, _ in active:
            rs, drs, ddrs = r(s), dr(s), ddr(s)
            q = e3 + np.cross(u, rs) + drs
            nq = np.linalg.norm(q)
            tau = q / nq
            P = (np.eye(3) - np.outer(tau, tau)) / nq
            f0 = T * (np.cross(u, tau) + P @ (np.cross(u, drs) + ddrs))  # f = f0 + T P (u' x r)
            A += T * hat(rs) @ P @ hat(rs).T  # r x (T P (u' x r)) = -T [r] P [r] u'
            b -= np.cross(rs, f0)
            fs.append((T, rs, P, f0))
        du = np.linalg.solve(A, b)
        f = sum((f0 + T * P @ np.cross(du, rs) for T, rs, P, f0 in fs), np.zeros(3))
        return np.concatenate([Rm @ e3, (Rm @ hat(u)).ravel(), -np.cross(u, n) - f, du])

    def termination_loads(u, s):
        n, m = np.zeros(3), np.zeros(3)
        for T, r, dr, _, end in tendons:
            if end == s:
                q = e3 + np.cross(u, r(s)) + dr(s)
                tau = q / np.linalg.norm(q)
                n -= T * tau
                m -= T * np.cross(r(s), tau)
        return n, m

    def shoot(x, dense=False):
        y = np.concatenate([np.zeros(3), R0.ravel(), x[:3], x[3:]])
        pieces, s0 = [], 0.0
        for end in ends:
            active = [t for t in tendons if t[4] >= end]
            sol = solve_ivp(rhs, (s0, end), y, args=(active,), method="DOP853", rtol=1e-11, atol=1e-13,
                            dense_output=dense)
            pieces.append((s0, end, sol))
            y = sol.y[:, -1].copy()
            if end < L:  # outward of a termination: its point load no longer in n and m
                n, m = termination_loads(y[15:18], end)
                y[12:15] -= n
                y[15:18] = np.linalg.solve(K, K @ y[15:18] - m)
            s0 = end
        return pieces, y

    def miss(x):
        y = shoot(x)[1]
        n, m = termination_loads(y[15:18], L)
        return np.concatenate([y[12:15] - n, K @ y[15:18] - m])

    # start: the straight rod's termination loads carried to the base
    n0 = -sum(T for T, *_ in tendons) * e3
    u0 = -np.linalg.solve(K, sum(T * np.cross(r(0.0), e3) for T, r, *_ in tendons))
    x = fsolve(miss, np.concatenate([n0, u0]), xtol=1e-13)
    assert np.abs(miss(x)).max() < 1e-8, miss(x)
    pieces = shoot(x, dense=True)[0]

    def positions(s):
        return np.array([next(sol for a, b, sol in pieces if a <= si <= b).sol(si)[:3] for si in np.atleast_1d(s)])

    return positions


def routed(kind, L):
    """(routing spec, r, r', r'') of the test's helical and converging tendons (body frame, m)."""
    if kind == "helical":
        rho, a0, turns = 0.012, 0.4, 0.5
        w = 2 * np.pi * turns / L
        r = lambda s: rho * np.array([np.cos(a0 + w * s), np.sin(a0 + w * s), 0.0])  # noqa: E731
        dr = lambda s: rho * w * np.array([-np.sin(a0 + w * s), np.cos(a0 + w * s), 0.0])  # noqa: E731
        ddr = lambda s: -w * w * r(s)  # noqa: E731
        return tendon(rho, a0, "helical", turns=turns), r, dr, ddr
    r0, r1, a = 0.02, 0.005, -1.1
    c = np.array([np.cos(a), np.sin(a), 0.0])
    return (tendon(r0, a, "converging", end_offset=r1), lambda s: (r0 + (r1 - r0) * s / L) * c,
            lambda s: (r1 - r0) / L * c, lambda s: 0.0 * c)


def test_rucker_webster_reference_reproduces_the_arc():
    """The reference itself: a straight tendon gives the arc of curvature T r / EI (to the solver's 1e-9)."""
    rod = arc_rod(1)
    K = np.diag(rod.stiffness)
    c = np.array([np.cos(0.7), np.sin(0.7), 0.0])
    shape = rucker_webster(K, L_ARC, rod.base_matrix, [(T_ARC, lambda s: R_ARC * c, lambda s: 0 * c, lambda s: 0 * c,
                                                        L_ARC)])
    tip = arc_tip(rod, T_ARC * R_ARC / EI_ARC, 0.7)
    assert np.abs(shape(L_ARC)[0] - tip).max() < 1e-9


def straight(r, angle):
    c = np.array([np.cos(angle), np.sin(angle), 0.0])
    return lambda s: r * c, lambda s: 0.0 * c, lambda s: 0.0 * c


def rw_case(kind, N):
    """(rod, routing, tensions, the reference's tendons) of one comparison. helical, converging: one
    tendon base to tip on issue 20's arc rod; two_segment: the shipped robot's backbone (E 54 GPa, 0.7 mm,
    2 x 0.2 m) with a segment-1 tendon at -30 deg (3 N, ending at 0.2 m) and a segment-2 tendon at 210 deg
    (1.5 N, to the tip): a non-planar shape through an interior termination."""
    if kind == "two_segment":
        EI = 54e9 * np.pi * 0.0007**4 / 4
        rod = SpatialRod.isotropic(EI=EI, GJ=EI / 1.3, N=N, L=0.4, rhoI=4e-7, rhoJ=8e-7)
        angles, T = (-np.pi / 6, 7 * np.pi / 6), [3.0, 1.5]
        R = td.spatial_routing(N, [tendon(0.01, a) for a in angles], [0, 0], [N // 2, N])
        return rod, R, T, [(T[0], *straight(0.01, angles[0]), 0.2), (T[1], *straight(0.01, angles[1]), 0.4)]
    rod = arc_rod(N)
    T = 12.0 if kind == "helical" else T_ARC
    spec, r, dr, ddr = routed(kind, L_ARC)
    return rod, td.spatial_routing(N, [spec], [0], [N]), [T], [(T, r, dr, ddr, L_ARC)]


def _routed_errors(kind, Ns):
    errors, sol = [], None
    for N in Ns:
        rod, R, T, continuum = rw_case(kind, N)
        res = static_equilibrium(rod, routing=R, tensions=T)
        assert res.converged
        if sol is None:
            sol = rucker_webster(np.diag(rod.stiffness), rod.L, rod.base_matrix, continuum)
            deflection = np.linalg.norm(sol(rod.L)[0] - [0.0, 0.0, rod.L]) / rod.L
        exact = sol(rod.h * np.arange(N + 1))
        errors.append(np.abs(res.nodes - exact).max() / rod.L)
    return errors, deflection


@pytest.mark.parametrize("kind", ["helical", "converging", "two_segment"])
def test_routed_tendon_converges_to_rucker_webster(kind):
    """Spacer-disk tendons (helical: half a turn; converging 20 -> 5 mm; two segments) against the
    continuum: every node within 1 % of L at N = 160, the error falling with N; tip deflections 17 %,
    35 % and 38 % of L."""
    errors, deflection = _routed_errors(kind, (40, 80, 160))
    assert 0.15 < deflection < 0.6, deflection
    assert errors[-1] < 1e-2, errors
    assert errors[0] > errors[1] > errors[2], errors


# ------------------------------------------------------------------ loads, residual and Jacobian
def random_state(rod, rng, scale=0.15):
    q = sm.straight_state(rod)[0]
    return sm.quat_mul(q, sm.quat_from_rotvec(rng.normal(0.0, scale, (rod.N, 3))))


MIXED = [tendon(0.01, 0.3), tendon(0.012, -1.0, "helical", turns=0.75), tendon(0.02, 2.0, "converging", end_offset=0.004),
         NS(offset=None, angle=0.0, routing=NS(kind="table", offset=(0.0, 0.01, 0.004), angle=(1.0, 2.0)), limits=(0.0, None))]


def test_tendon_loads_on_rod_and_anchor_have_no_resultant(rng):
    """Rod, tendons and base as one free body carry no net load: a tendon anchored at the base pulls the
    rod with sum F = -T u_0 and moment about the base -(x_0 - p_0) x T u_0, exactly what its anchor pulls
    the base with, reversed (u_0: its first segment's direction); one starting on a link (the table
    tendon: link 3) loads the rod alone with zero resultant. Random bent shapes, every routing kind."""
    N = 12
    rod = SpatialRod.isotropic(N=N, L=0.3, rhoJ=1e-5, base_direction=(0.3, -0.2, 1.0), base_position=(0.1, 0.2, -0.05))
    R = td.spatial_routing(N, MIXED, [0, 0, 0, 3], [N, N, 8, 10])
    for _ in range(3):
        q = random_state(rod, rng)
        p, fr = sm.node_positions(rod, q), routing_frames(rod, q)
        for k in range(R.m):
            T = np.zeros(R.m)
            T[k] = 7.0
            f, mom = tendon_loads(rod, R, q, T)
            force = f.sum(axis=0)
            moment = (np.cross(p[1:] - p[0], f) + mom).sum(axis=0)
            s = R.first[k]
            x = [p[j] + R.offsets[k, j] * (np.cos(R.angles[k, j]) * fr[j][:, 0] + np.sin(R.angles[k, j]) * fr[j][:, 1])
                 for j in (s, s + 1)]
            u0 = (x[1] - x[0]) / np.linalg.norm(x[1] - x[0])
            anchor_f, anchor_m = (T[k] * u0, np.cross(x[0] - p[0], T[k] * u0)) if s == 0 else (np.zeros(3), np.zeros(3))
            np.testing.assert_allclose(force + anchor_f, 0.0, atol=1e-12)
            np.testing.assert_allclose(moment + anchor_m, 0.0, atol=1e-13)
            assert np.linalg.norm(force) > 0.5 or s > 0


def test_banded_jacobian_of_the_tendon_residual_is_the_dense_one(rng):
    """The coloured banded Jacobian (which assumes each residual depends on the neighbouring links only)
    equals a dense central-difference Jacobian perturbing one link at a time, every tendon kind on."""
    N = 9
    rod = SpatialRod.isotropic(N=N, L=0.3, rhoJ=1e-5)
    R = td.spatial_routing(N, MIXED, [0, 0, 0, 3], [N, N, 6, 8])
    tendons = (R, np.array([5.0, 3.0, 8.0, 4.0]))
    q = random_state(rod, rng, 0.2)
    res = lambda qq: static_residual(rod, qq, tendons=tendons)  # noqa: E731
    banded = _dense(static_jacobian(rod, q, res))
    dense = np.empty((3 * N, 3 * N))
    eps = 1e-6
    for col in range(3 * N):
        d = np.zeros((N, 3))
        d.flat[col] = eps
        plus = res(sm.quat_mul(q, sm.quat_from_rotvec(d)))
        minus = res(sm.quat_mul(q, sm.quat_from_rotvec(-d)))
        dense[:, col] = ((plus - minus) / (2 * eps)).ravel()
    scale = np.abs(dense).max()
    assert np.abs(banded - dense).max() < 1e-7 * scale, np.abs(banded - dense).max() / scale
    band = np.abs(np.subtract.outer(np.arange(3 * N) // 3, np.arange(3 * N) // 3)) <= 1
    assert np.abs(dense[~band]).max() < 1e-7 * scale  # nothing outside the band: the loads are local


def test_equilibrium_residual_is_zero_and_tensions_below_zero_count_as_zero():
    N = 30
    rod = SpatialRod.isotropic(EI=0.05, N=N, L=0.3, rhoJ=1e-5, gravity=(0.0, -9.81, 0.0), rhoA=0.2)
    R = td.spatial_routing(N, MIXED[:3], [0, 0, 0], [N, N, 15])
    T = np.array([4.0, 2.0, 3.0])
    res = static_equilibrium(rod, routing=R, tensions=T)
    assert res.converged and res.residual < 1e-10
    assert np.abs(static_residual(rod, res.q, tendons=(R, T))).max() < 1e-10
    grav_only = static_equilibrium(rod)
    slack = static_equilibrium(rod, routing=R, tensions=[-3.0, 0.0, 0.0])
    np.testing.assert_array_equal(slack.nodes, grav_only.nodes)


# ------------------------------------------------------------------ the spec and the CLI
SEG = {"kind": "segments", "segments": [0.5, "tip"], "offsets": [0.01, 0.01, 0.01],
       "angles": [np.pi / 2, -np.pi / 6, 7 * np.pi / 6], "limits": [0.5, 20.0]}


def spatial_spec(tendons, plant=None, N=20, **model):
    return parse_spec({"model": {"kind": "spatial", "N": N, "rhoJ": 1e-6, "tendons": tendons, **model},
                       "plant": plant or {}})


def test_spatial_tendons_in_the_spec():
    res = spatial_spec([SEG, {"offset": 0.005, "angle": 0.5, "start": 2, "end": 0.75,
                              "routing": {"kind": "helical", "turns": 1.0}}], plant={"N": 40}).resolved
    R, P = res.tendons_model, res.tendons_plant
    assert res.m == 7 and R.spatial and P.spatial
    np.testing.assert_array_equal(R.last, [10, 10, 10, 20, 20, 20, 15])
    np.testing.assert_array_equal(P.last, [20, 20, 20, 40, 40, 40, 30])  # the same arc-length fractions
    np.testing.assert_array_equal(P.first, [0] * 6 + [4])
    np.testing.assert_allclose(R.angles[:6, 1], np.array(SEG["angles"] * 2), rtol=1e-15)
    np.testing.assert_allclose(R.angles[6, 2:16], 0.5 + 2 * np.pi * np.linspace(0.0, 1.0, 14), rtol=1e-14)
    np.testing.assert_array_equal(R.limits[:6], [[0.5, 20.0]] * 6)
    s = res.summary()
    assert s["model.actuators"] == "the tendons"
    assert s["model.tendons"][0]["points"] == "0..10" and s["model.tendons"][0]["angles_rad"][0] == round(np.pi / 2, 12)
    assert len(s["plant.tendons"][3]["offsets_m"]) == 41
    own = spatial_spec([SEG], plant={"tendons": [{**SEG, "offsets": [0.011, 0.01, 0.01]}]}).resolved
    assert own.tendons_plant.offsets[0, 5] == 0.011


def test_spatial_tendon_statics_through_the_spec_is_the_library_solve():
    exp = spatial_spec([SEG])
    res = exp.resolved
    T = [0.0, 3.0, 0.0, 2.0, 0.0, 1.0]
    from rodrun.statics import solve

    out = solve(res.plant, np.array(T), *res.loads, routing=res.tendons_plant)
    lib = static_equilibrium(res.plant, routing=res.tendons_plant, tensions=T, f_ext=res.loads[0], l_ext=res.loads[1])
    assert out["converged"] and np.array_equal(out["nodes"], lib.nodes)


@pytest.mark.parametrize("model, plant, field, needle", [
    ({"kind": "spatial", "rhoJ": 1e-6, "tendons": [{"offset": -0.01}]}, {}, "model.tendons[0].offset",
     "a spatial offset is >= 0"),
    ({"kind": "spatial", "rhoJ": 1e-6, "tendons": [{"offset": 0.01, "routing": {"kind": "converging", "end_offset": -0.002}}]},
     {}, "model.tendons[0].offset", "a spatial offset is >= 0"),
    ({"tendons": [{"offset": 0.01, "angle": 0.5}]}, {}, "model.tendons[0].angle", "the angle is for spatial rods"),
    ({"kind": "spatial", "rhoJ": 1e-6, "tendons": [{"offset": 0.01}]}, {"tendons": [{"offset": 0.01}, {"offset": 0.02}]},
     "plant.tendons", "2 tendons but model.tendons has 1"),
    ({"kind": "spatial", "rhoJ": 1e-6}, {"tendons": [{"offset": 0.01}]}, "plant.tendons", "the model has no tendons"),
])
def test_bad_tendons_are_one_line_exit_2(tmp_path, model, plant, field, needle):
    controller = {} if model.get("kind") == "spatial" else {"controller": {"kind": "open_loop", "torque": {
        "kind": "constant", "level": [0.0]}}}
    spec = write(tmp_path, {"model": model, "plant": plant, **controller})
    for cmd in ("validate", "statics"):
        r = invoke(cmd, spec)
        assert r.exit_code == 2, r.output
        assert_one_line_error(r.stderr, field, needle)
    with pytest.raises(SpecError):
        parse_spec({"model": model, "plant": plant, **controller})


def test_statics_cli_takes_the_tensions_in_list_order(tmp_path):
    """--input T1..T6 on the two-segment robot: one tendon of segment 1 at 5 N bends only up to 0.2 m
    (the second segment stays straight, tangent to the first's end); the wrong count exits 2."""
    spec = TWO_SEGMENT
    r = invoke("statics", spec, "--json", "--input", "5,0,0,0,0,0")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    nodes = np.array(out["nodes"])
    assert out["converged"] and nodes.shape == (21, 3) and np.allclose(out["s"], 0.02 * np.arange(21))
    t = np.diff(nodes, axis=0) / 0.02  # link tangents
    assert np.abs(t[10:] - t[10]).max() < 1e-9  # segment 2 straight
    assert np.abs(nodes[:, 0]).max() < 1e-12 and nodes[-1, 1] > 0.2  # bends in the y-z plane toward the 90 deg tendon
    kappa = 5.0 * 0.01 / (54e9 * np.pi * 0.0007**4 / 4)  # the first segment: the arc T r / EI, to O(h)
    assert np.arccos(t[9] @ [0.0, 0.0, 1.0]) == pytest.approx(kappa * 0.2, rel=0.03)
    bad = invoke("statics", spec, "--input", "5,0,0")
    assert bad.exit_code == 2
    assert_one_line_error(bad.stderr, "--input", "needs 6 finite values")
    v = invoke("validate", spec)
    assert v.exit_code == 0 and "angles_rad" in v.stdout and "model.actuators: the tendons" in v.stdout


def test_the_two_segment_robot_runs_open_loop_and_settles_to_its_statics(tmp_path):
    """No controller: open loop at zero tensions, six inputs (CLARIFICATIONS). With constant tensions and
    more damping (BI 2e-3: it settles within 3 s) the tick's tendon loads (frozen over each step at its
    start) bring the plant to the equilibrium rodrun statics finds by Newton on the static equations (the
    shape-dependent loads inside the residual): an independent code path. The tensions below T_min reach
    the plant as T_min (logged as the active lower bound)."""
    from rodrun.sim import simulate
    from rodrun.spec import load_spec as load
    from rodrun.statics import solve

    exp = load_spec(TWO_SEGMENT)
    res = exp.resolved
    assert exp.controller.kind == "open_loop" and res.m == 6 and not res.rods_only
    np.testing.assert_array_equal(res.torque_profile.sample(np.array([0.0, 1.0])), 0.0)
    T = [3.0, 0.0, 0.5, 0.5, 2.0, 0.5]
    exp = load(TWO_SEGMENT, ["controller.kind=open_loop", f"controller.torque.level={T}", "model.BI=2e-3", "sim.duration=3.0", "log.every=100"])
    run = simulate(exp)
    assert run.end.status == "completed", run.end.message
    u = run.channels["/control"]["u"]
    np.testing.assert_array_equal(u[-1], [3.0, 0.5, 0.5, 0.5, 2.0, 0.5])
    assert np.all(run.channels["/control"]["active"][:, 1] == -1)
    ref = solve(exp.resolved.plant, u=u[-1], routing=exp.resolved.tendons_plant)
    assert ref["converged"]
    pl = run.channels["/plant"]
    nodes = np.stack([pl["x"][-1], pl["y"][-1], pl["z"][-1]], axis=1)
    assert np.linalg.norm(ref["nodes"][-1] - [0.0, 0.0, 0.4]) > 0.02  # a real bend
    assert np.max(np.abs(nodes - ref["nodes"])) < 1e-7  # the decay left after 3 s: measured 3.7e-9 m (1.8e-5 at 1.5 s)
