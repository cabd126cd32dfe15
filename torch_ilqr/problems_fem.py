"""2-D finite-element control problems assembled with scikit-fem (the optional extra ``fem``;
imported lazily, so the core works without it), as ``SparseQuadraticSystem`` problems.

Both use P1 triangles on the unit square [0, 1]² (``n_side`` vertices per side, a structured
mesh of 2 (n_side − 1)² triangles), homogeneous Dirichlet walls (the state lives on the
n = (n_side − 2)² interior vertices), and the Galerkin form of the PDE: with
z = Σ_j x_j φ_j, M ẋ = A x + H (x ⊗ x) + B u where
  M[i, j] = ∫ φ_i φ_j (the mass matrix E),   K[i, j] = ∫ ∇φ_i · ∇φ_j,
  B[i, a] = ∫ φ_i χ_a (actuator patch a, a sub-square; the indicator is integrated by the
      element quadrature, so patch edges inside a triangle are approximate),
  C[s, i] = ∫_{S_s} φ_i / |S_s| (sensor average over sub-square S_s, same quadrature),
and z² = Σ_jk x_j x_k φ_j φ_k kept exactly (no interpolation of the nonlinearity).  All element
integrals use scikit-fem's quadrature of order 3, exact for the P1 products here.
Cost: Q = Q_f = state_weight · M (xᵀQx = state_weight ∫ z²), R = input_weight · I.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse
import torch

from torch_ilqr.costs.quadratic import QuadraticCost
from torch_ilqr.dynamics import discretize
from torch_ilqr.problems import Problem
from torch_ilqr.systems.sparse_quadratic import SparseQuadraticSystem

DEFAULT_DIRECTION = (1 / math.sqrt(2), 1 / math.sqrt(2))


def _skfem():
    try:
        import skfem
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("the 2-D finite-element problems need scikit-fem: "
                          "pip install 'torch-ilqr[fem]' (or scikit-fem>=10)") from exc
    return skfem


class UnitSquareP1:
    """P1 basis on the unit square with its interior (Dirichlet-free) vertices ``interior``
    and scikit-fem's element data: ``values`` φ_a (3, elements, points), ``grads`` ∇φ_a
    (3, 2, elements, points), ``dx`` quadrature weights (elements, points), ``dofs``
    (3, elements), ``points`` (2, elements, points)."""

    def __init__(self, n_side: int):
        if isinstance(n_side, bool) or int(n_side) != n_side or n_side < 3:
            raise ValueError(f"n_side must be an integer >= 3, got {n_side!r}")
        skfem = _skfem()
        grid = np.linspace(0.0, 1.0, int(n_side))
        self.mesh = skfem.MeshTri.init_tensor(grid, grid)
        self.basis = skfem.Basis(self.mesh, skfem.ElementTriP1(), intorder=3)
        b = self.basis
        self.values = np.stack([_field(f[0]) for f in b.basis])
        self.grads = np.stack([f[0].grad for f in b.basis])
        self.dx = b.dx
        self.dofs = b.element_dofs
        self.points = b.global_coordinates().value
        self.interior = b.complement_dofs(b.get_dofs())
        self.n_all = b.N
        self.n = int(self.interior.size)
        self._index = np.full(self.n_all, -1)
        self._index[self.interior] = np.arange(self.n)

    def _matrix(self, local: np.ndarray) -> scipy.sparse.csr_matrix:
        """Interior (n, n) matrix from element matrices local[a, b, e]."""
        rows = np.broadcast_to(self.dofs[:, None, :], local.shape).ravel()
        cols = np.broadcast_to(self.dofs[None, :, :], local.shape).ravel()
        full = scipy.sparse.coo_matrix((local.ravel(), (rows, cols)), (self.n_all,) * 2).tocsr()
        return full[self.interior][:, self.interior].tocsr()

    def mass(self) -> scipy.sparse.csr_matrix:
        return self._matrix(np.einsum("aeq,beq,eq->abe", self.values, self.values, self.dx))

    def stiffness(self) -> scipy.sparse.csr_matrix:
        return self._matrix(np.einsum("adeq,bdeq,eq->abe", self.grads, self.grads, self.dx))

    def trilinear(self, local: np.ndarray) -> scipy.sparse.csr_matrix:
        """Interior H (n, n²), H[i, j n + k] from element tensors local[a, b, c, e] (entries
        with a boundary vertex dropped: those states are 0)."""
        shape = local.shape
        i, j, k = (self._index[np.broadcast_to(d, shape).ravel()] for d in (
            self.dofs[:, None, None, :], self.dofs[None, :, None, :], self.dofs[None, None, :, :]))
        keep = (i >= 0) & (j >= 0) & (k >= 0)
        n = self.n
        cols = j[keep].astype(np.int64) * n + k[keep]
        return scipy.sparse.coo_matrix((local.ravel()[keep], (i[keep], cols)),
                                       shape=(n, n * n)).tocsr()

    def patch_loads(self, boxes) -> np.ndarray:
        """(n, len(boxes)): column a = ∫ φ_i χ_a for sub-squares (x0, x1, y0, y1)."""
        cols = []
        for box in boxes:
            chi = self._indicator(box)
            local = np.einsum("aeq,eq->ae", self.values, chi * self.dx)
            full = np.bincount(self.dofs.ravel(), local.ravel(), minlength=self.n_all)
            cols.append(full[self.interior])
        return np.stack(cols, axis=1)

    def _indicator(self, box) -> np.ndarray:
        x, y = self.points
        x0, x1, y0, y1 = box
        return ((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)).astype(float)

    def interpolate(self, fn) -> np.ndarray:
        """fn(x, y) at the interior vertices (n,)."""
        x, y = self.mesh.p[:, self.interior]
        return np.asarray(fn(x, y), dtype=float)


def _field(f) -> np.ndarray:
    """A DiscreteField's values (an ndarray subclass in recent scikit-fem, ``.value`` before)."""
    return np.asarray(f) if isinstance(f, np.ndarray) else f.value


