"""Configs, sharing, result files, collect and plot (fast: no learning)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from hydra import compose, initialize_config_dir

from fleet_rl.errors import RunDirectoryError
from fleet_rl.fleet.cli import CONFIG_DIR, one_line
from fleet_rl.fleet.collect import collect, compute_time
from fleet_rl.fleet.config import EXPERIMENTS
from fleet_rl.fleet.results import (
    CORRELATION_COLUMNS,
    EPISODE_COLUMNS,
    SELECTION_COLUMNS,
    SWEEP_COLUMNS,
    write_csv,
    write_json,
)
from fleet_rl.fleet.sharing import most_similar

ROOT = Path(__file__).resolve().parents[1]


def _compose(*overrides):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose("config", overrides=list(overrides))


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_every_experiment_composes(name):
    cfg = _compose(f"+experiment={name}")
    assert cfg.experiment.name == name
    assert (cfg.seed, cfg.episodes, cfg.horizon) == (0, 7, 40)
    assert cfg.optim.iterations > 0


def test_experiment_settings():
    upper, naive, dep = (_compose(f"+experiment={n}") for n in ("upper_bound", "naive", "dependent_gp"))
    assert [a["mass"] for a in upper.env.agents] == [1.0, 1.0]
    assert [a["mass"] for a in naive.env.agents] == [1.0, 1.5]
    assert (upper.model.coupling, naive.model.coupling, dep.model.coupling) == ("pooled", "pooled", "dependent")
    assert (naive.experiment.policies, dep.experiment.policies) == ("shared", "per_agent")
    sweep = _compose("+experiment=correlation_sweep")
    assert list(sweep.mass_grid) == [0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.5]
    for name, coupling, data in [
        ("target_only", "independent", "own"),
        ("all_agents", "pooled", "all"),
        ("most_similar", "dependent", "most_similar"),
    ]:
        cfg = _compose(f"+experiment={name}")
        assert cfg.env.name == "cartpole" and len(cfg.env.agents) == 5 and list(cfg.experiment.learners) == [0]
        assert (cfg.model.coupling, cfg.experiment.data) == (coupling, data)


def test_most_similar_picks_the_highest_correlation():
    c = np.array(
        [[1.0, 0.9, 0.95, 0.2], [0.9, 1.0, 0.5, 0.1], [0.95, 0.5, 1.0, 0.3], [0.2, 0.1, 0.3, 1.0]],
    )
    assert most_similar(c, (0, 1, 2, 3), 0) == (2, 0.95)
    assert most_similar(c, (0, 1, 2, 3), 3) == (2, 0.3)


def test_one_line_joins_causes():
    try:
        try:
            raise RuntimeError("inner\n  detail")
        except RuntimeError as e:
            raise ValueError("outer\nmore") from e
    except ValueError as err:
        assert one_line(err) == "outer more: inner detail"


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
    with pytest.raises(ValueError, match="runs overlap"):
        collect([tmp_path / "a", tmp_path / "b"], tmp_path / "results")


def test_collect_finished_only_leaves_out_running_runs(tmp_path):
    _fixture_sweep(tmp_path / "multirun", seeds=(0, 1))
    write_json(tmp_path / "multirun" / "naive" / "seed=1" / "status.json", {"finished": False})
    collect([tmp_path / "multirun"], tmp_path / "all")
    collect([tmp_path / "multirun"], tmp_path / "done", finished_only=True)
    every, done = pd.read_csv(tmp_path / "all" / "pendulum.csv"), pd.read_csv(tmp_path / "done" / "pendulum.csv")
    assert ((every["experiment"] == "naive") & (every["seed"] == 1)).any()
    assert not ((done["experiment"] == "naive") & (done["seed"] == 1)).any()
    assert len(every) - len(done) == 4 * 2  # that run's 4 episodes of 2 agents


def test_compute_time_counts_each_plan_once(tmp_path):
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
    # a shared policy: both rows carry the one plan's timings; per-agent policies: one fit, two searches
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
        "naive": 60.0,
        "dependent_gp": 120.0,
        "correlation_sweep": 2 * (1 + 2 + 3) + 2 * (1 + 4 + 5),
        "pretrain": 152.0,
    }
    assert t.loc["naive", "finished"] == 1 and t.loc["dependent_gp", "finished"] == 0
    assert t.loc["correlation_sweep", "episodes"] == 4 and t.loc["pretrain", "runs"] == 2
    assert t.loc["pretrain", "finished"] == 1

    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "compute_time.py"), str(root), "--cache", str(cache)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert "total: 0.10 h over 10 learned episodes" in r.stdout
    with pytest.raises(ValueError, match="no such cache directory"):
        compute_time([root], [tmp_path / "no_cache"])


def test_suggested_overrides_give_the_value_back():
    """The override that the "pass ... to continue it" error names parses to the stored value."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from fleet_rl.fleet.runner import _override

    parser = OverridesParser.create()
    for value in (0.0, 1e-6, 1e-8, 1.234567e-7, 2.5, True, False):
        (override,) = parser.parse_overrides([_override("model", "inducing_jitter", value)])
        parsed = override.value()
        assert parsed == value and isinstance(parsed, bool) == isinstance(value, bool), (value, parsed)


