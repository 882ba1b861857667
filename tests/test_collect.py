"""Collecting runs into result CSVs, the figures' tables and paired comparisons, compute time."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from fleet_rl.errors import RunDirectoryError
from fleet_rl.experiments.results import (
    CORRELATION_COLUMNS,
    EPISODE_COLUMNS,
    SELECTION_COLUMNS,
    SWEEP_COLUMNS,
    write_csv,
    write_json,
)
from fleet_rl.reports.collect import collect, compute_time

ROOT = Path(__file__).resolve().parents[1]


def _fixture_sweep(root: Path, seeds=(0, 1, 2), episodes=3):
    """Run directories as a sweep writes them (synthetic numbers)."""
    rng = np.random.default_rng(0)
    runs = {
        "pendulum": ["upper_bound", "naive", "dependent_gp"],
        "cartpole": ["target_only", "all_agents", "most_similar"],
    }
    for env, names in runs.items():
        for name in names:
            for s in seeds:
                rows = []
                for k in range(episodes + 1):
                    for a in [0, 1] if env == "pendulum" else [0]:
                        shared = None if k == 0 or name == "target_only" else ("1" if (k + s) % 3 else "3")
                        rows.append(
                            {"experiment": name, "env": env, "seed": s, "agent": a, "episode": k}
                            | {"return": float(k * 3 + rng.normal()), "predicted_return": None if k == 0 else 1.0}
                            | {"n_train": 40 * k, "shared_with": shared, "correlation": None if k == 0 else 0.9}
                            | {"fit_seconds": 0.1, "policy_seconds": 0.2}
                        )
                run = root / name / f"seed={s}"
                write_csv(run / "episodes.csv", rows, EPISODE_COLUMNS)
                write_json(run / "status.json", {"finished": True})
                if name == "most_similar":  # the models that chose: the target's row of C over all five
                    c = np.eye(5)
                    c[0, 1:] = c[1:, 0] = [0.99, 0.9, 0.8, 0.95]
                    select = {"seed": s, "agents": [0, 1, 2, 3, 4], "coupling": "dependent", "role": "select"}
                    plan = {"seed": s, "agents": [0, 1], "coupling": "dependent", "role": "plan"}
                    matrices = [
                        {**m, "episode": k, "correlation": (c if m is select else c[:2, :2]).tolist()}
                        for k in range(1, episodes + 1)
                        for m in (select, plan)
                    ]
                    write_json(run / "correlation_matrices.json", matrices)
    for s in seeds:
        rows, corr = [], []
        for m in (0.5, 1.0, 2.0):
            for k in range(1, episodes + 1):
                corr.append({"seed": s, "episode": k, "agent_a": 0, "agent_b": 1, "mass_b": m, "correlation": 0.9})
                rows.append({"experiment": "correlation_sweep", "env": "pendulum", "seed": s, "agent": 0, "episode": k})
                rows[-1] |= {"return": 1.0, "mass_b": m}
        run = root / "correlation_sweep" / f"seed={s}"
        write_csv(run / "episodes.csv", rows, EPISODE_COLUMNS + SWEEP_COLUMNS)
        write_csv(run / "correlations.csv", corr, CORRELATION_COLUMNS)


def test_collect_and_plot_scripts_write_the_files(tmp_path):
    _fixture_sweep(tmp_path / "multirun")
    out = tmp_path / "results"
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "collect.py"), str(tmp_path / "multirun"), "--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    pend, cart = pd.read_csv(out / "pendulum.csv"), pd.read_csv(out / "cartpole.csv")
    assert list(pend.columns) == EPISODE_COLUMNS and list(cart.columns) == EPISODE_COLUMNS
    assert set(pend["experiment"]) == {"upper_bound", "naive", "dependent_gp"} and len(pend) == 3 * 3 * 4 * 2
    assert set(cart["experiment"]) == {"target_only", "all_agents", "most_similar"} and len(cart) == 3 * 3 * 4
    corr = pd.read_csv(out / "correlations.csv")
    assert list(corr.columns) == CORRELATION_COLUMNS and len(corr) == 3 * 3 * 3
    sel = pd.read_csv(out / "selection.csv")  # 3 seeds, 3 episodes, 4 candidates; the plan models left out
    assert list(sel.columns) == SELECTION_COLUMNS and len(sel) == 3 * 3 * 4
    assert sel.groupby("agent_b")["correlation"].first().to_dict() == {1: 0.99, 2: 0.9, 3: 0.8, 4: 0.95}

    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "plot.py"), "--results", str(out)], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    for name in ("figure1_pendulum.png", "figure2_correlations.png", "figure3_cartpole.png"):
        assert (out / name).stat().st_size > 1000
    # most_similar shares with agent 1 unless (k + s) % 3 == 0: 6 of 9 learned episodes
    assert "most_similar chose agent 1 in 67% of 9 learned episodes" in r.stdout
    assert "mean over 9 choices: agent 1 0.990 (min 0.990), agent 2 0.900" in r.stdout
    assert "margin of the chosen agent over the next: mean 0.040, min 0.040" in r.stdout
    assert "Upper Bound" not in r.stdout and "upper_bound" in r.stdout
    assert "upper_bound vs naive:" in r.stdout and "paired by seed" in r.stdout


def test_collect_refuses_overlapping_runs(tmp_path):
    _fixture_sweep(tmp_path / "a", seeds=(0,))
    _fixture_sweep(tmp_path / "b", seeds=(0,))
    with pytest.raises(RunDirectoryError, match="runs overlap"):
        collect([tmp_path / "a", tmp_path / "b"], tmp_path / "results")


def test_collect_writes_nothing_when_a_later_table_fails_its_check(tmp_path):
    """Overlapping cart-pole runs stop the collection before the (good) pendulum table is written."""
    _fixture_sweep(tmp_path / "a", seeds=(0,))
    _fixture_sweep(tmp_path / "b", seeds=(1,))
    dup = tmp_path / "b" / "all_agents" / "seed=0"  # a copy of a's seed-0 cart-pole run
    dup.mkdir(parents=True)
    (dup / "episodes.csv").write_bytes((tmp_path / "a" / "all_agents" / "seed=0" / "episodes.csv").read_bytes())
    for name in ("upper_bound", "naive", "dependent_gp"):  # b's pendulum runs away: no pendulum overlap
        for f in (tmp_path / "b" / name / "seed=1").iterdir():
            f.unlink()
        (tmp_path / "b" / name / "seed=1").rmdir()
    with pytest.raises(RunDirectoryError, match="cartpole episodes share their key"):
        collect([tmp_path / "a", tmp_path / "b"], tmp_path / "results")
    assert not (tmp_path / "results").exists()


@pytest.mark.parametrize(
    "file, content, message",
    [
        ("episodes.csv", "a,b\n1,2\n", "episodes.csv cannot be read \\(no column experiment"),
        ("episodes.csv", '"unclosed\n', "episodes.csv cannot be read"),
        ("status.json", "[1, 2]", "status.json cannot be read \\(not a JSON dict\\)"),
        ("status.json", "{bad", "status.json cannot be read"),
        ("correlation_matrices.json", '[{"role": "select", "episode": 1}]', "correlation_matrices.json cannot be read"),
    ],
)
def test_collect_names_a_file_it_cannot_read_in_one_line(tmp_path, file, content, message):
    _fixture_sweep(tmp_path / "multirun", seeds=(0,))
    (tmp_path / "multirun" / "most_similar" / "seed=0" / file).write_text(content)
    with pytest.raises(RunDirectoryError, match=message) as err:
        collect([tmp_path / "multirun"], tmp_path / "results")
    assert "\n" not in str(err.value)
    assert not (tmp_path / "results").exists()


def test_plot_draws_nothing_when_one_of_its_csvs_cannot_be_read(tmp_path):
    _fixture_sweep(tmp_path / "multirun", seeds=(0,))
    out = tmp_path / "results"
    collect([tmp_path / "multirun"], out)
    (out / "cartpole.csv").write_text("a,b\n1,2\n")
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "plot.py"), "--results", str(out)], capture_output=True, text=True
    )
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "cartpole.csv cannot be read" in r.stderr
    assert not list(out.glob("*.png"))


def test_collect_finished_only_leaves_out_running_runs(tmp_path):
    _fixture_sweep(tmp_path / "multirun", seeds=(0, 1))
    write_json(tmp_path / "multirun" / "naive" / "seed=1" / "status.json", {"finished": False})
    collect([tmp_path / "multirun"], tmp_path / "all")
    collect([tmp_path / "multirun"], tmp_path / "done", finished_only=True)
    every, done = pd.read_csv(tmp_path / "all" / "pendulum.csv"), pd.read_csv(tmp_path / "done" / "pendulum.csv")
    assert ((every["experiment"] == "naive") & (every["seed"] == 1)).any()
    assert not ((done["experiment"] == "naive") & (done["seed"] == 1)).any()
    assert len(every) - len(done) == 4 * 2  # that run's 4 episodes of 2 agents


def test_compute_time_counts_a_lockstep_episode_by_its_slowest_fit_and_search(tmp_path):
    def run(name, seconds, mass=None):
        rows = []
        for k in range(3):  # the random episode and two learned ones
            for a, (fit, policy) in enumerate(seconds):
                rows.append({"experiment": name, "env": "pendulum", "seed": 0, "agent": a, "episode": k})
                rows[-1] |= {"return": 1.0, "fit_seconds": 0.0 if k == 0 else fit}
                rows[-1] |= {"policy_seconds": 0.0 if k == 0 else policy}
                if mass is not None:
                    rows[-1]["mass_b"] = mass
        return rows

    root = tmp_path / "runs"
    # a shared policy: both rows carry the one plan's timings; per-agent policies: two searches side
    # by side; the sweep's two masses: two trials in lockstep
    write_csv(root / "naive" / "episodes.csv", run("naive", [(10, 20), (10, 20)]), EPISODE_COLUMNS)
    write_json(root / "naive" / "status.json", {"finished": True})
    write_csv(root / "dependent_gp" / "episodes.csv", run("dependent_gp", [(10, 20), (10, 30)]), EPISODE_COLUMNS)
    sweep = run("correlation_sweep", [(1, 2), (1, 3)], 0.5) + run("correlation_sweep", [(1, 4), (1, 5)], 2.0)
    write_csv(root / "correlation_sweep" / "episodes.csv", sweep, EPISODE_COLUMNS + SWEEP_COLUMNS)
    cache = tmp_path / "cache"
    cache.mkdir()
    for name, policy in (("a.pt", 100.0), ("b.partial", 50.0)):
        rows = [
            {"experiment": "pretrain", "episode": k, "fit_seconds": 1.0 * k, "policy_seconds": policy * k}
            for k in range(2)
        ]
        torch.save({"rows": rows}, cache / name)
    torch.save({"rows": rows}, cache / "a.partial")  # superseded by a.pt: not counted again

    t = compute_time([root], [cache, cache]).set_index("experiment")  # a directory named twice counts once
    hours = (t["hours"] * 3600).round(6).to_dict()
    assert hours == {
        "naive": 2 * (10 + 20),
        "dependent_gp": 2 * (10 + 30),
        "correlation_sweep": 2 * (1 + 5),
        "pretrain": 152.0,
    }
    assert t.loc["naive", "finished"] == 1 and t.loc["dependent_gp", "finished"] == 0
    assert t.loc["correlation_sweep", "episodes"] == 2 and t.loc["pretrain", "runs"] == 2
    assert t.loc["pretrain", "finished"] == 1

    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "compute_time.py"), str(root), "--cache", str(cache)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert "total: 0.08 h over 8 learned episodes" in r.stdout
    with pytest.raises(RunDirectoryError, match="no such cache directory"):
        compute_time([root], [tmp_path / "no_cache"])


def test_summary_gives_no_interval_for_a_single_trial(tmp_path):
    from fleet_rl.reports.plots import summary
    from fleet_rl.reports.stats import ci95

    assert np.isnan(ci95([3.0]))
    assert ci95([1.0, 2.0, 3.0]) == pytest.approx(4.302652729911275 / 3**0.5)  # t(0.975, 2) * sd 1 / sqrt(3)
    rows = [
        {"experiment": "naive", "env": "pendulum", "seed": s, "agent": 0, "episode": k, "return": float(s + k)}
        for s in (0,)
        for k in range(2)
    ]
    write_csv(tmp_path / "pendulum.csv", rows, EPISODE_COLUMNS)
    corr = [{"seed": 0, "episode": 1, "agent_a": 0, "agent_b": 1, "mass_b": 1.5, "correlation": 0.9}]
    write_csv(tmp_path / "correlations.csv", corr, CORRELATION_COLUMNS)
    text = summary(tmp_path)
    assert "0.00±n/a" in text and "1.00±n/a" in text and "±0.00" not in text
    assert text.rstrip().endswith("n/a")  # the correlations' std


def test_paired_comparisons_use_the_seeds_both_experiments_ran():
    from scipy import stats

    from fleet_rl.reports.plots import paired_comparisons, totals

    a_tot, b_tot = [3.0, 5.0, 4.0], [1.0, 2.0, 4.5]
    rows = []
    for name, tot in (("naive", a_tot), ("dependent_gp", b_tot + [9.0])):
        for seed, value in enumerate(tot):
            for episode, r in ((0, 7.0), (1, value / 2), (2, value / 2)):  # episode 0 is not counted
                rows.append({"experiment": name, "seed": seed, "agent": 0, "episode": episode, "return": r})
                rows.append({"experiment": name, "seed": seed, "agent": 1, "episode": episode, "return": 100.0})
    df = pd.DataFrame(rows)
    t = totals(df)
    assert t["naive"].iloc[:3].tolist() == a_tot and np.isnan(t["naive"].iloc[3])
    (row,) = paired_comparisons(df, ["naive", "dependent_gp"]).itertuples()
    assert (row.a, row.b, row.seeds, row.a_higher) == ("naive", "dependent_gp", 3, 2)  # seed 3 ran only one
    assert row.mean_a == pytest.approx(4.0) and row.mean_b == pytest.approx(2.5)
    assert row.p == pytest.approx(stats.ttest_rel(a_tot, b_tot).pvalue)


def _totals_frame(experiment: str, per_seed: dict[int, float]) -> pd.DataFrame:
    """Agent 0 rows whose learned episodes 1 and 2 sum to ``per_seed[seed]`` (episode 0 adds 7)."""
    rows = [
        {"experiment": experiment, "env": "pendulum", "seed": s, "agent": 0, "episode": k, "return": r}
        for s, total in per_seed.items()
        for k, r in ((0, 7.0), (1, total / 2), (2, total / 2))
    ]
    return pd.DataFrame(rows)


def test_compare_sweeps_pairs_the_common_seeds(tmp_path):
    from scipy import stats

    from fleet_rl.reports.plots import compare_sweeps

    a = _totals_frame("dependent_gp", {0: 10.0, 1: 20.0, 2: 30.0, 5: 1.0})
    b = _totals_frame("dependent_gp", {0: 8.0, 1: 21.0, 2: 25.0, 7: 1.0})
    r = compare_sweeps(a, b, "dependent_gp")
    assert (r["seeds"], r["b_lower"]) == (3, 2)
    assert r["mean_a"] == pytest.approx(20.0) and r["mean_b"] == pytest.approx(18.0)
    assert r["p"] == pytest.approx(stats.ttest_rel([10, 20, 30], [8, 21, 25]).pvalue)
    with pytest.raises(ValueError, match="b holds no 'dependent_gp' runs"):
        compare_sweeps(a, _totals_frame("naive", {0: 1.0}), "dependent_gp")

    write_csv(tmp_path / "a.csv", a.to_dict("records"), EPISODE_COLUMNS)
    write_csv(tmp_path / "b.csv", b.to_dict("records"), EPISODE_COLUMNS)
    script = [sys.executable, str(ROOT / "scripts" / "compare.py"), "--a", str(tmp_path / "a.csv")]
    r = subprocess.run(script + ["--b", str(tmp_path / "b.csv")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "3 seeds in common" in r.stdout and "b lower in 2 of 3" in r.stdout
    r = subprocess.run(
        script + ["--b", str(tmp_path / "b.csv"), "--experiment", "naive"], capture_output=True, text=True
    )
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "holds no 'naive' runs" in r.stderr
