"""The 2-D finite-element pipeline (docs/pde2d.md): FOM, BT / LQG-BT ROMs of every order of
rom.orders, iLQR on them as one batch, open loop and ROM-gain feedback on the full model.

python experiments/pde2d.py system=burgers2d system.n_side=52
python experiments/pde2d.py system=fisher2d system.n_side=52

What it computes and writes: ``torch_ilqr.experiment.pde2d``.
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.pde2d import run


@hydra.main(version_base="1.3", config_path="../conf", config_name="pde2d")
def main(cfg) -> None:
    run_job(cfg, run)


if __name__ == "__main__":
    main()
