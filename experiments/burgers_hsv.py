"""Fig. 4.3: normalized singular values of BT and LQG-BT for Burgers.

python experiments/burgers_hsv.py
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.burgers import run_hsv


@hydra.main(version_base="1.3", config_path="../conf", config_name="burgers_hsv")
def main(cfg) -> None:
    run_job(cfg, run_hsv)


if __name__ == "__main__":
    main()
