"""The compiled (numba) LQ recursion and linear recursion (``torch_ilqr.lq.compiled``) against
the scans they stand in for, and the time-parallel solver with either."""

import pytest
import torch

import torch_ilqr as ti
from tests.beyond_helpers import one_thread, tiny_burgers  # noqa: F401 (one_thread: autouse)
from tests.conftest import pendulum_problem
from torch_ilqr.lq import compiled as compiled_lq
from torch_ilqr.lq.parallel import solve_lq
from torch_ilqr.lq.parallel_box import control_gradient, restrict, solve_bounded_lq
from torch_ilqr.solvers.time_parallel import TimeParallel

pytestmark = pytest.mark.skipif(not compiled_lq.available(), reason="numba is not installed")
FIELDS = ("S", "s", "G", "dX", "dU", "model")


def _problem(Bn, N, n, m, weights, seed=0, dtype=torch.float64):
    """A random LTV LQ problem; ``weights`` picks Q/Qf/R shapes: shared, per member, per step."""
    g = torch.Generator().manual_seed(seed)

    def rnd(*shape):
        return torch.randn(*shape, generator=g, dtype=dtype)

    Lq, Lr = rnd(n, n), rnd(m, m)
    Q = Lq @ Lq.T / n + 0.1 * torch.eye(n, dtype=dtype)
    R = Lr @ Lr.T / m + torch.eye(m, dtype=dtype)
    Qf = 2.0 * Q
    if weights in ("member", "step"):
        Q, Qf = Q.expand(Bn, n, n) * (1 + torch.arange(Bn, dtype=dtype))[:, None, None], Qf
        R = R.expand(Bn, m, m) * (1 + torch.arange(Bn, dtype=dtype))[:, None, None]
    if weights == "step":
        R = R.unsqueeze(1) * (1 + torch.rand(Bn, N, 1, 1, generator=g, dtype=dtype))
    return dict(A=rnd(Bn, N, n, n) / 2, Bu=rnd(Bn, N, n, m), d=rnd(Bn, N, n), Q=Q, R=R, Qf=Qf,
                q=rnd(Bn, N, n), r=rnd(Bn, N, m), qN=rnd(Bn, n))


@pytest.mark.parametrize("weights", ["shared", "member", "step"])
@pytest.mark.parametrize("Bn,N,n,m", [(1, 1, 1, 1), (3, 40, 4, 2), (2, 100, 2, 1),
                                      (4, 17, 6, 3), (2, 9, 16, 5)])
def test_compiled_lq_equals_the_scan(Bn, N, n, m, weights):
    p = _problem(Bn, N, n, m, weights, seed=N + n)
    scan, comp = solve_lq(**p, method="scan"), solve_lq(**p, method="compiled")
    for f in FIELDS:
        want = getattr(scan, f)
        torch.testing.assert_close(getattr(comp, f), want, rtol=1e-10,
                                   atol=1e-11 * float(want.abs().max()))
    assert comp.ok.all() and scan.ok.all()
    S = comp.S
    assert torch.equal(S, S.mT)  # symmetric by construction


@pytest.mark.parametrize("method", ["scan", "compiled"])
def test_step_model_with_its_own_control_weight(method):
    """slope, curvature (with R_model, not the LQ's R) and the costates' size, by hand."""
    p = _problem(2, 12, 3, 2, "member", seed=7)
    Rm = 0.5 * p["R"]
    sol = solve_lq(**p, method=method, R_model=Rm)
    dX, dU, N = sol.dX, sol.dU, 12
    for b in range(2):
        slope = sum(p["q"][b, k] @ dX[b, k] + p["r"][b, k] @ dU[b, k] for k in range(N))
        slope = slope + p["qN"][b] @ dX[b, N]
        curv = sum(dX[b, k] @ p["Q"][b] @ dX[b, k] + dU[b, k] @ Rm[b] @ dU[b, k]
                   for k in range(N)) + dX[b, N] @ p["Qf"] @ dX[b, N]
        lam = max(float((sol.s[b, k] + sol.S[b, k] @ dX[b, k]).abs().max())
                  for k in range(1, N + 1))
        torch.testing.assert_close(sol.model[b], torch.stack([slope, curv, torch.tensor(lam)]),
                                   rtol=1e-11, atol=1e-12)


def test_compiled_lq_float32_and_auto_choice():
    p = _problem(2, 30, 3, 2, "shared", dtype=torch.float32)
    comp, scan = solve_lq(**p, method="compiled"), solve_lq(**p, method="scan")
    assert comp.G.dtype == torch.float32
    torch.testing.assert_close(comp.dU, scan.dU, rtol=2e-4, atol=2e-4 * float(scan.dU.abs().max()))
    assert compiled_lq.applies(*p.values())
    assert not compiled_lq.applies(*p.values(), torch.zeros(2, dtype=torch.complex64))
    p["q"].requires_grad_(True)  # autograd through the scans: "auto" must not compile
    assert not compiled_lq.applies(*p.values())
    with pytest.raises(ValueError, match="do not require grad"):
        solve_lq(**p, method="compiled")
    assert solve_lq(**p).dU.requires_grad


