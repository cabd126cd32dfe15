"""The Burgers ROM controller with saturated actuators, swept over u_max.

python experiments/burgers_saturation.py
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.saturation import run_burgers


@hydra.main(version_base="1.3", config_path="../conf", config_name="burgers_saturation")
def main(cfg) -> None:
    run_job(cfg, run_burgers)


if __name__ == "__main__":
    main()
