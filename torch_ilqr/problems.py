"""The thesis's control problems, ready to solve, and their reduced versions.

A ``Problem`` bundles discrete dynamics, a cost and an initial state.  ``balance`` computes the
BT or LQG-BT projection of a quadratic problem's linear part, ``reduce`` turns the problem into
its ROM (or a zero-padded batch of ROMs) for given projections, ``restriction`` reads a full
state in ROM coordinates, and ``regrid`` poses the same problem on another time grid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from torch_ilqr import reduction
from torch_ilqr._internal.sparse import apply_rows, to_dense
from torch_ilqr._internal.validation import to_numpy
from torch_ilqr.costs.quadratic import QuadraticCost
from torch_ilqr.dynamics import DiscreteDynamics, DiscretizedSystem, discretize
from torch_ilqr.solvers.ilqr import ILQR
from torch_ilqr.systems import Burgers, InvertedPendulum, StackedQuadraticSystem, TwoLinkArm
from torch_ilqr.systems.base import ControlSystem
from torch_ilqr.systems.quadratic import QuadraticSystem, ReducedQuadraticSystem


@dataclass
class Problem:
    """x_{k+1} = dynamics(x_k, u_k), k < horizon, from x0 (n,) or (B, n), minimizing cost."""

    system: nn.Module           # the continuous-time model
    dynamics: DiscreteDynamics
    cost: QuadraticCost
    x0: Tensor
    horizon: int
    dt: float

    @property
    def times(self) -> Tensor:
        """(horizon + 1,) t_k = k dt."""
        return torch.arange(self.horizon + 1, dtype=self.x0.dtype) * self.dt

    def zero_controls(self) -> Tensor:
        """(horizon, m) zeros, the thesis's initial guess."""
        return self.x0.new_zeros(self.horizon, self.dynamics.control_dim)

    def solver(self, **options) -> ILQR:
        return ILQR(self.dynamics, self.cost, **options)

    def regrid(self, N: int) -> Problem:
        """The same problem over the same span T = horizon · dt on N steps (dt = T / N).

        The running cost Σ_k x_kᵀQx_k + u_kᵀRu_k is a Riemann sum, kept comparable across
        grids by scaling Q and R by horizon / N; Q_f and the targets are kept.
        """
        if isinstance(N, bool) or int(N) != N or N < 1:
            raise ValueError(f"N must be an integer >= 1, got {N!r}")
        s = self.horizon / int(N)
        c = self.cost
        cost = QuadraticCost(s * c.Q, s * c.R, c.Qf, target=c.target,
                             running_target=c.running_target)
        dt = self.horizon * self.dt / int(N)
        dynamics = discretize(self.system, dt, _method_of(self.dynamics, "rk4"))
        return Problem(self.system, dynamics, cost, self.x0, int(N), dt)


def _method_of(dynamics: DiscreteDynamics, default: str) -> str:
    """The discretization method of ``dynamics`` (``default`` for a user's own step)."""
    return dynamics.method if isinstance(dynamics, DiscretizedSystem) else default


def _vec(values, dtype) -> Tensor:
    return torch.as_tensor(list(values), dtype=dtype)


def pendulum(*, dt: float = 0.01, horizon: int = 100, method: str = "euler", r: float = 1e-5,
             x0=(math.pi, 0.0), target=(0.0, 0.0), dtype=torch.float64, **params) -> Problem:
    """Sec. 4.1: J = ½|x(T) − x*|² + ½∫ r u² dt, so Q_f = ½I, R = ½ r dt, Q = 0."""
    system = InvertedPendulum(**params)
    cost = QuadraticCost(torch.zeros(2, 2, dtype=dtype), 0.5 * r * dt * torch.eye(1, dtype=dtype),
                         0.5 * torch.eye(2, dtype=dtype), target=_vec(target, dtype))
    return Problem(system, discretize(system, dt, method), cost, _vec(x0, dtype), horizon, dt)


