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
