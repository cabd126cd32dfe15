"""The large-scale study: reduce-then-solve on the mesh-consistent Burgers model up to n = 1e6.

python experiments/large_scale.py system.n=10000                    # one mesh size
python experiments/large_scale.py -m experiment=large_scale_n hydra.sweep.dir=results/large_scale
python experiments/large_scale_report.py results/large_scale         # table, fits, figures

What it computes and writes: ``torch_ilqr.experiment.large_scale``.
"""

import hydra

from torch_ilqr.experiment.app import run_job
from torch_ilqr.experiment.large_scale import run


@hydra.main(version_base="1.3", config_path="../conf", config_name="large_scale")
def main(cfg) -> None:
    run_job(cfg, run)


if __name__ == "__main__":
    main()
