"""The speed users see (issue 17 item 7): `rodrun sim` against the benchmark's full-log figure, and where the time goes.

    python benchmarks/bench_sim.py [--sizes 20 80] [--repeats 5] [--duration 2.0] [--spec SPEC] [--compression C]
    python benchmarks/bench_sim.py --compare-with DIR [--sizes 20] [--rounds 300] [--duration 0.1] [--spec SPEC]

For the paper circle (configs/circle.yaml, `model.N` and `plant.N` set to each size) the same process
runs, interleaved, ``repeats`` times each:

- bare: ``simulate(exp, [], record=False)``, the loop alone (no sink);
- full log: ``simulate(exp, [McapSink])`` + ``close()``, the full-log figure of
  ``bench_closed_loop.py --speed``;
- rodrun sim: ``rodrun.runner.run_sim(exp, record=False)``, the command's own path (run directory,
  MCAP log, streamed metrics, metrics.json); its ``realtime_factor`` is what metrics.json reports;
- the same two with ``sink_thread=False`` (the sinks on the caller's thread, as before the sink thread).

Each by three clocks: wall (the real-time factor users see; meaningful only on a quiet machine),
the process CPU clock (all threads: the sink thread and the MCAP writer thread too) and the main
thread's CPU clock (the loop). Then the CPU us per tick of every sink's ``write_block`` (on the sink
thread) and of the MCAP writer thread (process CPU - main - sinks). On a shared machine compare the CPU
figures; the wall figures need a quiet one. Prints the load average before and after.

``--compare-with DIR``: the bare loop's main-thread CPU us per tick of this checkout and of DIR (another
checkout, e.g. ``git worktree add /tmp/before <commit>``; each run with its own kernels, not the ones built at
install) in two long-lived worker processes, one short run (``--duration``) each in turn, ``--rounds`` times,
the order alternating: both see the same host at nearly the same moment, so on a shared machine whose speed
drifts by 1.5x within minutes the paired ratio still resolves a few per cent (A/A: 1.00 +- 0.02, quartiles).
Two versions in *one* process are no comparison: the second one loaded ran 1.3-1.4x slower than the first,
whichever it was.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rodrun.channels import LOG_COMPRESSIONS
from rodrun.log import McapSink
from rodrun.metrics import MetricsRecorder
from rodrun.runner import run_sim
from rodrun.sim import simulate
from rodrun.spec import load_spec

SPEC = "configs/circle.yaml"


class _Timed:
    """Accumulates the thread CPU time of a class's write_block (the sink thread's work per sink)."""

    def __init__(self, cls):
        self.cls, self.orig, self.total = cls, cls.write_block, 0.0
        timed = self

        def write_block(sink, t, data):
            c = time.thread_time()
            try:
                return timed.orig(sink, t, data)
            finally:
                timed.total += time.thread_time() - c

        cls.write_block = write_block

    def take(self) -> float:
        out, self.total = self.total, 0.0
        return out


def _clocks(fn):
    w, c, m = time.perf_counter(), time.process_time(), time.thread_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c, time.thread_time() - m


def _spread(xs) -> str:
    xs = sorted(xs)
    return f"{statistics.median(xs):7.2f} ({xs[0]:.2f}-{xs[-1]:.2f})"


def bench(spec: str, N: int | None, repeats: int, duration: float, compression: str | None) -> None:
    sizes = [f"model.N={N}", f"plant.N={N}"] if N is not None else []
    sets = [*sizes, f"sim.duration={duration}", *([f"log.compression={compression}"] if compression else [])]
    exp = load_spec(spec, sets)
    simulate(load_spec(spec, [*sizes, "sim.duration=0.001"]), record=False)  # load the compiled code
    ticks = exp.resolved.n_ticks
    tmp = Path(tempfile.mkdtemp())
    timers = {"McapSink": _Timed(McapSink), "MetricsRecorder": _Timed(MetricsRecorder)}
    rows: dict[str, list] = {}
    sink_cpu: dict[str, list] = {}

    def add(key, clocks, rtf=None, sinks=()):
        _, wall, cpu, main = clocks
        rows.setdefault(key, []).append((duration / wall, wall / ticks * 1e6, cpu / ticks * 1e6, main / ticks * 1e6,
                                         rtf))
        for name in sinks:
            sink_cpu.setdefault((key, name), []).append(timers[name].take() / ticks * 1e6)
        for t in timers.values():
            t.take()

    for r in range(repeats):
        add("bare loop", _clocks(lambda: simulate(exp, [], record=False)))
        for threaded in (True, False):
            tag = "" if threaded else ", sinks on the caller's thread"

            def full_log():
                sink = McapSink(tmp / f"log{r}{threaded}.mcap", compression=exp.log.compression)
                simulate(exp, [sink], record=False, sink_thread=threaded)
                sink.close()

            add("full log" + tag, _clocks(full_log), sinks=("McapSink",))
            out = _clocks(lambda: run_sim(exp, out=tmp / f"sim{r}{threaded}", record=False, sink_thread=threaded))
            add("rodrun sim" + tag, out, out[0].metrics["realtime_factor"], sinks=("McapSink", "MetricsRecorder"))
    size = f"N = {N} (model and plant)" if N is not None else f"N = {exp.model.N} (the spec's)"
    print(f"{spec}, {size}, {duration:g} s, {ticks} ticks, log.compression {exp.log.compression}; "
          f"median (min-max) of {repeats}")
    print(f"  {'run':<42} {'RTF wall':>19} {'us/tick wall':>19} {'CPU all threads':>19} {'CPU main thread':>19}")
    for key, vals in rows.items():
        cols = [_spread([v[i] for v in vals]) for i in range(4)]
        print(f"  {key:<42} {cols[0]:>19} {cols[1]:>19} {cols[2]:>19} {cols[3]:>19}")
        if vals[0][4] is not None:
            print(f"  {'  its metrics.json realtime_factor':<42} {_spread([v[4] for v in vals]):>19}")
    print("  CPU us per tick of the sinks' write_block (on the sink thread unless said otherwise):")
    for (key, name), vals in sink_cpu.items():
        print(f"    {key:<42} {name:<16} {_spread(vals)}")
    for key in ("full log", "rodrun sim"):
        cpu = statistics.median(v[2] for v in rows[key])
        main = statistics.median(v[3] for v in rows[key])
        sinks = sum(statistics.median(v) for (k, _), v in sink_cpu.items() if k == key)
        print(f"    {key:<42} {'writer thread':<16} {cpu - main - sinks:7.2f} (process - main - sinks, medians)")


_WORKER = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
from rodrun.sim import simulate
from rodrun.spec import load_spec
sets = sys.argv[4:]
simulate(load_spec(sys.argv[2], sets + ["sim.duration=0.001"]), record=False)  # load the compiled code
exp = load_spec(sys.argv[2], sets + ["sim.duration=" + sys.argv[3]])
print("ready", flush=True)
for _ in sys.stdin:
    t = time.thread_time()
    simulate(exp, record=False)
    print((time.thread_time() - t) / exp.resolved.n_ticks * 1e6, flush=True)
"""


