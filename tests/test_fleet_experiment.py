"""The fleet experiment (``+experiment=fleet``): N members learning at once under each strategy.

The six strategies run through the real command line (``scripts/fleet.py``: N = 3, 2 trials, a
tiny budget, two runs at a time) in a module fixture; the tests check the structure of the models
they fitted, the guards' choices, the report, and the errors.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from hydra import compose, initialize_config_module

from fleet_rl.experiments.runner import fleet_members
from fleet_rl.fleet.guard import guard_shares, heldout_log_likelihood, holdout_split
from fleet_rl.fleet.sharing import top_partners
from fleet_rl.models import DependentGP
from fleet_rl.reports.fleet_report import STRATEGIES, _claims_scale, area_under_curve, common_episode

ROOT = Path(__file__).resolve().parents[1]
RUN = [sys.executable, str(ROOT / "scripts" / "run.py")]
TINY = [
    "fleet.size=3",
    "fleet.top_k=1",
    "episodes=2",
    "horizon=8",
    "optim.iterations=2",
    "optim.restarts=0",
    "model.fit_iterations=5",
    "threads=1",
    "progress=false",
]


@pytest.fixture(scope="module")
def fleets(tmp_path_factory):
    """``scripts/fleet.py`` at a tiny budget: every strategy, 2 trials of N = 3, two runs at a time."""
    out = tmp_path_factory.mktemp("fleet")
    command = [sys.executable, str(ROOT / "scripts" / "fleet.py"), "--trials", "2", "--out", str(out), *TINY]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out


def _run(fleets, strategy) -> tuple[pd.DataFrame, list[dict]]:
    out = fleets / "runs" / strategy
    rows = pd.read_csv(out / "episodes.csv", dtype={"shared_with": "string"})
    return rows, json.loads((out / "correlation_matrices.json").read_text())


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_every_member_learns_under_every_strategy(fleets, strategy):
    rows, _ = _run(fleets, strategy)
    assert sorted(rows["agent"].unique()) == [0, 1, 2] and sorted(rows["seed"].unique()) == [0, 1]
    for _, part in rows.groupby(["seed", "agent"]):
        assert part["episode"].tolist() == [0, 1, 2]
    assert (rows["strategy"] == strategy).all() and (rows["experiment"] == "fleet").all()
    assert np.isfinite(rows["return"]).all()
    members = pd.read_csv(fleets / "runs" / strategy / "members.csv")
    assert members["mass"].tolist() == [0.5, 2.5, 1.0] and members["actuation"].tolist()[2] == -1.0


def test_each_strategy_couples_the_members_as_documented(fleets):
    learned = [r for r in _run(fleets, "independent")[0].itertuples() if r.episode > 0]
    # independent: every member its own model (C = I across members)
    assert all(pd.isna(r.shared_with) for r in learned)
    assert {tuple(m["agents"]) for m in _run(fleets, "independent")[1]} == {(0,), (1,), (2,)}
    # pooled: one model over everyone, C all-ones
    pooled = _run(fleets, "pooled")[1]
    assert {tuple(m["agents"]) for m in pooled} == {(0, 1, 2)}
    assert all(np.allclose(m["correlation"], np.ones((3, 3))) for m in pooled)
    # dependent: one model over everyone, C a correlation matrix (symmetric, unit diagonal, PSD)
    for m in _run(fleets, "dependent")[1]:
        c = np.array(m["correlation"])
        assert m["agents"] == [0, 1, 2] and np.allclose(c, c.T) and np.allclose(np.diag(c), 1.0)
        assert np.linalg.eigvalsh(c).min() > -1e-10
    # top_k: each member's model is over itself and its k = 1 most correlated members by the selection fit
    rows, matrices = _run(fleets, "top_k")
    for (seed, episode), _ in rows[rows["episode"] > 0].groupby(["seed", "episode"]):
        select = [m for m in matrices if (m["seed"], m["episode"], m["role"]) == (seed, episode, "select")]
        assert len(select) == 1 and select[0]["agents"] == [0, 1, 2]
        c = np.array(select[0]["correlation"])
        for agent in range(3):
            (partner,) = top_partners(c, (0, 1, 2), agent, 1)
            row = rows[(rows["seed"] == seed) & (rows["agent"] == agent) & (rows["episode"] == episode)].iloc[0]
            assert str(row["shared_with"]) == str(partner)


@pytest.mark.parametrize("guard", ["guarded", "guarded_returns"])
def test_each_guard_shares_exactly_where_its_gain_is_positive(fleets, guard):
    """``guarded``: the held-out log-density gain; ``guarded_returns``: the own GP's expected return
    of the shared policy over that of the own policy."""
    rows, matrices = _run(fleets, guard)
    learned = rows[rows["episode"] > 0]
    assert learned["guard_gain"].notna().all()
    for r in learned.itertuples():
        assert pd.isna(r.shared_with) != (r.guard_gain > 0)
    assert {m["role"] for m in matrices} >= {"guard", "plan"}


def test_where_the_return_guard_keeps_the_own_policy_first_the_member_runs_what_it_runs_alone(fleets):
    """At the first learned episode every member has the same data under every strategy, and the own
    policy is the ``independent`` strategy's search (its model, its restart seeds): bit for bit."""
    guarded, _ = _run(fleets, "guarded_returns")
    alone, _ = _run(fleets, "independent")
    both = guarded.merge(alone, on=["seed", "agent", "episode"], suffixes=("", "_alone"))
    first = both[(both["episode"] == 1) & both["shared_with"].isna()]
    assert len(first) > 0
    assert (first["return"] == first["return_alone"]).all()
    assert (first["predicted_return"] == first["predicted_return_alone"]).all()


