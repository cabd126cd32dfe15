"""Beyond the thesis: coarse-to-fine time grids (Sec. 2.4.2's suggestion), measured.

python experiments/coarse_to_fine.py      # results.json: toy, pendulum, burgers; c2f.md

What it computes and writes: ``torch_ilqr.experiment.coarse_to_fine``.
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.coarse_to_fine import run


@hydra.main(version_base="1.3", config_path="../conf", config_name="coarse_to_fine")
def main(cfg) -> None:
    run_job(cfg, run)


if __name__ == "__main__":
    main()