def test_a_refused_run_closes_its_environments(tmp_path, monkeypatch):
    """A checkpoint of another config is refused before any compute, and the plan's envs are
    closed on that path too (as on the finished, stopped and lock-refused ones)."""
    from fleet_rl.fleet import runner
    from fleet_rl.fleet.checkpoint import FORMAT, config_hash

    closed = []
    monkeypatch.setattr(runner.ExperimentPlan, "close", lambda self: closed.append(self.name))
    other = _compose("+experiment=dependent_gp", "model.inducing_jitter=1e-4")
    torch.save({"format": FORMAT, "config_hash": config_hash(other)}, tmp_path / "checkpoint.pt")
    with pytest.raises(RunDirectoryError, match="holds a run of a different configuration"):
        runner.run_experiment(_compose("+experiment=dependent_gp"), tmp_path)
    assert closed == ["dependent_gp"]
    assert not (tmp_path / "episodes.csv").exists()


@pytest.mark.parametrize("other_finishes", [True, False])
def test_concurrent_runs_split_the_pretraining_and_wait_for_the_rest(tmp_path, monkeypatch, other_finishes):
    """A run computes the fleet agents nobody else holds, then waits for the entry another run holds
    (and computes it itself when that run dies without writing it)."""
    import fcntl
    import threading
    import time
    from types import SimpleNamespace

    from omegaconf import OmegaConf

    from fleet_rl.fleet import pretrain
    from fleet_rl.fleet.checkpoint import episodes_to_state, save_state
    from fleet_rl.pilco.loop import Episode

    def episode(a):
        return Episode(np.full((3, 4), float(a)), np.zeros((2, 1)), np.ones(2))

    computed = []
    monkeypatch.setattr(pretrain, "pretrain_key", lambda cfg, fleet, a: str(a) * 64)
    monkeypatch.setattr(
        pretrain, "pretrain_agent", lambda cfg, fleet, a, partial: (computed.append(a) or [episode(a)], [])
    )
    cfg = OmegaConf.create({"seed": 0, "pretrain": {"episodes": 1}})
    fleet = SimpleNamespace(name="cartpole", params=[{}] * 5)
    held = tmp_path / f"pretrain-cartpole-agent2-seed0-{'2' * 16}.pt"
    other_run = open(held.with_suffix(".lock"), "a")  # another run is computing agent 2
    fcntl.flock(other_run, fcntl.LOCK_EX)
    got = {}
    worker = threading.Thread(target=lambda: got.update(pretrain.fleet_samples(cfg, fleet, [1, 2, 3], tmp_path)))
    worker.start()
    deadline = time.monotonic() + 30
    while sorted(computed) != [1, 3] and time.monotonic() < deadline:  # computed side by side, any order
        time.sleep(0.01)
    time.sleep(0.1)
    assert sorted(computed) == [1, 3] and worker.is_alive() and not got  # agents 1 and 3 done; waiting for 2
    if other_finishes:
        save_state(held, {"key": "2" * 64, "params": {}, "episodes": episodes_to_state([episode(7)]), "rows": []})
    other_run.close()  # releases the lock, as the other run's exit would
    worker.join(30)
    assert not worker.is_alive() and list(got) == [1, 2, 3]
    if other_finishes:  # agent 2 came from the other run's entry
        assert sorted(computed) == [1, 3] and float(got[2][0].states[0, 0]) == 7.0
    else:  # taken over
        assert sorted(computed[:2]) == [1, 3] and computed[2:] == [2] and float(got[2][0].states[0, 0]) == 2.0


