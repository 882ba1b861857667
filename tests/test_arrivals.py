"""Fleets whose members join at different times (``fleet.arrival``), cart-pole fleets, and the
fleet report's corrected verdicts, through the command line at a tiny budget (N = 3)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
RUN = [sys.executable, "-m", "fleet_rl", "+experiment=fleet"]
TINY = [
    "fleet.size=3",
    "episodes=2",
    "horizon=6",
    "optim.iterations=2",
    "optim.restarts=0",
    "model.fit_iterations=5",
    "pretrain.iterations=2",
    "threads=1",
    "progress=false",
]
NEWCOMER = ["fleet.arrival=newcomers", "fleet.newcomers=1", "fleet.experience=1"]


def _run(out: Path, *overrides: str, cache: Path | None = None) -> subprocess.CompletedProcess:
    cache_dir = [f"cache_dir={cache}"] if cache is not None else []
    command = [*RUN, *TINY, *overrides, *cache_dir, f"hydra.run.dir={out}"]
    return subprocess.run(command, capture_output=True, text=True, timeout=600)


def _rows(out: Path) -> pd.DataFrame:
    return pd.read_csv(out / "episodes.csv", dtype={"shared_with": "string"})


@pytest.fixture(scope="module")
def newcomer_runs(tmp_path_factory):
    """One newcomer (member 0) joining two members with one learned episode of experience, under
    ``independent`` and ``dependent`` (one cache), and the same fleet learning together."""
    tmp = tmp_path_factory.mktemp("arrivals")
    cache = tmp / "cache"
    runs = {}
    for name, extra in [
        ("independent", ["strategy=independent", *NEWCOMER]),
        ("dependent", ["strategy=dependent", *NEWCOMER]),
        ("together", ["strategy=dependent"]),
    ]:
        proc = _run(tmp / name, *extra, cache=cache)
        assert proc.returncode == 0, proc.stderr[-2000:]
        runs[name] = (tmp / name, proc.stdout + proc.stderr)
    return runs, cache


def test_the_experienced_members_pretrain_once_and_every_strategy_reuses_them(newcomer_runs):
    runs, cache = newcomer_runs
    assert sorted(p.name.split("-seed")[0] for p in cache.glob("*.pt")) == [
        "pretrain-pendulum-agent1",
        "pretrain-pendulum-agent2",
    ]
    assert "fleet agent 1: pre-training" in runs["independent"][1]
    assert "fleet agent 1: pre-trained samples from the cache" in runs["dependent"][1]
    assert "fleet agent 2: pre-trained samples from the cache" in runs["dependent"][1]


def test_a_newcomer_starts_random_and_the_experienced_members_start_from_their_experience(newcomer_runs):
    runs, _ = newcomer_runs
    rows, together = _rows(runs["dependent"][0]), _rows(runs["together"][0])
    first = rows[rows["episode"] == 0]
    assert list(first["agent"]) == [0] and first["predicted_return"].isna().all() and (first["n_train"] == 0).all()
    # the newcomer's random episode is the one it runs in the fleet that starts together
    alone0 = together[(together["agent"] == 0) & (together["episode"] == 0)]["return"]
    assert first["return"].to_numpy() == pytest.approx(alone0.to_numpy(), rel=0, abs=0)
    assert (rows["experienced"] == (rows["agent"] != 0)).all() and (rows["arrived"] == 0).all()
    # episode 1's shared model: the newcomer's 6 transitions and each experienced member's 2 episodes of 6
    ep1 = rows[rows["episode"] == 1]
    assert set(ep1["agent"]) == {0, 1, 2} and (ep1["n_train"] == 6 + 2 * 12).all()
    alone = _rows(runs["independent"][0])
    own = alone[alone["episode"] == 1].set_index("agent")["n_train"]
    assert own.to_dict() == {0: 6, 1: 12, 2: 12}


def test_the_fleet_report_measures_the_newcomers(newcomer_runs, tmp_path):
    from fleet_rl.reports.fleet_report import fleet_report

    runs, _ = newcomer_runs
    for name in ("independent", "dependent"):
        shutil.copytree(runs[name][0], tmp_path / "runs" / name)
    text = Path(fleet_report(tmp_path / "runs", tmp_path / "report")).read_text()
    assert "newcomers 0 joining experienced members" in text
    assert "detectable at 80% power" in text and "| dependent | `" in text  # its code version


def test_fleet_report_flag_reports_the_runs_it_finds_and_runs_nothing(newcomer_runs, tmp_path):
    runs, _ = newcomer_runs
    out = tmp_path / "study"
    for name in ("independent", "dependent"):
        shutil.copytree(runs[name][0], out / "runs" / name)
    before = {p: p.stat().st_mtime_ns for p in (out / "runs").rglob("*")}
    fleet = [sys.executable, "-m", "fleet_rl", "fleet"]
    proc = subprocess.run([*fleet, "--report", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = (out / "fleet_claims.md").read_text()
    assert "newcomers 0 joining experienced members" in text and "| dependent | `" in text
    assert {p: p.stat().st_mtime_ns for p in (out / "runs").rglob("*")} == before  # nothing ran
    assert not (out / "fleet_runs.json").exists() and not (out / "logs").exists()
    assert "not started: guarded, guarded_returns, pooled, top_k." in text  # the default study: every strategy
    # a study of two strategies: nothing else reported as missing, no guard claim, no row of another
    both = ["--strategy", "independent", "--strategy", "dependent"]
    proc = subprocess.run([*fleet, "--report", "--out", str(out), *both], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = (out / "fleet_claims.md").read_text()
    assert "not started" not in text and "guard protects" not in text and "| top_k |" not in text, text
    assert "sharing helps" in text and "| dependent | 1–" in text
    for extra, word in (
        (["--trials", "3"], "--trials"),
        (["seed=1"], "KEY=VALUE"),
    ):
        proc = subprocess.run([*fleet, "--report", "--out", str(out), *extra], capture_output=True, text=True)
        assert proc.returncode == 2
        assert proc.stderr.strip() == f"fleet: error: --report runs nothing, so {word} cannot apply"
    proc = subprocess.run([*fleet, "--report", "--out", str(tmp_path / "none")], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "holds no runs directory" in proc.stderr
    assert not (tmp_path / "none").exists()


def test_staggered_members_join_one_after_another(tmp_path):
    proc = _run(tmp_path / "run", "strategy=dependent", "fleet.arrival=staggered", "fleet.stagger=1", "episodes=3")
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = _rows(tmp_path / "run")
    assert rows.groupby("agent")["episode"].min().to_dict() == {0: 0, 1: 1, 2: 2}
    assert (rows["arrived"] == rows["agent"]).all()
    joined = rows[rows["episode"] == rows["arrived"]]
    assert joined["predicted_return"].isna().all() and (joined["n_train"] == 0).all()
    # at episode 2 the model sees member 0's 2 episodes and member 1's random one: 3 x 6 transitions
    assert rows[(rows["episode"] == 2) & (rows["agent"] == 0)]["n_train"].item() == 18


@pytest.mark.parametrize(
    "override, message",
    [
        ("fleet.newcomers=3", "fleet.newcomers must be below fleet.size (3)"),
        ("fleet.newcomers=0", "fleet.newcomers must be an integer >= 1, got 0"),
        ("fleet.experience=-1", "fleet.experience must be an integer >= 0, got -1"),
        ("fleet.arrival=late", "fleet.arrival"),
    ],
)
def test_bad_arrivals_get_one_line_before_any_compute(tmp_path, override, message):
    out = tmp_path / "run"
    proc = _run(out, "strategy=dependent", *NEWCOMER, override)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert not out.exists() or not any(out.iterdir())


def test_staggered_arrivals_need_episodes_for_the_last_member(tmp_path):
    proc = _run(tmp_path / "run", "fleet.arrival=staggered", "fleet.stagger=1")  # member 2 joins at episode 2
    assert proc.returncode == 2 and "episodes must be above it, got 2" in proc.stderr


def test_a_cartpole_fleet_spreads_the_pole_length(tmp_path):
    proc = _run(tmp_path / "run", "env=cartpole", "strategy=top_k", "fleet.top_k=1", "episodes=1")
    assert proc.returncode == 0, proc.stderr[-2000:]
    members = pd.read_csv(tmp_path / "run" / "members.csv")
    assert members["pole_length"].tolist() == [0.3, 0.7, 0.5]  # the spread, then the default pole reversed
    assert members["actuation"].fillna(1.0).tolist() == [1.0, 1.0, -1.0]
    rows = _rows(tmp_path / "run")
    assert set(rows["env"]) == {"cartpole"} and len(rows) == 3 * 2


def test_the_guard_verdict_is_holm_corrected_with_the_uncorrected_p_beside():
    """Three members, each slightly worse under the guard: uncorrected p < 0.05 for one of them,
    but not after Holm's correction over the three."""
    from fleet_rl.reports.fleet_report import _claim_guard
    from fleet_rl.reports.stats import format_p, holm, paired

    rng = np.random.default_rng(3)
    rows = []
    for seed in range(6):
        for agent in range(3):
            base = 10.0 + rng.normal()
            for strategy, shift in (("independent", 0.0), ("guarded", -0.6 * (agent == 0))):
                noise = rng.normal(scale=0.4)
                rows.append({"strategy": strategy, "seed": seed, "agent": agent, "episode": 0, "return": 0.0})
                rows.append(
                    {"strategy": strategy, "seed": seed, "agent": agent, "episode": 1, "return": base + shift + noise}
                )
    df = pd.DataFrame(rows)
    learned = df[df["episode"] == 1].pivot_table(index=["agent", "seed"], columns="strategy", values="return")
    ps = [paired(learned.loc[a, "guarded"], learned.loc[a, "independent"]).p for a in range(3)]
    adjusted = holm(ps)
    line = _claim_guard(df, None, 1)
    for p, h in zip(ps, adjusted, strict=True):
        assert f"p = {format_p(p)}, Holm {format_p(h)}" in line, line
    worse = [
        a
        for a in range(3)
        if adjusted[a] < 0.05 and learned.loc[a, "guarded"].mean() < learned.loc[a, "independent"].mean()
    ]
    assert f"over 3 members: {worse or 'none'}" in line
    assert line.endswith("| **holds** |") == (not worse)


