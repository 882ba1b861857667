"""Merge a sweep's run directories into ``results/pendulum.csv``, ``cartpole.csv`` and ``correlations.csv``.

Every directory below the given roots that holds an ``episodes.csv`` is a run. Rows keep the
columns of the runs (:data:`~fleet_rl.fleet.results.EPISODE_COLUMNS`); the pendulum file holds
Figure 1's experiments (``correlation_sweep``'s episodes stay in its run directories; its
correlations go to ``correlations.csv``). The same (experiment, seed, agent, episode) found in two
runs is an error: collect one sweep (or disjoint sweeps) at a time.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pandas as pd

from fleet_rl.fleet.results import (
    CORRELATION_COLUMNS,
    CORRELATIONS_CSV,
    EPISODE_COLUMNS,
    EPISODES_CSV,
    STATUS_JSON,
    atomic_write_text,
    read_episodes,
)

__all__ = ["find_runs", "collect"]

log = logging.getLogger(__name__)

_KEY = ["experiment", "seed", "agent", "episode"]


def find_runs(roots) -> list[Path]:
    """Run directories (holding ``episodes.csv``) below ``roots``, sorted."""
    runs = set()
    for root in map(Path, roots):
        if not root.exists():
            raise ValueError(f"no such directory: {root}")
        runs |= {p.parent for p in root.rglob(EPISODES_CSV)}
    return sorted(runs)


def _write(df: pd.DataFrame, path: Path) -> None:
    atomic_write_text(path, df.to_csv(index=False, lineterminator="\n"))


def _check_unique(df: pd.DataFrame, key: list[str], what: str) -> None:
    dup = df.duplicated(key, keep=False)
    if dup.any():
        first = df[dup].iloc[0]
        where = ", ".join(f"{k}={first[k]}" for k in key)
        raise ValueError(f"{int(dup.sum())} rows of {what} share their key ({where}, ...): runs overlap")


def collect(roots, out_dir: str | Path = "results", finished_only: bool = False) -> dict[str, Path]:
    """Write the merged CSVs of all runs below ``roots`` to ``out_dir``; return their paths by name.

    Args:
        finished_only: leave out runs that have not finished (by default their rows so far are
            included, with a warning), e.g. to commit the finished part of a sweep still running.

    Raises:
        ValueError: no runs, or overlapping runs.
    """
    runs = find_runs(roots)
    if not runs:
        raise ValueError(f"no {EPISODES_CSV} below {', '.join(map(str, roots))}")
    episodes, correlations = [], []
    for run in runs:
        status = run / STATUS_JSON
        if status.exists() and not json.loads(status.read_text()).get("finished", False):
            if finished_only:
                log.info("run %s is not finished: left out", run)
                continue
            log.warning("run %s is not finished: its rows so far are included", run)
        episodes.append(read_episodes(run / EPISODES_CSV))
        if (run / CORRELATIONS_CSV).exists():
            correlations.append(pd.read_csv(run / CORRELATIONS_CSV))
    if not episodes:
        raise ValueError(f"no finished run below {', '.join(map(str, roots))}")
    df = pd.concat(episodes, ignore_index=True)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {}

    sweep = df["experiment"] == "correlation_sweep"
    for env in ("pendulum", "cartpole"):
        part = df[(df["env"] == env) & ~sweep][EPISODE_COLUMNS]
        if part.empty:
            continue
        _check_unique(part, _KEY, f"{env} episodes")
        part = part.sort_values(_KEY, kind="stable")
        written[env] = out_dir / f"{env}.csv"
        _write(part, written[env])
    if correlations:
        corr = pd.concat(correlations, ignore_index=True)[CORRELATION_COLUMNS]
        key = ["seed", "mass_b", "episode", "agent_a", "agent_b"]
        _check_unique(corr, key, "correlations")
        corr = corr.sort_values(key, kind="stable")
        written["correlations"] = out_dir / CORRELATIONS_CSV
        _write(corr, written["correlations"])
    for name, path in written.items():
        log.debug("%s: %s", name, path)
    return written
