"""The kernels built at install (issue 17 item 6): rodrun.kernels.prebuild, the lookup in
rodrun.kernels._jit, and the build backend that runs it (buildtools/rodrun_build.py)."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import os
import pickle
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from rodrun import kernels

ROOT = Path(__file__).resolve().parent.parent
CIRCLE = str(ROOT / "configs" / "circle.yaml")

pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason="RODRUN_NO_JIT: nothing is compiled")


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "RODRUN_NO_JIT", "RODRUN_PREBUILT_DIR")}
    return {**env, **{k: str(v) for k, v in extra.items()}}


def _rewrite_indexes(src: Path, dst: Path, change) -> None:
    """A copy of the prebuilt directory src whose index files hold change(stamp, overloads)."""
    shutil.copytree(src, dst)
    for index in dst.rglob("*.nbi"):
        with open(index, "rb") as f:
            version = pickle.load(f)
            stamp, overloads = pickle.loads(f.read())
        stamp, overloads = change(stamp, overloads)
        with open(index, "wb") as f:
            pickle.dump(version, f, protocol=-1)
            f.write(pickle.dumps((stamp, overloads), protocol=-1))


# the child of the test below: the circle's closed loop with the prebuilt kernels, then the lookup itself
_CHILD = r"""
import importlib, json, sys
import numpy as np
from numba.core import event
from rodrun.spec import load_spec
from rodrun.stepper import prepare, advance_ticks

jit = importlib.import_module("rodrun.kernels._jit")
compiled = []

class Compiles(event.Listener):
    def on_start(self, ev):
        compiled.append(ev.data["dispatcher"].py_func.__qualname__)

    def on_end(self, ev):
        pass

event.register("numba:compile", Compiles())
plan = prepare(load_spec(sys.argv[1]))
rows = plan.recorded_ticks(0, 200)
blocks = []
for eng in (plan.engine(), plan.engine(compiled=False)):
    out, t = np.zeros((rows, plan.layout.width)), np.zeros(rows)
    done = eng.advance(0, 200, t, out)
    blocks.append((done.ticks, done.status, out.tobytes(), t.tobytes()))
sig = advance_ticks.signatures[0]
found = {}
for name in sys.argv[2:]:
    jit.PREBUILT_DIR = name
    cache = jit._kernel_cache_class()(advance_ticks.py_func)
    found[name] = cache._load_prebuilt(sig, advance_ticks.targetctx) is not None
