"""Closed-loop cost and the lowest control rate that still tracks (issue 4).

    python benchmarks/bench_closed_loop.py [--rates 10000 5000 2500 2000 1000]

(1) wall time and real-time factor of the paper's 2 s circle at N = 20
    (continuous-time control, dt = 1e-4, default integrator and linearization);
(2) the circle with zero-order-hold control at each rate: tip error RMS/max
    over [0.3, 2] s against the bounds (RMS <= 0.5 mm, max <= 1 mm);
(3) the paper's instantaneous linearization vs the integrator-consistent one
    for model N = 20 and 40 (--forms), with the torque peak of each.

    python benchmarks/bench_closed_loop.py --speed [--repeats 3]

(issue 11) the compiled tick against the same tick uncompiled (engine="python") in the same run:
real-time factor of the paper circle at N = 20 without a log and with the full default
MCAP log, and at N = 80 (links 80, 40, tip sensed) with the full log; the per-tick budget;
peak RSS of `rodrun sim configs/circle.yaml` at 2 s and 60 s (ru_maxrss of the child);
start-up to the first step (a 1-tick `rodrun sim`, warm cache) and the first-ever compile
(an empty NUMBA_CACHE_DIR). Repeats report min-max.

    python benchmarks/bench_closed_loop.py --compare-with DIR [--repeats 5] [--clock cpu]

the real-time factor of the paper circle at N = 20 without a log and with the full MCAP log, for
this checkout and the one in DIR (e.g. ``git worktree add /tmp/before HEAD~3``), each round in a
fresh subprocess per checkout, alternating, so both see the same machine load.

    python benchmarks/bench_closed_loop.py --startup [--repeats 5] [--compare-with DIR]

wall time of a 1-tick ``python -m rodrun sim configs/circle.yaml`` (start-up to the first step,
plus the one tick and finishing the run directory; warm numba cache), alternating with DIR if given.

    python benchmarks/bench_closed_loop.py --spatial [--repeats 3] [--block-seconds S]

(issue 21) the spatial closed loop: ``rodrun sim configs/spatial/circle.yaml`` (N = 20, full log) and
``configs/spatial/tdcr_circle.yaml`` run in-process through ``rodrun.runner.run_sim`` (the command's
own path: run directory, MCAP log, streamed metrics): the real-time factor as the run's metrics.json
reports it (wall clock) and by the process CPU clock (all threads: the log's writer thread too), the
same without the log (``log=False``) and the bare loop (``simulate``, no sinks); then the per-tick
budget (CPU us per control tick) replayed from a recorded run's states (benchmarks/_spatial_loop.py):
plant step, model free step + output map, allocation (damped pseudo-inverse, or the bounded
allocation of the tendons with its bound count), observer step, logging (full log - no log). Baseline in
the same run: the planar paper circle (configs/circle.yaml) through the same path. The tendon robot's
budget row "allocation (bounded)" is the tendon allocation's cost per tick (issue 21, "Speed").

    python benchmarks/bench_closed_loop.py --spatial --compare-with DIR [--repeats 3]

the spatial tasks in this checkout and DIR (e.g. ``git worktree add /tmp/before <commit>``), one
subprocess per checkout and round, alternating: the bare loop's CPU us per tick and the full-log
``run_sim`` real-time factor (wall as metrics.json reports it, and by the process CPU clock).
"""

from __future__ import annotations

import argparse

import numpy as np

from rodrun.paper import paper_experiment
from rodrun.sim import simulate


def errors(res, t0=0.3):
    t = res.channels["/output"]["t"]
    e = np.linalg.norm(res.channels["/output"]["error"], axis=1)[t >= t0]
    if e.size == 0:
        return float("nan"), float("nan")
    return float(np.sqrt(np.mean(e**2))), float(e.max())


