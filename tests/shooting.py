"""Single-shooting reference for the constrained tests: the controls U (N, m) as the unknowns of
``scipy.optimize.minimize`` (SLSQP), with exact gradients of the rollout by torch autograd."""

from __future__ import annotations

import numpy as np
import scipy.optimize
import torch


def shooting(dynamics, objective, x0, U0, *, lower=None, upper=None, path=None, terminal=None,
             maxiter=2000, ftol=1e-16):
    """min_U objective(X, U) over X = rollout(x0, U), lower <= U <= upper, path(X[:-1], U) <= 0
    (N, p) and terminal(X[-1]) = 0 (q,).  x0 (n,), U0 (N, m).  Returns (U, J, OptimizeResult)."""
    shape = tuple(U0.shape)

    def value_and_grad(fn):
        cache = {}

        def f(z):
            key = z.tobytes()
            if key in cache:
                return cache[key]
            cache.clear()
            U = torch.as_tensor(z, dtype=torch.float64).reshape(shape)

            def outputs(U):
                X = dynamics.rollout(x0.unsqueeze(0), U.unsqueeze(0))[0]
                return fn(X, U).reshape(-1)
            out = outputs(U)
            jac = torch.autograd.functional.jacobian(outputs, U, vectorize=True)
            cache[key] = out.detach().numpy(), jac.reshape(out.numel(), -1).numpy()
            return cache[key]
        return f

    obj = value_and_grad(lambda X, U: objective(X, U))
    cons = []
    if path is not None:
        g = value_and_grad(lambda X, U: -path(X[:-1], U))
        cons.append({"type": "ineq", "fun": lambda z: g(z)[0], "jac": lambda z: g(z)[1]})
    if terminal is not None:
        h = value_and_grad(lambda X, U: terminal(X[-1]))
        cons.append({"type": "eq", "fun": lambda z: h(z)[0], "jac": lambda z: h(z)[1]})
    bounds = None
    if lower is not None:
        lo = np.broadcast_to(np.asarray(lower, dtype=float), shape).reshape(-1)
        hi = np.broadcast_to(np.asarray(upper, dtype=float), shape).reshape(-1)
        bounds = scipy.optimize.Bounds(lo, hi)
    res = scipy.optimize.minimize(lambda z: obj(z)[0][0], U0.numpy().reshape(-1),
                                  jac=lambda z: obj(z)[1][0], method="SLSQP", bounds=bounds,
                                  constraints=cons, options={"maxiter": maxiter, "ftol": ftol})
    U = torch.as_tensor(res.x).reshape(shape)
    return U, float(obj(res.x)[0][0]), res