def _boxes(count: int, width: float, row: float) -> list[tuple[float, float, float, float]]:
    """``count`` sub-squares of side ``width`` centred on the line y = row, spread in x."""
    if count < 1:
        raise ValueError(f"the number of patches must be >= 1, got {count}")
    centres = (np.arange(count) + 0.5) / count
    h = width / 2
    return [(c - h, c + h, row - h, row + h) for c in centres]


def _io(fem: UnitSquareP1, m: int, p: int, patch: float):
    B = fem.patch_loads(_boxes(m, patch, 0.5))
    sensors = _boxes(p, patch, 0.75)
    C = fem.patch_loads(sensors).T / np.array([(b[1] - b[0]) * (b[3] - b[2]) for b in sensors]
                                              )[:, None]
    return B, scipy.sparse.csr_matrix(C)


def _problem(system, x0, *, dt, horizon, state_weight, input_weight, dtype) -> Problem:
    Q = state_weight * system.E
    R = input_weight * torch.eye(system.control_dim, dtype=dtype)
    cost = QuadraticCost(Q, R, Q)
    x0 = torch.as_tensor(x0, dtype=dtype)
    return Problem(system, discretize(system, dt, "backward_euler"), cost, x0, horizon, dt)


def burgers2d(*, n_side: int = 32, viscosity: float = 0.01, direction=DEFAULT_DIRECTION,
              m: int = 4, p: int = 4, patch: float = 0.2, amplitude: float = 1.0,
              dt: float = 0.01, horizon: int = 100, state_weight: float = 1.0,
              input_weight: float = 1e-2, dtype=torch.float64) -> Problem:
    """2-D viscous Burgers z_t = ν Δz − c·∇(z²/2) + Σ_a u_a χ_a on the unit square, z = 0 on
    the walls, c = ``direction`` (unit vector), P1 Galerkin (module docstring):
      E = M, A = −ν K, H[i, j n + k] = −½ ∫ φ_i c·∇(φ_j φ_k)  (the conservative form; with
      z = 0 on the walls ∫ z c·∇(z²) = ⅔ ∮ z³ c·n = 0, so xᵀH(x ⊗ x) = 0: convection does no
      work),
    ``m`` actuator patches of side ``patch`` along y = 0.5, ``p`` sensor averages along
    y = 0.75; z0 = amplitude · 64 x(1−x) y(1−y) exp(−20 |(x, y) − (0.35, 0.35)|²).
    """
    fem = UnitSquareP1(n_side)
    c = np.asarray(direction, dtype=float)
    if c.shape != (2,) or not np.isfinite(c).all():
        raise ValueError(f"direction must be a finite 2-vector, got {direction!r}")
    if not viscosity > 0:
        raise ValueError(f"viscosity must be > 0, got {viscosity!r}")
    E, K = fem.mass(), fem.stiffness()
    phi, dx = fem.values, fem.dx
    c_grad = np.einsum("d,adeq->aeq", c, fem.grads)  # c·∇φ_a
    # c·∇(φ_j φ_k) = φ_j c·∇φ_k + φ_k c·∇φ_j
    local = -0.5 * (np.einsum("aeq,beq,ceq,eq->abce", phi, phi, c_grad, dx)
                    + np.einsum("aeq,beq,ceq,eq->abce", phi, c_grad, phi, dx))
    H = fem.trilinear(local)
    B, C = _io(fem, m, p, patch)
    system = SparseQuadraticSystem(-viscosity * K, H, B, C, E=E, dtype=dtype)
    x0 = amplitude * fem.interpolate(
        lambda x, y: 64 * x * (1 - x) * y * (1 - y) * np.exp(-20 * ((x - 0.35) ** 2
                                                                   + (y - 0.35) ** 2)))
    problem = _problem(system, x0, dt=dt, horizon=horizon, state_weight=state_weight,
                       input_weight=input_weight, dtype=dtype)
    problem.fem = fem
    return problem