def row(label, res):
    rms, mx = errors(res)
    ok = res.end.status == "completed" and rms <= 0.5e-3 and mx <= 1e-3
    umax = float(np.abs(res.channels["/control"]["u"]).max()) if len(res.channels["/control"]["t"]) else float("nan")
    print(f"{label:<34} {res.end.status:>10} {rms * 1e3:9.3f} {mx * 1e3:9.3f} {umax:9.1f} "
          f"{res.end.wall_time:8.2f} {res.end.sim_time / res.end.wall_time:6.2f}  {'meets' if ok else 'fails'}")
    return ok


def _spread(xs) -> str:
    xs = sorted(xs)
    return f"{xs[len(xs) // 2]:.3g} (min {xs[0]:.3g}, max {xs[-1]:.3g}, n={len(xs)})"


def _timed_run(exp, log_dir=None, engine="auto"):
    import time

    from rodrun.log import McapSink

    sinks = []
    if log_dir is not None:
        sinks = [McapSink(log_dir / "run.mcap")]
    t0, c0 = time.perf_counter(), time.process_time()
    res = simulate(exp, sinks, record=False, engine=engine)
    for s in sinks:
        s.close()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0  # cpu: all threads (the log writer's too)
    assert res.end.status == "completed", res.end
    return res.end.sim_time / wall, wall, res.end.sim_time / cpu


def _child(cmd, env=None, cwd=None):
    """(wall s, peak RSS MiB) of a child process."""
    import os
    import resource
    import subprocess
    import time

    t0 = time.perf_counter()
    pid = subprocess.Popen(cmd, env={**os.environ, **(env or {})}, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL, cwd=cwd).pid
    _, status, ru = os.wait4(pid, 0)
    wall = time.perf_counter() - t0
    assert status == 0, (cmd, status)
    return wall, ru.ru_maxrss / 1024


