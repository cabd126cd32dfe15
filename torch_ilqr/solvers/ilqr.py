"""Batched iterative LQR (Li & Todorov 2004; thesis Algorithm 1): the forward pass, the line
search and the ILQR module (the backward pass is ``torch_ilqr.lq.riccati.backward_pass``).

Shapes: B batch, N horizon, n state, m control.
  x0 (B, n)   U (B, N, m)   X (B, N+1, n)   A (B, N, n, n)   Bu (B, N, n, m)   K (B, N, m, n)
Loops run over time only; every member has its own convergence test, step size and
regularization, and members that stopped cost no further work.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torch_ilqr._internal.linalg import matvec
from torch_ilqr._internal.validation import batch_inputs
from torch_ilqr.costs.autodiff import AutodiffCost
from torch_ilqr.costs.quadratic import QuadraticCost, check_cost_fits
from torch_ilqr.dynamics import DiscreteDynamics, compiled_rollout
from torch_ilqr.lq import compiled as compiled_lq
from torch_ilqr.lq.riccati import (
    BACKWARD_METHODS,
    Jacobians,
    _backward,
    finite_rows,
)
from torch_ilqr.solvers import implicit as implicit
from torch_ilqr.solvers import time_parallel as _tp
from torch_ilqr.solvers.bounds import ControlBounds, check_bounds
from torch_ilqr.solvers.iterations import Members, converged, iterate, levenberg_marquardt, rows
from torch_ilqr.solvers.line_search import (  # noqa: F401  (public here too)
    DEFAULT_ALPHAS,
    STEP_CONTROLS,
    LineSearch,
    ProximalModel,
    line_search_options,
)
from torch_ilqr.solvers.result import ILQRResult, Status

MODES = ("sequential", "time-parallel")
# time_parallel="auto" (docs/time_parallel.md, "Choosing the mode"): the time-parallel mode
# for a line-searched, unbounded QuadraticCost problem with n <= AUTO_MAX_STATES on a CPU,
# without grad, at batch <= AUTO_MAX_BATCH (measured: there it reaches the sequential
# optimum 1.3-4x faster at n = 2 and 5; at n = 101 and at batch 1024 the sequential mode is
# as fast or faster; n between 5 and 101 is not measured, so the rule stops at 8)
AUTO_MAX_STATES = 8
AUTO_MAX_BATCH = 256
# solves with at most this many B·N·(n+m)² entries run with one intra-op thread
# (docs/time_parallel.md, "Threads on a shared CPU")
ONE_THREAD_MAX_WORK = 2**20


def forward_pass(
    dynamics: DiscreteDynamics, X: Tensor, U: Tensor, K: Tensor, k: Tensor, alpha: Tensor | float,
    A: Tensor | None = None, Bu: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Roll out u_t = U_t + α k_t + K_t (x_t − X_t) from X_0. alpha float or (B,).

    With the Jacobians A, Bu of (X, U), implicit dynamics start their solve for x_{t+1} from
    the linear prediction X_{t+1} + A_t δx_t + B_t δu_t.
    """
    F = None if A is None or Bu is None else Jacobians(A, Bu)
    return _forward(dynamics, X, U, torch.cat([k.unsqueeze(-1), K], dim=-1), alpha, F)


