"""Spatial rod, plant only: speed against MuJoCo's ball-joint chain of the same rod, side by side in one run.

    pip install mujoco          # benchmark-only dependency, not one of rodrun's
    python benchmarks/bench_spatial.py [--sizes 20 40] [--duration 0.2] [--repeats 5] [--dt 1e-4]

The MuJoCo model is the spatial rod of issue 19 with K = EI I (GJ = EI, BJ = BI: MuJoCo's ball-joint
spring is isotropic, -k * rotation vector, and its damping -b * the child-frame relative angular
velocity, exactly the rod's joint law then): body j hangs from a ball joint at node j-1 with
stiffness EI/h and damping BI/h, its frame the link's material frame (z = tangent), a point mass
h rhoA at node j (half at the tip) with the link's rotary inertia diag(rhoI h, rhoI h, rhoJ h) about
it (rhoI = 0 gets 1e-12 kg m^2: MuJoCo needs positive inertia), gravity as the rod's, implicitfast.

Printed, per N: the max tip distance between rodrun (ros2, euler) and MuJoCo over the run from the same
bent start (a consistency check: both integrate the same ODE, differences O(dt)); the real-time
factor (simulated / wall time), median and min-max over --repeats, of rodrun's compiled loop
(``rodrun.spatial.integrate.integrate_fixed``, ros2 default, and euler) and MuJoCo's
``mj_step(m, d, nstep)`` (its own C loop), alternating so load changes hit both; the per-step
budget (wall us per step); and the O(N) solve's time ratio t(640) / t(40) (one factorization + solve).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

try:
    import mujoco  # noqa: E402
except ImportError:  # pragma: no cover
    raise SystemExit("bench_spatial needs MuJoCo: pip install mujoco") from None

from rodrun.spatial import kernels as _k  # noqa: E402
from rodrun.spatial import model as sm  # noqa: E402
from rodrun.spatial.integrate import integrate_fixed  # noqa: E402
from rodrun.spatial.model import SpatialRod  # noqa: E402

MIN_INERTIA = 1e-12


def rod_for(N: int) -> SpatialRod:
    """The paper's rod in 3D, K = EI I (module docstring), a circular section (rhoJ = 2 rhoI), vertical base, gravity sideways."""
    return SpatialRod.isotropic(N=N, GJ=0.14, BJ=0.003, rhoI=1e-6, rhoJ=2e-6, base_direction=(0.0, 0.0, 1.0),
                                gravity=(0.0, -9.81, 0.0))


def start(rod: SpatialRod):
    return sm.arc_state(rod, (1.0, 1.0, 0.0), 0.6)


def mujoco_chain(rod: SpatialRod, dt: float):
    f = lambda x: repr(float(x))  # noqa: E731
    h = rod.h
    k, b = rod.EI1 / h, rod.BI / h
    I1, _, I3 = (max(v, MIN_INERTIA) for v in rod.inertia)
    body = ""
    for j in range(rod.N, 0, -1):
        pos = "0 0 0" if j == 1 else f"0 0 {f(h)}"
        body = (f'<body name="link{j}" pos="{pos}">'
                f'<joint name="q{j}" type="ball" stiffness="{f(k)}" damping="{f(b)}"/>'
                f'<inertial pos="0 0 {f(h)}" mass="{f(rod.node_mass[j - 1])}" diaginertia="{f(I1)} {f(I1)} {f(I3)}"/>'
                f"{body}</body>")
    qb = rod.structure.qb
    g = rod.gravity
    xml = ('<mujoco model="rod3d">'
           f'<option timestep="{f(dt)}" integrator="implicitfast" gravity="{f(g[0])} {f(g[1])} {f(g[2])}">'
           '<flag contact="disable"/></option>'
           f'<worldbody><body name="base" pos="{" ".join(f(v) for v in rod.base_position)}" '
           f'quat="{" ".join(f(v) for v in qb)}">{body}</body></worldbody></mujoco>')
    return mujoco.MjModel.from_xml_string(xml)


