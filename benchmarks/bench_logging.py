"""MCAP writers compared on the same samples: is rodrun's own chunk writer still worth keeping?

Records the paper circle (configs/circle.yaml, N = 20, every tick) once in memory, then
writes the same ticks (6 messages per tick, the protobuf payloads of rodrun.log) with

  rodrun block     McapSink.write_block, blocks of 100 ticks (what `rodrun sim` does),
                   zstd (rodrun.log.writer._ZSTD_LEVEL; `rodrun sim` writes uncompressed by default, log.compression),
                   chunks <= 0.1 s of simulated time, writer thread on
  rodrun block 1t  the same on the calling thread only (threaded=False)
  rodrun per-tick  McapSink.write (the per-tick path kept for per-tick callers)
  stock mcap       mcap.writer.Writer, zstd, add_message per message (payloads pre-encoded)
  foxglove-sdk     foxglove.open_mcap + Channel.log per message (zstd), if installed

and prints microseconds per tick (wall, and CPU of this process) with min-max over
--repeats, plus the file sizes. The payload encoding for the stock writers is done
before the clock starts (it favours them).

--settings: the lossless levers of the block writer on the same ticks (zstd level, lz4,
none, chunk length in simulated time; no byte cap on chunks), each on the calling thread (threaded=False, so
the process CPU is the whole writer cost, compression included): file size, ratio to
the uncompressed log, CPU us per tick.
--e2e R: end-to-end wall and CPU time of `rodrun sim configs/circle.yaml --set sim.duration=2`
(one fresh process each, R interleaved rounds) uncompressed and with the zstd levels of --e2e-levels.

    python benchmarks/bench_logging.py [--duration 0.5] [--repeats 3]
    python benchmarks/bench_logging.py --settings [--duration 0.5] [--repeats 3]
    python benchmarks/bench_logging.py --e2e 5 [--e2e-levels none -3 -1 1]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import rodrun.log.writer as mcap_writer
from rodrun.channels import CHANNELS, RunEnd, layout
from rodrun.log import McapSink, _ChannelEncoder, channel_schema, message_name
from rodrun.sim import simulate
from rodrun.spec import load_spec

ROOT = Path(__file__).resolve().parents[1]


def record(duration: float):
    exp = load_spec(ROOT / "configs" / "circle.yaml", [f"sim.duration={duration}"])
    res = simulate(exp)
    lay = layout(res.info)
    T = res.channels["/plant"]["t"].shape[0]
    data = np.empty((T, lay.width))
    for ch, fields in lay.slices.items():
        for f, sl in fields.items():
            data[:, sl] = res.channels[ch][f]
    return res, lay, res.channels["/plant"]["t"].copy(), data


def timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def median_range(xs):
    xs = sorted(xs)
    return f"{xs[len(xs) // 2]:6.2f} ({xs[0]:.2f}-{xs[-1]:.2f})"


# (compression, zstd level, simulated seconds per chunk); "none" last (the uncompressed size)
SETTINGS = [("zstd", -3, 0.1), ("zstd", -1, 0.1), ("zstd", 1, 0.1), ("zstd", 3, 0.1), ("lz4", None, 0.1),
            ("zstd", -1, 0.5), ("zstd", 1, 0.5), ("none", None, 0.1)]


def settings(res, t, data, end, repeats: int, tmp: Path) -> None:
    """File size and writer CPU per tick of each lossless setting (module constants patched)."""
    T = t.shape[0]
    level0, chunk0 = mcap_writer._ZSTD_LEVEL, mcap_writer._CHUNK_NS
    rows, default = [], 0  # default: the row of the writer's own setting (else the first)
    try:
        for comp, level, chunk_s in SETTINGS:
            label = f"{comp}{'' if level is None else f' {level}'}, {chunk_s:g} s chunks"
            if comp == "zstd" and level == level0 and chunk_s == mcap_writer.CHUNK_SECONDS:
                label, default = label + " (default)", len(rows)
            mcap_writer._ZSTD_LEVEL = level0 if level is None else level
            mcap_writer._CHUNK_NS = round(chunk_s * 1e9)
            path = tmp / "setting.mcap"
            cpus = []
            for _ in range(repeats):
                c0 = time.process_time()
                s = McapSink(path, compression=comp, chunk_size=1 << 30, threaded=False)
                s.start(res.info)
                for i in range(0, T, 100):
                    s.write_block(t[i : i + 100], data[i : i + 100])
                s.finish(end)
                s.close()
                cpus.append((time.process_time() - c0) / T * 1e6)
            rows.append((label, path.stat().st_size, cpus))
    finally:
        mcap_writer._ZSTD_LEVEL, mcap_writer._CHUNK_NS = level0, chunk0
    raw, ref = rows[-1][1], rows[default][1]
    print(f"{T} ticks ({t[-1]:.2f} s simulated), block writer on the calling thread; CPU us per tick, median "
          f"(min-max) of {repeats}")
    for label, size, cpus in rows:
        print(f"  {label:<32} {size / 2**20:7.2f} MiB  {size / 2**20 / t[-1]:6.2f} MiB/s sim  ratio "
              f"{raw / size:5.3f}  vs default {size / ref - 1:+6.1%}  cpu {median_range(cpus)}")


# argv[1]: a zstd level, or "none" (log.compression=none, `rodrun sim`'s default)
_SIM = ("import sys, rodrun.log.writer as w; lv = sys.argv[1]; w._ZSTD_LEVEL = 0 if lv == 'none' else int(lv); "
        "sys.argv = ['rodrun', 'sim', sys.argv[2], '--set', 'sim.duration=2', '--set', "
        "'log.compression=' + ('none' if lv == 'none' else 'zstd'), '--out', sys.argv[3], '--force', '-q']; "
        "from rodrun.__main__ import main; main()")


def e2e(rounds: int, levels: list[str], tmp: Path) -> None:
    """Wall and CPU time of whole `rodrun sim` commands (2 s of the circle), the levels interleaved."""
    import resource

    walls: dict[str, list[float]] = {lv: [] for lv in levels}
    cpus: dict[str, list[float]] = {lv: [] for lv in levels}
    sizes: dict[str, int] = {}
    load0 = os.getloadavg()[0]
    for _ in range(rounds):
        for lv in levels:
            out = tmp / f"e2e{lv}"
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            w0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", _SIM, lv, str(ROOT / "configs" / "circle.yaml"), str(out)],
                           check=True, stdout=subprocess.DEVNULL)
            walls[lv].append(time.perf_counter() - w0)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus[lv].append(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime)
            sizes[lv] = (out / "run.mcap").stat().st_size
    print(f"`rodrun sim configs/circle.yaml --set sim.duration=2`, wall s, median (min-max) of {rounds} interleaved; "
          f"load average {load0:.2f} before, {os.getloadavg()[0]:.2f} after; CPU = user + sys of the child, all threads")
    for lv in levels:
        print(f"  {'none' if lv == 'none' else 'zstd ' + lv:>8}: wall {median_range(walls[lv])} s   cpu {median_range(cpus[lv])} s   "
              f"run.mcap {sizes[lv] / 2**20:.2f} MiB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=0.5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--settings", action="store_true", help="the lossless size levers instead of the writers")
    ap.add_argument("--e2e", type=int, default=0, metavar="R", help="R rounds of whole 2 s `rodrun sim` runs")
    ap.add_argument("--e2e-levels", nargs="+", default=["none", "-1"], help="zstd levels, or none")
    args = ap.parse_args()
    if args.e2e:
        e2e(args.e2e, args.e2e_levels, Path(tempfile.mkdtemp()))
        return
    res, lay, t, data = record(args.duration)
    T = t.shape[0]
    end = RunEnd("completed", float(t[-1]), 1.0, T)
    tmp = Path(tempfile.mkdtemp())
    if args.settings:
        settings(res, t, data, end, args.repeats, tmp)
        return
    encoders = {ch: _ChannelEncoder(ch, fields) for ch, fields in CHANNELS.items()}
    payloads = [[encoders[ch].encode(float(t[i]), {f: data[i, sl] for f, sl in lay.slices[ch].items()})
                 for ch in CHANNELS] for i in range(T)]
    ns = [round(float(x) * 1e9) for x in t]

    def rodrun_block(threaded):
        def run():
            s = McapSink(tmp / f"block{int(threaded)}.mcap", compression="zstd", threaded=threaded)
            s.start(res.info)
            for i in range(0, T, 100):
                s.write_block(t[i : i + 100], data[i : i + 100])
            s.finish(end)
            s.close()
        return run

    def rodrun_tick():
        s = McapSink(tmp / "tick.mcap", compression="zstd", threaded=False)
        s.start(res.info)
        for i in range(T):
            s.write(float(t[i]), lay.sample(data[i]))
        s.finish(end)
        s.close()

    def stock():
        from mcap.writer import CompressionType, Writer

        with open(tmp / "stock.mcap", "wb") as f:
            w = Writer(f, compression=CompressionType.ZSTD)
            w.start()
            cids = []
            for ch, fields in CHANNELS.items():
                sid = w.register_schema(f"rodrun.{message_name(ch)}", "protobuf",
                                        channel_schema(ch, fields).SerializeToString())
                cids.append(w.register_channel(ch, "protobuf", sid))
            for i in range(T):
                for cid, p in zip(cids, payloads[i]):
                    w.add_message(cid, ns[i], p, ns[i], sequence=i)
            w.finish()

    writers = [("rodrun block (writer thread)", rodrun_block(True)), ("rodrun block (1 thread)", rodrun_block(False)),
               ("rodrun per-tick write", rodrun_tick), ("stock mcap Writer", stock)]
    try:
        import foxglove

        def fox():
            path = tmp / "foxglove.mcap"
            path.unlink(missing_ok=True)
            with foxglove.open_mcap(path, allow_overwrite=True):
                chans = [foxglove.Channel(ch, schema=foxglove.Schema(name=f"rodrun.{message_name(ch)}", encoding="protobuf",
                                                                     data=channel_schema(ch, fields).SerializeToString()),
                                          message_encoding="protobuf") for ch, fields in CHANNELS.items()]
                for i in range(T):
                    for c, p in zip(chans, payloads[i]):
                        c.log(p, log_time=ns[i])
                for c in chans:
                    c.close()

        writers.append(("foxglove-sdk open_mcap", fox))
    except ImportError:
        print("foxglove-sdk not installed: skipped")
    print(f"{T} ticks of the paper circle (N = 20), 6 messages per tick, zstd; us per tick, median (min-max) of "
          f"{args.repeats}")
    for label, fn in writers:
        walls, cpus = [], []
        for _ in range(args.repeats):
            w, c = timed(fn)
            walls.append(w / T * 1e6)
            cpus.append(c / T * 1e6)
        walls.sort()
        cpus.sort()
        print(f"  {label:<30} wall {walls[len(walls) // 2]:6.2f} ({walls[0]:.2f}-{walls[-1]:.2f})   "
              f"cpu {cpus[len(cpus) // 2]:6.2f} ({cpus[0]:.2f}-{cpus[-1]:.2f})")
    for p in sorted(tmp.glob("*.mcap")):
        print(f"  {p.name:<16} {p.stat().st_size / 2**20:7.2f} MiB")


if __name__ == "__main__":
    main()
