"""The spatial rod's kernel set of the rod-kernel contract: cost per call inside compiled code.

    python benchmarks/bench_spatial_kernels.py [--sizes 20 40] [--m 4] [--repeats 7] [--calls 20000] [--clock cpu]

Per call of the dispatch functions of rodrun.kernels.rods on a SpatialRodK record (a bent, twisted,
moving state; dt = 1e-4; the paper's rod in 3D with m = 4 follower moments, both bending axes at
the tip and mid links): rod_step (ros2) in each mode (0: geometry + factor + solves, 1: geometry
cached, 2: the step's factor reused: the observer step after the consistent linearization's free
step), rod_step (euler, mode 0), rod_output_map (consistent ros2, consistent euler, instantaneous),
and the closed loop's model-side work per tick (free step + consistent map + observer step) beside
one plant step. Each figure is a compiled loop of --calls calls from the same inputs, divided by
the calls; median and min-max over --repeats. Baseline in the same run: the planar kernel set
(PlanarRod, same N and m) through the same dispatch functions.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numba  # noqa: E402
import numpy as np  # noqa: E402

from rodrun.integrate import _GAMMA  # noqa: E402
from rodrun.kernels import uncompiled  # noqa: E402
from rodrun.kernels.rods import rod_factor, rod_output_map, rod_step, rod_work_size  # noqa: E402
from rodrun.kernels.spatial import spatial_record  # noqa: E402
from rodrun.model import RodParams  # noqa: E402
from rodrun.spatial import model as sm  # noqa: E402
from rodrun.spatial.model import SpatialRod  # noqa: E402


@numba.njit
def loop_step(rod, n, method, mode, fac, q, v, h, c, u, f, q1, v1, work, fac2):
    info = 0
    for _ in range(n):
        info |= rod_step(rod, method, fac, mode, q, v, h, c, u, f, q1, v1, work, fac2)
    return info


@numba.njit
def loop_map(rod, n, method, consistent, fac, q, v, q1, v1, h, c, node, ydd0, J, work):
    info = 0
    for _ in range(n):
        info |= rod_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, False, ydd0, J, work)
    return info


@numba.njit
def loop_tick(rod, n, fac, q, v, h, c, no_u, no_f, u, f, q1, v1, node, ydd0, J, work, fac2):
    """The model's side of a consistent closed-loop tick: free step, output map, observer step (mode 2)."""
    info = 0
    for _ in range(n):
        info |= rod_step(rod, 0, fac, 0, q, v, h, c, no_u, no_f, q1, v1, work, fac2)
        info |= rod_output_map(rod, 0, True, fac, q, v, q1, v1, h, c, node, False, ydd0, J, work)
        info |= rod_step(rod, 0, fac, 2, q, v, h, c, u, f, q1, v1, work, fac2)
    return info


def _cases(kind: str, N: int, m: int, dt: float):
    """(record, state q, v, loads f, inputs u, empty loads) of one kind."""
    rng = np.random.default_rng(1)
    if kind == "spatial":
        acts = tuple((lk, ax) for lk in (N, (N + 1) // 2) for ax in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)))[:m]
        rod = SpatialRod.isotropic(N=N, rhoI=2e-5, actuators=acts, gravity=(0.0, -9.81, 0.0))
        q, _ = sm.arc_state(rod, (1.0, 0.3, 0.0), 0.6)
        om = rng.normal(0.0, 1.0, (N, 3))
        rec = spatial_record(rod)
        f = np.zeros((N, 6))
        f[:, :3] = rng.normal(0.0, 0.01, (N, 3))
        return rec, q.ravel().copy(), om.ravel().copy(), f, np.empty((0, 6))
    links = tuple(sorted({N, (N + 1) // 2, max(1, N // 4), max(1, (3 * N) // 4)}))[:m]
    rod = RodParams(N=N, actuators=links, rhoI=2e-5)
    th = rod.base[2] + 0.6 * np.arange(N) / N
    rec = rod.structure.pack
    return rec, th, rng.normal(0.0, 1.0, N), rng.normal(0.0, 0.01, (N, 2)), np.empty((0, 2))


def _time(fn, repeats: int, clock) -> tuple[float, float, float]:
    ts = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        ts.append(clock() - t0)
    return float(np.median(ts)), float(min(ts)), float(max(ts))


def bench(kind: str, N: int, m: int, calls: int, repeats: int, clock, dt: float = 1e-4) -> dict:
    rec, q, v, f, no_f = _cases(kind, N, m, dt)
    m = rec.Bu.shape[1] if kind == "planar" else rec.act.shape[0]
    fac, fac2 = rod_factor(rec), rod_factor(rec)
    work = np.empty(uncompiled(rod_work_size)(rec, m))
    q1, v1 = np.empty_like(q), np.empty_like(v)
    u, no_u = np.full(m, 0.01), np.empty(0)
    ydd0, J = np.empty(3 if kind == "spatial" else 2), np.empty((3 if kind == "spatial" else 2, m))
    c = _GAMMA * dt
    node = N
    out = {}

    def step(method, mode):
        def run():
            if mode == 2:  # the factor of this state and h in fac
                loop_step(rec, 1, method, 0, fac, q, v, dt, c, no_u, no_f, q1, v1, work, fac2)
            assert loop_step(rec, calls, method, mode, fac, q, v, dt, c, u, f, q1, v1, work, fac2) == 0
        return run

    def omap(method, consistent):
        def run():
            loop_step(rec, 1, method, 0, fac, q, v, dt, c, no_u, no_f, q1, v1, work, fac2)
            assert loop_map(rec, calls, method, consistent, fac, q, v, q1, v1, dt, c, node, ydd0, J, work) == 0
        return run

    def tick():
        assert loop_tick(rec, calls, fac, q, v, dt, c, no_u, no_f, u, f, q1, v1, node, ydd0, J, work, fac2) == 0

    # (mode 1 after mode 0: the steps leave the geometry of q in fac)
    cases = {"ros2 step, mode 0": step(0, 0), "ros2 step, mode 1": step(0, 1),
             "ros2 step, mode 2": step(0, 2), "euler step, mode 0": step(1, 0),
             "output map, consistent ros2": omap(0, True), "output map, consistent euler": omap(1, True),
             "output map, instantaneous": omap(0, False), "model tick (free step + map + observer step)": tick}
    for name, fn in cases.items():
        fn()  # compile / warm
        med, lo, hi = _time(fn, repeats, clock)
        out[name] = (1e6 * med / calls, 1e6 * lo / calls, 1e6 * hi / calls)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[20, 40])
    ap.add_argument("--m", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--clock", choices=["wall", "cpu"], default="wall")
    a = ap.parse_args()
    clock = time.perf_counter if a.clock == "wall" else time.process_time
    print(f"load average {os.getloadavg()[0]:.2f}; clock {a.clock}; us per call, median [min-max] of {a.repeats}")
    for N in a.sizes:
        res = {kind: bench(kind, N, a.m, a.calls, a.repeats, clock) for kind in ("spatial", "planar")}
        print(f"\nN = {N}, m = {a.m}          spatial               planar (baseline)")
        for name, (med, lo, hi) in res["spatial"].items():
            p = res["planar"][name]
            print(f"  {name:46s} {med:7.2f} [{lo:.2f}-{hi:.2f}]   {p[0]:6.2f} [{p[1]:.2f}-{p[2]:.2f}]")


if __name__ == "__main__":
    main()
