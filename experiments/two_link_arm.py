"""Fig. 4.2: iLQR moves the two-link arm to its target.  python experiments/two_link_arm.py"""

from _common import main
from _lowdim import run_low_dimensional


def run(cfg, out_dir):
    return run_low_dimensional(cfg, out_dir, "fig4_2_two_link_arm",
                               "Two-link arm: shoulder angle x1 and torque u1 (Fig. 4.2)")


if __name__ == "__main__":
    main("two_link_arm", run)
