"""The scaling report: tables, power-law fits, break-even and largest n across scaling sweeps.

python experiments/scaling_report.py multirun/scaling/<n sweep> [<N sweep> <B sweep> ...] \
    [--out DIR] [--n-ref 101] [--N-ref 500] [--limit 600]

(see ``torch_ilqr.experiment.scaling.report``)
"""

import sys

from torch_ilqr.experiment.scaling.report import main

if __name__ == "__main__":
    sys.exit(main())