def fisher2d(*, n_side: int = 32, diffusion: float = 0.01, rate: float = 1.0, m: int = 4,
             p: int = 4, patch: float = 0.2, amplitude: float = 0.1, dt: float = 0.01,
             horizon: int = 100, state_weight: float = 1.0, input_weight: float = 1e-2,
             dtype=torch.float64) -> Problem:
    """2-D Fisher–KPP u_t = D Δu + ρ u (1 − u) + Σ_a w_a χ_a, u = 0 on the walls, P1 Galerkin:
      E = M, A = −D K + ρ M (unstable: its largest eigenvalue is ρ − D λ₁ with λ₁ ≈ 2π² the
      first Dirichlet eigenvalue of −Δ on the unit square), H[i, j n + k] = −ρ ∫ φ_i φ_j φ_k;
    patches and sensors as in ``burgers2d``; u0 = amplitude · sin(πx) sin(πy).
    """
    fem = UnitSquareP1(n_side)
    for name, v in (("diffusion", diffusion), ("rate", rate)):
        if not v > 0:
            raise ValueError(f"{name} must be > 0, got {v!r}")
    E, K = fem.mass(), fem.stiffness()
    phi = fem.values
    local = -rate * np.einsum("aeq,beq,ceq,eq->abce", phi, phi, phi, fem.dx)
    H = fem.trilinear(local)
    B, C = _io(fem, m, p, patch)
    system = SparseQuadraticSystem(-diffusion * K + rate * E, H, B, C, E=E, dtype=dtype)
    x0 = amplitude * fem.interpolate(lambda x, y: np.sin(np.pi * x) * np.sin(np.pi * y))
    problem = _problem(system, x0, dt=dt, horizon=horizon, state_weight=state_weight,
                       input_weight=input_weight, dtype=dtype)
    problem.fem = fem
    return problem
