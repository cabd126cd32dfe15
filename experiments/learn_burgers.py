"""Differentiable iLQR: learn the Burgers viscosity and the control weight from ROM-optimal
trajectories by gradient descent through the solver (implicit gradients).

python experiments/learn_burgers.py                # results.json, learning_curve.png, tb/
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.learn import run


@hydra.main(version_base="1.3", config_path="../conf", config_name="learn_burgers")
def main(cfg) -> None:
    run_job(cfg, run)


if __name__ == "__main__":
    main()
