"""Zero-padded ROM families: one batched solve equals separate solves (1e-10)."""

import pytest
import torch

import torch_ilqr as ti


class _Basis:
    def __init__(self, V, W):
        self.V, self.W = V, W


def random_quadratic_system(n=6, m=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    A = -torch.eye(n) + 0.3 * torch.randn(n, n, generator=g)
    G = 0.2 * torch.randn(n, n, n, generator=g)
    return ti.systems.QuadraticSystem(A, G, torch.randn(n, m, generator=g))


def roms(system, orders, seed=1):
    g = torch.Generator().manual_seed(seed)
    Qm, _ = torch.linalg.qr(torch.randn(system.state_dim, system.state_dim, generator=g))
    return [system.project(_Basis(Qm[:, :r], Qm[:, :r])) for r in orders]


def test_stacked_forward_and_jacobians_equal_members():
    fom = random_quadratic_system()
    members = roms(fom, (1, 3, 4))
    stacked = ti.systems.StackedQuadraticSystem(members)
    g = torch.Generator().manual_seed(2)
    x = torch.zeros(3, 7, 4)
    for k, r in enumerate((1, 3, 4)):
        x[k, :, :r] = torch.randn(7, r, generator=g)
    u = torch.randn(3, 7, 2, generator=g)
    f = stacked(x, u)
    fx, fu = stacked.jacobians(x, u)
    for k, (rom, r) in enumerate(zip(members, (1, 3, 4), strict=True)):
        torch.testing.assert_close(f[k, :, :r], rom(x[k, :, :r], u[k]), rtol=1e-14, atol=1e-14)
        assert bool((f[k, :, r:] == 0).all())
        fxk, fuk = rom.jacobians(x[k, :, :r], u[k])
        torch.testing.assert_close(fx[k, :, :r, :r], fxk, rtol=1e-14, atol=1e-14)
        torch.testing.assert_close(fu[k, :, :r], fuk, rtol=1e-14, atol=1e-14)
        torch.testing.assert_close(stacked.lift(x)[k], rom.lift(x[k, :, :r]))
    sub = stacked.select(torch.tensor([2, 0]))
    torch.testing.assert_close(sub(x[[2, 0]], u[[2, 0]]), f[[2, 0]])


@pytest.mark.parametrize("line_search", [False, True])
def test_batched_rom_orders_equal_separate_solves(line_search):
    fom = random_quadratic_system()
    orders = (1, 2, 4, 5)
    members = roms(fom, orders)
    stacked = ti.systems.StackedQuadraticSystem(members)
    dt, N = 0.05, 30
    x0_full = torch.linspace(-0.5, 0.5, fom.state_dim)
    Qr = stacked.C.mT @ stacked.C  # per-member C_rᵀ C_r, zero on padded coordinates
    R = 0.1 * torch.eye(2)
    batch = ti.ILQR(ti.discretize(stacked, dt, "backward_euler"),
                    ti.QuadraticCost(Qr, R, Qr), tol=1e-10, line_search=line_search)
    res = batch.solve(stacked.restrict(x0_full), torch.zeros(N, 2))
    assert res.X.shape == (len(orders), N + 1, max(orders))
    for k, (rom, r) in enumerate(zip(members, orders, strict=True)):
        Q = rom.C.mT @ rom.C
        one = ti.ILQR(ti.discretize(rom, dt, "backward_euler"), ti.QuadraticCost(Q, R, Q),
                      tol=1e-10, line_search=line_search).solve(rom.restrict(x0_full),
                                                                torch.zeros(N, 2))
        torch.testing.assert_close(res.U[k], one.U, rtol=0, atol=1e-10)
        torch.testing.assert_close(res.cost[k], one.cost, rtol=1e-10, atol=0)
        assert int(res.iterations[k]) == int(one.iterations)
        assert bool((res.X[k, :, r:] == 0).all())
