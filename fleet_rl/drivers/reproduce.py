"""The whole paper in one command: every experiment of Figures 1-3, the figures and ``claims.md``.

``fleet-rl reproduce`` (or ``python scripts/reproduce.py``) runs, figure after figure, each
experiment as one lockstep run of ``trials`` seeds (``seed=0 trials=10``: seeds 0-9) through the
experiment command line (``fleet-rl``, launched by :mod:`fleet_rl.drivers.jobs`), ``jobs``
experiments of a figure at a time with one thread each. Every run has its own directory
``OUT/runs/<experiment>`` (Figure 2's sweep runs as two runs over seeds 0-4 and 5-9, so that it
keeps two cores busy, :data:`SPLIT`) and the cart-pole fleet agents' pre-training is cached in
``OUT/cache``, so rerunning the command continues each run from its last finished episode and skips
finished ones. It then merges the runs' CSVs into ``OUT``
(:func:`~fleet_rl.reports.collect.collect`), draws the figures
(:func:`~fleet_rl.reports.plots.make_figures`) and writes ``OUT/claims.md``
(:func:`~fleet_rl.reports.claims.claims_report`). ``OUT/reproduction.json`` records the command and
each figure's wall time, summed over the invocations that ran it.

A run that another code version started and did not finish stops the command before anything runs
(continue it from a checkout of that version, or pass ``--mixed-versions``): a reproduction is
meant to come from one code version, and ``claims.md`` says whether it does.

``--report`` runs nothing: it collects the runs that have finished, draws their figures and writes
``claims.md`` for them (the rest reported as not run), e.g. while a long reproduction goes on.

Further seeds: ``seed=K`` starts every experiment's seeds at ``K`` (seeds ``K ... K + trials -
1``). So ``fleet-rl reproduce --figure "Figure 3" --trials 20 --out DIR seed=10`` runs seeds 10-29
of Figure 3 beside a reproduction's seeds 0-9, and ``--more-seeds DIR`` (when a reproduction runs,
or with ``--report``) makes its ``claims.md`` judge claim 4 a second time, on all the finished
trials together.

``--quick`` is a first check that finishes in minutes: 2 trials, 3 learned episodes, 20 search
iterations without restarts, 3 pre-training episodes per fleet agent and three masses in Figure 2,
written to ``outputs/reproduce_quick``. Its numbers say nothing about the paper's claims.
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
from pathlib import Path

from tqdm import tqdm

from fleet_rl._files import atomic_write_text
from fleet_rl.drivers.jobs import check_jobs, refuse_run_options, run_command, run_commands, timed_record
from fleet_rl.errors import RunDirectoryError
from fleet_rl.experiments.config import EXPERIMENTS
from fleet_rl.experiments.provenance import code_version
from fleet_rl.experiments.results import CORRELATIONS_CSV, SELECTION_CSV, STATUS_JSON
from fleet_rl.reports.claims import claims_report
from fleet_rl.reports.collect import collect, run_finished
from fleet_rl.reports.plots import FIGURES as PLOT_FIGURES
from fleet_rl.reports.plots import make_figures

__all__ = [
    "FIGURES",
    "QUICK",
    "RECORD_JSON",
    "CLAIMS_MD",
    "reproduce",
    "report",
    "main",
]

log = logging.getLogger(__name__)

# the paper's figures and the experiments each one shows, in the order they start (the longest
# first, so that two jobs end close together; the cart-pole fleet experiments split the fleet
# agents' pre-training between them through the cache's locks)
FIGURES = {
    "Figure 1": ["dependent_gp", "upper_bound", "naive"],
    "Figure 2": ["correlation_sweep"],
    "Figure 3": ["all_agents", "most_similar", "target_only"],
}
# the quick preset: overrides for every run, and for the sweep
QUICK = {
    "trials": 2,
    "all": [
        "episodes=3",
        "optim.iterations=20",
        "optim.restarts=0",
        "pretrain.episodes=3",
    ],
    "correlation_sweep": ["mass_grid=[0.5,1.0,2.0]"],
}
# experiments run as this many runs over consecutive blocks of the seeds, so that a figure of one
# experiment keeps two cores busy (the split does not depend on --jobs: a rerun finds the same runs)
SPLIT = {"correlation_sweep": 2}
RECORD_JSON = "reproduction.json"
CLAIMS_MD = "claims.md"
# what report() writes beside the runs: the collected CSVs and the figures
_CSVS = ("pendulum.csv", "cartpole.csv", CORRELATIONS_CSV, SELECTION_CSV)
_FIGURES = (*(name for name, _, _ in PLOT_FIGURES.values()), "figure2_correlations.png")


def _runs(name: str, trials: int, first: int = 0) -> list[tuple[str, int, int]]:
    """``(run key, first seed, trials)`` of experiment ``name``'s runs over seeds ``first ...
    first + trials - 1`` (see :data:`SPLIT`)."""
    blocks = min(SPLIT.get(name, 1), trials)
    sizes = [trials // blocks + (b < trials % blocks) for b in range(blocks)]
    if blocks == 1:
        return [(name, first, trials)]
    firsts = [first + sum(sizes[:b]) for b in range(blocks)]
    return [(f"{name}/seeds_{f}-{f + k - 1}", f, k) for f, k in zip(firsts, sizes, strict=True)]


def _overrides(key: str, name: str, out: Path, seed: int, trials: int, overrides: list[str]) -> list[str]:
    return [
        f"+experiment={name}",
        f"seed={seed}",
        f"trials={trials}",
        "threads=1",
        "progress=false",
        f"hydra.run.dir={out / 'runs' / key}",
        f"cache_dir={out / 'cache'}",
        *overrides,
    ]


def _first_seed(override: str) -> int:
    """The ``K`` of a ``seed=K`` override: the first seed of every run."""
    value = override.split("=", 1)[1]
    if not (value.isascii() and value.isdigit()):
        raise ValueError(f"{override}: the first seed must be a non-negative integer")
    return int(value)


def _more_dirs(out: Path, more: list[str | Path] | None) -> list[Path]:
    """The ``--more-seeds`` directories, resolved and checked: each holds a ``runs`` directory, is
    not ``out`` and has a name of its own (the reports label its runs by it)."""
    dirs = [Path(d).resolve() for d in more or []]
    for d in dirs:
        if d == out:
            raise RunDirectoryError(f"--more-seeds {d} is the output directory itself")
        if not (d / "runs").is_dir():
            raise RunDirectoryError(f"--more-seeds {d} holds no runs directory: it has no trials to add")
    names = [d.name for d in dirs]
    if len(set(names)) < len(names):
        raise RunDirectoryError(f"--more-seeds directories need different names, got {names}")
    return dirs


def _load_record(path: Path, command: str, jobs: int) -> dict:
    record = json.loads(path.read_text()) if path.exists() else {}
    record.update(command=command, jobs=jobs)
    record.setdefault("figures", {})
    return record


def reproduce(
    out: str | Path,
    trials: int = 10,
    jobs: int = 2,
    overrides: list[str] | None = None,
    per_experiment: dict[str, list[str]] | None = None,
    figures: list[str] | None = None,
    command: str = "fleet-rl reproduce",
    mixed_versions: bool = False,
    more: list[str | Path] | None = None,
) -> Path:
    """Run (or continue) the reproduction into ``out``; return the path of ``claims.md``.

    Args:
        out: the output directory (runs, cache, collected CSVs, figures, record, claims).
        trials: seeds 0 ... trials - 1 of every experiment, in lockstep (a ``seed=K`` override
            starts them at ``K``).
        jobs: experiments of a figure run at the same time (one thread each).
        overrides: Hydra overrides for every run.
        per_experiment: more overrides by experiment name.
        figures: the figures to run (default: all of :data:`FIGURES`).
        command: the command line, for the record.
        mixed_versions: continue runs that another code version started (``claims.md`` then
            lists every version); by default that stops the command before anything runs.
        more: output directories of further Figure 3 trials, for claim 4 on every trial
            (:func:`report`).

    Raises:
        ValueError: a bad argument, e.g. ``+seed=K`` or ``trials=N`` among the overrides (before
            anything runs).
        ConfigError: a bad override, or one that does not fit an experiment (before anything is written).
        RunDirectoryError: ``out`` is a file, a ``more`` directory holds no ``runs`` directory,
            or an unfinished run was started by another code version (before anything runs),
            unless ``mixed_versions``; the rest of :func:`report`'s, after the runs.
        RunFailedError: an experiment failed (its log is named).
    """
    if trials < 1 or jobs < 1:
        raise ValueError(f"trials and jobs must be at least 1, got trials={trials}, jobs={jobs}")
    figures = list(FIGURES) if figures is None else figures
    unknown = [f for f in figures if f not in FIGURES]
    if unknown:
        raise ValueError(f"unknown figure(s) {unknown}: choose from {list(FIGURES)}")
    per_experiment = per_experiment or {}
    bad = sorted(set(per_experiment) - set(EXPERIMENTS))
    if bad:
        raise ValueError(f"unknown experiment(s) {bad}: choose from {sorted(EXPERIMENTS)}")
    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise RunDirectoryError(f"{out} is a file, not an output directory")
    more = _more_dirs(out, more)
    overrides = list(overrides or [])
    for o in overrides:
        key = o.split("=", 1)[0]
        if key.lstrip("+~") in ("seed", "trials") and key != "seed":
            raise ValueError(f"{o}: give the first seed as seed=K and the number of trials as --trials N")
    seeds = [o for o in overrides if o.split("=", 1)[0] == "seed"]
    overrides = [o for o in overrides if o not in seeds]
    first = _first_seed(seeds[-1]) if seeds else 0
    jobs_of, keys = {}, {}
    for fig in figures:
        keys[fig] = []
        for name in FIGURES[fig]:
            extra = [*overrides, *per_experiment.get(name, [])]
            for key, seed, k in _runs(name, trials, first):
                jobs_of[key] = _overrides(key, name, out, seed, k, extra)
                keys[fig].append(key)
    commands = check_jobs(jobs_of)  # a bad override stops it before anything is written
    out.mkdir(parents=True, exist_ok=True)
    record_path = out / RECORD_JSON
    record = _load_record(record_path, command, jobs)
    if not mixed_versions:
        _check_versions([out / "runs" / key for key in commands])
    names = list(commands)
    with tqdm(total=len(names), desc="reproduce", unit="run") as bar:
        for fig in figures:
            entry = record["figures"].setdefault(fig, {"experiments": FIGURES[fig], "wall_seconds": 0.0})
            log.info("%s: %s", fig, ", ".join(FIGURES[fig]))
            if all(run_finished(out / "runs" / key) for key in keys[fig]):
                # still launched, so that each run checks its configuration, but not timed: the
                # figure's wall time is the time its runs computed
                run_commands(keys[fig], commands, out / "logs", jobs, bar)
                continue
            with timed_record(entry, record, record_path) as tick:
                run_commands(keys[fig], commands, out / "logs", jobs, bar, on_tick=tick)
    return report(out, record, more=more)


def _check_versions(runs: list[Path]) -> None:
    """Stop before anything runs if an unfinished run was started by another code version than
    this checkout's: a reproduction is meant to come from one."""
    here = code_version()
    for run in runs:
        status = run / STATUS_JSON
        info = json.loads(status.read_text()) if status.exists() else {"finished": True}
        theirs = [v for v in info.get("code_versions", []) if v != here]
        if theirs and not info.get("finished", False):
            commit = theirs[-1].removesuffix("+dirty")
            raise RunDirectoryError(
                f"{run} was started by code version {theirs[-1]}, this checkout is {here}: continue it "
                f"from a checkout of that version (git worktree add DIR {commit[:12]}), or pass "
                "--mixed-versions to continue it here (claims.md then lists both)"
            )