def two_link_arm(*, dt: float = 0.01, horizon: int = 100, method: str = "rk4", r: float = 1e-5,
                 x0=(math.pi / 4, math.pi / 2, 0.0, 0.0), target=(math.pi / 2, math.pi / 4),
                 dtype=torch.float64, **params) -> Problem:
    """Sec. 4.2: J = ½|θ(T) − θ*|² + ½∫ r uᵀu dt; joint velocities are free at T."""
    system = TwoLinkArm(**params)
    tgt = torch.zeros(4, dtype=dtype)
    tgt[:2] = _vec(target, dtype)
    Qf = 0.5 * torch.diag(torch.tensor([1.0, 1.0, 0.0, 0.0], dtype=dtype))
    cost = QuadraticCost(torch.zeros(4, 4, dtype=dtype), 0.5 * r * dt * torch.eye(2, dtype=dtype),
                         Qf, target=tgt)
    return Problem(system, discretize(system, dt, method), cost, _vec(x0, dtype), horizon, dt)


STATE_COSTS = ("output", "mass")


def burgers(*, n: int = 101, m: int = 5, viscosity: float = 5e-4, z0: str = "sin",
            input_matrix: str = "point_sampled", dt: float = 0.01, horizon: int = 500,
            method: str = "backward_euler", state_weight: float = 1.0,
            input_weight: float = 1000.0, outputs: int = 0, state_cost: str = "output",
            sparse: bool | None = None, dtype=torch.float64) -> Problem:
    """Sec. 4.3: Q = Q_f = state_weight · CᵀC (C = I), R = input_weight · I, eq. (2.2).

    The mesh-consistent variant for large n: ``outputs=p`` (> 0) sensor averages instead of
    C = I, ``state_cost="mass"`` for Q = Q_f = state_weight · M (so xᵀQx = state_weight ∫ z²
    and the cost converges as n grows; Q is then a sparse weight), the Galerkin
    ``input_matrix``; ``sparse`` as in ``Burgers`` (None: sparse above DENSE_LIMIT states).
    """
    if state_cost not in STATE_COSTS:
        raise ValueError(f"state_cost must be one of {STATE_COSTS}, got {state_cost!r}")
    system = Burgers(n=n, m=m, viscosity=viscosity, z0=z0, input_matrix=input_matrix,
                     outputs=outputs or None, sparse=sparse, dtype=dtype)
    if state_cost == "mass":
        Q = state_weight * system.descriptor.E
    else:
        Q = state_weight * (system.C.mT @ system.C)
    cost = QuadraticCost(Q, input_weight * torch.eye(m, dtype=dtype), Q)
    return Problem(system, discretize(system, dt, method), cost, system.x0.clone(), horizon, dt)


BALANCINGS = {"bt": reduction.balanced_truncation, "lqgbt": reduction.lqg_balanced_truncation}


