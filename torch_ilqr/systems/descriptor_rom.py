"""Projection of a descriptor quadratic system E ẋ = A x + N(x, x) + F u onto a ROM, in
O(n r²) work for the stencil term and never an n × n object.

A projection comes in one of two forms (V, W (n, r)):
* descriptor form, ``projection.E`` set: Wᵀ E V = I, as low-rank balancing returns it;
* explicit form, no ``E``: Wᵀ V = I for the explicit model ẋ = E⁻¹(A x + N + F u), as the
  dense balancing of (E⁻¹A, E⁻¹F, C) returns it; then W_d = E⁻ᵀ W is the descriptor-form basis.
The ROM is ẋ_r = W_dᵀ A V x_r + W_dᵀ N(V x_r, V x_r) + W_dᵀ F u, y = C V x_r, and it carries
the explicit-form test basis W_e = Eᵀ W_d, so that ``restrict(x) = W_eᵀ x`` as for dense models.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torch_ilqr._internal.validation import as_tensor, check_shape
from torch_ilqr.systems.quadratic import ReducedQuadraticSystem, project_stencil


def _basis(value, name: str, n: int, like: Tensor) -> Tensor:
    if value is None:
        raise ValueError(f"projection must have attributes V and W (n, r); {name} is missing")
    t = as_tensor(value, name, dtype=like.dtype, device=like.device)
    check_shape(t, name, (n, None))
    return t


def _columns(op, V: Tensor) -> Tensor:
    """op applied to every column of V (n, r): op works on (..., n) rows."""
    return op(V.mT.contiguous()).mT


def project_descriptor(system, projection, *, biorth_tol: float | None = 1e-8
                       ) -> ReducedQuadraticSystem:
    """The Petrov–Galerkin ROM of a ``DescriptorQuadraticSystem`` (module docstring).

    Raises a ValueError if the bases do not match n, differ in shape, or max |W_eᵀ V − I| >
    biorth_tol (None skips the check).
    """
    n = system.state_dim
    V = _basis(getattr(projection, "V", None), "V", n, system.F)
    W = _basis(getattr(projection, "W", None), "W", n, system.F)
    if V.shape != W.shape:
        raise ValueError(f"V and W must have equal shapes, got {tuple(V.shape)} and "
                         f"{tuple(W.shape)}")
    E = system.mass_matrix
    Et = E.transpose()
    W_d = W if getattr(projection, "E", None) is not None else Et.solve(W)
    W_e = _columns(Et.matvec, W_d)
    if biorth_tol is not None:
        eye = torch.eye(V.shape[1], dtype=V.dtype, device=V.device)
        err = float((W_e.mT @ V - eye).abs().max())
        if err > biorth_tol:
            raise ValueError(f"W^T E V must be I, but max|W^T E V - I| = {err:.3g} > "
                             f"{biorth_tol}")
    A_r = W_d.mT @ _columns(system.linear_part.matvec, V)
    G_r = project_stencil(system.stencil, V, W_d)
    B_r = W_d.mT @ system.F
    C_r = _columns(system.output, V)
    return ReducedQuadraticSystem(A_r, G_r, B_r, C_r, V, W_e, dtype=V.dtype, device=V.device)
