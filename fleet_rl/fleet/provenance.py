"""Which code produced a run: the checkout's git commit, and whether its code differed from it.

A run records the code version of every process that ran part of it (``status.json``'s
``code_versions``), so that a report built from many runs can say whether exactly one version of
the code produced them. Only the code counts towards "dirty": the package (its configs
included), the scripts and ``pyproject.toml``. Result files written into the checkout (``results/``,
``outputs/``) do not.
"""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

__all__ = ["CODE_PATHS", "code_version"]

# the paths, relative to the repository root, whose changes make a checkout "dirty"
CODE_PATHS = ("fleet_rl", "scripts", "pyproject.toml")

_ROOT = Path(__file__).resolve().parents[2]


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(_ROOT), *args], capture_output=True, text=True, timeout=30, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """The commit of the checkout that holds this package (40 hex digits), with ``+dirty`` appended
    where a tracked or untracked file under :data:`CODE_PATHS` differs from it; ``"unknown"`` where
    the package is not in a git checkout (e.g. installed from a wheel). Computed once per process."""
    commit = _git("rev-parse", "HEAD")
    if not commit:
        return "unknown"
    changed = _git("status", "--porcelain", "--", *CODE_PATHS)
    return commit + ("+dirty" if changed else "")
