"""Balanced Tustin transformation: Gramians and Hankel values preserved, round trip, transfer
function, and input checks."""

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from tests.reduction.lti_helpers import assert_values_match, freqresp, random_stable
from torch_ilqr.reduction import hankel_singular_values, inverse_tustin, tustin

DT = [1e-3, 0.05, 1.0]


def continuous(n, m, p, seed):
    A, B, C = random_stable(n, m, p, seed)
    D = np.random.default_rng(seed + 100).standard_normal((p, m))
    return A, B, C, D


def discrete_hankel_values(Ad, Bd, Cd):
    P = scipy.linalg.solve_discrete_lyapunov(Ad, Bd @ Bd.T)
    Q = scipy.linalg.solve_discrete_lyapunov(Ad.T, Cd.T @ Cd)
    return P, Q, np.sort(np.sqrt(np.abs(np.linalg.eigvals(P @ Q))))[::-1]


@pytest.mark.parametrize("dt", DT)
@pytest.mark.parametrize("n, m, p", [(3, 1, 1), (12, 2, 3)])
def test_gramians_and_hankel_values_preserved(n, m, p, dt):
    A, B, C, D = continuous(n, m, p, seed=n)
    Ad, Bd, Cd, _ = tustin(A, B, C, D, dt)
    Pd, Qd, hsv_d = discrete_hankel_values(Ad, Bd, Cd)
    P = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    np.testing.assert_allclose(Pd, P, rtol=0, atol=1e-10 * np.abs(P).max())
    hsv_c = hankel_singular_values(A, B, C)
    np.testing.assert_allclose(hsv_c, hsv_d, rtol=0, atol=1e-10 * hsv_c[0])
    assert_values_match(hsv_c, hsv_d, rtol=1e-10, floor=1e-2)


@pytest.mark.parametrize("dt", DT)
def test_round_trip(dt):
    A, B, C, D = continuous(9, 2, 2, seed=1)
    back = inverse_tustin(*tustin(A, B, C, D, dt), dt)
    for M, M_back in zip((A, B, C, D), back, strict=True):
        np.testing.assert_allclose(M_back, M, rtol=0, atol=1e-10 * np.abs(M).max())
    Ad, Bd, Cd, Dd = tustin(A, B, C, D, dt)
    again = tustin(*inverse_tustin(Ad, Bd, Cd, Dd, dt), dt)
    for M, M_again in zip((Ad, Bd, Cd, Dd), again, strict=True):
        np.testing.assert_allclose(M_again, M, rtol=0, atol=1e-10 * np.abs(M).max())


def test_transfer_function_and_scipy_bilinear():
    dt = 0.1
    A, B, C, D = continuous(7, 2, 3, seed=2)
    Ad, Bd, Cd, Dd = tustin(A, B, C, D, dt)
    z = np.exp(1j * np.array([0.01, 0.5, 2.0, 3.0]))
    s = (2 / dt) * (z - 1) / (z + 1)  # purely imaginary: s = i w
    Gd = Cd @ np.linalg.solve(z[:, None, None] * np.eye(7) - Ad, np.broadcast_to(Bd, (4, 7, 2)))
    np.testing.assert_allclose(Gd + Dd, freqresp(A, B, C, s.imag) + D, rtol=1e-10)
    Ad_s, Bd_s, Cd_s, Dd_s, _ = scipy.signal.cont2discrete((A, B, C, D), dt, method="bilinear")
    np.testing.assert_allclose(Ad, Ad_s, atol=1e-12)
    np.testing.assert_allclose(Dd, Dd_s, atol=1e-12)
    # SciPy's form puts the whole dt on B; ours splits it evenly (state scaled by sqrt(dt))
    np.testing.assert_allclose(np.sqrt(dt) * Bd, Bd_s, atol=1e-12)
    np.testing.assert_allclose(Cd / np.sqrt(dt), Cd_s, atol=1e-12)


A3, B3, C3, D3 = continuous(3, 1, 2, seed=3)


@pytest.mark.parametrize(
    "args, message",
    [
        ((A3, B3, C3, D3[:, :0]), r"D must have shape \(2, 1\), got \(2, 0\)"),
        ((A3, B3[:2], C3, D3), r"B must have shape \(3, m\)"),
        ((A3, B3, C3, D3, 0.0), "dt must be a finite number > 0, got 0.0"),
        ((A3, B3, C3, D3, np.nan), "dt must be a finite number > 0"),
        ((A3, B3, C3, D3, "x"), "dt must be a real number"),
        ((np.diag([20.0, -1.0, -2.0]), B3, C3, D3, 0.1), "A has an eigenvalue at 2/dt = 20"),
    ],
)
def test_tustin_bad_inputs(args, message):
    args = args if len(args) == 5 else args + (0.1,)
    with pytest.raises(ValueError, match=message):
        tustin(*args)


def test_inverse_tustin_rejects_eigenvalue_minus_one():
    with pytest.raises(ValueError, match="Ad has an eigenvalue at -1"):
        inverse_tustin(np.diag([-1.0, 0.5]), np.ones((2, 1)), np.ones((1, 2)), np.eye(1), 0.1)
