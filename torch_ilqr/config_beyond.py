"""Config sections of the beyond-the-thesis apps (feedback, MPC, robustness, coarse-to-fine).

They are fields of ``torch_ilqr.config.ExperimentConfig`` (``feedback``, ``mpc``,
``robustness``, ``coarse_to_fine``); values live in ``conf/burgers_feedback.yaml``,
``conf/burgers_robustness.yaml`` and ``conf/coarse_to_fine.yaml``.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class FeedbackConfig:
    sweep_max_iter: int = 100    # iLQR cap for the solves of the rom.orders sweep
    # how feedback and MPC read the FOM state in ROM coordinates: "galerkin" z = Wᵀx, or
    # "least_squares" z = argmin_z ‖x − V z‖_Q = (VᵀQV)⁺ VᵀQ x (Q: the FOM's state weight)
    restriction: str = "galerkin"


@dataclass
class MPCConfig:
    enabled: bool = True
    interval: int = 25           # M: plant steps between re-solves
    horizon: int | None = 50     # window length; None: to the end of the task
    feedback: bool = False       # apply the plan's LQR gains between re-solves
    resolve_max_iter: int | None = 1  # per MPC solve, the first (from the offline plan)
    # included; 1 = one Gauss-Newton step per solve; None: solver.max_iter
    pad: str = "hold"            # how a fixed window's shifted warm start is extended
    sweep: bool = False          # also run MPC for every order of rom.orders (one batch)


@dataclass
class RobustnessConfig:
    seeds: int = 16              # members of each scenario's batch
    scenarios: list[str] = field(default_factory=lambda: ["initial", "noise", "mismatch"])
    initial_scale: float = 0.05  # smooth perturbation of z0: Σ_k≤modes a_k sin + b_k cos
    initial_modes: int = 3
    noise_scale: float = 0.002   # std of i.i.d. actuator noise per step and input
    viscosity_range: list[float] = field(default_factory=lambda: [0.5, 2.0])  # FOM ε / ε,
    # log-uniform


@dataclass
class CoarseToFineConfig:
    horizons: list[int] = field(default_factory=lambda: [50, 500])  # Burgers grids, coarse first
    interpolation: str = "zoh"   # or linear
    fom: bool = True             # also iLQR on the FOM, directly and coarse-to-fine
    toy_horizons: list[int] = field(default_factory=lambda: [5, 10, 20, 50, 100])
    toy_coarse: list[int] = field(default_factory=lambda: [2, 5])
    toy_tol: float = 1.0e-6
    toy_max_iter: int = 1000
    pendulum_horizons: list[int] = field(default_factory=lambda: [10, 25, 50, 100, 200, 400])
