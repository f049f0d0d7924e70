"""Sweep throughput: points per minute of one 40-point sweep, serial vs 2 local workers vs a 2-worker Dask cluster.

    python benchmarks/bench_sweep.py [--points 40] [--duration 2.0] [--repeats 3] [--no-logs]

The sweep: configs/circle.yaml with plant.scale.stiffness over `points` values in 0.8..1.2,
sim.duration = `duration` s (each point is a normal run with its run.mcap, unless --no-logs).
Each executor is one `rodrun sweep` command in a fresh process, timed from start to exit (as a
user runs it: start-up, validation, the points, the summary), on the same sweep, `repeats`
times, executors interleaved:

  serial        rodrun sweep FILE -j 1: in-process (the baseline)
  pool x2       -j 2: two local worker processes (forked; their start-up included)
  dask x2       --scheduler <LocalCluster(processes=True, n_workers=2, threads_per_worker=1) on 127.0.0.1>
                (the cluster is started once, before timing; each timed sweep includes connecting,
                shipping the tasks and the results back; the workers' first sweep includes their
                numba cache load)

Speed-up = serial wall time / executor wall time (medians over repeats); parallel
efficiency = speed-up / 2. "CPU s/point" is the median CPU time of the thread that ran a point
(the same in every executor when the executors add no per-point work). Wall time, not CPU time: the point of parallel workers is the wall
clock, so quote the load average the script prints (other processes take cores). Target: >= 1.7x with 2 workers on 2 cores. The summaries of every
executor are checked to be identical apart from the timing columns (the benchmark fails if not).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # the workers are the parallelism (also inherited by the Dask workers)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import yaml  # noqa: E402

from rodrun.sweep import TIMING_COLUMNS, read_summary  # noqa: E402


def sweep_file(tmp: Path, points: int, duration: float) -> Path:
    import numpy as np

    data = {
        "name": "bench",
        "base": str(ROOT / "configs" / "circle.yaml"),
        "set": {"sim.duration": duration, "metrics.window": [min(0.3, duration / 2), None]},
        "grid": {"plant.scale.stiffness": [float(v) for v in np.linspace(0.8, 1.2, points)]},
    }
    path = tmp / "bench.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def timed(label: str, path: Path, tmp: Path, k: int, args: list[str]) -> tuple[float, list[dict], float]:
    """Wall time of one `rodrun sweep` command (a fresh process, as a user runs it), its rows, CPU s per point."""
    out = tmp / f"{label.replace(' ', '_')}-{k}"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "rodrun", "sweep", str(path), "--out", str(out), "-q", *args],
                          capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{label}: rodrun sweep exited {proc.returncode}: {proc.stderr.strip()}")
    summary = read_summary(out)
    rows = [{c: v for c, v in r.items() if c not in TIMING_COLUMNS} for r in summary]
    shutil.rmtree(out)
    return wall, rows, statistics.median(r["cpu_time"] for r in summary)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=40)
    ap.add_argument("--duration", type=float, default=2.0, help="simulated time per point, s (2.0: the paper run)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-logs", action="store_true", help="no run.mcap per point")
    args = ap.parse_args()

    from distributed import LocalCluster

    from rodrun.runner import run_sim
    from rodrun.spec import load_spec

    load_before = os.getloadavg()
    tmp = Path(tempfile.mkdtemp(prefix="bench_sweep-"))
    try:
        path = sweep_file(tmp, args.points, args.duration)
        run_sim(load_spec(ROOT / "configs" / "circle.yaml", ["sim.duration=0.01"]), out=tmp / "warm")  # numba cache on disk
        t0 = time.perf_counter()
        cluster = LocalCluster(processes=True, n_workers=2, threads_per_worker=1, host="127.0.0.1",
                               dashboard_address=None)
        cluster_start = time.perf_counter() - t0
        logs = not args.no_logs
        executors = [("serial", ["-j", "1"]), ("pool x2", ["-j", "2"]),
                     ("dask x2", ["--scheduler", cluster.scheduler_address])]
        walls: dict[str, list[float]] = {name: [] for name, _ in executors}
        cpus: dict[str, list[float]] = {name: [] for name, _ in executors}
        reference = None
        for k in range(args.repeats):
            for name, kw in executors:
                wall, rows, cpu = timed(name, path, tmp, k, [*kw, *([] if logs else ["--no-logs"])])
                walls[name].append(wall)
                cpus[name].append(cpu)
                if reference is None:
                    reference = rows
                elif rows != reference:
                    raise SystemExit(f"{name}: summary differs from the serial one (beyond timing columns)")
        cluster.close()
        load_after = os.getloadavg()
        print(f"sweep: {args.points} points, circle.yaml, sim.duration = {args.duration} s each, "
              f"{'with' if logs else 'without'} run.mcap; {args.repeats} repeats (executors interleaved); "
              f"machine: {os.cpu_count()} CPUs")
        print(f"load average (1 min) before {load_before[0]:.2f}, after {load_after[0]:.2f}: other processes on the "
              "machine take cores from the workers; quote it with the figures")
        print(f"Dask LocalCluster start (not in the timings): {cluster_start:.2f} s")
        print(f"{'executor':<10} {'wall median (s)':>15} {'min-max':>15} {'points/min':>11} {'speed-up':>9} "
              f"{'efficiency':>11} {'CPU s/point':>12}")
        base = statistics.median(walls["serial"])
        for name, _ in executors:
            w = walls[name]
            med = statistics.median(w)
            speedup = base / med
            print(f"{name:<10} {med:>15.2f} {min(w):>7.2f}-{max(w):<7.2f} {60 * args.points / med:>11.1f} "
                  f"{speedup:>8.2f}x {speedup / (1 if name == 'serial' else 2):>10.0%} "
                  f"{statistics.median(cpus[name]):>12.3f}")
        print("summaries identical across executors (timing columns aside): yes")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