def balance(problem: Problem, method: str = "bt", order: int = 5, *, solver: str = "auto",
            x0_input=False, x0_scale: float = 1.0, **options) -> reduction.Projection:
    """BT or LQG-BT (``method`` "bt" or "lqgbt") of the linear part (A, B, C) of a quadratic
    problem's system, at ``order``; LQG-BT weighs the inputs with the cost's R.

    A system in sparse descriptor form (``Burgers(..., sparse=True)``) is reduced from
    (E, A, F, C) without dense n x n matrices (low-rank Gramian factors from
    ``reduction.LOW_RANK_MIN_STATES`` states on); the projection is then in descriptor form
    (Wᵀ E V = I), which ``reduce`` accepts.  ``solver`` is the reduction's ``method``
    ("auto", "dense" or "low_rank"); ``options`` go to the reduction (e.g. ``tol``).

    ``x0_input``: True balances the initial state(s) ``problem.x0`` (n,) or (k, n) as extra
    impulse inputs, a tensor (k, n) those states instead (e.g. snapshots of the free
    trajectory); ``reduction.initial_state_inputs`` with weight ``x0_scale``.  BT then
    balances (A, [B, E X0], C), LQG-BT puts [B, E X0] in the filter equation only; the ROM's
    input matrix stays B.  Without it a BT basis can miss an x0 the actuators do not reach,
    and the quadratic ROM started from its restriction may blow up.
    """
    if method not in BALANCINGS:
        raise ValueError(f"method must be one of {sorted(BALANCINGS)}, got {method!r}")
    system = problem.system
    kwargs = {"R": problem.cost.R.detach().cpu().numpy()} if method == "lqgbt" else {}
    form = system.descriptor_form() if isinstance(system, ControlSystem) else None
    if form is not None:  # sparse: E x' = A x + F u, low-rank above LOW_RANK_MIN_STATES
        if form.C_matrix is None:
            raise ValueError("balance of a sparse model needs p << n outputs, but C is the "
                             "identity; build it with outputs=p (sensor averages)")
        C = to_dense(form.C_matrix).detach().cpu().numpy()
        F = form.F.detach().cpu().numpy()
        F, kwargs = _with_initial_state(problem, method, F, form.E, x0_input, x0_scale, kwargs)
        return BALANCINGS[method](form.A_sparse, F, C, order, E=form.E, method=solver,
                                  **options, **kwargs)
    if not all(hasattr(system, k) for k in ("A", "B", "C")):
        raise ValueError(f"balance needs a system with A, B, C, got {type(system).__name__}")
    A, B, C = (M.detach().cpu().numpy() for M in (system.A, system.B, system.C))
    B, kwargs = _with_initial_state(problem, method, B, None, x0_input, x0_scale, kwargs)
    return BALANCINGS[method](A, B, C, order, method=solver, **options, **kwargs)


def _with_initial_state(problem, method: str, B, E, x0_input, scale: float, kwargs):
    """(B, kwargs) of the balancing: with ``x0_input`` [B, scale E X0] as BT's input matrix
    or as LQG-BT's ``noise_input``."""
    if isinstance(x0_input, bool):
        if not x0_input:
            return B, kwargs
        states = problem.x0
    elif isinstance(x0_input, Tensor):
        states = x0_input
    else:
        raise ValueError(f"x0_input must be True, False or a (k, n) tensor of states, got "
                         f"{type(x0_input).__name__}")
    augmented = reduction.initial_state_inputs(B, states.detach().cpu(), E=E, scale=scale)
    if method == "lqgbt":
        return B, dict(kwargs, noise_input=augmented)
    return augmented, kwargs


def reduce(problem: Problem, projections) -> Problem:
    """The ROM problem of a quadratic-system problem for one projection or a sequence of them.

    ROM cost: Q_r = VᵀQV, Q_f,r = VᵀQ_fV (with Q = CᵀC this is C_rᵀC_r), same R; the target
    restricted by Wᵀ; x_r0 = Wᵀ x0.  A sequence gives one zero-padded batch
    (``StackedQuadraticSystem``), member k holding projections[k].
    """
    if problem.cost.batch_size is not None:
        raise ValueError("reduce needs a problem whose cost terms are shared by all members")
    many = isinstance(projections, Sequence)
    roms = [problem.system.project(p) for p in (projections if many else [projections])]
    return reduced_problem(problem, roms if many else roms[0])


