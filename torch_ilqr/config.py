"""Structured-config schemas for the Hydra apps in ``experiments/`` (values live in ``conf/``).

``register_configs()`` stores them in Hydra's ConfigStore: the app schema as
``experiment_schema`` (which types the solver, rom and logger groups) and one schema per option
of the ``system`` group, so a wrong type or an unknown key fails with Hydra's own message.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING

from torch_ilqr.config_beyond import (
    CoarseToFineConfig,
    FeedbackConfig,
    MPCConfig,
    RobustnessConfig,
)
from torch_ilqr.config_scaling import ScalingConfig


@dataclass
class PendulumConfig:
    name: str = "pendulum"
    mass: float = 1.0
    length: float = 1.0
    gravity: float = 9.8
    friction: float = 0.01
    dt: float = 0.01
    horizon: int = 100
    method: str = "euler"
    r: float = 1e-5
    x0: list[float] = field(default_factory=lambda: [math.pi, 0.0])
    target: list[float] = field(default_factory=lambda: [0.0, 0.0])


@dataclass
class TwoLinkArmConfig:
    name: str = "two_link_arm"
    dt: float = 0.01
    horizon: int = 100
    method: str = "rk4"
    r: float = 1e-5
    x0: list[float] = field(default_factory=lambda: [math.pi / 4, math.pi / 2, 0.0, 0.0])
    target: list[float] = field(default_factory=lambda: [math.pi / 2, math.pi / 4])


@dataclass
class BurgersConfig:
    name: str = "burgers"
    n: int = 101
    m: int = 5
    viscosity: float = 5e-4
    z0: str = "sin"
    input_matrix: str = "point_sampled"
    dt: float = 0.01
    horizon: int = 500
    method: str = "backward_euler"
    state_weight: float = 1.0
    input_weight: float = 1000.0


@dataclass
class SolverConfig:
    name: str = "thesis"
    tol: float = 3e-5
    max_iter: int = 500
    line_search: bool = False
    regularization: float = 0.0
    num_starts: int = 0          # extra random initial controls, solved with the zero one
    start_scale: float = 0.1     # their standard deviation
    linearization: str = "consistent"  # or "thesis" (ablation: A = I + dt f_x, B_k = B)
    progress: bool = True


@dataclass
class RomConfig:
    method: str = "none"         # none, bt, lqgbt, or both
    order: int = 5
    orders: list[int] = field(default_factory=list)  # solved as one batch when given


@dataclass
class LoggerConfig:
    tensorboard: bool = True
    per_member: int = 8          # log each member's cost when the batch is this small
    figures: bool = True


@dataclass
class OpenLoopConfig:
    amplitude: float = 0.1       # u_i(t) = amplitude * sin(i t)
    figure_order: int = 5        # the ROM shown in Figs. 4.5-4.6


@dataclass
class ClosedLoopConfig:
    fom_baseline: bool = True    # also run iLQR on the full model
    fom_max_iter: int = 100


@dataclass
class ExperimentConfig:
    system: Any = MISSING
    solver: SolverConfig = field(default_factory=SolverConfig)
    rom: RomConfig = field(default_factory=RomConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    open_loop: OpenLoopConfig = field(default_factory=OpenLoopConfig)
    closed_loop: ClosedLoopConfig = field(default_factory=ClosedLoopConfig)
    feedback: FeedbackConfig = field(default_factory=FeedbackConfig)
    mpc: MPCConfig = field(default_factory=MPCConfig)
    robustness: RobustnessConfig = field(default_factory=RobustnessConfig)
    coarse_to_fine: CoarseToFineConfig = field(default_factory=CoarseToFineConfig)
    seed: int = 0
    dtype: str = "float64"
    device: str = "cpu"
    threads: int = 0             # torch.set_num_threads when > 0
    scaling: ScalingConfig | None = None  # only the scaling app's (torch_ilqr.config_scaling)


# the system group's options differ in type, so each carries its own schema
SYSTEM_SCHEMAS = {"pendulum": PendulumConfig, "two_link_arm": TwoLinkArmConfig,
                  "burgers": BurgersConfig}


def register_configs() -> None:
    """Store the schemas in Hydra's ConfigStore (idempotent)."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="experiment_schema", node=ExperimentConfig)
    for name, node in SYSTEM_SCHEMAS.items():
        cs.store(group="system", name=f"{name}_schema", node=node)
