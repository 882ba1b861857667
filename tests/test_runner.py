"""The experiment runner: refusing a run, the overrides its errors suggest."""

from __future__ import annotations

import pytest
import torch
from hydra import compose, initialize_config_module

import fleet_rl.experiments  # noqa: F401  (registers the config schemas)
from fleet_rl.errors import RunDirectoryError


def _compose(*overrides):
    with initialize_config_module(config_module="fleet_rl.conf", version_base="1.3"):
        return compose("config", overrides=list(overrides))


def test_suggested_overrides_give_the_value_back():
    """The override that the "pass ... to continue it" error names parses to the stored value."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from fleet_rl.experiments.runner import _override

    parser = OverridesParser.create()
    for value in (0.0, 1e-6, 1e-8, 1.234567e-7, 2.5, True, False):
        (override,) = parser.parse_overrides([_override("model", "inducing_jitter", value)])
        parsed = override.value()
        assert parsed == value and isinstance(parsed, bool) == isinstance(value, bool), (value, parsed)


def test_a_refused_run_closes_its_environments(tmp_path, monkeypatch):
    """A checkpoint of another config is refused before any compute, and the plan's envs are
    closed on that path too (as on the finished, stopped and lock-refused ones)."""
    from fleet_rl.experiments import runner
    from fleet_rl.experiments.checkpoint import config_hash
    from fleet_rl.fleet.state import FORMAT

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

    from fleet_rl.experiments import runner
    from fleet_rl.experiments.provenance import machine

    tiny = ["+experiment=target_only", "env=pendulum", "episodes=1", "horizon=3", "optim.iterations=1"]
    tiny += ["model.fit_iterations=2", "threads=1", "progress=false", "optim.compile=false", "optim.restarts=0"]
    runner.run_experiment(_compose(*tiny, "stop_after_episode=0"), tmp_path)
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["machines"] == [machine()] and not status["finished"]
    monkeypatch.setattr(runner, "machine", lambda: "another CPU; torch x (AVX512); gpytorch y; numpy z")
    runner.run_experiment(_compose(*tiny), tmp_path)
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["finished"] and status["machines"] == [machine(), runner.machine()]


def _full_disk(monkeypatch):
    """Make the next ``os.fsync`` fail as a full disk does."""
    import errno
    import os

    def fsync(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", fsync)


def test_a_full_disk_is_one_line_and_leaves_the_file_as_it_was(tmp_path, monkeypatch):
    from fleet_rl._files import atomic_write_text
    from fleet_rl.errors import WriteError

    target = tmp_path / "episodes.csv"
    atomic_write_text(target, "before\n")
    with monkeypatch.context() as m:
        _full_disk(m)
        with pytest.raises(WriteError) as err:
            atomic_write_text(target, "after\n")
    message = str(err.value)
    assert "\n" not in message and str(target) in message and "no space left on device" in message
    assert "last finished episode" in message and "run the same command again" in message
    assert target.read_text() == "before\n" and [p.name for p in tmp_path.iterdir()] == ["episodes.csv"]


def test_a_run_stopped_by_a_full_disk_continues_to_the_uninterrupted_rows(tmp_path, monkeypatch):
    """The checkpoint of episode 1 cannot be written: the run stops with WriteError, episode 0's
    checkpoint stays, and the same command, once there is space, gives the rows of a run that never
    stopped (timings aside)."""
    import pandas as pd

    from fleet_rl.errors import WriteError
    from fleet_rl.experiments import runner
    from fleet_rl.fleet import state

    tiny = ["episodes=2", "horizon=5", "optim.iterations=2", "model.fit_iterations=3", "threads=1", "progress=false"]
    cfg = _compose("+experiment=target_only", "env=pendulum", *tiny)
    runner.run_experiment(cfg, tmp_path / "whole")
    real, saves = state.atomic_write_bytes, []

    def save_on_a_filling_disk(path, data):
        saves.append(path)
        if len(saves) == 2:  # the checkpoint after episode 1
            with monkeypatch.context() as m:
                _full_disk(m)
                real(path, data)
        real(path, data)

    with monkeypatch.context() as m:
        m.setattr(state, "atomic_write_bytes", save_on_a_filling_disk)
        with pytest.raises(WriteError, match="checkpoint.pt"):
            runner.run_experiment(cfg, tmp_path / "stopped")
    assert torch.load(tmp_path / "stopped" / "checkpoint.pt", weights_only=True)["trials"]
    runner.run_experiment(cfg, tmp_path / "stopped")

    def rows(run):
        return pd.read_csv(tmp_path / run / "episodes.csv").drop(columns=["fit_seconds", "policy_seconds"])

    pd.testing.assert_frame_equal(rows("stopped"), rows("whole"))
