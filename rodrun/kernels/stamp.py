"""The freshness stamp of rodrun's compiled code and the machine it is built on, without numba.

Kept free of numba and of the package's imports so that the build backend (buildtools/rodrun_build.py)
can load this file by its path and tell, before it asks pip for a build environment, whether the kernels
built at install are up to date. :mod:`rodrun.kernels._jit` stamps numba's cache with
:func:`kernels_stamp`.
"""

from __future__ import annotations

import hashlib
import os
import platform

PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # rodrun/
#: in the prebuilt directory: what its kernels were built for (:func:`built_record`; a second install of the
#: same source on the same machine, e.g. the README's two commands, reuses them)
MANIFEST = "built-for.json"

#: sources that mention jit but hold no compiled code: the prebuild only runs a compile (editing it must not
#: make every cached and prebuilt kernel stale)
NOT_KERNEL_SOURCES = (os.path.join("kernels", "prebuild.py"),)


def kernel_sources(package_dir: str = PACKAGE_DIR) -> list[str]:
    """The package's source files with compiled code (those that mention ``jit``), sorted."""
    out = []
    for root, dirs, files in os.walk(package_dir):
        dirs[:] = sorted(d for d in dirs if not d.startswith((".", "__")))
        for name in sorted(files):
            path = os.path.join(root, name)
            if name.endswith(".py") and os.path.relpath(path, package_dir) not in NOT_KERNEL_SOURCES:
                with open(path, "rb") as f:
                    if b"jit" in f.read():
                        out.append(path)
    return out


def kernels_stamp(package_dir: str = PACKAGE_DIR) -> str:
    """One freshness stamp for every compiled kernel of the package: a hash of all of kernel_sources().

    numba stamps a cached function with its own file only, but its machine code contains the kernels
    it calls from other files (the stepper contains the rods' kernels, the spatial steps the spatial
    factorization): with per-file stamps, editing a callee leaves its callers' cached code stale (a
    silent mismatch between compiled and uncompiled results)."""
    digest = hashlib.sha256()
    for path in kernel_sources(package_dir):
        digest.update(os.path.relpath(path, package_dir).encode())
        with open(path, "rb") as f:
            digest.update(f.read())
    return digest.hexdigest()


def host_id() -> str:
    """This machine's CPU as the OS describes it (architecture; the first processor's model name and feature
    flags in /proc/cpuinfo, where there is one), hashed: what numba's CPU name and features are derived from,
    read without numba."""
    parts = [platform.machine()]
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if not line.strip():
                    break  # the first processor only
                key = line.split(":", 1)[0].strip()
                if key in ("model name", "flags", "Features", "CPU implementer", "CPU part"):
                    parts.append(line.strip())
    except OSError:
        pass
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def built_record(specs: list[str], numba_version: str | None, package_dir: str = PACKAGE_DIR) -> dict:
    """What kernels built here from ``specs`` (paths) with that numba are built for, as far as it is known
    without numba: the kernel sources' stamp, numba's version, :func:`host_id` and the specs' contents
    (rodrun.kernels.prebuild adds numba's own CPU description)."""
    contents = []
    for spec in specs:
        with open(spec, encoding="utf-8") as f:
            contents.append(f.read())
    return {"stamp": kernels_stamp(package_dir), "numba": numba_version, "host": host_id(), "specs": contents}
