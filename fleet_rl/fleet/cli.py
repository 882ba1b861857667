"""Command line: ``fleet-rl +experiment=NAME [overrides]`` (or ``python scripts/run.py ...``).

Hydra composes ``fleet_rl/conf/config.yaml`` with the overrides (``-m`` sweeps, ``hydra/launcher=joblib``
for local parallel runs) and the results go to the Hydra run directory. A bad config (unknown
experiment, misspelt key, wrong type, bad value) exits with status 2 and one line on stderr,
before any compute; set ``HYDRA_FULL_ERROR=1`` for the full traceback instead.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException
from hydra.types import RunMode
from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException

from fleet_rl.errors import FleetRLError
from fleet_rl.fleet.config import register_configs

__all__ = ["main", "one_line"]

_USER_FULL_ERROR = "FLEET_RL_FULL_ERROR"  # the user's HYDRA_FULL_ERROR, kept for subprocesses (joblib)

register_configs()

# the package's configs (fleet_rl/conf)
CONFIG_DIR = str(Path(__file__).resolve().parents[1] / "conf")


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def _app(cfg: DictConfig) -> None:
    from fleet_rl.fleet.runner import run_experiment

    hc = HydraConfig.get()
    try:
        run_experiment(cfg, Path(hc.runtime.output_dir))
    except (ValueError, FleetRLError) as err:
        if hc.mode == RunMode.MULTIRUN or os.environ.get(_USER_FULL_ERROR) == "1":
            raise  # the launcher reports the failed job
        _fail(err)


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


def main() -> None:
    """Entry point of ``fleet-rl`` and ``scripts/run.py``."""
    if _USER_FULL_ERROR not in os.environ:
        os.environ[_USER_FULL_ERROR] = os.environ.get("HYDRA_FULL_ERROR", "")
    os.environ["HYDRA_FULL_ERROR"] = "1"  # let Hydra raise config errors, to print them on one line here
    try:
        _app()
    except (ValueError, FleetRLError, HydraException, OmegaConfBaseException) as err:
        if os.environ.get(_USER_FULL_ERROR) == "1":
            raise
        _fail(err)


if __name__ == "__main__":
    main()
