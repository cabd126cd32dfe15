"""Test systems for torch_ilqr.reduction: random stable LTI systems with fixed seeds, and
frequency-response helpers (all NumPy float64)."""

import numpy as np
import scipy.linalg


def random_stable(n: int, m: int, p: int, seed: int, margin: float = 0.3):
    """(A, B, C) with A (n, n) stable: spectrum shifted to Re(lambda) <= -margin."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n)) / np.sqrt(n)
    A = M - (np.linalg.eigvals(M).real.max() + margin) * np.eye(n)
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n))


def freqresp(A, B, C, omegas):
    """(K, p, m): C (i w I - A)^-1 B at each w in omegas (K,)."""
    n = A.shape[0]
    S = 1j * np.asarray(omegas)[:, None, None] * np.eye(n) - A
    return C @ np.linalg.solve(S, np.broadcast_to(B, (len(omegas),) + B.shape))


def hinf_on_grid(full, rom, omegas) -> float:
    """max over the grid of the largest singular value of G(i w) - G_r(i w)."""
    err = freqresp(*full, omegas) - freqresp(*rom, omegas)
    return float(np.linalg.svd(err, compute_uv=False)[:, 0].max())


def hankel_reference(A, B, C):
    """Hankel singular values from SciPy's Bartels-Stewart Gramians, sqrt(eig(P Q)), descending."""
    P = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    Q = scipy.linalg.solve_continuous_lyapunov(A.T, -C.T @ C)
    return np.sort(np.sqrt(np.abs(np.linalg.eigvals(P @ Q))))[::-1]


def hankel_rtol(A, B, C, sigma):
    """Relative accuracy (same shape as sigma) to which Hankel singular values sigma of a
    stable (A, B, C) computed from Lyapunov Gramians agree, from the problem's conditioning.

    sigma_i^2 = lambda_i(P Q).  A backward-stable Lyapunov solve (Bartels-Stewart) gives P with
    ||dP|| <~ kappa_L eps ||P||, kappa_L = ||A|| ||(I (x) A + A (x) I)^-1|| the Lyapunov
    operator's condition number (Higham, Accuracy and Stability, ch. 16), and likewise Q; the
    eigenvalues of P Q then move by <~ n kappa_L eps ||P|| ||Q|| (n: the length of the sums).
    So d(sigma_i^2) <~ n kappa_L eps ||P|| ||Q||, i.e. d sigma_i / sigma_i <~ that / sigma_i^2
    (the factor 1/2 of d sigma = d(sigma^2) / (2 sigma) covers the second computation)."""
    n = A.shape[0]
    P = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    Q = scipy.linalg.solve_continuous_lyapunov(A.T, -C.T @ C)
    lyapunov_operator = np.kron(np.eye(n), A) + np.kron(A, np.eye(n))
    kappa = np.linalg.norm(A, 2) / np.linalg.svd(lyapunov_operator, compute_uv=False)[-1]
    eps = np.finfo(np.float64).eps
    return n * kappa * eps * np.linalg.norm(P, 2) * np.linalg.norm(Q, 2) / np.asarray(sigma) ** 2


def _lyapunov_inverse_norm(F):
    """||(I (x) F + F (x) I)^-1||_2: the inverse of the Lyapunov operator X -> F X + X F^T."""
    n = F.shape[0]
    return 1.0 / np.linalg.svd(np.kron(np.eye(n), F) + np.kron(F, np.eye(n)),
                               compute_uv=False)[-1]


def lqg_rtol(A, B, C, R, P, Q, mu):
    """Relative accuracy (same shape as mu) to which LQG characteristic values mu of (A, B, C),
    R computed from the filter and control Riccati solutions P, Q agree, from the conditioning.

    The filter equation A P + P A^T - P C^T C P + B B^T = 0 linearizes at P to the Lyapunov
    operator of its closed loop A_f = A - P C^T C; a backward-stable solve perturbs the
    equation's terms by <~ eps (2 ||A|| ||P|| + ||C||^2 ||P||^2 + ||B||^2), so
    ||dP|| <~ eps ||L_f^-1|| (that sum) (Higham, ch. 16, for the Riccati case); likewise Q with
    A_k = A - B R^-1 B^T Q.  As for ``hankel_rtol``, mu_i^2 = lambda_i(P Q) then moves by
    <~ n (||dP|| ||Q|| + ||P|| ||dQ||), so d mu_i / mu_i <~ that / mu_i^2."""
    eps = np.finfo(np.float64).eps
    norm = lambda X: np.linalg.norm(X, 2)  # noqa: E731
    Rinv = np.linalg.inv(R)
    dP = eps * _lyapunov_inverse_norm(A - P @ C.T @ C) * (
        2 * norm(A) * norm(P) + norm(C) ** 2 * norm(P) ** 2 + norm(B) ** 2)
    dQ = eps * _lyapunov_inverse_norm((A - B @ Rinv @ B.T @ Q).T) * (
        2 * norm(A) * norm(Q) + norm(B) ** 2 * norm(Rinv) * norm(Q) ** 2 + norm(C) ** 2)
    n = A.shape[0]
    return n * (dP * norm(Q) + norm(P) * dQ) / np.asarray(mu) ** 2


def assert_hankel_values(s, A, B, C):
    """Hankel singular values s (descending) of a stable (A, B, C) against
    ``hankel_reference``, each to its own accuracy ``hankel_rtol``."""
    ref = hankel_reference(A, B, C)
    np.testing.assert_array_less(np.abs(s - ref) / ref, hankel_rtol(A, B, C, ref))


def periodic_diffusion(n: int, m: int):
    """A Burgers-like marginal system: A = -n^2 tridiag(-1, 2, -1) periodic (one exact zero
    eigenvalue, the mean mode), B = indicator columns of m equal blocks, C = I."""
    A = n**2 * (np.roll(np.eye(n), 1, axis=1) + np.roll(np.eye(n), -1, axis=1) - 2 * np.eye(n))
    B = np.zeros((n, m))
    for k, block in enumerate(np.array_split(np.arange(n), m)):
        B[block, k] = 1.0
    return A, B, np.eye(n)


def assert_values_match(s, ref, rtol, floor=1e-4):
    """Singular values s against a reference computed as sqrt(eig(P Q)), both descending.

    Those >= floor * s_1 agree to rtol; all squares agree to 1e-10 s_1^2 (eig(P Q) has an
    absolute error of order eps ||P|| ||Q||, so the reference's small values are noise).
    """
    big = ref >= floor * ref[0]
    np.testing.assert_allclose(s[big], ref[big], rtol=rtol)
    np.testing.assert_allclose(s**2, ref**2, rtol=0, atol=1e-10 * ref[0] ** 2)
