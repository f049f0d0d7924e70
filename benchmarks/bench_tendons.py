"""Cost of the tendon kernels: the bounded allocation per tick, the spacer-disk loads and path lengths.

    python benchmarks/bench_tendons.py [--repeats 7] [--clock cpu]

Bounded allocation (rodrun.kernels.tendons.bounded_allocation), m = 2, 3, 6 inputs, output size 2
(3 for m = 6), half the cases with active bounds: per call inside compiled code (a compiled loop of
calls, so no Python call overhead), beside scipy.optimize.lsq_linear (bvls) on the same stacked
problems from Python and the unbounded damped pseudo-inverse of eq. (13) (rodrun.control) from
Python. Loads and lengths (planar_loads, planar_lengths) of 2 straight tendons for N = 20 and 160,
per call inside compiled code. Prints median and min-max over the repeats.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def _clock(kind: str):
    return time.process_time if kind == "cpu" else time.perf_counter


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall")
    ap.add_argument("--cases", type=int, default=2000, help="random allocation problems per size")
    args = ap.parse_args()
    clock = _clock(args.clock)

    from numba import njit
    from scipy.optimize import lsq_linear

    from rodrun.kernels import tendons as tk
    from rodrun.control import damped_pseudo_inverse

    @njit(cache=False)
    def alloc_loop(Js, As, U0, LO, HI, beta, u, state, work, free):
        total = 0
        for c in range(Js.shape[0]):
            total += tk.bounded_allocation(Js[c], As[c], U0[c], LO[c], HI[c], beta, u, state, work, free)
        return total

    @njit(cache=False)
    def loads_loop(n, theta, consts, off, first, last, T, f, mom, ln, jac):
        for _ in range(n):
            tk.planar_loads(theta, consts, off, first, last, T, f, mom)
            tk.planar_lengths(theta, consts, off, first, last, ln, jac)

    def stats(xs):
        xs = np.sort(np.asarray(xs))
        return f"{np.median(xs):8.3f} us  ({xs[0]:.3f}-{xs[-1]:.3f})"

    print(f"load average {os.getloadavg()[0]:.1f}; clock {args.clock}; {args.repeats} repeats")
    rng = np.random.default_rng(0)
    print("bounded allocation, per call")
    for m in (2, 3, 6):
        my = 3 if m == 6 else 2
        C = args.cases
        Js = rng.normal(size=(C, my, m))
        As = rng.normal(size=(C, my)) * 20
        LO = rng.uniform(0, 1, (C, m))
        HI = LO + rng.uniform(0.5, 10, (C, m))
        U0 = LO.copy()
        u, state = np.empty(m), np.empty(m, np.int8)
        work, free = np.empty(tk.alloc_work_size(m)), np.empty(m, np.int64)
        its = alloc_loop(Js, As, U0, LO, HI, 0.1, u, state, work, free)  # compile and count iterations
        t_c, t_s, t_p = [], [], []
        for _ in range(args.repeats):
            t0 = clock()
            alloc_loop(Js, As, U0, LO, HI, 0.1, u, state, work, free)
            t_c.append((clock() - t0) / C * 1e6)
            n_s = min(C, 200)
            t0 = clock()
            for c in range(n_s):
                A = np.vstack([Js[c], np.sqrt(0.1) * np.eye(m)])
                b = np.concatenate([As[c], np.sqrt(0.1) * U0[c]])
                lsq_linear(A, b, bounds=(LO[c], HI[c]), method="bvls")
            t_s.append((clock() - t0) / n_s * 1e6)
            t0 = clock()
            for c in range(n_s):
                damped_pseudo_inverse(Js[c], As[c], 0.1)
            t_p.append((clock() - t0) / n_s * 1e6)
        print(f"  m = {m}: compiled active set {stats(t_c)}   (mean {its / C:.2f} iterations)")
        print(f"         lsq_linear bvls (Python) {stats(t_s)}")
        print(f"         damped pinv eq. 13, no bounds (Python) {stats(t_p)}")

    print("spacer-disk loads + path lengths and Jacobian, 2 tendons, per call")
    for N in (20, 160):
        theta = np.pi / 2 + np.cumsum(rng.normal(0, 0.05, N))
        consts = np.array([0.275 / N, 1.0, 0.0, 0.0, np.pi / 2])
        off = np.zeros((2, N + 1))
        off[0], off[1, : N // 2 + 1] = 0.01, -0.01
        first, last = np.array([0, 0], np.int64), np.array([N, N // 2], np.int64)
        T = np.array([3.0, 1.0])
        f, mom, ln, jac = np.zeros((N, 2)), np.zeros(N), np.empty(2), np.empty((2, N))
        n = 20000
        loads_loop(1, theta, consts, off, first, last, T, f, mom, ln, jac)
        ts = []
        for _ in range(args.repeats):
            t0 = clock()
            loads_loop(n, theta, consts, off, first, last, T, f, mom, ln, jac)
            ts.append((clock() - t0) / n * 1e6)
        print(f"  N = {N}: {stats(ts)}")


if __name__ == "__main__":
    main()