def _forward(dynamics, X: Tensor, U: Tensor, G: Tensor, alpha, F: Jacobians | None,
             box: ControlBounds | None = None, compiled: bool = True):
    """u_t = U_t + α k_t + K_t (x_t − X_t), G = [k | K] (B, N, m, 1+n), clamped to ``box``.

    The open-loop parts U_t + α k_t (and, for implicit dynamics, the predictions' X_{t+1} +
    α B_t k_t) are formed for all steps before the loop; per step remain δx, K δx and the step.
    Backward Euler of a small dense quadratic model (a ROM) runs compiled (compiled_rollout).
    """
    if compiled and box is None and compiled_rollout.applies(dynamics, X[:, 0], U):
        Xn, Un, ok = compiled_rollout.closed_loop(dynamics, X, U, G, alpha)
        bad = compiled_rollout.failed_members(ok)  # (steps needing the LM fallback)
        if bad is not None:
            a = alpha[bad] if isinstance(alpha, Tensor) else alpha
            Xn[bad], Un[bad] = _forward(dynamics.select(bad), *rows(bad, X, U, G), a,
                                        None if F is None else F.select(bad), compiled=False)
        return Xn, Un
    N = U.shape[1]
    a = alpha[:, None] if isinstance(alpha, Tensor) else float(alpha)  # (B, 1) or a float
    a_all = a[:, None] if isinstance(a, Tensor) else a
    predict = F is not None and dynamics.accepts_guess
    Xs, Ks = X.unbind(1), G[..., 1:].unbind(1)
    cs = (U + a_all * G[..., 0]).unbind(1)
    if predict and F.small:  # x_{t+1} ≈ X_{t+1} + α B_t k_t + (A_t + B_t K_t) δx_t
        Bk, M = F.closed_loop(G)
        bases, Ms = (X[:, 1:] + a_all * Bk).unbind(1), M.unbind(1)
    x = Xs[0]
    xs, us = [x], []
    for t in range(N):
        dx = x - Xs[t]
        u = cs[t] + matvec(Ks[t], dx)
        if box is not None:
            u = box.clamp(u, t)
        if predict:
            if F.small:
                base, Mt = bases[t], Ms[t]
            else:
                Bk_t, Mt = F.closed_loop(G, t)
                base = Xs[t + 1] + a * Bk_t
            x = dynamics.step(x, u, base + matvec(Mt, dx), F.A[:, t])
        else:
            x = dynamics.step(x, u)
        xs.append(x)
        us.append(u)
    return torch.stack(xs, dim=1), torch.stack(us, dim=1)


class SequentialMode:
    """The sequential iteration as a mode of ``iterations.iterate``: linearize about the
    rollout, the backward pass, then the line search (or Algorithm 1's full step).
    State: X, U, J, mu, nu (the proximal schedule's growth factor), G."""

    name = "sequential"

    def __init__(self, ilqr: ILQR):
        self.s = ilqr

    def start(self, members: Members, x0: Tensor, U: Tensor, X0=None):
        X = members.dyn.rollout(x0, U)
        J = members.cost.evaluate(X, U)
        nu = torch.full((x0.shape[0],), 2.0, dtype=x0.dtype, device=x0.device)
        return {"X": X, "U": U, "J": J, "nu": nu}, finite_rows(X, J)

    def step(self, members: Members, state):
        s, dyn, cost, box = self.s, members.dyn, members.cost, members.box
        X, U, J, mu, nu = (state[k] for k in ("X", "U", "J", "mu", "nu"))
        jac = s._linearize(dyn, cost, X, U, box)
        bw = s._backward_pass(jac, X, U, cost, mu, box)
        if s.line_search:
            Xn, Un, Jn, status, mu, nu = s._line_search(dyn, cost, X, U, J, bw, mu, nu, jac, box)
        else:
            Xn, Un, Jn, status = s._full_step(dyn, cost, X, U, J, bw, jac, box)
        return {"X": Xn, "U": Un, "J": Jn, "nu": nu, "mu": mu, "G": bw.G}, status


@contextlib.contextmanager
def _one_thread_if_small(work: int):
    """One torch intra-op thread inside the block when ``work`` <= ONE_THREAD_MAX_WORK (small
    solves gain nothing from more and collapse beside a busy neighbour); restored after."""
    threads = torch.get_num_threads()
    if threads == 1 or work > ONE_THREAD_MAX_WORK:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


