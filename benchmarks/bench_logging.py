"""MCAP writers compared on the same samples: is rodrun's own chunk writer still worth keeping?

Records the paper circle (configs/circle.yaml, N = 20, every tick) once in memory, then
writes the same ticks (6 messages per tick, the protobuf payloads of rodrun.log) with

  rodrun block     McapSink.write_block, blocks of 100 ticks (what `rodrun sim` does),
                   zstd level 1, chunks <= 0.1 s of simulated time, writer thread on
  rodrun block 1t  the same on the calling thread only (threaded=False)
  rodrun per-tick  McapSink.write (the per-tick path kept for per-tick callers)
  stock mcap       mcap.writer.Writer, zstd, add_message per message (payloads pre-encoded)
  foxglove-sdk     foxglove.open_mcap + Channel.log per message (zstd), if installed

and prints microseconds per tick (wall, and CPU of this process) with min-max over
--repeats, plus the file sizes. The payload encoding for the stock writers is done
before the clock starts (it favours them).

    python benchmarks/bench_logging.py [--duration 0.5] [--repeats 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=0.5)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    res, lay, t, data = record(args.duration)
    T = t.shape[0]
    end = RunEnd("completed", float(t[-1]), 1.0, T)
    tmp = Path(tempfile.mkdtemp())
    encoders = {ch: _ChannelEncoder(ch, fields) for ch, fields in CHANNELS.items()}
    payloads = [[encoders[ch].encode(float(t[i]), {f: data[i, sl] for f, sl in lay.slices[ch].items()})
                 for ch in CHANNELS] for i in range(T)]
    ns = [round(float(x) * 1e9) for x in t]

    def rodrun_block(threaded):
        def run():
            s = McapSink(tmp / f"block{int(threaded)}.mcap", threaded=threaded)
            s.start(res.info)
            for i in range(0, T, 100):
                s.write_block(t[i : i + 100], data[i : i + 100])
            s.finish(end)
            s.close()
        return run

    def rodrun_tick():
        s = McapSink(tmp / "tick.mcap", threaded=False)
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
