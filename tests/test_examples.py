"""Every script under ``examples/`` runs, at a tiny size, as a user would run it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(script: str, *args: str, cwd: Path | None = None) -> str:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / script), *args], capture_output=True, text=True, timeout=600, cwd=cwd
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


def test_kernel_in_a_plain_gpytorch_model_learns_a_high_correlation():
    out = _run("kernel_in_gpytorch.py", "--iterations", "50", "--n", "40")
    corr = float(out.split("C[0, 1] = ")[1].split()[0])
    assert 0.8 < corr <= 1.0


def test_custom_fleet_builds_the_members_and_learns():
    out = _run("custom_fleet.py", "--episodes", "1", "--iterations", "2", "--horizon", "8")
    assert "members: [(0.8, 1.0), (1.0, 1.2), (1.6, 1.0)]" in out
    assert "target-only PILCO returns per episode" in out


def test_read_results_reads_a_run(tmp_path):
    run = tmp_path / "run"
    tiny = ["episodes=1", "horizon=5", "optim.iterations=2", "model.fit_iterations=5", "threads=1", "progress=false"]
    command = [sys.executable, str(ROOT / "scripts" / "run.py"), "+experiment=naive", *tiny, f"hydra.run.dir={run}"]
    subprocess.run(command, check=True, capture_output=True, timeout=600)
    out = _run("read_results.py", str(run))
    assert "4 rows; experiments ['naive']; seeds [0]" in out and "agent 0's mean return per episode" in out
