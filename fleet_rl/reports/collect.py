"""Merge a sweep's run directories into ``OUT/pendulum.csv``, ``cartpole.csv`` and ``correlations.csv``.

Every directory below the given roots that holds an ``episodes.csv`` is a run. Rows keep the
columns of the runs (:data:`~fleet_rl.experiments.results.EPISODE_COLUMNS`); the pendulum file holds
Figure 1's experiments (``correlation_sweep``'s episodes stay in its run directories; its
correlations go to ``correlations.csv``; ``most_similar``'s learned correlations of the target with
every fleet agent, on which each episode's choice rests, go to ``selection.csv``). The same
(experiment, seed, agent, episode) found in two runs is an error: collect one sweep (or disjoint
sweeps) at a time.

:func:`compute_time` adds up the hours the runs (and the fleet agents' cached pre-training) spent
fitting models and searching policies, from the timings their rows carry.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pandas as pd

from fleet_rl._files import atomic_write_text
from fleet_rl.errors import RunDirectoryError
from fleet_rl.experiments.results import (
    CORRELATION_COLUMNS,
    CORRELATIONS_CSV,
    EPISODE_COLUMNS,
    EPISODES_CSV,
    MATRICES_JSON,
    SELECTION_COLUMNS,
    SELECTION_CSV,
    STATUS_JSON,
    read_table,
    unreadable,
)
from fleet_rl.fleet.state import read_checkpoint

__all__ = ["find_runs", "run_finished", "collect", "compute_time"]

log = logging.getLogger(__name__)

_KEY = ["experiment", "seed", "agent", "episode"]


def find_runs(roots) -> list[Path]:
    """Run directories (holding ``episodes.csv``) below ``roots``, sorted."""
    runs = set()
    for root in map(Path, roots):
        if not root.exists():
            raise RunDirectoryError(f"no such directory: {root}")
        runs |= {p.parent for p in root.rglob(EPISODES_CSV)}
    return sorted(runs)


def _read_json(path: Path, kind: type):
    """The JSON value in ``path``, which must be a ``kind``; a one-line error naming the file otherwise."""
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError) as err:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise unreadable(path, err) from None
    if not isinstance(value, kind):
        raise RunDirectoryError(f"{path} cannot be read (not a JSON {kind.__name__})")
    return value


def run_finished(run: Path) -> bool:
    """Whether the run's ``status.json`` says it finished (``False`` without one).

    Raises:
        RunDirectoryError: the file is not a JSON object.
    """
    status = run / STATUS_JSON
    return status.exists() and bool(_read_json(status, dict).get("finished", False))


def _write(df: pd.DataFrame, path: Path) -> None:
    atomic_write_text(path, df.to_csv(index=False, lineterminator="\n"))


def _check_unique(df: pd.DataFrame, key: list[str], what: str, why: str = "runs overlap") -> None:
    """Raise :class:`RunDirectoryError` (one line ending in ``why``) if two rows of ``df`` share ``key``."""
    dup = df.duplicated(key, keep=False)
    if dup.any():
        first = df[dup].iloc[0]
        where = ", ".join(f"{k}={first[k]}" for k in key)
        raise RunDirectoryError(f"{int(dup.sum())} rows of {what} share their key ({where}, ...): {why}")


def collect(roots, out_dir: str | Path = "results", finished_only: bool = False) -> dict[str, Path]:
    """Write the merged CSVs of all runs below ``roots`` to ``out_dir``; return their paths by name.

    Args:
        finished_only: leave out runs that have not finished (by default their rows so far are
            included, with a warning), e.g. to commit the finished part of a sweep still running.

    Raises:
        RunDirectoryError: no runs, or overlapping runs.
    """
    runs = find_runs(roots)
    if not runs:
        raise RunDirectoryError(f"no {EPISODES_CSV} below {', '.join(map(str, roots))}")
    episodes, correlations, selection = [], [], []
    for run in runs:
        if (run / STATUS_JSON).exists() and not run_finished(run):
            if finished_only:
                log.info("run %s is not finished: left out", run)
                continue
            log.warning("run %s is not finished: its rows so far are included", run)
        episodes.append(read_table(run / EPISODES_CSV, EPISODE_COLUMNS, episodes=True))
        if (run / CORRELATIONS_CSV).exists():
            correlations.append(read_table(run / CORRELATIONS_CSV, CORRELATION_COLUMNS))
        selection += _selection_rows(run)
    if not episodes:
        raise RunDirectoryError(f"no finished run below {', '.join(map(str, roots))}")
    df = pd.concat(episodes, ignore_index=True)
    out_dir = Path(out_dir)
    tables = {}  # every table is built and checked before anything is written

    sweep = df["experiment"] == "correlation_sweep"
    for env in ("pendulum", "cartpole"):
        part = df[(df["env"] == env) & ~sweep][EPISODE_COLUMNS]
        if part.empty:
            continue
        _check_unique(part, _KEY, f"{env} episodes")
        tables[env] = (f"{env}.csv", part.sort_values(_KEY, kind="stable"))
    if correlations:
        corr = pd.concat(correlations, ignore_index=True)[CORRELATION_COLUMNS]
        key = ["seed", "mass_b", "episode", "agent_a", "agent_b"]
        _check_unique(corr, key, "correlations")
        tables["correlations"] = (CORRELATIONS_CSV, corr.sort_values(key, kind="stable"))
    if selection:
        sel = pd.DataFrame(selection, columns=SELECTION_COLUMNS)
        key = ["seed", "episode", "agent_a", "agent_b"]
        _check_unique(sel, key, "selection correlations")
        tables["selection"] = (SELECTION_CSV, sel.sort_values(key, kind="stable"))
    if out_dir.exists() and not out_dir.is_dir():
        raise RunDirectoryError(f"--out {out_dir} is a file, not a directory")
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {}
    for name, (file_name, table) in tables.items():
        written[name] = out_dir / file_name
        _write(table, written[name])
        log.debug("%s: %s", name, written[name])
    return written


def _selection_rows(run: Path) -> list[dict]:
    """``C[target, j]`` for every other agent ``j`` of each model fitted to choose whom to share
    with (role ``select`` in the run's correlation matrices; ``most_similar`` runs only). The
    target is the first agent of the same episode's planning model, ``(target, chosen)``."""
    path = run / MATRICES_JSON
    if not path.exists():
        return []
    matrices = _read_json(path, list)
    try:
        owner = {m["episode"]: m["agents"][0] for m in matrices if m.get("role") == "plan"}
        rows = []
        for m in matrices:
            if m.get("role") != "select":
                continue
            agents, corr, target = m["agents"], m["correlation"], owner[m["episode"]]
            i = agents.index(target)
            for j, a in enumerate(agents):
                if a != target:
                    rows.append({"seed": m["seed"], "episode": m["episode"], "agent_a": target, "agent_b": a})
                    rows[-1]["correlation"] = corr[i][j]
    except (AttributeError, IndexError, KeyError, TypeError, ValueError) as err:
        raise RunDirectoryError(
            f"{path} cannot be read (a malformed matrix entry: {type(err).__name__} {err})"
        ) from None
    return rows


def _episode_seconds(rows: pd.DataFrame) -> tuple[float, float]:
    """``(fit, policy)`` wall seconds of one run's episode from its rows: the slowest of each.

    A run's trials (seeds, masses) and agents go through an episode together, in lockstep: every
    model is fitted, then every policy searched, in one process. Each row's timings are its own
    fit's and search's elapsed time, which overlap the others', so the episode took its slowest
    fit plus its slowest search (the rows of a shared policy carry the same plan's timings).
    """
    return float(rows["fit_seconds"].max()), float(rows["policy_seconds"].max())


def compute_time(roots, cache_dirs=()) -> pd.DataFrame:
    """Hours of model fitting and policy search, per experiment, of the runs below ``roots``.

    Read from the rows' ``fit_seconds`` and ``policy_seconds`` (wall-clock seconds of the process,
    so under whatever else ran beside it); left out are the real episodes' simulation and the
    work of an episode that was killed before it finished (it is run again, and counted, on
    resume). A run's episode counts its slowest fit and its slowest search, since its trials and
    agents run through it in lockstep (:func:`_episode_seconds`); with one thread per run, as
    ``reproduce.py`` runs them, the hours are core hours. The fleet agents' pre-training is read
    from the rows of every cache file (``*.pt``, and ``*.partial`` for one still under way, unless
    its ``*.pt`` exists) in ``cache_dirs``, as experiment ``pretrain``; a cache entry does not
    record which others ran in lockstep with it, so each one counts on its own, an upper bound
    where several were pre-trained together.

    Raises:
        RunDirectoryError: a cache directory does not exist, or nothing to count.

    Returns:
        One row per experiment: ``runs`` (run directories or pre-trained agents), ``finished``,
        ``episodes`` (learned episodes), ``fit_hours``, ``policy_hours``, ``hours`` and
        ``minutes_per_episode``.
    """
    frames = []
    needed = ["experiment", "seed", "episode", "fit_seconds", "policy_seconds"]
    for run in find_runs(roots):
        rows = read_table(run / EPISODES_CSV, needed, episodes=True)
        frames.append(rows.assign(_run=str(run), _finished=run_finished(run)))
    for d in map(Path, cache_dirs):
        if not d.is_dir():
            raise RunDirectoryError(f"no such cache directory: {d}")
    cached = {p.resolve() for d in map(Path, cache_dirs) for p in [*d.glob("*.pt"), *d.glob("*.partial")]}
    for path in sorted(p for p in cached if p.suffix == ".pt" or not p.with_suffix(".pt").exists()):
        entry = read_checkpoint(path)
        if not isinstance(entry.get("rows"), list):
            raise RunDirectoryError(f"{path} is not a pre-training cache entry (no rows)")
        frames.append(pd.DataFrame(entry["rows"]).assign(_run=str(path), _finished=path.suffix == ".pt"))
    if not frames:
        raise RunDirectoryError(f"no {EPISODES_CSV} below {', '.join(map(str, roots))} and no cached pre-training")
    df = pd.concat(frames, ignore_index=True)
    df = df[df["episode"] > 0]
    if df.empty:
        raise RunDirectoryError(f"no learned episode below {', '.join(map(str, roots))} to count")
    out = []
    for exp, part in df.groupby("experiment", sort=False):
        fit = policy = 0.0
        episodes = part.groupby(["_run", "episode"])
        for _, rows in episodes:
            f, p = _episode_seconds(rows)
            fit, policy = fit + f, policy + p
        runs = part.drop_duplicates("_run")
        hours = (fit + policy) / 3600
        out.append(
            {
                "experiment": exp,
                "runs": len(runs),
                "finished": int(runs["_finished"].sum()),
                "episodes": episodes.ngroups,
                "fit_hours": fit / 3600,
                "policy_hours": policy / 3600,
                "hours": hours,
                "minutes_per_episode": 60 * hours / episodes.ngroups,
            }
        )
    return pd.DataFrame(out)