def speed(repeats: int) -> None:
    import tempfile
    import time
    from pathlib import Path

    from rodrun import kernels
    from rodrun.integrate import Ros2, integrate_fixed
    from rodrun.spec import load_spec
    from rodrun.stepper import _GAMMA

    tmp = Path(tempfile.mkdtemp())
    circle = load_spec("configs/circle.yaml", [])
    n80 = load_spec("configs/circle.yaml", ["model.N=80"])
    short = load_spec("configs/circle.yaml", ["sim.duration=0.2"])
    simulate(load_spec("configs/circle.yaml", ["sim.duration=0.001"]), record=False)  # load the compiled code
    simulate(load_spec("configs/circle.yaml", ["sim.duration=0.001", "model.N=80"]), record=False)
    res = {k: [] for k in ("nolog", "log", "n80", "python")}
    for r in range(repeats):
        res["nolog"].append(_timed_run(circle))
        res["log"].append(_timed_run(circle, tmp / f"log{r}"))
        res["n80"].append(_timed_run(n80, tmp / f"n80_{r}"))
        res["python"].append(_timed_run(short, engine="python"))
    print("closed loop, paper circle (control every 1e-4 s step, consistent, ros2, observer);")
    print("real-time factor by the wall clock and by the process CPU clock (all threads)")
    for key, label, target in (("nolog", "N=20 compiled, no log    ", ">= 10"), ("log", "N=20 compiled, full MCAP ", ">= 5"),
                               ("n80", "N=80 compiled, full MCAP ", ">= 1"),
                               ("python", "N=20 uncompiled (python) ", "same functions, 0.2 s")):
        print(f"  {label} wall {_spread([x[0] for x in res[key]])}  cpu {_spread([x[2] for x in res[key]])}"
              f"  ({target})")
    res = {k: [x[0] for x in v] for k, v in res.items()}
    # per-tick budget (N = 20), us per control tick
    ticks = circle.resolved.n_ticks
    wall_loop = 2.0 / max(res["nolog"])
    wall_log = 2.0 / max(res["log"])
    plant = circle.resolved.plant
    th0 = np.array(circle.resolved.plant_theta0)
    t0 = time.perf_counter()
    integrate_fixed(Ros2(), plant, th0, np.zeros(plant.N), 1e-4, 2.0, u=np.zeros(plant.m))
    wall_plant = time.perf_counter() - t0
    model = circle.resolved.model
    st = model.structure
    N = model.N
    th, w = np.array(circle.resolved.observer_theta0), np.full(N, 0.1)
    fac, work = np.empty((N, kernels.NF)), np.empty(kernels.ROS2_WORK * N)
    th1, w1, ydd0, J = np.empty(N), np.empty(N), np.empty(2), np.empty((2, 2))
    dt, c = 1e-4, _GAMMA * 1e-4
    e1, e2 = np.empty(0), np.empty((0, 2))

    def per_call(fn, n=20000):
        fn()
        t = time.perf_counter()
        for _ in range(n):
            fn()
        return (time.perf_counter() - t) / n * 1e6

    step = per_call(lambda: kernels.ros2_advance(fac, False, st.consts, st.node_mass, st.gravity_force, st.B,
                                                  th, w, dt, c, e1, e2, e1, th1, w1, work))
    sens = per_call(lambda: kernels.ros2_output_sensitivity(fac, st.consts, st.node_mass, st.B, th, w, th1, w1,
                                                            dt, c, N, False, ydd0, J))
    noop = per_call(lambda: kernels.node_positions(th, st.consts, 0.0, 0.0, np.empty((N + 1, 2))))
    print("per-tick budget, N = 20 (us per control tick; kernels timed from Python minus a trivial kernel call)")
    print(f"  whole loop (no log)             {wall_loop / ticks * 1e6:7.2f}")
    print(f"  plant (integrate_fixed, ros2)   {wall_plant / ticks * 1e6:7.2f}")
    print(f"  linearization: free model step  {step - noop:7.2f}  + output sensitivity {sens - noop:.2f}")
    print(f"  observer step (shares the factor, ~ one step)  ~{step - noop:.2f}")
    rest = wall_loop / ticks * 1e6 - wall_plant / ticks * 1e6 - 2 * (step - noop) - (sens - noop)
    print(f"  outer loop, sensing, pinv, recording rows (rest)  {rest:7.2f}")
    print(f"  logging (full MCAP log)         {(wall_log - wall_loop) / ticks * 1e6:7.2f}")
    # memory and start-up of the command
    rss = {}
    for dur in (2, 60):
        wall, peak = _child(["rodrun", "sim", "configs/circle.yaml", "-q", "--set", f"sim.duration={dur}",
                             "--out", str(tmp / f"rss{dur}")])
        rss[dur] = peak
        print(f"rodrun sim circle {dur:>2} s: peak RSS {peak:7.1f} MiB (ru_maxrss of the child), wall {wall:.1f} s")
    print(f"  ratio 60 s / 2 s = {rss[60] / rss[2]:.3f}   (target <= 1.25)")
    warm = [_child(["rodrun", "sim", "configs/circle.yaml", "-q", "--set", "sim.duration=1.0e-4",
                    "--out", str(tmp / f"start{r}")])[0] for r in range(repeats)]
    print(f"start-up to the first step (1-tick rodrun sim, warm cache): {_spread(warm)} s   (target <= 1.5)")
    cold = _child(["rodrun", "sim", "configs/circle.yaml", "-q", "--set", "sim.duration=0.05",
                   "--out", str(tmp / "cold")],
                  env={"NUMBA_CACHE_DIR": str(tmp / "empty_cache"), "XDG_CACHE_HOME": str(tmp / "empty_xdg")})[0]
    print(f"first run (`rodrun sim configs/circle.yaml --set sim.duration=0.05`, empty NUMBA_CACHE_DIR and "
          f"XDG_CACHE_HOME): {cold:.1f} s   (target <= 10)")
    # what `rodrun sim` itself reports (its metrics.json) beside the benchmark's full-log figure
    sims = []
    for r in range(repeats):
        _child(["rodrun", "sim", "configs/circle.yaml", "-q", "--out", str(tmp / f"sim{r}")])
        import json

        sims.append(json.loads((tmp / f"sim{r}" / "metrics.json").read_text())["realtime_factor"])
    print(f"`rodrun sim configs/circle.yaml` realtime_factor (its metrics.json): {_spread(sims)}   "
          f"(target: within 10 % of the full-log figure above)")


