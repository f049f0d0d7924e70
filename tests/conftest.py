"""Shared test fixtures: loud floating point and a seeded generator (STYLE.md, item 9)."""

from __future__ import annotations

import os

# One BLAS thread unless the caller says otherwise: the tests' matrices are small, and
# on the shared 2-core machine OpenBLAS' thread pool makes a 200 x 200 solve ~30x slower.
# (Must happen before numpy is imported.)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture(autouse=True)
def loud_numerics():
    """Make NaN-producing, dividing-by-zero and overflowing numpy operations raise.

    Underflow stays silent: LAPACK/scipy internals and exp/erf tails underflow
    harmlessly to zero.
    """
    with np.errstate(divide="raise", over="raise", invalid="raise", under="ignore"):
        yield


@pytest.fixture
def rng() -> np.random.Generator:
    """A freshly seeded generator per test, so every test is reproducible alone."""
    return np.random.default_rng(20240611)


# ----------------------------------------------------------- helpers shared by the test modules
# (imported as ``from conftest import ...``: pytest puts tests/ on sys.path, as for metrics_oracle)
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CIRCLE = ROOT / "configs" / "circle.yaml"
# the subprocesses import THIS checkout's rodrun, whatever checkout the editable install points at
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}


def rodrun(*args, cwd: Path, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    """A real `python -m rodrun` process (its own signal handlers, exit code and streams)."""
    kw.setdefault("env", ENV)
    return subprocess.run([sys.executable, "-m", "rodrun", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, **kw)


def popen(*args, cwd: Path, **kw) -> subprocess.Popen:
    """A `python -m rodrun` process still running (to signal, kill or read it line by line)."""
    return subprocess.Popen([sys.executable, "-m", "rodrun", *map(str, args)], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV, **kw)


def invoke(*args, env: dict | None = None):
    """The CLI in this process (typer's CliRunner): the same one-line errors, without a process start."""
    from typer.testing import CliRunner

    from rodrun.cli import app

    return CliRunner().invoke(app, [str(a) for a in args], env=env, catch_exceptions=False)


def one_line(stderr: str, *needles: str) -> str:
    """The single stderr line of a refused input, holding every needle (no traceback)."""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]
