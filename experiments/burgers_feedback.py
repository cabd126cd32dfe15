"""Beyond the thesis: what a control engineer would deploy on the full Burgers model.

python experiments/burgers_feedback.py

What it computes and writes: ``torch_ilqr.experiment.feedback``.
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.feedback import run


@hydra.main(version_base="1.3", config_path="../conf", config_name="burgers_feedback")
def main(cfg) -> None:
    run_job(cfg, run)


if __name__ == "__main__":
    main()