def test_the_fleet_command_writes_tables_figures_and_claims(fleets):
    for name in ["fleet_episodes.csv", "fleet_returns.csv", "fleet_members.csv", "fleet_returns.png"]:
        assert (fleets / name).exists(), name
    assert (fleets / "fleet_correlation.png").exists()
    table = pd.read_csv(fleets / "fleet_returns.csv")
    assert set(table["strategy"]) == set(STRATEGIES) and (table["n"] == 2).all()
    claims = (fleets / "fleet_claims.md").read_text()
    assert "sharing helps" in claims and "member 2 is the dissimilar one" in claims
    assert "under guarded than independent" in claims and "under guarded_returns than independent" in claims
    record = json.loads((fleets / "fleet_runs.json").read_text())
    assert record["trials"] == 2 and record["wall_seconds"] > 0 and record["strategies"] == list(STRATEGIES)


def test_scale_claims_follow_their_rules():
    def bench(ratio, slope):
        sizes = np.array([2, 4, 8, 16])
        return pd.DataFrame(
            {
                "strategy": "top_k",
                "size": sizes,
                "ratio_to_single": ratio,
                "peak_mib": 300 + 10 * sizes.astype(float) ** slope,
                "single_peak_mib": 300.0,
            }
        )

    ok_time, ok_memory = _claims_scale(bench(1.5, 1.0))
    assert ok_time.endswith("**holds** |") and ok_memory.endswith("**holds** |")
    slow, superlinear = _claims_scale(bench(2.5, 2.0))
    assert slow.endswith("**fails** |") and superlinear.endswith("**fails** |")
    assert all(r.endswith("not measured |") for r in _claims_scale(None))


def _samples(gen, n, f):
    x = torch.rand(n, 2, generator=gen, dtype=torch.float64) * 4 - 2
    return x, f(x) + 0.05 * torch.randn(n, 1, generator=gen, dtype=torch.float64)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_guard_chooses_alone_on_data_from_unrelated_dynamics(seed):
    gen = torch.Generator().manual_seed(seed)
    own = lambda x: torch.sin(2 * x[:, :1]) + 0.5 * x[:, 1:]  # noqa: E731
    unrelated = lambda x: torch.cos(3 * x[:, 1:] + 1.0) * x[:, :1]  # noqa: E731
    xo, yo = _samples(gen, 15, own)
    xh, yh = _samples(gen, 30, own)  # the learner's held-out samples
    alone = DependentGP(1).fit(xo, yo, torch.zeros(15, dtype=torch.long))
    gains = {}
    for name, f in (("related", own), ("unrelated", unrelated)):
        xp, yp = _samples(gen, 60, f)
        agents = torch.cat([torch.zeros(15), torch.ones(60)]).long()
        shared = DependentGP(2).fit(torch.cat([xo, xp]), torch.cat([yo, yp]), agents)
        gains[name] = heldout_log_likelihood(shared, 0, xh, yh) - heldout_log_likelihood(alone, 0, xh, yh)
    assert not guard_shares(gains["unrelated"]) and guard_shares(gains["related"])


def test_guard_holds_out_the_newest_episode_or_half_of_the_only_one():
    from fleet_rl.pilco.episodes import Episode
    from fleet_rl.pilco.rollout import TaskSpec

    spec = TaskSpec.pendulum(1.0, 2.5, 0.5)
    ep = lambda k: Episode(np.full((7, 2), float(k)), np.zeros((6, 1)), np.zeros(6))  # noqa: E731
    (x1, _), (h1, _) = holdout_split([ep(0)], spec)
    assert (len(x1), len(h1)) == (3, 3)
    (x2, _), (h2, _) = holdout_split([ep(0), ep(1), ep(2)], spec)
    assert (len(x2), len(h2)) == (12, 6)
    assert not guard_shares(float("nan")) and not guard_shares(0.0)


def _compose(*overrides):
    with initialize_config_module(config_module="fleet_rl.conf", version_base="1.3"):
        return compose("config", overrides=["+experiment=fleet", *overrides])


def test_fleet_members_spread_evenly_with_the_dissimilar_member_last():
    members = fleet_members(_compose())
    assert len(members) == 8 and [m["mass"] for m in members[:7]] == pytest.approx(np.linspace(0.5, 2.5, 7))
    assert members[7] == {"actuation": -1.0}  # the environment's default pole (1.0 kg), torque reversed
    plain = fleet_members(_compose("fleet.size=4", "fleet.dissimilar=null", "fleet.spread=[1.0,2.5]"))
    assert [m["mass"] for m in plain] == [1.0, 1.5, 2.0, 2.5]


