"""Quadratic cost of eq. (2.2), batched over problems.

J = (x_N − x*)ᵀ Q_f (x_N − x*) + Σ_{k=0}^{N−1} (x_k − x*_r)ᵀ Q (x_k − x*_r) + u_kᵀ R u_k

with x* = ``target`` and x*_r = ``running_target`` (default: the same target; the thesis's
eq. (2.2) uses 0 for the running term, which is ``running_target=0``).
Shapes: X (B, N+1, n), U (B, N, m) -> J (B,).  Every matrix and target may be shared, (n, n)
and (n,), or given per member, (B, n, n) and (B, n): then X's first dim is the member dim.
Q and Q_f may also be sparse (a scipy.sparse matrix or a ``SparseMatrix``, shared), e.g. a
finite-element mass matrix at n = 10⁶: evaluation and gradients then cost O(nnz) per state.
"""

from __future__ import annotations

import copy

import scipy.sparse
import torch
from torch import Tensor, nn

from torch_ilqr._internal.sparse import SparseMatrix, sparse_weight
from torch_ilqr._internal.validation import as_tensor, check_finite, check_psd

SPARSE_WEIGHT_HINT = "a sparse Q or Qf may be a scipy.sparse matrix or a SparseMatrix"


def _matrix_arg(value, name: str, size: int, dtype, *, strict: bool, source: str,
                hint: str | None = None) -> Tensor:
    """A PSD (PD: ``strict``) (size, size) or (B, size, size) weight; ``source`` says where
    ``size`` comes from (for the error message)."""
    M = as_tensor(value, name, dtype=dtype, sparse_hint=hint)
    if M.ndim not in (2, 3) or M.shape[-2:] != (size, size):
        raise ValueError(f"{name} has shape {tuple(M.shape)} but {source}: expected "
                         f"({size}, {size}) or (B, {size}, {size})")
    for i, Mi in enumerate(M.reshape(-1, size, size)):
        check_psd(Mi, name if M.ndim == 2 else f"{name}[{i}]", strict=strict)
    return M


def _vector_arg(value, name: str, n: int, dtype, source: str) -> Tensor:
    v = torch.zeros(n, dtype=dtype) if value is None else as_tensor(value, name, dtype=dtype)
    if v.ndim == 0:
        v = v.expand(n).clone()
    if v.ndim not in (1, 2) or v.shape[-1] != n:
        raise ValueError(f"{name} has shape {tuple(v.shape)} but {source}: expected ({n},) "
                         f"or (B, {n})")
    check_finite(v, name)
    return v


def _over_time(v: Tensor) -> Tensor:
    """A per-member (B, n) vector broadcast against (B, N, n); a shared one as is."""
    return v if v.ndim == 1 else v.unsqueeze(-2)


# state entries of a trajectory above which ``evaluate`` sums the running cost in time blocks
BLOCK_ENTRIES = 2**24


def _sparse_arg(value, name: str, size: int | None, dtype) -> SparseMatrix | None:
    """A sparse weight (scipy.sparse or SparseMatrix) as a checked SparseMatrix, else None."""
    if isinstance(value, SparseMatrix):
        value = value.to_scipy()
    if not scipy.sparse.issparse(value):
        return None
    S = sparse_weight(value, name, dtype=dtype)
    if size is not None and S.shape != (size, size):
        raise ValueError(f"{name} must have shape ({size}, {size}), got {S.shape}")
    return S


def _apply(dx: Tensor, M) -> Tensor:
    """M dx over the last dim (M symmetric), dx (B, ..., n), M (n, n), (B, n, n) or sparse."""
    if isinstance(M, SparseMatrix):
        return M.matvec(dx)
    if M.ndim == 3:
        return (dx.reshape(dx.shape[0], -1, dx.shape[-1]) @ M).reshape(dx.shape)
    return dx @ M


def _quad(dx: Tensor, M: Tensor) -> Tensor:
    """dxᵀ M dx over the last dim."""
    return (dx * _apply(dx, M)).sum(-1)


