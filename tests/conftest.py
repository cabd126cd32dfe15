import math

import pytest
import torch

import torch_ilqr as ti

# A device-parametrized test takes `DEVICES`: its CUDA case carries the `gpu` marker (run them
# alone with `pytest -m gpu`) and is reported as skipped, with the reason, where CUDA is absent.
CUDA = pytest.param("cuda", marks=[pytest.mark.gpu, pytest.mark.skipif(
    not torch.cuda.is_available(), reason="CUDA not available")])
DEVICES = ["cpu", CUDA]


@pytest.fixture(autouse=True)
def _float64_default():
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


def linear_dynamics(A: torch.Tensor, B: torch.Tensor) -> ti.DiscreteDynamics:
    """x_{k+1} = A x + B u as a DiscreteDynamics (Jacobians by autograd)."""
    return ti.DiscreteDynamics(lambda x, u: x @ A.mT + u @ B.mT,
                               state_dim=A.shape[0], control_dim=B.shape[1])


def random_controllable(n: int, m: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    while True:
        A = torch.randn(n, n, generator=g) / math.sqrt(n)
        B = torch.randn(n, m, generator=g)
        ctrb = torch.cat([torch.linalg.matrix_power(A, i) @ B for i in range(n)], dim=1)
        if torch.linalg.matrix_rank(ctrb) == n:
            return A, B


def pendulum_problem(method: str = "euler", N: int = 100, dt: float = 0.01, r: float = 1e-5):
    """Sec. 4.1: T = N dt = 1, from hanging down (π, 0) to upright (0, 0), eq. (4.3)."""
    dyn = ti.discretize(ti.systems.InvertedPendulum(), dt, method)
    cost = ti.QuadraticCost(torch.zeros(2, 2), 0.5 * r * dt * torch.eye(1), 0.5 * torch.eye(2))
    return dyn, cost, torch.tensor([math.pi, 0.0]), torch.zeros(N, 1)


@pytest.fixture(autouse=True, scope="session")
def _fom_cache_in_a_temporary_dir(tmp_path_factory):
    """The apps' FOM-baseline cache (closed_loop.fom_cache_dir) outside the user's home."""
    import os

    old = os.environ.get("TORCH_ILQR_CACHE")
    os.environ["TORCH_ILQR_CACHE"] = str(tmp_path_factory.mktemp("fom_cache"))
    yield
    if old is None:
        os.environ.pop("TORCH_ILQR_CACHE")
    else:
        os.environ["TORCH_ILQR_CACHE"] = old
