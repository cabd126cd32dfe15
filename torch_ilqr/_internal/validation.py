"""Argument checks shared by constructors and solvers: each raises a ValueError that names
the argument and says what was expected and what was given."""

from __future__ import annotations

import math
import os
import sys
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse
import torch
from torch import Tensor


def as_tensor(value, name: str, *, dtype=None, device=None, sparse_hint: str | None = None
              ) -> Tensor:
    """``value`` as a floating tensor (float64 unless it already is a floating tensor).

    Dense values only: a torch sparse tensor or a scipy.sparse matrix raises a ValueError
    naming ``name`` and the layout (``sparse_hint``: what to use instead, e.g. the model class
    that takes sparse matrices).  A NumPy array with negative strides (``np.flipud``,
    ``a[::-1]``) is copied first (torch cannot view it).
    """
    _reject_sparse(value, name, sparse_hint)
    if isinstance(value, Tensor):
        t = value
        if not t.is_floating_point():
            t = t.to(torch.get_default_dtype() if dtype is None else dtype)
    else:
        if isinstance(value, np.ndarray) and any(s < 0 for s in value.strides):
            value = value.copy(order="C")  # np.ascontiguousarray keeps a 1-sized one as is
        try:
            t = torch.as_tensor(value, dtype=torch.float64 if dtype is None else dtype)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise ValueError(f"{name} must be array-like of numbers (a tensor, a NumPy array "
                             f"or nested sequences of numbers), got {_describe(value)}: "
                             f"{exc}") from exc
    if dtype is not None or device is not None:
        t = t.to(dtype=dtype if dtype is not None else t.dtype, device=device)
    return t


def _describe(value) -> str:
    """A short description of ``value`` for an error message: its type, and its dtype and
    shape when it has them."""
    kind = type(value).__name__
    dtype, shape = getattr(value, "dtype", None), getattr(value, "shape", None)
    if dtype is None or shape is None:
        return kind
    return f"a {kind} of dtype {dtype} and shape {tuple(shape)}"


def _reject_sparse(value, name: str, hint: str | None) -> None:
    """A ValueError for a torch sparse tensor or a scipy.sparse matrix (dense input only)."""
    if isinstance(value, Tensor) and value.layout != torch.strided:
        found, convert = f"a torch sparse tensor (layout {value.layout})", f"{name}.to_dense()"
    elif scipy.sparse.issparse(value):
        found, convert = f"a scipy.sparse {type(value).__name__}", f"{name}.toarray()"
    else:
        return
    shape = tuple(value.shape)
    instead = f"; {hint}" if hint else ""
    raise ValueError(f"{name} must be a dense tensor or array, got {found} of shape {shape}: "
                     f"this argument takes dense matrices only (convert a small one with "
                     f"{convert}){instead}")


def check_shape(t: Tensor, name: str, expected: tuple) -> None:
    """``expected`` holds ints or None (any size); the number of dims must match."""
    ok = t.ndim == len(expected) and all(
        e is None or e == s for e, s in zip(expected, t.shape, strict=False)
    )
    if not ok:
        shown = tuple("*" if e is None else e for e in expected)
        raise ValueError(f"{name} must have shape {shown}, got {tuple(t.shape)}")


def check_finite(t: Tensor, name: str) -> None:
    if not bool(torch.isfinite(t).all()):
        bad = int((~torch.isfinite(t)).sum())
        raise ValueError(f"{name} must be finite, but {bad} of its {t.numel()} entries are inf/nan")


def _symmetric(M: Tensor, name: str, rtol: float) -> None:
    asym = float((M - M.mT).abs().max()) if M.numel() else 0.0
    scale = max(float(M.abs().max()) if M.numel() else 0.0, 1.0)
    if asym > rtol * scale:
        raise ValueError(f"{name} must be symmetric, but max|{name} - {name}^T| = {asym:.3g}")


def check_psd(M: Tensor, name: str, *, strict: bool, rtol: float = 1e-10) -> None:
    """Square, symmetric and positive (semi)definite, up to a relative tolerance."""
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise ValueError(f"{name} must be a square matrix, got shape {tuple(M.shape)}")
    M = M.detach()  # a check: no graph (the weight may require grad)
    check_finite(M, name)
    _symmetric(M, name, rtol)
    eig = torch.linalg.eigvalsh(0.5 * (M + M.mT).double())
    lo = float(eig.min())
    scale = max(float(eig.abs().max()), 1e-300)
    if strict and lo <= 0:
        raise ValueError(
            f"{name} must be symmetric positive definite, but its smallest eigenvalue is {lo:.3g}"
        )
    if not strict and lo < -rtol * scale:
        raise ValueError(
            f"{name} must be symmetric positive semidefinite, but its smallest eigenvalue "
            f"is {lo:.3g}"
        )


