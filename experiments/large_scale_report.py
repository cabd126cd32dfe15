"""The large-scale report: the n-sweep table, power-law fits, figures, mesh convergence.

python experiments/large_scale_report.py results/large_scale [DIR ...] [--out DIR]

(see ``torch_ilqr.experiment.large_scale_report``)
"""

import sys

from torch_ilqr.experiment.large_scale_report import main

if __name__ == "__main__":
    sys.exit(main())
