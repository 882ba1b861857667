"""Draw DIR/figure1_pendulum.png, figure2_correlations.png, figure3_cartpole.png and print a summary.

python scripts/plot.py [--results DIR]      (DIR default: outputs/collected, where collect.py writes)
"""

import argparse
import sys

from fleet_rl.errors import FleetRLError
from fleet_rl.reports.plots import make_figures, summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--results", default="outputs/collected", help="directory of the collected CSVs (default: outputs/collected)"
    )
    args = parser.parse_args()
    try:
        text = summary(args.results)  # reads every CSV, so a bad one stops it before a figure is drawn
        paths = make_figures(args.results)
    except (ValueError, FleetRLError) as err:
        print(f"plot: error: {err}", file=sys.stderr)
        sys.exit(2)
    print(text)
    for path in paths:
        print(path)


if __name__ == "__main__":
    main()
