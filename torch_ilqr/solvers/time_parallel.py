"""Time-parallel iLQR: Gauss–Newton multiple shooting with no Python loop over time in any
pass (``ILQR(..., time_parallel=True)``; the sequential solver is ``torch_ilqr.solvers.ilqr``).

The state trajectory X is a variable next to U; the defects d_k = F(X_k, U_k) − X_{k+1} are
closed by the iterations.  Per iteration:
  1. F and its Jacobians at every (member, step) pair in one batched call each (backward
     Euler: one batched Newton solve over all steps, started from X_{k+1});
  2. the LQ subproblem with defects solved by associative scans (``parallel_lqr.solve_lq``):
     O(log N) sequential depth; on a CPU with numba by default one compiled Riccati
     recursion instead (``compiled_lq``, ``TimeParallel.lq_method``), which is faster there;
  3. X + α δX, U + α δU for α = 1, then every other step size α in one batched evaluation
     for the members it failed; the largest α that decreases the merit
     φ = J + σ Σ_k ‖d_k‖₁ by at least ``armijo`` times its directional derivative is taken
     (line_search=False: the full step, as Algorithm 1).  σ rises per member above
     1.1 max|λ| (λ the LQ costates) and so that the step is a descent direction (Nocedal &
     Wright, eq. 18.36); it never falls.
A member has converged when |J_old − J| <= tol |J_old| with both iterates' defects below
``defect_tol`` (1 + max|X|), or when no step decreases φ while the model predicts a decrease
below tol |J| at negligible defects; statuses are those of ``torch_ilqr.solvers.result.Status``.
Levenberg–Marquardt: a failed line search adds μ (tr R / m) I to R (a proximal term on δu,
which leaves the fixed points unchanged), μ × ``reg_factor``; LINE_SEARCH_FAILED above reg_max.
Shapes: x0 (B, n), X (B, N+1, n), U (B, N, m).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from torch_ilqr._internal.sparse import to_dense
from torch_ilqr.lq.parallel import LQ_METHODS, solve_lq
from torch_ilqr.lq.parallel_box import project_candidates, solve_bounded_lq
from torch_ilqr.lq.riccati import finite_rows, levenberg_marquardt_shift
from torch_ilqr.solvers.iterations import Members, converged, levenberg_marquardt, rows
from torch_ilqr.solvers.result import Status

INITS = ("rollout", "constant")


@dataclass(frozen=True)
class TimeParallel:
    """Options of the time-parallel mode: ``ILQR(..., time_parallel=TimeParallel(...))``.

    init: the first state trajectory, "constant" (X_k = x0 for all k: nothing sequential at
      all; cost_history[0] is then the cost of that infeasible trajectory) or "rollout"
      (simulate U0 from x0: one sequential pass before the iterations, so the first iterate
      is the sequential solver's; ~5x slower for backward Euler on the r = 5 Burgers ROM).
    defect_tol: relative defect bound for convergence (None: max(1e-10, 100 eps)).
    lq_method: how the LQ subproblems and linear recursions are solved: "scan" (associative
      scans, O(log N) depth: for GPUs), "compiled" (the O(N) recursions as compiled loops,
      ``torch_ilqr.lq.compiled``: CPU, needs numba) or "auto" (compiled for CPU tensors
      when numba is installed, else scans).  Same solutions to rounding.
    """

    init: str = "constant"
    defect_tol: float | None = None
    lq_method: str = "auto"

    def __post_init__(self):
        if self.init not in INITS:
            raise ValueError(f"init must be one of {INITS}, got {self.init!r}")
        if self.defect_tol is not None and not self.defect_tol > 0:
            raise ValueError(f"defect_tol must be > 0 or None, got {self.defect_tol}")
        if self.lq_method not in LQ_METHODS:
            raise ValueError(f"lq_method must be one of {LQ_METHODS}, got {self.lq_method!r}")


def options(value) -> TimeParallel | None:
    """ILQR's ``time_parallel`` argument (bool or TimeParallel) as options, or None (off)."""
    if isinstance(value, TimeParallel):
        return value
    if isinstance(value, bool):
        return TimeParallel() if value else None
    raise ValueError(f"time_parallel must be a bool or a TimeParallel, got {type(value)!r}")


def bytes_per_member(n: int, m: int, horizon: int, itemsize: int = 8) -> int:
    """Storage one member needs per iteration: scan elements and their levels, Jacobians,
    gains, line-search candidates (about 12 n² + 4 n m per step)."""
    return itemsize * horizon * (12 * n * n + 4 * n * m + 8 * (n + m))


def step_all(dyn, X: Tensor, U: Tensor) -> Tensor:
    """F(X_k, U_k) for every k: (B, N, n), started from X_{k+1} for implicit steps."""
    N = U.shape[1]
    if dyn.accepts_guess:
        return dyn.step(X[:, :N], U, X[:, 1:])
    return dyn.step(X[:, :N], U)


def _defects(F: Tensor, X: Tensor) -> Tensor:
    return F - X[:, 1:]


def _merit_terms(cost, X, U, F):
    """(J (B,), Σ‖d‖₁ (B,), max|d| (B,)) at (X, U) with F = F(X, U)."""
    d = _defects(F, X).abs_().flatten(1)
    return cost.evaluate(X, U), d.sum(-1), d.amax(-1)


class TimeParallelMode:
    """One Gauss–Newton multiple-shooting iteration for the active members, as a mode of
    ``torch_ilqr.solvers.iterations.iterate``; ``ilqr`` supplies tol, the line search and its
    regularization (see ``torch_ilqr.solvers.ilqr.ILQR``).  The members' ``box``: their
    ``ControlBounds`` (active-set LQ steps, ``torch_ilqr.lq.parallel_box``) or None.
    State: X, U, F = F(X, U) (B, N, n), J, Σ|d| (dsum), max|d| (dmax), mu, σ (sigma), G."""

    name = "time-parallel"

    def __init__(self, ilqr, opts: TimeParallel, dtype: torch.dtype):
        self.s = ilqr
        self.opts = opts
        eps = torch.finfo(dtype).eps
        self.dtol = opts.defect_tol if opts.defect_tol is not None else max(1e-10, 100 * eps)
        self.method = opts.lq_method

    def start(self, prob: Members, x0: Tensor, U: Tensor, X0: Tensor | None):
        """X0 (B, N+1, n) with X0[:, 0] = x0, else the first trajectory of ``opts.init``."""
        Bt, N, _ = U.shape
        if X0 is not None:
            X = X0
        elif self.opts.init == "rollout":
            X = prob.dyn.rollout(x0, U)
        else:
            X = x0.unsqueeze(1).expand(Bt, N + 1, x0.shape[-1]).clone()
        F = step_all(prob.dyn, X, U)
        J, dsum, dmax = _merit_terms(prob.cost, X, U, F)
        sigma = torch.zeros(Bt, dtype=x0.dtype, device=x0.device)
        state = {"X": X, "U": U, "F": F, "J": J, "dsum": dsum, "dmax": dmax, "sigma": sigma}
        return state, finite_rows(X, F, J)

    def step(self, prob: Members, state):
        names = ("X", "U", "F", "J", "dsum", "dmax", "mu", "sigma")
        out = self(prob, *(state[k] for k in names))
        return dict(zip((*names, "G"), (*out[:8], out[9]), strict=True)), out[8]

    def __call__(self, prob: Members, X, U, F, J, dsum, dmax, mu, sigma):
        s, cost = self.s, prob.cost
        Bn, N, m = U.shape
        A, Bu = prob.dyn.step_jacobians(X[:, :N], U, F)
        qx, ru, qN = cost.gradients(X, U)
        Q, Qf, R = to_dense(cost.Q), to_dense(cost.Qf), cost.R
        Rreg = levenberg_marquardt_shift(R, mu)  # R + μ (tr R / m) I, (B, m, m)
        if prob.box is None:
            lq = solve_lq(A, Bu, _defects(F, X), Q, Rreg, Qf, qx, ru, qN, self.method, R)
        else:  # clamped controls get δu = 0 (and zero gains)
            lq, _ = solve_bounded_lq(A, Bu, _defects(F, X), Q, Rreg, Qf, qx, ru, qN, U,
                                     prob.box.lower, prob.box.upper, method=self.method,
                                     R_model=R)
        dX, dU = lq.dX, lq.dU
        # model of J (full scale) along the step: slope g = ∇J·δ, curvature h = δᵀ∇²J δ
        g, h, costate = (2.0 * lq.model).unbind(-1)
        need = (g + 0.5 * h) / (0.5 * dsum)  # σ making Dφ <= −½ σ Σ‖d‖₁ − ½ h
        sigma = torch.where((dsum > 0.0) & (sigma < need), 1.1 * need, sigma)
        # an exact penalty needs σ > ‖λ‖∞, λ_k = 2 (s_k + S_k δx_k) the LQ costates of J
        sigma = torch.maximum(sigma, 1.1 * costate)
        slope = g - sigma * dsum
        phi = J + sigma * dsum
        scale = 1.0 + X.abs().flatten(1).amax(-1)
        feasible = dmax <= self.dtol * scale
        alphas = s.alphas if s.line_search else (1.0,)
        Xn, Un, Fn, Jn, dsn, dmn, accepted = self._search(prob, X, U, dX, dU, phi, slope,
                                                          sigma, alphas, lq.ok, F, J, dsum,
                                                          dmax, A, Bu, lq.G[..., 1:])
        status = torch.full_like(J, int(Status.RUNNING), dtype=torch.long)
        feasible_new = dmn <= self.dtol * (1.0 + Xn.abs().flatten(1).amax(-1))
        small = converged(J, Jn, s.tol)
        stationary = ~accepted & lq.ok & feasible & (-slope <= s.tol * J.abs())
        status = _mark(status, accepted & feasible & feasible_new & small | stationary,
                       Status.CONVERGED)
        if s.line_search:
            mu, failed = levenberg_marquardt(mu, ~accepted & ~stationary, s.line_search_options)
            status = _mark(status, failed, Status.LINE_SEARCH_FAILED)
            status = _mark(status, ~finite_rows(lq.G), Status.DIVERGED)
        else:
            status = _mark(status, ~lq.ok, Status.NOT_POSITIVE_DEFINITE)
            status = _mark(status, ~accepted & lq.ok | ~finite_rows(lq.G), Status.DIVERGED)
        return Xn, Un, Fn, Jn, dsn, dmn, mu, sigma, status, lq.G

    def _search(self, prob, X, U, dX, dU, phi, slope, sigma, alphas, ok, F, J, dsum, dmax,
                A, Bu, K):
        """The first α of ``alphas`` with sufficient merit decrease (line search) or α = 1
        when finite (full step): alphas[0] for every member, then all the others at once in
        one batch for the members it failed.  Returns the new iterate and who moved."""
        old = (X, U, F, J, dsum, dmax)
        picked, accepted = self._try(prob, X, U, dX, dU, phi, slope, sigma, alphas[:1], ok,
                                     A, Bu, K)
        retry = (~accepted & ok).nonzero().squeeze(1)
        if retry.numel() == 0 and bool(accepted.all()):
            return (*picked, accepted)
        out = [torch.where(_rows_mask(accepted, c), c, o) for c, o in zip(picked, old,
                                                                          strict=True)]
        if len(alphas) > 1 and retry.numel() > 0:
            sub = rows(retry, X, U, dX, dU, phi, slope, sigma, ok, A, Bu, K)
            p2, acc2 = self._try(prob.select(retry), *sub[:7], alphas[1:], *sub[7:])
            win = retry[acc2]
            for whole, part in zip(out, p2, strict=True):
                whole[win] = part[acc2]
            accepted = accepted.clone()
            accepted[win] = True
        return (*out, accepted)

    def _full_step(self, prob, Xc, Uc, phi, slope, sigma, ok):
        """``_try`` for α = 1 alone without bounds: no stacking, no gathers."""
        Fc = step_all(prob.dyn, Xc, Uc)
        Jc, dsc, dmc = _merit_terms(prob.cost, Xc, Uc, Fc)
        return (Xc, Uc, Fc, Jc, dsc, dmc), _full_step_accepted(self.s, Jc, dsc, phi, slope,
                                                               sigma, ok)

    def _try(self, prob, X, U, dX, dU, phi, slope, sigma, alphas, ok, A, Bu, K):
        """Candidates X + α δX, U + α δU for every α in one batched evaluation (with bounds:
        projected, ``parallel_box.project_candidates``); per member the first acceptable one:
        ((X, U, F, J, Σ|d|, max|d|) picked, accepted (B,))."""
        s = self.s
        Bn = X.shape[0]
        if prob.box is None and alphas == (1.0,):  # the full step, for every member
            return self._full_step(prob, X + dX, U + dU, phi, slope, sigma, ok)
        a = torch.tensor(alphas, dtype=X.dtype, device=X.device)
        na = a.numel()
        if prob.box is None:
            Xc = (X.unsqueeze(0) + a[:, None, None, None] * dX.unsqueeze(0)).flatten(0, 1)
            Uc = (U.unsqueeze(0) + a[:, None, None, None] * dU.unsqueeze(0)).flatten(0, 1)
        else:
            Xc, Uc = (c.flatten(0, 1) for c in project_candidates(
                X, U, dX, dU, a, A, Bu, K, prob.box.lower, prob.box.upper, self.method))
        rep = prob if na == 1 else prob.select(torch.arange(Bn, device=X.device).repeat(na))
        Fc = step_all(rep.dyn, Xc, Uc)
        Jc, dsc, dmc = _merit_terms(rep.cost, Xc, Uc, Fc)
        # J + Σ|d| is finite iff J, F and X_1..N are (X_0 = x0 is never moved)
        good = torch.isfinite(Jc + dsc).reshape(na, Bn) & ok.unsqueeze(0)
        if s.line_search:
            phic = (Jc + sigma.repeat(na) * dsc).reshape(na, Bn)
            good &= (phic < phi) & (phic - phi <= s.armijo * a[:, None] * slope)
        accepted = good.any(0)
        if na == 1:
            return (Xc, Uc, Fc, Jc, dsc, dmc), accepted
        first = torch.where(good, torch.arange(na, device=X.device)[:, None], na).amin(0)
        pick = first.clamp(max=na - 1) * Bn + torch.arange(Bn, device=X.device)
        picked = tuple(c.index_select(0, pick) for c in (Xc, Uc, Fc, Jc, dsc, dmc))
        return picked, accepted


def _full_step_accepted(s, Jc, dsc, phi, slope, sigma, ok) -> Tensor:
    """(B,) whether α = 1 is finite (J + Σ|d|: J, F and X_1..N finite) and, with a line
    search, decreases the merit φ by at least ``armijo`` times its slope."""
    good = torch.isfinite(Jc + dsc) & ok
    if s.line_search:
        phic = torch.addcmul(Jc, sigma, dsc)
        good &= (phic < phi) & (phic - phi <= s.armijo * slope)
    return good


def _mark(status: Tensor, mask: Tensor, value: Status) -> Tensor:
    """``status`` (B,) with ``value`` where ``mask`` (B,): a masked write without the
    host sync of indexing by a boolean mask."""
    return torch.where(mask, int(value), status)


def _rows_mask(mask: Tensor, like: Tensor) -> Tensor:
    return mask.reshape(-1, *([1] * (like.ndim - 1)))
