"""Fig. 4.1: iLQR swings the inverted pendulum up.  python experiments/pendulum.py"""

from _common import main
from _lowdim import run_low_dimensional


def run(cfg, out_dir):
    return run_low_dimensional(cfg, out_dir, "fig4_1_pendulum",
                               "Inverted pendulum: angle x1 and torque u (Fig. 4.1)")


if __name__ == "__main__":
    main("pendulum", run)
