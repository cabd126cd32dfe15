"""The scaling report: tables, power-law fits, break-even and largest n across scaling sweeps.

python experiments/scaling_report.py multirun/scaling/<n sweep> [<N sweep> <B sweep> ...] \
    [--out DIR] [--n-ref 101] [--N-ref 500] [--limit 600]

Reads every results.json below the given dirs that has a "point" (jobs of
experiments/scaling.py), takes medians over jobs of the same point (e.g. seed=0,1,2), and
writes into --out (default: the first dir):

    scaling.md          tables (n, N and B axes), exponents, break-even n, largest n, profile
    scaling_fits.json   the same numbers, machine-readable
    scaling_n.png       log-log: FOM iLQR, BT / LQG-BT set-up and ROM iLQR against n; memory
    scaling_N.png, scaling_batch.png
    tb/                 those figures and every series as scalars (step = n, N or B)

Axes: the n axis is every point with N = --N-ref and B = 1, the N axis n = --n-ref and B = 1,
the B axis n = --n-ref and N = --N-ref.  Fits are least squares of log t on log x; a time that
did not run to convergence (stopped at the limit) is shown as a lower bound and never fitted.
"""


from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

# the report's parts by role; their names stay importable from here
from torch_ilqr.experiment.scaling.figures import FITTED, PLOTTED, STYLE, plot_axis  # noqa: F401
from torch_ilqr.experiment.scaling.markdown import (  # noqa: F401
    THESIS,
    _pair,
    _stopped,
    break_even_lines,
    cell,
    cost_table,
    fit_table,
    largest_lines,
    profile_lines,
    report,
    time_table,
)
from torch_ilqr.experiment.scaling.points import (  # noqa: F401
    AT_CONVERGENCE,
    CLOCKS,
    LABELS,
    NUMERIC,
    aggregate,
    axis,
    read_points,
)
from torch_ilqr.experiment.scaling.verdicts import (  # noqa: F401
    CLAIMS,
    MEMORY,
    SERIES,
    Series,
    _asymptotic,
    break_even,
    fits_for,
    fitted_n_at_limit,
    largest_n,
    series,
    value,
)


def write(rows, out: Path, n_ref: int, N_ref: int, limit: float, clock: str = "cpu",
          tensorboard: bool = True):
    """scaling.md, scaling_fits.json, the figures (PNG and TensorBoard) into ``out``."""
    if clock not in CLOCKS:
        raise ValueError(f"clock must be one of {sorted(CLOCKS)}, got {clock!r}")
    out.mkdir(parents=True, exist_ok=True)
    md, numbers = report(rows, n_ref, N_ref, limit)
    writer = None
    if tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=str(out / "tb"))
    import matplotlib.pyplot as plt

    figures = {}
    for var, name, title, slope in (
            ("n", "scaling_n", f"time against n (N = {N_ref})", 2.4),
            ("N", "scaling_N", f"time against N (n = {n_ref})", 1.0),
            ("B", "scaling_batch", f"time against B (n = {n_ref}, N = {N_ref})", None)):
        pts = axis(rows, var, n_ref, N_ref)
        if len({r[var] for r in pts}) < 2:
            continue
        fig = plot_axis(pts, var, f"{title}, {clock} time", clock, slope)
        fig.savefig(out / f"{name}.png", dpi=120)
        figures[name] = str(out / f"{name}.png")
        if writer is not None:
            writer.add_figure(f"figures/{name}", fig, close=False)
            for s in (*SERIES, *MEMORY):
                for c in CLOCKS if s in SERIES else ("",):
                    tag = f"{name}/{s}" + ("" if c in ("", "wall") else f"_{c}")
                    for xv, tv in zip(*series(pts, var, s, c or "wall"), strict=True):
                        writer.add_scalar(tag, tv, int(xv))
        plt.close(fig)
    if writer is not None:
        writer.close()
    (out / "scaling.md").write_text(md)
    numbers["figures"] = figures
    (out / "scaling_fits.json").write_text(json.dumps(numbers, indent=1, default=_json))
    return md, numbers


def _json(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, tuple):
        return list(v)
    raise TypeError(f"not JSON serializable: {type(v).__name__}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dirs", type=Path, nargs="+")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--n-ref", type=int, default=101)
    parser.add_argument("--N-ref", type=int, default=500)
    parser.add_argument("--limit", type=float, default=600.0,
                        help="time budget of a path for the 'largest n' verdict [s]")
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="cpu",
                        help="the time the figures show (tables and fits give both)")
    parser.add_argument("--no-tensorboard", action="store_true")
    args = parser.parse_args(argv)
    rows = read_points(args.dirs)
    if not rows:
        print(f"no scaling results.json under {[str(d) for d in args.dirs]}", file=sys.stderr)
        return 1
    md, _ = write(rows, args.out or args.dirs[0], args.n_ref, args.N_ref, args.limit,
                  args.clock, not args.no_tensorboard)
    print(md)
    return 0
