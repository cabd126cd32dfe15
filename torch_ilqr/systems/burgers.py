"""Viscous Burgers' equation on the periodic unit interval, linear finite elements (thesis 4.3).

    z_t = ε z_ξξ - ½ (z²)_ξ + Σ_k χ_[(k-1)/m, k/m](ξ) u_k,   z(·, 0) = z0,          (4.9)

discretized as in the thesis's reference [39] (Borggaard & Zietsman, ACC 2020; their code
jborggaard/QQR, ``BurgersFEMControl.m``): n elements of width h = 1/n, nodes ξ_i = i h for
i = 0..n-1 (node n is node 0), hat functions φ_i, z = Σ_j x_j φ_j, and

    M xdot = -ε K x + N(x ⊗ x) + F u,   N(x ⊗ x)_i = -∫ z z_ξ φ_i,   F_ik ≈ ∫ χ_k φ_i,

so A = -ε M⁻¹K, G = M⁻¹N, B = M⁻¹F, and x0 = M⁻¹ ∫ z0 φ_i (L2 projection, Gauss quadrature).
G is kept structured (a 3-point stencil and M⁻¹; see ``PeriodicStencilTerm``).

Construction is O(n) in memory and time at every n: the model is held in sparse descriptor form
(``Burgers.descriptor``, a ``DescriptorQuadraticSystem``: M, -εK as 3 cyclic diagonals, the
stencil, F (n, m)).  The dense forms of today's interface (A, B, C, M, K, G with M⁻¹, x0) are
built on first access and cached, for n <= DENSE_LIMIT only.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse
import torch

from torch_ilqr._internal.validation import check_positive
from torch_ilqr.systems.base import ControlSystem
from torch_ilqr.systems.descriptor import DescriptorQuadraticSystem
from torch_ilqr.systems.quadratic import PeriodicStencilTerm, QuadraticSystem

# Dense n x n attributes (A, M, K, M⁻¹ in G, an identity C) are built only up to this n.
DENSE_LIMIT = 4096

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


def mass_stiffness_diagonals(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The cyclic diagonals [l, d, u] (3, n) of M and K, entry for entry those of
    ``mass_stiffness``; O(n)."""
    h = 1.0 / n
    ones = np.ones(n)
    M = np.stack([h / 6 * ones, h / 6 * (4 * ones), h / 6 * ones])
    K = np.stack([-ones / h, 2 * ones / h, -ones / h])
    return M, K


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


