"""Figs. 4.4-4.6: open-loop FOM vs BT / LQG-BT ROMs of orders 1, 3, ..., 25 (one batch).

python experiments/burgers_open_loop.py        # results.json key "errors"
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.burgers import run_open_loop


@hydra.main(version_base="1.3", config_path="../conf", config_name="burgers_open_loop")
def main(cfg) -> None:
    run_job(cfg, run_open_loop)


if __name__ == "__main__":
    main()
