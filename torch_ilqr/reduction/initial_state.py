"""The initial state as an extra balancing input: ROMs that reproduce x0.

Balanced truncation of ``(A, B, C)`` keeps the states that the inputs reach and the outputs
see; an initial state x0 outside that subspace is lost by the restriction (``V Wᵀ x0`` far from
x0), and a quadratic ROM started there can blow up.  The standard remedy (Heinkenschloss, Reis &
Antoulas 2011; Beattie, Gugercin & Mehrmann 2017): the free response from x0 of
``E x' = A x + B u`` is the response to the impulse input ``E x0 δ(t)``, so balance the
system with the input matrix ``[B, E X0]`` (X0 (n, k) the initial states of interest) on the
controllability side; the ROM's input matrix stays ``Wᵀ B``.  For LQG-BT the extra columns
enter the filter Riccati equation only (``noise_input``), never the control equation.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse

from torch_ilqr._internal.validation import check_positive
from torch_ilqr.reduction._checks import as_matrix


def initial_state_inputs(B, x0, *, E=None, scale: float = 1.0) -> np.ndarray:
    """(n, m + k) ``[B, scale · E X0]``: B (n, m) and the initial states x0 (n,) or (k, n) as
    impulse inputs of ``E x' = A x + B u`` (E None: the identity; dense or scipy.sparse).

    Pass it as B to ``balanced_truncation`` or as ``noise_input`` to
    ``lqg_balanced_truncation``; reduce with the original B.  ``scale`` weighs the initial
    states against the inputs' unit impulses in the Gramian (1: the free response as it is).
    """
    B = as_matrix(B, "B")
    n = B.shape[0]
    X0 = as_matrix(np.atleast_2d(_numpy(x0)), "x0")
    if X0.shape[1] != n:
        raise ValueError(f"x0 must have shape ({n},) or (k, {n}), got {np.shape(_numpy(x0))}")
    scale = check_positive(scale, "scale")
    columns = X0.T
    if E is not None:
        if E.shape != (n, n):
            raise ValueError(f"E must have shape ({n}, {n}), got {E.shape}")
        columns = np.asarray(E @ columns) if scipy.sparse.issparse(E) else as_matrix(
            E, "E") @ columns
    return np.hstack([B, scale * columns])


def _numpy(value):
    return value.detach().cpu().numpy() if hasattr(value, "detach") else np.asarray(value)
