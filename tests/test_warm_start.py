"""Warm-started fits: a refit continues from a previous fit's hyperparameters (PILCO's ``train.m``),
an unusable warm start falls back to the data-based start, and a trial's models carry their
hyperparameters from episode to episode, through a checkpoint too."""

from __future__ import annotations

import logging

import pytest
import torch
from conftest import icm_data
from omegaconf import OmegaConf

from fleet_rl import DependentGP
from fleet_rl.fleet.agents import make_fleet_env
from fleet_rl.fleet.loop import Seeding, Trial, TrialSetup
from fleet_rl.fleet.sharing import DataSharing, Policies


def _data(n: int = 60):
    x, y, t = icm_data(0.8, n=n, outputs=2, seed=3)
    return x, y, t


def _same_state(a: dict, b: dict) -> bool:
    return set(a) == set(b) and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("coupling", ["dependent", "pooled", "independent"])
def test_a_refit_continues_from_the_stored_hyperparameters(coupling):
    x, y, t = _data()
    first = DependentGP(2, coupling=coupling, fit_iterations=30).fit(x[::2], y[::2], t[::2])
    state = first.hyperparameter_state()
    # no refit iterations: the model is exactly where the warm start put it
    held = DependentGP(2, coupling=coupling, refit_iterations=0).fit(x, y, t, warm_start=state)
    assert held.last_fit.start == "warm"
    assert _same_state(held.hyperparameter_state(), state)
    # with a budget it improves on that start, in fewer iterations than the cold fit takes
    warm = DependentGP(2, coupling=coupling, refit_iterations=25).fit(x, y, t, warm_start=state)
    cold = DependentGP(2, coupling=coupling).fit(x, y, t)
    assert warm.last_fit.start == "warm" and cold.last_fit.start == "data"
    assert warm.last_fit.loss <= held.last_fit.loss
    assert warm.last_fit.iterations <= 25
    assert warm.last_fit.loss == pytest.approx(cold.last_fit.loss, abs=0.02)  # nats per sample
    if coupling == "pooled":
        assert torch.equal(warm.correlation, torch.ones(2, 2, dtype=torch.float64))
    if coupling == "independent":
        assert torch.allclose(warm.correlation, torch.eye(2, dtype=torch.float64), atol=1e-15)


def _bad_states(state: dict) -> dict[str, dict]:
    nan = {k: torch.full_like(v, float("nan")) for k, v in state.items()}
    wide = {k: (torch.cat([v, v], -1) if "lengthscale" in k else v) for k, v in state.items()}
    missing = {k: v for k, v in state.items() if "noise" not in k}
    # finite raw values whose likelihood is not: lengthscales that underflow to 0
    zero = {k: (torch.full_like(v, -1e4) if "lengthscale" in k else v) for k, v in state.items()}
    return {"nan": nan, "shape": wide, "missing": missing, "degenerate": zero}


@pytest.mark.parametrize("kind", ["nan", "shape", "missing", "degenerate"])
def test_an_unusable_warm_start_falls_back_to_the_data_based_start(kind, caplog):
    x, y, t = _data()
    state = DependentGP(2, fit_iterations=10).fit(x, y, t).hyperparameter_state()
    cold = DependentGP(2, fit_iterations=40).fit(x, y, t)
    with caplog.at_level(logging.WARNING, logger="fleet_rl.models.dependent_gp"):
        back = DependentGP(2, fit_iterations=40).fit(x, y, t, warm_start=_bad_states(state)[kind])
    assert back.last_fit.start == "fallback"
    assert "warm start of the GP fit not usable" in caplog.text
    # the same fit as from the data, to the last bit
    assert _same_state(back.hyperparameter_state(), cold.hyperparameter_state())
    assert back.last_fit.iterations == cold.last_fit.iterations


def test_refit_iterations_none_ignores_the_warm_start():
    x, y, t = _data()
    state = DependentGP(2, fit_iterations=5).fit(x[:40], y[:40], t[:40]).hyperparameter_state()
    ignored = DependentGP(2, refit_iterations=None).fit(x, y, t, warm_start=state)
    cold = DependentGP(2).fit(x, y, t)
    assert ignored.last_fit.start == "data"
    assert _same_state(ignored.hyperparameter_state(), cold.hyperparameter_state())


@pytest.mark.parametrize("bad", [-1, 1.5, "x"])
def test_a_bad_refit_budget_is_one_clear_error(bad):
    with pytest.raises(ValueError, match="refit_iterations must be a non-negative integer"):
        DependentGP(2, refit_iterations=bad)
    with pytest.raises(ValueError, match="refit_tolerance"):
        DependentGP(2, refit_tolerance=-1e-3)


def _trial(refit_iterations=25) -> Trial:
    model = OmegaConf.create(
        {"_target_": "fleet_rl.models.DependentGP", "coupling": "dependent", "fit_iterations": 20}
        | ({} if refit_iterations == "default" else {"refit_iterations": refit_iterations})
    )
    policy = OmegaConf.create({"_target_": "fleet_rl.pilco.make_policy", "num_basis": 3})
    optim = OmegaConf.create(
        {"method": "lbfgs", "iterations": 2, "lr": 0.01, "restarts": 0, "plateau": 0.01}
        | {"unit_steps": False, "compile": False}
    )
    fleet = make_fleet_env("pendulum", agents=[{"mass": 1.0}, {"mass": 1.5}], max_episode_steps=6)
    setup = TrialSetup(fleet, [0, 1], Policies.per_agent, DataSharing.all, model, policy, optim, 6, Seeding(0))
    return Trial(setup)


def _rows(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if not k.endswith("_seconds")} for r in rows]


def test_a_trial_refits_each_model_from_its_previous_episode():
    trial = _trial()
    trial.step()  # the random episode: no model
    trial.step()
    assert [r["report"].start for r in trial.fit_reports] == ["data"]
    first = trial.fit_states["0|1:dependent"]
    trial.step()
    assert [r["report"].start for r in trial.fit_reports] == ["warm"]
    assert not _same_state(trial.fit_states["0|1:dependent"], first)  # refitted on more data


def test_a_resumed_trial_equals_an_uninterrupted_one():
    whole = _trial()
    rows = [whole.step()[0] for _ in range(4)]
    killed = _trial()
    for _ in range(2):
        killed.step()
    state = killed.snapshot()
    resumed = _trial()
    resumed.restore(state)  # a fresh process: the warm starts come from the checkpoint
    later = [resumed.step()[0] for _ in range(2)]
    assert [r["report"].start for r in resumed.fit_reports] == ["warm"]
    assert [_rows(r) for r in later] == [_rows(r) for r in rows[2:]]
    assert _same_state(resumed.fit_states["0|1:dependent"], whole.fit_states["0|1:dependent"])
