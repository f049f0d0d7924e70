"""Peak RSS of `rodrun sim` against the run's length (issue 11, target: 60 s <= 1.25x of 2 s).

    python benchmarks/bench_memory.py [--durations 2 60] [--repeats 1] [--compare-with DIR] [--spec configs/circle.yaml]

Runs ``python -m rodrun sim SPEC -q --set sim.duration=D --out TMP`` in a child process for each
duration and reports its peak resident set size (``ru_maxrss`` of the child from ``os.wait4``, i.e.
the kernel's high-water mark of the whole process, numba's compiled code and the MCAP writer's
thread included) and the ratio of the longest to the shortest run. ``--compare-with DIR`` runs the
same commands with another checkout first on ``PYTHONPATH`` (e.g. ``git worktree add /tmp/before
HEAD~3``), alternating with this one, so both see the same machine load. The first run of each
checkout warms its numba cache (not timed).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def child(code_dir: Path, spec: str, duration: float, out: Path) -> tuple[float, float]:
    """(peak RSS MiB, wall s) of one `rodrun sim` child using the package in code_dir."""
    env = {**os.environ, "PYTHONPATH": str(code_dir)}
    cmd = [sys.executable, "-m", "rodrun", "sim", spec, "-q", "--set", f"sim.duration={duration:g}", "--out", str(out)]
    t0 = time.perf_counter()
    # cwd = the checkout: `python -m` puts the working directory first on sys.path, ahead of PYTHONPATH
    proc = subprocess.Popen(cmd, env=env, cwd=code_dir, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    if status != 0:
        raise SystemExit(f"{' '.join(cmd)} failed (status {status}): {err.strip()[-500:]}")
    return ru.ru_maxrss / 1024, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--durations", type=float, nargs="+", default=[2.0, 60.0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--spec", default="configs/circle.yaml")
    ap.add_argument("--compare-with", type=Path, default=None, help="another checkout, run alternately")
    args = ap.parse_args()
    trees = {"this": ROOT}
    if args.compare_with is not None:
        trees = {"before": args.compare_with.resolve(), **trees}
    tmp = Path(tempfile.mkdtemp(prefix="rodrun_mem_"))
    print(f"load average {os.getloadavg()[0]:.2f}; spec {args.spec}; peak RSS = ru_maxrss of the child")
    for label, tree in trees.items():  # warm each tree's numba cache
        child(tree, args.spec, 0.001, tmp / f"warm_{label}")
    res: dict[tuple[str, float], list[tuple[float, float]]] = {}
    for r in range(args.repeats):
        for dur in args.durations:
            for label, tree in trees.items():
                res.setdefault((label, dur), []).append(child(tree, args.spec, dur, tmp / f"{label}_{dur:g}_{r}"))
    lo, hi = min(args.durations), max(args.durations)
    for label in trees:
        for dur in args.durations:
            rss = sorted(x[0] for x in res[(label, dur)])
            wall = sorted(x[1] for x in res[(label, dur)])
            print(f"  {label:<6} {dur:>6g} s: peak RSS {rss[len(rss) // 2]:7.1f} MiB (min {rss[0]:.1f}, max {rss[-1]:.1f}, "
                  f"n={len(rss)}), wall {wall[len(wall) // 2]:.1f} s")
        ratios = [a[0] / b[0] for a, b in zip(res[(label, hi)], res[(label, lo)])]
        print(f"  {label:<6} ratio {hi:g} s / {lo:g} s = {sorted(ratios)[len(ratios) // 2]:.3f} "
              f"(min {min(ratios):.3f}, max {max(ratios):.3f})   (target <= 1.25)")
    print(f"at load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
