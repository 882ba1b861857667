"""Hours the runs spent fitting models and searching policies, per experiment.

python scripts/compute_time.py [ROOT ...] [--cache DIR ...]      (ROOT default: outputs)

Adds up each run's episodes' wall time (its slowest fit plus its slowest search: a run's trials and
agents go through an episode in lockstep) and, with ``--cache``, the fleet agents' cached
pre-training (experiment ``pretrain``).
"""

import argparse
import sys

from fleet_rl.errors import FleetRLError
from fleet_rl.reports.collect import compute_time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("roots", nargs="*", default=["outputs"], help="directories holding run directories")
    parser.add_argument("--cache", nargs="*", default=[], help="pre-training cache directories")
    args = parser.parse_args()
    try:
        table = compute_time(args.roots, args.cache)
    except (ValueError, FleetRLError) as err:
        print(f"compute_time: error: {err}", file=sys.stderr)
        sys.exit(2)
    print(table.to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    print(f"total: {table['hours'].sum():.2f} h over {int(table['episodes'].sum())} learned episodes")


if __name__ == "__main__":
    main()