def test_pretraining_killed_mid_way_continues_from_its_last_episode(tmp_path, monkeypatch):
    """A fleet agent's pre-training is checkpointed per episode; a killed one continues to the same entry."""
    from fleet_rl.fleet import pretrain
    from fleet_rl.fleet.runner import build_plan

    tiny = ["horizon=5", "optim.iterations=2", "model.fit_iterations=5", "threads=1", "pretrain.iterations=1"]
    cfg = _compose("+experiment=all_agents", *tiny, "pretrain.episodes=2", f"cache_dir={tmp_path}")
    plan = build_plan(cfg)

    def entry(cache: Path):
        (path,) = cache.glob("pretrain-cartpole-agent1-*.pt")
        return torch.load(path, weights_only=True)

    pretrain.fleet_samples(cfg, plan.base, [1], tmp_path / "whole")
    real_save, saves = pretrain.save_state, []

    def save_then_die(path, state):
        real_save(path, state)
        saves.append(path)
        if path.suffix == ".partial" and len(state["rows"]) == 2:  # episodes 0 and 1 are done
            raise KeyboardInterrupt

    monkeypatch.setattr(pretrain, "save_state", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        pretrain.fleet_samples(cfg, plan.base, [1], tmp_path / "killed")
    (partial,) = (tmp_path / "killed").glob("*.partial")
    steps = []
    monkeypatch.setattr(pretrain.Trial, "step", lambda self, real=pretrain.Trial.step: steps.append(1) or real(self))
    pretrain.fleet_samples(cfg, plan.base, [1], tmp_path / "killed")
    assert len(steps) == 1 and not partial.exists()  # only episode 2 was run again
    whole, resumed = entry(tmp_path / "whole"), entry(tmp_path / "killed")
    assert whole["key"] == resumed["key"]
    assert all(torch.equal(a[k], b[k]) for a, b in zip(whole["episodes"], resumed["episodes"], strict=True) for k in a)
    timing = ("fit_seconds", "policy_seconds")
    assert [{k: v for k, v in r.items() if k not in timing} for r in whole["rows"]] == [
        {k: v for k, v in r.items() if k not in timing} for r in resumed["rows"]
    ]


def test_summary_gives_no_interval_for_a_single_trial(tmp_path):
    from fleet_rl.fleet.plots import ci95, summary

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

    from fleet_rl.fleet.plots import paired_comparisons, totals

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

    from fleet_rl.fleet.plots import compare_sweeps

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


@pytest.mark.parametrize("override", ["optim.compile=true", "model.inducing_jitter=1e-4", "policy.form=pseudo"])
def test_every_result_relevant_key_enters_the_pretraining_key(override):
    from fleet_rl.fleet.pretrain import pretrain_key
    from fleet_rl.fleet.runner import build_plan

    def key(*overrides):
        cfg = _compose("+experiment=all_agents", "seed=0", "cache_dir=cache", *overrides)
        return pretrain_key(cfg, build_plan(cfg).base, 1)

    assert key(override) != key()
