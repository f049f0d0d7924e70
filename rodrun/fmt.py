"""Numbers in messages: sample times without float noise ("0.1999 s", not "0.19990000000000002 s")."""

from __future__ import annotations

import math


def seconds(t: float) -> str:
    """A time in s for a message: rounded to 1 ns (the MCAP log's time resolution, so no logged
    digit is lost) and printed with up to 12 significant digits, e.g. ``0.1999 s``."""
    t = float(t)
    if not math.isfinite(t):
        return f"{t} s"
    return f"{round(t, 9):.12g} s"