def mujoco_data(rod, model, q):
    data = mujoco.MjData(model)
    prev = rod.structure.qb
    for j in range(rod.N):  # relative quaternions parent -> child
        rel = sm.quat_mul(prev * np.array([1, -1, -1, -1]), q[j])
        data.qpos[4 * j:4 * j + 4] = rel / np.linalg.norm(rel)
        prev = q[j]
    data.qvel[:] = 0.0
    mujoco.mj_forward(model, data)
    return data


def trajectory_check(rod, dt, duration):
    q0, om0 = start(rod)
    steps = int(round(duration / dt))
    model = mujoco_chain(rod, dt)
    data = mujoco_data(rod, model, q0)
    tips = [data.xipos[-1].copy()]
    for _ in range(steps):
        mujoco.mj_step(model, data)
        tips.append(data.xipos[-1].copy())
    tips = np.array(tips)
    out = []
    for method in ("ros2", "euler"):
        _, qs, _ = integrate_fixed(rod, q0, om0, dt, duration, method)
        ours = np.array([sm.node_positions(rod, qk)[-1] for qk in qs])
        out.append(f"    rodrun {method:5s} vs MuJoCo implicitfast: max tip distance {np.abs(ours - tips).max():.3e} m "
                   f"(tip moves {np.abs(ours - ours[0]).max() * 1e3:.1f} mm)")
    return out


def rtf(rod, dt, duration, repeats):
    q0, om0 = start(rod)
    steps = int(round(duration / dt))
    model = mujoco_chain(rod, dt)
    res = {"rodrun ros2": [], "rodrun euler": [], "mujoco mj_step(nstep)": []}
    integrate_fixed(rod, q0, om0, dt, 10 * dt, "ros2")  # compile / warm
    integrate_fixed(rod, q0, om0, dt, 10 * dt, "euler")
    for _ in range(repeats):
        for method in ("ros2", "euler"):
            t0 = time.perf_counter()
            integrate_fixed(rod, q0, om0, dt, duration, method)
            res[f"rodrun {method}"].append(duration / (time.perf_counter() - t0))
        data = mujoco_data(rod, model, q0)
        t0 = time.perf_counter()
        mujoco.mj_step(model, data, nstep=steps)
        res["mujoco mj_step(nstep)"].append(duration / (time.perf_counter() - t0))
    return res


def solve_time(N, repeats=200):
    rod = rod_for(N)
    q, _ = start(rod)
    st = rod.structure
    fac = np.empty((N, _k.NF))
    X = np.random.default_rng(0).normal(size=(1, 9 * N))
    w = np.array([1e-3, 1e-3, 1e-3])
    _k.kkt_factor(q, st.qb, st.consts, st.node_mass, w, fac)
    _k.kkt_solve(fac, st.consts, X.copy())
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(repeats):
            _k.kkt_factor(q, st.qb, st.consts, st.node_mass, w, fac)
            _k.kkt_solve(fac, st.consts, X)
        best = min(best, (time.perf_counter() - t0) / repeats)
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 40])
    ap.add_argument("--duration", type=float, default=0.2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dt", type=float, default=1e-4)
    a = ap.parse_args()
    print(f"spatial rod plant-only, dt = {a.dt:g} s, {a.duration:g} s runs, {a.repeats} repeats (mujoco {mujoco.__version__})")
    for N in a.sizes:
        rod = rod_for(N)
        print(f"N = {N}")
        for line in trajectory_check(rod, a.dt, min(a.duration, 0.1)):
            print(line)
        res = rtf(rod, a.dt, a.duration, a.repeats)
        mj = np.median(res["mujoco mj_step(nstep)"])
        for name, v in res.items():
            med = np.median(v)
            print(f"    {name:24s} RTF {med:8.2f} (min {min(v):.2f}, max {max(v):.2f})  "
                  f"{a.dt / med * 1e6:7.2f} us/step  x{med / mj:.2f} MuJoCo")
    t40, t640 = solve_time(40), solve_time(640, repeats=20)
    print(f"O(N) factor + solve: t(40) = {t40 * 1e6:.1f} us, t(640) = {t640 * 1e6:.1f} us, ratio {t640 / t40:.1f} (linear: 16)")


if __name__ == "__main__":
    main()
