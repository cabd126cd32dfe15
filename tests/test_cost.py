"""QuadraticCost: eq. (2.2) by hand, per-member terms, and selection of members."""

import pytest
import torch

import torch_ilqr as ti


def test_cost_equals_eq_2_2_by_hand():
    g = torch.Generator().manual_seed(0)
    n, m, N = 3, 2, 4
    L = torch.randn(n, n, generator=g)
    Q, Qf, R = L @ L.T, torch.eye(n) * 2, torch.eye(m) * 0.5
    target, running = torch.randn(n, generator=g), torch.randn(n, generator=g)
    X, U = torch.randn(N + 1, n, generator=g), torch.randn(N, m, generator=g)
    J = (X[-1] - target) @ Qf @ (X[-1] - target) + sum(
        (X[k] - running) @ Q @ (X[k] - running) + U[k] @ R @ U[k] for k in range(N))
    cost = ti.QuadraticCost(Q, R, Qf, target=target, running_target=running)
    torch.testing.assert_close(cost.evaluate(X, U), J, rtol=1e-14, atol=0)
    thesis = ti.QuadraticCost(Q, R, Qf, target=target, running_target=0.0)
    J0 = J - sum((X[k] - running) @ Q @ (X[k] - running) - X[k] @ Q @ X[k] for k in range(N))
    torch.testing.assert_close(thesis.evaluate(X, U), J0, rtol=1e-13, atol=0)


def test_per_member_cost_equals_separate_costs_and_selects_rows():
    g = torch.Generator().manual_seed(1)
    B, n, m, N = 4, 2, 1, 5
    Qs = torch.stack([torch.eye(n) * (i + 1) for i in range(B)])
    targets = torch.randn(B, n, generator=g)
    X, U = torch.randn(B, N + 1, n, generator=g), torch.randn(B, N, m, generator=g)
    cost = ti.QuadraticCost(Qs, torch.eye(m), Qs, target=targets)
    J = cost.evaluate(X, U)
    for i in range(B):
        one = ti.QuadraticCost(Qs[i], torch.eye(m), Qs[i], target=targets[i])
        torch.testing.assert_close(J[i], one.evaluate(X[i], U[i]), rtol=1e-14, atol=0)
    idx = torch.tensor([3, 1])
    torch.testing.assert_close(cost.select(idx).evaluate(X[idx], U[idx]), J[idx])


def test_ilqr_with_per_member_targets_equals_separate_solves():
    dyn = ti.discretize(ti.systems.InvertedPendulum(), 0.02, "rk4")
    targets = torch.tensor([[0.0, 0.0], [0.5, 0.0], [-0.5, 0.0]])
    cost = ti.QuadraticCost(torch.zeros(2, 2), 1e-6 * torch.eye(1), torch.eye(2), target=targets)
    x0, U0 = torch.tensor([3.0, 0.0]), torch.zeros(50, 1)
    res = ti.ILQR(dyn, cost, tol=1e-10, line_search=True).solve(x0, U0)
    for i in range(3):
        one_cost = ti.QuadraticCost(torch.zeros(2, 2), 1e-6 * torch.eye(1), torch.eye(2),
                                    target=targets[i])
        one = ti.ILQR(dyn, one_cost, tol=1e-10, line_search=True).solve(x0, U0)
        torch.testing.assert_close(res.U[i], one.U, rtol=0, atol=1e-10)


def test_sparse_weights_equal_their_dense_form():
    """A scipy.sparse (mass-matrix) Q and Q_f give the same costs and gradients as dense."""
    import scipy.sparse

    from torch_ilqr.systems.burgers import mass_stiffness

    n, m = 12, 2
    M = mass_stiffness(n)[0]
    g = torch.Generator().manual_seed(4)
    X, U = torch.randn(3, 6, n, generator=g), torch.randn(3, 5, m, generator=g)
    target = torch.randn(n, generator=g)
    dense = ti.QuadraticCost(torch.as_tensor(M), 0.3 * torch.eye(m), 2 * torch.as_tensor(M),
                             target=target)
    sparse = ti.QuadraticCost(scipy.sparse.csr_matrix(M), 0.3 * torch.eye(m),
                              2 * scipy.sparse.csr_matrix(M), target=target)
    assert sparse.sparse and not dense.sparse
    torch.testing.assert_close(sparse.evaluate(X, U), dense.evaluate(X, U), rtol=1e-13, atol=0)
    for a, b in zip(sparse.gradients(X, U), dense.gradients(X, U), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-13, atol=1e-15)
    assert sparse.like(X.float()).evaluate(X.float(), U.float()).dtype == torch.float32


def test_sparse_weight_must_be_symmetric_psd():
    import scipy.sparse

    with pytest.raises(ValueError, match="Q must be symmetric"):
        ti.QuadraticCost(scipy.sparse.csr_matrix([[1.0, 2.0], [0.0, 1.0]]), torch.eye(1),
                         torch.eye(2))
    with pytest.raises(ValueError, match="positive semidefinite"):
        ti.QuadraticCost(scipy.sparse.csr_matrix([[1.0, 2.0], [2.0, 1.0]]), torch.eye(1),
                         torch.eye(2))
    with pytest.raises(ValueError, match=r"Qf must have shape \(2, 2\)"):
        ti.QuadraticCost(scipy.sparse.eye(2), torch.eye(1), scipy.sparse.eye(3))


def test_sparse_matvec_in_chunks_equals_one_product(monkeypatch):
    import scipy.sparse

    from torch_ilqr._internal import sparse as _sparse

    S = scipy.sparse.random(30, 20, density=0.3, random_state=0, format="csr")
    M = _sparse.SparseMatrix.from_scipy(S)
    x = torch.randn(4, 7, 20, generator=torch.Generator().manual_seed(0))
    whole = M.matvec(x)
    monkeypatch.setattr(_sparse, "CHUNK_ENTRIES", 3 * M.values.numel())  # 3 rows a chunk
    torch.testing.assert_close(M.matvec(x), whole, rtol=1e-14, atol=1e-14)
    torch.testing.assert_close(whole, x @ torch.as_tensor(S.toarray()).mT, rtol=1e-12,
                               atol=1e-12)


def test_sparse_matvec_scipy_path_equals_autograd_path():
    """Without autograd the CPU product goes through SciPy's CSR; with a grad-requiring input
    through index_add_ (differentiable); same values, and the gradient is Sᵀ 1."""
    import scipy.sparse

    from torch_ilqr._internal import sparse as _sparse

    S = scipy.sparse.random(25, 40, density=0.2, random_state=1, format="csr")
    M = _sparse.SparseMatrix.from_scipy(S)
    x = torch.randn(3, 17, 40, dtype=torch.float64,
                    generator=torch.Generator().manual_seed(2)).requires_grad_(True)
    with torch.no_grad():
        fast = M.matvec(x)
    slow = M.matvec(x)
    torch.testing.assert_close(fast, slow.detach(), rtol=1e-14, atol=1e-14)
    slow.sum().backward()
    torch.testing.assert_close(x.grad[0, 0], torch.as_tensor(S.sum(0)).reshape(-1),
                               rtol=1e-14, atol=1e-14)
    assert M.matvec(x.detach().float()).dtype == torch.float32
