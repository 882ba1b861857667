"""The policy search's rollouts on another device (``device=cuda``).

The tests marked ``cuda`` run where torch sees a GPU and are deselected elsewhere (``conftest.py``;
``python -m pytest -m cuda`` runs only them). On a CPU-only machine the
meta-device test still checks that a rollout creates every tensor on the device of its inputs (a
tensor created on the CPU would meet a meta tensor and raise).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import torch
from conftest import random_terms

from fleet_rl._checks import rollout_device
from fleet_rl.models.moments import stack_terms
from fleet_rl.pilco.episodes import make_policy
from fleet_rl.pilco.lockstep import Request, evaluate_returns, lockstep_map
from fleet_rl.pilco.policy import PolicyBatch
from fleet_rl.pilco.rollout import RolloutError, TaskSpec, rollout
from fleet_rl.pilco.search import optimise_policy

ROOT = Path(__file__).resolve().parents[1]


def _policy(spec: TaskSpec, seed: int, form: str, squash: str = "sin", noisy: bool = False):
    g = torch.Generator().manual_seed(seed)
    return make_policy(spec, 6, g, form=form, squash=squash, noisy_input=noisy)


@pytest.mark.parametrize("env", ["pendulum", "cartpole"])
@pytest.mark.parametrize(("form", "squash", "noisy"), [("weights", "sin", False), ("pseudo", "gsat", True)])
def test_a_rollout_creates_its_tensors_on_its_inputs_device(monkeypatch, env, form, squash, noisy):
    spec = getattr(TaskSpec, env)()
    d, e = len(spec.gp_inputs) + 1, spec.state_dim
    gps = [random_terms(s, 20, d, e) for s in range(2)]
    policies = [_policy(spec, s, form, squash, noisy) for s in range(2)]
    # meta tensors hold no values: every check on them reads "no failure" (False), so the forward
    # pass runs to the end, where the check that the rewards are finite reads "not finite"
    real_bool = torch.Tensor.__bool__
    monkeypatch.setattr(torch.Tensor, "__bool__", lambda t: False if t.device.type == "meta" else real_bool(t))
    with pytest.raises((RolloutError, NotImplementedError)):
        rollout(PolicyBatch(policies, device="meta"), stack_terms(gps).to("meta"), spec.to("meta"), 4)


def test_a_request_for_the_cpu_gives_the_default_bits():
    spec = TaskSpec.pendulum()
    policy, gp = _policy(spec, 0, "pseudo"), random_terms(0)
    value, grads = evaluate_returns(Request(policy, gp, spec, 10))
    value_cpu, grads_cpu = evaluate_returns(Request(policy, gp, spec, 10, device="cpu"))
    assert torch.equal(value, value_cpu) and all(torch.equal(a, b) for a, b in zip(grads, grads_cpu, strict=True))


def test_rollout_device_names_what_it_accepts():
    assert rollout_device("cpu") is None
    with pytest.raises(ValueError, match="device must be 'cpu', 'cuda' or 'cuda:<index>', got 'tpu'"):
        rollout_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="torch sees no CUDA device"):
            rollout_device("cuda")


@pytest.mark.cuda
@pytest.mark.parametrize("form", ["weights", "pseudo", "congp"])
def test_cuda_rollouts_agree_with_the_cpu_to_rounding(form):
    spec = TaskSpec.pendulum()
    policies, gps = [_policy(spec, s, form) for s in range(3)], [random_terms(s) for s in range(3)]
    on_cpu = lockstep_map(lambda i: evaluate_returns(Request(policies[i], gps[i], spec, 15)), range(3))
    on_gpu = lockstep_map(lambda i: evaluate_returns(Request(policies[i], gps[i], spec, 15, device="cuda")), range(3))
    for (v, g), (vc, gc) in zip(on_cpu, on_gpu, strict=True):
        assert vc.device.type == "cpu" and all(x.device.type == "cpu" for x in gc)
        torch.testing.assert_close(vc, v, rtol=1e-9, atol=1e-12)
        for a, b in zip(gc, g, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-7, atol=1e-10)


@pytest.mark.cuda
def test_a_policy_search_on_cuda_leaves_its_policy_on_the_cpu():
    spec = TaskSpec.pendulum()
    policy = _policy(spec, 0, "pseudo")
    value = optimise_policy(policy, random_terms(0), spec, 10, iterations=3, progress=False, device="cuda")
    assert value > 0 and all(p.device.type == "cpu" for p in policy.parameters())


@pytest.mark.cuda
def test_the_command_line_runs_an_experiment_with_device_cuda(tmp_path):
    out = tmp_path / "run"
    tiny = ["episodes=1", "horizon=5", "optim.iterations=2", "model.fit_iterations=5", "trials=2"]
    cmd = [sys.executable, str(ROOT / "scripts" / "run.py"), "+experiment=dependent_gp", *tiny, "device=cuda"]
    r = subprocess.run([*cmd, f"hydra.run.dir={out}"], cwd=tmp_path, env=os.environ, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    rows = pd.read_csv(out / "episodes.csv")
    assert set(rows["seed"]) == {0, 1} and rows["return"].notna().all()
