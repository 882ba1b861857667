"""fleet_rl installed from its wheel works without the checkout: configs, the command line, and the
drivers, which launch their runs through the installed package.

The wheel goes (``--no-deps``) into a fresh venv that sees this test environment's packages through
a ``.pth`` line, and runs from a directory outside the checkout.
"""

import csv
import json
import os
import shutil
import site
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VERSION = metadata.version("fleet_rl")  # the installed wheel is built from this tree
TINY = ["episodes=1", "horizon=5", "optim.iterations=2", "model.fit_iterations=3", "progress=false"]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """``(bin directory of a venv holding only the wheel, a working directory outside the checkout)``."""
    tmp = tmp_path_factory.mktemp("wheel")
    source = tmp / "source"  # a copy, so that the build writes nothing into the checkout
    for name in ("fleet_rl", "conf"):
        shutil.copytree(ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp / "dist"), str(source)],
        check=True,
        capture_output=True,
    )
    (wheel,) = (tmp / "dist").glob("fleet_rl-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, capture_output=True)
    py = venv / "bin" / "python"
    purelib = subprocess.run(
        [py, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], check=True, capture_output=True, text=True
    ).stdout.strip()
    # this environment's packages (torch, gpytorch, hydra, ...), after the venv's own
    Path(purelib, "test_env.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    subprocess.run([py, "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)], check=True)
    work = tmp / "elsewhere"
    work.mkdir()
    return venv / "bin", work


def _run(installed, *args, timeout=600):
    bin_dir, work = installed
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    return subprocess.run(list(args), cwd=work, env=env, capture_output=True, text=True, timeout=timeout)


def test_the_wheel_is_what_runs_and_ships_its_configs(installed):
    bin_dir, _ = installed
    out = _run(
        installed,
        str(bin_dir / "python"),
        "-c",
        "import fleet_rl, fleet_rl.conf as c; print(fleet_rl.__file__); print(c.group('experiment'))",
    )
    assert out.returncode == 0, out.stderr
    where, groups = out.stdout.splitlines()
    assert str(bin_dir.parent) in where and str(ROOT) not in where
    assert "dependent_gp" in groups and "fleet" in groups


def test_an_experiment_runs_from_the_installed_command(installed):
    out = _run(installed, "fleet-rl", "+experiment=naive", *TINY, "threads=1", "hydra.run.dir=run")
    assert out.returncode == 0, out.stderr[-2000:]
    run = installed[1] / "run"
    rows = list(csv.DictReader((run / "episodes.csv").open()))
    assert {r["episode"] for r in rows} == {"0", "1"}
    # no checkout to name: the installed version
    assert json.loads((run / "status.json").read_text())["code_versions"] == [f"fleet_rl {VERSION} (installed)"]
    bad = _run(installed, "fleet-rl", "+experiment=nope")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "experiment/nope" in bad.stderr


def test_reproduce_quick_runs_from_the_installed_command(installed):
    """``fleet-rl reproduce --quick`` (one figure, one trial, a tinier budget) launches its runs
    through the installed package and writes its report."""
    out = _run(
        installed, "fleet-rl", "reproduce", "--quick", "--trials", "1", "--figure", "Figure 1", "--out", "repro", *TINY
    )
    assert out.returncode == 0, out.stderr[-2000:]
    repro = installed[1] / "repro"
    assert (repro / "claims.md").is_file() and (repro / "pendulum.csv").is_file()
    record = json.loads((repro / "reproduction.json").read_text())
    assert record["command"].startswith("fleet-rl reproduce --quick")