def test_compiled_lq_bounded_restriction_and_costates():
    """The active-set step's data (zeroed B columns, per-step R) and ν's reverse recursion."""
    p = _problem(3, 25, 3, 2, "member", seed=5)
    free = torch.rand(3, 25, 2, generator=torch.Generator().manual_seed(1)) > 0.3
    Bf, Rf, rf = restrict(p["Bu"], p["R"], p["r"], free)
    q = dict(p, Bu=Bf, R=Rf, r=rf)
    comp, scan = solve_lq(**q, method="compiled"), solve_lq(**q, method="scan")
    torch.testing.assert_close(comp.G, scan.G, rtol=1e-10, atol=1e-11 * float(scan.G.abs().max()))
    assert float(comp.dU[~free].abs().max()) == 0.0
    args = (p["A"], p["Bu"], p["q"], p["r"], p["qN"])
    torch.testing.assert_close(control_gradient(*args, method="compiled"),
                               control_gradient(*args, method="scan"), rtol=1e-11, atol=1e-11)
    U = torch.zeros(3, 25, 2)
    lo, hi = torch.full_like(U, -0.05), torch.full_like(U, 0.05)
    both = [solve_bounded_lq(*(p[k] for k in ("A", "Bu", "d", "Q", "R", "Qf", "q", "r", "qN")),
                             U, lo, hi, method=mth) for mth in ("compiled", "scan")]
    assert torch.equal(both[0][1], both[1][1])  # the same active set
    torch.testing.assert_close(both[0][0].dU, both[1][0].dU, rtol=1e-10, atol=1e-12)


def test_compiled_lq_reports_a_not_positive_definite_member():
    p = _problem(3, 10, 2, 1, "member")
    R = p["R"].clone()
    R[1] = -5.0  # Q_uu = R + BᵀSB indefinite for member 1 only
    sol = solve_lq(**dict(p, R=R), method="compiled")
    assert sol.ok.tolist() == [True, False, True]
    assert float(sol.G[1].abs().max()) == 0.0 and torch.isfinite(sol.G).all()
    R[1] = float("nan")
    sol = solve_lq(**dict(p, R=R), method="compiled")
    assert sol.ok.tolist() == [True, False, True] and torch.isnan(sol.G[1]).all()


def test_compiled_methods_reject_bad_names():
    p = _problem(1, 3, 2, 1, "shared")
    with pytest.raises(ValueError, match="method must be one of"):
        solve_lq(**p, method="riccati")
    with pytest.raises(ValueError, match="lq_method must be one of"):
        TimeParallel(lq_method="fast")
    with pytest.raises(ValueError, match="method must be one of"):
        ti.affine_scan(p["A"], p["d"], p["qN"], method="loop")


@pytest.mark.parametrize("bounded", [False, True])
def test_time_parallel_solves_agree_with_compiled_and_scanned_lq(bounded):
    """Same iterates to rounding: equal iterations and statuses, costs to 1e-11."""
    dyn, cost, x0, U0 = pendulum_problem()
    x0 = x0 + 0.01 * torch.randn(8, 2, generator=torch.Generator().manual_seed(3))
    U0 = U0.expand(8, -1, -1)
    box = dict(u_lower=-15.0, u_upper=15.0) if bounded else {}
    res = {m: ti.ILQR(dyn, cost, tol=1e-10, line_search=True, **box,
                      time_parallel=TimeParallel(lq_method=m)).solve(x0, U0)
           for m in ("scan", "compiled")}
    a, b = res["scan"], res["compiled"]
    assert torch.equal(a.status, b.status) and torch.equal(a.iterations, b.iterations)
    assert bool(a.converged.all())
    torch.testing.assert_close(b.cost, a.cost, rtol=1e-11, atol=0)
    seq = ti.ILQR(dyn, cost, tol=1e-10, line_search=True, **box).solve(x0, U0)
    torch.testing.assert_close(b.cost, seq.cost, rtol=1e-8, atol=0)


def test_time_parallel_rom_with_compiled_lq():
    _, rom = tiny_burgers()
    seq = ti.ILQR(rom.dynamics, rom.cost, tol=1e-10, line_search=True).solve(
        rom.x0, rom.zero_controls())
    par = ti.ILQR(rom.dynamics, rom.cost, tol=1e-10, line_search=True,
                  time_parallel=TimeParallel(lq_method="compiled")).solve(
        rom.x0, rom.zero_controls())
    assert bool(par.converged.all())
    torch.testing.assert_close(par.cost, seq.cost, rtol=1e-8, atol=0)
