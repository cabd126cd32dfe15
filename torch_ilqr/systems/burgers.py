"""Viscous Burgers' equation on the periodic unit interval, linear finite elements (thesis 4.3).

    z_t = ε z_ξξ - ½ (z²)_ξ + Σ_k χ_[(k-1)/m, k/m](ξ) u_k,   z(·, 0) = z0,          (4.9)

discretized as in the thesis's reference [39] (Borggaard & Zietsman, ACC 2020; their code
jborggaard/QQR, ``BurgersFEMControl.m``): n elements of width h = 1/n, nodes ξ_i = i h for
i = 0..n-1 (node n is node 0), hat functions φ_i, z = Σ_j x_j φ_j, and

    M xdot = -ε K x + N(x ⊗ x) + F u,   N(x ⊗ x)_i = -∫ z z_ξ φ_i,   F_ik ≈ ∫ χ_k φ_i,

so A = -ε M⁻¹K, G = M⁻¹N, B = M⁻¹F, and x0 = M⁻¹ ∫ z0 φ_i (L2 projection, Gauss quadrature).
G is kept structured (a 3-point stencil and M⁻¹; see ``PeriodicStencilTerm``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from torch_ilqr._validation import check_positive
from torch_ilqr.systems.quadratic import PeriodicStencilTerm, QuadraticSystem

# N(x, y)_i = -∫ φ_i (Σ_j x_j φ_j)(Σ_k y_k φ_k') = Σ_{s,t} T[s, t] x_{i+s} y_{i+t}, with the
# factor order of QQR's N (value first, derivative second).  Its quadratic form is
# N(x, x)_i = -(x_{i+1} - x_{i-1})(x_{i-1} + x_i + x_{i+1}) / 6.
CONVECTION_STENCIL = -np.array([[-1.0, 1.0, 0.0], [-2.0, 0.0, 2.0], [0.0, -1.0, 1.0]]) / 6.0


def _sin(xi: np.ndarray) -> np.ndarray:
    return np.where(xi <= 0.5, 0.5 * np.sin(2 * np.pi * xi), 0.0)


def _sin2(xi: np.ndarray) -> np.ndarray:
    return np.where(xi <= 0.5, 0.5 * np.sin(2 * np.pi * xi) ** 2, 0.0)


# "sin": zZero of QQR's original Burgers1DControl/ (commit c253920; the ACC 2020 setup the thesis
# follows); "sin2": zZero of the later examples/Burgers1DControl/ (commits ff89378, 2da2c46).
INITIAL_CONDITIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {"sin": _sin, "sin2": _sin2}
INPUT_MATRICES = ("galerkin", "point_sampled")


def mass_stiffness(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Periodic linear-FE mass M = h/6 circ(1, 4, 1) and stiffness K = circ(-1, 2, -1)/h, (n, n)."""
    h = 1.0 / n
    eye, up = np.eye(n), np.roll(np.eye(n), 1, axis=1)
    offd = up + up.T
    return h / 6 * (4 * eye + offd), (2 * eye - offd) / h


