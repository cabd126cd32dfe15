"""The main job: every Burgers result of Sec. 4.3 in one run, plus the reproduction table.

python experiments/burgers.py     # outputs/burgers/<date>/: results.json, reproduction.md,
                                   # fig4_3a ... fig4_9 PNGs, tb/ (TensorBoard)
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.burgers import run_main


@hydra.main(version_base="1.3", config_path="../conf", config_name="burgers")
def main(cfg) -> None:
    run_job(cfg, run_main)


if __name__ == "__main__":
    main()
