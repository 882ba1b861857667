"""The experiment runner: refusing a run, the overrides its errors suggest."""

from __future__ import annotations

import pytest
import torch
from hydra import compose, initialize_config_dir

from fleet_rl.errors import RunDirectoryError
from fleet_rl.fleet.cli import CONFIG_DIR


def _compose(*overrides):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose("config", overrides=list(overrides))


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


def test_a_run_records_every_machine_that_ran_part_of_it(tmp_path, monkeypatch):
    """status.json's ``machines``: the machine of each process that ran part of the run, in order
    (a resumed run on another CPU or library build continues with that machine's rounding)."""
    import json

    from fleet_rl.fleet import runner
    from fleet_rl.fleet.provenance import machine

    tiny = ["+experiment=target_only", "env=pendulum", "episodes=1", "horizon=3", "optim.iterations=1"]
    tiny += ["model.fit_iterations=2", "threads=1", "progress=false", "optim.compile=false", "optim.restarts=0"]
    runner.run_experiment(_compose(*tiny, "stop_after_episode=0"), tmp_path)
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["machines"] == [machine()] and not status["finished"]
    monkeypatch.setattr(runner, "machine", lambda: "another CPU; torch x (AVX512); gpytorch y; numpy z")
    runner.run_experiment(_compose(*tiny), tmp_path)
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["finished"] and status["machines"] == [machine(), runner.machine()]