def _remove_stale(out: Path, names: set[str], written: set[str]) -> None:
    """Delete the files ``names - written`` of ``out``: collected files of runs that are no
    longer there (or, for ``--report``, not finished), which would otherwise be read as current."""
    for name in names - written:
        (out / name).unlink(missing_ok=True)


def report(
    out: str | Path, record: dict | None = None, finished_only: bool = False, more: list[str | Path] | None = None
) -> Path:
    """Collect the runs below ``out/runs``, draw the figures and write ``out/claims.md``; return its path.

    Args:
        out: a reproduction's output directory.
        record: its record (default: ``out/reproduction.json`` as it stands).
        finished_only: leave out the runs that have not finished (``reproduce.py --report``: the
            figures and claims of the part of a reproduction that has finished, while the rest runs).
        more: output directories of further Figure 3 trials (``fleet-rl reproduce --figure
            "Figure 3" seed=10 --trials 20 --out DIR``): their runs are collected into each
            directory's own CSVs, and ``claims.md`` judges claim 4 also on all the trials together.

    Raises:
        RunDirectoryError: ``out`` holds no (finished) run; a ``more`` directory is ``out``, shares
            another's name, holds no finished run, or repeats seeds of ``out`` (or of another), or
            its trials ran another number of learned episodes.
    """
    out = Path(out).resolve()
    if not (out / "runs").is_dir():
        raise RunDirectoryError(f"{out} holds no runs directory: run the reproduction first")
    if record is None and (out / RECORD_JSON).exists():
        record = json.loads((out / RECORD_JSON).read_text())
    more = _more_dirs(out, more)
    for d in more:  # only finished trials join claim 4
        try:
            collect([d / "runs"], d, finished_only=True)
        except RunDirectoryError as err:
            raise RunDirectoryError(f"--more-seeds {d}: {err} (leave it out until its runs finish)") from None
    csvs = {p.name for p in collect([out / "runs"], out, finished_only=finished_only).values()}
    _remove_stale(out, set(_CSVS), csvs)  # before the figures, which read them
    _remove_stale(out, set(_FIGURES), {p.name for p in make_figures(out)})
    claims = out / CLAIMS_MD
    atomic_write_text(claims, claims_report(out, out / "runs", record, finished_only=finished_only, more=more))
    return claims


