"""Fig. 4.1: iLQR swings the inverted pendulum up.

python experiments/pendulum.py
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.lowdim import run_pendulum


@hydra.main(version_base="1.3", config_path="../conf", config_name="pendulum")
def main(cfg) -> None:
    run_job(cfg, run_pendulum)


if __name__ == "__main__":
    main()
