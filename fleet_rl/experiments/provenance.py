"""Which code produced a run: the checkout's git commit, and whether its code differed from it.

A run records the code version of every process that ran part of it (``status.json``'s
``code_versions``), so that a report built from many runs can say whether exactly one version of
the code produced them. It also records the machine of every such process (``machines``: CPU,
the instruction set torch dispatches to, library versions), because the same code, seed and data
round differently on another CPU or library build, and a fit's optimiser carries a last-digit
difference forward; a run resumed elsewhere continues with that machine's rounding.

Only the code counts towards "dirty": the package, its configs (``conf/``), the scripts and
``pyproject.toml``. Result files written into the checkout (``results/``, ``outputs/``) do not.
"""

from __future__ import annotations

import functools
import platform
import subprocess
from importlib import metadata
from pathlib import Path

__all__ = ["CODE_PATHS", "code_version", "machine"]

# the paths, relative to the repository root, whose changes make a checkout "dirty"
CODE_PATHS = ("fleet_rl", "conf", "scripts", "pyproject.toml")

_ROOT = Path(__file__).resolve().parents[2]


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(_ROOT), *args], capture_output=True, text=True, timeout=30, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def _installed() -> str:
    """The installed distribution's version, where there is no checkout to name."""
    try:
        return f"fleet_rl {metadata.version('fleet_rl')} (installed)"
    except metadata.PackageNotFoundError:
        return "unknown"


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """The commit of the checkout that holds this package (40 hex digits), with ``+dirty`` appended
    where a tracked or untracked file under :data:`CODE_PATHS` differs from it. Where the package is
    not in a git checkout (e.g. installed from a wheel), its installed version, as
    ``"fleet_rl 0.1.0 (installed)"``; ``"unknown"`` for a source tree that git cannot name (or an
    installed package without metadata). Computed once per process."""
    if not (_ROOT / "pyproject.toml").is_file() or not (_ROOT / "conf").is_dir():
        return _installed()  # an installed package: the directory above it is not its checkout
    commit = _git("rev-parse", "HEAD")
    if not commit:
        return "unknown"  # a source tree that git cannot name: it may differ from any release
    changed = _git("status", "--porcelain", "--", *CODE_PATHS)
    return commit + ("+dirty" if changed else "")


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


@functools.lru_cache(maxsize=1)
def machine() -> str:
    """One line naming what sets this process's rounding: the CPU model, the instruction set torch's
    CPU kernels dispatch to, and the versions of torch, gpytorch and numpy, e.g.
    ``"AMD EPYC; torch 2.13.0+cpu (AVX2); gpytorch 1.14; numpy 2.3.4"``. Computed once per process."""
    import torch

    def version(name: str) -> str:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "missing"

    capability = torch.backends.cpu.get_cpu_capability()
    return (
        f"{_cpu_model()}; torch {torch.__version__} ({capability}); gpytorch {version('gpytorch')}; "
        f"numpy {version('numpy')}"
    )
