"""Compiled (numba) kernels of rodrun's numerical core: the one implementation, arrays in, arrays out.

- :mod:`.planar`: the planar rod (O(N) KKT factor/solve of eq. (11), right-hand sides, node
  kinematics, ROS2 and Euler steps, their output sensitivities, fixed-step time loops) and its
  kernel set of the rod-kernel contract;
- :mod:`.rods`: the rod-kernel contract the closed-loop stepper calls (docs/architecture.md);
- :mod:`.control`: outer loops, smoothed sgn, damped pseudo-inverse, observer forces;
- :mod:`._jit`: numba on/off (``RODRUN_NO_JIT=1``), the disk cache (``CACHE_DIR``), and
  :func:`uncompiled`, the same kernels as plain Python (``engine="python"``).

The names below are the planar kernels, as ``rodrun.kernels`` has always exported them.
"""

from ._jit import CACHE_DIR, ENABLED, jit as _jit, jit_inline as _jit_inline, uncompiled  # noqa: F401
from ._jit import jit_internal as _jit_internal  # noqa: F401
from .planar import *  # noqa: F401,F403
from .planar import (  # noqa: F401 (private names used by rodrun.model / rodrun.integrate and tests)
    _factor,
    _mass_times,
    _rhs,
    _solve,
    _trig,
)
