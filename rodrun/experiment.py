"""Typed, frozen description of one closed-loop experiment (the library's input).

``rodrun.spec`` maps a YAML spec onto these; ``rodrun.sim.simulate`` consumes
them. Everything is plain data: no behaviour lives here except validation.
Units are SI, angles in radians; links 1..N and nodes 0..N as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Union

from .model import RodParams


# ---------------------------------------------------------------- initial state
@dataclass(frozen=True)
class Straight:
    """theta_i = theta_0 for all links, at rest."""


@dataclass(frozen=True)
class Arc:
    """Constant-curvature arc: theta_i - theta_0 = tip_angle * (i - 1)/(N - 1) (rad)."""

    tip_angle: float
    theta_dot: tuple[float, ...] | None = None  # (N,) rad/s, None = at rest


@dataclass(frozen=True)
class Explicit:
    """Explicit link angles (N,) rad and rates (N,) rad/s (None = at rest)."""

    theta: tuple[float, ...]
    theta_dot: tuple[float, ...] | None = None


InitialCondition = Union[Straight, Arc, Explicit]


# ------------------------------------------------------------------- controller
@dataclass(frozen=True)
class PD:
    """Linear outer loop with acceleration feed-forward, eq. (14)."""

    kp: float  # 1/s^2
    kd: float  # 1/s


Smoothing = Literal["erf", "tanh", "sat", "none"]


@dataclass(frozen=True)
class SlidingMode:
    """Sliding-mode outer loop, eq. (15): a = r_dd - alpha e_dot - k sgn_c(e_dot + alpha e)."""

    alpha: float  # 1/s
    k: float  # m/s^2
    c: float  # s/m, steepness of the smoothed sgn
    smoothing: Smoothing = "erf"


OuterLoop = Union[PD, SlidingMode]


@dataclass(frozen=True)
class Output:
    """y = C q. kind: 'tip_position' (m=2), 'node_position' (m=2, node given),
    'tip_pose' (tip x, y and tip-link angle, m=3)."""

    kind: Literal["tip_position", "node_position", "tip_pose"] = "tip_position"
    node: int | None = None  # for node_position, 1..N of the model

    @property
    def m(self) -> int:
        return 3 if self.kind == "tip_pose" else 2


Linearization = Literal["consistent", "instantaneous"]


@dataclass(frozen=True)
class ControllerParams:
    outer: OuterLoop
    output: Output = Output()
    beta: float = 0.1  # damping of the pseudo-inverse, eq. (13)
    rate_hz: float | None = None  # None = every plant step (continuous-time setting)
    torque_limit: tuple[float, ...] | None = None  # N m per actuator (m,), None = unlimited
    actuator_lag: float | None = None  # s, first-order lag time constant; None = none
    linearization: Linearization = "consistent"  # ydd0, J from the integrator step or eq. (12) as is


@dataclass(frozen=True)
class ObserverParams:
    """Force-based observer, eq. (16)."""

    Lp: float = 0.5  # N/m
    Ld: float = 0.1  # N s/m
    sensed_nodes: tuple[int, ...] = ()  # model node numbers 1..N; () = tip only


@dataclass(frozen=True)
class SensorParams:
    """Position/velocity sensors on the plant's nodes (at the same arc-length as the model's)."""

    position_noise: float = 0.0  # m, std per channel
    velocity_noise: float = 0.0  # m/s, std per channel
    rate_hz: float | None = None  # None = every control tick; else sample-and-hold


@dataclass(frozen=True)
class Disturbance:
    """A constant force (N) on plant node `node` (0..N, plant numbering) for t in [t_start, t_end)."""

    node: int
    force: tuple[float, float]
    t_start: float
    t_end: float


@dataclass(frozen=True)
class Experiment:
    model: RodParams
    plant: RodParams
    reference: object  # a rodrun.references.Reference
    controller: ControllerParams
    observer: ObserverParams = ObserverParams()
    sensors: SensorParams = SensorParams()
    plant_initial: InitialCondition = Straight()
    observer_initial: InitialCondition = Straight()
    disturbances: tuple[Disturbance, ...] = ()
    duration: float = 2.0  # s
    dt: float = 1e-4  # s, plant step
    method: str = "ros2"  # integrator name (rodrun.integrate.METHODS)
    seed: int = 0
    divergence_bound: float = 1e5  # |theta_dot| (rad/s) beyond which the run is "diverged"
    log_every: int = 1  # record every k-th control tick
