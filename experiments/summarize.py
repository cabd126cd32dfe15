"""Turn a Hydra multirun into a CSV, a markdown table and a plot.

python experiments/summarize.py multirun/burgers_closed_loop/2026-12-14_12-00-00 \
    [--x rom.order] [--group rom.method] [--y "{rom.method}.fom_cost"]

(see ``torch_ilqr.experiment.summarize``)
"""

import sys

from torch_ilqr.experiment.summarize import main

if __name__ == "__main__":
    sys.exit(main())
