"""Merge runs into OUT/pendulum.csv, OUT/cartpole.csv, OUT/correlations.csv and OUT/selection.csv.

python scripts/collect.py [ROOT ...] [--out outputs/collected] [--finished-only]      (ROOT default: outputs)
"""

import argparse
import logging
import sys

from fleet_rl.errors import FleetRLError
from fleet_rl.reports.collect import collect


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("roots", nargs="*", default=["outputs"], help="directories holding run directories")
    parser.add_argument("--out", default="outputs/collected", help="output directory (default: outputs/collected)")
    parser.add_argument("--finished-only", action="store_true", help="leave out runs that have not finished")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        written = collect(args.roots, args.out, finished_only=args.finished_only)
    except (ValueError, FleetRLError) as err:
        print(f"collect: error: {err}", file=sys.stderr)
        sys.exit(2)
    for path in written.values():
        print(path)


if __name__ == "__main__":
    main()
