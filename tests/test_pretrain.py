"""The cart-pole fleet agents' cached pre-training: split between runs, resumed, keyed by what changes results."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_module

import fleet_rl.experiments  # noqa: F401  (registers the config schemas)


def _compose(*overrides):
    with initialize_config_module(config_module="fleet_rl.conf", version_base="1.3"):
        return compose("config", overrides=list(overrides))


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
    from fleet_rl.fleet.state import episodes_to_state, save_state
    from fleet_rl.pilco.episodes import Episode

    def episode(a):
        return Episode(np.full((3, 4), float(a)), np.zeros((2, 1)), np.ones(2))

    computed = []
    monkeypatch.setattr(pretrain, "pretrain_key", lambda cfg, fleet, a: str(a) * 64)
    monkeypatch.setattr(
        pretrain, "pretrain_agent", lambda cfg, fleet, a, partial: (computed.append(a) or [episode(a)], [], {})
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
    from fleet_rl.experiments.runner import build_plan
    from fleet_rl.fleet import pretrain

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


@pytest.mark.parametrize("override", ["optim.compile=true", "model.inducing_jitter=1e-4", "policy.form=pseudo"])
def test_every_result_relevant_key_enters_the_pretraining_key(override):
    from fleet_rl.experiments.runner import build_plan
    from fleet_rl.fleet.pretrain import pretrain_key

    def key(*overrides):
        cfg = _compose("+experiment=all_agents", "seed=0", "cache_dir=cache", *overrides)
        return pretrain_key(cfg, build_plan(cfg).base, 1)

    assert key(override) != key()
