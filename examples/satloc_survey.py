"""SatLoc-Fusion's survey experiment and ablation (also: ``vgnav satloc-survey --out DIR``).

    python examples/satloc_survey.py --out satloc-out [--seeds 1 2 3] [--duration 180] [--no-ablation]

Simulates survey flights with the nadir camera (the satellite map a different-season
rendition of the ground), GNSS-denied after 20 s; runs vgnav's fixed-lag smoother and the
paper's SatLoc KF with the three SatLoc layers for the full pipeline and each ablation row;
prints a table shaped like the paper's Table 5 and writes tables.txt, metrics.json, PNG plots
and satloc_survey.rrd (open it with ``rerun satloc-out/satloc_survey.rrd``).
"""

import argparse
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: threads cost more than they save

from vgnav.cli.cmd_satloc_survey import add_options, run  # noqa: E402
from vgnav.errors import VgnavError  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_options(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except VgnavError as exc:
        print(f"satloc_survey: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
