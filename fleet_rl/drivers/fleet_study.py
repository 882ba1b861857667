"""The fleet experiment's results in one command: every strategy's run, then ``fleet_claims.md``.

``fleet-rl fleet`` (or ``python scripts/fleet.py``) runs ``+experiment=fleet`` once per strategy
(seeds 0 ... trials - 1 in lockstep, one thread each, ``jobs`` strategies at a time) into
``OUT/runs/<strategy>``, each logging to ``OUT/logs/<strategy>.txt``, and then writes the tables,
figures and ``fleet_claims.md`` (:func:`~fleet_rl.reports.fleet_report.fleet_report`) into ``OUT``.
Rerunning the command continues every run from its last finished episode and skips finished ones;
``OUT/fleet_runs.json`` records the command, the strategies it runs and the wall time, summed
over the invocations.

``--report`` runs nothing: it writes the tables, figures and ``fleet_claims.md`` of the runs below
``OUT/runs`` as they stand (an unfinished run is reported as such), e.g. while a long study goes on
or for runs copied from elsewhere. The study's strategies are those given by ``--strategy``, else
those the record names, else every one; one with no run is reported as not started.
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
from pathlib import Path

from tqdm import tqdm

from fleet_rl.drivers.jobs import check_jobs, refuse_run_options, run_command, run_commands, timed_record
from fleet_rl.errors import RunDirectoryError
from fleet_rl.reports.fleet_report import STRATEGIES, fleet_report

__all__ = ["RECORD_JSON", "run_fleet", "main"]

RECORD_JSON = "fleet_runs.json"


def run_fleet(
    out: str | Path,
    trials: int = 10,
    jobs: int = 2,
    strategies: list[str] | None = None,
    overrides: list[str] | None = None,
    bench_csv: str | Path | None = None,
    command: str = "fleet-rl fleet",
) -> Path:
    """Run (or continue) every strategy's fleet run into ``out``; return the path of ``fleet_claims.md``.

    Raises:
        ValueError: a bad argument (before anything runs).
        ConfigError: a bad override (before anything is written).
        RunDirectoryError: ``out`` is a file.
        RunFailedError: a run failed (its log is named).
    """
    strategies = list(STRATEGIES) if strategies is None else list(strategies)
    if trials < 1 or jobs < 1:
        raise ValueError(f"trials and jobs must be at least 1, got trials={trials}, jobs={jobs}")
    unknown = [s for s in strategies if s not in STRATEGIES]
    if unknown or not strategies:
        raise ValueError(f"unknown strategy {unknown or strategies}: choose from {list(STRATEGIES)}")
    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise RunDirectoryError(f"{out} is a file, not an output directory")
    _check_bench_csv(bench_csv)
    jobs_of = {
        s: [
            "+experiment=fleet",
            f"strategy={s}",
            "seed=0",
            f"trials={trials}",
            "threads=1",
            "progress=false",
            f"hydra.run.dir={out / 'runs' / s}",
            f"cache_dir={out / 'cache'}",  # newcomers' experienced members, shared by the strategies
            *(overrides or []),
        ]
        for s in strategies
    }
    commands = check_jobs(jobs_of)  # a bad override stops it before anything is written
    out.mkdir(parents=True, exist_ok=True)
    record_path = out / RECORD_JSON
    record = json.loads(record_path.read_text()) if record_path.exists() else {}
    record.update(command=command, jobs=jobs, trials=trials, strategies=strategies)
    record.setdefault("wall_seconds", 0.0)
    bar = tqdm(total=len(strategies), desc="fleet", unit="run")
    with timed_record(record, record, record_path) as tick, bar:
        run_commands(strategies, commands, out / "logs", jobs, bar, on_tick=tick)
    return fleet_report(out / "runs", out, bench_csv, strategies)


def _check_bench_csv(bench_csv: str | Path | None) -> None:
    if bench_csv is not None and not Path(bench_csv).is_file():
        raise ValueError(f"no such benchmark CSV: {bench_csv}")


def _report(out: Path, bench_csv: Path | None, strategies: list[str] | None = None) -> Path:
    """``fleet-rl fleet --report``: the report of the runs below ``out/runs``, written into ``out``,
    for ``strategies`` (default: those ``OUT/fleet_runs.json`` names, else every one)."""
    if not (out / "runs").is_dir():
        raise RunDirectoryError(f"{out} holds no runs directory: nothing to report")
    _check_bench_csv(bench_csv)
    record = out / RECORD_JSON
    if strategies is None and record.is_file():
        strategies = json.loads(record.read_text()).get("strategies")
    return fleet_report(out / "runs", out, bench_csv, strategies)


def main(argv: list[str] | None = None, prog: str = "fleet-rl fleet") -> None:
    """Entry point of ``fleet-rl fleet`` (also ``scripts/fleet.py``)."""
    parser = argparse.ArgumentParser(
        prog=prog, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="Hydra overrides for every run")
    parser.add_argument("--trials", type=int, default=10, help="seeds per strategy (default 10)")
    parser.add_argument("--jobs", type=int, default=2, help="strategies run at the same time (default 2)")
    parser.add_argument(
        "--strategy",
        action="append",
        choices=list(STRATEGIES),
        help="only this one (repeatable); with --report, the strategies the study ran",
    )
    parser.add_argument(
        "--bench-csv", type=Path, default=None, help="bench.py fleet --csv output, for the scale claims"
    )
    parser.add_argument(
        "--out", type=Path, default=Path("results/fleet"), help="output directory (default results/fleet)"
    )
    parser.add_argument(
        "--report", action="store_true", help="run nothing: write fleet_claims.md from the runs below OUT/runs"
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.report:
        given = {
            "--trials": args.trials != parser.get_default("trials"),
            "--jobs": args.jobs != parser.get_default("jobs"),
            "KEY=VALUE": args.overrides,
        }
        refuse_run_options(parser, "fleet", given)
        run_command("fleet", lambda: _report(args.out, args.bench_csv, args.strategy))
        return
    command = f"{prog} " + shlex.join(argv if argv is not None else sys.argv[1:])
    what = (args.out, args.trials, args.jobs, args.strategy, args.overrides, args.bench_csv, command.strip())
    run_command("fleet", lambda: run_fleet(*what))
