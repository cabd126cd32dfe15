"""Associative (prefix) scans over a time dim in O(log N) sequential depth, no compiler needed.

``associative_scan(combine, elems, dim)`` returns every prefix e_0 ⊗ e_1 ⊗ … ⊗ e_t of
elements given as a tuple of tensors sharing the scanned dim (the odd–even recursion of
Blelloch 1990 / ``jax.lax.associative_scan``: O(N) combines in 2 log₂ N batched calls).
At small sizes, where every call costs its dispatch and not its arithmetic, the scan runs
by recursive doubling instead (Hillis & Steele 1986: ⌈log₂ N⌉ combines of up to N − 1
elements each, O(N log N) work in half the calls and without the interleaving copies).
``affine_scan`` composes affine maps z ↦ M z + c over time, the state update of a linear
recursion z_{t+1} = M_t z_t + c_t.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from torch_ilqr.lq import compiled as compiled_lq

Elems = tuple[Tensor, ...]
Combine = Callable[[Elems, Elems], Elems]
METHODS = ("auto", "odd-even", "doubling")
# affine_scan's methods besides: "scan" (the scans' own "auto": never compiled), "compiled"
# (a compiled sequential recursion, ``compiled_lq``)
AFFINE_METHODS = (*METHODS, "scan", "compiled")
# "auto" scans elements of at most this many entries in all (every tensor, every step) by
# doubling: below it the calls' dispatch, not their arithmetic, sets the time (measured on
# the latency benchmark: faster for the pendulum, N = 100, and a 5-state ROM at N = 50; slower
# for that ROM's value functions at N = 500, 4.3e4 entries)
DOUBLING_MAX_ENTRIES = 2**13


def _slice(elems: Elems, dim: int, start: int, stop: int | None, step: int = 1) -> Elems:
    return tuple(e[(slice(None),) * dim + (slice(start, stop, step),)] for e in elems)


def _interleave(even: Elems, odd: Elems, dim: int) -> Elems:
    """[e0, o0, e1, o1, …] along dim; even has as many entries as odd or one more."""
    out = []
    for a, b in zip(even, odd, strict=True):
        d = dim
        k = b.shape[d]
        pairs = torch.stack([a.narrow(d, 0, k), b], dim=d + 1).flatten(d, d + 1)
        out.append(pairs if a.shape[d] == k else torch.cat([pairs, a.narrow(d, k, 1)], dim=d))
    return tuple(out)


def associative_scan(combine: Combine, elems: Elems, dim: int = 1, reverse: bool = False,
                     method: str = "auto") -> Elems:
    """Inclusive scan: out_t = e_0 ⊗ … ⊗ e_t (reverse: out_t = e_t ⊗ … ⊗ e_{N−1}).

    ``combine(a, b)`` is a ⊗ b for batches of earlier elements a and later elements b (equal
    shapes along every dim), associative.  elems: tensors with the same size N along ``dim``.
    ``method``: "odd-even" (O(N) work, 2 log₂ N calls), "doubling" (O(N log N) work,
    log₂ N calls) or "auto" (doubling up to DOUBLING_MAX_ENTRIES entries in all).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    elems = tuple(elems)
    if int(dim) < 0:
        raise ValueError(f"dim must be >= 0 (elements may differ in ndim), got {dim}")
    if not elems:
        raise ValueError("elems must hold at least one tensor")
    N = elems[0].shape[dim]
    if any(e.shape[dim] != N for e in elems):
        raise ValueError(f"every tensor of elems needs the same size along dim {dim}, got "
                         f"{[tuple(e.shape) for e in elems]}")
    if method == "doubling" or (method == "auto" and sum(e.numel() for e in elems)
                                <= DOUBLING_MAX_ENTRIES):
        return _doubling(combine, elems, dim, reverse)
    if reverse:
        flip = tuple(e.flip(dim) for e in elems)
        out = _scan(lambda a, b: combine(b, a), flip, dim)
        return tuple(e.flip(dim) for e in out)
    return _scan(combine, elems, dim)


