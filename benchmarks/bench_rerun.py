"""Rerun figures: replay time of a logged run, and live-streaming overhead of RerunSink.

    python benchmarks/bench_rerun.py                      # simulates configs/circle.yaml (2 s) first
    python benchmarks/bench_rerun.py --mcap RUN.mcap      # replay an existing log
    python benchmarks/bench_rerun.py --live-duration 0.5  # sim length for the overhead runs, s (default 2)

Replay: read_run (log.py), log_frames + flush to an .rrd (viz.py), the whole replay()
call, and the `rodrun replay --save` command in a fresh process (imports included).
Live: simulate() with no sinks vs with RerunSink("save", fps=60), same experiment;
overhead = (t_with - t_without) / t_without (target: < 25 %).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def best_of(n: int, fn) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def timed(fn) -> tuple[float, float]:
    """(wall s, process CPU s): CPU time includes Rerun's own threads and is robust to a shared machine."""
    c0, t0 = time.process_time(), time.perf_counter()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0


def bench_replay(mcap: Path, tmp: Path) -> None:
    from rodrun import viz
    from rodrun.log import read_run

    run = read_run(mcap)
    T = len(run.channels["/plant"]["t"])
    print(f"replay of {mcap}: N = {run.info.N_plant}, {T} frames, {run.info.duration:g} s simulated")
    t_read = best_of(3, lambda: read_run(mcap))

    def log_only() -> None:
        conn = viz.open_recording(run.info, "save", str(tmp / "bench.rrd"))
        viz.log_run(conn.rec, run.info, run.channels, run.end)
        conn.rec.flush()
        conn.rec.disconnect()

    t_log = best_of(3, log_only)
    t_replay = best_of(3, lambda: viz.replay(mcap, mode="save", target=str(tmp / "bench2.rrd")))
    t0 = time.perf_counter()
    subprocess.run(["rodrun", "replay", str(mcap), "--save", str(tmp / "cli.rrd")], check=True,
                   stdout=subprocess.DEVNULL)
    t_cli = time.perf_counter() - t0
    size = (tmp / "cli.rrd").stat().st_size / 1e6
    print(f"  read_run (MCAP -> arrays)          {t_read:7.3f} s")
    print(f"  log_run + flush (arrays -> .rrd)   {t_log:7.3f} s")
    print(f"  replay(mode='save') total          {t_replay:7.3f} s")
    print(f"  `rodrun replay --save` (process)   {t_cli:7.3f} s   ({size:.1f} MB .rrd)")


def bench_live(spec_path: Path, duration: float, tmp: Path) -> None:
    from rodrun.sim import simulate
    from rodrun.spec import load_spec
    from rodrun.viz import RerunSink

    spec = load_spec(spec_path, [f"sim.duration={duration}"])
    exp = spec
    simulate(load_spec(spec_path, ["sim.duration=0.01"]), [])  # warm-up (jit, caches)

    def without() -> None:
        simulate(exp, [], name=spec.name)

    sinks: list[RerunSink] = []

    def with_rerun() -> None:
        sink = RerunSink("save", str(tmp / "live.rrd"), fps=60.0)
        sinks.append(sink)
        simulate(exp, [sink], name=spec.name)

    import rerun  # noqa: F401  (import once, outside the timings: a one-off start-up cost, not per-frame)
    import rerun.blueprint  # noqa: F401  (the sink's blueprint pulls it in lazily: ~0.5 s once)

    # interleave to share the machine's load fairly between the two
    runs_without, runs_with = [], []
    for _ in range(2):
        runs_without.append(timed(without))
        runs_with.append(timed(with_rerun))
    (wa, ca), (wb, cb) = min(runs_without), min(runs_with)
    print(f"live streaming, {spec_path.name} for {duration:g} s simulated (best of 2, interleaved):")
    print(f"  simulate, no sinks                 {wa:7.2f} s wall  {ca:7.2f} s CPU")
    print(f"  simulate + RerunSink(save, 60 fps) {wb:7.2f} s wall  {cb:7.2f} s CPU"
          f"   ({sinks[-1].frames_sent} frames in {sinks[-1].sends} sends)")
    print(f"  overhead                           {100 * (wb - wa) / wa:+7.1f} % wall {100 * (cb - ca) / ca:+7.1f} % CPU"
          "   (target < 25 %)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mcap", type=Path, help="replay this run log instead of simulating configs/circle.yaml")
    ap.add_argument("--spec", type=Path, default=ROOT / "configs" / "circle.yaml")
    ap.add_argument("--live-duration", type=float, default=2.0, help="simulated seconds per overhead run")
    ap.add_argument("--skip-live", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        mcap = args.mcap
        if mcap is None:
            from rodrun.runner import run_sim
            from rodrun.spec import load_spec

            print(f"simulating {args.spec} (2 s) for the replay benchmark ...", flush=True)
            mcap = run_sim(load_spec(args.spec, ["sim.duration=2.0"]), out=tmp / "run").run_dir / "run.mcap"
        bench_replay(mcap, tmp)
        if not args.skip_live:
            bench_live(args.spec, args.live_duration, tmp)
    return 0


if __name__ == "__main__":
    sys.exit(main())
