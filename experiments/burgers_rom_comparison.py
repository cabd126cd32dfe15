"""BT, LQG-BT, POD, QB-BT and operator inference ROMs of Burgers side by side.

python experiments/burgers_rom_comparison.py
python experiments/burgers_rom_comparison.py -m rom_comparison.methods='[bt],[pod]' seed=0,1

What it computes and writes: ``torch_ilqr.experiment.rom_comparison``.
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.rom_comparison import run


@hydra.main(version_base="1.3", config_path="../conf", config_name="burgers_rom_comparison")
def main(cfg) -> None:
    run_job(cfg, run)


if __name__ == "__main__":
    main()
