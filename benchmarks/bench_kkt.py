"""Time one forward-dynamics solve of eq. (11): banded LAPACK vs scipy's sparse spsolve.

    python benchmarks/bench_kkt.py [--sizes 20 40 160 640 2560] [--repeats 9] [--clock wall|cpu] [--profile]

For each N it prints the median time per call (wall clock, or process CPU time
with --clock cpu) of

  banded       rodrun.model.accelerations (rhs + assembly + dgbtrf + dgbtrs + unpack)
  spsolve      scipy.sparse.linalg.spsolve on the same KKT matrix, already in CSC
               (converted once, outside the timing): the solve alone
  coo+spsolve  CSC assembly from COO triplets + spsolve

and the stage breakdown of the banded call (public API: kkt_rhs, KKTFactor, solve,
unpack), with LAPACK dgbtrf + dgbtrs on assemble_banded's matrix for reference. Targets (issue 2): t(2560)/t(40) <= 80
(O(N) scaling) and banded faster than spsolve at every N.
BLAS runs single-threaded unless OPENBLAS_NUM_THREADS is set (the KKT band is too
narrow for threads to help; on a shared machine the pool only adds contention).
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import cProfile  # noqa: E402
import pstats  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from scipy.linalg import lapack  # noqa: E402
from scipy.sparse.linalg import spsolve  # noqa: E402

from rodrun.model import (  # noqa: E402
    KL,
    KU,
    KKTFactor,
    RodParams,
    accelerations,
    assemble_banded,
    kkt_rhs,
    unpack,
)


CLOCK = time.perf_counter  # --clock cpu switches to time.process_time


def batch_size(fn, min_batch_s: float) -> int:
    """Calls per timed batch so that one batch lasts >= min_batch_s."""
    fn()  # warm caches (RodParams.structure, imports)
    n = 1
    while n < 1 << 16:
        t0 = CLOCK()
        for _ in range(n):
            fn()
        if CLOCK() - t0 >= min_batch_s:
            break
        n *= 2
    return n


def median_times(fns: dict, repeats: int, min_batch_s: float = 0.02) -> dict[str, float]:
    """Median per-call wall time (s) of each function over `repeats` rounds.

    Each round times one batch of every function in turn, so a change in the
    machine's load hits all of them alike and their ratios stay meaningful.
    """
    sizes = {name: batch_size(fn, min_batch_s) for name, fn in fns.items()}
    samples = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            n = sizes[name]
            t0 = CLOCK()
            for _ in range(n):
                fn()
            samples[name].append((CLOCK() - t0) / n)
    return {name: float(np.median(v)) for name, v in samples.items()}


def band_to_coo(ab: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, values) of the nonzeros of a LAPACK gbtrf band (row KL+KU+i-j holds A[i, j])."""
    r, j = np.nonzero(ab)
    return r - KL - KU + j, j, ab[r, j]


def state(rod: RodParams, rng: np.random.Generator):
    N = rod.N
    theta = rod.base[2] + np.cumsum(rng.normal(0.0, 1.5 / np.sqrt(N), N))
    theta_dot = rng.normal(0.0, 3.0, N)
    u = rng.normal(0.0, 0.05, rod.m)
    return theta, theta_dot, u


