"""Lockstep batching: every problem of a batch gets the bits it gets alone (rollout, gradient, search)."""

import pytest
import torch
from conftest import random_terms

from fleet_rl.models.moments import MomentMatchingError, PredictiveTerms, stack_terms
from fleet_rl.pilco.episodes import make_policy
from fleet_rl.pilco.lockstep import Request, evaluate_returns, lockstep_map
from fleet_rl.pilco.policy import PolicyBatch
from fleet_rl.pilco.rollout import TaskSpec, rollout
from fleet_rl.pilco.search import optimise_policy

SPEC = TaskSpec.pendulum()


def _gp(seed: int, n: int = 40) -> PredictiveTerms:
    return random_terms(seed, n)


def _policy(seed: int, form: str = "pseudo", noisy: bool = False):
    return make_policy(SPEC, 8, torch.Generator().manual_seed(seed), form=form, noisy_input=noisy)


def _values_and_grads(policies, gps):
    for p in policies:
        p.zero_grad()
    rewards, means, covs = rollout(PolicyBatch(policies), stack_terms(gps), SPEC, 15)
    (-rewards.sum()).backward()
    return rewards.detach(), covs.detach(), [[q.grad.clone() for q in p.parameters()] for p in policies]


@pytest.mark.parametrize(("form", "noisy"), [("pseudo", False), ("weights", True), ("congp", False)])
def test_batched_rollout_equals_each_problem_alone_bit_for_bit(form, noisy):
    gps = [_gp(s) for s in range(5)]
    policies = [_policy(10 + s, form, noisy) for s in range(5)]
    rb, cb, gb = _values_and_grads(policies, gps)
    for b in range(5):
        r1, c1, g1 = _values_and_grads([policies[b]], [gps[b]])
        assert torch.equal(r1[0], rb[b]) and torch.equal(c1[0], cb[b])
        assert all(torch.equal(x, y) for x, y in zip(g1[0], gb[b], strict=True))
    # and a subset of the batch, in another order
    rs, _, _ = _values_and_grads([policies[3], policies[1]], [gps[3], gps[1]])
    assert torch.equal(rs[0], rb[3]) and torch.equal(rs[1], rb[1])


def test_batched_rollout_rejects_mismatched_batches():
    with pytest.raises(ValueError, match="2 GPs and 3 policies"):
        rollout(PolicyBatch([_policy(s) for s in range(3)]), stack_terms([_gp(0), _gp(1)]), SPEC, 3)
    with pytest.raises(ValueError, match="share form"):
        PolicyBatch([_policy(0, "pseudo"), _policy(1, "weights")])
    with pytest.raises(ValueError, match="one unbatched shape"):
        stack_terms([_gp(0, 10), _gp(1, 12)])


def _search(args):
    seed, n, method = args
    policy = _policy(seed)
    value = optimise_policy(policy, _gp(seed, n), SPEC, 10, iterations=6, method=method, progress=False)
    return value, {k: v.clone() for k, v in policy.state_dict().items()}


@pytest.mark.parametrize("method", ["lbfgs", "minimize"])
def test_policy_searches_in_lockstep_equal_each_search_alone(method):
    # four problems, one of another size (its own batch); each keeps its own optimiser state
    problems = [(0, 30, method), (1, 30, method), (2, 30, method), (3, 45, method)]
    together = lockstep_map(_search, problems)
    for prob, (value, state) in zip(problems, together, strict=True):
        alone_value, alone_state = _search(prob)
        assert value == alone_value
        assert all(torch.equal(state[k], alone_state[k]) for k in state)
    assert len({v for v, _ in together}) == 4  # distinct problems, distinct optima


def test_a_failing_problem_fails_alone():
    bad = _gp(1)
    bad.beta = bad.beta.clone()
    bad.beta[0, 0] = float("nan")

    def value(gp):
        return evaluate_returns(Request(_policy(0), gp, SPEC, 5, grad=False))[0]

    good_alone = value(_gp(0))

    def run(gp):
        try:
            return value(gp)
        except MomentMatchingError as err:
            return err

    good, failed = lockstep_map(run, [_gp(0), bad])
    assert torch.equal(good, good_alone)
    assert isinstance(failed, MomentMatchingError) and "non-finite" in str(failed)


def test_lockstep_map_reraises_the_first_error_after_all_calls_end():
    done = []

    def fn(i):
        if i == 0:
            raise KeyError("first")
        done.append(i)
        return i

    with pytest.raises(KeyError, match="first"):
        lockstep_map(fn, [0, 1, 2])
    assert sorted(done) == [1, 2]


@pytest.mark.skipif(not torch.backends.mkl.is_available(), reason="the strict mode is MKL's")
def test_importing_fleet_rl_before_computing_selects_mkls_strict_mode():
    """The bit-for-bit promise rests on MKL's AUTO,STRICT mode, which fleet_rl selects at import;
    a process that computed with torch before importing fleet_rl cannot get it, and is told so."""
    import os
    import subprocess
    import sys

    from fleet_rl._blas import strict_blas

    assert strict_blas()  # this process imported fleet_rl (conftest) before computing
    late = "import torch; torch.ones(3, 3) @ torch.ones(3, 3); import fleet_rl._blas as b; print(b.strict_blas())"
    env = {k: v for k, v in os.environ.items() if k != "MKL_CBWR"}  # fleet_rl set it for child processes
    out = subprocess.run([sys.executable, "-c", late], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "False"


def test_a_problem_waiting_outside_does_not_hold_back_the_others():
    """A problem blocked on something outside its lockstep (another process's lock) under
    ``waiting_outside`` lets the others' rollouts run; without it they would wait for it."""
    import threading

    from fleet_rl.pilco.lockstep import waiting_outside

    gate, gp = threading.Event(), _gp(0)

    def fn(i):
        if i == 0:
            with waiting_outside():
                return gate.wait(timeout=30)  # set by the other problem once its rollout has run
        value = evaluate_returns(Request(_policy(1), gp, SPEC, 5, grad=False))[0]
        gate.set()
        return value

    waited, value = lockstep_map(fn, [0, 1])
    assert waited is True and torch.isfinite(value)
