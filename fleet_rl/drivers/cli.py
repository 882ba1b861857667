"""Command line: ``fleet-rl +experiment=NAME [overrides]`` (or ``python -m fleet_rl ...``,
``python scripts/run.py ...``), and the drivers ``fleet-rl reproduce ...`` and ``fleet-rl fleet ...``.

Hydra composes ``conf/config.yaml`` (installed as ``fleet_rl.conf``) with the overrides (``-m``
sweeps, ``hydra/launcher=joblib`` for local parallel runs) and the results go to the Hydra run
directory. A bad config (unknown experiment, misspelt key, wrong type, bad value) exits with status
2 and one line on stderr, before any compute (in a sweep, before its first job); set
``HYDRA_FULL_ERROR=1`` for the full traceback instead.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from fleet_rl import conf
from fleet_rl.errors import ConfigError, FleetRLError
from fleet_rl.experiments.compose import check_sweep, one_line  # (and so the config schemas)

__all__ = ["COMMANDS", "main"]

_USER_FULL_ERROR = "FLEET_RL_FULL_ERROR"  # the user's HYDRA_FULL_ERROR, kept for subprocesses (joblib)


# the drivers, by the word that names them on the command line: ``fleet-rl WORD [ARGS]``
COMMANDS = {"reproduce": "fleet_rl.drivers.reproduce", "fleet": "fleet_rl.drivers.fleet_study"}


@hydra.main(version_base="1.3", config_path=conf.SEARCH_PATH, config_name="config")
def _app(cfg: DictConfig) -> None:
    from fleet_rl.experiments.runner import run_experiment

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
    from fleet_rl._files import atomic_write_text

    hydra_cfg = HydraConfig.instance().cfg
    out = run_dir / ".hydra"
    out.mkdir(exist_ok=True)
    nodes = {"config.yaml": cfg, "hydra.yaml": hydra_cfg, "overrides.yaml": hydra_cfg.hydra.overrides.task}
    for name, node in nodes.items():
        atomic_write_text(out / name, OmegaConf.to_yaml(node))


def _fail(err: BaseException) -> None:
    print(f"fleet-rl: error: {one_line(err)}", file=sys.stderr)
    sys.exit(2)


def main() -> None:
    """Entry point of ``fleet-rl``, ``python -m fleet_rl`` and ``scripts/run.py``: a driver's
    word (:data:`COMMANDS`) runs that driver with the rest of the arguments; anything else is an
    experiment's Hydra command line."""
    if len(sys.argv) > 1 and sys.argv[1] in COMMANDS:
        import importlib

        word = sys.argv[1]
        importlib.import_module(COMMANDS[word]).main(sys.argv[2:], prog=f"fleet-rl {word}")
        return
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
