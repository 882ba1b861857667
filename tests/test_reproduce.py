"""The reproduction command (``scripts/reproduce.py``) at a tiny budget, and the claims report's rules."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fleet_rl.errors import RunDirectoryError
from fleet_rl.experiments.provenance import machine
from fleet_rl.experiments.results import EPISODE_COLUMNS
from fleet_rl.reports.claims import claims_report

ROOT = Path(__file__).resolve().parents[1]
REPRODUCE = [sys.executable, str(ROOT / "scripts" / "reproduce.py")]
# the quick preset cut further: one trial, one learned episode of 5 steps
TINY = [
    "--quick",
    "--trials",
    "1",
    "episodes=1",
    "horizon=5",
    "optim.iterations=2",
    "model.fit_iterations=5",
    "pretrain.episodes=1",
    "pretrain.iterations=1",
    "optim.compile=false",
]


def _env() -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    env.pop("HYDRA_FULL_ERROR", None)
    return env


def _reproduce(out: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [*REPRODUCE, *TINY, "--out", str(out), *args]
    return subprocess.run(cmd, cwd=out.parent, env=_env(), capture_output=True, text=True, timeout=600)


def test_quick_preset_runs_every_figure_collects_and_reports_and_a_rerun_skips(tmp_path):
    out = tmp_path / "repro"
    first = _reproduce(out)
    assert first.returncode == 0, first.stderr[-2000:]
    for name in ("pendulum.csv", "cartpole.csv", "correlations.csv", "claims.md", "reproduction.json"):
        assert (out / name).exists(), name
    for png in ("figure1_pendulum.png", "figure2_correlations.png", "figure3_cartpole.png"):
        assert (out / png).stat().st_size > 0
    claims = (out / "claims.md").read_text()
    for claim in ("(1) Figure 1", "(2) Figure 2", "(3) Figure 3", "(4) Figure 3"):
        row = next(line for line in claims.splitlines() if line.startswith(f"| {claim}"))
        assert "not run" not in row and any(v in row for v in ("**holds**", "**partly holds**", "**fails**")), row
    assert "Produced by one code version" in claims
    record = json.loads((out / "reproduction.json").read_text())
    assert list(record["figures"]) == ["Figure 1", "Figure 2", "Figure 3"]
    assert all(f["wall_seconds"] > 0 for f in record["figures"].values())
    pendulum = pd.read_csv(out / "pendulum.csv")
    assert set(pendulum["experiment"]) == {"upper_bound", "naive", "dependent_gp"}
    assert sorted(pd.read_csv(out / "correlations.csv")["mass_b"].unique()) == [0.5, 1.0, 2.0]
    status = json.loads((out / "runs" / "naive" / "status.json").read_text())
    assert status["finished"] and len(status["code_versions"]) == 1
    assert status["machines"] == [machine()]  # where it ran, whose rounding its rows carry

    before = {p: (out / p).read_bytes() for p in ("pendulum.csv", "cartpole.csv", "correlations.csv")}
    again = _reproduce(out)
    assert again.returncode == 0, again.stderr[-2000:]
    assert {p: (out / p).read_bytes() for p in before} == before  # finished runs are skipped, not rerun
    assert "already finished" in (out / "logs" / "naive.txt").read_text()
    # the finished figures' wall times are the time their runs computed, not grown by the check
    assert json.loads((out / "reproduction.json").read_text())["figures"] == record["figures"]

    # --report while Figure 3's runs go on: only the finished runs, no stale cart-pole files
    for name in ("all_agents", "most_similar", "target_only"):
        status = out / "runs" / name / "status.json"
        status.write_text(json.dumps(json.loads(status.read_text()) | {"finished": False}))
    logs = {p: p.read_bytes() for p in (out / "logs").iterdir()}
    part = subprocess.run(
        [*REPRODUCE, "--report", "--out", str(out)], cwd=out.parent, env=_env(), capture_output=True, text=True
    )
    assert part.returncode == 0, part.stderr[-2000:]
    assert {p: p.read_bytes() for p in (out / "logs").iterdir()} == logs  # nothing ran
    assert not (out / "cartpole.csv").exists() and not (out / "figure3_cartpole.png").exists()
    assert (out / "pendulum.csv").read_bytes() == before["pendulum.csv"]
    claims = (out / "claims.md").read_text()
    assert "left out until they finish): all_agents, most_similar, target_only" in claims
    assert "| (3) Figure 3" in claims and claims.count("| not run |") == 2
    assert "min so far (not finished) |" in claims.split("| Figure 3 |")[1].splitlines()[0]


def test_bad_arguments_get_one_line_before_any_run(tmp_path):
    for args, expected in (
        (["--trials", "0"], "trials and jobs must be at least 1"),
        (["--jobs", "0"], "trials and jobs must be at least 1"),
    ):
        r = subprocess.run([*REPRODUCE, "--out", str(tmp_path / "x"), *args], capture_output=True, text=True)
        assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and expected in r.stderr, r.stderr
        assert not (tmp_path / "x" / "runs").exists()
    r = subprocess.run([*REPRODUCE, "--figure", "Figure 9"], capture_output=True, text=True)
    assert r.returncode == 2 and "invalid choice" in r.stderr
    r = subprocess.run(
        [*REPRODUCE, "--report", "--trials", "2", "--out", str(tmp_path / "x")], capture_output=True, text=True
    )
    assert r.returncode == 2 and r.stderr.strip() == "reproduce: error: --report runs nothing, so --trials cannot apply"
    r = subprocess.run([*REPRODUCE, "--report", "--out", str(tmp_path / "none")], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "holds no runs directory" in r.stderr
    assert not (tmp_path / "none").exists()
    for override, expected in (("episodes=abc", "could not be converted to Integer"), ("horizon=0", "horizon must be")):
        r = subprocess.run(
            [*REPRODUCE, "--out", str(tmp_path / "bad"), "--figure", "Figure 1", override],
            capture_output=True,
            text=True,
        )
        assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and expected in r.stderr, r.stderr
        assert not (tmp_path / "bad").exists()  # checked before anything is written


def test_an_unfinished_run_of_another_code_version_stops_the_command_before_any_run(tmp_path):
    """Continuing a run that another code version started would make the reproduction one of
    several versions: one line, naming the version and the way out, and nothing runs."""
    out = tmp_path / "repro"
    run = out / "runs" / "naive"
    run.mkdir(parents=True)
    status = {"finished": False, "config_hash": "ab" * 32, "code_versions": ["0123456789abcdef" * 2 + "01234567"]}
    (run / "status.json").write_text(json.dumps(status))
    r = subprocess.run([*REPRODUCE, "--figure", "Figure 1", "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0, r.stderr
    assert "was started by code version 0123456789abcdef" in r.stderr and "--mixed-versions" in r.stderr
    assert "git worktree add DIR 0123456789ab" in r.stderr
    assert not (out / "logs").exists() and sorted(p.name for p in run.iterdir()) == ["status.json"]


def _frame(experiment: str, env: str, totals: list[float], shared: str | None = None, first: int = 0) -> pd.DataFrame:
    rows = []
    for seed, total in enumerate(totals, start=first):
        for episode in range(3):
            ret = 0.0 if episode == 0 else total / 2
            rows.append(
                dict(experiment=experiment, env=env, seed=seed, agent=0, episode=episode, **{"return": ret})
                | dict(shared_with=None if episode == 0 else shared)
            )
    return pd.DataFrame(rows).reindex(columns=EPISODE_COLUMNS)


def _write(results: Path, frames: list[pd.DataFrame], name: str) -> None:
    pd.concat(frames).to_csv(results / name, index=False)


def test_claims_follow_the_stated_rules(tmp_path):
    """Clear effects give **holds**; no effect gives **fails**; the numbers are the data's."""
    rng = np.random.default_rng(0)
    results = tmp_path / "results"
    (results / "runs" / "a").mkdir(parents=True)
    (results / "runs" / "a" / "episodes.csv").write_text("experiment\n")
    (results / "runs" / "a" / "status.json").write_text(
        json.dumps({"finished": True, "config_hash": "ab" * 32, "code_versions": ["c0ffee"]})
    )
    base = 20 + rng.normal(0, 1, 10)
    _write(
        results,
        [
            _frame("upper_bound", "pendulum", base + 11 + rng.normal(0, 0.5, 10)),
            _frame("dependent_gp", "pendulum", base + 10),
            _frame("naive", "pendulum", base + rng.normal(0, 0.5, 10)),
        ],
        "pendulum.csv",
    )
    masses = [0.5, 1.0, 2.0]
    corr = [
        dict(seed=s, episode=2, agent_a=0, agent_b=1, mass_b=m, correlation=1 - 0.05 * abs(m - 1) + 0.001 * s)
        for s in range(10)
        for m in masses
    ]
    pd.DataFrame(corr).to_csv(results / "correlations.csv", index=False)
    _write(
        results,
        [
            _frame("target_only", "cartpole", base),
            _frame("most_similar", "cartpole", base + rng.normal(0, 0.5, 10), shared="2"),  # no faster; never agent 1
            _frame("all_agents", "cartpole", base - 15 + rng.normal(0, 0.5, 10)),
        ],
        "cartpole.csv",
    )
    text = claims_report(results, results / "runs")
    rows = {line.split("|")[1].strip()[:3]: line for line in text.splitlines() if line.startswith("| (")}
    assert rows["(1)"].endswith("**holds** |"), rows["(1)"]
    assert rows["(2)"].endswith("**holds** |"), rows["(2)"]
    assert rows["(3)"].endswith("**fails** |") and "0 of 20" in rows["(3)"], rows["(3)"]
    assert rows["(4)"].endswith("**partly holds** |"), rows["(4)"]  # all agents slowest, most similar not faster
    assert "Produced by one code version: `c0ffee`" in text
    assert f"dependent GPs {(base + 10).mean():.2f}" in rows["(1)"]


