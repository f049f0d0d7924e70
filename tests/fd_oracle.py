"""Central finite differences as the independent check of a reference's analytic derivatives.

Shared by the planar and spatial reference tests (imported as ``from fd_oracle import ...``: pytest puts
tests/ on sys.path). The tolerances and their error budgets are stated by the tests that call these.
"""

from __future__ import annotations

import numpy as np
from numpy.testing import assert_allclose


def central_difference(f, t: float, h: float) -> np.ndarray:
    return (f(t + h) - f(t - h)) / (2.0 * h)


def assert_derivatives_match_central_differences(ref, times: np.ndarray, h: float, rel: float) -> None:
    """r_dot vs the central FD of r, r_ddot vs the central FD of r_dot (both through ``evaluate``), to
    ``rel`` times each derivative's largest magnitude over ``times`` (at least 1e-3)."""
    pos = lambda t: ref.evaluate(t)[0]  # noqa: E731
    vel = lambda t: ref.evaluate(t)[1]  # noqa: E731
    _, r_dot, r_ddot = ref.evaluate_many(times)
    fd_dot = np.array([central_difference(pos, t, h) for t in times])
    fd_ddot = np.array([central_difference(vel, t, h) for t in times])
    assert_allclose(fd_dot, r_dot, rtol=0, atol=rel * max(np.abs(r_dot).max(), 1e-3))
    assert_allclose(fd_ddot, r_ddot, rtol=0, atol=rel * max(np.abs(r_ddot).max(), 1e-3))


def fd_error_slopes(ref, times: np.ndarray, hs: np.ndarray) -> np.ndarray:
    """log-log slopes of max |FD(r_dot) - r_ddot| over the inner ``times`` against the steps ``hs``."""
    errors = []
    for h in hs:
        errors.append(max(np.abs(central_difference(lambda s: ref.evaluate(s)[1], t, h) - ref.evaluate(t)[2]).max()
                          for t in times[1:-1]))
    return np.diff(np.log(errors)) / np.diff(np.log(hs))
