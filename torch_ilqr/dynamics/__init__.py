"""Discrete-time dynamics x_{k+1} = F(x_k, u_k) and their Jacobians.

Shapes: x (..., n), u (..., m); trajectories X (..., N+1, n), U (..., N, m);
Jacobians A (..., N, n, n) = dF/dx, B (..., N, n, m) = dF/du.
A continuous-time system (``forward(x, u) -> xdot``, see ``torch_ilqr.systems``) becomes a
``DiscreteDynamics`` through ``discretize(system, dt, method)``.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import torch
from torch import Tensor, nn

from torch_ilqr._internal.jacobians import autograd_jacobians
from torch_ilqr._internal.linalg import matvec
from torch_ilqr._internal.newton import RESIDUAL_TERMS, newton_tolerance  # noqa: F401
from torch_ilqr._internal.validation import check_positive
from torch_ilqr.dynamics import compiled_rollout

METHODS = ("euler", "rk4", "backward_euler")

StepFn = Callable[[Tensor, Tensor], Tensor]
JacobianFn = Callable[[Tensor, Tensor], tuple[Tensor, Tensor]]




class DiscreteDynamics(nn.Module):
    """A discrete-time map ``step_fn(x, u) -> x_next``, batched over leading dims.

    ``jacobian_fn(x, u) -> (A (..., n, n), B (..., n, m))`` gives its Jacobians; without it they
    come from one vmapped ``torch.func.jacrev`` call over all (member, step) pairs.
    """

    def __init__(
        self,
        step_fn: StepFn | None = None,
        *,
        state_dim: int,
        control_dim: int,
        jacobian_fn: JacobianFn | None = None,
    ):
        super().__init__()
        if int(state_dim) < 1 or int(control_dim) < 1:
            raise ValueError(
                f"state_dim and control_dim must be >= 1, got {state_dim} and {control_dim}"
            )
        if step_fn is not None and not callable(step_fn):
            raise ValueError(f"step_fn must be callable, got {type(step_fn)!r}")
        self.state_dim = int(state_dim)
        self.control_dim = int(control_dim)
        self._step_fn = step_fn
        self._jacobian_fn = jacobian_fn

    # True when step() solves for x_next and accepts ``guess`` (..., n) and ``nominal_A``
    # (..., n, n), its Jacobian dF/dx at a nearby point: the solver's forward pass then passes
    # its linear prediction X_{k+1} + A_k δx + B_k δu and A_k.
    accepts_guess: bool = False
    # True when step() takes ``previous`` (earlier states, newest first) for its Newton start
    accepts_history: bool = False

    # -- the map -------------------------------------------------------------------------
    def step(self, x: Tensor, u: Tensor, guess: Tensor | None = None,
             nominal_A: Tensor | None = None) -> Tensor:
        """x (..., n), u (..., m) -> x_next (..., n); explicit maps ignore the hints."""
        if self._step_fn is None:
            raise NotImplementedError("DiscreteDynamics needs a step_fn or a step() override")
        return self._step_fn(x, u)

    def forward(self, x: Tensor, u: Tensor) -> Tensor:
        return self.step(x, u)

    def select(self, idx: Tensor) -> DiscreteDynamics:
        """The dynamics of batch members ``idx``: self, unless members have their own models."""
        return self

    def rollout(self, x0: Tensor, U: Tensor) -> Tensor:
        """Open-loop simulation. x0 (..., n), U (..., N, m) -> X (..., N+1, n)."""
        xs = [x0]
        for k in range(U.shape[-2]):
            xs.append(self.step(xs[-1], U[..., k, :]))
        return torch.stack(xs, dim=-2)

    # -- Jacobians -----------------------------------------------------------------------
    def step_jacobians(
        self, x: Tensor, u: Tensor, x_next: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """Jacobians at (x, u) pairs with equal leading dims: (..., n, n), (..., n, m).

        ``x_next = step(x, u)`` may be passed when known (implicit methods use it).
        """
        if self._jacobian_fn is not None:
            return self._jacobian_fn(x, u)
        return autograd_jacobians(self.step, x, u)

    def linearize(self, X: Tensor, U: Tensor) -> tuple[Tensor, Tensor]:
        """A_k = dF/dx, B_k = dF/du at every (x_k, u_k), all steps in one batched call.

        X (..., N+1, n) (a trajectory, whose x_{k+1} implicit methods reuse) or (..., N, n);
        U (..., N, m).  Returns A (..., N, n, n), B (..., N, n, m).
        """
        N = U.shape[-2]
        if X.shape[-2] not in (N, N + 1):
            raise ValueError(
                f"X must have N or N+1 = {N} or {N + 1} time steps to match U, "
                f"got X {tuple(X.shape)} and U {tuple(U.shape)}"
            )
        x_next = X[..., 1:, :] if X.shape[-2] == N + 1 else None
        return self.step_jacobians(X[..., :N, :], U, x_next)

    def sparse_linearize(self, X: Tensor, U: Tensor):
        """``linearize`` with A in sparse form, (pattern, A's values (..., N, nnz), B
        (..., N, n, m)) for a ``ColumnPattern`` shared by every step, where the dynamics know
        one (``DiscretizedSystem`` by explicit Euler of a system with ``sparse_jacobians``);
        else None.  The compiled backward pass then costs O(n · nnz) per step, not O(n³)."""
        return None

    def extra_repr(self) -> str:
        return f"state_dim={self.state_dim}, control_dim={self.control_dim}"


class DiscretizedSystem(DiscreteDynamics):
    """A continuous-time system stepped by explicit Euler, RK4 or backward Euler.

    Backward Euler solves x⁺ − x − dt·f(x⁺, u) = 0 by batched Newton with Levenberg–Marquardt
    damping; its Jacobians follow from the implicit-function theorem at the solution:
    dx⁺/dx = (I − dt f_x(x⁺, u))⁻¹, dx⁺/du = (I − dt f_x(x⁺, u))⁻¹ dt f_u(x⁺, u).
    A member whose Newton solve does not converge gets a NaN state (the solver then reports it
    as diverged).

    A system with a descriptor form (``system.descriptor_form()`` returning a
    ``DescriptorQuadraticSystem``, e.g. ``Burgers(..., sparse=True)``) is stepped in O(n):
    explicit methods through its ``forward`` = E⁻¹ rhs, backward Euler by Newton on
    E (y − x) = dt (A y + N(y, y) + F u) with cyclic tridiagonal Newton matrices (see
    ``_descriptor_step``), and its Jacobians by banded solves (``banded_linearization`` gives
    them matrix-free).  ``newton_iterations`` / ``implicit_steps`` count that path's work.
    """

    def __init__(
        self,
        system: nn.Module,
        dt: float,
        method: str = "rk4",
        *,
        newton_tol: float = 1e-12,
        newton_max_iter: int = 50,
        chord_steps: int = 4,
    ):
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        from torch_ilqr.systems.base import ControlSystem  # (systems import this module)
        if not isinstance(system, ControlSystem):
            raise ValueError(f"system must be a torch_ilqr.systems.ControlSystem (subclass "
                             f"it: it declares the fast paths discretize uses), got "
                             f"{type(system).__name__}")
        super().__init__(state_dim=system.state_dim, control_dim=system.control_dim)
        self.system = system
        self.dt = check_positive(dt, "dt")
        self.method = method
        self.newton_tol = float(newton_tol)
        self.newton_max_iter = int(newton_max_iter)
        self.chord_steps = int(chord_steps)
        self.newton_iterations = 0  # descriptor path: Newton iterations and steps so far
        self.implicit_steps = 0

    def _descriptor(self):
        """The system's descriptor form, or None for a dense system."""
        return self.system.descriptor_form()

    def extra_repr(self) -> str:
        return f"dt={self.dt}, method={self.method!r}"

    @property
    def accepts_guess(self) -> bool:
        return self.method == "backward_euler"

    def select(self, idx: Tensor) -> DiscretizedSystem:
        system = self.system.select(idx)
        if system is self.system:
            return self
        new = copy.copy(self)
        new._modules = dict(self._modules)
        new._modules["system"] = system
        return new

    def _fjac(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        return self.system.jacobians(x, u)

    def rollout(self, x0: Tensor, U: Tensor) -> Tensor:
        """Open-loop simulation, X (..., N+1, n).  Backward Euler of a descriptor system fills
        a preallocated X and starts each Newton solve from the polynomial extrapolation
        through x_k and up to three earlier states (4 x_k − 6 x_{k−1} + 4 x_{k−2} − x_{k−3}
        from k = 3); backward Euler of a small dense quadratic model (a ROM) runs as one
        compiled loop where ``compiled_rollout.applies``; every other case is
        ``DiscreteDynamics.rollout``."""
        if self.method != "backward_euler":
            return super().rollout(x0, U)
        if self._descriptor() is None:
            if compiled_rollout.applies(self, x0, U):
                return compiled_rollout.rollout(self, x0, U)
            return super().rollout(x0, U)
        N, n = U.shape[-2], x0.shape[-1]
        lead = torch.broadcast_shapes(x0.shape[:-1], U.shape[:-2])
        X = x0.new_empty(*lead, N + 1, n)
        X[..., 0, :] = x0
        form = self._descriptor()
        for k in range(N):
            self._descriptor_step(form, X[..., k, :], U[..., k, :], None,
                                  out=X[..., k + 1, :],
                                  previous=tuple(X[..., k - j, :] for j in range(1, min(k, 3) + 1)))
        return X

    # -- steps ---------------------------------------------------------------------------
    @property
    def accepts_history(self) -> bool:
        """True when ``step`` uses ``previous`` (backward Euler of a descriptor system: its
        Newton solve starts from the extrapolation through x and the earlier states)."""
        return self.method == "backward_euler" and self._descriptor() is not None

    def step(self, x: Tensor, u: Tensor, guess: Tensor | None = None,
             nominal_A: Tensor | None = None, previous: tuple[Tensor, ...] = ()) -> Tensor:
        """x_next (..., n).  ``previous``: up to three earlier states, newest first, used by
        ``accepts_history`` dynamics for the Newton start (ignored otherwise)."""
        f, dt = self.system, self.dt
        if previous and guess is None and self.accepts_history:
            return self._descriptor_step(self._descriptor(), x, u, None,
                                         previous=tuple(previous[:3]))
        if self.method == "euler":
            return torch.add(x, f(x, u), alpha=dt)
        if self.method == "rk4":
            k1 = f(x, u)
            k2 = f(x + 0.5 * dt * k1, u)
            k3 = f(x + 0.5 * dt * k2, u)
            k4 = f(x + dt * k3, u)
            return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return self._implicit_step(x, u, guess, nominal_A)

    def _implicit_step(self, x: Tensor, u: Tensor, guess: Tensor | None = None,
                       nominal_A: Tensor | None = None) -> Tensor:
        """Backward Euler: solve r(y) = y − x − dt f(y, u) = 0, batched.

        Starts from ``guess`` or the explicit Euler predictor.  With ``nominal_A`` — dx⁺/dx at
        a nearby solution, which for backward Euler is (I − dt f_x)⁻¹, the inverse Newton
        matrix there — the first corrections are chord steps y ← y − A r(y) (one product each).
        Then Newton steps; a member whose step does not reduce ‖r‖ switches to
        Levenberg–Marquardt steps (JᵀJ + λI) δ = −Jᵀr with λ adapted per member.
        Leading dims are kept (a stacked system reads its member dim from them).
        A descriptor system goes to ``_descriptor_step`` instead.
        """
        form = self._descriptor()
        if form is not None:
            return self._descriptor_step(form, x, u, guess)
        f, dt = self.system, self.dt

        def residual(y: Tensor) -> tuple[Tensor, Tensor]:
            r = y - x - dt * f(y, u)
            return r, torch.linalg.vector_norm(r, float("inf"), dim=-1)

        y = x + dt * f(x, u) if guess is None else guess
        r, rmax = residual(y)
        tol = newton_tolerance(self.newton_tol, torch.linalg.vector_norm(x, float("inf"), dim=-1))
        # NaN compares false below: a non-finite member counts as done (it cannot recover)
        if nominal_A is not None:  # chord steps; any member whose residual grows ends them
            for _ in range(self.chord_steps):
                if not bool((rmax > tol).any()):
                    return y
                y_new = y - matvec(nominal_A, r)
                r_new, rmax_new = residual(y_new)
                if not bool((rmax_new <= rmax).all()):
                    keep = (rmax_new < rmax).unsqueeze(-1)
                    y, r = torch.where(keep, y_new, y), torch.where(keep, r_new, r)
                    rmax = torch.minimum(rmax, rmax_new)
                    break
                y, r, rmax = y_new, r_new, rmax_new
        return self._newton(x, u, y, r, rmax, tol, residual)

    def _newton(self, x, u, y, r, rmax, tol, residual) -> Tensor:
        """Newton steps from y; a member whose step does not reduce max|r| switches to
        Levenberg–Marquardt steps (JᵀJ + λI) δ = −Jᵀr with λ adapted per member.  ``tol``
        (``newton_tolerance``) is raised to the rounding floor each Jacobian shows."""
        eye = torch.eye(x.shape[-1], dtype=x.dtype, device=x.device)
        xmax = torch.linalg.vector_norm(x, float("inf"), dim=-1)
        lam = None
        for _ in range(self.newton_max_iter):
            if not bool((rmax > tol).any()):
                break
            dtfx = self.dt * self._fjac(y, u)[0]
            J = eye - dtfx
            # the rounding floor of r grows with ‖dt f_y‖∞: raise tol to it
            bound = torch.linalg.matrix_norm(dtfx, float("inf"))
            tol = torch.maximum(tol, newton_tolerance(self.newton_tol, xmax, bound))
            if lam is None:
                delta = torch.linalg.solve(J, r.unsqueeze(-1)).squeeze(-1)
            else:
                H = J.mT @ J + lam[..., None, None] * eye
                delta = torch.linalg.solve(H, J.mT @ r.unsqueeze(-1)).squeeze(-1)
            y_try = y - delta
            r_try, m_try = residual(y_try)
            better = m_try < rmax
            y = torch.where(better[..., None], y_try, y)
            r = torch.where(better[..., None], r_try, r)
            rmax = torch.where(better, m_try, rmax)
            if lam is not None or not bool((better | ~(rmax > tol)).all()):
                lam = torch.zeros_like(rmax) if lam is None else lam
                lam = torch.where(better, lam * 0.1, torch.clamp(lam * 10.0, min=1e-10))
        failed = ~(rmax <= 10.0 * tol)
        return torch.where(failed[..., None], torch.full_like(y, float("nan")), y)

    def _descriptor_step(self, form, x: Tensor, u: Tensor, guess: Tensor | None,
                         out: Tensor | None = None,
                         previous: tuple[Tensor, ...] = ()) -> Tensor:
        """Backward Euler for E ẋ = A x + N(x, x) + F u: solve
        R(y) = E (y − x) − dt (A y + N(y, y) + F u) = 0 by Newton, batched, O(n) per member.

        Each Newton matrix E − dt (A + J_N(y)) is cyclic tridiagonal and solved per member
        (LAPACK gtsv in place, see ``BackwardEulerNewton``).  A member has converged when its
        residual is certified small, ‖E⁻¹‖∞ max|R| <= tol (so max|E⁻¹R| <= tol, as on the dense
        path), or when its last full Newton increment δ is small, max|δ| <= tol or
        θ/(1 − θ) max|δ| <= tol with θ the observed contraction max|δ_k| / max|δ_{k−1}| < 1;
        tol = newton_tol (1 + max|x|), newton_tol raised to the rounding floor
        eps dt ‖E⁻¹‖∞ (‖A‖∞ + Σ|T + Tᵀ| max|x|) (Varah's bound for ‖E⁻¹‖∞; ~1e-10 at n = 1e5,
        ~1e-16 at n = 101).  No mass solve runs per iteration.  A member whose step does not
        reduce max|R| rejects it and halves its step length (doubled again, up to 1, after
        each accepted step); a member not converged after newton_max_iter iterations keeps its
        y only if max|E⁻¹R| <= 10 tol and gets NaN otherwise (that member only).  Starts from
        ``guess``, or the polynomial extrapolation through x and ``previous`` (1–3 earlier
        states, newest first; ``rollout`` passes x_{k−1}, x_{k−2}, x_{k−3}: the cubic one took
        ~10 % fewer Newton iterations than the linear one on Burgers at n = 10⁶), or y = x;
        writes
        x⁺ to ``out`` (..., n) when given.  ``nominal_A`` is not used: one banded Newton step
        costs less than one product with the dense (n, n) matrix.
        """
        n = x.shape[-1]
        lead = torch.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        for g in (guess, *previous):
            if g is not None:
                lead = torch.broadcast_shapes(lead, g.shape[:-1])
        B = 1
        for s in lead:
            B *= s
        flat = (x.expand(*lead, n).reshape(B, n),
                u.expand(*lead, u.shape[-1]).reshape(B, u.shape[-1]),
                None if guess is None else guess.expand(*lead, n).reshape(B, n))
        prev = tuple(p.expand(*lead, n).reshape(B, n) for p in previous)
        newton = form.backward_euler_newton(self.dt, B)
        dest = None
        if out is not None:
            dest = out.view(B, n) if out.is_contiguous() else out.reshape(B, n)
        y, its = newton.solve(*flat, self.newton_tol, self.newton_max_iter, out=dest,
                              previous=prev)
        self.implicit_steps += 1
        self.newton_iterations += its
        if out is not None:
            if y.data_ptr() != out.data_ptr():
                out.copy_(y.reshape(out.shape))
            return out
        return y.reshape(*lead, n)

    # -- Jacobians -----------------------------------------------------------------------
    def banded_linearization(self, X: Tensor, U: Tensor):
        """Matrix-free backward-Euler Jacobians of a descriptor system along a trajectory:
        A_k = (E − dt J_k)⁻¹ E, B_k = (E − dt J_k)⁻¹ dt F with J_k = A + J_N(x_{k+1}), kept as
        the Newton matrices' diagonals (..., N, 3, n); see ``BackwardEulerLinearization``.
        X (..., N+1, n), U (..., N, m)."""
        form = self._descriptor()
        if form is None or self.method != "backward_euler":
            raise ValueError("banded_linearization needs method='backward_euler' and a system "
                             "with a descriptor form (e.g. Burgers(..., sparse=True))")
        if X.shape[-2] != U.shape[-2] + 1:
            raise ValueError(f"X must have N+1 = {U.shape[-2] + 1} time steps, got "
                             f"{tuple(X.shape)}")
        return form.backward_euler_linearization(X[..., 1:, :], self.dt)

    def sparse_linearize(self, X: Tensor, U: Tensor):
        """Explicit Euler of a system with ``sparse_jacobians(x, u)`` (e.g. a
        ``QuadraticSystem`` with a sparse quadratic term): A_k = I + dt f_x on f_x's pattern."""
        if self.method != "euler":
            return None
        found = self.system.sparse_jacobians(X[..., :U.shape[-2], :], U)
        if found is None:
            return None
        pattern, fx, fu = found
        values = self.dt * fx
        values[..., pattern.diagonal] += 1.0
        return pattern, values, self.dt * fu

    def step_jacobians(
        self, x: Tensor, u: Tensor, x_next: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        dt, n = self.dt, self.state_dim
        form = self._descriptor() if self.method == "backward_euler" else None
        if form is not None:
            if x_next is None:
                x_next = self._implicit_step(x, u)
            x_next = x_next.expand(*torch.broadcast_shapes(x.shape[:-1], u.shape[:-1]), n)
            return form.backward_euler_linearization(x_next, dt).dense()
        eye = torch.eye(n, dtype=x.dtype, device=x.device)
        if self.method == "euler":
            fx, fu = self._fjac(x, u)
            return eye + dt * fx, dt * fu
        if self.method == "rk4":
            if self.system.analytic_jacobians:
                return self._rk4_chain_jacobians(x, u)
            return autograd_jacobians(self.step, x, u)
        if x_next is None:
            x_next = self._implicit_step(x, u)
        fx, fu = self._fjac(x_next, u)
        J = eye - dt * fx
        AB = torch.linalg.solve(J, torch.cat([eye.expand_as(J), dt * fu], dim=-1))
        return AB[..., :n], AB[..., n:]

    def _rk4_chain_jacobians(self, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """Chain rule through the four RK4 stages with the system's analytic Jacobians."""
        f, dt = self.system, self.dt
        eye = torch.eye(self.state_dim, dtype=x.dtype, device=x.device)
        dAx, dAu = torch.zeros_like(eye).expand(*x.shape[:-1], -1, -1), None
        k_sum_x, k_sum_u = 0.0, 0.0
        xi, k_prev = x, None
        for c, w in ((0.0, 1.0), (0.5, 2.0), (0.5, 2.0), (1.0, 1.0)):
            if k_prev is not None:
                xi = x + c * dt * k_prev
            fx, fu = self._fjac(xi, u)
            # d(stage input)/dx = I + c dt dk_prev/dx, likewise for u
            sx = eye + c * dt * dAx
            dkx = fx @ sx
            dku = fu if dAu is None else fx @ (c * dt * dAu) + fu
            k_sum_x = k_sum_x + w * dkx
            k_sum_u = k_sum_u + w * dku
            dAx, dAu = dkx, dku
            k_prev = f(xi, u)
        return eye + (dt / 6.0) * k_sum_x, (dt / 6.0) * k_sum_u


def discretize(system: nn.Module, dt: float, method: str = "rk4", **kwargs) -> DiscretizedSystem:
    """Discrete-time dynamics of a continuous system; ``method`` in euler, rk4, backward_euler."""
    return DiscretizedSystem(system, dt, method, **kwargs)
