"""The benchmark problems in plain NumPy float64: every solver builds from these numbers.

Shapes: n state, m control, N horizon, B batch; x (..., n), u (..., m), U (B, N, m).
Dynamics are continuous, xdot = f(x, u), stepped by explicit Euler x⁺ = x + dt f(x, u).

Cost convention (torch_ilqr's ``QuadraticCost``, no implicit ½):

    J = Σ_{k<N} (x_kᵀ Q x_k + u_kᵀ R u_k) + x_Nᵀ Q_f x_N,     target 0,

so the ½ factors of the problem statements live inside Q, R, Q_f.  Peers with another
convention (mpc.pytorch's ½ τᵀCτ) convert from these matrices in their adapters.

Problems:
  * ``pendulum``: thesis Sec. 4.1, x = (angle from upright, angular velocity), from (π, 0) to 0,
    dt = 0.01, N = 100, J = ½|x_N|² + Σ ½ r dt u², r = 1e-5, m = l = 1, g = 9.8, μ = 0.01:
    x1' = x2, x2' = g/l sin x1 − μ/(m l²) x2 + u/(m l²).
  * ``burgers5`` / ``burgers101``: periodic finite-difference Burgers on ξ_i = i/n, i < n,
    h = 1/n, ν = 4e-3, xdot = A x + G(x ⊗ x) + B u with
      A = ν D2,  D2 = circ(1, −2, 1)/h²            (periodic second difference),
      G(x ⊗ x) = −½ D1(x²),  D1 = circ(−1, 0, 1)/(2h) (conservative form, central difference),
        i.e. (G(x⊗x))_i = −(x_{i+1}² − x_{i−1}²)/(4h): G[i, i+1, i+1] = −1/(4h),
        G[i, i−1, i−1] = +1/(4h), indices mod n, as a dense (n, n, n) tensor;
      B[i, k] = 1 if k/5 <= ξ_i < (k+1)/5 (5 equal subintervals; for n = 5, B = I),
      x0 = 0.5 sin(2πξ), dt = 0.01, N = 500, J = Σ ½(xᵀx + 10³ uᵀu) + ½ x_Nᵀx_N.
Batches: member b of a batch of B > 1 starts from x0 + 0.01 ξ_b, ξ_b ~ N(0, I) drawn by
``numpy.random.default_rng(SEED)`` as one (B, n) array; a batch of 1 is the nominal x0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

SEED = 20240
PERTURBATION = 0.01


def _namespace(x):
    """numpy, or torch for a torch tensor: the models below run on either (peers use torch)."""
    if isinstance(x, np.ndarray):
        return np
    import torch

    return torch


@dataclass(frozen=True)
class Pendulum:
    """x1' = x2, x2' = g/l sin x1 − μ/(m l²) x2 + u/(m l²).  x (..., 2), u (..., 1)."""

    mass: float = 1.0
    length: float = 1.0
    gravity: float = 9.8
    friction: float = 0.01

    def coefficients(self) -> tuple[float, float, float]:
        """(g/l, μ/(m l²), 1/(m l²))."""
        ml2 = self.mass * self.length**2
        return self.gravity / self.length, self.friction / ml2, 1.0 / ml2

    def map_arrays(self, convert) -> Pendulum:
        return self

    def rhs(self, x, u):
        xp = _namespace(x)
        a, c, b = self.coefficients()
        return xp.stack([x[..., 1], a * xp.sin(x[..., 0]) - c * x[..., 1] + b * u[..., 0]], -1)

    def jacobians(self, x, u):
        """f_x (..., 2, 2), f_u (..., 2, 1)."""
        xp = _namespace(x)
        a, c, b = self.coefficients()
        zero = 0.0 * x[..., 0]
        fx = xp.stack([xp.stack([zero, zero + 1.0], -1),
                       xp.stack([a * xp.cos(x[..., 0]), zero - c], -1)], -2)
        return fx, xp.stack([zero, zero + b], -1)[..., None]


@dataclass(frozen=True)
class QuadraticModel:
    """xdot = A x + G(x ⊗ x) + B u; A (n, n), G (n, n, n) dense, B (n, m).

    ``G2`` (n², n) = G.reshape(n², n) and ``Gs2`` (n², n) = (G + Gᵀ⁽ʲᵏ⁾).reshape(n², n) are
    precomputed, so that G x and the Jacobian's Σ_k (G[:, :, k] + G[:, k, :]) x_k are matmuls.
    """

    A: np.ndarray
    G: np.ndarray
    B: np.ndarray
    G2: np.ndarray = field(init=False, repr=False, compare=False)
    Gs2: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        xp, n = _namespace(self.G), self.G.shape[0]
        object.__setattr__(self, "G2", self.G.reshape(n * n, n))
        Gs = self.G + xp.swapaxes(self.G, 1, 2)
        object.__setattr__(self, "Gs2", Gs.reshape(n * n, n))

    def map_arrays(self, convert) -> QuadraticModel:
        """The same model with every matrix passed through ``convert`` (e.g. to torch)."""
        return QuadraticModel(convert(self.A), convert(self.G), convert(self.B))

    def _contract(self, G2, x):
        """(..., n, n) with [i, j] = Σ_k G[i, j, k] x_k for G2 = G.reshape(n², n)."""
        n = self.A.shape[0]
        return (x @ G2.T).reshape(*x.shape[:-1], n, n)

    def rhs(self, x, u):
        q = (self._contract(self.G2, x) @ x[..., None])[..., 0]
        return x @ self.A.T + q + u @ self.B.T

    def jacobians(self, x, u):
        """f_x = A + Σ_k (G[:, :, k] + G[:, k, :]) x_k (..., n, n), f_u = B (..., n, m)."""
        xp = _namespace(x)
        fx = self.A + self._contract(self.Gs2, x)
        return fx, xp.broadcast_to(self.B, (*x.shape[:-1], *self.B.shape))


@dataclass(frozen=True)
class Problem:
    """min J (module docstring) s.t. x_{k+1} = x_k + dt f(x_k, u_k), from x0 (n,)."""

    name: str
    model: Pendulum | QuadraticModel
    x0: np.ndarray   # (n,)
    dt: float
    horizon: int     # N
    Q: np.ndarray    # (n, n), J convention above (½ included)
    R: np.ndarray    # (m, m)
    Qf: np.ndarray   # (n, n)
    notes: str = field(default="", compare=False)

    @property
    def state_dim(self) -> int:
        return self.Q.shape[0]

    @property
    def control_dim(self) -> int:
        return self.R.shape[0]

    def map_arrays(self, convert) -> Problem:
        """This problem with its model's matrices converted (x0 and the cost stay NumPy)."""
        return replace(self, model=self.model.map_arrays(convert))

    def step(self, x, u):
        """Explicit Euler, x (..., n), u (..., m) -> (..., n); NumPy or torch."""
        return x + self.dt * self.model.rhs(x, u)

    def step_jacobians(self, x, u):
        """dx⁺/dx = I + dt f_x (..., n, n), dx⁺/du = dt f_u (..., n, m); NumPy or torch."""
        fx, fu = self.model.jacobians(x, u)
        Fx = self.dt * fx
        i = list(range(self.state_dim))
        Fx[..., i, i] += 1.0
        return Fx, self.dt * fu

    def initial_states(self, batch: int) -> np.ndarray:
        """(batch, n): the nominal x0 for batch 1, else x0 + 0.01 N(0, I) with a fixed seed."""
        if batch == 1:
            return self.x0[None].copy()
        rng = np.random.default_rng(SEED)
        return self.x0 + PERTURBATION * rng.standard_normal((batch, self.state_dim))

    def zero_controls(self, batch: int) -> np.ndarray:
        """(batch, N, m) zeros, every solver's initial guess."""
        return np.zeros((batch, self.horizon, self.control_dim))


