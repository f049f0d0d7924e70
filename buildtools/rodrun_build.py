"""rodrun's build backend: setuptools', and the kernels built at install (issue 17 item 6).

While pip builds the wheel (``pip install .``, ``pip install -e .``), on the machine that will run it,
``build_wheel`` and ``build_editable`` first run ``python -m rodrun.kernels.prebuild`` on PREBUILT_SPECS
in a child process with a new empty numba cache, which writes ``rodrun/prebuilt-kernels`` (package data,
so in the wheel; in the source tree for an editable install). A newcomer's first
``rodrun sim configs/circle.yaml`` then loads its machine code instead of compiling it (~30 s). The build
environment gets what compiling imports: those of the project's dependencies (pyproject.toml) named in
_PREBUILD_IMPORTS, at the versions already installed in the target environment where there are any.

RODRUN_PREBUILD=0 skips it (nothing else changes: the first run compiles). A ``rodrun/prebuilt-kernels`` built
for the same source, numba, CPU and specs is kept, without a build environment for it (the README's second
install costs what it did before the prebuild). A prebuild that
fails warns and leaves no ``rodrun/prebuilt-kernels``; the install goes on.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import tomllib

from setuptools import build_meta as _setuptools
from setuptools.build_meta import (  # noqa: F401 (the rest of the backend is setuptools')
    build_sdist,
    get_requires_for_build_sdist,
    prepare_metadata_for_build_editable,
    prepare_metadata_for_build_wheel,
)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "rodrun", "prebuilt-kernels")
#: the experiments whose closed loops are built at install: the README's first command's
PREBUILT_SPECS = ("configs/circle.yaml",)
#: the distributions the kernels' compile imports (rodrun.stepper and rodrun.spec), as pyproject.toml names them
_PREBUILD_IMPORTS = ("numpy", "numba", "scipy", "pydantic", "pyyaml")


def _enabled() -> bool:
    return os.environ.get("RODRUN_PREBUILD", "").strip() != "0"


def _installed() -> dict[str, str]:
    """name -> version of the distributions in the environment being installed into (pip's build environment
    runs this interpreter, whose sysconfig paths are that environment's, with its site-packages off sys.path)."""
    paths = sysconfig.get_paths()
    dists = importlib.metadata.distributions(path=sorted({paths["purelib"], paths["platlib"]}))
    return {d.metadata["Name"].lower(): d.version for d in dists if d.metadata["Name"]}


def _prebuild_requires() -> list[str]:
    """The project's requirements (pyproject.toml) of the distributions in _PREBUILD_IMPORTS, each pinned to the
    version already installed where rodrun is being installed (which pip keeps when it satisfies rodrun's
    requirement): numba's cache index is per numba version, so kernels built with another would not load."""
    if not _enabled() or _up_to_date():
        return []
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        deps = tomllib.load(f)["project"]["dependencies"]
    installed = _installed()
    out = []
    for dep in deps:
        name = re.match(r"[A-Za-z0-9_.-]+", dep).group(0).lower()
        if name in _PREBUILD_IMPORTS:
            out.append(f"{name}=={installed[name]}" if name in installed else dep)
    return out


def _up_to_date() -> bool:
    """Whether rodrun/prebuilt-kernels was built for this source, this machine, the specs and the numba installed
    where rodrun is being installed (its built-for.json, rodrun.kernels.prebuild): then neither a build
    environment with numba nor a compile is needed. Read without numba (rodrun/kernels/stamp.py by its path)."""
    try:
        spec = importlib.util.spec_from_file_location("_rodrun_stamp", os.path.join(ROOT, "rodrun", "kernels",
                                                                                     "stamp.py"))
        stamp = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(stamp)
        with open(os.path.join(OUT, stamp.MANIFEST), encoding="utf-8") as f:
            built = json.load(f)
        now = stamp.built_record([os.path.join(ROOT, name) for name in PREBUILT_SPECS], _installed().get("numba"),
                                 os.path.join(ROOT, "rodrun"))
        return {key: built.get(key) for key in now} == now
    except (OSError, ValueError, AttributeError):
        return False


def _prebuild() -> None:
    """rodrun/prebuilt-kernels from PREBUILT_SPECS, compiled in a child process into an empty numba cache."""
    if not _enabled():
        return
    if _up_to_date():
        print("rodrun: the kernels built at install are up to date: kept", file=sys.stderr)
        return
    env = {k: v for k, v in os.environ.items() if k not in ("RODRUN_NO_JIT", "RODRUN_PREBUILT_DIR")}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (ROOT, os.environ.get("PYTHONPATH", "")) if p)
    with tempfile.TemporaryDirectory(prefix="rodrun-prebuild-") as cache:
        env["NUMBA_CACHE_DIR"] = cache
        cmd = [sys.executable, "-m", "rodrun.kernels.prebuild", OUT, *PREBUILT_SPECS]
        print("rodrun: building the kernels of " + ", ".join(PREBUILT_SPECS) + " (a minute or so)", file=sys.stderr)
        done = subprocess.run(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    print(done.stdout.strip(), file=sys.stderr)
    if done.returncode != 0:
        shutil.rmtree(OUT, ignore_errors=True)
        print("rodrun: warning: the kernels were not built at install (the first run compiles them)",
              file=sys.stderr)


def get_requires_for_build_wheel(config_settings=None):
    return _setuptools.get_requires_for_build_wheel(config_settings) + _prebuild_requires()


def get_requires_for_build_editable(config_settings=None):
    return _setuptools.get_requires_for_build_editable(config_settings) + _prebuild_requires()


def build_wheel(wheel_directory, config_settings=None, metadata_directory=None):
    _prebuild()
    return _setuptools.build_wheel(wheel_directory, config_settings, metadata_directory)


def build_editable(wheel_directory, config_settings=None, metadata_directory=None):
    _prebuild()
    return _setuptools.build_editable(wheel_directory, config_settings, metadata_directory)
