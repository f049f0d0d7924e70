"""Time one KKT solve of eq. (11): rodrun's O(N) recursion vs LAPACK's band LU and scipy's spsolve.

    python benchmarks/bench_kkt.py [--sizes 20 40 160 640 2560 10000] [--repeats 9] [--clock wall|cpu]

For each N it prints the time per call (median [min-max] over --repeats rounds;
each round times every method once, so a load change hits all alike) of

  O(N) compiled  rodrun.kernels.accelerations called from a numba loop: right-hand side,
                 factorization and solve of eq. (11) inside compiled code (no Python per call)
  O(N) Python    rodrun.model.accelerations, one call from Python (argument shaping, the
                 kernel call, the result's views)
  O(N) m+1 RHS   KKTFactor(rod, theta, implicit=1e-4) + solve of the m + 1 right-hand sides
                 of the output map (eq. 12), from Python
  LAPACK band    scipy.linalg.lapack dgbtrf + dgbtrs (partial pivoting, kl = ku = 5) on the
                 same matrix in band storage (built once; the copy dgbtrf overwrites is
                 subtracted): the factorization and solve alone, the old path's algorithm
  spsolve        scipy.sparse.linalg.spsolve on the same matrix in CSC (built once): solve alone

The matrix for the baselines is assembled here from the paper's blocks (eqs. 9-11,
interleaved as rodrun.model orders the unknowns), independently of rodrun's kernels;
"rel.diff" is the max-norm relative difference of rodrun's solution to spsolve's.
Targets (issue 11): O(N) compiled <= 2 us at N = 20 and <= 4 us at N = 40; O(N) Python
<= 6 us at N = 40. BLAS runs single-threaded unless OPENBLAS_NUM_THREADS is set.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from numba import njit  # noqa: E402
from scipy.linalg import lapack  # noqa: E402
from scipy.sparse.linalg import spsolve  # noqa: E402

from rodrun import kernels  # noqa: E402
from rodrun.model import KKTFactor, RodParams, accelerations, kkt_rhs  # noqa: E402

CLOCK = time.perf_counter  # --clock cpu switches to time.process_time
KL = KU = 5


@njit(cache=True)
def compiled_loop(n, theta, theta_dot, consts, node_mass, grav, act, u, f_ext, l_ext):
    """n acceleration solves inside compiled code; returns the last solution."""
    z = kernels.accelerations(theta, theta_dot, consts, node_mass, grav, act, u, f_ext, l_ext)
    for _ in range(n - 1):
        z = kernels.accelerations(theta, theta_dot, consts, node_mass, grav, act, u, f_ext, l_ext)
    return z


def kkt_csc(rod: RodParams, theta: np.ndarray, w: float = 0.0) -> sp.csc_matrix:
    """KKT matrix of eq. (11) (+ w Kt on theta-theta), interleaved [lambda_i, p_i, theta_i], from COO triplets."""
    N, h = rod.N, rod.h
    rows, cols, vals = [], [], []

    def sym(r, c, v):
        rows.extend([r, c]), cols.extend([c, r]), vals.extend([v, v])

    for j in range(N):
        lx, ly, px, py, th = 5 * j + np.arange(5)
        sym(lx, px, -1.0), sym(ly, py, -1.0)  # d phi_i / d p_i
        if j > 0:
            sym(lx, px - 5, 1.0), sym(ly, py - 5, 1.0)  # d phi_i / d p_{i-1}
        sym(lx, th, -h * np.sin(theta[j])), sym(ly, th, h * np.cos(theta[j]))
        rows.extend([px, py]), cols.extend([px, py]), vals.extend([rod.node_mass[j]] * 2)
        rows.append(th), cols.append(th), vals.append(rod.J + w * (1.0 if j == N - 1 else 2.0))
        if j < N - 1 and w != 0.0:
            sym(th, th + 5, -w)
    return sp.csc_matrix(sp.coo_matrix((vals, (rows, cols)), shape=(5 * N, 5 * N)))


def to_band(A: sp.csc_matrix) -> np.ndarray:
    """LAPACK dgbtrf band storage (row KL + KU + r - c holds A[r, c]), Fortran order."""
    n = A.shape[0]
    ab = np.zeros((2 * KL + KU + 1, n), order="F")
    coo = A.tocoo()
    ab[KL + KU + coo.row - coo.col, coo.col] = coo.data
    return ab


def state(rod: RodParams, rng):
    theta = rod.base[2] + np.cumsum(rng.normal(0.0, 1.5 / np.sqrt(rod.N), rod.N))
    return theta, rng.normal(0.0, 3.0, rod.N), np.array([0.02, -0.03])


def per_call(fn, n: int) -> float:
    t0 = CLOCK()
    fn(n)
    return (CLOCK() - t0) / n


def batch(fn) -> int:
    fn(1)
    n = 1
    while n < 1 << 16:
        t0 = CLOCK()
        fn(n)
        if CLOCK() - t0 >= 0.02:
            break
        n *= 2
    return n


def bench_size(N: int, repeats: int, rng) -> dict:
    rod = RodParams(N=N, actuators=(N, max(N // 2, 1)))
    st = rod.structure
    theta, theta_dot, u = state(rod, rng)
    A = kkt_csc(rod, theta)
    rhs = kkt_rhs(rod, theta, theta_dot, u)
    ab = to_band(A)
    lu, piv, info = lapack.dgbtrf(ab.copy(order="F"), KL, KU)
    assert info == 0
    rhs_m = np.zeros((5 * N, 1 + rod.m))
    rhs_m[:, 0] = rhs
    rhs_m[st.th, 1:] = st.B
    args = (theta, theta_dot, st.consts, st.node_mass, st.gravity_force, st.B, u, kernels.EMPTY2, kernels.EMPTY1)

    def loop(fn):
        def run(n):
            for _ in range(n):
                fn()
        return run

    fns = {
        "O(N) compiled": lambda n: compiled_loop(n, *args),
        "O(N) Python": loop(lambda: accelerations(rod, theta, theta_dot, u)),
        "O(N) m+1 RHS": loop(lambda: KKTFactor(rod, theta, implicit=1e-4).solve(rhs_m)),
        "LAPACK band": loop(lambda: lapack.dgbtrs(lapack.dgbtrf(ab.copy(order="F"), KL, KU, overwrite_ab=1)[0],
                                                  KL, KU, rhs, piv)),
        "copy": loop(lambda: ab.copy(order="F")),
        "spsolve": loop(lambda: spsolve(A, rhs)) if N <= 2560 else None,
    }
    fns = {k: v for k, v in fns.items() if v is not None}
    sizes = {k: batch(fn) for k, fn in fns.items()}
    samples = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            samples[k].append(per_call(fn, sizes[k]))
    copy = np.median(samples.pop("copy"))
    samples["LAPACK band"] = [max(t - copy, 0.0) for t in samples["LAPACK band"]]
    z = compiled_loop(1, *args)
    ref = spsolve(A, rhs) if N <= 2560 else lapack.dgbtrs(lu, KL, KU, rhs, piv)[0]
    return {"N": N, "samples": samples, "agree": float(np.abs(z - ref).max() / np.abs(ref).max())}


def fmt(s: list[float]) -> str:
    us = np.array(s) * 1e6
    return f"{np.median(us):9.2f} [{us.min():8.2f}-{us.max():8.2f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[20, 40, 160, 640, 2560, 10000])
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                        help="cpu: process CPU time, robust on a shared machine")
    args = parser.parse_args()
    global CLOCK
    CLOCK = time.perf_counter if args.clock == "wall" else time.process_time
    rng = np.random.default_rng(args.seed)
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; clock={args.clock}; {args.repeats} rounds")
    rows = [bench_size(N, args.repeats, rng) for N in args.sizes]
    names = list(rows[0]["samples"])
    print("time per call (us): median [min-max]")
    for r in rows:
        base = np.median(r["samples"]["O(N) compiled"])
        print(f"N = {r['N']} (rel.diff to the baseline solve {r['agree']:.1e})")
        for k in names:
            if k in r["samples"]:
                ratio = np.median(r["samples"][k]) / base
                print(f"  {k:14s} {fmt(r['samples'][k])}   {ratio:6.1f}x the compiled O(N) solve")


if __name__ == "__main__":
    main()