def check_positive(value, name: str) -> float:
    """A finite real number > 0 (Python, NumPy or 0-d torch scalar; not a bool) as a float."""
    try:
        if isinstance(value, bool):
            raise TypeError
        x = float(value)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise ValueError(f"{name} must be a real number, got {value!r}") from exc
    if not (math.isfinite(x) and x > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {x}")
    return x


@dataclass(frozen=True)
class Batch:
    """Validated inputs with one leading batch dim B: x0 (B, n), U0 (B, N, m) or None,
    noise (B, N, m) or None; ``unbatched`` when x0 was (n,) and U0 (N, m) (or absent) and no
    other input carried a batch."""

    x0: Tensor
    U0: Tensor | None
    noise: Tensor | None
    size: int
    unbatched: bool


def batch_inputs(x0, n: int, *, U0=None, m: int | None = None, N: int | None = None,
                 noise=None, sizes: dict[str, int] | None = None, finite: bool = False) -> Batch:
    """The one check of an initial state, initial controls and actuator noise.

    x0: (n,) or (B, n).  U0: (N, m) or (B, N, m), N >= 1.  noise: (N, m) or (B, N, m), with N
    from U0 or the argument ``N``.  sizes: batch sizes of other inputs by name (1 or B).  Every
    batch size must be 1 or the common B; the results are expanded to B (x0 and U0 contiguous).
    ``finite`` also rejects inf/nan in x0 and U0.  U0 and noise take x0's dtype.
    """
    x0 = as_tensor(x0, "x0")
    if x0.ndim not in (1, 2) or x0.shape[-1] != n:
        raise ValueError(f"x0 must have shape ({n},) or (B, {n}), got {tuple(x0.shape)}")
    found = {"x0": 1 if x0.ndim == 1 else x0.shape[0]}
    if U0 is not None:
        U0 = as_tensor(U0, "U0", dtype=x0.dtype)
        if U0.device != x0.device:
            raise ValueError(f"x0 and U0 must be on one device, got {x0.device} and {U0.device}")
        if U0.ndim not in (2, 3) or U0.shape[-1] != m or U0.shape[-2] < 1:
            raise ValueError(f"U0 must have shape (N, {m}) or (B, N, {m}), got "
                             f"{tuple(U0.shape)}")
        N = U0.shape[-2]
        found["U0"] = 1 if U0.ndim == 2 else U0.shape[0]
    if noise is not None:
        noise = as_tensor(noise, "noise", dtype=x0.dtype, device=x0.device)
        if noise.ndim not in (2, 3) or tuple(noise.shape[-2:]) != (N, m):
            raise ValueError(f"noise must have shape ({N}, {m}) or (B, {N}, {m}), got "
                             f"{tuple(noise.shape)}")
        found["noise"] = 1 if noise.ndim == 2 else noise.shape[0]
    if finite:
        check_finite(x0, "x0")
        if U0 is not None:
            check_finite(U0, "U0")
    unbatched = (x0.ndim == 1 and (U0 is None or U0.ndim == 2)
                 and (noise is None or noise.ndim == 2) and not sizes)
    found.update(sizes or {})
    batched = {k: v for k, v in found.items() if v != 1}
    if len(set(batched.values())) > 1:
        names = " and ".join(batched)
        raise ValueError(f"{names} batch sizes differ: got different batch sizes {batched}, "
                         "each must be 1 or a common B")
    B = next(iter(batched.values()), 1)
    x0 = x0.reshape(-1, n).expand(B, n).contiguous()
    if U0 is not None:
        U0 = U0.reshape(-1, N, m).expand(B, N, m).contiguous()
    if noise is not None:
        noise = noise.reshape(-1, N, m).expand(B, N, m)
    return Batch(x0, U0, noise, B, unbatched)


def check_input(t: Tensor, name: str, dim: int, like: Tensor) -> None:
    """A model's input: shape (..., dim), and the dtype and device of the model's ``like``."""
    if t.ndim < 1 or t.shape[-1] != dim:
        raise ValueError(f"{name} must have shape (..., {dim}), got {tuple(t.shape)}")
    if t.dtype != like.dtype or t.device != like.device:
        raise ValueError(
            f"{name} is {t.dtype} on {t.device} but the system is {like.dtype} on "
            f"{like.device}; convert {name} or call system.to(...)"
        )


def to_numpy(t: Tensor):
    """A tensor's values as a NumPy array (detached, on the CPU)."""
    return t.detach().cpu().numpy()


# the torch_ilqr package (this module sits in its _internal/ subpackage)
_PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__))) + os.sep


def warn_at_caller(message: str, category: type[Warning]) -> None:
    """``warnings.warn`` attributed to the first frame outside the torch_ilqr package, so the
    warning names the user's line (and filters keyed on the caller's module work)."""
    frame, level = sys._getframe(1), 1
    while frame is not None and frame.f_code.co_filename.startswith(_PACKAGE_DIR):
        frame, level = frame.f_back, level + 1
    warnings.warn(message, category, stacklevel=level + 1)