print(json.dumps({"compiled": compiled, "same": blocks[0] == blocks[1], "ticks": blocks[0][0], "found": found}))
"""


def test_kernels_built_at_install_load_without_compiling_and_only_where_they_match(tmp_path):
    """The prebuild compiles the circle's closed loop into its own empty cache and copies it out; a run with
    an empty user cache then compiles nothing and computes what the uncompiled engine computes, bit for
    bit, and writes nothing to the prebuilt directory. The lookup uses numba's index key and rodrun's
    source stamp: an index of another source (stamp) or another CPU (the key's CPU name) is not used."""
    out = tmp_path / "prebuilt"
    built = subprocess.run([sys.executable, "-m", "rodrun.kernels.prebuild", str(out), CIRCLE], cwd=tmp_path,
                           env=_env(NUMBA_CACHE_DIR=tmp_path / "build"), capture_output=True, text=True, timeout=900)
    assert built.returncode == 0, built.stderr
    assert "prebuilt kernel files" in built.stdout
    indexes = sorted(str(p.relative_to(out)) for p in out.rglob("*.nbi"))
    assert any(p.startswith("stepper.advance_ticks-") for p in indexes), indexes
    assert any(p.startswith(os.path.join("kernels", "planar.")) for p in indexes), indexes
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    again = subprocess.run([sys.executable, "-m", "rodrun.kernels.prebuild", str(out), CIRCLE], cwd=tmp_path,
                           env=_env(NUMBA_CACHE_DIR=tmp_path / "again"), capture_output=True, text=True, timeout=900)
    assert again.returncode == 0 and "up to date: kept" in again.stdout, again.stderr  # built for the same
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*")} == before

    other_source = tmp_path / "other-source"
    _rewrite_indexes(out, other_source, lambda stamp, ov: ("another source", ov))
    other_cpu = tmp_path / "other-cpu"
    _rewrite_indexes(out, other_cpu, lambda stamp, ov: (stamp, {(k[0], (k[1][0], "another-cpu", k[1][2]), *k[2:]): v
                                                                for k, v in ov.items()}))
    run = subprocess.run([sys.executable, "-c", _CHILD, CIRCLE, str(out), str(other_source), str(other_cpu)],
                         cwd=tmp_path, env=_env(NUMBA_CACHE_DIR=tmp_path / "user", RODRUN_PREBUILT_DIR=out),
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout.strip().splitlines()[-1])
    assert got["compiled"] == []
    assert got["ticks"] == 200 and got["same"]
    assert got["found"] == {str(out): True, str(other_source): False, str(other_cpu): False}
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*")} == before


def test_a_prebuild_is_up_to_date_only_for_the_same_source_numba_cpu_and_specs(tmp_path):
    from rodrun.kernels import prebuild

    spec = tmp_path / "circle.yaml"
    shutil.copy(CIRCLE, spec)
    (tmp_path / "out").mkdir()
    manifest = tmp_path / "out" / prebuild.MANIFEST
    assert not prebuild.up_to_date(str(tmp_path / "out"), [str(spec)])  # no manifest
    now = prebuild.built_for([str(spec)])
    assert now["stamp"] == sys.modules["rodrun.kernels._jit"].kernels_stamp() and now["cpu"][1]
    manifest.write_text(json.dumps(now))
    assert prebuild.up_to_date(str(tmp_path / "out"), [str(spec)])
    for key, value in (("stamp", "another source"), ("numba", "0.1"), ("cpu", ["x", "another-cpu", ""])):
        manifest.write_text(json.dumps({**now, key: value}))
        assert not prebuild.up_to_date(str(tmp_path / "out"), [str(spec)]), key
    manifest.write_text(json.dumps(now))
    spec.write_text(spec.read_text() + "\n# edited\n")
    assert not prebuild.up_to_date(str(tmp_path / "out"), [str(spec)])
    manifest.write_text("{not json")
    assert not prebuild.up_to_date(str(tmp_path / "out"), [str(spec)])


def test_prebuild_of_a_spec_that_does_not_load_fails_in_one_line(tmp_path):
    out = tmp_path / "prebuilt"
    res = subprocess.run([sys.executable, "-m", "rodrun.kernels.prebuild", str(out), str(tmp_path / "none.yaml")],
                         env=_env(NUMBA_CACHE_DIR=tmp_path / "build"), capture_output=True, text=True, timeout=300)
    assert res.returncode == 1
    want = f"rodrun.kernels.prebuild: spec '{tmp_path / 'none.yaml'}': cannot read: file not found"
    assert res.stderr.strip().splitlines() == [want]
    assert not out.exists()


def _backend():
    pytest.importorskip("setuptools")
    spec = importlib.util.spec_from_file_location("rodrun_build", ROOT / "buildtools" / "rodrun_build.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_build_backend_asks_for_what_the_prebuild_imports(monkeypatch):
    """The build environment gets numpy, numba, scipy, pydantic and pyyaml (what compiling imports): pinned to
    the versions installed where rodrun is installed (here: this environment), else the project's own
    requirement strings; none with RODRUN_PREBUILD=0. The specs it builds exist."""
    backend = _backend()
    with open(ROOT / "pyproject.toml", "rb") as f:
        deps = tomllib.load(f)["project"]["dependencies"]
    names = ("numpy", "numba", "scipy", "pydantic", "pyyaml")
    project = {d.split(">")[0].split("=")[0].split("<")[0].strip().lower(): d for d in deps}
    monkeypatch.delenv("RODRUN_PREBUILD", raising=False)
    monkeypatch.setattr(backend, "_up_to_date", lambda: False)
    assert backend._prebuild_requires() == [f"{n}=={importlib.metadata.version(n)}" for n in project if n in names]
    monkeypatch.setattr(backend, "_installed", lambda: {"numba": "0.61.2"})  # an environment with numba only
    assert backend._prebuild_requires() == [("numba==0.61.2" if n == "numba" else project[n])
                                            for n in project if n in names]
    assert all((ROOT / s).is_file() for s in backend.PREBUILT_SPECS)
    monkeypatch.setenv("RODRUN_PREBUILD", "0")
    assert backend._prebuild_requires() == []


def test_build_backend_keeps_kernels_built_for_the_same_without_a_build_environment(tmp_path, monkeypatch):
    """The backend reads built-for.json without numba (rodrun/kernels/stamp.py by path) and agrees with the
    prebuild's own record: up to date, it asks for no build environment and runs no prebuild; another
    source stamp, host, numba version or spec text, or no record, is not up to date."""
    from rodrun.kernels import prebuild

    backend = _backend()
    monkeypatch.delenv("RODRUN_PREBUILD", raising=False)
    monkeypatch.setattr(backend, "OUT", str(tmp_path))
    built = prebuild.built_for([str(ROOT / s) for s in backend.PREBUILT_SPECS])
    assert not backend._up_to_date()  # no record
    (tmp_path / prebuild.MANIFEST).write_text(json.dumps(built))
    assert backend._up_to_date() and backend._prebuild_requires() == []
    calls = []
    monkeypatch.setattr(backend.subprocess, "run", lambda *a, **k: calls.append(a))
    backend._prebuild()
    assert calls == [] and (tmp_path / prebuild.MANIFEST).exists()
    for key, value in (("stamp", "x"), ("host", "x"), ("numba", "0.1"), ("specs", ["x"])):
        (tmp_path / prebuild.MANIFEST).write_text(json.dumps({**built, key: value}))
        assert not backend._up_to_date(), key


@pytest.mark.slow
def test_the_wheel_carries_the_kernels_built_for_this_machine(tmp_path):
    """`pip wheel .` (an isolated build environment, as `pip install .`): the wheel holds the prebuilt
    stepper; the source tree's copy is the wheel's."""
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(ROOT)],
                         env=_env(), capture_output=True, text=True, timeout=1800)
    assert res.returncode == 0, res.stderr
    (wheel,) = tmp_path.glob("rodrun-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert any(n.startswith("rodrun/prebuilt-kernels/stepper.advance_ticks-") and n.endswith(".nbi") for n in names)
    assert any(n.startswith("rodrun/prebuilt-kernels/kernels/planar.") for n in names)
