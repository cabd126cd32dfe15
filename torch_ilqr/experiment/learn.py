"""Learning a model and a cost from optimal trajectories by gradient descent through iLQR
(imitation learning in the style of Amos et al. 2018, with torch_ilqr's implicit gradients).

Data: the ROM-optimal trajectories of ``learn.members`` initial states, x0_b = (1 + spread ξ_b)
x0 with ξ_b ~ U[-1, 1], on the Burgers ROM of order ``learn.order`` at the true viscosity ν*
(``system.viscosity``) and control weight ρ* (``system.input_weight``, R = ρ* I).  The ROM at
viscosity ν is the Petrov–Galerkin projection of the FOM with the fixed BT basis (V, W) of the
model at the initial guess: A_r(ν) = ν Wᵀ(−M⁻¹K)V, G_r, B_r fixed; Q_r = VᵀQV.  The learner
starts from ν0 = init_viscosity_factor · ν*, ρ0 = init_input_weight_factor · ρ* and minimizes
    L(ν, ρ) = mean_b ‖U_b(ν, ρ) − U_b*‖² / mean ‖U*‖² + ‖X_b(ν, ρ) − X_b*‖² / mean ‖X*‖²
with L-BFGS (or Adam) on (log ν, log ρ); the loss logged at step k is the one at the
parameters before that step; U_b(ν, ρ) is an iLQR solve, its gradient the implicit one.
"""

from __future__ import annotations

import math

import torch
from omegaconf import DictConfig

import torch_ilqr as ti
from torch_ilqr.experiment.app import setup
from torch_ilqr.experiment.builders import build_problem, log
from torch_ilqr.experiment.outputs import Outputs


class ViscosityROM:
    """The Burgers ROM as a function of the viscosity: A_r(ν) = ν Â, G_r, B_r; Q_r, Q_f,r."""

    def __init__(self, problem, order: int, nominal_viscosity: float):
        fom = problem.system
        nominal = ti.problems.burgers(n=fom.state_dim, m=fom.control_dim,
                                      viscosity=nominal_viscosity, input_matrix=fom.input_matrix,
                                      dt=problem.dt, horizon=problem.horizon, sparse=False,
                                      dtype=fom.A.dtype)
        proj = ti.problems.balance(nominal, "bt", order=order)
        V = torch.as_tensor(proj.V, dtype=fom.A.dtype)
        W = torch.as_tensor(proj.W, dtype=fom.A.dtype)
        self.A_unit = W.mT @ (fom.A / fom.viscosity) @ V
        self.G = fom.G.project(V, W)
        self.B = W.mT @ fom.B
        self.Q = V.mT @ problem.cost.Q @ V
        self.Qf = V.mT @ problem.cost.Qf @ V
        self.x0 = problem.x0 @ W
        self.method, self.dt = problem.dynamics.method, problem.dt
        self.system = ti.systems.QuadraticSystem(self.A_unit, self.G, self.B)

    def solver(self, viscosity: torch.Tensor, input_weight: torch.Tensor, **options) -> ti.ILQR:
        """An ILQR on the ROM at (ν, ρ); both may carry gradients."""
        self.system.A = viscosity * self.A_unit  # a buffer that may require grad
        R = input_weight * torch.eye(self.B.shape[1], dtype=self.B.dtype)
        cost = ti.QuadraticCost(self.Q, R, self.Qf)
        return ti.ILQR(ti.discretize(self.system, self.dt, self.method), cost, **options)


