"""Spatial rod time integration (issue 19): the planar rod reproduced in its plane, energy and
order of convergence, quaternion norms, stiff stability with torsion."""

import numpy as np
import pytest

from rodrun import integrate as planar_integrate
from rodrun.model import RodParams, node_positions as planar_nodes
from rodrun.spatial import model as sm
from rodrun.spatial.integrate import integrate_fixed
from rodrun.spatial.model import SpatialRod


def in_plane_pair(N=20, theta0=1.2, gravity=(0.4, -9.81)):
    """A planar rod and the spatial rod of the same constants in the x-y plane (d1 = +z: in-plane
    bending is about d1, the planar moments are about +z), actuators on the same links about d1."""
    planar = RodParams(N=N, base=(0.01, -0.02, theta0), gravity=gravity, rhoI=1e-5)
    links = planar.actuators
    spatial = SpatialRod.isotropic(
        EI=planar.EI, BI=planar.BI, rhoA=planar.rhoA, rhoI=planar.rhoI, rhoJ=3e-5, L=planar.L, N=N,
        base_position=(0.01, -0.02, 0.0), base_direction=(np.cos(theta0), np.sin(theta0), 0.0),
        base_normal=(0.0, 0.0, 1.0), gravity=(*gravity, 0.0), actuators=tuple((lk, (1.0, 0.0, 0.0)) for lk in links))
    return planar, spatial


@pytest.mark.parametrize("method", ["ros2", "euler"])
def test_in_plane_motion_reproduces_the_planar_rod(method):
    """Spatial rod loaded in its plane == the planar rod (rodrun.integrate), 1e-9 m over 0.2 s at dt = 1e-4,
    released from an arc under constant moments and a tip force. Same integrator arithmetic: in a plane the
    rotations commute, so only round-off separates the two (measured ~1e-14 m)."""
    planar, spatial = in_plane_pair()
    N = planar.N
    arc = 0.4
    th0 = planar.base[2] + arc * np.arange(N) / (N - 1)
    u = np.array([0.02, -0.015])
    f_tip = np.zeros((N, 2))
    f_tip[-1] = (0.05, 0.02)
    integ = planar_integrate.get_integrator(method)
    t, th, _ = planar_integrate.integrate_fixed(integ, planar, th0, np.zeros(N), 1e-3, 0.2, u, f_tip, substeps=10)
    q0, om0 = sm.arc_state(spatial, (0.0, 0.0, 1.0), arc)
    f3 = np.zeros((N, 3))
    f3[-1, :2] = f_tip[-1]
    _, qs, _ = integrate_fixed(spatial, q0, om0, 1e-3, 0.2, method, u, f3, substeps=10)
    err = max(np.abs(sm.node_positions(spatial, qs[k])[:, :2] - planar_nodes(planar, th[k])).max() for k in range(len(t)))
    zmax = max(np.abs(sm.node_positions(spatial, qs[k])[:, 2]).max() for k in range(len(t)))
    tip_motion = np.abs(planar_nodes(planar, th[-1])[-1] - planar_nodes(planar, th[0])[-1]).max()
    assert tip_motion > 0.01  # it moved by centimetres
    assert err < 1e-9 and zmax < 1e-12, (err, zmax)


def twisted_start(rod, rng):
    """A bent, twisted start with rates: an arc about a world axis plus a random walk of small rotations."""
    q, _ = sm.arc_state(rod, (1.0, 0.3, 0.0), 0.6)
    for j in range(rod.N):
        q[j] = sm.quat_mul(q[j], sm.quat_from_rotvec([0.0, 0.0, 0.3 * j / rod.N]))
    om = np.zeros((rod.N, 3))
    om[:, 2] = 2.0 * np.linspace(0, 1, rod.N)  # twist rates
    om[:, 0] = 1.0
    return q, om


def soft_rod(N=8, BI=0.0, **kw):
    """A rod whose modes are resolved by the step sizes of the order tests (highest ~300 Hz at N = 8)."""
    return SpatialRod.isotropic(EI=0.02, GJ=0.012, BI=BI, BJ=0.6 * BI, rhoA=0.8, rhoI=2e-4, rhoJ=5e-4, L=0.3,
                                N=N, **kw).replace(EI2=0.03)