def compare(dirs: list[str], spec: str, N: int | None, rounds: int, duration: float) -> None:
    """--compare-with: the bare loop of each checkout in its own worker, runs interleaved (module docstring)."""
    sets = [f"model.N={N}", f"plant.N={N}"] if N is not None else []
    env = dict(os.environ, RODRUN_PREBUILT_DIR="")  # each checkout's own kernels (the user cache)
    workers = [subprocess.Popen([sys.executable, "-c", _WORKER, d, str(Path(spec).resolve()), str(duration), *sets],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=d, env=env)
               for d in dirs]
    for w in workers:
        if w.stdout.readline().strip() != "ready":
            raise SystemExit(f"bench_sim: a worker failed to start (exit {w.wait()})")
    res: list[list[float]] = [[] for _ in dirs]
    for r in range(rounds):
        for k in (range(len(dirs)) if r % 2 == 0 else reversed(range(len(dirs)))):
            workers[k].stdin.write("go\n")
            workers[k].stdin.flush()
            res[k].append(float(workers[k].stdout.readline()))
    for w in workers:
        w.stdin.close()
        w.wait()
    size = f"N = {N}" if N is not None else "the spec's N"
    print(f"{spec}, {size}, bare loop, CPU us per tick of the main thread, {rounds} interleaved runs of {duration:g} s")
    for d, v in zip(dirs, res):
        print(f"  {d:<40} median {statistics.median(v):8.2f}  min {min(v):8.2f}")
    q = sorted(a / b for a, b in zip(res[0], res[1]))
    print(f"  this checkout / {dirs[1]}, paired: median {statistics.median(q):.3f} (quartiles {q[len(q) // 4]:.3f}-"
          f"{q[3 * len(q) // 4]:.3f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=SPEC, help="experiment spec (default: the paper circle)")
    ap.add_argument("--sizes", type=int, nargs="+", default=None,
                    help="model.N = plant.N values (default: 20 and 80 for the paper circle, the spec's N otherwise)")
    ap.add_argument("--compression", choices=LOG_COMPRESSIONS, default=None,
                    help="log.compression of the runs (default: the spec's)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=None, help="simulated s per run (default 2.0; 0.1 with "
                    "--compare-with)")
    ap.add_argument("--compare-with", default=None, metavar="DIR",
                    help="another checkout: the bare loop of both, interleaved (module docstring)")
    ap.add_argument("--rounds", type=int, default=300, help="--compare-with: runs of each checkout")
    args = ap.parse_args()
    print("load average before:", " ".join(f"{x:.2f}" for x in os.getloadavg()))
    sizes = args.sizes if args.sizes is not None else ([20, 80] if args.spec == SPEC else [None])
    for N in sizes:
        if args.compare_with:
            here = str(Path(__file__).resolve().parents[1])
            compare([here, str(Path(args.compare_with).resolve())], args.spec, N, args.rounds, args.duration or 0.1)
        else:
            bench(args.spec, N, args.repeats, args.duration or 2.0, args.compression)
    print("load average after:", " ".join(f"{x:.2f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()
