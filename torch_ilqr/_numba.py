"""The optional numba dependency (``pip install torch-ilqr[fast]``) of the compiled kernels."""

from __future__ import annotations

from functools import cache


@cache
def jit():
    """numba's ``njit`` with the settings of every kernel of torch_ilqr (single-threaded: the
    process's thread settings are never touched; cached on disk where numba can write), or
    None when numba is not installed."""
    try:
        import numba
    except ImportError:
        return None
    return numba.njit(cache=True, nogil=True, error_model="numpy")


def kernels(build):
    """Decorator: ``build(jit)`` makes a module's kernels; the decorated name becomes a cached
    getter returning them (compiled lazily on first call), or None without numba."""

    @cache
    def get():
        njit = jit()
        return None if njit is None else build(njit)

    get.__doc__ = build.__doc__
    return get
