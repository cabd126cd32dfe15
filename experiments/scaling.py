"""The scaling study: time and memory of iLQR on the FOM and of reduce-then-solve.

python experiments/scaling.py                          # one point: n = 101, N = 500 (1-2 min)
python experiments/scaling.py -m experiment=scaling_n  # an n sweep (presets: conf/experiment/)
python experiments/scaling_report.py multirun/scaling/<dir> [<dir> ...]  # fits, figures, table

What it computes and writes: ``torch_ilqr.experiment.scaling.app``.
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.scaling.app import run


@hydra.main(version_base="1.3", config_path="../conf", config_name="scaling")
def main(cfg) -> None:
    run_job(cfg, run)


if __name__ == "__main__":
    main()