def test_a_split_experiment_runs_consecutive_blocks_of_the_seeds():
    from fleet_rl.drivers.reproduce import _runs

    assert _runs("correlation_sweep", 10) == [
        ("correlation_sweep/seeds_0-4", 0, 5),
        ("correlation_sweep/seeds_5-9", 5, 5),
    ]
    assert _runs("correlation_sweep", 3) == [
        ("correlation_sweep/seeds_0-1", 0, 2),
        ("correlation_sweep/seeds_2-2", 2, 1),
    ]
    assert _runs("correlation_sweep", 1) == [("correlation_sweep", 0, 1)]
    assert _runs("naive", 10) == [("naive", 0, 10)]


def _figure3_runs(root: Path, first: int, diffs, rng) -> None:
    """Figure 3's collected ``cartpole.csv`` and one finished run below ``root``: seeds ``first ...``,
    most similar ahead of target-only by ``diffs`` (one per trial), all agents far behind."""
    (root / "runs" / "most_similar").mkdir(parents=True)
    (root / "runs" / "most_similar" / "episodes.csv").write_text("experiment\n")
    (root / "runs" / "most_similar" / "status.json").write_text(
        json.dumps({"finished": True, "config_hash": "cd" * 32, "code_versions": ["c0ffee"]})
    )
    base = 20 + rng.normal(0, 1, len(diffs))
    _write(
        root,
        [
            _frame("target_only", "cartpole", base, first=first),
            _frame("most_similar", "cartpole", base + np.asarray(diffs), shared="1", first=first),
            _frame("all_agents", "cartpole", base - 15, first=first),
        ],
        "cartpole.csv",
    )


