"""The paper's experiment (section IV) as a library value, for tests and benchmarks.

The defaults of :class:`rodrun.experiment.Experiment` are the paper's set-up
(Tables I and II; base at the origin with theta_0 = pi/2, tip at (0, 0.275);
actuators on the tip link (tau_1) and the midpoint link (tau_2); plant straight
at rest; observer an arc with tip angle 0.3 rad at rest; tip-only noiseless
sensing, continuous control). This module adds only the 10 % plant mismatch
(density x1.1, stiffness and damping x0.9) and the choice of task, exactly as
``configs/circle.yaml`` and ``configs/line.yaml`` do.
"""

from __future__ import annotations

from typing import Any

from .experiment import Experiment

MISMATCH = {"density": 1.1, "stiffness": 0.9, "damping": 0.9}  # sec. IV


def paper_experiment(
    task: str = "circle",
    N: int = 20,
    outer: Any = None,
    mismatch: bool = True,
    duration: float = 2.0,
    dt: float = 1e-4,
    **controller: Any,
) -> Experiment:
    """The paper's circle or line task with an N-link model (actuators on the tip and mid links).

    outer: an outer loop (rodrun.control.SlidingMode / PD; default: the paper's sliding mode);
    controller: further rodrun.experiment.Controller fields (rate_hz, torque_limit, ...).
    """
    if task not in ("circle", "line"):
        raise ValueError(f"task must be 'circle' or 'line', got {task!r}")
    return Experiment.model_validate({
        "name": task,
        "model": {"N": N},
        "plant": {"scale": MISMATCH if mismatch else {}},
        "controller": {**({"outer": outer} if outer is not None else {}), **controller},
        "reference": {"kind": task},
        "sim": {"duration": duration, "dt": dt},
    })


__all__ = ["MISMATCH", "paper_experiment"]
