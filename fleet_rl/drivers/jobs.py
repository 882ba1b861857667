"""The job driver under ``fleet-rl reproduce`` and ``fleet-rl fleet``: runs launched as processes
of this interpreter (``python -m fleet_rl OVERRIDES``), each checked before any starts, a few at a
time, each logging to a file of its own, with a record of the wall time that survives a kill.

It needs no checkout: an installed fleet_rl launches its runs the same way.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from tqdm import tqdm

from fleet_rl._files import atomic_write_text
from fleet_rl.errors import FleetRLError, RunFailedError
from fleet_rl.experiments.compose import check_command

__all__ = ["job_command", "check_jobs", "run_commands", "run_command", "timed_record", "refuse_run_options"]


def job_command(overrides: list[str]) -> list[str]:
    """The command line that runs ``fleet-rl OVERRIDES`` in a new process of this interpreter."""
    return [sys.executable, "-m", "fleet_rl", *overrides]


def check_jobs(jobs: dict[str, list[str]]) -> dict[str, list[str]]:
    """Check every job's overrides (:func:`~fleet_rl.experiments.compose.check_command`) before
    anything runs; return each job's command line (:func:`job_command`), by name.

    Raises:
        ConfigError: one line, for the first bad job.
    """
    for overrides in jobs.values():
        check_command(overrides)
    return {name: job_command(overrides) for name, overrides in jobs.items()}


def _log_name(key: str) -> str:
    return key.replace("/", "_") + ".txt"


@contextlib.contextmanager
def timed_record(entry: dict, record: dict, path: Path, every: float = 60.0) -> Iterator[Callable[[], None]]:
    """Add the wall time of the ``with`` block to ``entry["wall_seconds"]`` and save ``record`` (JSON)
    to ``path``: at the block's end, and whenever the ``tick`` it yields is called at least
    ``every`` seconds after the last save. So a process killed without warning (a SIGKILL, a
    machine going down) loses at most ``every`` seconds of its record, not the whole block's."""
    start, t0 = float(entry.get("wall_seconds", 0.0)), time.perf_counter()
    last = [t0]

    def save() -> None:
        last[0] = time.perf_counter()
        entry["wall_seconds"] = start + last[0] - t0
        atomic_write_text(path, json.dumps(record, indent=1) + "\n")

    def tick() -> None:
        if time.perf_counter() - last[0] >= every:
            save()

    try:
        yield tick
    finally:
        save()


def run_commands(
    names: list[str],
    commands: dict[str, list[str]],
    logs: Path,
    jobs: int,
    bar: tqdm,
    on_tick: Callable[[], None] | None = None,
) -> None:
    """Run ``commands[name]`` for each of ``names``, at most ``jobs`` at a time, each logging to
    ``logs/<name>.txt``; raise on the first that fails (the others are stopped, to resume later).
    ``on_tick`` is called about twice a second while they run (e.g. :func:`timed_record`'s tick)."""
    logs.mkdir(parents=True, exist_ok=True)
    pending, running = list(names), {}
    try:
        while pending or running:
            while pending and len(running) < jobs:
                name = pending.pop(0)
                fh = open(logs / _log_name(name), "a")  # noqa: SIM115 (closed when the process ends)
                running[name] = (subprocess.Popen(commands[name], stdout=fh, stderr=subprocess.STDOUT), fh)
            time.sleep(0.5)
            if on_tick is not None:
                on_tick()
            for name, (proc, fh) in list(running.items()):
                if proc.poll() is None:
                    continue
                fh.close()
                del running[name]
                bar.update(1)
                if proc.returncode != 0:
                    log_file = logs / _log_name(name)
                    tail = log_file.read_text().strip().splitlines()[-1:] or ["(no output)"]
                    raise RunFailedError(f"{name} failed (exit {proc.returncode}): {tail[0]} (log: {log_file})")
    finally:
        for proc, fh in running.values():  # stopped or failed: the others end too (they resume later)
            proc.terminate()
            proc.wait()
            fh.close()


def refuse_run_options(parser: argparse.ArgumentParser, prog: str, given: dict[str, object]) -> None:
    """For a driver's ``--report``, which runs nothing: exit 2 with one line naming every option of
    ``given`` (option name -> whether it was given) that only a run can use."""
    named = [opt for opt, value in given.items() if value]
    if named:
        parser.exit(2, f"{prog}: error: --report runs nothing, so {', '.join(named)} cannot apply\n")


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def run_command(prog: str, call: Callable[[], Path]) -> None:
    """Run ``call`` (which returns a report's path) as the command ``prog``: a SIGTERM stops it (and
    its runs, which resume later) like Ctrl-C; a bad argument or run directory exits 2 and a failed
    run 1, each with one line on stderr; a stop exits 130; otherwise print the report and its path."""
    signal.signal(signal.SIGTERM, _interrupt)  # a terminated command stops its runs too
    try:
        report = call()
    except (ValueError, FleetRLError, RuntimeError) as err:  # a full disk (WriteError) too
        print(f"{prog}: error: {err}", file=sys.stderr)
        sys.exit(1 if isinstance(err, RuntimeError) else 2)
    except KeyboardInterrupt:
        print(f"{prog}: stopped; rerun the same command to continue", file=sys.stderr)
        sys.exit(130)
    print(report.read_text())
    print(report)