class QuadraticCost(nn.Module):
    """J(X, U) of eq. (2.2). Q, Q_f symmetric PSD; R symmetric PD; shared or per member."""

    def __init__(self, Q, R, Qf, target=None, running_target=None):
        super().__init__()
        Qs = _sparse_arg(Q, "Q", None, torch.float64)
        if Qs is None:
            Q0 = as_tensor(Q, "Q", sparse_hint=SPARSE_WEIGHT_HINT)
            dtype = Q0.dtype
            if Q0.ndim not in (2, 3) or Q0.shape[-1] != Q0.shape[-2]:
                raise ValueError(f"Q must be a square matrix (n, n) or (B, n, n), got "
                                 f"{tuple(Q0.shape)}")
            n = Q0.shape[-1]
            Q = _matrix_arg(Q0, "Q", n, dtype, strict=False, source="Q must be square")
        else:
            Q, dtype, n = Qs, torch.float64, Qs.shape[0]
        source = f"Q has shape {tuple(Q.shape)} (n = {n} states)"
        Qfs = _sparse_arg(Qf, "Qf", n, dtype)
        Qf = Qfs if Qfs is not None else _matrix_arg(Qf, "Qf", n, dtype, strict=False,
                                                     source=source, hint=SPARSE_WEIGHT_HINT)
        R0 = as_tensor(R, "R", dtype=dtype)
        m = R0.shape[-1] if R0.ndim >= 1 else 0
        R = _matrix_arg(R0, "R", max(m, 1), dtype, strict=True,
                        source=f"R must be square, (m, m) for m = {max(m, 1)} controls")
        target = _vector_arg(target, "target", n, dtype, source)
        running = target if running_target is None else _vector_arg(
            running_target, "running_target", n, dtype, source)
        sizes = {t.shape[0] for t, d in ((Q, 3), (R, 3), (Qf, 3), (target, 2), (running, 2))
                 if isinstance(t, Tensor) and t.ndim == d}
        if len(sizes) > 1:
            raise ValueError(f"per-member cost terms must share one batch size, got {sizes}")
        self.state_dim, self.control_dim = n, R.shape[-1]
        self.batch_size = sizes.pop() if sizes else None
        for name, M in (("Q", Q), ("Qf", Qf)):  # a sparse weight is a submodule
            if isinstance(M, SparseMatrix):
                self.add_module(name, M)
            else:
                self.register_buffer(name, M)
        self.register_buffer("R", R)
        self.register_buffer("target", target)
        self.register_buffer("running_target", running)

    @property
    def sparse(self) -> bool:
        """Whether Q or Q_f is a sparse weight (``SparseMatrix``)."""
        return isinstance(self.Q, SparseMatrix) or isinstance(self.Qf, SparseMatrix)

    def extra_repr(self) -> str:
        per = "" if self.batch_size is None else f", per-member B={self.batch_size}"
        return f"state_dim={self.state_dim}, control_dim={self.control_dim}{per}"

    def like(self, x: Tensor) -> QuadraticCost:
        """This cost with its matrices on x's dtype and device (self when they already are).

        The dense terms are cast with ``Tensor.to``, which autograd records (in grad mode):
        gradients through the copy reach this cost's own tensors, in their own dtype."""
        if self.R.dtype == x.dtype and self.R.device == x.device:
            return self
        new, cast = copy.copy(self), {}
        for v in self._buffers.values():  # a tensor held twice (target) is cast once
            cast.setdefault(id(v), v.to(dtype=x.dtype, device=x.device))
        new._buffers = {k: cast[id(v)] for k, v in self._buffers.items()}
        new._modules = {k: copy.deepcopy(mod).to(dtype=x.dtype, device=x.device)
                        for k, mod in self._modules.items()}  # sparse weights: no grad
        return new

    def select(self, idx: Tensor) -> QuadraticCost:
        """The cost of members ``idx`` (self when every term is shared)."""
        if self.batch_size is None:
            return self
        new = copy.copy(self)
        per_member = {"Q": 3, "R": 3, "Qf": 3, "target": 2, "running_target": 2}
        new._buffers = {k: v.index_select(0, idx) if v.ndim == per_member[k] else v
                        for k, v in self._buffers.items()}
        new.batch_size = int(idx.numel())
        return new

    def running(self, X: Tensor, U: Tensor) -> Tensor:
        """Per-step cost. X (B, N, n), U (B, N, m) -> (B, N)."""
        return _quad(X - _over_time(self.running_target), self.Q) + _quad(U, self.R)

    def terminal(self, x: Tensor) -> Tensor:
        """x (B, n) -> (B,)."""
        return _quad(x - self.target, self.Qf)

    def evaluate(self, X: Tensor, U: Tensor) -> Tensor:
        """J per member. X (B, N+1, n), U (B, N, m) -> (B,).

        Large trajectories (more than BLOCK_ENTRIES state entries) are summed over blocks of
        time steps, so the temporaries (x − x*, Q(x − x*), their product) stay O(block) and
        are never copies of the whole X (n = 10⁶, N = 500: X alone is 4 GB).
        """
        N = U.shape[-2]
        per_step = max(1, X[..., :1, :].numel())
        steps = max(1, BLOCK_ENTRIES // per_step)
        total = self.terminal(X[..., N, :])
        for k in range(0, N, steps):
            stop = min(k + steps, N)
            total = total + self.running(X[..., k:stop, :], U[..., k:stop, :]).sum(-1)
        return total

    def forward(self, X: Tensor, U: Tensor) -> Tensor:
        return self.evaluate(X, U)

    def gradients(self, X: Tensor, U: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Half-cost gradients: Q (x_k − x*_r) (B, N, n), R u_k (B, N, m), Q_f (x_N − x*) (B, n)."""
        N = U.shape[-2]
        qx = _apply(X[..., :N, :] - _over_time(self.running_target), self.Q)
        return qx, _apply(U, self.R), _apply(X[..., N, :] - self.target, self.Qf)




def check_cost_fits(cost, n: int, m: int) -> None:
    """ValueError naming the first term of ``cost`` whose shape does not fit dynamics with n
    states and m controls, e.g. "Q has shape (3, 3) but the dynamics have n = 2 states:
    expected (2, 2)".  A QuadraticCost's Q, Qf (n, n), R (m, m), target and running_target
    (n,) (per member: a leading B); another cost's ``state_dim`` / ``control_dim`` where set."""
    sizes = {"n": (n, "states"), "m": (m, "controls")}
    if isinstance(cost, QuadraticCost):
        for name, dims in (("Q", "nn"), ("Qf", "nn"), ("R", "mm"), ("target", "n"),
                           ("running_target", "n")):
            _check_term(name, tuple(getattr(cost, name).shape), dims, sizes)
        return
    for found, d in ((cost.state_dim, "n"), (cost.control_dim, "m")):
        if found is not None and found != sizes[d][0]:
            attr = "state_dim" if d == "n" else "control_dim"
            raise ValueError(f"cost.{attr} is {found} but the dynamics have {d} = "
                             f"{sizes[d][0]} {sizes[d][1]}")


def _check_term(name: str, shape: tuple, dims: str, sizes: dict) -> None:
    """``shape`` must be the sizes of ``dims`` (letters of ``sizes``), with at most one
    leading member dim."""
    need = tuple(sizes[d][0] for d in dims)
    tail = shape[-len(dims):]
    if len(shape) in (len(dims), len(dims) + 1) and tail == need:
        return
    d = next((d for d, s in zip(dims, tail, strict=False) if s != sizes[d][0]), dims[0])
    expected = ("(B, " if len(shape) > len(dims) else "(") + ", ".join(map(str, need))
    expected += ",)" if len(need) == 1 and len(shape) <= len(dims) else ")"
    raise ValueError(f"{name} has shape {shape} but the dynamics have {d} = {sizes[d][0]} "
                     f"{sizes[d][1]}: expected {expected}")