def initial_states(x0: torch.Tensor, members: int, spread: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    xi = 2.0 * torch.rand(members, 1, generator=g, dtype=x0.dtype) - 1.0
    xi[0] = 0.0
    return (1.0 + spread * xi) * x0


def run(cfg: DictConfig, out_dir) -> dict:
    dtype = setup(cfg)
    c = cfg.learn
    problem = build_problem(cfg.system, dtype)
    nu_true, rho_true = float(cfg.system.viscosity), float(cfg.system.input_weight)
    nu0, rho0 = c.init_viscosity_factor * nu_true, c.init_input_weight_factor * rho_true
    rom = ViscosityROM(problem, c.order, nu0)
    options = dict(tol=c.tol, line_search=True, max_iter=c.max_iter)
    x0 = initial_states(rom.x0, c.members, c.spread, cfg.seed)
    U_zero = x0.new_zeros(c.members, problem.horizon, problem.system.control_dim)
    with torch.no_grad():
        data = rom.solver(torch.tensor(nu_true), torch.tensor(rho_true), **options).solve(
            x0, U_zero)
    if not bool(data.ok().all()):
        raise RuntimeError(f"the data solves did not converge: {data.summary()}")
    X_obs, U_obs = data.X, data.U
    su, sx = float(U_obs.pow(2).sum(-1).mean()), float(X_obs.pow(2).sum(-1).mean())
    theta = torch.tensor([math.log(nu0), math.log(rho0)], requires_grad=True)
    if c.optimizer == "lbfgs":
        opt = torch.optim.LBFGS([theta], lr=1.0, max_iter=1, history_size=10,
                                line_search_fn="strong_wolfe")
    elif c.optimizer == "adam":
        opt = torch.optim.Adam([theta], lr=c.lr)
    else:
        raise ValueError(f"learn.optimizer must be 'lbfgs' or 'adam', got {c.optimizer!r}")
    out = Outputs(cfg, out_dir)
    history = {"loss": [], "viscosity_error": [], "input_weight_error": []}
    warm = {"U": U_zero, "summary": ""}

    def closure():
        nu, rho = theta.exp().unbind()
        res = rom.solver(nu, rho, **options).solve(x0, warm["U"])
        loss = ((res.U - U_obs).pow(2).sum(-1).mean() / su
                + (res.X - X_obs).pow(2).sum(-1).mean() / sx)
        opt.zero_grad()
        loss.backward()
        warm["U"], warm["summary"] = res.U.detach(), res.summary()
        return loss

    for step in range(c.steps):
        loss = float(opt.step(closure).detach())
        nu, rho = (float(v) for v in theta.detach().exp())
        e_nu, e_rho = abs(nu / nu_true - 1.0), abs(rho / rho_true - 1.0)
        for k, v in (("loss", loss), ("viscosity_error", e_nu),
                     ("input_weight_error", e_rho)):
            history[k].append(v)
            out.scalar(f"learn/{k}", v, step)
        if step % max(1, c.steps // 10) == 0 or step == c.steps - 1:
            log.info("step %d: loss %.3e, |nu/nu*-1| %.2e, |rho/rho*-1| %.2e, %s", step,
                     loss, e_nu, e_rho, warm["summary"])
    nu, rho = (float(v) for v in theta.detach().exp())
    results = {
        "true": {"viscosity": nu_true, "input_weight": rho_true},
        "initial": {"viscosity": nu0, "input_weight": rho0},
        "learned": {"viscosity": nu, "input_weight": rho},
        "relative_error": {"viscosity": abs(nu / nu_true - 1.0),
                           "input_weight": abs(rho / rho_true - 1.0)},
        "final_loss": history["loss"][-1], "history": history,
        "members": c.members, "order": c.order, "horizon": problem.horizon,
    }
    out.figure(_figure(history), "learning_curve")
    out.finish(results, {"final_loss": history["loss"][-1],
                         "viscosity_error": results["relative_error"]["viscosity"],
                         "input_weight_error": results["relative_error"]["input_weight"]})
    return results


def _figure(history: dict):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    axes[0].semilogy(history["loss"])
    axes[0].set(xlabel="gradient step", ylabel="imitation loss", title="loss")
    axes[1].semilogy(history["viscosity_error"], label="|ν/ν* − 1|")
    axes[1].semilogy(history["input_weight_error"], label="|ρ/ρ* − 1|")
    axes[1].set(xlabel="gradient step", title="parameter error")
    axes[1].legend()
    fig.tight_layout()
    return fig
