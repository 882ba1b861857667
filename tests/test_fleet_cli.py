"""End-to-end tests of the experiment command line (tiny budgets, real subprocesses).

All commands run once, two at a time, in a module fixture; the tests then check their outputs.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from fleet_rl.errors import ConfigError, RunDirectoryError
from fleet_rl.experiments.checkpoint import load_samples
from fleet_rl.experiments.results import CORRELATION_COLUMNS, EPISODE_COLUMNS
from fleet_rl.fleet.state import FORMAT

ROOT = Path(__file__).resolve().parents[1]
RUN = [sys.executable, str(ROOT / "scripts" / "run.py")]
# eager rollouts (no torch.compile, whose compilation costs each process 30-90 s), except the "compiled" chains
TINY = ["episodes=1", "horizon=5", "optim.iterations=2", "model.fit_iterations=5", "threads=1", "optim.compile=false"]
PRETRAIN = ["pretrain.episodes=1", "pretrain.iterations=1"]
SWEEP = ["mass_grid=[1.0,2.0]"]
TIMINGS = ["fit_seconds", "policy_seconds"]  # wall-clock: the only columns that differ between runs


def _chains(tmp: Path) -> dict[str, list[tuple[str, list[str]]]]:
    """Named command chains; the commands of a chain run in order (same run dir or shared cache)."""
    cache = f"cache_dir={tmp / 'cache'}"

    def run(name, *args, dir_name=None):
        return (name, [*RUN, *args, f"hydra.run.dir={tmp / (dir_name or name)}"])

    console = shutil.which("fleet-rl")
    upper = [console, "+experiment=upper_bound", *TINY, f"hydra.run.dir={tmp / 'upper_bound'}"] if console else None
    dep = ["+experiment=dependent_gp", *TINY, "episodes=2"]
    sweep = ["+experiment=correlation_sweep", *TINY, *SWEEP]
    similar = ["+experiment=most_similar", *TINY, *PRETRAIN, cache]
    compiled = [*dep, "optim.compile=true"]
    return {
        "compiled_killed": [
            run("compiled_killed", *compiled, "stop_after_episode=1"),
            run("compiled_resumed", *compiled, dir_name="compiled_killed"),
        ],
        "dependent_gp": [
            run("dependent_gp", *dep),
            run("finished", *dep, dir_name="dependent_gp"),
            run("other_kind", *dep, "optim.compile=true", dir_name="dependent_gp"),
        ],
        "again": [run("again", *dep)],
        "lockstep": [
            run("lockstep", *dep, "trials=2"),
            run("seed1", *dep, "seed=1"),
            run("lockstep_killed", *dep, "trials=2", "stop_after_episode=1"),
            run("lockstep_resumed", *dep, "trials=2", dir_name="lockstep_killed"),
        ],
        "sweep_lockstep": [run("sweep_lockstep", *sweep, "trials=2")],
        "cartpole_lockstep": [  # two seeds' pre-training (4 fleet agents each) side by side, own cache
            run("all_agents_lockstep", "+experiment=all_agents", *TINY, *PRETRAIN, "trials=2", f"{cache}_lockstep")
        ],
        "sweep": [run("sweep", *sweep)],
        "sweep_killed": [
            run("sweep_killed", *sweep, "stop_after_episode=0"),
            run("sweep_resumed", *sweep, dir_name="sweep_killed"),
        ],
        "cartpole": [
            run("all_agents", "+experiment=all_agents", *TINY, *PRETRAIN, cache),
            run("most_similar", *similar),
            run("similar_killed", *similar, "stop_after_episode=0"),
            run("similar_resumed", *similar, dir_name="similar_killed"),
        ],
        "others": [
            ("upper_bound", upper) if upper else run("upper_bound", "+experiment=upper_bound", *TINY),
            run("naive", "+experiment=naive", *TINY, "policy.form=pseudo", "policy.squash=gsat"),
            run("target_only", "+experiment=target_only", *TINY),
        ],
        "bad": [
            run("bad_experiment", "+experiment=no_such_experiment"),
            run("bad_mass", "+experiment=naive", "env.agents.1.mass=-1.5"),
            run("bad_grid", "+experiment=correlation_sweep", "mass_grid=[1.0,-2.0]"),
            run("bad_horizon", "+experiment=naive", "horizon=0"),
            run("bad_key", "+experiment=naive", "horizn=5"),
            run("bad_type", "+experiment=naive", "episodes=seven"),
            run("bad_lengthscale", "+experiment=naive", "policy.trig_lengthscale=0"),
            run("bad_method", "+experiment=naive", "optim.method=bfgs"),
            run("bad_trials_zero", "+experiment=naive", "trials=0"),
            run("bad_trials_negative", "+experiment=naive", "trials=-1"),
            run("bad_trials_fraction", "+experiment=naive", "trials=1.5"),
            run("bad_device", "+experiment=naive", "device=tpu"),
        ],
    }


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fleet_cli")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    env.pop("HYDRA_FULL_ERROR", None)
    results: dict[str, subprocess.CompletedProcess] = {}

    def chain(cmds):
        for name, cmd in cmds:
            t0 = time.perf_counter()
            # a bound against a hung run, not a timing: a first torch.compile on a loaded machine takes minutes
            results[name] = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=900)
            print(f"{name}: {time.perf_counter() - t0:.1f} s")

    with ThreadPoolExecutor(max_workers=2) as pool:
        list(pool.map(chain, _chains(tmp).values()))
    return tmp, results


def _ok(runs, name) -> Path:
    tmp, results = runs
    r = results[name]
    assert r.returncode == 0, f"{name} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return tmp / name


def _episodes(path: Path) -> pd.DataFrame:
    return pd.read_csv(path / "episodes.csv", dtype={"shared_with": str})


@pytest.mark.parametrize(
    "name, agents",
    [
        ("upper_bound", [0, 1]),
        ("naive", [0, 1]),
        ("dependent_gp", [0, 1]),
        ("sweep", [0, 1]),
        ("target_only", [0]),
        ("all_agents", [0]),
        ("most_similar", [0]),
    ],
)
def test_every_experiment_runs_and_writes_its_columns(runs, name, agents):
    out = _ok(runs, name)
    df = _episodes(out)
    assert list(df.columns[: len(EPISODE_COLUMNS)]) == EPISODE_COLUMNS
    assert sorted(df["agent"].unique()) == agents
    episodes = 2 if name == "dependent_gp" else 1
    assert sorted(df["episode"].unique()) == list(range(episodes + 1))
    assert df.loc[df["episode"] == 0, "predicted_return"].isna().all()  # the random episode
    learned = df[df["episode"] > 0]
    assert learned["predicted_return"].notna().all() and (learned["n_train"] > 0).all()
    assert (out / "checkpoint.pt").exists() and (out / "correlation_matrices.json").exists()
    assert "episodes.csv" in runs[1][name].stdout  # says where the CSV is


def test_experiment_semantics(runs):
    dep = _episodes(_ok(runs, "dependent_gp"))
    learned = dep[dep["episode"] > 0]
    assert learned["correlation"].between(-1, 1).all() and learned["shared_with"].notna().all()
    naive = _episodes(_ok(runs, "naive"))
    assert (naive.loc[naive["episode"] > 0, "correlation"] == 1.0).all()  # pooled: C = 1
    target = _episodes(_ok(runs, "target_only"))
    assert target["shared_with"].isna().all() and target["correlation"].isna().all()
    assert (target.loc[target["episode"] == 1, "n_train"] == 5).all()  # own samples only
    every = _episodes(_ok(runs, "all_agents"))
    assert (every.loc[every["episode"] == 1, "shared_with"] == "1|2|3|4").all()
    similar = _episodes(_ok(runs, "most_similar")).query("episode > 0")
    assert similar["shared_with"].isin(["1", "2", "3", "4"]).all() and similar["correlation"].notna().all()


def test_pretraining_is_cached_and_reused(runs):
    tmp, results = runs
    _ok(runs, "all_agents")
    assert len(list((tmp / "cache").glob("pretrain-cartpole-agent*.pt"))) == 4
    assert "from the cache" in results["most_similar"].stdout
    assert "pre-training" not in results["most_similar"].stdout.replace("pre-trained", "")


def test_correlation_sweep_writes_correlations(runs):
    out = _ok(runs, "sweep")
    corr = pd.read_csv(out / "correlations.csv")
    assert list(corr.columns) == CORRELATION_COLUMNS
    assert sorted(corr["mass_b"]) == [1.0, 2.0] and corr["correlation"].between(-1, 1).all()
    assert sorted(_episodes(out)["mass_b"].unique()) == [1.0, 2.0]


def test_lockstep_trials_give_every_seed_the_rows_it_gets_alone(runs):
    """``trials=2`` runs seeds 0 and 1 side by side in one process, their rollouts batched; each
    seed's rows are those of its run alone, bit for bit (timings aside), and a sweep's masses too."""
    both = _episodes(_ok(runs, "lockstep"))
    assert list(both["seed"].unique()) == [0, 1]  # trial after trial
    for seed, alone in ((0, "dependent_gp"), (1, "seed1")):
        a = both[both["seed"] == seed].reset_index(drop=True)
        pd.testing.assert_frame_equal(a.drop(columns=TIMINGS), _episodes(_ok(runs, alone)).drop(columns=TIMINGS))
    every = _episodes(_ok(runs, "all_agents_lockstep"))
    first = every[every["seed"] == 0].reset_index(drop=True)
    pd.testing.assert_frame_equal(first.drop(columns=TIMINGS), _episodes(_ok(runs, "all_agents")).drop(columns=TIMINGS))
    assert len(list((runs[0] / "cache_lockstep").glob("pretrain-cartpole-agent*-seed1-*.pt"))) == 4
    swept = _episodes(_ok(runs, "sweep_lockstep"))
    first = swept[swept["seed"] == 0].reset_index(drop=True)
    pd.testing.assert_frame_equal(first.drop(columns=TIMINGS), _episodes(_ok(runs, "sweep")).drop(columns=TIMINGS))
    assert sorted(load_samples(runs[0] / "lockstep")[1]["episodes"]) == [0, 1]


def test_same_seed_gives_identical_episodes(runs):
    a, b = _episodes(_ok(runs, "dependent_gp")), _episodes(_ok(runs, "again"))
    pd.testing.assert_frame_equal(a.drop(columns=TIMINGS), b.drop(columns=TIMINGS))


@pytest.mark.parametrize(
    "killed, reference, episode",
    [
        ("sweep_killed", "sweep", 0),
        ("similar_killed", "most_similar", 0),
        ("lockstep_killed", "lockstep", 1),
    ],
)
def test_killed_run_resumes_to_the_uninterrupted_rows(runs, killed, reference, episode):
    _ok(runs, killed)
    _ok(runs, killed.replace("killed", "resumed"))
    assert f"stopping after episode {episode}" in runs[1][killed].stdout
    assert "resuming" in runs[1][killed.replace("killed", "resumed")].stdout
    a, b = _episodes(runs[0] / killed), _episodes(_ok(runs, reference))
    pd.testing.assert_frame_equal(a.drop(columns=TIMINGS), b.drop(columns=TIMINGS))


def test_compiled_rollouts_give_the_eager_rows_and_resume(runs):
    """``optim.compile=true`` runs the same search, and a compiled run killed after its first learned
    episode resumes: its rows agree with the uninterrupted eager run's, the first learned episode's
    to 1e-6 (each rollout to rounding; the search and the real episode amplify that, and the next
    episode's data and fit amplify it further, so later rows only agree in kind)."""
    assert "stopping after episode 1" in runs[1]["compiled_killed"].stdout
    assert "resuming" in runs[1]["compiled_resumed"].stdout
    _ok(runs, "compiled_resumed")
    a, b = _episodes(_ok(runs, "compiled_killed")), _episodes(_ok(runs, "dependent_gp"))
    numeric = ["return", "predicted_return", "correlation"]
    pd.testing.assert_frame_equal(a.drop(columns=TIMINGS + numeric), b.drop(columns=TIMINGS + numeric))
    first = a["episode"] <= 1
    pd.testing.assert_frame_equal(a[first][numeric], b[first][numeric], check_exact=False, rtol=1e-6, atol=1e-9)


def test_run_started_with_the_other_kind_of_steps_says_which_setting_continues_it(runs):
    """A run directory started with the other kind of rollout steps (eager here, compiled asked)
    is left as it is, and the one-line error names the override that continues it."""
    first, setting = "dependent_gp", "optim.compile=false"
    r = runs[1]["other_kind"]
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"pass {setting} to continue it" in lines[0], r.stderr
    rows = _episodes(_ok(runs, first))  # the first run's rows, all episodes of both agents, untouched
    assert sorted(rows["episode"].unique()) == [0, 1, 2] and len(rows) == 6


def test_a_run_directory_in_use_is_refused(tmp_path):
    """A second process given a run directory that a run holds stops with a one-line error and
    writes no checkpoint or results there (two sweep jobs that share a directory cannot write over
    each other's; the ``.hydra/`` record is written only once a run has passed its checks)."""
    from fleet_rl._files import file_lock

    out = tmp_path / "busy"
    with file_lock(out / "run", wait=False) as taken:
        assert taken
        r = subprocess.run(
            [*RUN, "+experiment=dependent_gp", *TINY, f"hydra.run.dir={out}"],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=300,
        )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "is being run by another process" in lines[0], r.stderr
    assert not (out / "checkpoint.pt").exists() and not (out / "episodes.csv").exists()


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04 truncated", b"not a checkpoint at all"])
def test_an_unreadable_checkpoint_stops_the_run_with_one_line(tmp_path, content):
    """A truncated or corrupt checkpoint stops the run before any compute, with one line naming
    the file and the way out; the file is left as it was."""
    out = tmp_path / "run"
    (out / ".hydra").mkdir(parents=True)
    (out / ".hydra" / "config.yaml").write_text("the record of the run that was here\n")
    (out / "checkpoint.pt").write_bytes(content)
    r = subprocess.run(
        [*RUN, "+experiment=naive", *TINY, f"hydra.run.dir={out}"], cwd=tmp_path, capture_output=True, text=True
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "checkpoint.pt cannot be read as a checkpoint" in lines[0], r.stderr
    assert "move it away" in lines[0]
    assert (out / "checkpoint.pt").read_bytes() == content and not (out / "episodes.csv").exists()
    assert (out / ".hydra" / "config.yaml").read_text() == "the record of the run that was here\n"


def test_a_checkpoint_of_an_older_format_stops_the_run_with_one_line(tmp_path):
    """A readable checkpoint of another format stops the run before any compute, with one line
    naming the file, both formats and the way out; the file is left as it was."""
    out = tmp_path / "run"
    (out / ".hydra").mkdir(parents=True)
    (out / ".hydra" / "config.yaml").write_text("the record of the run that was here\n")
    torch.save({"format": FORMAT - 1, "config_hash": "0" * 64}, out / "checkpoint.pt")
    content = (out / "checkpoint.pt").read_bytes()
    r = subprocess.run(
        [*RUN, "+experiment=naive", *TINY, f"hydra.run.dir={out}"], cwd=tmp_path, capture_output=True, text=True
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    expected = f"checkpoint.pt is a checkpoint of format {FORMAT - 1}, this version reads format {FORMAT}"
    assert len(lines) == 1 and expected in lines[0] and "move it away" in lines[0], r.stderr
    assert (out / "checkpoint.pt").read_bytes() == content and not (out / "episodes.csv").exists()
    assert (out / ".hydra" / "config.yaml").read_text() == "the record of the run that was here\n"


def test_finished_trials_keep_their_samples(runs):
    """The checkpoint keeps every finished trial's real episodes; their returns are the CSV's."""
    out = _ok(runs, "dependent_gp")
    (trial,) = load_samples(out)
    assert trial["trial"] == 0 and trial["mass_b"] is None and sorted(trial["episodes"]) == [0, 1]
    rows = _episodes(out)
    for agent, episodes in trial["episodes"].items():
        assert len(episodes) == 3  # the random episode and 2 learned ones
        assert all(e.states.shape == (6, 2) and e.actions.shape == (5, 1) for e in episodes)
        returns = rows[rows["agent"] == agent].sort_values("episode")["return"].to_numpy()
        assert np.array_equal(returns, [e.ret for e in episodes])
    swept = load_samples(_ok(runs, "sweep"))
    assert [(t["trial"], t["mass_b"]) for t in swept] == [(0, 1.0), (1, 2.0)]
    _ok(runs, "sweep_resumed")
    resumed = load_samples(runs[0] / "sweep_killed")  # killed after its first episode, then resumed
    for a, b in zip(swept, resumed, strict=True):
        for agent in (0, 1):
            for x, y in zip(a["episodes"][agent], b["episodes"][agent], strict=True):
                assert np.array_equal(x.states, y.states) and np.array_equal(x.rewards, y.rewards)
    with pytest.raises(RunDirectoryError, match="no checkpoint.pt"):
        load_samples(out / "no_such_run")


def test_finished_run_is_skipped(runs):
    _ok(runs, "finished")
    assert "already finished" in runs[1]["finished"].stdout


@pytest.mark.parametrize(
    "name, message",
    [
        ("bad_experiment", "experiment/no_such_experiment"),
        ("bad_mass", "mass must be a positive"),
        ("bad_grid", "mass_grid value -2.0"),
        ("bad_horizon", "horizon must be an integer >= 1, got 0"),
        ("bad_key", "'horizn'"),
        ("bad_type", "'seven'"),
        ("bad_lengthscale", "policy.trig_lengthscale must be a positive finite number, got 0"),
        ("bad_method", "'bfgs'"),
        ("bad_trials_zero", "trials must be an integer >= 1, got 0"),
        ("bad_trials_negative", "trials must be an integer >= 1, got -1"),
        ("bad_trials_fraction", "'1.5'"),
        ("bad_device", "device must be 'cpu', 'cuda' or 'cuda:<index>', got 'tpu'"),
    ],
)
def test_bad_input_exits_with_one_line(runs, name, message):
    tmp, results = runs
    r = results[name]
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], r.stderr
    assert not (tmp / name).exists()  # not even Hydra's record or log: the refused command leaves nothing


def _refused_line(tmp_path: Path, *args: str) -> str:
    """The one stderr line of ``scripts/run.py ARGS``, which must exit with status 2."""
    r = subprocess.run([*RUN, *args], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


def test_a_sweep_with_one_bad_job_starts_none(tmp_path):
    sweep_dir = tmp_path / "sweep"
    line = _refused_line(
        tmp_path, "-m", "+experiment=naive", "optim.method=lbfgs,bfgs", *TINY, f"hydra.sweep.dir={sweep_dir}"
    )
    assert "sweep job [+experiment=naive optim.method=bfgs" in line and "'bfgs'" in line
    assert not sweep_dir.exists()  # the good job did not start either


def test_a_sweep_is_checked_as_its_jobs_will_run():
    from fleet_rl.experiments.compose import check_sweep

    # the default cache_dir resolves ${hydra:runtime.cwd}, as it does in a running job
    check_sweep(["-m", "+experiment=most_similar,all_agents", "seed=0,5", "hydra/launcher=joblib"])
    with pytest.raises(ConfigError, match=r"sweep job \[\+experiment=most_similar seed=0 trials=0\]: trials must"):
        check_sweep(["-m", "+experiment=most_similar,all_agents", "seed=range(0,2)", "trials=1,0"])


def test_a_run_directory_that_is_a_file_gets_one_line(tmp_path):
    (tmp_path / "a_file").write_text("")
    line = _refused_line(tmp_path, "+experiment=naive", *TINY, f"hydra.run.dir={tmp_path / 'a_file'}")
    assert "the run directory cannot be made" in line
