"""The optional numba dependency (``pip install torch-ilqr[fast]``) of the compiled kernels."""

from __future__ import annotations

from functools import cache

OPTIONS = {"cache": True, "nogil": True, "error_model": "numpy"}


@cache
def jit():
    """numba's ``njit`` with the settings of every kernel of torch_ilqr (single-threaded: the
    process's thread settings are never touched; cached on disk where numba can write), or
    None when numba is not installed."""
    try:
        import numba
    except ImportError:
        return None
    return numba.njit(**OPTIONS)


@cache
def inlined():
    """``jit()`` for helpers that kernels call per step: inlined into them (numba IR level;
    a call through numba's calling convention costs ~0.1 µs, like a small step's work)."""
    njit = jit()
    if njit is None:
        return None
    import numba

    return numba.njit(**OPTIONS, inline="always")


def kernels(build):
    """Decorator: ``build(jit)`` makes a module's kernels; the decorated name becomes a cached
    getter returning them (compiled lazily on first call), or None without numba."""

    @cache
    def get():
        njit = jit()
        return None if njit is None else build(njit)

    get.__doc__ = build.__doc__
    return get
