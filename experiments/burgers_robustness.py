"""Beyond the thesis: robustness of the r = 5 ROM controllers on the full Burgers model.

python experiments/burgers_robustness.py

What it computes and writes: ``torch_ilqr.experiment.robustness``.
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.robustness import run


@hydra.main(version_base="1.3", config_path="../conf", config_name="burgers_robustness")
def main(cfg) -> None:
    run_job(cfg, run)


if __name__ == "__main__":
    main()