class ILQR(nn.Module):
    """Iterative LQR on ``dynamics`` for a ``QuadraticCost`` (or an ``AutodiffCost``), batched
    over problems.

    With ``line_search=False`` and ``regularization=0`` this is exactly the thesis's
    Algorithm 1 (eqs. 2.16-2.19): full steps, cost increases accepted, stop when
    |J_old − J| / J_old <= tol.  Typos of the printed listing, corrected here:
      * eq. (2.5) reads B_k δx_k; it is B_k δu_k;
      * the forward pass sets δx_{k+1} = x^old_{k+1} − x_{k+1}; it is x_{k+1} − x^old_{k+1}
        (with the printed sign the feedback term pushes away from the nominal trajectory);
      * the cost update J = x_Nᵀ Q_f x_N drops the target: it is (x_N − x*)ᵀ Q_f (x_N − x*);
      * J is never computed before the loop, and with J_old = ∞ the first test is ∞/∞: the
        first comparison must be against the cost of the initial trajectory;
      * K, K_v, K_u are used per step in the forward pass but stored as one matrix, and the
        loops run over i while the body uses k;
      * (2.8) is the costate equation the text calls (2.7).
    With ``line_search=True`` each member backtracks over ``alphas`` until the decrease is at
    least ``armijo`` times the model's expected decrease (so a cost increase is never
    accepted), and a Levenberg–Marquardt shift on Q_uu (relative to tr Q_uu / m) rises by
    ``reg_factor`` after a failed step and falls after a successful one.

    ``step_control="proximal"`` (with ``line_search=True``; for costs whose curvature fades,
    e.g. pseudo-Huber, smooth |u|, barriers: docs/general_costs.md) replaces that relative
    shift by an absolute one, Q_uu + μI (μ|δu|²/2 added to every stage model), updated by
    the trust-region ratio of actual to predicted decrease (``_proximal_update``); μ starts
    at ``regularization``, jumps to ``reg_min`` after a first failure, and a solve stops
    LINE_SEARCH_FAILED above ``reg_max``.  The default "relative" is unchanged.

    ``u_lower``, ``u_upper`` (scalars or tensors broadcastable to (B, N, m); ±inf unbounded)
    bound the controls: the backward pass solves a box QP per step (box-DDP, Tassa, Mansard
    & Todorov 2014), the clamped controls get zero feedback, and the forward pass clamps.
    U0 must satisfy the bounds (a feasible start).  No bounds: the unbounded code path.
    With ``time_parallel=True`` the bounds are handled by active-set LQ steps
    (``torch_ilqr.lq.parallel_box``), the line search projecting onto the box.

    ``line_search``: a bool, or a ``LineSearch`` holding alphas, armijo, regularization,
    reg_factor, reg_min, reg_max and step_control (the keywords of those names build one).
    ``time_parallel``: "auto" (default) runs the time-parallel mode
    (``torch_ilqr.solvers.time_parallel``, the same optimum) where it was measured faster
    and the sequential mode elsewhere (``choose_mode``; docs/time_parallel.md, "Choosing
    the mode"); the thesis's Algorithm 1 (line_search=False) is always sequential.  False
    forces the sequential mode, True or a ``TimeParallel`` the time-parallel one.
    ``result.mode`` and ``options()["mode"]`` tell which.

    ``backward`` (the sequential mode's backward pass): "auto" (default) compiles it
    (``compiled_lq.riccati_backward``, one loop per member; numba installed) for an unbounded
    ``QuadraticCost`` on CPU tensors without grad, with A_k in CSC form where the dynamics
    give a sparsity pattern (``DiscreteDynamics.sparse_linearize``) or A's values show one,
    and runs the batched torch sweep otherwise; "torch" always the torch sweep; "compiled"
    insists (a ValueError says why where it cannot run).  Same gains to rounding.
    """

    def __init__(
        self,
        dynamics: DiscreteDynamics,
        cost: QuadraticCost,
        *,
        tol: float = 1e-6,
        max_iter: int = 500,
        line_search: bool | LineSearch = False,
        regularization: float = 0.0,
        alphas: Sequence[float] = DEFAULT_ALPHAS,
        armijo: float = 1e-4,
        reg_factor: float = 10.0,
        reg_min: float = 1e-8,
        reg_max: float = 1e8,
        logger=None,
        progress: bool = False,
        memory_budget: float | None = None,
        time_parallel="auto",
        u_lower=None,
        u_upper=None,
        backward: str = "auto",
        step_control: str = "relative",
    ):
        super().__init__()
        if not isinstance(dynamics, DiscreteDynamics):
            raise ValueError(f"dynamics must be a torch_ilqr.DiscreteDynamics (ti.discretize("
                             f"system, dt, method) or a subclass), got {type(dynamics).__name__}")
        if not isinstance(cost, (QuadraticCost, AutodiffCost)):
            raise ValueError(f"cost must be a QuadraticCost or an AutodiffCost, got "
                             f"{type(cost).__name__}")
        check_cost_fits(cost, dynamics.state_dim, dynamics.control_dim)
        if not tol >= 0:
            raise ValueError(f"tol must be >= 0, got {tol}")
        if int(max_iter) < 1:
            raise ValueError(f"max_iter must be >= 1, got {max_iter}")
        self.dynamics = dynamics
        self.cost = cost
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.line_search, self.line_search_options = line_search_options(
            line_search, alphas=alphas, armijo=armijo, regularization=regularization,
            reg_factor=reg_factor, reg_min=reg_min, reg_max=reg_max, step_control=step_control)
        self.logger = logger
        self.progress = progress
        if memory_budget is not None and not memory_budget > 0:
            raise ValueError(f"memory_budget must be > 0 bytes or None, got {memory_budget}")
        self.memory_budget = memory_budget
        self.bounds = check_bounds(u_lower, u_upper)  # (lower, upper) or None
        if backward not in BACKWARD_METHODS:
            raise ValueError(f"backward must be one of {BACKWARD_METHODS}, got {backward!r}")
        self.backward = backward
        if step_control == "proximal" and backward == "compiled":
            raise ValueError('step_control="proximal" runs the torch backward pass; use '
                             'backward="auto" or "torch"')
        self.auto_mode = isinstance(time_parallel, str) and time_parallel == "auto"
        if self.auto_mode:
            self.auto_sequential_reason = self._sequential_reason()
            eligible = self.auto_sequential_reason is None
            self.time_parallel = _tp.TimeParallel(init="rollout") if eligible else None
        else:
            self.auto_sequential_reason = None
            self.time_parallel = _tp.options(time_parallel)
        if self.time_parallel is not None and not isinstance(cost, QuadraticCost):
            raise ValueError("time_parallel=True supports a QuadraticCost only; use the "
                             "sequential mode (time_parallel=False) for an AutodiffCost")

    # -- the options ------------------------------------------------------------------------
    alphas = property(lambda self: self.line_search_options.alphas)
    armijo = property(lambda self: self.line_search_options.armijo)
    regularization = property(lambda self: self.line_search_options.regularization)
    reg_factor = property(lambda self: self.line_search_options.reg_factor)
    reg_min = property(lambda self: self.line_search_options.reg_min)
    reg_max = property(lambda self: self.line_search_options.reg_max)
    step_control = property(lambda self: self.line_search_options.step_control)

    def _sequential_reason(self) -> str | None:
        """Why time_parallel="auto" keeps this solver sequential whatever the input, or None
        (then ``choose_mode`` decides per solve)."""
        if not isinstance(self.cost, QuadraticCost):
            return "the cost is not a QuadraticCost"
        if not self.line_search:
            return "line_search=False (the thesis's Algorithm 1)"
        if self.step_control != "relative":
            return f"step_control={self.step_control!r}"
        if self.bounds is not None:
            return "control bounds"
        if self.backward != "auto":
            return f"backward={self.backward!r} (a sequential-mode option)"
        if self.dynamics.state_dim > AUTO_MAX_STATES:
            return f"n = {self.dynamics.state_dim} > {AUTO_MAX_STATES}"
        return None

    @property
    def mode(self) -> str:
        """"sequential", "time-parallel", or "auto" (chosen per solve by ``choose_mode``)."""
        if self.time_parallel is None:
            return "sequential"
        return "auto" if self.auto_mode else "time-parallel"

    def choose_mode(self, batch: int, device, grad: bool = False, states: bool = False) -> str:
        """The mode a solve of ``batch`` members on ``device`` runs in ("sequential" or
        "time-parallel"); ``grad``: it needs implicit gradients; ``states``: X0 is given."""
        if self.mode != "auto":
            return self.mode
        if states:
            return "time-parallel"
        cpu = torch.device(device).type == "cpu"
        if cpu and compiled_rollout.covers(self.dynamics) and compiled_lq.available():
            return "sequential"  # its rollouts and backward pass all compiled: faster
        fast = cpu and not grad and batch <= AUTO_MAX_BATCH
        return "time-parallel" if fast else "sequential"

    def options(self) -> dict:
        """Every option that can change a solve's answer, by name (``time_parallel``: the
        TimeParallel options, None or "auto"; ``mode``: as the property)."""
        return {"tol": self.tol, "max_iter": self.max_iter, "line_search": self.line_search,
                **dataclasses.asdict(self.line_search_options),
                "time_parallel": "auto" if self.mode == "auto" else self.time_parallel,
                "mode": self.mode, "bounds": self.bounds, "backward": self.backward,
                "memory_budget": self.memory_budget}

    def extra_repr(self) -> str:
        mode = self.mode
        if self.auto_sequential_reason is not None:
            mode += f" (auto: {self.auto_sequential_reason})"
        return (f"tol={self.tol}, max_iter={self.max_iter}, line_search={self.line_search}, "
                f"regularization={self.regularization}, mode={mode}")

    # -- input handling --------------------------------------------------------------------
    def _batch_inputs(self, x0, U0) -> tuple[Tensor, Tensor, bool]:
        model_sizes = {getattr(m, "batch_size", None) for m in (self.cost, self.dynamics)} - {None}
        if len(model_sizes) > 1:
            raise ValueError(f"cost and dynamics have different member counts {model_sizes}")
        batch = batch_inputs(x0, self.dynamics.state_dim, U0=U0, m=self.dynamics.control_dim,
                             sizes={"model": model_sizes.pop()} if model_sizes else None,
                             finite=True)
        return batch.x0, batch.U0, batch.unbatched

    # -- the algorithm ---------------------------------------------------------------------
    def solve(self, x0, U0, *, X0=None, logger=None, progress: bool | None = None
              ) -> ILQRResult:
        """Solve from x0 (n,) or (B, n) with initial controls U0 (N, m) or (B, N, m).

        ``X0`` (N+1, n) or (B, N+1, n): the first state trajectory of the time-parallel mode
        (multiple shooting: e.g. an MPC warm start's shifted states; X0[:, 0] is replaced by
        x0), instead of its ``TimeParallel.init``; a ValueError in the sequential mode, whose
        iterates are always rollouts.  ``result.mode`` says which mode ran (``choose_mode``).

        With ``memory_budget`` (bytes) a batch whose per-iteration storage (Jacobians, gains,
        trajectories: about ``bytes_per_member`` each) exceeds it is solved in chunks of
        members, one after the other; results are identical to one batch.
        When x0 or a cost/dynamics tensor requires grad (and grad mode is on), X, U and cost
        carry implicit gradients (``torch_ilqr.solvers.implicit``, docs/differentiable.md).
        A small solve (at most ``ONE_THREAD_MAX_WORK`` entries B·N·(n+m)²) runs with one
        intra-op thread, restored afterwards.
        """
        grad = implicit.needs_grad(self, x0)
        with _one_thread_if_small(self._work(x0, U0)):
            result, unbatched = self._solve(x0, U0, logger, progress, X0, grad)
            if grad:
                result = implicit.attach(self, result, x0)
        return result.squeeze_batch() if unbatched else result

    def _work(self, x0, U0) -> int:
        """B·N·(n+m)², the size that decides the thread count (0 for malformed input, which
        ``_batch_inputs`` then rejects)."""
        shape_x, shape_u = getattr(x0, "shape", ()), getattr(U0, "shape", ())
        if len(shape_u) < 2:
            return 0
        batch = shape_x[0] if len(shape_x) == 2 else (shape_u[0] if len(shape_u) == 3 else 1)
        width = self.dynamics.state_dim + self.dynamics.control_dim
        return int(batch) * int(shape_u[-2]) * width * width

    @torch.no_grad()
    def _solve(self, x0, U0, logger, progress, X0=None, grad: bool = False
               ) -> tuple[ILQRResult, bool]:
        start = time.perf_counter()
        x0, U, unbatched = self._batch_inputs(x0, U0)
        X0 = self._initial_states(X0, x0, U)
        mode = self.choose_mode(x0.shape[0], x0.device, grad, X0 is not None)
        logger = self.logger if logger is None else logger
        progress = self.progress if progress is None else progress
        box = ControlBounds.resolve(self.bounds, U)
        chunk = self.chunk_size(U.shape[1], x0.element_size(), mode)
        if chunk < x0.shape[0]:
            result = self._solve_in_chunks(x0, U, chunk, logger, progress, box, X0, mode)
        else:
            result = self._solve_batch(x0, U, self.dynamics, self.cost.like(x0), logger,
                                       progress, box, X0, mode)
        result = dataclasses.replace(result, wall_time=time.perf_counter() - start)
        return result, unbatched

    def _initial_states(self, X0, x0: Tensor, U: Tensor) -> Tensor | None:
        """X0 as (B, N+1, n) with X0[:, 0] = x0, checked; None stays None."""
        if X0 is None:
            return None
        if self.time_parallel is None:
            reason = self.auto_sequential_reason
            raise ValueError("X0 (a first state trajectory) needs time_parallel=True: the "
                             "sequential solver's iterates are rollouts of U0"
                             + (f" (time_parallel='auto' is sequential here: {reason})"
                                if reason else ""))
        B, N, n = x0.shape[0], U.shape[1], x0.shape[1]
        X0 = torch.as_tensor(X0, dtype=x0.dtype, device=x0.device)
        if X0.shape not in ((N + 1, n), (B, N + 1, n)):
            raise ValueError(f"X0 must have shape (N+1, n) = ({N + 1}, {n}) or (B, N+1, n) = "
                             f"({B}, {N + 1}, {n}), got {tuple(X0.shape)}")
        if not bool(torch.isfinite(X0).all()):
            raise ValueError("X0 must be finite")
        X0 = X0.expand(B, N + 1, n).clone()
        X0[:, 0] = x0
        return X0

    def bytes_per_member(self, horizon: int, itemsize: int = 8, mode: str | None = None) -> int:
        """Storage one member needs per iteration: Jacobians, their augmented copy, gains.
        ``mode``: "sequential" or "time-parallel" (None: this solver's, the larger under
        "auto")."""
        n, m = self.dynamics.state_dim, self.dynamics.control_dim
        sequential = itemsize * horizon * (n * (n + m) + (n + 1) * (n + m + 1) + m * (n + 1)
                                           + 4 * n)
        parallel = _tp.bytes_per_member(n, m, horizon, itemsize)
        mode = self.mode if mode is None else mode
        return {"sequential": sequential, "time-parallel": parallel,
                "auto": max(sequential, parallel)}[mode]

    def chunk_size(self, horizon: int, itemsize: int = 8, mode: str | None = None) -> int:
        """Members per chunk under ``memory_budget`` (a huge number without a budget)."""
        if self.memory_budget is None:
            return 2**62
        return max(1, int(self.memory_budget // self.bytes_per_member(horizon, itemsize, mode)))

    def _solve_in_chunks(self, x0, U, chunk, logger, progress, box=None, X0=None,
                         mode: str = "sequential") -> ILQRResult:
        parts = []
        for lo in range(0, x0.shape[0], chunk):
            idx = torch.arange(lo, min(lo + chunk, x0.shape[0]), device=x0.device)
            dyn, cost = self.dynamics.select(idx), self.cost.like(x0).select(idx)
            parts.append(self._solve_batch(x0[idx], U[idx], dyn, cost, logger, progress,
                                           None if box is None else box.select(idx),
                                           None if X0 is None else X0[idx], mode))
        rows_ = max(p.cost_history.shape[0] for p in parts)
        history = torch.cat([torch.cat([p.cost_history, p.cost_history[-1:].expand(
            rows_ - p.cost_history.shape[0], -1)]) for p in parts], dim=1)
        merged = {f.name: torch.cat([getattr(p, f.name) for p in parts])
                  for f in dataclasses.fields(ILQRResult)
                  if f.name not in ("cost_history", "wall_time", "mode")}
        return ILQRResult(**merged, cost_history=history, mode=mode)

    def _solve_batch(self, x0, U, dyn, cost, logger, progress, box=None, X0=None,
                     mode: str = "sequential") -> ILQRResult:
        if mode == "time-parallel":
            step = _tp.TimeParallelMode(self, self.time_parallel, x0.dtype)
        else:
            step = SequentialMode(self)
        return iterate(step, Members(dyn, cost, box), x0, U, max_iter=self.max_iter,
                       regularization=self.regularization, logger=logger, progress=progress,
                       X0=X0)

    def forward(self, x0, U0) -> ILQRResult:
        return self.solve(x0, U0)

    def _linearize(self, dyn, cost, X: Tensor, U: Tensor, box) -> Jacobians:
        """The Jacobians about (X, U): A in sparse form where the compiled backward pass will
        use it (``DiscreteDynamics.sparse_linearize``), else dense."""
        if (self.backward != "torch" and box is None and isinstance(cost, QuadraticCost)
                and compiled_lq.applies(X, U)):
            found = dyn.sparse_linearize(X, U)
            if found is not None:
                pattern, values, Bu = found
                return Jacobians(None, Bu, (pattern, values))
        return Jacobians(*dyn.linearize(X, U))

    @property
    def proximal(self) -> bool:
        """Whether the step is controlled by an absolute proximal term (``step_control``)."""
        return self.line_search and self.step_control != "relative"

    def _backward_pass(self, jac: Jacobians, X, U, cost, mu: Tensor, box):
        """The backward pass with this member's regularization mu (B,)."""
        if self.proximal:
            model = ProximalModel(cost, mu)
            return _backward(jac, X, U, model, None, box, "torch")
        use_mu = self.line_search or self.regularization > 0
        if box is not None:  # box-DDP: the compiled bounded sweep where it runs
            fast = box.compiled_backward(jac, X, U, cost, mu if use_mu else None, self.backward)
            if fast is not None:
                return fast
        return _backward(jac, X, U, cost, mu if use_mu else None, box, self.backward)

    def _converged(self, J_old: Tensor, J_new: Tensor) -> Tensor:
        return converged(J_old, J_new, self.tol)

    def _full_step(self, dyn, cost, X, U, J, bw, jac, box=None):
        """Algorithm 1: accept the full step; a non-finite rollout stops the member."""
        Xn, Un = _forward(dyn, X, U, bw.G, 1.0, jac, box)
        Jn = cost.evaluate(Xn, Un)
        good = finite_rows(Xn, Jn) & bw.ok
        status = torch.full_like(J, int(Status.RUNNING), dtype=torch.long)
        status[~bw.ok] = int(Status.NOT_POSITIVE_DEFINITE)
        status[~finite_rows(Xn, Jn) | ~bw.finite] = int(Status.DIVERGED)
        status[good & self._converged(J, Jn)] = int(Status.CONVERGED)
        g = good[:, None]
        Xn = torch.where(g[:, :, None], Xn, X)
        Un = torch.where(g[:, :, None], Un, U)
        return Xn, Un, torch.where(good, Jn, J), status

    def _line_search(self, dyn, cost, X, U, J, bw, mu, nu, jac, box=None):
        """Backtracking per member; then the update of the regularization mu (and of the
        proximal schedule's factor nu)."""
        Xn, Un, Jn = X.clone(), U.clone(), J.clone()
        accepted = torch.zeros_like(J, dtype=torch.bool)
        step = torch.zeros_like(J)  # the accepted step size per member (0: none)
        for alpha in self.alphas:
            trial = (~accepted & bw.ok).nonzero().squeeze(1)
            if trial.numel() == 0:
                break
            everyone = trial.numel() == J.shape[0]
            tensors = (X, U, bw.G)
            Xs, Us, Gs = tensors if everyone else rows(trial, *tensors)
            dyn_t, cost_t = (dyn, cost) if everyone else (dyn.select(trial), cost.select(trial))
            jac_t = jac if everyone else jac.select(trial)
            box_t = box if everyone or box is None else box.select(trial)
            Xt, Ut = _forward(dyn_t, Xs, Us, Gs, alpha, jac_t, box_t)
            Jt = cost_t.evaluate(Xt, Ut)
            expected = 2.0 * alpha * bw.d1[trial] + alpha * alpha * bw.d2[trial]
            Jo = J[trial]
            good = finite_rows(Xt, Jt) & (Jt < Jo) & (Jt - Jo <= self.armijo * expected)
            win = trial[good]
            Xn[win], Un[win], Jn[win] = Xt[good], Ut[good], Jt[good]
            step[win] = alpha
            accepted[win] = True
        if self.proximal:
            return self._proximal_update(X, U, J, Xn, Un, Jn, bw, mu, nu, accepted, step)
        status = torch.full_like(J, int(Status.RUNNING), dtype=torch.long)
        status[accepted & self._converged(J, Jn)] = int(Status.CONVERGED)
        # no decrease found although the model predicts one below tol: numerically stationary
        stationary = ~accepted & bw.ok & (-bw.expected_change(1.0) <= self.tol * J.abs())
        status[stationary] = int(Status.CONVERGED)
        raise_mu = ~accepted & ~stationary
        mu, failed = levenberg_marquardt(mu, raise_mu, self.line_search_options)
        status[failed] = int(Status.LINE_SEARCH_FAILED)
        status[~bw.finite] = int(Status.DIVERGED)
        return Xn, Un, Jn, status, mu, nu

    def _proximal_update(self, X, U, J, Xn, Un, Jn, bw, mu, nu, accepted, step):
        """Status and the trust-region update of the absolute shift mu (Madsen, Nielsen &
        Tingleff 2004, Sec. 3.2) after the line search of ``step_control="proximal"``.

        ρ = (J_new − J) / (model change at the accepted α): accepted with ρ > 1/4, mu shrinks by
        max(1/3, 1 − (2ρ − 1)³) and nu resets to 2; otherwise mu grows by nu (from 0 to
        reg_min) and nu doubles.  The step of a dominating shift, δU ≈ −∇J / μ, changes J by
        about μ|δU|² (the model by half that): a small change then proves nothing, so
        convergence needs μ|δU|² <= |ΔJ| / 2 besides |ΔJ| <= tol |J|.
        """
        status = torch.full_like(J, int(Status.RUNNING), dtype=torch.long)
        change = Jn - J
        shift = mu * (Un - U).square().sum((-1, -2))
        status[accepted & self._converged(J, Jn) & (shift <= 0.5 * change.abs())] = \
            int(Status.CONVERGED)
        predicted = bw.expected_change(1.0)
        k_shift = mu * bw.k.square().sum((-1, -2))
        stationary = (~accepted & bw.ok & (-predicted <= self.tol * J.abs())
                      & (k_shift <= 0.5 * predicted.abs()))
        status[stationary] = int(Status.CONVERGED)
        model = bw.expected_change(step)
        rho = torch.where(accepted, change / torch.where(accepted, model, -1.0), 0.0)
        good = accepted & (rho > 0.25)
        shrink = torch.clamp(1.0 - (2.0 * rho.clamp(max=1.0) - 1.0) ** 3, min=1.0 / 3.0)
        grown = torch.where(mu == 0, torch.full_like(mu, self.reg_min), mu * nu)
        mu = torch.where(good, mu * shrink, torch.where(stationary, mu, grown))
        nu = torch.where(good | (mu == self.reg_min), torch.full_like(nu, 2.0), nu * 2.0)
        status[~accepted & ~stationary & (mu > self.reg_max)] = int(Status.LINE_SEARCH_FAILED)
        status[~bw.finite] = int(Status.DIVERGED)
        return Xn, Un, Jn, status, mu, nu