def bench_size(N: int, repeats: int, rng: np.random.Generator) -> dict[str, float]:
    rod = RodParams(N=N, actuators=(N, (N + 1) // 2))
    theta, theta_dot, u = state(rod, rng)
    n = 5 * N
    rhs = kkt_rhs(rod, theta, theta_dot, u)
    ab = assemble_banded(rod, theta)
    rows, cols, vals = band_to_coo(ab)
    K = sp.csc_matrix((vals, (rows, cols)), shape=(n, n))

    # agreement first: the timings compare the same answer
    z_banded = np.empty(n)
    acc = accelerations(rod, theta, theta_dot, u)
    st = rod.structure
    z_banded[st.th], z_banded[st.p], z_banded[st.lam] = acc.theta_ddot, acc.p_ddot, acc.lam
    z_sparse = spsolve(K, rhs)
    agree = float(np.linalg.norm(z_sparse - z_banded) / np.linalg.norm(z_banded))

    lu, piv, _ = lapack.dgbtrf(assemble_banded(rod, theta), KL, KU)
    factor = KKTFactor(rod, theta)
    z = factor.solve(rhs)
    times = median_times(
        {
            "banded": lambda: accelerations(rod, theta, theta_dot, u),
            "spsolve": lambda: spsolve(K, rhs),
            "coo+spsolve": lambda: spsolve(sp.coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsc(), rhs),
            # stages of accelerations(), through the public API
            "rhs": lambda: kkt_rhs(rod, theta, theta_dot, u),
            "factor": lambda: KKTFactor(rod, theta),
            "solve": lambda: factor.solve(rhs),
            "unpack": lambda: unpack(rod, z),
            # reference: LAPACK on assemble_banded's matrix (dgbtrf overwrites its input: copy subtracted)
            "assemble": lambda: assemble_banded(rod, theta),
            "dgbtrf+copy": lambda: lapack.dgbtrf(ab.copy(order="F"), KL, KU, overwrite_ab=1),
            "copy": lambda: ab.copy(order="F"),
            "dgbtrs": lambda: lapack.dgbtrs(lu, KL, KU, rhs, piv),
        },
        repeats,
    )
    out = {"N": N, "agree": agree, **times}
    out["lapack"] = max(times["dgbtrf+copy"] - times["copy"], 0.0) + times["dgbtrs"]
    return out


def fmt_us(t: float) -> str:
    return f"{t * 1e6:10.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[20, 40, 160, 640, 2560])
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--profile", action="store_true", help="cProfile accelerations() at the smallest N")
    parser.add_argument(
        "--clock", choices=["wall", "cpu"], default="wall", help="cpu: process CPU time, robust on a shared machine"
    )
    args = parser.parse_args()
    global CLOCK
    CLOCK = time.perf_counter if args.clock == "wall" else time.process_time
    rng = np.random.default_rng(args.seed)

    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}; clock={args.clock}")
    rows = [bench_size(N, args.repeats, rng) for N in args.sizes]

    print("\nmedian time per call (us)")
    print(f"{'N':>6} {'banded':>10} {'spsolve':>10} {'coo+spsolve':>12} {'spsolve/banded':>15} {'rel.diff':>9}")
    for r in rows:
        print(
            f"{r['N']:>6} {fmt_us(r['banded'])} {fmt_us(r['spsolve'])} {fmt_us(r['coo+spsolve']):>12}"
            f" {r['spsolve'] / r['banded']:>15.2f} {r['agree']:>9.1e}"
        )
    print("\nstages of accelerations() (us): rhs = kkt_rhs, factor = KKTFactor() (assembly + LU),")
    print("solve = KKTFactor.solve, unpack = Accelerations from z, glue = the rest (asarray, calls);")
    print("reference: assemble = assemble_banded, lapack = dgbtrf + dgbtrs on that matrix")
    stages = ("rhs", "factor", "solve", "unpack")
    print(f"{'N':>6}" + "".join(f" {s:>10}" for s in stages) + f" {'glue':>10} {'glue %':>7} {'assemble':>10} {'lapack':>10}")
    for r in rows:
        glue = r["banded"] - sum(r[s] for s in stages)
        print(
            f"{r['N']:>6}" + "".join(f" {fmt_us(r[s])}" for s in stages)
            + f" {fmt_us(glue)} {100 * glue / r['banded']:>6.0f}% {fmt_us(r['assemble'])} {fmt_us(r['lapack'])}"
        )

    by_n = {r["N"]: r for r in rows}
    if 40 in by_n and 2560 in by_n:
        ratio = by_n[2560]["banded"] / by_n[40]["banded"]
        print(f"\nt(2560)/t(40) = {ratio:.1f}  (target <= 80: {'met' if ratio <= 80 else 'NOT met'})")
    beats = all(r["banded"] < r["spsolve"] for r in rows)
    print(f"banded faster than spsolve (solve only) at every N: {'yes' if beats else 'no'}")

    if args.profile:
        N = min(args.sizes)
        rod = RodParams(N=N, actuators=(N, (N + 1) // 2))
        theta, theta_dot, u = state(rod, rng)
        accelerations(rod, theta, theta_dot, u)
        prof = cProfile.Profile()
        prof.enable()
        for _ in range(20000):
            accelerations(rod, theta, theta_dot, u)
        prof.disable()
        print(f"\ncProfile of 20000 accelerations() calls at N = {N} (tottime-sorted):")
        pstats.Stats(prof).sort_stats("tottime").print_stats(14)


if __name__ == "__main__":
    main()