def _scan(combine: Combine, elems: Elems, dim: int) -> Elems:
    N = elems[0].shape[dim]
    if N < 2:
        return elems
    reduced = combine(_slice(elems, dim, 0, N - 1, 2), _slice(elems, dim, 1, None, 2))
    odd = _scan(combine, reduced, dim)  # prefixes ending at 1, 3, 5, …
    if N > 2:
        before = odd if N % 2 else _slice(odd, dim, 0, -1)
        even = combine(before, _slice(elems, dim, 2, None, 2))  # prefixes ending at 2, 4, …
        even = tuple(torch.cat([e.narrow(dim, 0, 1), v], dim=dim)
                     for e, v in zip(elems, even, strict=True))
    else:
        even = _slice(elems, dim, 0, 1)
    return _interleave(even, odd, dim)


def _doubling(combine: Combine, elems: Elems, dim: int, reverse: bool) -> Elems:
    """Recursive doubling: after the pass with offset s every y_t combines the 2s elements
    ending (reverse: starting) at t, so ⌈log₂ N⌉ passes give the prefixes (suffixes)."""
    N, s = elems[0].shape[dim], 1
    while s < N:
        new = combine(_slice(elems, dim, 0, N - s), _slice(elems, dim, s, None))
        if reverse:  # y_t ← y_t ⊗ y_{t+s} for t < N − s; the last s are complete
            parts = zip(new, _slice(elems, dim, N - s, None), strict=True)
        else:  # y_t ← y_{t−s} ⊗ y_t for t >= s; the first s are complete
            parts = ((h, v) for v, h in zip(new, _slice(elems, dim, 0, s), strict=True))
        elems = tuple(torch.cat(pair, dim=dim) for pair in parts)
        s *= 2
    return elems


def _compose_affine(first: Elems, then: Elems) -> Elems:
    """[M | c] (..., n, n+1) packed: then ∘ first = [M2 M1 | M2 c1 + c2]."""
    (P1,), (P2,) = first, then
    lead, n = P1.shape[:-2], P1.shape[-2]
    P1, P2 = P1.reshape(-1, n, n + 1), P2.reshape(-1, n, n + 1)  # 3-dim: torch.bmm
    M2, c2 = torch.split_with_sizes(P2, (n, 1), dim=-1)
    out = torch.bmm(M2, P1)
    out.select(-1, n).add_(c2.squeeze(-1))
    return (out.view(*lead, n, n + 1),)


def affine_scan(M: Tensor, c: Tensor, z0: Tensor, method: str = "auto") -> Tensor:
    """z_{t+1} = M_t z_t + c_t for all t at once. M (B, N, n, n), c (B, N, n), z0 (B, n)
    -> Z (B, N+1, n) with Z_0 = z0 (the prefix compositions of the maps, applied to z0).
    ``method``: "compiled" (the recursion itself as one compiled loop: numba, CPU, no grad),
    "scan" (``associative_scan``'s "auto"), "odd-even" or "doubling" (as in
    ``associative_scan``), or "auto": compiled where ``compiled_lq.applies``, else "scan"."""
    if M.ndim != 4 or c.shape != M.shape[:-1] or z0.shape != (M.shape[0], M.shape[-1]):
        raise ValueError(f"M must be (B, N, n, n), c (B, N, n), z0 (B, n); got "
                         f"{tuple(M.shape)}, {tuple(c.shape)}, {tuple(z0.shape)}")
    if method not in AFFINE_METHODS:
        raise ValueError(f"method must be one of {AFFINE_METHODS}, got {method!r}")
    if compiled_lq.chosen(method, M, c, z0):
        return compiled_lq.linear_recursion(M, c, z0).to(M.device)
    (P,) = associative_scan(_compose_affine, (torch.cat([M, c.unsqueeze(-1)], dim=-1),), dim=1,
                            method="auto" if method == "scan" else method)
    n = M.shape[-1]
    Z = (P[..., :n] @ z0[:, None, :, None]).squeeze(-1) + P[..., n]
    return torch.cat([z0.unsqueeze(1), Z], dim=1)
