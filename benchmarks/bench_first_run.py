"""First run from empty kernel caches and warm start-up of `rodrun sim` (issue 17 item 6).

Per spec (default: the planar paper circle and the spatial circle), each round in fresh processes:

  first run   `python -m rodrun sim SPEC --set sim.duration=0.05` with NUMBA_CACHE_DIR and
              XDG_CACHE_HOME pointing at new empty directories (numba compiles every kernel the run uses)
  warm        the same command again with those (now filled) caches

and prints the wall time and the child's CPU time (user + sys, os.wait4), median and min-max over
--repeats. On a shared machine the CPU time is the figure that travels (compiling is single-threaded,
so wall = CPU on an idle machine); the targets are the wall times on a quiet machine: first run <= 10 s,
warm start-up <= 1.5 s. The load average is printed before and after.

    python benchmarks/bench_first_run.py [--repeats 3] [--specs configs/circle.yaml configs/spatial/circle.yaml]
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


def _spread(xs: list[float]) -> str:
    s = sorted(xs)
    return f"{s[len(s) // 2]:6.2f} ({s[0]:.2f}-{s[-1]:.2f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--specs", nargs="+", default=["configs/circle.yaml", "configs/spatial/circle.yaml"])
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}; python {sys.version.split()[0]}; {args.repeats} rounds")
    rows = []
    for spec in args.specs:
        first_w, first_c, warm_w, warm_c = [], [], [], []
        for r in range(args.repeats):
            with tempfile.TemporaryDirectory() as tmp:
                env = {"NUMBA_CACHE_DIR": f"{tmp}/numba", "XDG_CACHE_HOME": f"{tmp}/xdg"}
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
