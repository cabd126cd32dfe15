"""Structured-config schemas of the Hydra apps, one section per conf group (values: ``conf/``).

Groups shared by every app: ``system`` (one schema per option), ``solver``, ``rom``,
``logger``; then the sections of single apps (``open_loop``, ``closed_loop``, ``feedback``,
``mpc``, ``robustness``, ``coarse_to_fine``, ``scaling``, ``large_scale``,
``rom_comparison``, ``pde2d``).  Each app has its
own root schema (``JobConfig`` plus only the sections it reads), so a job's config and its
TensorBoard hparams hold nothing of other apps.

One defaults source per model: a system schema's fields and defaults are read from the
signature of its problem factory in ``torch_ilqr.problems`` or ``problems_fem`` (and of the
system class it forwards ``**params`` to), so ``conf/system/*.yaml`` only overrides.

``register_configs()`` stores the schemas in Hydra's ConfigStore: ``<app>_schema`` for each
root schema of ``APP_SCHEMAS`` and ``system/<name>_schema`` for each system; a wrong type or an
unknown key then fails with Hydra's own message.
"""

from __future__ import annotations

import dataclasses
import inspect
from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING

from torch_ilqr import problems, problems_fem, systems
from torch_ilqr.experiment.threads import DEFAULT_THREADS


# -- system group: schemas derived from the problem factories ------------------------------------
def _field_type(default) -> Any:
    if isinstance(default, bool):
        return bool
    if isinstance(default, int):
        return int
    if isinstance(default, float):
        return float
    if isinstance(default, str):
        return str
    if isinstance(default, (tuple, list)):
        return list[float]
    return Any


def _parameters(fn) -> list[inspect.Parameter]:
    """The keyword parameters of ``fn`` that a YAML file can set (no dtype, device, **kw)."""
    return [p for p in inspect.signature(fn).parameters.values()
            if p.kind is inspect.Parameter.KEYWORD_ONLY and p.name not in ("dtype", "device")
            or p.kind is inspect.Parameter.POSITIONAL_OR_KEYWORD and p.name != "self"]


def system_schema(name: str, factory, *forwarded) -> type:
    """A dataclass with ``name`` and one field per parameter of ``factory`` (and of the
    callables it forwards ``**params`` to), defaults taken from their signatures."""
    fields = [("name", str, field(default=name))]
    for fn in (factory, *forwarded):
        for p in _parameters(fn):
            if p.default is inspect.Parameter.empty:
                continue
            default = list(p.default) if isinstance(p.default, tuple) else p.default
            kind = _field_type(p.default)
            spec = (field(default_factory=lambda d=default: list(d)) if isinstance(default, list)
                    else field(default=default))
            fields.append((p.name, kind, spec))
    title = "".join(part.capitalize() for part in name.split("_"))
    return dataclasses.make_dataclass(f"{title}Config", fields)


PendulumConfig = system_schema("pendulum", problems.pendulum, systems.InvertedPendulum.__init__)
TwoLinkArmConfig = system_schema("two_link_arm", problems.two_link_arm,
                                 systems.TwoLinkArm.__init__)
BurgersConfig = system_schema("burgers", problems.burgers)
Burgers2dConfig = system_schema("burgers2d", problems_fem.burgers2d)
Fisher2dConfig = system_schema("fisher2d", problems_fem.fisher2d)
SYSTEM_SCHEMAS = {"pendulum": PendulumConfig, "two_link_arm": TwoLinkArmConfig,
                  "burgers": BurgersConfig, "burgers2d": Burgers2dConfig,
                  "fisher2d": Fisher2dConfig}


# -- solver, rom, logger groups -------------------------------------------------------------------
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
    time_parallel: bool = False  # multiple shooting + associative scans (docs/time_parallel.md)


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


# -- sections of single apps ----------------------------------------------------------------------
@dataclass
class OpenLoopConfig:
    amplitude: float = 0.1       # u_i(t) = amplitude * sin(i t)
    figure_order: int = 5        # the ROM shown in Figs. 4.5-4.6


@dataclass
class ClosedLoopConfig:
    fom_baseline: bool = True    # also run iLQR on the full model
    fom_max_iter: int = 100
    # the FOM baseline is stored on disk under a hash of (system, solver, fom_max_iter, dtype)
    # and read back by any later job with the same settings; false: always recompute
    fom_cache: bool = True
    fom_cache_dir: str = "${oc.env:TORCH_ILQR_CACHE,'~/.cache/torch_ilqr'}"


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