def pendulum(horizon: int = 100, dt: float = 0.01, r: float = 1e-5) -> Problem:
    """Thesis Sec. 4.1: Q = 0, R = ½ r dt, Q_f = ½ I, from (π, 0)."""
    return Problem(
        "pendulum", Pendulum(), np.array([math.pi, 0.0]), dt, horizon,
        np.zeros((2, 2)), 0.5 * r * dt * np.eye(1), 0.5 * np.eye(2),
    )


def burgers_matrices(n: int, m: int = 5, viscosity: float = 4e-3):
    """(A (n, n), G (n, n, n), B (n, m), ξ (n,)) of the periodic FD Burgers model above."""
    if n < 3:
        raise ValueError(f"periodic central differences need n >= 3, got {n}")
    h = 1.0 / n
    eye = np.eye(n)
    up = np.roll(eye, 1, axis=1)  # (up x)_i = x_{i+1}
    D2 = (up + up.T - 2.0 * eye) / h**2
    i = np.arange(n)
    G = np.zeros((n, n, n))
    G[i, (i + 1) % n, (i + 1) % n] = -1.0 / (4.0 * h)
    G[i, (i - 1) % n, (i - 1) % n] = 1.0 / (4.0 * h)
    xi = i * h
    B = np.zeros((n, m))
    B[i, (i * m) // n] = 1.0  # k/m <= i/n < (k+1)/m, in integers
    return viscosity * D2, G, B, xi


def burgers(n: int, horizon: int = 500, dt: float = 0.01, viscosity: float = 4e-3,
            m: int = 5, input_weight: float = 1e3) -> Problem:
    """Q = ½ I, R = ½ 10³ I, Q_f = ½ I, x0 = 0.5 sin(2πξ)."""
    A, G, B, xi = burgers_matrices(n, m, viscosity)
    return Problem(
        f"burgers{n}", QuadraticModel(A, G, B), 0.5 * np.sin(2 * np.pi * xi), dt, horizon,
        0.5 * np.eye(n), 0.5 * input_weight * np.eye(m), 0.5 * np.eye(n),
    )


PROBLEMS = {
    "pendulum": pendulum,
    "burgers5": lambda: burgers(5),
    "burgers101": lambda: burgers(101),
}


def quick(problem: Problem, horizon: int = 20) -> Problem:
    """The same problem on a short horizon (smoke tests)."""
    return replace(problem, horizon=min(horizon, problem.horizon))


def get(name: str, *, quick_run: bool = False) -> Problem:
    """Problem ``name`` (a key of PROBLEMS), shortened by ``quick`` when quick_run."""
    if name not in PROBLEMS:
        raise ValueError(f"unknown problem {name!r}; choose from {sorted(PROBLEMS)}")
    p = PROBLEMS[name]()
    return quick(p) if quick_run else p