def _assemble(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Element contributions to their left (node e) and right (node e+1 mod n) nodes, (n, ...)."""
    return left + np.roll(right, 1, axis=0)


def _element_points(n: int, r: np.ndarray) -> np.ndarray:
    """ξ of the reference points r in [-1, 1] on every element, (n, len(r))."""
    h = 1.0 / n
    return h * np.arange(n)[:, None] + h * (1 + r[None, :]) / 2


def load_vector(f: Callable[[np.ndarray], np.ndarray], n: int, quadrature: int = 5) -> np.ndarray:
    """∫ f φ_i (n,) by ``quadrature``-point Gauss-Legendre rules on each element."""
    r, w = np.polynomial.legendre.leggauss(quadrature)
    xi = _element_points(n, r)
    vals = np.asarray(f(xi), dtype=np.float64)
    if vals.shape != xi.shape or not np.isfinite(vals).all():
        raise ValueError(
            f"z0 must map an array of points to finite values of the same shape {xi.shape}, "
            f"got shape {vals.shape}"
        )
    fw = vals * (w / (2 * n))
    return _assemble(fw @ ((1 - r) / 2), fw @ ((1 + r) / 2))


def galerkin_inputs(n: int, m: int) -> np.ndarray:
    """F_ik = ∫ χ_[k/m, (k+1)/m] φ_i in closed form, (n, m); Σ_i F_ik = 1/m.

    Later QQR versions compute the same integral by 5-point Gauss quadrature, which differs
    only on the elements that a subinterval boundary cuts.
    """
    h = 1.0 / n
    a = h * np.arange(n)[:, None]
    k = np.arange(m)[None, :]
    lo = np.clip(k / m, a, a + h) - a  # overlap of element and subinterval, relative to a
    hi = np.clip((k + 1) / m, a, a + h) - a
    right = (hi**2 - lo**2) / (2 * h)  # ∫ (ξ - a)/h over the overlap
    return _assemble(hi - lo - right, right)


def point_sampled_inputs(n: int, m: int, quadrature: int = 5) -> np.ndarray:
    """QQR's original input matrix (n, m): local node t of each element gets χ_k at Gauss point t.

    jborggaard/QQR, Burgers1DControl/BurgersFEMControl.m (commit c253920) fills
    ``b_loc(:, k) = chi(x_g)`` at all Gauss points and adds ``b_loc(t, k)`` to local node t = 1, 2,
    i.e. the first two of the (ascending) Gauss points, both in the element's left half.
    No weight and no shape function, so F_ik = 2 for a node inside subinterval k (vs h for the
    Galerkin form) and B = M⁻¹F is about 2/h times the Galerkin B.  χ_k is 1 on the open
    interval ((k-1)/m, k/m).
    """
    r, _ = np.polynomial.legendre.leggauss(quadrature)
    xi = _element_points(n, r[:2])[:, :, None]  # Gauss points 1 and 2 of the element
    k = np.arange(m)
    chi = ((xi > k / m) & (xi < (k + 1) / m)).astype(np.float64)  # (n, 2, m)
    return _assemble(chi[:, 0], chi[:, 1])


def _initial_condition(z0) -> Callable[[np.ndarray], np.ndarray]:
    if callable(z0):
        return z0
    if z0 not in INITIAL_CONDITIONS:
        names = sorted(INITIAL_CONDITIONS)
        raise ValueError(f"z0 must be a callable or one of {names}, got {z0!r}")
    return INITIAL_CONDITIONS[z0]


def _count(value, name: str, least: int) -> int:
    if isinstance(value, bool) or int(value) != value or value < least:
        raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
    return int(value)


class Burgers(QuadraticSystem):
    """The FE Burgers model of thesis eqs. (4.9)-(4.11): n states, m controls, y = C x.

    Args:
        n: number of elements = states (>= 3).  m: number of control subintervals.
        viscosity: ε > 0.
        z0: "sin" (0.5 sin(2πξ) on [0, 0.5], 0 elsewhere; original QQR, the thesis), "sin2"
            (0.5 sin²(2πξ) on [0, 0.5], 0 elsewhere; later QQR), or a vectorized callable ξ -> z0.
        input_matrix: "galerkin" (default: B = M⁻¹ ∫ χ_k φ_i, exact, mesh independent) or
            "point_sampled" (QQR's original code, followed by the thesis's experiments; ≈ 2/h
            times larger; see ``point_sampled_inputs``).
        quadrature: Gauss points per element for x0 (and the point-sampled B), 5 as in QQR.
        C: output matrix (p, n), identity if None.

    Attributes (buffers): ``A``, ``B``, ``C`` as in QuadraticSystem; ``M``, ``K`` (n, n);
    ``x0`` (n,); ``nodes`` (n,).  ``G`` is a PeriodicStencilTerm (``G.left`` = M⁻¹,
    ``G.stencil`` = CONVECTION_STENCIL); ``G.dense()`` gives the (n, n, n) tensor for small n.
    """

    def __init__(self, n: int = 101, m: int = 5, viscosity: float = 5e-4, *, z0="sin",
                 input_matrix: str = "galerkin", quadrature: int = 5, C=None,
                 dtype=torch.float64, device=None):
        n, m = _count(n, "n", 3), _count(m, "m", 1)
        quadrature = _count(quadrature, "quadrature", 2)
        eps = check_positive(viscosity, "viscosity")
        if input_matrix not in INPUT_MATRICES:
            raise ValueError(f"input_matrix must be one of {INPUT_MATRICES}, got {input_matrix!r}")
        z0 = _initial_condition(z0)
        M, K = mass_stiffness(n)
        Minv = np.linalg.inv(M)
        Minv = 0.5 * (Minv + Minv.T)
        if input_matrix == "galerkin":
            F = galerkin_inputs(n, m)
        else:
            F = point_sampled_inputs(n, m, quadrature)
        term = PeriodicStencilTerm(torch.from_numpy(CONVECTION_STENCIL), torch.from_numpy(Minv))
        super().__init__(-eps * Minv @ K, term, Minv @ F, C, dtype=dtype, device=device)
        self.viscosity = eps
        self.input_matrix = input_matrix
        self.h = 1.0 / n
        for name, value in (("M", M), ("K", K), ("x0", Minv @ load_vector(z0, n, quadrature)),
                            ("nodes", np.arange(n) / n)):
            self.register_buffer(name, torch.as_tensor(value, dtype=dtype, device=device))

    def extra_repr(self) -> str:
        return (f"{super().extra_repr()}, viscosity={self.viscosity:g}, "
                f"input_matrix={self.input_matrix!r}")