SPATIAL_CONFIGS = ("configs/spatial/circle.yaml", "configs/spatial/tdcr_circle.yaml")


def _cpu_run(fn):
    """(result, wall s, CPU s of the process: all threads, CPU s of the calling thread) of fn()."""
    import time

    t0, c0, m0 = time.perf_counter(), time.process_time(), time.thread_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0, time.thread_time() - m0


def _spatial_budget(cfg: str, repeats: int) -> dict:
    """CPU us per tick of the loop's pieces, replayed on the recorded states of 0.5 s of the run."""
    import time

    import _spatial_loop as sl

    from rodrun.kernels import uncompiled
    from rodrun.kernels.rods import rod_factor, rod_work_size
    from rodrun.kernels.tendons import alloc_work_size
    from rodrun.spec import load_spec
    from rodrun.stepper import prepare

    short = load_spec(cfg, ["sim.duration=0.5"])
    ch = simulate(short, record=True).channels
    plan = prepare(short)
    P = plan.params
    pl, mo = P.plant, P.model
    nu, my = plan.nu, plan.m
    Np, Nm = pl.node_mass.shape[0], mo.node_mass.shape[0]
    K = len(ch["/control"]["t"])
    Qp, Vp = np.ascontiguousarray(ch["/plant"]["quat"]), np.ascontiguousarray(ch["/plant"]["omega"])
    Qm, Vm = np.ascontiguousarray(ch["/estimate"]["quat"]), np.ascontiguousarray(ch["/estimate"]["omega"])
    U = np.ascontiguousarray(ch["/control"]["u"])
    Js = np.ascontiguousarray(ch["/control"]["J"]).reshape(K, my, nu)
    R = np.ascontiguousarray(ch["/control"]["a"] - ch["/control"]["ydd0"])
    k = plan.k
    Zp = np.ascontiguousarray(ch["/sensors"]["position"]).reshape(K, k, 3)
    Zv = np.ascontiguousarray(ch["/sensors"]["velocity"]).reshape(K, k, 3)
    fac, fac2 = rod_factor(pl), rod_factor(pl)
    facm, fac2m = rod_factor(mo), rod_factor(mo)
    size = uncompiled(rod_work_size)
    work_p, work_m = np.empty(size(pl, nu)), np.empty(size(mo, nu))
    q1, v1, q2, v2 = np.empty(4 * Nm), np.empty(3 * Nm), np.empty(4 * Nm), np.empty(3 * Nm)
    qp1, vp1 = np.empty(4 * Np), np.empty(3 * Np)
    no_u, no_f, g = np.empty(0), np.empty((0, 6)), np.zeros((Nm, 6))
    ydd0, J = np.empty(my), np.empty((my, nu))
    p_est, v_est = np.empty((Nm + 1, 3)), np.empty((Nm + 1, 3))
    u = np.empty(nu)
    active, alloc, free = np.zeros(nu, np.int8), np.empty(alloc_work_size(nu)), np.empty(nu, np.int64)
    counts = np.zeros(K, np.int64)

    def cpu(fn):
        fn()  # compile / warm
        best = []
        for _ in range(repeats):
            c0 = time.process_time()
            fn()
            best.append((time.process_time() - c0) / K * 1e6)
        return sorted(best)[len(best) // 2]

    m_args = (mo, P.method, facm, fac2m, Qm, Vm, P.Tc, P.cM, no_u, no_f, P.node_m, q1, v1, ydd0, J, work_m)
    o_args = (P.sensed_m, Zp, Zv, U, P.Lp, P.Ld, p_est, v_est, g, q2, v2)
    out = {
        "plant step (geometry + 1 step)": cpu(lambda: sl.plant_loop(pl, P.method, fac, fac2, Qp, Vp, U, P.dt, P.cP,
                                                                    no_f, qp1, vp1, work_p)),
        "model free step + output map": cpu(lambda: sl.model_loop(*m_args, False, *o_args)),
    }
    both = cpu(lambda: sl.model_loop(*m_args, True, *o_args))
    if P.bounded:
        out["allocation (bounded)"] = cpu(lambda: sl.bounded_loop(Js, R, P.lo, P.hi, P.beta, u, active, alloc, free,
                                                                  counts))
        out["  inputs at a bound, mean"] = float(counts.mean())
    else:
        out["allocation (damped pinv)"] = cpu(lambda: sl.pinv_loop(Js, R, P.beta, u))
    out["observer step (nodes, eq. 16, step mode 2)"] = both - out["model free step + output map"]
    return out


def spatial(repeats: int, block_seconds: float | None = None) -> None:
    """The spatial closed loop as `rodrun sim` runs it (module docstring); block_seconds: the driver's block
    of simulated time (rodrun.sim.BLOCK_SECONDS) for this process, to show the sinks' per-block cost."""
    import os
    import sys
    import tempfile
    from pathlib import Path

    from rodrun import sim as _sim
    from rodrun.runner import run_sim
    from rodrun.spec import load_spec

    if block_seconds is not None:
        _sim.BLOCK_SECONDS = block_seconds

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    tmp = Path(tempfile.mkdtemp())
    print(f"load average {os.getloadavg()[0]:.2f} (2 cores); CPU clock = process_time of all threads")
    for cfg in SPATIAL_CONFIGS:
        exp = load_spec(cfg, [])
        simulate(load_spec(cfg, ["sim.duration=0.001"]), record=False)  # load the compiled code
        T, ticks = exp.sim.duration, exp.resolved.n_ticks
        res = {"full": [], "nolog": [], "loop": []}
        for r in range(repeats):
            oc, wall, c, m = _cpu_run(lambda: run_sim(exp, out=tmp / f"{exp.name}{r}", log=True, record=False))
            res["full"].append((oc.metrics["realtime_factor"], T / c, c / ticks * 1e6, T / m))
            oc, wall, c, m = _cpu_run(lambda: run_sim(exp, out=tmp / f"{exp.name}{r}n", log=False, record=False))
            res["nolog"].append((oc.metrics["realtime_factor"], T / c, c / ticks * 1e6, T / m))
            _, wall, c, m = _cpu_run(lambda: simulate(exp, record=False))
            res["loop"].append((T / wall, T / c, c / ticks * 1e6, T / m))
        print(f"\n{cfg} (N = {exp.resolved.model.N}, {ticks} ticks, dt = Tc = {exp.sim.dt:g} s, blocks of "
              f"{_sim.BLOCK_SECONDS:g} s), median (min-max) of {repeats}")
        print("  RTF wall: as the run's metrics.json reports it; RTF cpu: by the process CPU clock (all threads);")
        print("  RTF main: by the calling thread's CPU clock (the MCAP writer thread excluded: on a 2-core machine")
        print("  otherwise idle it overlaps the loop, so this is the wall clock's figure there)")
        for key, label in (("full", "rodrun sim, full log"), ("nolog", "rodrun sim, no log  "),
                           ("loop", "simulate, no sinks  ")):
            rows = res[key]
            f = [sorted(x[i] for x in rows) for i in range(4)]
            mid = len(rows) // 2
            print(f"  {label}  RTF wall {f[0][mid]:.2f} ({f[0][0]:.2f}-{f[0][-1]:.2f})  cpu {f[1][mid]:.2f} "
                  f"({f[1][0]:.2f}-{f[1][-1]:.2f})  main {f[3][mid]:.2f} ({f[3][0]:.2f}-{f[3][-1]:.2f})  "
                  f"cpu us/tick {f[2][mid]:.1f}")
        med = {key: sorted(x[2] for x in rows)[len(rows) // 2] for key, rows in res.items()}
        budget = _spatial_budget(cfg, repeats)
        print("  per-tick budget, CPU us per control tick (replayed on 0.5 s of recorded states)")
        for name, v in budget.items():
            print(f"    {name:<44} {v:7.2f}")
        pieces = sum(v for name, v in budget.items() if not name.startswith("  "))
        print(f"    {'sensing, outer loop, record rows, blocks (rest)':<44} {med['loop'] - pieces:7.2f}")
        print(f"    {'streamed metrics, run directory':<44} {med['nolog'] - med['loop']:7.2f}")
        print(f"    {'logging (full MCAP log: encode, crc, write)':<44} {med['full'] - med['nolog']:7.2f}")
        print(f"    {'whole tick, full log':<44} {med['full']:7.2f}   (2x real time: <= {0.5e6 * exp.resolved.control_dt:.0f})")
    # baseline in the same run: the planar paper circle through the same path (its quiet-machine figures are in
    # the README's speed table), so the spatial figures can be read against a known one under this load
    planar = load_spec("configs/circle.yaml", [])
    simulate(load_spec("configs/circle.yaml", ["sim.duration=0.001"]), record=False)
    rows = []
    for r in range(repeats):
        oc, wall, c, m = _cpu_run(lambda: run_sim(planar, out=tmp / f"planar{r}", log=True, record=False))
        rows.append((oc.metrics["realtime_factor"], planar.sim.duration / c, planar.sim.duration / m))
    f = [sorted(x[i] for x in rows) for i in range(3)]
    mid = len(rows) // 2
    print(f"\nbaseline: configs/circle.yaml (planar, N = 20), rodrun sim, full log  RTF wall {f[0][mid]:.2f} "
          f"({f[0][0]:.2f}-{f[0][-1]:.2f})  cpu {f[1][mid]:.2f} ({f[1][0]:.2f}-{f[1][-1]:.2f})  main {f[2][mid]:.2f} "
          f"({f[2][0]:.2f}-{f[2][-1]:.2f})")
    print(f"load average {os.getloadavg()[0]:.2f}")


def _worker(clock: str) -> None:
    """One round of the N = 20 real-time factors for the rodrun on sys.path; prints JSON."""
    import json
    import tempfile
    from pathlib import Path

    from rodrun.spec import load_spec

    tmp = Path(tempfile.mkdtemp())
    simulate(load_spec("configs/circle.yaml", ["sim.duration=0.001"]), record=False)  # load the compiled code
    circle = load_spec("configs/circle.yaml", [])
    nolog, log = _timed_run(circle), _timed_run(circle, tmp / "log")
    k = 0 if clock == "wall" else 2
    print(json.dumps({"nolog": nolog[k], "log": log[k]}))


def _spatial_worker() -> None:
    """One round of the spatial tasks (SPATIAL_CONFIGS) for the rodrun on sys.path; prints JSON: per config the
    bare loop's CPU us per tick (simulate without sinks, best of 2) and the full-log run_sim's RTF as the run
    reports it (wall) and by the process CPU clock."""
    import json
    import tempfile
    from pathlib import Path

    from rodrun.runner import run_sim
    from rodrun.spec import load_spec

    tmp = Path(tempfile.mkdtemp())
    out = {}
    for cfg in SPATIAL_CONFIGS:
        simulate(load_spec(cfg, ["sim.duration=0.001"]), record=False)  # load the compiled code
        exp = load_spec(cfg, [])
        ticks, T = exp.resolved.n_ticks, exp.sim.duration
        loop = min(_cpu_run(lambda: simulate(exp, record=False))[2] for _ in range(2)) / ticks * 1e6
        oc, _, c, _ = _cpu_run(lambda: run_sim(exp, out=tmp / exp.name, log=True, record=False))
        out[cfg] = {"loop": loop, "wall": oc.metrics["realtime_factor"], "cpu": T / c}
    print(json.dumps(out))


def compare_spatial(compare_with, repeats: int) -> None:
    """--spatial --compare-with DIR: _spatial_worker of this checkout and DIR, one subprocess each per round,
    alternating."""
    import json
    import os
    import subprocess
    import sys

    trees = _trees(compare_with)
    res = {label: [] for label in trees}
    print(f"load average {os.getloadavg()[0]:.2f}; spatial tasks, one subprocess per checkout and round, alternating")
    for _ in range(repeats):
        for label, tree in trees.items():
            out = subprocess.run([sys.executable, str(Path_of(__file__)), "--worker", "--spatial"], cwd=tree,
                                 env={**os.environ, "PYTHONPATH": str(tree)}, capture_output=True, text=True,
                                 check=True).stdout
            res[label].append(json.loads(out.strip().splitlines()[-1]))
    for cfg in SPATIAL_CONFIGS:
        print(cfg)
        for label in trees:
            rows = [r[cfg] for r in res[label]]
            print(f"  {label:<6} bare loop CPU us/tick {_spread([x['loop'] for x in rows])}; rodrun sim, full log: "
                  f"RTF wall {_spread([x['wall'] for x in rows])}, cpu {_spread([x['cpu'] for x in rows])}")
    print(f"at load average {os.getloadavg()[0]:.2f}")


def _trees(compare_with):
    from pathlib import Path

    here = Path(__file__).resolve().parents[1]
    return {"before": Path(compare_with).resolve(), "this": here} if compare_with else {"this": here}


def compare(compare_with, repeats: int, clock: str) -> None:
    import json
    import os
    import subprocess
    import sys

    trees = _trees(compare_with)
    res = {(t, k): [] for t in trees for k in ("nolog", "log")}
    print(f"load average {os.getloadavg()[0]:.2f}; real-time factor of the paper circle, N = 20, 2 s, "
          f"{clock} clock, one subprocess per checkout and round, alternating")
    for r in range(repeats):
        for label, tree in trees.items():
            # cwd = the checkout: `python -m`/the script directory come first on sys.path, then PYTHONPATH
            out = subprocess.run([sys.executable, str(Path_of(__file__)), "--worker", "--clock", clock], cwd=tree,
                                 env={**os.environ, "PYTHONPATH": str(tree)}, capture_output=True, text=True,
                                 check=True).stdout
            vals = json.loads(out.strip().splitlines()[-1])
            for k in ("nolog", "log"):
                res[(label, k)].append(vals[k])
    for k, target in (("nolog", ">= 10"), ("log", ">= 5")):
        for label in trees:
            print(f"  {label:<6} {'no log  ' if k == 'nolog' else 'full log'} RTF {_spread(res[(label, k)])}  ({target})")
    print(f"at load average {os.getloadavg()[0]:.2f}")


def Path_of(p):
    from pathlib import Path

    return Path(p).resolve()


def startup(compare_with, repeats: int) -> None:
    import os
    import sys
    import tempfile
    from pathlib import Path

    trees = _trees(compare_with)
    tmp = Path(tempfile.mkdtemp())
    cmd = [sys.executable, "-m", "rodrun", "sim", "configs/circle.yaml", "-q", "--set", "sim.duration=1.0e-4"]
    for label, tree in trees.items():  # warm each checkout's numba cache
        _child([*cmd, "--out", str(tmp / f"warm_{label}")], env={"PYTHONPATH": str(tree)}, cwd=tree)
    walls = {t: [] for t in trees}
    for r in range(repeats):
        for label, tree in trees.items():
            walls[label].append(_child([*cmd, "--out", str(tmp / f"{label}{r}")], env={"PYTHONPATH": str(tree)},
                                       cwd=tree)[0])
    print(f"load average {os.getloadavg()[0]:.2f}; start-up to the first step: wall s of a 1-tick "
          "`python -m rodrun sim configs/circle.yaml` (warm numba cache), alternating")
    for label in trees:
        print(f"  {label:<6} {_spread(walls[label])} s   (target <= 1.5)")


def profile_headline() -> None:
    """pyinstrument's top frames of the paper circle: per-tick Python path (before) vs compiled (after)."""
    from pyinstrument import Profiler

    from rodrun.log import McapSink
    from rodrun.spec import load_spec
    import tempfile
    from pathlib import Path

    tmp = Path(tempfile.mkdtemp())
    for label, engine, dur in (("before: per-tick Python path", "python", 0.2), ("after: compiled stepper", "auto", 2.0)):
        exp = load_spec("configs/circle.yaml", [f"sim.duration={dur}"])
        simulate(load_spec("configs/circle.yaml", ["sim.duration=0.001"]), engine=engine, record=False)
        prof = Profiler(interval=0.001)
        sink = McapSink(tmp / f"{engine}.mcap")
        prof.start()
        simulate(exp, [sink], record=False, engine=engine)
        sink.close()
        prof.stop()
        print(f"--- {label} ({dur} s of the circle with the full MCAP log)")
        text = prof.output_text(unicode=False, color=False, show_all=False)
        print("\n".join(line for line in text.splitlines()[:40] if line.strip()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # rates must give a whole number of plant steps (dt = 1e-4 s): 10 kHz / k
    ap.add_argument("--rates", type=float, nargs="+", default=[10000 / k for k in (1, 2, 4, 5, 6, 7, 8, 10)])
    ap.add_argument("--forms", action="store_true", help="also compare the linearization forms at N = 20, 40")
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--speed", action="store_true", help="issue 11 speed figures only")
    ap.add_argument("--spatial", action="store_true", help="issue 21: the spatial closed loops' speed and budget")
    ap.add_argument("--block-seconds", type=float, default=None,
                    help="with --spatial: rodrun.sim.BLOCK_SECONDS for this run (default: as shipped)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--profile", action="store_true", help="pyinstrument headline, per-tick path vs compiled")
    ap.add_argument("--compare-with", default=None, help="another checkout: N = 20 RTF of both, alternating "
                    "(with --spatial: the spatial tasks' bare loop and full-log RTF)")
    ap.add_argument("--startup", action="store_true", help="start-up to the first step (with --compare-with: both)")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        _spatial_worker() if args.spatial else _worker(args.clock)
        return
    if args.startup:
        startup(args.compare_with, args.repeats)
        return
    if args.compare_with and args.spatial:
        compare_spatial(args.compare_with, args.repeats)
        return
    if args.compare_with:
        compare(args.compare_with, args.repeats, args.clock)
        return
    if args.profile:
        profile_headline()
        return
    if args.spatial:
        spatial(args.repeats, args.block_seconds)
        return
    if args.speed:
        speed(args.repeats)
        return
    print(f"{'run':<34} {'status':>10} {'RMS mm':>9} {'max mm':>9} {'|u|max':>9} {'wall s':>8} {'RTF':>6}")
    row("circle N=20 continuous (paper)", simulate(paper_experiment("circle", duration=args.duration)))
    lowest = None
    for rate in sorted(args.rates, reverse=True):
        res = simulate(paper_experiment("circle", duration=args.duration, rate_hz=rate))
        if row(f"circle N=20 ZOH {rate:g} Hz", res):
            lowest = rate
    print(f"lowest ZOH control rate meeting the bounds: {lowest if lowest else 'none'} Hz")
    if args.forms:
        for N in (20, 40):
            for form in ("consistent", "instantaneous"):
                row(f"circle N={N} {form}", simulate(paper_experiment("circle", N=N, duration=args.duration, linearization=form)))


if __name__ == "__main__":
    main()