@pytest.mark.parametrize(
    "override, message",
    [
        ("fleet.size=0", "fleet.size must be an integer >= 1, got 0"),
        ("strategy=shared_everything", "Could not find 'strategy/shared_everything'"),
        ("fleet.top_k=0", "fleet.top_k must be an integer >= 1, got 0"),
        ("fleet.spread=[1.0]", "fleet.spread must be two finite numbers"),
    ],
)
def test_bad_fleet_settings_exit_with_one_line_before_any_compute(tmp_path, override, message):
    extra = ["strategy=top_k"] if override.startswith("fleet.top_k") else []
    out = tmp_path / "run"
    command = [*RUN, "+experiment=fleet", *TINY, *extra, override, f"hydra.run.dir={out}"]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert not (out / "episodes.csv").exists() and not (out / "checkpoint.pt").exists()


def test_areas_of_unfinished_runs_cover_only_the_episodes_every_run_has():
    def rows(strategy, episodes, value):
        return pd.DataFrame(
            [
                {"strategy": strategy, "seed": seed, "agent": agent, "episode": e, "return": value}
                for seed in range(2)
                for agent in range(2)
                for e in range(episodes + 1)
            ]
        )

    df = pd.concat([rows("independent", 5, 1.0), rows("pooled", 2, 2.0)], ignore_index=True)
    assert common_episode(df) == 2
    auc = area_under_curve(df, common_episode(df))
    assert (auc[auc["strategy"] == "independent"]["auc"] == 2.0).all()
    assert (auc[auc["strategy"] == "pooled"]["auc"] == 4.0).all()
    assert (area_under_curve(df).query("strategy == 'independent'")["auc"] == 5.0).all()


def test_each_claim_compares_its_two_strategies_over_the_episodes_both_have():
    from fleet_rl.reports.fleet_report import _against_independent, _claim_guard, _claim_sharing, _studied, _unfinished

    def rows(strategy, episodes, value):
        return [
            {"strategy": strategy, "seed": seed, "agent": agent, "episode": e, "return": value + seed * agent}
            for seed in range(3)
            for agent in range(2)
            for e in range(episodes + 1)
        ]

    df = pd.DataFrame(rows("independent", 5, 1.0) + rows("dependent", 2, 2.0) + rows("pooled", 0, 3.0))
    sharing = _claim_sharing(df, 5)  # pooled, at episode 0, does not hold the pair back
    assert "learned episodes 1–2 (3 trials)" in sharing and "difference 2.00" in sharing, sharing
    assert sharing.endswith("| **holds** so far |"), sharing
    assert "| not run |" in _claim_guard(df, None, 5)
    df = pd.concat([df, pd.DataFrame(rows("guarded", 0, 1.0))], ignore_index=True)
    assert "| no learned episode finished by both yet |" in _claim_guard(df, None, 5)
    early = pd.DataFrame(rows("independent", 5, 1.0) + rows("dependent", 0, 2.0))
    assert "| no learned episode finished by both yet |" in _claim_sharing(early, 5)
    finished = pd.DataFrame(rows("independent", 5, 1.0) + rows("dependent", 5, 1.0))
    assert _claim_sharing(finished, 5).endswith("| **fails** |")  # equal areas: no "so far" once finished
    table = "\n".join(_against_independent(df))
    assert "| dependent | 1–2 | 3 | 5.00 ± 2.48 | 3.00 ± 2.48 | +2.00 (0) |" in table, table  # over 1-2, not 1-5
    assert "| pooled | no learned episode finished by both yet |" in table and "| top_k | not run |" in table
    line = _unfinished(df, common_episode(df), 5)
    behind = "short of it: dependent at episode 2, guarded at episode 0, pooled at episode 0"
    assert f"{behind}; not started: guarded_returns, top_k." in line
    complete = pd.DataFrame(sum((rows(s, 5, 1.0) for s in STRATEGIES if s != "guarded"), []))
    assert _unfinished(complete, 5, 5) == "**Not finished**: every run present reached episode 5; not started: guarded."
    every = pd.concat([complete, pd.DataFrame(rows("guarded", 5, 1.0))], ignore_index=True)
    assert _unfinished(every, 5, 5) is None
    # a study of some strategies: only those count as not started, and any other run found is covered
    studied = _studied(complete, ["independent", "dependent", "guarded"])
    assert studied == ("independent", "dependent", "guarded", "guarded_returns", "pooled", "top_k")
    two = pd.DataFrame(rows("independent", 5, 1.0) + rows("dependent", 5, 1.0))
    assert _unfinished(two, 5, 5, _studied(two, ["independent", "dependent"])) is None
    assert _unfinished(two, 5, 5, _studied(two, ["independent", "dependent", "top_k"])).endswith("not started: top_k.")
    table = "\n".join(_against_independent(two, _studied(two, ["independent", "dependent"])))
    assert "| dependent | 1–5 |" in table and "top_k" not in table and "pooled" not in table
