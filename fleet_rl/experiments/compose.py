"""A command's configuration, composed and checked without running it; errors on one line.

The drivers check every run they will launch (:func:`check_command`), and ``fleet-rl -m`` checks
every job of a sweep (:func:`check_sweep`), before the first one starts: a bad value in a later
job would otherwise stop the sweep after the earlier ones have run.
"""

from __future__ import annotations

from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException
from omegaconf import open_dict
from omegaconf.errors import OmegaConfBaseException

from fleet_rl import conf
from fleet_rl.errors import ConfigError, FleetRLError
from fleet_rl.experiments import config as _schemas  # noqa: F401  (registers the config schemas)

__all__ = ["check_command", "check_sweep", "compose_config", "one_line"]


def compose_config(overrides: list[str]):
    """The configuration that ``fleet-rl OVERRIDES`` runs, Hydra's node (``hydra``) removed; the
    ``hydra.*`` overrides are left out. Outside a running Hydra application (Hydra's compose API
    needs its global state free); values such as the default ``cache_dir`` resolve
    ``${hydra:runtime.cwd}`` as in a running job while the returned node is in use.
    """
    from hydra import compose, initialize_config_module

    task = [o for o in overrides if not o.lstrip("+~").startswith("hydra.")]
    with initialize_config_module(config_module=conf.__name__, version_base="1.3"):
        cfg = compose("config", overrides=task, return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg


def check_command(overrides: list[str]) -> None:
    """Check the run that ``fleet-rl OVERRIDES`` would start, without starting it: compose its
    configuration and run the checks that :func:`~fleet_rl.experiments.runner.run_experiment` runs before
    any compute (the ``hydra.*`` overrides are left to Hydra). Writes nothing. For launchers, outside
    a running Hydra application (Hydra's compose API needs its global state free).

    Raises:
        ConfigError: one line, for anything that would stop the run as a bad configuration.
    """
    from fleet_rl.experiments.runner import build_plan

    hydra_config = HydraConfig.instance()
    before = hydra_config.cfg
    try:
        build_plan(compose_config(overrides)).close()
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


_MULTIRUN_FLAGS = ("-m", "--multirun")


def check_sweep(args: list[str]) -> None:
    """Check every job of the sweep that ``fleet-rl -m ARGS`` would launch, before the first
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
