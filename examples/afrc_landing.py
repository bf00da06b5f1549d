"""The VAL paper's AFRC landing experiment (also: ``vgnav afrc-landing --out DIR``).

    python examples/afrc_landing.py --out afrc-out [--night] [--resolution 2048x1080] [--seed 2]

Simulates the approach with the forward camera, runs the paper's VAL EKF and vgnav's
estimators (landmark poses + IMU + barometer in the factor graph), prints the paper-shaped
tables and writes PNG plots and a Rerun recording. See docs/vision-landing.md.
"""

import sys

from vgnav.cli.main import main

if __name__ == "__main__":
    sys.exit(main(["afrc-landing"] + sys.argv[1:]))
