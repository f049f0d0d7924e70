"""Where the compiled closed loop's time goes, per kernel: a `perf` profile with numba's machine code named.

    python benchmarks/profile_tick.py [--spec configs/circle.yaml] [--N 20] [--duration 20] [--top 20]

numba's JIT code has no symbols perf can see. This script compiles the experiment's kernels in a fresh
numba cache (so every library keeps its object code; about a minute), writes ``/tmp/perf-PID.map`` from
each library's object file (``nm -S`` offsets plus the library's load address, taken as the offset most
of its exported functions agree on), then attaches ``perf record`` to itself for the loop alone
(``simulate`` without sinks, ``--duration`` simulated seconds) and prints ``perf report`` by symbol:
self time, inlined callees counted in their caller. Needs ``perf`` (linux-tools) and ``nm`` (binutils);
perf's software clock is enough (no hardware counters in most VMs). The CPU us per tick of the profiled
run is printed too.
"""

from __future__ import annotations

import argparse
import collections
import gc
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _short(name: str) -> str:
    """rodrun.kernels.planar._factor from numba's Itanium-style mangled name."""
    if not name.startswith("_ZN"):
        return name[:60]
    body, parts = name[3:], []
    while body and body[0].isdigit():
        digits = re.match(r"\d+", body).group()
        n = int(digits)
        parts.append(body[len(digits) : len(digits) + n])
        body = body[len(digits) + n :]
    return ".".join(parts)


def _perf_map(objdir: Path) -> int:
    """Write /tmp/perf-PID.map for every compiled numba library in this process; returns the symbols."""
    import numba

    rows, seen = [], set()
    for obj in gc.get_objects():
        if not isinstance(obj, numba.core.dispatcher.Dispatcher):
            continue
        for cres in obj.overloads.values():
            lib = cres.library
            if id(lib) in seen:
                continue
            seen.add(id(lib))
            try:
                code = lib._get_compiled_object()
            except Exception:  # noqa: BLE001 - a library loaded from a cache keeps no object code
                continue
            path = objdir / f"lib{len(seen)}.o"
            path.write_bytes(code)
            nm = subprocess.run(["nm", "-S", "--defined-only", str(path)], capture_output=True, text=True).stdout
            syms = [(int(f[0], 16), int(f[1], 16), f[2], f[3]) for f in (line.split() for line in nm.splitlines())
                    if len(f) == 4 and f[2] in "tTwW"]
            engine = lib._codegen._engine
            bases = collections.Counter(engine.get_function_address(n) - off for off, _, t, n in syms
                                        if t in "TW" and engine.get_function_address(n))
            if bases:
                base = bases.most_common(1)[0][0]  # a weak symbol may resolve to another library's copy
                rows += [(base + off, size, _short(n)) for off, size, _, n in syms]
    with open(f"/tmp/perf-{os.getpid()}.map", "w") as fh:
        for addr, size, name in sorted(rows):
            fh.write(f"{addr:x} {size:x} {name}\n")
    return len(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default="configs/circle.yaml")
    ap.add_argument("--N", type=int, default=None, help="model.N = plant.N (default: the spec's)")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated s of the profiled loop")
    ap.add_argument("--top", type=int, default=20)
    args = ap.parse_args()
    for tool in ("perf", "nm"):
        if shutil.which(tool) is None:
            raise SystemExit(f"profile_tick: needs {tool!r} on PATH")
    tmp = Path(tempfile.mkdtemp())
    os.environ["NUMBA_CACHE_DIR"] = str(tmp / "cache")  # before numba is imported: compile, keep object code
    os.environ["RODRUN_PREBUILT_DIR"] = ""
    from rodrun.sim import simulate
    from rodrun.spec import load_spec

    sets = [f"model.N={args.N}", f"plant.N={args.N}"] if args.N else []
    simulate(load_spec(args.spec, [*sets, "sim.duration=0.001"]), record=False)
    (tmp / "obj").mkdir()
    print(f"{_perf_map(tmp / 'obj')} symbols mapped", file=sys.stderr)
    exp = load_spec(args.spec, [*sets, f"sim.duration={args.duration}"])
    data = tmp / "perf.data"
    perf = subprocess.Popen(["perf", "record", "-F", "4000", "-o", str(data), "-p", str(os.getpid())],
                            stderr=subprocess.DEVNULL)
    time.sleep(1.0)  # perf attached
    t = time.thread_time()
    simulate(exp, record=False)
    per_tick = (time.thread_time() - t) / exp.resolved.n_ticks * 1e6
    perf.send_signal(signal.SIGINT)
    perf.wait()
    report = subprocess.run(["perf", "report", "-i", str(data), "--stdio", "--no-children", "--sort", "sym"],
                            capture_output=True, text=True).stdout
    lines = [line for line in report.splitlines() if line.strip() and not line.startswith("#")]
    print(f"{args.spec}{' N = ' + str(args.N) if args.N else ''}: {per_tick:.2f} CPU us per tick while profiled; "
          f"self time by symbol (inlined callees in their caller)")
    print("\n".join(lines[: args.top]))


if __name__ == "__main__":
    main()