def test_the_report_names_every_strategys_code_versions(tmp_path):
    from fleet_rl.reports.fleet_report import code_versions

    for strategy, versions in (("independent", ["a" * 40]), ("dependent", ["a" * 40, "b" * 40 + "+dirty"])):
        run = tmp_path / strategy
        run.mkdir()
        pd.DataFrame([{"experiment": "fleet", "strategy": strategy, "agent": 0, "episode": 0}]).to_csv(
            run / "episodes.csv", index=False
        )
        (run / "status.json").write_text(json.dumps({"code_versions": versions}))
    assert code_versions(tmp_path) == {"dependent": ["a" * 40, "b" * 40 + "+dirty"], "independent": ["a" * 40]}


def test_the_experienced_members_go_on_from_the_policies_their_own_runs_ended_with(tmp_path):
    import torch

    out, cache = tmp_path / "run", tmp_path / "cache"
    proc = _run(out, "strategy=independent", *NEWCOMER, "stop_after_episode=0", cache=cache)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (slot,) = torch.load(out / "checkpoint.pt", weights_only=True)["trials"]
    policies = slot["state"]["policies"]  # members 0, 1, 2 after episode 0: no search yet
    for agent in (1, 2):
        (entry,) = cache.glob(f"pretrain-pendulum-agent{agent}-seed0-*.pt")
        ended = torch.load(entry, weights_only=True)["policy"]
        assert ended.keys() == policies[agent].keys()
        assert all(torch.equal(ended[k], policies[agent][k]) for k in ended)
    assert not all(torch.equal(policies[0][k], policies[1][k]) for k in policies[0])  # the newcomer's is fresh


