"""The paper's experiment (section IV) as a library value, for tests and benchmarks.

Tables I and II; base at the origin with theta_0 = pi/2 (tip at (0, 0.275));
actuators on the tip link (tau_1) and the midpoint link (tau_2); plant density
x1.1, stiffness and damping x0.9; plant straight at rest; observer an arc with
tip angle 0.3 rad at rest; tip-only sensing, noiseless, continuous control.
``configs/circle.yaml`` and ``configs/line.yaml`` encode the same set-up.
"""

from __future__ import annotations

from dataclasses import replace

from .experiment import Arc, ControllerParams, Experiment, ObserverParams, OuterLoop, SlidingMode, Straight
from .model import RodParams
from .references import Circle, Line

SMC = SlidingMode(alpha=40.0, k=80.0, c=40.0, smoothing="erf")  # Table II


def mismatched_plant(model: RodParams, density: float = 1.1, stiffness: float = 0.9, damping: float = 0.9) -> RodParams:
    return model.replace(rhoA=model.rhoA * density, rhoI=model.rhoI * density, EI=model.EI * stiffness, BI=model.BI * damping)


def paper_experiment(
    task: str = "circle",
    N: int = 20,
    outer: OuterLoop = SMC,
    mismatch: bool = True,
    duration: float = 2.0,
    dt: float = 1e-4,
    **controller,
) -> Experiment:
    """The paper's circle or line task with an N-link model (actuators on links N and N/2)."""
    model = RodParams(N=N, actuators=(N, max(N // 2, 1)))
    plant = mismatched_plant(model) if mismatch else model
    if task == "circle":
        ref = Circle(center=(0.0, 0.24), radius=0.03, frequency=5.0)
    elif task == "line":
        ref = Line(center=(0.0, 0.24), amplitude=0.03, frequency=5.0)
    else:
        raise ValueError(f"task must be 'circle' or 'line', got {task!r}")
    return Experiment(
        model=model,
        plant=plant,
        reference=ref,
        controller=ControllerParams(outer=outer, beta=0.1, **controller),
        observer=ObserverParams(Lp=0.5, Ld=0.1, sensed_nodes=(N,)),
        plant_initial=Straight(),
        observer_initial=Arc(tip_angle=0.3),
        duration=duration,
        dt=dt,
    )


__all__ = ["SMC", "mismatched_plant", "paper_experiment", "replace"]