@dataclass
class ScalingConfig:
    """One job measures one point (n = system.n, N = system.horizon, B = batch) along the
    paths ``fom`` (when ``fom``) and ``bt`` / ``lqgbt`` (as rom.method says), each in a fresh
    process stopped after ``time_limit_s`` and capped at ``memory_limit_gb``."""

    fom: bool = True             # measure iLQR on the full model
    # dt = final_time / system.horizon (the same T = 5 s problem, finer in time as N grows);
    # null keeps system.dt, so that T = N dt grows with N
    final_time: float | None = 5.0
    batch: int = 1               # B: ROM initial states x0_b = (1 + batch_spread ξ_b) x0, ...
    batch_spread: float = 0.2    # ... ξ_0 = 0, ξ_b ~ U[-1, 1] (seeded), solved as one batch
    fom_max_iter: int = 500      # iteration cap of the FOM path (2-3: per-iteration time only)
    time_limit_s: float = 600.0  # a path still running then is stopped; what it did is kept
    # address-space cap of a path's process, GB; 0: the memory available at its start less
    # 1 GB, so that an allocation fails in it (status out_of_memory) on a shared machine
    memory_limit_gb: float = 0.0
    repeats: int = 3             # reduction and ROM solve repeated in their process (medians)
    fom_eval_members: int = 16   # ROM controls of at most this many members applied to the FOM
    profile: bool = False        # cProfile the FOM solve: time in linearize/backward/forward


@dataclass
class LargeScaleConfig:
    """One job measures one mesh size n = system.n: every phase of reduce-then-solve (and the
    FOM verification) with its wall and CPU time and its peak memory."""

    fom_ilqr: bool = True        # iLQR on the FOM itself as the reference ...
    fom_max_n: int = 200         # ... only while n <= fom_max_n (dense n x n Jacobians)
    feedback: bool = True        # also deploy the ROM's LQR gains on the FOM
    sample_ms: float = 10.0      # interval of the RSS sampling thread of each phase


@dataclass
class RomComparisonConfig:
    """The ROM families on Burgers (``torch_ilqr.experiment.rom_families``)."""

    methods: list[str] = field(default_factory=lambda: [
        "bt", "lqgbt", "pod", "qbbt", "opinf", "bt_ep", "lqgbt_ep", "qbbt_ep"])
    # FOM training runs for POD / OpInf: "zero" (uncontrolled), "random" (seeded piecewise-
    # constant inputs), "sine" (the thesis's test inputs: makes the open-loop test in-sample),
    # "fom_optimal" (the controls of iLQR on the FOM)
    training: list[str] = field(default_factory=lambda: ["zero", "random"])
    random_amplitude: float = 0.03  # (B is large: 0.1 held 0.5 s blows the FOM up)
    random_hold: int = 50        # steps each random level is held
    # OpInf regularizer grid: every (λ_linear, λ_quadratic) pair of these two lists is fitted
    # and the one with the smallest error on a validation trajectory is kept
    opinf_grid: list[float] = field(default_factory=lambda: [1e-4, 1e-2, 1.0, 1e2])
    opinf_quadratic_grid: list[float] = field(default_factory=lambda: [
        1e-2, 1.0, 1e2, 1e4, 1e6])
    qbbt_input_scale: float = 0.1  # γ: QB Gramians of the inputs γ u
    blowup_factor: float = 10.0  # a ROM state lifted above this x max|x_FOM| counts as blow-up
    max_iter: int = 100          # iLQR cap of the batched ROM solve


@dataclass
class LearnConfig:
    """Recover system.viscosity and system.input_weight from ROM-optimal trajectories."""

    order: int = 5               # ROM order (BT basis of the model at the initial guess)
    members: int = 4             # observed trajectories, x0_b = (1 + spread ξ_b) x0
    spread: float = 0.3
    init_viscosity_factor: float = 2.0     # ν0 / ν*
    init_input_weight_factor: float = 0.3  # ρ0 / ρ*
    optimizer: str = "lbfgs"     # or "adam"; on (log ν, log ρ)
    steps: int = 15              # optimizer steps (L-BFGS: one iteration each)
    lr: float = 0.05             # Adam's
    tol: float = 1.0e-12         # iLQR tolerance of every solve (gradients need a tight one)
    max_iter: int = 200


@dataclass
class SaturationConfig:
    """Actuator saturation (pendulum_torque_limit, burgers_saturation)."""

    u_max: float = 3.0           # pendulum: |u| <= u_max
    # burgers: u_max = fraction * max|u| of the unbounded ROM control, one batch member each
    fractions: list[float] = field(default_factory=lambda: [0.75, 0.5, 0.25, 0.1, 0.05])