def reduced_problem(problem: Problem, roms) -> Problem:
    """The ROM problem of ``problem`` for ROM system(s) built by the caller: one
    ``ReducedQuadraticSystem`` (with V, W (n, r)) or a sequence of them, stacked as in
    ``reduce`` (e.g. ROMs with learned or modified operators); costs as in ``reduce``."""
    cost = problem.cost
    if cost.batch_size is not None:
        raise ValueError("reduced_problem needs a problem whose cost terms are shared by all "
                         "members")
    rom = StackedQuadraticSystem(list(roms)) if isinstance(roms, Sequence) else roms
    V, W = rom.V, rom.W

    def restricted(M) -> Tensor:  # Vᵀ M V, O(nnz r) for a sparse M
        return V.mT @ apply_rows(M, V.mT).mT

    rom_cost = QuadraticCost(restricted(cost.Q), cost.R, restricted(cost.Qf),
                             target=_restrict(cost.target, W), running_target=_restrict(
                                 cost.running_target, W))
    dynamics = discretize(rom, problem.dt, _method_of(problem.dynamics, "backward_euler"))
    return Problem(rom, dynamics, rom_cost, rom.restrict(problem.x0), problem.horizon, problem.dt)


def learned_rom(system: QuadraticSystem, operators, projection) -> ReducedQuadraticSystem:
    """The ROM with learned operators (``reduction.QuadraticOperators``: A (r, r), G3
    (r, r, r), B (r, m), e.g. ``reduction.opinf_rom(...).operators``) on the basis of
    ``projection`` (V, W (n, r)): x_r' = A x_r + G3(x_r, x_r) + B u, y = C V x_r."""
    dt, device = system.A.dtype, system.A.device
    V, W = (torch.as_tensor(getattr(projection, k), dtype=dt, device=device) for k in "VW")
    A, G3, B = (torch.as_tensor(getattr(operators, k), dtype=dt, device=device)
                for k in ("A", "G3", "B"))
    return ReducedQuadraticSystem(A, G3, B, system.C @ V, V, W, dtype=dt, device=device)


def energy_preserving_rom(system: QuadraticSystem, projection, S=None) -> ReducedQuadraticSystem:
    """The projected ROM ``system.project(projection)`` with its quadratic term G_r (r, r, r)
    replaced by ``reduction.energy_preserving(G_r, S)``: ``x_rᵀ S G_r(x_r, x_r) = 0`` for every
    x_r.  S (r, r) symmetric positive definite; default ``reduction.energy_weight(projection)``
    (diag(1/σ) of a balancing)."""
    rom = system.project(projection)
    S = reduction.energy_weight(projection) if S is None else S
    G3 = reduction.energy_preserving(to_numpy(rom.G.dense()), S)
    operators = reduction.QuadraticOperators(to_numpy(rom.A), G3, to_numpy(rom.B))
    return learned_rom(system, operators, rom)


def _restrict(v: Tensor, W: Tensor) -> Tensor:
    """Wᵀ v for W (n, r) -> (r,), or W (K, n, r) -> (K, r)."""
    return v @ W if W.ndim == 2 else W.mT @ v


RESTRICTIONS = ("galerkin", "least_squares")


def restriction(rom: Problem, Q: Tensor, kind: str = "galerkin"):
    """How a controller on ``rom`` reads a full state: x (B, n) -> z (B, r) or (K, r).

    "galerkin": z = Wᵀx (the Petrov–Galerkin restriction, ``rom.system.restrict``);
    "least_squares": z = (VᵀQV)⁺VᵀQx, the ROM state whose lift V z is Q-closest to x (Q the
    full model's state weight (n, n); the pseudo-inverse keeps a zero-padded member's padding
    at 0).  For a stacked ROM batch (V (K, n, r)) one x gives K restrictions.
    """
    if kind == "galerkin":
        return rom.system.restrict
    if kind != "least_squares":
        raise ValueError(f"kind must be one of {RESTRICTIONS}, got {kind!r}")
    V = rom.system.V  # (n, r) or (K, n, r)
    QV = apply_rows(Q, V.mT).mT  # Q symmetric, dense or sparse
    P = torch.linalg.pinv(V.mT @ QV) @ QV.mT  # (r, n) or (K, r, n)
    if P.ndim == 2:
        return lambda x: x @ P.mT
    return lambda x: (P @ x.expand(P.shape[0], -1).unsqueeze(-1)).squeeze(-1)