def test_claim_4_is_judged_again_on_the_further_seeds_with_its_detectable_difference(tmp_path):
    """A lead of 1 with a spread of 1.5: 10 trials do not separate it from noise, 30 do. Two
    verdicts, each with the difference its own trials detect at 80% power; the further runs join
    the provenance."""
    rng = np.random.default_rng(1)
    lead = 1.0 + rng.normal(0, 1.5, 30)
    lead[:10] -= lead[:10].mean() - 0.5  # the first ten: a mean lead of 0.5, too small for them
    out, more = tmp_path / "reproduction", tmp_path / "figure3_seeds_10-29"
    _figure3_runs(out, 0, lead[:10], rng)
    _figure3_runs(more, 10, lead[10:], rng)
    text = claims_report(out, out / "runs", more=[more])
    rows = [line for line in text.splitlines() if line.startswith("| (4)")]
    assert len(rows) == 2, rows
    assert "(mean ± 95% CI, 10 trials)" in rows[0] and "on all 30 trials |" in rows[1]
    assert "(mean ± 95% CI, 30 trials)" in rows[1]
    assert rows[0].endswith("**partly holds** |"), rows[0]  # all agents slowest; most similar not significantly faster
    assert rows[1].endswith("**holds** |"), rows[1]
    detect = [float(r.split("at 80% power: ")[1].split(")")[0]) for r in rows]
    assert detect[1] < detect[0]  # more trials detect a smaller difference
    assert "`figure3_seeds_10-29/most_similar`" in text and "Produced by one code version: `c0ffee`" in text
    assert "Further trials of Figure 3 in `figure3_seeds_10-29`: no record of how it ran." in text