@pytest.mark.parametrize("method", ["ros2", "euler"])
def test_undamped_energy_error_falls_at_the_integrators_order(method):
    """BI = BJ = 0, anisotropic bending, torsion, gravity: max |E(t) - E(0)| over 0.1 s falls at least like
    dt^p (log-log slope >= p - 0.3, p = 2 for ros2, 1 for euler; measured 2.7 and 1.0: ROS2's energy error
    is its modal dissipation, |R(i y)| = 1 - O(y^4)); quaternion norms stay 1 to 1e-12."""
    rod = soft_rod(gravity=(0.0, -9.81, 2.0), base_direction=(0.0, 1.0, 0.2))
    q0, om0 = twisted_start(rod, np.random.default_rng(0))
    E0 = sm.energy(rod, q0, om0)
    dts = np.array([4e-4, 2e-4, 1e-4, 5e-5])
    errs = []
    for dt in dts:
        _, qs, oms = integrate_fixed(rod, q0, om0, 1e-2, 0.1, method, substeps=int(round(1e-2 / dt)))
        errs.append(max(abs(sm.energy(rod, qs[k], oms[k]) - E0) for k in range(len(qs))))
        assert np.abs(np.linalg.norm(qs, axis=2) - 1.0).max() < 1e-12
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    order = {"ros2": 2, "euler": 1}[method]
    print(f"{method}: energy error slope {slope:.2f}, errors {errs}")
    assert slope > order - 0.3, (slope, errs)
    assert errs[-1] < (1e-4 if method == "ros2" else 3e-2) * E0


@pytest.mark.parametrize("method", ["ros2", "euler"])
def test_convergence_order_against_a_converged_reference(method):
    """Damped, loaded (follower moments about d1, d2 and d3, dead tip force): max node error over
    0.1 s vs ROS2 at dt = 2.5e-6, log-log slope within 0.3 of the nominal order."""
    rod = soft_rod(BI=4e-4, actuators=((8, (1, 0, 0)), (8, (0, 1, 0)), (4, (0, 0, 1))), gravity=(0, 0, -9.81),
                   base_direction=(1.0, 0.0, 0.0))
    q0, om0 = twisted_start(rod, None)
    u = np.array([0.004, -0.003, 0.002])
    f = np.zeros((rod.N, 3))
    f[-1] = (0.0, 0.05, 0.02)
    T, out = 0.1, 1e-2
    _, qref, _ = integrate_fixed(rod, q0, om0, out, T, "ros2", u, f, substeps=4000)
    ref = np.array([sm.node_positions(rod, qk) for qk in qref])
    dts = np.array([4e-4, 2e-4, 1e-4, 5e-5])
    errs = []
    for dt in dts:
        _, qs, _ = integrate_fixed(rod, q0, om0, out, T, method, u, f, substeps=int(round(out / dt)))
        errs.append(np.abs(np.array([sm.node_positions(rod, qk) for qk in qs]) - ref).max())
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert min(errs) > 1e-9  # well above the reference's own error
    assert abs(slope - {"ros2": 2, "euler": 1}[method]) < 0.3, (slope, errs)


@pytest.mark.parametrize("N", [20, 40, pytest.param(80, marks=pytest.mark.slow)])
@pytest.mark.parametrize("method", ["ros2", "euler"])
def test_stiff_rod_stable_at_dt_1e4_with_torsion(N, method):
    """The paper's rod (EI = 0.14, BI = 0.003, GJ = EI/1.3, rhoI = 0, rhoJ small) at dt = 1e-4: its
    fastest modes decay at ~1e6 1/s and more (N^4), far beyond any explicit step. 1 s from a bent,
    twisted start (rates up to 25 rad/s) under follower moments about all three axes (torsion
    included) and gravity: finite, quaternions unit, the motion decays (max rate / 500), twist is
    present, and the node path agrees with ROS2 at dt = 1e-5 within 1e-4 m (measured 1e-5 ros2,
    5e-5 euler)."""
    rod = SpatialRod.isotropic(N=N, rhoI=0.0, rhoJ=2e-6, gravity=(0.0, 0.0, -9.81), base_direction=(1.0, 0.0, 0.0),
                               actuators=((N, (1, 0, 0)), (N, (0, 1, 0)), (N, (0, 0, 1)), ((N + 1) // 2, (0, 0, 1))))
    q0, om0 = twisted_start(rod, None)
    u = np.array([0.01, -0.01, 0.01, -0.005])
    _, qs, oms = integrate_fixed(rod, q0, om0, 1e-2, 1.0, method, u, substeps=100)
    assert np.all(np.isfinite(qs)) and np.all(np.isfinite(oms))
    assert np.abs(np.linalg.norm(qs, axis=2) - 1.0).max() < 1e-12
    assert np.abs(oms[-1]).max() < np.abs(oms).max() / 500
    assert np.abs(sm.joint_rotations(rod, qs[-1])[:, 2]).sum() > 0.01  # twisted
    _, qr, _ = integrate_fixed(rod, q0, om0, 1e-2, 1.0, "ros2", u, substeps=1000)
    err = max(np.abs(sm.node_positions(rod, a) - sm.node_positions(rod, b)).max() for a, b in zip(qs, qr))
    assert err < 1e-4, err
