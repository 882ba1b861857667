"""Command line: ``fleet-rl +experiment=NAME [overrides]`` (or ``python scripts/run.py ...``).

Hydra composes ``fleet_rl/conf/config.yaml`` with the overrides (``-m`` sweeps, ``hydra/launcher=joblib``
for local parallel runs) and the results go to the Hydra run directory. A bad config (unknown
experiment, misspelt key, wrong type, bad value) exits with status 2 and one line on stderr,
before any compute (in a sweep, before its first job); set ``HYDRA_FULL_ERROR=1`` for the full traceback instead.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf, open_dict
from omegaconf.errors import OmegaConfBaseException

from fleet_rl.errors import ConfigError, FleetRLError
from fleet_rl.fleet.config import register_configs

__all__ = ["check_command", "check_sweep", "main", "one_line"]

_USER_FULL_ERROR = "FLEET_RL_FULL_ERROR"  # the user's HYDRA_FULL_ERROR, kept for subprocesses (joblib)

register_configs()

# the package's configs (fleet_rl/conf)
CONFIG_DIR = str(Path(__file__).resolve().parents[1] / "conf")


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def _app(cfg: DictConfig) -> None:
    from fleet_rl.fleet.runner import run_experiment

    hc = HydraConfig.get()
    run_dir = Path(hc.runtime.output_dir)
    log_name = f"{hc.job.name}.log"
    started = []

    def before_compute() -> None:
        started.append(True)
        _save_record(run_dir, cfg)

    try:
        run_experiment(cfg, run_dir, before_compute=before_compute)
    except (ValueError, FleetRLError) as err:
        if not started:  # refused: a directory Hydra made for this command goes again
            _remove_if_only_an_empty_log(run_dir, log_name)
        if hc.mode == RunMode.MULTIRUN or os.environ.get(_USER_FULL_ERROR) == "1":
            raise  # the launcher reports the failed job
        _fail(err)


def _remove_if_only_an_empty_log(run_dir: Path, log_name: str) -> None:
    """Remove ``run_dir`` if it holds nothing but an empty ``log_name`` (Hydra's log, opened for
    this job), never anything else: a run that another process holds has its ``run.lock`` there."""
    log_file = run_dir / log_name
    try:
        if [e.name for e in run_dir.iterdir()] != [log_name] or log_file.stat().st_size != 0:
            return
        log_file.unlink()
        run_dir.rmdir()  # fails, and so keeps the directory, if anything appeared meanwhile
    except OSError:
        pass


def _save_record(run_dir: Path, cfg: DictConfig) -> None:
    """Hydra's record of the command in ``run_dir/.hydra`` (``config.yaml``, ``hydra.yaml``,
    ``overrides.yaml``), written once the run has passed its checks, so that a refused command
    leaves an existing run's record as it was (``hydra.output_subdir`` is null in the config)."""
    from fleet_rl.fleet.results import atomic_write_text

    hydra_cfg = HydraConfig.instance().cfg
    out = run_dir / ".hydra"
    out.mkdir(exist_ok=True)
    nodes = {"config.yaml": cfg, "hydra.yaml": hydra_cfg, "overrides.yaml": hydra_cfg.hydra.overrides.task}
    for name, node in nodes.items():
        atomic_write_text(out / name, OmegaConf.to_yaml(node))


def check_command(overrides: list[str]) -> None:
    """Check the run that ``scripts/run.py OVERRIDES`` would start, without starting it: compose its
    configuration and run the checks that :func:`~fleet_rl.fleet.runner.run_experiment` runs before
    any compute (the ``hydra.*`` overrides are left to Hydra). Writes nothing. For launchers, outside
    a running Hydra application (Hydra's compose API needs its global state free).

    Raises:
        ConfigError: one line, for anything that would stop the run as a bad configuration.
    """
    from hydra import compose, initialize_config_dir

    from fleet_rl.fleet.runner import build_plan

    task = [o for o in overrides if not o.lstrip("+~").startswith("hydra.")]
    hydra_config = HydraConfig.instance()
    before = hydra_config.cfg
    try:
        with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
            cfg = compose("config", overrides=task, return_hydra_config=True)
        # values such as the default cache_dir resolve ${hydra:runtime.cwd}, as in a running job
        hydra_config.set_config(cfg)
        with open_dict(cfg):
            del cfg["hydra"]
        build_plan(cfg).close()
    except (ValueError, FleetRLError, HydraException, OmegaConfBaseException) as err:
        raise ConfigError(one_line(err)) from None
    finally:
        hydra_config.cfg = before


def one_line(err: BaseException) -> str:
    """The message of ``err`` and of its causes, on one line."""
    parts, seen = [], set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        text = " ".join(line.strip() for line in str(err).splitlines() if line.strip())
        text = text.split(" Config search path:")[0]  # Hydra's search path after a missing config
        if text and text not in parts:
            parts.append(text)
        err = err.__cause__
    return ": ".join(parts)


def _fail(err: BaseException) -> None:
    print(f"fleet-rl: error: {one_line(err)}", file=sys.stderr)
    sys.exit(2)


_MULTIRUN_FLAGS = ("-m", "--multirun")


def check_sweep(args: list[str]) -> None:
    """Check every job of the sweep that ``scripts/run.py -m ARGS`` would launch, before the first
    one starts: Hydra composes each job's configuration only when it launches that job, so a bad
    value in a later job would otherwise stop the sweep after the earlier ones have run. Checks
    nothing unless ``args`` asks for a multirun of Hydra's basic sweeper with plain overrides
    (any other flag, another ``hydra/sweeper``, ``hydra.sweeper.params`` and ``glob(...)``
    sweeps, which need Hydra's config loader, are left to Hydra). Writes nothing.

    Raises:
        ConfigError: one line naming the first bad job's overrides.
    """
    if not any(a in _MULTIRUN_FLAGS for a in args):
        return
    overrides = [a for a in args if a not in _MULTIRUN_FLAGS]
    if any(a.startswith("-") or a.lstrip("+~").startswith("hydra/sweeper") for a in overrides):
        return
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        batches = BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(overrides), None)
    except HydraException:
        return  # a malformed override: Hydra reports it itself
    for job in (job for batch in batches for job in batch):
        try:
            check_command(job)
        except ConfigError as err:
            raise ConfigError(f"sweep job [{' '.join(job)}]: {err}") from None


def main() -> None:
    """Entry point of ``fleet-rl`` and ``scripts/run.py``."""
    if _USER_FULL_ERROR not in os.environ:
        os.environ[_USER_FULL_ERROR] = os.environ.get("HYDRA_FULL_ERROR", "")
    os.environ["HYDRA_FULL_ERROR"] = "1"  # let Hydra raise config errors, to print them on one line here
    try:
        check_sweep(sys.argv[1:])
        _app()
    except (ValueError, FleetRLError, HydraException, OmegaConfBaseException) as err:
        if os.environ.get(_USER_FULL_ERROR) == "1":
            raise
        _fail(err)
    except (FileExistsError, NotADirectoryError) as err:  # hydra.run.dir names a file
        if os.environ.get(_USER_FULL_ERROR) == "1":
            raise
        _fail(ConfigError(f"the run directory cannot be made: {err}"))


if __name__ == "__main__":
    main()
