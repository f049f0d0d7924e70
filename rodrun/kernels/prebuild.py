"""Kernels built ahead of time, at install: ``python -m rodrun.kernels.prebuild OUT SPEC [SPEC ...]``.

The build backend (``buildtools/rodrun_build.py``) runs this while pip builds rodrun's wheel, for
``pip install .`` and ``pip install -e .`` alike, on the machine that will run the kernels. It
compiles the closed loop of each SPEC (``Plan.engine()``: every kernel the stepper calls for that
experiment's rod kinds and choices, the same specializations ``rodrun sim SPEC`` compiles) into the
numba cache ``CACHE_DIR``, which the caller points at a new empty directory (NUMBA_CACHE_DIR), and
copies that cache to OUT (the package's ``rodrun/prebuilt-kernels``), one directory per package directory
(``OUT/<dir relative to rodrun>/<numba's index and data files>``).

At run time :mod:`rodrun.kernels._jit` loads a kernel from there when the user's cache lacks it, by
numba's own index key and rodrun's source stamp: code built for another CPU, numba version or kernel
source is not found, and compiles as before. The directory is package data: in the wheel, and removed
by ``pip uninstall``; nothing writes to it at run time.
"""

from __future__ import annotations

import importlib
import os
import shutil
import sys


def prebuild(out: str, specs: list[str]) -> list[str]:
    """Compile the closed loops of ``specs`` into CACHE_DIR and copy it to ``out`` (replaced); the files copied."""
    from numba.core.caching import _CacheLocator

    from ..spec import load_spec
    from ..stepper import prepare

    _jit = importlib.import_module("rodrun.kernels._jit")  # (rodrun.kernels.jit is the decorator's name)

    if not _jit.ENABLED:
        raise SystemExit("rodrun.kernels.prebuild: numba is off (RODRUN_NO_JIT or no numba): nothing to build")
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
    shutil.rmtree(out, ignore_errors=True)
    os.makedirs(staging, exist_ok=True)
    os.replace(staging, out)
    return copied


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print("usage: python -m rodrun.kernels.prebuild OUT SPEC [SPEC ...]", file=sys.stderr)
        return 2
    from ..errors import RodrunError

    try:
        files = prebuild(argv[0], argv[1:])
    except (RodrunError, OSError) as err:  # a spec that does not load, OUT not writable: one line
        print(f"rodrun.kernels.prebuild: {err}", file=sys.stderr)
        return 1
    size = sum(os.path.getsize(os.path.join(argv[0], f)) for f in files)
    print(f"rodrun: {len(files)} prebuilt kernel files ({size / 1e6:.1f} MB) in {argv[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