@dataclass
class Pde2dConfig:
    """The 2-D finite-element pipeline (``torch_ilqr.experiment.pde2d``)."""

    # what the controllability side balances besides B: "none", "x0" (the initial state) or
    # "snapshots" (``snapshots`` states of the uncontrolled full-model rollout, x0 included)
    x0_input: str = "snapshots"
    snapshots: int = 11
    x0_scale: float = 1.0        # weight of those states against the inputs' unit impulses
    bt_num_eigs: int = 16        # eigenvalues near 0 the low-rank BT looks at first
    field_times: list[float] = field(default_factory=lambda: [0.0, 0.5, 1.0])  # seconds
    field_order: int = 0         # the ROM order of the field images; 0: the largest


# -- root schemas, one per app --------------------------------------------------------------------
@dataclass
class JobConfig:
    """What every app reads: the conf groups, the seed, dtype and thread count."""

    system: Any = MISSING
    solver: SolverConfig = field(default_factory=SolverConfig)
    rom: RomConfig = field(default_factory=RomConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    seed: int = 0
    dtype: str = "float64"
    threads: int = DEFAULT_THREADS  # intra-op threads per job; 0: library default
    resume: bool = False         # skip the job when its results.json says it finished


@dataclass
class ThesisBurgersConfig(JobConfig):
    """The Sec. 4.3 apps: burgers (main job), burgers_hsv, burgers_open_loop, ..._closed_loop."""

    open_loop: OpenLoopConfig = field(default_factory=OpenLoopConfig)
    closed_loop: ClosedLoopConfig = field(default_factory=ClosedLoopConfig)


@dataclass
class FeedbackJobConfig(JobConfig):
    closed_loop: ClosedLoopConfig = field(default_factory=ClosedLoopConfig)
    feedback: FeedbackConfig = field(default_factory=FeedbackConfig)
    mpc: MPCConfig = field(default_factory=MPCConfig)


@dataclass
class RobustnessJobConfig(FeedbackJobConfig):
    robustness: RobustnessConfig = field(default_factory=RobustnessConfig)


@dataclass
class CoarseToFineJobConfig(JobConfig):
    closed_loop: ClosedLoopConfig = field(default_factory=ClosedLoopConfig)
    feedback: FeedbackConfig = field(default_factory=FeedbackConfig)
    coarse_to_fine: CoarseToFineConfig = field(default_factory=CoarseToFineConfig)


@dataclass
class ScalingJobConfig(JobConfig):
    scaling: ScalingConfig = field(default_factory=ScalingConfig)


@dataclass
class LargeScaleJobConfig(JobConfig):
    large_scale: LargeScaleConfig = field(default_factory=LargeScaleConfig)


@dataclass
class RomComparisonJobConfig(JobConfig):
    open_loop: OpenLoopConfig = field(default_factory=OpenLoopConfig)
    closed_loop: ClosedLoopConfig = field(default_factory=ClosedLoopConfig)
    feedback: FeedbackConfig = field(default_factory=FeedbackConfig)
    rom_comparison: RomComparisonConfig = field(default_factory=RomComparisonConfig)


@dataclass
class LearnJobConfig(JobConfig):
    learn: LearnConfig = field(default_factory=LearnConfig)


@dataclass
class Pde2dJobConfig(JobConfig):
    feedback: FeedbackConfig = field(default_factory=FeedbackConfig)
    pde2d: Pde2dConfig = field(default_factory=Pde2dConfig)


@dataclass
class SaturationJobConfig(JobConfig):
    saturation: SaturationConfig = field(default_factory=SaturationConfig)


APP_SCHEMAS = {"low_dimensional": JobConfig, "thesis_burgers": ThesisBurgersConfig,
               "feedback": FeedbackJobConfig, "robustness": RobustnessJobConfig,
               "coarse_to_fine": CoarseToFineJobConfig, "scaling": ScalingJobConfig,
               "large_scale": LargeScaleJobConfig, "rom_comparison": RomComparisonJobConfig,
               "learn": LearnJobConfig, "saturation": SaturationJobConfig,
               "pde2d": Pde2dJobConfig}


def register_configs() -> None:
    """Store the schemas in Hydra's ConfigStore (idempotent)."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    for name, node in APP_SCHEMAS.items():
        cs.store(name=f"{name}_schema", node=node)
    for name, node in SYSTEM_SCHEMAS.items():
        cs.store(group="system", name=f"{name}_schema", node=node)
