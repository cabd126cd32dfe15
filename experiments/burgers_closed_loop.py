"""Figs. 4.7-4.9 and the cost table: iLQR on the r = 5 ROMs, controls applied to the FOM,
and iLQR on the FOM itself as the baseline.

python experiments/burgers_closed_loop.py      # results.json keys "bt", "lqgbt", "fom_ilqr"
python experiments/burgers_closed_loop.py -m rom.method=bt,lqgbt rom.order=1,3,5 seed=0,1
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.burgers import run_closed_loop


@hydra.main(version_base="1.3", config_path="../conf", config_name="burgers_closed_loop")
def main(cfg) -> None:
    run_job(cfg, run_closed_loop)


if __name__ == "__main__":
    main()
