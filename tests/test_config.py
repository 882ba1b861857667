"""Composing the experiments' configs, their settings, and the command line's one-line errors."""

from __future__ import annotations

import pytest
from hydra import compose, initialize_config_module

from fleet_rl.experiments.compose import one_line
from fleet_rl.experiments.config import EXPERIMENTS


def _compose(*overrides):
    with initialize_config_module(config_module="fleet_rl.conf", version_base="1.3"):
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


def test_one_line_joins_causes():
    try:
        try:
            raise RuntimeError("inner\n  detail")
        except RuntimeError as e:
            raise ValueError("outer\nmore") from e
    except ValueError as err:
        assert one_line(err) == "outer more: inner detail"


@pytest.mark.parametrize("name", ["dependent_gp", "target_only"])
def test_make_fleet_without_agents_builds_the_experiments_fleet(name):
    from hydra.utils import instantiate

    from fleet_rl import make_fleet

    cfg = _compose(f"+experiment={name}")
    experiment = instantiate(cfg.env, _convert_="all").envs
    paper = make_fleet(cfg.env.name)
    assert len(paper) == len(experiment)
    for ours, theirs in zip(paper, experiment, strict=True):
        assert vars(ours.unwrapped).keys() >= {"reward_width", "friction"}
        settings = {k: v for k, v in vars(theirs.unwrapped).items() if isinstance(v, int | float | str)}
        assert settings and {k: vars(ours.unwrapped)[k] for k in settings} == settings
    # shared settings can still be overridden; a registered id has no paper fleet
    assert make_fleet("cartpole", noise_std=0.0)[0].unwrapped.noise_std == 0.0
    with pytest.raises(ValueError, match="paper's fleet"):
        make_fleet("fleet_rl/CartPoleSwingUp-v0")