def main(argv: list[str] | None = None, prog: str = "fleet-rl reproduce") -> None:
    """Entry point of ``fleet-rl reproduce`` (also ``scripts/reproduce.py``)."""
    parser = argparse.ArgumentParser(
        prog=prog, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "overrides", nargs="*", metavar="KEY=VALUE", help="Hydra overrides for every run (seed=K: the first seed)"
    )
    parser.add_argument("--quick", action="store_true", help="a first check in minutes (not the paper's budget)")
    parser.add_argument("--trials", type=int, default=None, help="seeds per experiment (default 10; --quick: 2)")
    parser.add_argument("--jobs", type=int, default=2, help="experiments run at the same time (default 2)")
    parser.add_argument(
        "--figure", action="append", choices=list(FIGURES), help="run only this figure (repeatable; default: all)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output directory (default results/reproduction; --quick: outputs/reproduce_quick)",
    )
    parser.add_argument(
        "--mixed-versions",
        action="store_true",
        help="continue runs that another code version started (by default that stops the command)",
    )
    parser.add_argument(
        "--report",
        action="store_true",
        help="run nothing: collect the finished runs, draw their figures and write claims.md",
    )
    parser.add_argument(
        "--more-seeds",
        action="append",
        type=Path,
        default=[],
        metavar="DIR",
        help="another reproduction's output with further seeds of Figure 3 (repeatable): claim 4 is judged "
        "on all the trials too",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    trials = args.trials if args.trials is not None else (QUICK["trials"] if args.quick else 10)
    out = args.out or Path("outputs/reproduce_quick" if args.quick else "results/reproduction")
    overrides = [*(QUICK["all"] if args.quick else []), *args.overrides]
    per = {"correlation_sweep": QUICK["correlation_sweep"]} if args.quick else {}
    if args.report:
        given = {
            "--quick": args.quick,
            "--trials": args.trials is not None,
            "--figure": args.figure,
            "KEY=VALUE": args.overrides,
        }
        refuse_run_options(parser, "reproduce", given)
        run_command("reproduce", lambda: report(out, finished_only=True, more=args.more_seeds))
        return
    command = f"{prog} " + shlex.join(argv if argv is not None else sys.argv[1:])
    run_command(
        "reproduce",
        lambda: reproduce(
            out, trials, args.jobs, overrides, per, args.figure, command.strip(), args.mixed_versions, args.more_seeds
        ),
    )
