"""Reading results with pandas: a run's ``episodes.csv``, and the committed reproduction's tables.

Every run writes ``episodes.csv`` (one row per agent and episode: ``seed``, ``agent``, ``episode``,
``return``, ``predicted_return``, ``n_train``, ``shared_with``, ``correlation``, timings) into its
Hydra run directory; ``scripts/collect.py`` merges runs into ``pendulum.csv`` / ``cartpole.csv``.

    python examples/read_results.py [RUN_DIR_OR_CSV ...]   # default: results/reproduction/pendulum.csv
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

DEFAULT = Path(__file__).resolve().parents[1] / "results" / "reproduction" / "pendulum.csv"


def learning_curves(df: pd.DataFrame) -> pd.DataFrame:
    """Agent 0's mean return per episode and experiment: ``[episode x experiment]``."""
    target = df[df["agent"] == 0]
    return target.pivot_table(index="episode", columns="experiment", values="return", aggfunc="mean")


def main(argv=None) -> pd.DataFrame:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("paths", nargs="*", type=Path, default=[DEFAULT])
    args = parser.parse_args(argv)
    csvs = [p / "episodes.csv" if p.is_dir() else p for p in args.paths]
    df = pd.concat([pd.read_csv(c, dtype={"shared_with": "string"}) for c in csvs], ignore_index=True)
    seeds = sorted(int(s) for s in df["seed"].unique())
    print(f"{len(df)} rows; experiments {sorted(df['experiment'].unique())}; seeds {seeds}")
    curves = learning_curves(df)
    print("agent 0's mean return per episode:")
    print(curves.round(2).to_string())
    last = df[df["episode"] == df["episode"].max()]
    print("at the last episode, per experiment (mean, std over trials):")
    print(last[last["agent"] == 0].groupby("experiment")["return"].agg(["mean", "std", "count"]).round(2).to_string())
    return curves


if __name__ == "__main__":
    main()
