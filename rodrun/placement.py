"""Placements: where on a rod an actuator, sensor, output or load sits, as a link/node number.

A placement is ``tip``, ``mid``, an arc-length fraction written with a decimal point (``0.5``) or an
integer link/node number (CLARIFICATIONS); :func:`place` resolves it for a rod of N links. Its own module
(below the schema and the rod kinds' spec sections) so that every section can use it without a cycle.
"""

from __future__ import annotations

import math
from typing import Any

from .errors import SpecError

PLACEMENT_HELP = "'tip', 'mid', an arc-length fraction in [0, 1] (e.g. 0.5) or a number 1..N"


def place(value: Any, N: int, where: str, lowest: int = 1) -> int:
    """A placement (see :data:`Placement`) as a link/node number in lowest..N.

    A fraction f maps to the nearest node, floor(f N + 1/2) (ties toward the tip),
    clipped to lowest..N; an integer must already lie in lowest..N.
    """
    if value == "tip":
        return N
    if value == "mid":
        value = 0.5
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"{where}: {value!r} is not a placement ({PLACEMENT_HELP})")
    if isinstance(value, float):
        if not 0.0 <= value <= 1.0:
            raise SpecError(f"{where}: fraction {value!r} is not in [0, 1] (integers are link/node numbers)")
        return int(min(max(math.floor(value * N + 0.5), lowest), N))
    if not lowest <= value <= N:
        raise SpecError(f"{where}: {value} is not in {lowest}..N = {lowest}..{N}")
    return int(value)
