"""Backward-Euler steps of a descriptor system E ẋ = A x + N(x, x) + F u in O(n) per member:
the Newton iteration (``BackwardEulerNewton``) and the step's Jacobians, matrix-free or dense
by banded solves (``BackwardEulerLinearization``).  Built by ``DescriptorQuadraticSystem``'s
``backward_euler_newton`` and ``backward_euler_linearization``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from torch_ilqr._internal.newton import newton_tolerance
from torch_ilqr.systems import compiled
from torch_ilqr.systems.base import DescriptorModel
from torch_ilqr.systems.cyclic import CyclicTridiagonal, solve_cyclic_destroying


class BackwardEulerLinearization:
    """Backward-Euler step Jacobians of a descriptor system, matrix-free:
    A_k = S_k⁻¹ E (n, n) and B_k = S_k⁻¹ G (n, m) with S_k = E − dt J_k cyclic tridiagonal.

    ``newton`` S (..., 3, n) (one per step/member), ``mass`` E (3, n), ``input`` G = dt F
    (n, m).  Applying A_k, B_k or their transposes costs O(n) per vector (one banded solve);
    ``dense`` forms them all in O(n²) per step by banded solves with n + m right-hand sides
    (never a dense LU), for the Riccati sweep at moderate n.
    """

    def __init__(self, newton: CyclicTridiagonal, mass: CyclicTridiagonal, input_matrix: Tensor):
        self.newton, self.mass, self.input = newton, mass, input_matrix

    def apply_A(self, v: Tensor) -> Tensor:
        """A_k v (..., n) for v (..., n) with the batch of ``newton``."""
        return self.newton.solve_vec(self.mass.matvec(v))

    def apply_B(self, w: Tensor) -> Tensor:
        """B_k w (..., n) for w (..., m)."""
        return self.newton.solve_vec(w @ self.input.mT)

    def apply_A_transpose(self, v: Tensor) -> Tensor:
        """A_kᵀ v = Eᵀ S_k⁻ᵀ v (..., n)."""
        return self.mass.transpose().matvec(self.newton.transpose().solve_vec(v))

    def apply_B_transpose(self, v: Tensor) -> Tensor:
        """B_kᵀ v = Gᵀ S_k⁻ᵀ v (..., m)."""
        return self.newton.transpose().solve_vec(v) @ self.input

    def dense(self) -> tuple[Tensor, Tensor]:
        """(A (..., n, n), B (..., n, m)), one banded solve of [E | G] per step."""
        n = self.newton.n
        AB = self.newton.solve(torch.cat([self.mass.dense(), self.input], dim=-1))
        return AB[..., :n], AB[..., n:]


def _abs_max(v: Tensor) -> Tensor:
    """max|v| over the last dim, as max(max v, −min v): two reductions, no temporary (NaN
    propagates)."""
    return torch.maximum(v.amax(-1), v.amin(-1).neg_())


# polynomial extrapolation from x_k, x_{k-1}, ..., x_{k-d} to x_{k+1}, by degree d
_EXTRAPOLATION = {1: (2.0, -1.0), 2: (3.0, -3.0, 1.0), 3: (4.0, -6.0, 4.0, -1.0)}


def _column_ranges(F: Tensor) -> list[tuple[int, int, int, Tensor]] | None:
    """[(j, a, b, F[a:b, j])] with F[:, j] zero outside rows [a, b), one per nonzero column,
    when these ranges hold at most 4 n entries in all (Galerkin inputs: each row in one or two
    actuator intervals), so that F u costs O(n) instead of O(n m); None otherwise."""
    n, m = F.shape
    nz = F != 0
    out, total = [], 0
    for j in range(m):
        idx = torch.nonzero(nz[:, j]).flatten()
        if idx.numel() == 0:
            continue
        a, b = int(idx[0]), int(idx[-1]) + 1
        out.append((j, a, b, F[a:b, j].contiguous()))
        total += b - a
    return out if total <= 4 * n else None


class BackwardEulerNewton:
    """Newton's method for one backward-Euler step of a descriptor system, O(n) per member:
    R(y) = (E − dt A) y − dt N(y, y) − (E x + dt F u) = 0, Newton matrices
    S(y) = E − dt (A + J_N(y)) cyclic tridiagonal.

    Built by ``DescriptorQuadraticSystem.backward_euler_newton(dt, batch)``; it holds E − dt A,
    ‖E⁻¹‖∞'s bound and work buffers for ``batch`` members (y is kept in a periodically padded
    buffer, so neighbours are views, and R, S are formed in place: for Burgers' stencil from
    one difference and one sum).  ``solve`` runs the iteration (see its docstring).
    """

    def __init__(self, form: DescriptorModel, dt: float, batch: int):
        self.form, self.dt, self.batch = form, float(dt), int(batch)
        n, like = form.state_dim, form.F
        self.M = (form.mass_matrix - dt * form.linear_part).diagonals.contiguous()
        self.lam = form.convection_scale()
        Mc = self.M.double().cpu()
        const = bool((Mc == Mc[:, :1]).all()) and float(Mc[0, 0]) == float(Mc[2, 0])
        self._scalar = (float(Mc[0, 0]), float(Mc[1, 0])) if const else None
        self.mass_bound = float(form.mass_matrix.inverse_norm_bound())
        self.A_norm = float(form.linear_part.abs_row_sum_max())
        self.stencil_norm = float((form.stencil + form.stencil.mT).abs().sum())
        self._pad = [like.new_empty(batch, n + 2) for _ in range(2)]
        self._R = [like.new_empty(batch, n) for _ in range(2)]
        self._S = [like.new_empty(batch, 3, n) for _ in range(2)]
        self._tmp = like.new_empty(2, batch, min(n, self.chunk))
        self._c0 = like.new_empty(batch, n)
        self._chunk_max = like.new_empty(2, -(-n // self.chunk), batch)
        self._Ft = form.F.mT.contiguous()
        self._F_ranges = _column_ranges(form.F)
        self._delta = like.new_empty(batch, n)
        self._work = np.empty((2, n))
        # the numba kernels (CPU only); the torch/LAPACK code below otherwise
        self._compiled = compiled.available() and like.device.type == "cpu"

    # elementwise work runs in chunks of this many entries, so that its ~10 operands stay in
    # cache at large n (one pass over memory instead of one per operation)
    chunk = 1 << 14

    def _halo(self, which: int) -> None:
        P, n = self._pad[which], self.form.state_dim
        P[:, 0], P[:, -1] = P[:, n], P[:, 1]

    def _evaluate(self, which: int, c0: Tensor) -> Tensor:
        """R and S at the interior of pad[which] into R[which], S[which]; returns max|R|
        (batch,), taken chunk by chunk while R is in cache."""
        self._halo(which)
        P, R, S = self._pad[which], self._R[which], self._S[which]
        n = self.form.state_dim
        if self.lam is None:
            here = P[:, 1:n + 1]
            R.copy_(CyclicTridiagonal(self.M).matvec(here))
            R.sub_(self.form.generic_stencil_form(here), alpha=self.dt).sub_(c0)
            S.copy_(self.M - self.dt * self.form.generic_stencil_jacobian(here).diagonals)
            return _abs_max(R)
        k = self.dt * self.lam / 6.0
        if self._scalar is not None and self._compiled:
            ml, md = self._scalar
            Rmax = torch.empty(P.shape[0], dtype=P.dtype)
            for b in range(P.shape[0]):
                Rmax[b] = compiled.burgers_residual(P[b, 1:n + 1].numpy(), c0[b].numpy(), ml, md,
                                                    k, R[b].numpy(), S[b].numpy())
            return Rmax
        hi, lo = self._chunk_max
        for c, i in enumerate(range(0, n, self.chunk)):
            j = min(i + self.chunk, n)
            if c:  # the max of the previous chunk, still in cache
                torch.amax(R[:, i - self.chunk:i], -1, out=hi[c - 1])
                torch.amin(R[:, i - self.chunk:i], -1, out=lo[c - 1])
            prev, here, nxt = P[:, i:j], P[:, i + 1:j + 1], P[:, i + 2:j + 2]
            if self._scalar is not None:  # E − dt A = tridiag(ml, md, ml), constant
                self._evaluate_scalar(prev, here, nxt, R[:, i:j], S[:, :, i:j], c0[:, i:j], k,
                                      j - i)
                continue
            Ml, Md, Mu = self.M[:, i:j].unbind(0)
            Sl, Sd, Su = S[:, :, i:j].unbind(1)
            Rc = R[:, i:j]
            diff, total = self._tmp[:, :, :j - i].unbind(0)
            torch.sub(prev, nxt, out=diff)
            torch.add(prev, here, out=total).add_(nxt)
            torch.mul(Md, here, out=Rc)
            Rc.addcmul_(Ml, prev).addcmul_(Mu, nxt).addcmul_(diff, total, value=-k)
            Rc.sub_(c0[:, i:j])
            torch.add(Md, diff, alpha=-k, out=Sd)
            torch.add(Ml, total, alpha=-k, out=Sl).add_(diff, alpha=-k)
            torch.add(Mu, diff, alpha=-k, out=Su).add_(total, alpha=k)
        last = (n - 1) // self.chunk * self.chunk
        torch.amax(R[:, last:], -1, out=hi[-1])
        torch.amin(R[:, last:], -1, out=lo[-1])
        return torch.maximum(hi.amax(0), lo.amin(0).neg_())

    def _evaluate_scalar(self, prev, here, nxt, R, S, c0, k, width) -> None:
        """One chunk of R, S when E − dt A has constant diagonals ml, md, ml: with
        d = prev − nxt, s = prev + here + nxt, t = ml − k d:
        R = (md − ml) here + s t − c0, S = [t − k s, t + (md − ml), t + k s]."""
        ml, md = self._scalar
        diff, total = self._tmp[:, :, :width].unbind(0)
        Sl, Sd, Su = S.unbind(1)
        torch.sub(prev, nxt, out=diff)
        torch.add(prev, here, out=total).add_(nxt)
        t = diff.mul_(-k).add_(ml)
        torch.mul(total, t, out=R).add_(here, alpha=md - ml).sub_(c0)
        torch.add(t, md - ml, out=Sd)
        torch.add(t, total, alpha=-k, out=Sl)
        torch.add(t, total, alpha=k, out=Su)

    def _newton_step(self, S: Tensor, R: Tensor, delta: Tensor) -> bool:
        """delta = S⁻¹ R for one member (S (3, n) may be overwritten); False (delta NaN) when
        S is singular.  The numba Thomas solve, or LAPACK where it declines (S not diagonally
        dominant, or a tiny pivot or corner correction)."""
        if self._compiled and compiled.cyclic_solve(S[0].numpy(), S[1].numpy(), S[2].numpy(),
                                                    R.numpy(), delta.numpy(), self._work) == 0:
            return True
        Sb = S.numpy() if S.device.type == "cpu" else S.cpu().numpy()
        return solve_cyclic_destroying(Sb[0], Sb[1], Sb[2], R.cpu().numpy(), self._work, delta)

    def _mass_product(self, x: Tensor, out: Tensor) -> None:
        """out = E x (batch, n), read from x (batch, n) directly (compiled, or in chunks with
        the two periodic end rows on their own)."""
        n, E = self.form.state_dim, self.form.E_diagonals
        if self._compiled:
            for b in range(x.shape[0]):
                compiled.cyclic_matvec(E.numpy(), x[b].numpy(), out[b].numpy())
            return
        for i in range(1, n - 1, self.chunk):
            j = min(i + self.chunk, n - 1)
            c = out[:, i:j]
            torch.mul(E[1, i:j], x[:, i:j], out=c)
            c.addcmul_(E[0, i:j], x[:, i - 1:j - 1]).addcmul_(E[2, i:j], x[:, i + 1:j + 1])
        for i, lo, hi in ((0, n - 1, 1), (n - 1, n - 2, 0)):
            c = out[:, i]
            torch.mul(E[1, i], x[:, i], out=c)
            c.add_(E[0, i] * x[:, lo]).add_(E[2, i] * x[:, hi])

    def _constant(self, x: Tensor, u: Tensor) -> Tensor:
        """c0 = E x + dt F u (batch, n); F u over the nonzero row range of each column of F."""
        c0 = self._c0
        self._mass_product(x, c0)
        if self._F_ranges is None:
            return c0.addmm_(u, self._Ft, alpha=self.dt)
        for j, a, b, col in self._F_ranges:
            c0[:, a:b].addcmul_(u[:, j:j + 1], col, value=self.dt)
        return c0

    def solve(self, x: Tensor, u: Tensor, guess: Tensor | None, newton_tol: float,
              max_iter: int, out: Tensor | None = None,
              previous: tuple[Tensor, ...] = ()) -> tuple[Tensor, int]:
        """y (batch, n) with R(y) = 0 from x (batch, n), u (batch, m), and the iterations run;
        y is written to ``out`` (batch, n) when given.  Starts from ``guess``, or, without
        one, from the polynomial extrapolation through x and ``previous`` (the 1–3 states
        before x, newest first, (batch, n) each; formed in the solver's buffer): 2 x − p1,
        3 x − 3 p1 + p2 or 4 x − 6 p1 + 4 p2 − p3; or from x.

        Tolerance: tol = max(newton_tol, floor) (1 + max|x|), floor = eps (3 + dt ‖E⁻¹‖∞
        (‖A‖∞ + Σ|T + Tᵀ| max|x|)), the rounding level of r = E⁻¹R (‖E⁻¹‖∞ by Varah's bound;
        ``dynamics.newton_tolerance``, shared with the dense path).
        A member has converged when
          (a) its residual is certified small, ‖E⁻¹‖∞ max|R(y)| <= tol (so max|r| <= tol; this
              lets an exact ``guess`` pass with no solve), or
          (b) after a full Newton step y ← y − δ its increment is small: max|δ| <= tol, or
              θ/(1 − θ) max|δ| <= tol with θ = max|δ| / max|δ_prev| < 1 the observed rate
              (the remaining error's estimate of Hairer & Wanner, §IV.8); no residual is
              formed after that step.
        A step that does not reduce max|R| is rejected and its length halved (its δ is kept;
        the length doubles again, up to 1, after each accepted step).  After ``max_iter``
        iterations a member that has not converged keeps its y if max|E⁻¹R(y)| <= 10 tol
        (one mass solve, only then) and gets NaN otherwise; a non-finite member gets NaN.
        """
        form, dt = self.form, self.dt
        n = form.state_dim
        c0 = self._constant(x, u)
        xmax = _abs_max(x)
        tol = newton_tolerance(newton_tol, xmax,
                               dt * self.mass_bound * (self.A_norm + self.stencil_norm * xmax))
        cur, trial = 0, 1
        start = self._pad[cur][:, 1:n + 1]
        if guess is None and previous:
            coefficients = _EXTRAPOLATION[len(previous)]
            torch.mul(x, coefficients[0], out=start)
            for c, p in zip(coefficients[1:], previous, strict=True):
                start.add_(p, alpha=c)
        else:
            start.copy_(x if guess is None else guess)
        Rmax = self._evaluate(cur, c0)
        done = self.mass_bound * Rmax <= tol
        alive = torch.isfinite(Rmax)
        length = torch.ones_like(Rmax)
        dmax = torch.full_like(Rmax, float("inf"))
        prev = torch.full_like(Rmax, float("inf"))
        fresh = torch.zeros_like(done)  # members whose δ is the Newton step at their y
        delta = self._delta
        its = 0
        for _ in range(max_iter):
            active = ~done & alive
            if not bool(active.any()):
                break
            its += 1
            R, S = self._R[cur], self._S[cur]
            for b in torch.nonzero(active & ~fresh).flatten().tolist():
                alive[b] = self._newton_step(S[b], R[b], delta[b])
            new = active & ~fresh
            dmax_new = _abs_max(delta)
            dmax = torch.where(new, dmax_new, dmax)
            theta = torch.where(torch.isfinite(prev), dmax / prev, torch.inf)
            conv = active & alive & ((dmax <= tol) | ((theta < 1) & (theta / (1 - theta) * dmax
                                                                     <= tol)))
            fresh = fresh | new
            Y = self._pad[cur][:, 1:n + 1]
            if bool(conv.any()):
                if bool(conv.all()) and out is not None:  # all done: y − δ straight to out
                    torch.sub(Y, delta, out=out)
                    return out, its
                if bool(conv.all()):
                    Y.sub_(delta)
                else:
                    Y.sub_(delta * conv.unsqueeze(-1))
                done = done | conv
            step = active & alive & ~conv
            if not bool(step.any()):
                continue
            Yt = self._pad[trial][:, 1:n + 1]
            torch.addcmul(Y, length.unsqueeze(-1), delta, value=-1.0, out=Yt)
            Rmax_t = self._evaluate(trial, c0)
            better = step & (Rmax_t < Rmax)
            if bool((better == step).all()) and bool(step.all()):
                cur, trial = trial, cur
            elif bool(better.any()):
                idx = torch.nonzero(better).flatten()
                for bufs in (self._pad, self._R, self._S):
                    bufs[cur][idx] = bufs[trial][idx]
            full = length == 1
            prev = torch.where(better, torch.where(full, dmax, torch.inf), prev)
            prev = torch.where(step & ~better, torch.inf, prev)
            Rmax = torch.where(better, Rmax_t, Rmax)
            fresh = fresh & ~better
            length = torch.where(better, (2 * length).clamp(max=1.0),
                                 torch.where(step, 0.5 * length, length))
            done = done | (better & (self.mass_bound * Rmax <= tol))
        y = self._pad[cur][:, 1:n + 1]
        y = y.clone() if out is None else out.copy_(y)
        left = ~done & alive
        if bool(left.any()):
            r = form.apply_mass_inverse(self._R[cur][left]).abs().amax(-1)
            rescued = torch.zeros_like(done)
            rescued[left] = r <= 10.0 * tol[left]
            done = done | rescued
        if not bool((done & alive).all()):
            y[~(done & alive)] = float("nan")
        return y, its
