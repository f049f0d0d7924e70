"""Plant-only speed against MuJoCo on the exactly equivalent hinge chain, side by side in one run.

    pip install mujoco          # benchmark-only dependency, not one of rodrun's
    python benchmarks/bench_peers.py [--sizes 20 40] [--duration 0.5] [--repeats 7] [--dt 1e-4] [--clock wall|cpu]

The MuJoCo model is the discrete rod of eqs. (7)-(10) as a planar serial chain:
body j hangs from a hinge (axis z) at node j-1, its joint angle is the relative
angle theta_j - theta_{j-1}, joint stiffness EI/h and damping BI/h (the rod's
k and b: 0.5 k sum (theta_j - theta_{j-1})^2 and the same dissipation), a
point mass h rhoA at node j (h rhoA / 2 at the tip) and the link's rotary
inertia h rhoI about z (rhoI = 0 in the paper's rod: MuJoCo needs a positive
inertia, so it gets 1e-12 kg m^2, 6 orders below the smallest m h^2), base
pose and gravity as the rod's. The actuator moments u on links 20 and 10 act
on every joint inboard of their link (the generalized force of a moment on
the absolute angle theta_a = sum_{j <= a} q_j).

Printed, per N:
- trajectory check: max tip distance over the run between rodrun (ros2, euler)
  and MuJoCo implicitfast from the same bent start under constant torques,
  and, with --reference, each against rodrun's adaptive Radau (rtol 1e-10);
- real-time factor (simulated / wall time; with --clock cpu, per process CPU
  second, robust on a shared machine), median and min-max over --repeats runs of
  --duration s, for: rodrun ``integrate_fixed`` (the plant-only library path,
  whole loop compiled) with ros2 (the default) and euler; rodrun stepped from
  Python (``integ.begin(...).advance(u)`` per step, the per-step path);
  MuJoCo ``mj_step`` called once per step from Python, and MuJoCo
  ``mj_step(m, d, nstep=S)`` (MuJoCo's own loop in C, its fastest path).
The runs alternate (rodrun, MuJoCo, rodrun, ...) so load changes hit both.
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
    raise SystemExit("bench_peers needs MuJoCo: pip install mujoco") from None

from rodrun.integrate import get_integrator, integrate_fixed, reference_solution  # noqa: E402
from rodrun.model import RodParams, node_positions  # noqa: E402

MUJOCO_MIN_INERTIA = 1e-12  # kg m^2, stands in for rhoI = 0


def mujoco_chain(rod: RodParams, dt: float) -> "mujoco.MjModel":
    """MJCF of the rod as a hinge chain (module docstring)."""
    f = lambda x: repr(float(x))  # noqa: E731 (exact decimal of a float64)
    h, k, b = f(rod.h), f(rod.k), f(rod.b)
    x0, y0, th0 = (f(v) for v in rod.base)
    izz = f(max(rod.J, MUJOCO_MIN_INERTIA))
    gx, gy = (f(v) for v in rod.gravity)
    body = ""
    for j in range(rod.N, 0, -1):  # innermost last: build the nesting from the tip
        mass = f(rod.node_mass[j - 1])
        pos = "0 0 0" if j == 1 else f"{h} 0 0"
        body = (
            f'<body name="link{j}" pos="{pos}">'
            f'<joint name="q{j}" type="hinge" axis="0 0 1" stiffness="{k}" damping="{b}"/>'
            f'<inertial pos="{h} 0 0" mass="{mass}" diaginertia="{izz} {izz} {izz}"/>'
            f"{body}</body>"
        )
    xml = (
        '<mujoco model="rod"><compiler angle="radian"/>'
        f'<option timestep="{f(dt)}" integrator="implicitfast" gravity="{gx} {gy} 0">'
        '<flag contact="disable"/></option>'
        f'<worldbody><body name="base" pos="{x0} {y0} 0" euler="0 0 {th0}">{body}</body></worldbody>'
        "</mujoco>"
    )
    return mujoco.MjModel.from_xml_string(xml)


def mujoco_state(rod: RodParams, model, theta, u):
    """MjData at absolute link angles theta (at rest), the moments u applied as joint forces."""
    data = mujoco.MjData(model)
    data.qpos[:] = np.diff(np.concatenate([[rod.base[2]], theta]))
    data.qvel[:] = 0.0
    for col, link in enumerate(rod.actuators):
        data.qfrc_applied[:link] += u[col]
    mujoco.mj_forward(model, data)
    return data


def mujoco_tip(data) -> np.ndarray:
    return data.xipos[-1, :2].copy()  # the tip body's mass sits at node N


def bent(rod: RodParams, tip_angle: float = 0.5) -> np.ndarray:
    return rod.base[2] + tip_angle * np.arange(rod.N) / max(rod.N - 1, 1)


def trajectory_check(rod, dt, duration, u, reference: bool) -> list[str]:
    steps = int(round(duration / dt))
    th0 = bent(rod)
    model = mujoco_chain(rod, dt)
    data = mujoco_state(rod, model, th0, u)
    tips_mj = [mujoco_tip(data)]
    for _ in range(steps):
        mujoco.mj_step(model, data)
        tips_mj.append(mujoco_tip(data))
    tips_mj = np.array(tips_mj)
    tips = {}
    for name in ("ros2", "euler"):
        _, theta, _ = integrate_fixed(get_integrator(name), rod, th0, np.zeros(rod.N), dt, duration, u=u)
        tips[name] = np.array([node_positions(rod, th)[-1] for th in theta])
    swing = np.abs(tips["ros2"] - tips["ros2"][0]).max()
    lines = [f"  tip moves up to {swing * 1e3:.2f} mm over {duration:g} s; max tip distance:"]
    for name, tip in tips.items():
        lines.append(f"    rodrun {name:5s} vs MuJoCo implicitfast: {np.linalg.norm(tip - tips_mj, axis=1).max():.3e} m")
    if reference:
        every = max(1, steps // 50)
        idx = np.arange(0, steps + 1, every)
        theta_ref, _ = reference_solution(rod, th0, np.zeros(rod.N), idx * dt, u)
        tip_ref = np.array([node_positions(rod, th)[-1] for th in theta_ref])
        for name, tip in list(tips.items()) + [("mujoco", tips_mj)]:
            err = np.linalg.norm(tip[idx] - tip_ref, axis=1).max()
            lines.append(f"    {name:12s} vs Radau reference (rtol 1e-10): {err:.3e} m")
    return lines


CLOCK = time.perf_counter  # --clock cpu: time.process_time


def rtf_samples(rod, dt, duration, u, repeats):
    steps = int(round(duration / dt))
    th0, w0 = bent(rod), np.zeros(rod.N)
    model = mujoco_chain(rod, dt)
    ros2, euler = get_integrator("ros2"), get_integrator("euler")

    def rodrun_fixed(integ):
        integrate_fixed(integ, rod, th0, w0, dt, duration, u=u)

    def rodrun_python(integ):
        th, w = th0, w0
        for _ in range(steps):
            th, w = integ.begin(rod, th, w, dt).advance(u)

    def mj_python():
        data = mujoco_state(rod, model, th0, u)
        step = mujoco.mj_step
        for _ in range(steps):
            step(model, data)

    def mj_nstep():
        data = mujoco_state(rod, model, th0, u)
        mujoco.mj_step(model, data, nstep=steps)

    cases = {
        "rodrun integrate_fixed ros2 (default)": lambda: rodrun_fixed(ros2),
        "rodrun integrate_fixed euler": lambda: rodrun_fixed(euler),
        "rodrun per-step Python ros2": lambda: rodrun_python(ros2),
        "rodrun per-step Python euler": lambda: rodrun_python(euler),
        "MuJoCo implicitfast, mj_step per step from Python": mj_python,
        "MuJoCo implicitfast, mj_step(nstep) (C loop)": mj_nstep,
    }
    for fn in cases.values():  # warm-up: compile, caches
        fn()
    samples = {name: [] for name in cases}
    for _ in range(repeats):
        for name, fn in cases.items():
            t0 = CLOCK()
            fn()
            samples[name].append(duration / (CLOCK() - t0))
    return samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[20, 40])
    parser.add_argument("--duration", type=float, default=0.5, help="simulated seconds per timed run")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--dt", type=float, default=1e-4)
    parser.add_argument("--check-duration", type=float, default=0.2)
    parser.add_argument("--reference", action="store_true", help="also compare the tips with adaptive Radau")
    parser.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                        help="cpu: simulated time per process CPU second (robust on a shared machine)")
    args = parser.parse_args()
    global CLOCK
    CLOCK = time.perf_counter if args.clock == "wall" else time.process_time
    load = os.getloadavg()
    print(f"MuJoCo {mujoco.__version__}, dt = {args.dt:g} s, {args.repeats} repeats of {args.duration:g} s,"
          f" clock={args.clock}, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    for N in args.sizes:
        rod = RodParams(N=N, actuators=(N, max(N // 2, 1)))
        u = np.array([0.02, -0.03])
        print(f"\nN = {N} (paper rod, actuators on links {rod.actuators}, u = {u.tolist()} N m held, bent start)")
        for line in trajectory_check(rod, args.dt, args.check_duration, u, args.reference):
            print(line)
        samples = rtf_samples(rod, args.dt, args.duration, u, args.repeats)
        ref = np.median(samples["MuJoCo implicitfast, mj_step per step from Python"])
        ref_c = np.median(samples["MuJoCo implicitfast, mj_step(nstep) (C loop)"])
        print(f"  {'real-time factor':52s} {'median':>8s} {'min':>8s} {'max':>8s} {'/MJ py':>7s} {'/MJ C':>7s}")
        for name, s in samples.items():
            med = np.median(s)
            print(f"  {name:52s} {med:8.2f} {min(s):8.2f} {max(s):8.2f} {med / ref:6.2f}x {med / ref_c:6.2f}x")


if __name__ == "__main__":
    main()
