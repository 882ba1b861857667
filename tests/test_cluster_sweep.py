"""The cluster path: a two-job sweep through submitit's real local executor (``hydra/launcher=submitit_local``).

``submitit_slurm`` submits the same jobs to Slurm; the local executor runs them as separate
processes through submitit's own pickling and job files, so this exercises everything but the
scheduler.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
TINY = ["episodes=1", "horizon=5", "optim.iterations=2", "model.fit_iterations=5", "threads=1", "progress=false"]


def test_a_two_job_sweep_through_submitit_local_writes_both_runs(tmp_path):
    command = [
        sys.executable,
        str(ROOT / "scripts" / "run.py"),
        "-m",
        "+experiment=target_only",
        "env=pendulum",
        *TINY,
        "seed=0,1",
        "hydra/launcher=submitit_local",
        "hydra.launcher.timeout_min=10",
        f"hydra.sweep.dir={tmp_path}",
    ]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    runs = sorted(tmp_path.rglob("episodes.csv"))
    assert len(runs) == 2
    seeds = sorted(int(pd.read_csv(r)["seed"].iloc[0]) for r in runs)
    assert seeds == [0, 1]
    for r in runs:
        rows = pd.read_csv(r)
        assert rows["episode"].tolist() == [0, 1] and (rows["experiment"] == "target_only").all()
    assert any(tmp_path.rglob("*_submitted.pkl")) or any(tmp_path.rglob(".submitit"))  # submitit's own job files
