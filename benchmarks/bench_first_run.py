"""First run from empty kernel caches and warm start-up of `rodrun sim` (issue 17 item 6).

Per spec (default: the planar paper circle and the spatial circle), each round in fresh processes:

  first run   `python -m rodrun sim SPEC --set sim.duration=0.05` with NUMBA_CACHE_DIR and
              XDG_CACHE_HOME pointing at new empty directories: what a newcomer's first run costs
              after `pip install`, which built the kernels of configs/circle.yaml
              (rodrun/prebuilt-kernels, loaded where they match); --no-prebuilt: without them
              (RODRUN_PREBUILT_DIR pointing nowhere), numba compiles every kernel the run uses
  warm        the same command again with those (now filled) caches

and prints the wall time and the child's CPU time (user + sys, os.wait4), median and min-max over
--repeats. On a shared machine the CPU time is the figure that travels (compiling is single-threaded,
so wall = CPU on an idle machine); the targets are the wall times on a quiet machine: first run <= 10 s,
warm start-up <= 1.5 s. The load average is printed before and after.

    python benchmarks/bench_first_run.py [--repeats 3] [--specs configs/circle.yaml configs/spatial/circle.yaml]
                                         [--no-prebuilt]

--breakdown: one first run per spec in a child process (empty caches) with a numba ``numba:compile``
listener: the process CPU time of each compiled function exclusive of the functions its compile
compiled (inclusive beside it), and the time spent holding LLVM's lock; the functions above 0.05 s.

    python benchmarks/bench_first_run.py --breakdown [--specs configs/circle.yaml]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _child(cmd: list[str], env: dict) -> tuple[float, float]:
    """(wall s, CPU s = user + sys) of one child process; fails loudly if the command fails."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, env={**os.environ, **env}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    err = proc.stderr.read().decode()
    proc.stderr.close()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{err}")
    return wall, usage.ru_utime + usage.ru_stime


_BREAKDOWN = r"""
import collections, runpy, sys, time
from numba.core import event

rows = collections.defaultdict(lambda: [0, 0.0, 0.0])  # function -> [compiles, inclusive, exclusive] CPU s
stack, llvm = [], [0.0, 0.0]


class Compiles(event.Listener):
    def on_start(self, ev):
        f = ev.data["dispatcher"].py_func
        stack.append([f"{f.__module__}.{f.__qualname__}", time.process_time(), 0.0])

    def on_end(self, ev):
        name, t0, inner = stack.pop()
        dt = time.process_time() - t0
        row = rows[name]
        row[0] += 1
        row[1] += dt
        row[2] += dt - inner
        if stack:
            stack[-1][2] += dt


class Llvm(event.Listener):
    def on_start(self, ev):
        llvm[1] = time.process_time()

    def on_end(self, ev):
        llvm[0] += time.process_time() - llvm[1]


event.register("numba:compile", Compiles())
event.register("numba:llvm_lock", Llvm())
t0 = time.process_time()
sys.argv = ["rodrun", *sys.argv[1:]]
try:
    runpy.run_module("rodrun", run_name="__main__")
except SystemExit as done:
    if done.code not in (0, None):
        raise
total = time.process_time() - t0
print(f"  process CPU {total:.2f} s, in numba compiles {sum(r[2] for r in rows.values()):.2f} s, "
      f"holding LLVM's lock {llvm[0]:.2f} s, {sum(r[0] for r in rows.values())} compiles")
print(f"  {'exclusive s':>11} {'inclusive s':>11} {'n':>3}  function")
for name, (n, inc, exc) in sorted(rows.items(), key=lambda kv: -kv[1][2]):
    if exc >= 0.05:
        print(f"  {exc:11.2f} {inc:11.2f} {n:3d}  {name}")
"""


def _breakdown(specs: list[str], extra: dict) -> None:
    for spec in specs:
        with tempfile.TemporaryDirectory() as tmp:
            env = {**os.environ, "NUMBA_CACHE_DIR": f"{tmp}/numba", "XDG_CACHE_HOME": f"{tmp}/xdg", **extra}
            print(f"{spec} (first run, empty caches; load average {os.getloadavg()[0]:.2f})", flush=True)
            subprocess.run([sys.executable, "-c", _BREAKDOWN, "sim", spec, "-q", "--set", "sim.duration=0.05",
                            "--out", f"{tmp}/run"], cwd=ROOT, env=env, check=True, stdout=None)


def _spread(xs: list[float]) -> str:
    s = sorted(xs)
    return f"{s[len(s) // 2]:6.2f} ({s[0]:.2f}-{s[-1]:.2f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--specs", nargs="+", default=["configs/circle.yaml", "configs/spatial/circle.yaml"])
    ap.add_argument("--breakdown", action="store_true", help="per-function compile time of one first run")
    ap.add_argument("--no-prebuilt", action="store_true", help="without the kernels built at install")
    args = ap.parse_args()
    prebuilt = ROOT / "rodrun" / "prebuilt-kernels"
    extra = {"RODRUN_PREBUILT_DIR": str(ROOT / "no-prebuilt-kernels")} if args.no_prebuilt else {}
    if args.breakdown:
        _breakdown(args.specs, extra)
        return
    print(f"load average {os.getloadavg()[0]:.2f}; python {sys.version.split()[0]}; {args.repeats} rounds; "
          + ("without the prebuilt kernels" if args.no_prebuilt else
             f"prebuilt kernels: {'present' if prebuilt.is_dir() else 'none (RODRUN_PREBUILD=0 at install?)'}"))
    rows = []
    for spec in args.specs:
        first_w, first_c, warm_w, warm_c = [], [], [], []
        for r in range(args.repeats):
            with tempfile.TemporaryDirectory() as tmp:
                env = {"NUMBA_CACHE_DIR": f"{tmp}/numba", "XDG_CACHE_HOME": f"{tmp}/xdg", **extra}
                cmd = [sys.executable, "-m", "rodrun", "sim", spec, "-q", "--set", "sim.duration=0.05"]
                w, c = _child([*cmd, "--out", f"{tmp}/first"], env)
                first_w.append(w)
                first_c.append(c)
                w, c = _child([*cmd, "--out", f"{tmp}/warm"], env)
                warm_w.append(w)
                warm_c.append(c)
        rows.append((spec, first_w, first_c, warm_w, warm_c))
    print(f"{'spec':<30} {'first run wall s':>22} {'first run CPU s':>22} {'warm wall s':>22} {'warm CPU s':>22}")
    for spec, fw, fc, ww, wc in rows:
        print(f"{spec:<30} {_spread(fw):>22} {_spread(fc):>22} {_spread(ww):>22} {_spread(wc):>22}")
    print("targets (quiet machine, wall): first run <= 10 s, warm start-up <= 1.5 s")
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
