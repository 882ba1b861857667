"""fleet_rl's Hydra configs: ``config.yaml`` and the groups ``env/``, ``model/``, ``policy/``,
``optim/``, ``strategy/``, ``scenario/`` and ``experiment/``.

They live at the top of the source tree and install as the package ``fleet_rl.conf``, so that an
installed fleet_rl finds them as the checkout does: Hydra through ``pkg://fleet_rl.conf``
(:data:`SEARCH_PATH`), everything else through :func:`group`.
"""

from __future__ import annotations

from importlib.resources import files

__all__ = ["SEARCH_PATH", "group", "path"]

SEARCH_PATH = "pkg://fleet_rl.conf"  # Hydra's name of this directory


def path(*parts: str):
    """The :class:`~importlib.resources.abc.Traversable` of ``parts`` under the configs (a
    ``pathlib.Path`` when the package is a directory on disk)."""
    return files(__name__).joinpath(*parts)


def group(name: str) -> list[str]:
    """The option names of config group ``name`` (its ``*.yaml`` files without the suffix), sorted."""
    return sorted(e.name[: -len(".yaml")] for e in path(name).iterdir() if e.name.endswith(".yaml"))
