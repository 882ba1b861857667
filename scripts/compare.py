"""Compare one experiment between two collected sweeps, paired by seed (total learned return).

python scripts/compare.py --a eager/pendulum.csv --b compiled/pendulum.csv \\
    [--experiment dependent_gp] [--agent 0] [--labels eager compiled]

Several files on one side are concatenated (e.g. two disjoint sets of seeds). Prints the number of
seeds both sides ran, each side's mean ± sd of the agent's total return over the learned episodes,
in how many seeds ``b`` is lower, and a two-sided paired t-test.
"""

import argparse
import math
import sys

import pandas as pd

from fleet_rl.errors import FleetRLError
from fleet_rl.experiments.results import read_table
from fleet_rl.reports.plots import compare_sweeps

COLUMNS = ["experiment", "seed", "agent", "episode", "return"]


def _sweep(paths: list[str]) -> pd.DataFrame:
    return pd.concat([read_table(p, COLUMNS, episodes=True) for p in paths], ignore_index=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--a", nargs="+", required=True, help="collected CSV(s) of the first sweep")
    parser.add_argument("--b", nargs="+", required=True, help="collected CSV(s) of the second sweep")
    parser.add_argument("--experiment", default="dependent_gp")
    parser.add_argument("--agent", type=int, default=0)
    parser.add_argument("--labels", nargs=2, default=["a", "b"], metavar=("A", "B"))
    args = parser.parse_args()
    try:
        r = compare_sweeps(_sweep(args.a), _sweep(args.b), args.experiment, args.agent)
    except (OSError, ValueError, FleetRLError) as err:
        print(f"compare: error: {err}", file=sys.stderr)
        sys.exit(2)
    la, lb = args.labels
    p = "n/a" if math.isnan(r["p"]) else f"{r['p']:.3f}"
    print(
        f"{args.experiment}, agent {args.agent}, total return over the learned episodes, {r['seeds']} seeds in common: "
        f"{la} {r['mean_a']:.1f} ± {r['sd_a']:.1f}, {lb} {r['mean_b']:.1f} ± {r['sd_b']:.1f} (mean ± sd); "
        f"{lb} lower in {r['b_lower']} of {r['seeds']}; paired t-test p = {p}"
    )


if __name__ == "__main__":
    main()
