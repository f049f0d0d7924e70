"""Kernels built ahead of time, at install: ``python -m rodrun.kernels.prebuild OUT SPEC [SPEC ...]``.

The build backend (``buildtools/rodrun_build.py``) runs this while pip builds rodrun's wheel, for
``pip install .`` and ``pip install -e .`` alike, on the machine that will run the kernels. It
compiles the closed loop of each SPEC (``Plan.engine()``: every kernel the stepper calls for that
experiment's rod kinds and choices, the same specializations ``rodrun sim SPEC`` compiles) into the
numba cache ``CACHE_DIR``, which the caller points at a new empty directory (NUMBA_CACHE_DIR), and
copies that cache to OUT (the package's ``rodrun/prebuilt-kernels``), one directory per package directory
(``OUT/<dir relative to rodrun>/<numba's index and data files>``), with ``OUT/built-for.json``: what they
were built for (source stamp, numba, CPU, the specs). An OUT built for the same is kept as it is.

At run time :mod:`rodrun.kernels._jit` loads a kernel from there when the user's cache lacks it, by
numba's own index key and rodrun's source stamp: code built for another CPU, numba version or kernel
source is not found, and compiles as before. The directory is package data: in the wheel, and removed
by ``pip uninstall``; nothing writes to it at run time.
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
import sys

from . import stamp as _stamp


MANIFEST = _stamp.MANIFEST


def built_for(specs: list[str]) -> dict:
    """What a prebuild of ``specs`` here would be built for: .stamp.built_record (the kernel sources' stamp,
    numba's version, the OS's CPU description, which the build backend reads without numba, the specs'
    contents) and numba's CPU (its codegen magic tuple, as in its index keys)."""
    import numba
    from numba.core.registry import cpu_target

    return {**_stamp.built_record(specs, numba.__version__),
            "cpu": list(cpu_target.target_context.codegen().magic_tuple())}


def up_to_date(out: str, specs: list[str]) -> bool:
    """Whether ``out`` holds a prebuild of ``specs`` for this source, numba and CPU (its MANIFEST says so)."""
    try:
        with open(os.path.join(out, MANIFEST), encoding="utf-8") as f:
            return json.load(f) == built_for(specs)
    except (OSError, ValueError):
        return False


def prebuild(out: str, specs: list[str]) -> tuple[list[str], bool]:
    """Compile the closed loops of ``specs`` into CACHE_DIR and copy it to ``out`` (replaced), unless ``out`` is
    up to date: (the kernel files in ``out``, whether they were built now)."""
    from numba.core.caching import _CacheLocator

    from ..spec import load_spec
    from ..stepper import prepare

    _jit = importlib.import_module("rodrun.kernels._jit")  # (rodrun.kernels.jit is the decorator's name)

    if not _jit.ENABLED:
        raise SystemExit("rodrun.kernels.prebuild: numba is off (RODRUN_NO_JIT or no numba): nothing to build")
    if up_to_date(out, specs):
        return sorted(os.path.relpath(os.path.join(d, f), out) for d, _, files in os.walk(out) for f in files
                      if f.endswith((".nbi", ".nbc"))), False
    if any(files for _, _, files in os.walk(_jit.CACHE_DIR)):  # (numba makes the empty directories at import)
        raise SystemExit(f"rodrun.kernels.prebuild: NUMBA_CACHE_DIR {_jit.CACHE_DIR} is not empty (it must hold "
                         "only the kernels this run compiles)")
    _jit.PREBUILT_DIR = ""  # compile every kernel (none is loaded from an earlier prebuild)
    for spec in specs:
        prepare(load_spec(spec)).engine()  # compiles (and caches) every kernel of its closed loop
    staging = out + ".tmp"
    shutil.rmtree(staging, ignore_errors=True)
    copied = []
    for path in _jit.kernel_sources():
        sub = _CacheLocator.get_suitable_cache_subpath(path)  # where RodrunCacheLocator put this file's kernels
        src = os.path.join(_jit.CACHE_DIR, sub)
        dst = os.path.join(staging, os.path.relpath(os.path.dirname(path), _jit._PACKAGE_DIR))
        stem = os.path.splitext(os.path.basename(path))[0] + "."
        for name in sorted(os.listdir(src)) if os.path.isdir(src) else ():
            if name.startswith(stem) and name.endswith((".nbi", ".nbc")):
                os.makedirs(dst, exist_ok=True)
                shutil.copy2(os.path.join(src, name), dst)
                copied.append(os.path.relpath(os.path.join(dst, name), staging))
    os.makedirs(staging, exist_ok=True)
    with open(os.path.join(staging, MANIFEST), "w", encoding="utf-8") as f:
        json.dump(built_for(specs), f)
    shutil.rmtree(out, ignore_errors=True)
    os.replace(staging, out)
    return copied, True


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print("usage: python -m rodrun.kernels.prebuild OUT SPEC [SPEC ...]", file=sys.stderr)
        return 2
    from ..errors import RodrunError

    try:
        files, built = prebuild(argv[0], argv[1:])
    except (RodrunError, OSError) as err:  # a spec that does not load, OUT not writable: one line
        print(f"rodrun.kernels.prebuild: {err}", file=sys.stderr)
        return 1
    size = sum(os.path.getsize(os.path.join(argv[0], f)) for f in files)
    what = "" if built else ", up to date: kept"
    print(f"rodrun: {len(files)} prebuilt kernel files ({size / 1e6:.1f} MB) in {argv[0]}{what}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
