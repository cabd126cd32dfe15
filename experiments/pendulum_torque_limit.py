"""The pendulum swing-up under a torque limit (a pump-up).

python experiments/pendulum_torque_limit.py
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.saturation import run_pendulum


@hydra.main(version_base="1.3", config_path="../conf", config_name="pendulum_torque_limit")
def main(cfg) -> None:
    run_job(cfg, run_pendulum)


if __name__ == "__main__":
    main()
