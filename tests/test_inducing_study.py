"""Smoke test of ``scripts/inducing_study.py`` on a tiny fleet run: it checks that the study runs
and prints a line per member and inducing count, not its numbers."""

import re
import subprocess
import sys
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
NUMBER = r"[0-9]+\.[0-9]+"


def test_inducing_study_searches_through_each_inducing_count(tmp_path):
    tiny = ["fleet.size=3", "episodes=1", "horizon=6", "optim.iterations=2", "optim.restarts=0"]
    tiny += ["model.fit_iterations=3", "threads=1", "progress=false"]
    run = [sys.executable, str(SCRIPTS / "run.py"), "+experiment=fleet", *tiny, f"hydra.run.dir={tmp_path}"]
    subprocess.run(run, capture_output=True, text=True, check=True, timeout=900)
    study = [sys.executable, str(SCRIPTS / "inducing_study.py"), "--run", str(tmp_path), "--agents", "0", "2"]
    study += ["--m", "5", "3"]
    out = subprocess.run(study, capture_output=True, text=True, check=True, timeout=600).stdout
    value = rf"-?{NUMBER}"
    for member in (0, 2):
        for m in (5, 3):
            assert re.search(
                rf"member {member}, searched with M={m}: V {value} \(.*\); V under exact {value}, M=5 {value}, "
                rf"M=3 {value}, M=5 seed 1 {value}, M=5 seed 2 {value}; in the environment {value} ± {value}",
                out,
            ), out
