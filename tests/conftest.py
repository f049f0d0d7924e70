"""Shared test fixtures: loud floating point and a seeded generator (STYLE.md, item 9)."""

from __future__ import annotations

import numpy as np
import pytest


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