def test_further_trials_that_do_not_fit_the_reproductions_are_refused(tmp_path):
    """Repeated seeds, trials of another length, a directory without Figure 3 trials or without
    its collected CSV: each a one-line error naming the directory."""
    rng = np.random.default_rng(2)
    out, more = tmp_path / "reproduction", tmp_path / "more"
    _figure3_runs(out, 0, np.ones(10), rng)
    _figure3_runs(more, 5, np.ones(10), rng)
    with pytest.raises(
        RunDirectoryError, match="seed=5, .*: the added trials repeat a seed; each directory must hold other seeds"
    ):
        claims_report(out, out / "runs", more=[more])
    rows = pd.read_csv(more / "cartpole.csv")
    rows["seed"] += 10
    rows[rows["episode"] < 2].to_csv(more / "cartpole.csv", index=False)  # one learned episode, not two
    with pytest.raises(RunDirectoryError, match=r"end at learned episode\(s\) \[1\], the reproduction's at \[2\]"):
        claims_report(out, out / "runs", more=[more])
    rows.assign(experiment="naive").to_csv(more / "cartpole.csv", index=False)
    with pytest.raises(RunDirectoryError, match="holds no Figure 3 trials"):
        claims_report(out, out / "runs", more=[more])
    (more / "cartpole.csv").unlink()
    with pytest.raises(RunDirectoryError, match="holds no cartpole.csv"):
        claims_report(out, out / "runs", more=[more])


def test_a_seed_override_starts_every_run_there():
    """``seed=K`` starts the seeds of every run (the split blocks' too) at K."""
    from fleet_rl.drivers.reproduce import _first_seed, _runs

    assert _runs("correlation_sweep", 10, 10) == [
        ("correlation_sweep/seeds_10-14", 10, 5),
        ("correlation_sweep/seeds_15-19", 15, 5),
    ]
    assert _runs("most_similar", 20, 10) == [("most_similar", 10, 20)]
    assert _first_seed("seed=10") == 10
    for bad in ("seed=-1", "seed=abc", "seed=", "seed=³"):
        with pytest.raises(ValueError, match="non-negative integer"):
            _first_seed(bad)


