"""Argument checks shared by constructors and solvers: each raises a ValueError that names
the argument and says what was expected and what was given."""

from __future__ import annotations

import torch
from torch import Tensor


def as_tensor(value, name: str, *, dtype=None, device=None) -> Tensor:
    """``value`` as a floating tensor (float64 unless it already is a floating tensor)."""
    if isinstance(value, Tensor):
        t = value
        if not t.is_floating_point():
            t = t.to(torch.get_default_dtype() if dtype is None else dtype)
    else:
        try:
            t = torch.as_tensor(value, dtype=torch.float64 if dtype is None else dtype)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise ValueError(f"{name} must be array-like of numbers, got {type(value)!r}") from exc
    if dtype is not None or device is not None:
        t = t.to(dtype=dtype if dtype is not None else t.dtype, device=device)
    return t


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


def check_positive(value: float, name: str) -> float:
    value = float(value)
    if not value > 0 or value != value or value == float("inf"):
        raise ValueError(f"{name} must be a finite number > 0, got {value}")
    return value