def _galerkin_entries(n: int, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nonzero candidates of F_ik = ∫ χ_[k/m, (k+1)/m] φ_i as (rows, cols, values), O(n + m).

    Only element/subinterval pairs that can overlap are visited (plus one neighbour each side,
    whose values are exactly 0); the left-node entries of all pairs come first, then the
    right-node ones, so summing duplicates in order reproduces ``left + right`` per node.
    """
    h = 1.0 / n
    e_all = np.arange(n)
    first = np.clip(np.floor(h * e_all * m).astype(np.int64) - 1, 0, m - 1)
    last = np.clip(np.floor((h * e_all + h) * m).astype(np.int64) + 1, 0, m - 1)
    count = last - first + 1
    e = np.repeat(e_all, count)
    k = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count) + first[e]
    a = h * e
    lo = np.clip(k / m, a, a + h) - a  # overlap of element and subinterval, relative to a
    hi = np.clip((k + 1) / m, a, a + h) - a
    right = (hi**2 - lo**2) / (2 * h)  # ∫ (ξ - a)/h over the overlap
    rows = np.concatenate([e, (e + 1) % n])
    return rows, np.concatenate([k, k]), np.concatenate([hi - lo - right, right])


def galerkin_inputs(n: int, m: int) -> np.ndarray:
    """F_ik = ∫ χ_[k/m, (k+1)/m] φ_i in closed form, (n, m); Σ_i F_ik = 1/m.

    Later QQR versions compute the same integral by 5-point Gauss quadrature, which differs
    only on the elements that a subinterval boundary cuts.
    """
    rows, cols, values = _galerkin_entries(n, m)
    F = np.zeros((n, m))
    np.add.at(F, (rows, cols), values)
    return F


def averaging_outputs(n: int, p: int) -> scipy.sparse.csr_matrix:
    """Sensor averages C_jk = (1/|I_j|) ∫_{I_j} φ_k over p equal intervals I_j, sparse (p, n).

    y_j = C x is the mean of z = Σ_k x_k φ_k over I_j = [j/p, (j+1)/p]; every row sums to 1.
    """
    rows, cols, values = _galerkin_entries(n, p)
    return scipy.sparse.csr_matrix((p * values, (cols, rows)), shape=(p, n))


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



class DenseLimitError(ValueError):
    """A dense n x n attribute was asked for at n > DENSE_LIMIT."""


def _dense(build):
    """A lazily built, cached dense attribute: ``build(self)`` -> float64 numpy array, cast to
    the system's dtype/device and kept as a non-persistent buffer ``_dense_<name>``."""
    name = build.__name__

    def get(self):
        key = f"_dense_{name}"
        if key not in self._buffers:
            value = torch.as_tensor(build(self), dtype=self.dtype, device=self.device)
            self.register_buffer(key, value, persistent=False)
        return self._buffers[key]

    get.__doc__ = build.__doc__
    return property(get)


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
        C: output matrix (p, n) (dense or scipy.sparse), identity if None (kept implicit).
        outputs: p, instead of C: mesh-consistent sensor averages over p equal intervals,
            C_jk = (1/|I_j|) ∫_{I_j} φ_k (sparse, rows sum to 1; see ``averaging_outputs``).
        sparse: evaluate through the O(n) descriptor form (``descriptor``): forward = M⁻¹ rhs by
            cyclic tridiagonal solves, backward Euler by banded Newton (``DiscretizedSystem``),
            x0 and B by mass solves.  None (default): sparse iff n > DENSE_LIMIT.  False keeps
            the dense path, whose numbers are bit-for-bit those of the original dense model
            (the thesis reproduction); it needs n <= DENSE_LIMIT.

    Attributes: ``descriptor`` (the sparse model, always present, O(n)); ``nodes`` (n,);
    ``x0`` (n,); ``A``, ``B``, ``C`` as in QuadraticSystem and ``M``, ``K`` (n, n), built on
    first access and cached (the n x n ones only for n <= DENSE_LIMIT, else DenseLimitError).
    ``G`` is a PeriodicStencilTerm (``G.left`` = M⁻¹, ``G.stencil`` = CONVECTION_STENCIL),
    also built on first access; ``G.dense()`` gives the (n, n, n) tensor for small n.
    """

    def __init__(self, n: int = 101, m: int = 5, viscosity: float = 5e-4, *, z0="sin",
                 input_matrix: str = "galerkin", quadrature: int = 5, C=None,
                 outputs: int | None = None, sparse: bool | None = None,
                 dtype=torch.float64, device=None):
        n, m = _count(n, "n", 3), _count(m, "m", 1)
        quadrature = _count(quadrature, "quadrature", 2)
        eps = check_positive(viscosity, "viscosity")
        if input_matrix not in INPUT_MATRICES:
            raise ValueError(f"input_matrix must be one of {INPUT_MATRICES}, got {input_matrix!r}")
        if sparse not in (None, True, False):
            raise ValueError(f"sparse must be None, True or False, got {sparse!r}")
        if sparse is False and n > DENSE_LIMIT:
            raise ValueError(f"sparse=False needs n <= DENSE_LIMIT = {DENSE_LIMIT}, got n = {n}; "
                             "use sparse=True (the O(n) descriptor form)")
        if outputs is not None:
            if C is not None:
                raise ValueError("give either C or outputs, not both")
            C = averaging_outputs(n, _count(outputs, "outputs", 1))
        z0 = _initial_condition(z0)
        if input_matrix == "galerkin":
            F = galerkin_inputs(n, m)
        else:
            F = point_sampled_inputs(n, m, quadrature)
        ControlSystem.__init__(self, n, m)  # QuadraticSystem's dense buffers are built lazily
        Md, Kd = mass_stiffness_diagonals(n)
        self.descriptor = DescriptorQuadraticSystem(Md, -eps * Kd, CONVECTION_STENCIL, F, C,
                                                    dtype=dtype, device=device)
        self.output_dim = self.descriptor.output_dim
        self.viscosity = eps
        self.input_matrix = input_matrix
        self.h = 1.0 / n
        self.sparse = n > DENSE_LIMIT if sparse is None else sparse
        self._minv = None  # float64 numpy M⁻¹, for the dense attributes
        load = load_vector(z0, n, quadrature)
        self._float64 = {"F": F, "load": load}  # O(n m): the dense attributes' sources
        self.register_buffer("load", torch.as_tensor(load, dtype=dtype, device=device))
        self.register_buffer("nodes", torch.as_tensor(np.arange(n) / n, dtype=dtype,
                                                      device=device))

    # -- capability hooks ----------------------------------------------------------------
    @property
    def dtype(self) -> torch.dtype:
        return self.descriptor.F.dtype

    @property
    def device(self) -> torch.device:
        return self.descriptor.F.device

    @property
    def is_descriptor(self) -> bool:
        return self.sparse

    def descriptor_form(self) -> DescriptorQuadraticSystem | None:
        """The model ``DiscretizedSystem`` steps in O(n) (sparse mode), else None (dense)."""
        return self.descriptor if self.sparse else None

    # -- dense attributes, lazily ----------------------------------------------------------
    def _need_dense(self, what: str) -> None:
        if self.state_dim > DENSE_LIMIT:
            raise DenseLimitError(
                f"Burgers.{what} is a dense {self.state_dim} x {self.state_dim} matrix, built "
                f"only for n <= DENSE_LIMIT = {DENSE_LIMIT}; use the sparse descriptor form "
                "Burgers.descriptor (E, A_sparse, F, stencil, rhs, apply_mass_inverse)")

    def _mass_inverse(self) -> np.ndarray:
        self._need_dense("M⁻¹")
        if self._minv is None:
            Minv = np.linalg.inv(mass_stiffness(self.state_dim)[0])
            self._minv = 0.5 * (Minv + Minv.T)
        return self._minv

    def _to_mass_solved(self, name: str) -> np.ndarray:
        """M⁻¹ v for the float64 source ``name`` ("F" or "load"): the dense product in dense
        mode (the original numbers), one cyclic tridiagonal solve in sparse mode."""
        v = self._float64[name]
        if self.sparse:
            cols = torch.from_numpy(v.reshape(self.state_dim, -1))
            return self.descriptor.apply_mass_inverse_columns(cols).numpy().reshape(v.shape)
        return self._mass_inverse() @ v

    @_dense
    def M(self):
        """Mass matrix (n, n)."""
        self._need_dense("M")
        return mass_stiffness(self.state_dim)[0]

    @_dense
    def K(self):
        """Stiffness matrix (n, n)."""
        self._need_dense("K")
        return mass_stiffness(self.state_dim)[1]

    @_dense
    def A(self):
        """A = -ε M⁻¹ K (n, n)."""
        return -self.viscosity * self._mass_inverse() @ mass_stiffness(self.state_dim)[1]

    @_dense
    def B(self):
        """B = M⁻¹ F (n, m); O(n m) in sparse mode, so available at every n there."""
        return self._to_mass_solved("F")

    @_dense
    def x0(self):
        """x0 = M⁻¹ ∫ z0 φ_i (n,), the L2 projection."""
        return self._to_mass_solved("load")

    @_dense
    def C(self):
        """Output matrix (p, n), dense: the identity unless C or outputs was given."""
        Cm = self.descriptor.C_matrix
        if Cm is None:
            self._need_dense("C (the identity)")
            return np.eye(self.state_dim)
        return (Cm if isinstance(Cm, torch.Tensor) else Cm.dense()).detach().cpu().double()

    @property
    def G(self) -> PeriodicStencilTerm:
        """The quadratic term M⁻¹ N as a PeriodicStencilTerm with dense M⁻¹ (n <= DENSE_LIMIT)."""
        if "_dense_G" not in self._modules:
            term = PeriodicStencilTerm(torch.from_numpy(CONVECTION_STENCIL),
                                       torch.from_numpy(self._mass_inverse()))
            self.add_module("_dense_G", term.to(dtype=self.dtype, device=self.device))
        return self._modules["_dense_G"]

    # -- evaluation: dense (original numbers) or descriptor (O(n)) -----------------------
    def _check_input(self, t: torch.Tensor, name: str, dim: int) -> None:
        self.descriptor.check_input(t, name, dim)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """xdot (..., n) from x (..., n), u (..., m); leading dims broadcast."""
        if self.sparse:
            return self.descriptor(x, u)
        return super().forward(x, u)

    def jacobians(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """f_x (..., n, n), f_u (..., n, m), dense (by banded solves in sparse mode)."""
        if self.sparse:
            return self.descriptor.jacobians(x, u)
        return super().jacobians(x, u)

    def output(self, x: torch.Tensor) -> torch.Tensor:
        """y = C x (..., p) from x (..., n)."""
        if self.sparse:
            return self.descriptor.output(x)
        return super().output(x)

    def project(self, projection, *, biorth_tol: float | None = 1e-8):
        """The ROM for ``projection``: the dense Petrov–Galerkin projection in dense mode (the
        original numbers), the descriptor form's O(n r²) one in sparse mode (a projection with
        ``E`` is then in descriptor form, Wᵀ M V = I; see ``descriptor_rom``)."""
        if self.sparse:
            return self.descriptor.project(projection, biorth_tol=biorth_tol)
        return super().project(projection, biorth_tol=biorth_tol)

    def extra_repr(self) -> str:
        return (f"{super().extra_repr()}, viscosity={self.viscosity:g}, "
                f"input_matrix={self.input_matrix!r}, sparse={self.sparse}")
