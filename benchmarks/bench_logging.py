"""Logging overhead of the MCAP sink on the paper's circle run (configs/circle.yaml).

Runs the same experiment with logging off (no sinks) and on (rodrun.log.McapSink),
alternating, and prints wall and CPU time of each, the overhead, the time spent
inside the sink's own methods (measured by a timing proxy around the sink: the
figure least disturbed by other load on the machine), the file size and the time
read_run takes to read the file back. Target: overhead <= 20 % at the default rate
(every control tick logged).

    python benchmarks/bench_logging.py                      # 2 s circle, 1 pair of runs
    python benchmarks/bench_logging.py --duration 0.5 --repeat 3
    python benchmarks/bench_logging.py --set log.every=10   # any spec override
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from rodrun.log import McapSink, read_run
from rodrun.sim import simulate
from rodrun.spec import dump_resolved, load_spec

ROOT = Path(__file__).resolve().parents[1]


class TimedSink:
    """Forwards to a sink and accumulates the wall and CPU time spent in it."""

    def __init__(self, sink: McapSink):
        self.sink = sink
        self.wall = 0.0
        self.cpu = 0.0
        self.writes = 0

    def _timed(self, fn, *args):
        w0, c0 = time.perf_counter(), time.process_time()
        try:
            return fn(*args)
        finally:
            self.wall += time.perf_counter() - w0
            self.cpu += time.process_time() - c0

    def start(self, info):
        self._timed(self.sink.start, info)

    def write(self, t, sample):
        self.writes += 1
        self._timed(self.sink.write, t, sample)

    def finish(self, end):
        self._timed(self.sink.finish, end)

    def close(self):
        self._timed(self.sink.close)


def run_once(exp, name: str, spec_yaml: str, path: Path | None) -> dict:
    sinks = []
    timed = None
    if path is not None:
        timed = TimedSink(McapSink(path))
        sinks.append(timed)
    w0, c0 = time.perf_counter(), time.process_time()
    try:
        result = simulate(exp, sinks, name=name, spec_yaml=spec_yaml)
    finally:
        if timed is not None:
            timed.close()
    out = {"wall": time.perf_counter() - w0, "cpu": time.process_time() - c0, "status": result.end.status,
           "ticks": len(result.channels["/plant"]["t"])}
    if timed is not None:
        out.update(sink_wall=timed.wall, sink_cpu=timed.cpu, writes=timed.writes)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "circle.yaml"))
    ap.add_argument("--duration", type=float, default=None, help="override sim.duration (s); default: the spec's")
    ap.add_argument("--repeat", type=int, default=1, help="pairs of (off, on) runs")
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="spec override key=value")
    args = ap.parse_args(argv)

    overrides = list(args.overrides)
    if args.duration is not None:
        overrides.append(f"sim.duration={args.duration}")
    spec = load_spec(args.config, overrides)
    exp = spec
    spec_yaml = dump_resolved(spec)
    print(f"experiment: {args.config} {' '.join(overrides)}  duration {exp.duration} s, dt {exp.dt} s, "
          f"N plant/model {exp.plant.N}/{exp.model.N}, log_every {exp.log_every}")

    off, on = [], []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.mcap"
        for i in range(args.repeat):
            off.append(run_once(exp, spec.name, spec_yaml, None))
            on.append(run_once(exp, spec.name, spec_yaml, path))
            print(f"  pair {i + 1}: off {off[-1]['wall']:.2f} s wall / {off[-1]['cpu']:.2f} s cpu, "
                  f"on {on[-1]['wall']:.2f} s wall / {on[-1]['cpu']:.2f} s cpu  ({on[-1]['status']})")
            sys.stdout.flush()
        size = path.stat().st_size
        w0, c0 = time.perf_counter(), time.process_time()
        run = read_run(path)
        read_wall, read_cpu = time.perf_counter() - w0, time.process_time() - c0
        ticks_read = len(run.channels["/plant"]["t"])

    med = lambda runs, key: statistics.median(r[key] for r in runs)  # noqa: E731
    ticks = on[-1]["ticks"]
    off_wall, on_wall, off_cpu, on_cpu = med(off, "wall"), med(on, "wall"), med(off, "cpu"), med(on, "cpu")
    sink_wall, sink_cpu = med(on, "sink_wall"), med(on, "sink_cpu")
    print(f"ticks logged:             {ticks} x {len(run.channels)} channels")
    print(f"logging off (median):     {off_wall:.2f} s wall, {off_cpu:.2f} s cpu")
    print(f"logging on  (median):     {on_wall:.2f} s wall, {on_cpu:.2f} s cpu")
    print(f"overhead, on vs off:      {100 * (on_wall / off_wall - 1):+.1f} % wall, "
          f"{100 * (on_cpu / off_cpu - 1):+.1f} % cpu   (target <= 20 %)")
    print(f"time inside McapSink:     {sink_wall:.3f} s wall, {sink_cpu:.3f} s cpu = "
          f"{1e6 * sink_cpu / max(ticks, 1):.1f} us cpu/tick = {100 * sink_cpu / off_cpu:.1f} % of the off run's cpu")
    print(f"file size:                {size / 2**20:.2f} MiB ({size / max(ticks, 1):.0f} B/tick)")
    print(f"read_run:                 {read_wall:.3f} s wall, {read_cpu:.3f} s cpu for {ticks_read} ticks")


if __name__ == "__main__":
    main()