def test_seeds_trials_and_further_directories_are_checked_before_any_run(tmp_path):
    """``++seed=K`` or ``trials=N`` among the overrides, and a ``--more-seeds`` directory without
    runs, the output directory itself or two of one name, stop the command before it writes."""
    from fleet_rl.drivers.reproduce import reproduce

    out = tmp_path / "out"
    for bad in ("++seed=5", "+seed=5", "trials=3"):
        with pytest.raises(ValueError, match="give the first seed as seed=K"):
            reproduce(out, overrides=[bad], figures=["Figure 1"])
    with pytest.raises(RunDirectoryError, match="holds no runs directory"):
        reproduce(out, figures=["Figure 1"], more=[tmp_path / "missing"])
    (out / "runs").mkdir(parents=True)
    with pytest.raises(RunDirectoryError, match="is the output directory itself"):
        reproduce(out, figures=["Figure 1"], more=[out])
    for d in (tmp_path / "a" / "more", tmp_path / "b" / "more"):
        (d / "runs").mkdir(parents=True)
    with pytest.raises(RunDirectoryError, match="need different names"):
        reproduce(out, figures=["Figure 1"], more=[tmp_path / "a" / "more", tmp_path / "b" / "more"])
    assert sorted(p.name for p in out.iterdir()) == ["runs"]  # nothing written
    r = subprocess.run(
        [*REPRODUCE, "--report", "--out", str(out), "--more-seeds", str(tmp_path / "missing")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0, r.stderr


def test_mean_table_counts_rows_and_leaves_nans_out_of_the_mean():
    from fleet_rl.reports.stats import ci95, mean_table

    df = pd.DataFrame({"g": ["a", "a", "a", "b"], "v": [1.0, 3.0, np.nan, 5.0]})
    t = mean_table(df, ["g"], "v")
    assert t["g"].tolist() == ["a", "b"] and t["n"].tolist() == [3, 1]
    assert t["mean"].tolist() == [2.0, 5.0]
    assert t["ci95"].iloc[0] == pytest.approx(ci95([1.0, 3.0])) and np.isnan(t["ci95"].iloc[1])


def test_the_record_gives_each_figure_its_wall_time_its_state_and_its_note(tmp_path):
    runs = tmp_path / "runs"
    for name, finished in (("naive", True), ("target_only", False)):
        (runs / name).mkdir(parents=True)
        (runs / name / "episodes.csv").write_text("experiment\n")
        (runs / name / "status.json").write_text(json.dumps({"finished": finished, "code_versions": ["c0ffee"]}))
    record = {
        "command": "python scripts/reproduce.py",
        "jobs": 2,
        "figures": {
            "Figure 1": {"experiments": ["naive"], "wall_seconds": 600.0, "note": "5 more minutes unrecorded"},
            "Figure 3": {"experiments": ["target_only"], "wall_seconds": 120.0},
        },
    }
    text = claims_report(tmp_path, runs, record)
    assert "| Figure 1 | naive | 10.0 min |" in text
    assert "| Figure 3 | target_only | 2.0 min so far (not finished) |" in text
    assert "12.0 min in all" in text and "\nFigure 1: 5 more minutes unrecorded\n" in text
    assert "**Unfinished runs** (their rows so far are included): target_only." in text


def test_the_wall_time_record_is_saved_while_the_runs_go_on(tmp_path):
    from fleet_rl.drivers.jobs import run_commands, timed_record

    path = tmp_path / "record.json"
    record = {"figures": {"Figure 1": {"wall_seconds": 5.0}}}
    entry = record["figures"]["Figure 1"]
    seen = []

    def tick_and_look():
        tick()
        if path.exists():
            seen.append(json.loads(path.read_text())["figures"]["Figure 1"]["wall_seconds"])

    sleeper = {"a": [sys.executable, "-c", "import time; time.sleep(1.5)"]}
    with timed_record(entry, record, path, every=0.0) as tick:
        run_commands(["a"], sleeper, tmp_path / "logs", 1, _NoBar(), on_tick=tick_and_look)
    # saved while the command ran (a kill then would keep it), growing from the earlier total
    assert seen and all(5.0 < s for s in seen) and seen == sorted(seen)
    assert json.loads(path.read_text())["figures"]["Figure 1"]["wall_seconds"] >= 5.0 + 1.5


class _NoBar:
    def update(self, n: int) -> None:
        pass
