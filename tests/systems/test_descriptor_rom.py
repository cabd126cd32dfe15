"""The descriptor-form ROM equals the dense Petrov–Galerkin ROM of the same model."""

import numpy as np
import pytest
import torch

import torch_ilqr as ti
from torch_ilqr.systems.burgers import averaging_outputs


@pytest.fixture(scope="module")
def pair():
    kw = dict(n=101, m=3, viscosity=5e-3, input_matrix="galerkin", outputs=4)
    return ti.systems.Burgers(**kw, sparse=False), ti.systems.Burgers(**kw, sparse=True)


def test_descriptor_projection_equals_the_dense_one(pair):
    dense, sparse = pair
    proj = ti.reduction.balanced_truncation(dense.A, dense.B, dense.C, 6)
    a, b = dense.project(proj), sparse.project(proj)
    for name in ("A", "B", "C", "V", "W"):
        torch.testing.assert_close(getattr(b, name), getattr(a, name), rtol=1e-9, atol=1e-11)
    torch.testing.assert_close(b.G.dense(), a.G.dense(), rtol=1e-9, atol=1e-11)
    x = torch.randn(2, 101, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(b.restrict(x), a.restrict(x), rtol=1e-10, atol=1e-12)


def test_descriptor_form_projection_uses_the_mass_matrix(pair):
    """A projection with E (Wᵀ E V = I) gives the same ROM as its explicit form (V, EᵀW)."""
    dense, sparse = pair
    proj = ti.reduction.balanced_truncation(dense.A, dense.B, dense.C, 4)
    M = dense.M.numpy()
    W_d = np.linalg.solve(M.T, proj.W)

    class DescriptorForm:
        V, W, E = proj.V, W_d, M

    a, b = sparse.project(proj), sparse.project(DescriptorForm)
    for name in ("A", "B", "C", "W"):
        torch.testing.assert_close(getattr(b, name), getattr(a, name), rtol=1e-9, atol=1e-11)


def test_stencil_projection_chunks_agree(pair):
    _, sparse = pair
    g = torch.Generator().manual_seed(3)
    V, W = torch.randn(101, 3, generator=g), torch.randn(101, 3, generator=g)
    whole = ti.systems.quadratic.project_stencil(sparse.descriptor.stencil, V, W)
    chunked = ti.systems.quadratic.project_stencil(sparse.descriptor.stencil, V, W, chunk=7)
    torch.testing.assert_close(chunked, whole, rtol=1e-13, atol=1e-15)


def test_bad_bases_are_named(pair):
    _, sparse = pair

    class Wrong:
        V = np.ones((100, 2))
        W = np.ones((100, 2))

    with pytest.raises(ValueError, match=r"V must have shape \(101"):
        sparse.project(Wrong)

    class NotBiorthogonal:
        V = np.eye(101)[:, :2]
        W = 2 * np.eye(101)[:, :2]

    with pytest.raises(ValueError, match="W\\^T E V must be I"):
        sparse.project(NotBiorthogonal)
    assert averaging_outputs(101, 4).shape == (4, 101)
