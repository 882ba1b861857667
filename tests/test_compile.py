"""The torch.compile d rollout step (``rollout(..., compile=True)``) against the eager one.

All tests here use the same task and policy flags (the cart-pole experiments': ``congp`` policy,
gSat squashing, noisy policy input), so the process compiles one graph (30-90 s) and the tests
after the first reuse it.
"""

import pytest
import torch
from test_pilco import _toy_gp

from fleet_rl.pilco.policy import RBFPolicy
from fleet_rl.pilco.rollout import RolloutError, TaskSpec, rollout
from fleet_rl.pilco.search import optimise_policy

SPEC = TaskSpec.cartpole()


def _policy(seed=0):
    g = torch.Generator().manual_seed(seed)
    return RBFPolicy(5, 1, u_max=10.0, num_basis=4, generator=g, squash="gsat", form="congp", noisy_input=True)


def _gp(n=25, seed=0):
    gp = _toy_gp(SPEC, n=n, seed=seed)
    gp.noise_var = torch.tensor([0.01, 0.02, 0.03, 0.04])
    return gp


def _run(gp, spec, compile, horizon=6, seed=0, recompute=None):
    pol = _policy(seed)
    r, m, c = rollout(pol, gp, spec, horizon, compile=compile, recompute=recompute)
    r.sum().backward()
    return [r, m, c] + [p.grad for p in pol.parameters()]


def test_compiled_rollout_equals_eager_and_keeps_one_graph_over_n():
    from torch._dynamo.utils import counters

    spec, graphs = SPEC, None
    for n in (20, 33):  # a later episode has more points: the same graph must serve it
        gp = _gp(n=n, seed=n)
        eager, compiled = _run(gp, spec, False), _run(gp, spec, True)
        for x, y in zip(eager, compiled, strict=True):
            torch.testing.assert_close(y, x, rtol=1e-11, atol=1e-13)
        assert all(torch.equal(x, y) for x, y in zip(compiled, _run(gp, spec, True), strict=True))  # deterministic
        if graphs is None:
            graphs = counters["stats"]["unique_graphs"]
    assert counters["stats"]["unique_graphs"] == graphs


def test_compiled_rollout_recomputed_in_the_backward_pass_equals_eager():
    """The recompute path (``torch.utils.checkpoint`` around each compiled step, used from RECOMPUTE_N points)."""
    gp = _gp(n=20, seed=5)
    eager, compiled = _run(gp, SPEC, False), _run(gp, SPEC, True, recompute=True)
    for x, y in zip(eager, compiled, strict=True):
        torch.testing.assert_close(y, x, rtol=1e-11, atol=1e-13)


def test_compiled_rollout_raises_like_the_eager_one():
    spec, gp = SPEC, _gp()
    gp.beta[1, 3] = float("nan")
    messages = []
    for compile in (False, True):
        with pytest.raises(RolloutError) as err:
            _run(gp, spec, compile)
        messages.append(str(err.value))
    assert messages[0] == messages[1] and "step 0" in messages[0]


def test_compiled_policy_search_follows_the_eager_one():
    spec, gp = SPEC, _gp()
    values, params = [], []
    for compile in (False, True):
        pol = _policy(1)
        values.append(optimise_policy(pol, gp, spec, horizon=6, iterations=3, progress=False, compile=compile))
        params.append(torch.cat([p.detach().reshape(-1) for p in pol.parameters()]))
    assert values[1] == pytest.approx(values[0], rel=1e-9)
    torch.testing.assert_close(params[1], params[0], rtol=1e-7, atol=1e-9)


def test_compiled_rollout_gives_a_problem_the_same_bits_in_any_batch_and_alone():
    """The batch size is dynamic in the one compiled graph, and a single problem runs padded to
    two, so a problem's value and gradients do not depend on the batch (as eagerly; one thread)."""
    from torch._dynamo.utils import counters

    from fleet_rl.models.moments import stack_terms
    from fleet_rl.pilco.policy import PolicyBatch

    gps = [_gp(n=21, seed=10 + i) for i in range(3)]
    policies = [_policy(20 + i) for i in range(3)]

    def run(idx):
        batch = [policies[i] for i in idx]
        for p in batch:
            p.zero_grad()
        policy = batch[0] if len(idx) == 1 else PolicyBatch(batch)
        terms = gps[idx[0]] if len(idx) == 1 else stack_terms([gps[i] for i in idx])
        r, _, _ = rollout(policy, terms, SPEC, 6, compile=True)
        r.sum().backward()
        return {i: [r[j].detach()] + [p.grad.clone() for p in policies[i].parameters()] for j, i in enumerate(idx)}

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        results = [run([0, 1, 2])]
        graphs = counters["stats"]["unique_graphs"]
        results += [run([2, 0]), run([1]), run([0]), run([2])]
    finally:
        torch.set_num_threads(threads)
    assert counters["stats"]["unique_graphs"] == graphs  # one graph for every batch size
    for i in range(3):
        got = [res[i] for res in results if i in res]
        assert len(got) >= 2
        for other in got[1:]:
            assert all(torch.equal(x, y) for x, y in zip(got[0], other, strict=True))