def test_areas_of_runs_with_and_without_arrivals_together():
    """A root holding a ``together`` run (no ``arrived``/``experienced`` columns) beside an arrivals
    run: the first counts every member from episode 1, the second each member after it joined."""
    from fleet_rl.reports.fleet_report import area_under_curve, newcomers

    plain = pd.DataFrame(
        [
            {"strategy": "independent", "seed": 0, "agent": a, "episode": e, "return": 1.0}
            for a in (0, 1)
            for e in range(3)
        ]
    )
    staggered = pd.DataFrame(
        [
            {
                "strategy": "dependent",
                "seed": 0,
                "agent": a,
                "episode": e,
                "return": 1.0,
                "arrived": a,
                "experienced": False,
            }
            for a in (0, 1)
            for e in range(a, 3)
        ]
    )
    auc = area_under_curve(pd.concat([plain, staggered], ignore_index=True)).set_index(["strategy", "agent"])["auc"]
    assert auc.to_dict() == {
        ("dependent", 0): 2.0,
        ("dependent", 1): 1.0,
        ("independent", 0): 2.0,
        ("independent", 1): 2.0,
    }
    assert newcomers(pd.concat([plain, staggered], ignore_index=True)) == [0, 1]


def test_a_full_disk_under_a_driver_is_one_line(tmp_path, capsys):
    from fleet_rl.drivers.jobs import run_command
    from fleet_rl.errors import WriteError

    def full():
        raise WriteError(f"cannot write {tmp_path / 'fleet_runs.json'}: no space left on device; ...")

    with pytest.raises(SystemExit) as stop:
        run_command("fleet-rl fleet", full)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("fleet-rl fleet: error: cannot write")
