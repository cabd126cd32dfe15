"""Fig. 4.2: iLQR moves the two-link arm to its target.

python experiments/two_link_arm.py
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.lowdim import run_two_link_arm


@hydra.main(version_base="1.3", config_path="../conf", config_name="two_link_arm")
def main(cfg) -> None:
    run_job(cfg, run_two_link_arm)


if __name__ == "__main__":
    main()
