"""Accuracy and cost of the integrators on the released-from-bent free response (issue 3).

For N = 20 and N = 80 (paper rod, arc start with a 0.5 rad tip angle, at rest,
constant torques 0.02 / -0.03 N m on links N and N/2), integrate 1 s with each
method and step, and print the max tip error against adaptive Radau
(rtol 1e-10) over 1 s and the wall time
(integrate_fixed: the whole loop in compiled code).

    python benchmarks/bench_integrators.py [--N 20 80] [--T 1.0]

Target: the default method (ros2) at dt = 1e-4 is within 0.05 mm of the
reference over 1 s at N = 20.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rodrun.integrate import DEFAULT_METHOD, get_integrator, integrate_fixed, reference_solution
from rodrun.model import RodParams, node_positions


def tip_path(rod, thetas):
    return np.array([node_positions(rod, th)[-1] for th in thetas])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, nargs="+", default=[20, 80])
    ap.add_argument("--T", type=float, default=1.0)
    ap.add_argument("--dts", type=float, nargs="+", default=[1e-3, 5e-4, 2e-4, 1e-4, 5e-5])
    args = ap.parse_args()
    print(f"default method: {DEFAULT_METHOD}")
    print(f"{'N':>4} {'method':>7} {'dt (s)':>9} {'max tip err (mm)':>17} {'wall (s)':>9} {'us/step':>8}")
    for N in args.N:
        rod = RodParams(N=N, actuators=(N, N // 2))
        th0 = rod.base[2] + 0.5 * np.arange(N) / (N - 1)
        w0 = np.zeros(N)
        u = np.array([0.02, -0.03])
        t_eval = np.linspace(0.0, args.T, 201)
        t0 = time.perf_counter()
        th_ref, _ = reference_solution(rod, th0, w0, t_eval, u)
        t_ref = time.perf_counter() - t0
        tip_ref = tip_path(rod, th_ref)
        print(f"{N:>4} {'radau':>7} {'adaptive':>9} {'(reference)':>17} {t_ref:9.2f}")
        for name in ("euler", "ros2"):
            integ = get_integrator(name)
            integrate_fixed(integ, rod, th0, w0, args.dts[0], 2 * args.dts[0], u)  # warm-up: load compiled code
            for dt in args.dts:
                t0 = time.perf_counter()
                t, th, _ = integrate_fixed(integ, rod, th0, w0, dt, args.T, u)
                wall = time.perf_counter() - t0
                idx = np.round(t_eval / dt).astype(int)
                err = np.abs(tip_path(rod, th[idx]) - tip_ref).max()
                print(f"{N:>4} {name:>7} {dt:9.1e} {err * 1e3:17.3e} {wall:9.2f} {wall / len(t) * 1e6:8.1f}")


if __name__ == "__main__":
    main()
