"""Coarse-to-fine time grids (thesis Sec. 2.4.2): solve with few steps, carry the controls to a
finer grid of the same time span, refine there; any number of levels.

``make_solver(N)`` builds the ``ILQR`` of the N-step problem (dynamics with dt = T / N, and the
cost of that grid: a Riemann-sum cost Σ_k (x_kᵀQx_k + u_kᵀRu_k) should scale Q and R by
N_fine / N to stay comparable across grids).
Shapes: U (..., N, m) on a uniform grid of N steps; B batch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from torch_ilqr._internal.validation import as_tensor
from torch_ilqr.solvers.ilqr import ILQR
from torch_ilqr.solvers.result import ILQRResult

INTERPOLATIONS = ("zoh", "linear")
Embedding = Callable[[Tensor, int], Tensor]


def interpolate_controls(U: Tensor, N: int, mode: str = "zoh") -> Tensor:
    """Controls on Nc uniform steps -> N uniform steps of the same span. U (..., Nc, m).

    "zoh": fine step j takes the coarse control whose interval holds its midpoint.
    "linear": piecewise-linear through the coarse controls placed at their intervals'
    midpoints, held constant before the first and after the last midpoint.
    Returns (..., N, m).
    """
    U = as_tensor(U, "U")
    if U.ndim < 2 or U.shape[-2] < 1:
        raise ValueError(f"U must have shape (..., Nc, m) with Nc >= 1, got {tuple(U.shape)}")
    if isinstance(N, bool) or int(N) != N or N < 1:
        raise ValueError(f"N must be an integer >= 1, got {N!r}")
    if mode not in INTERPOLATIONS:
        raise ValueError(f"mode must be one of {INTERPOLATIONS}, got {mode!r}")
    Nc = U.shape[-2]
    # fine midpoints in coarse-step units
    c = (torch.arange(int(N), dtype=U.dtype, device=U.device) + 0.5) * (Nc / N)
    if mode == "zoh":
        return U[..., c.floor().long().clamp(max=Nc - 1), :]
    s = (c - 0.5).clamp(0, Nc - 1)
    i0 = s.floor().long().clamp(max=max(Nc - 2, 0))
    i1 = (i0 + 1).clamp(max=Nc - 1)
    w = (s - i0).unsqueeze(-1)
    return U[..., i0, :] * (1 - w) + U[..., i1, :] * w


@dataclass(frozen=True)
class CoarseToFineResult:
    """levels: one ILQRResult per grid, coarsest first; horizons: their N."""

    levels: tuple[ILQRResult, ...]
    horizons: tuple[int, ...]

    @property
    def result(self) -> ILQRResult:
        """The finest grid's solution."""
        return self.levels[-1]

    @property
    def iterations(self) -> Tensor:
        """(L,) or (L, B): iLQR iterations per level."""
        return torch.stack([r.iterations for r in self.levels])

    @property
    def work(self) -> Tensor:
        """() or (B,): Σ_levels iterations × N, the time steps swept (each sweep is O(N))."""
        its = self.iterations
        N = torch.tensor(self.horizons, dtype=its.dtype, device=its.device)
        return (its * N.reshape(-1, *([1] * (its.ndim - 1)))).sum(0)

    @property
    def wall_time(self) -> float:
        return sum(r.wall_time for r in self.levels)


def coarse_to_fine(make_solver: Callable[[int], ILQR], x0, horizons: Sequence[int], U0=None, *,
                   interpolation: str | Embedding = "zoh") -> CoarseToFineResult:
    """Solve on each grid in ``horizons`` (strictly increasing N), starting each from the
    previous solution carried over by ``interpolation``: "zoh", "linear" (see
    ``interpolate_controls``) or a callable (U (..., Nc, m), N) -> (..., N, m).

    x0 (n,) or (B, n).  U0: the coarsest grid's initial controls (N_0, m) or (B, N_0, m);
    zeros if None.
    """
    horizons = tuple(horizons)
    if not horizons or any(isinstance(h, bool) or int(h) != h or h < 1 for h in horizons):
        raise ValueError(f"horizons must be a non-empty sequence of integers >= 1, got "
                         f"{horizons!r}")
    horizons = tuple(int(h) for h in horizons)
    if any(b <= a for a, b in zip(horizons, horizons[1:], strict=False)):
        raise ValueError(f"horizons must be strictly increasing, got {horizons}")
    if isinstance(interpolation, str):
        if interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {INTERPOLATIONS} or a callable, "
                             f"got {interpolation!r}")
        mode = interpolation

        def embed(U: Tensor, N: int) -> Tensor:
            return interpolate_controls(U, N, mode)
    elif callable(interpolation):
        embed = interpolation
    else:
        raise ValueError(f"interpolation must be one of {INTERPOLATIONS} or a callable, got "
                         f"{type(interpolation).__name__}")
    x0 = as_tensor(x0, "x0")
    U = None if U0 is None else as_tensor(U0, "U0", dtype=x0.dtype, device=x0.device)
    if U is not None and (U.ndim not in (2, 3) or U.shape[-2] != horizons[0]):
        raise ValueError(f"U0 must have shape ({horizons[0]}, m) or (B, {horizons[0]}, m) "
                         f"(the coarsest grid), got {tuple(U.shape)}")
    levels = []
    for N in horizons:
        solver = make_solver(N)
        if not isinstance(solver, ILQR):
            raise ValueError(f"make_solver({N}) must return an ILQR, got "
                             f"{type(solver).__name__}")
        if U is None:
            U = x0.new_zeros(N, solver.dynamics.control_dim)
        elif U.shape[-2] != N:
            U = embed(U, N)
            if U.shape[-2] != N:
                raise ValueError(f"interpolation returned {U.shape[-2]} steps, expected {N}")
        res = solver.solve(x0, U)
        levels.append(res)
        U = res.U
    return CoarseToFineResult(tuple(levels), horizons)
