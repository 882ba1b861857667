import math

import pytest
import torch
from conftest import reference_vectors

from fleet_rl.models.moments import PredictiveTerms, moment_match
from fleet_rl.pilco.policy import RBFPolicy
from fleet_rl.pilco.reward import expected_saturating_reward, saturating_reward
from fleet_rl.pilco.rollout import RolloutError, TaskSpec, rollout
from fleet_rl.pilco.search import expected_return, optimise_policy, optimise_with_restarts
from fleet_rl.pilco.transforms import squash_moments, trig_moments


def _t(x):
    return torch.tensor(x, dtype=torch.float64)


def _mc_moments(samples_in, samples_out):
    n = samples_in.shape[0]
    mo = samples_out.mean(0)
    cov = torch.cov(samples_out.T).reshape(samples_out.shape[1], samples_out.shape[1])
    cross = (samples_in - samples_in.mean(0)).T @ (samples_out - mo) / (n - 1)
    return mo, cov, cross


def test_trig_matches_pilco():
    r = reference_vectors("trig")
    m, s, v = trig_moments(_t(r["input_mean"])[None], _t(r["input_cov"])[None], r["angle_index_zero_based"])
    torch.testing.assert_close(m[0], _t(r["mean_sin_cos"]), atol=1e-8, rtol=0)
    torch.testing.assert_close(s[0], _t(r["cov_sin_cos"]), atol=1e-8, rtol=0)
    torch.testing.assert_close(_t(r["input_cov"]) @ v[0], _t(r["input_cross_cov"]), atol=1e-8, rtol=0)


def test_sin_squash_matches_pilco():
    r = reference_vectors("sin_squash")
    m, s, v = squash_moments(_t([[r["input_mean"]]]), _t([[[r["input_var"]]]]), r["max"])
    assert abs(m.item() - r["output_mean"]) < 1e-8
    assert abs(s.item() - r["output_var"]) < 1e-8
    assert abs(r["input_var"] * v.item() - r["input_output_cov"]) < 1e-8


def test_saturating_reward_matches_pilco():
    r = reference_vectors("sat_cost")
    w = _t(r["W"])
    width = (2.0 / w[0, 0]).sqrt().item()
    assert torch.allclose(w, (2.0 / width**2) * torch.eye(3))
    e = expected_saturating_reward(_t(r["input_mean"]), _t(r["input_cov"]), _t(r["target"]), width)
    assert abs((1 - e.item()) - r["expected_cost"]) < 1e-8


def _gauss(d, seed):
    g = torch.Generator().manual_seed(seed)
    a = 0.4 * torch.randn(d, d, generator=g)
    return 0.3 * torch.randn(d, generator=g), a @ a.T + 0.05 * torch.eye(d)


def _samples(mean, cov, n=400_000, seed=0):
    g = torch.Generator().manual_seed(seed)
    return mean + torch.randn(n, mean.shape[0], generator=g) @ torch.linalg.cholesky(cov).T


def test_trig_and_squash_against_monte_carlo():
    mean, cov = _gauss(3, 1)
    xs = _samples(mean, cov)
    m, s, v = trig_moments(mean[None], cov[None], 2)
    mm, ms, mc = _mc_moments(xs, torch.stack([torch.sin(xs[:, 2]), torch.cos(xs[:, 2])], -1))
    torch.testing.assert_close(m[0], mm, atol=4e-3, rtol=0)
    torch.testing.assert_close(s[0], ms, atol=4e-3, rtol=0)
    torch.testing.assert_close(cov @ v[0], mc, atol=4e-3, rtol=0)
    for kind, fn in [
        ("sin", lambda z: 2.0 * torch.sin(z)),
        ("gsat", lambda z: 2.0 * (9 * torch.sin(z) + torch.sin(3 * z)) / 8),
    ]:
        m, s, v = squash_moments(mean[None, :1], cov[None, :1, :1], 2.0, kind)
        mm, ms, mc = _mc_moments(xs[:, :1], fn(xs[:, :1]))
        torch.testing.assert_close(m[0], mm, atol=1e-2, rtol=0)
        torch.testing.assert_close(s[0], ms, atol=1e-2, rtol=0)
        torch.testing.assert_close(cov[:1, :1] @ v[0], mc, atol=1e-2, rtol=0)


def test_rbf_policy_moments_against_monte_carlo():
    g = torch.Generator().manual_seed(3)
    pol = RBFPolicy(3, 1, u_max=2.5, num_basis=10, generator=g)
    with torch.no_grad():
        pol.weights.mul_(10.0)
    mean, cov = _gauss(3, 4)
    xs = _samples(mean, cov)
    with torch.no_grad():
        # the unsquashed RBF output is matched exactly; squashing assumes it Gaussian (as PILCO does)
        m, s, v = moment_match(pol._terms(), mean[None], cov[None])
        mm, ms, mc = _mc_moments(xs, pol.unsquashed(xs))
        torch.testing.assert_close(m[0], mm, atol=1e-2, rtol=0)
        torch.testing.assert_close(s[0], ms, atol=2e-2, rtol=0)
        torch.testing.assert_close(cov @ v[0], mc, atol=1e-2, rtol=0)
        um, us, uv = pol.moments(mean[None], cov[None])
        sm, ss, sv = squash_moments(m, s, 2.5)
        torch.testing.assert_close(um, sm)
        torch.testing.assert_close(us, ss)
        torch.testing.assert_close(uv, v @ sv)


def test_expected_reward_against_monte_carlo():
    mean, cov = _gauss(2, 5)
    xs = _samples(mean, cov)
    target = torch.tensor([0.1, 0.4])
    e = expected_saturating_reward(mean, cov, target, 0.5)
    mc = saturating_reward(xs, target, 0.5).mean()
    assert abs(e.item() - mc.item()) < 3e-3


def _toy_gp(spec, n=25, seed=0):
    g = torch.Generator().manual_seed(seed)
    d = len(spec.gp_inputs) + 1
    return PredictiveTerms(
        inputs=torch.randn(n, d, generator=g),
        beta=0.1 * torch.randn(spec.state_dim, n, generator=g),
        lengthscales=1.0 + torch.rand(spec.state_dim, d, generator=g),
        signal_var=0.5 + torch.rand(spec.state_dim, generator=g),
        k_inv=torch.eye(n).expand(spec.state_dim, n, n) * 0.01,
        prior_scale=torch.ones(spec.state_dim),
    )


@pytest.mark.parametrize(("form", "noisy"), [("weights", False), ("pseudo", False), ("congp", False), ("congp", True)])
def test_rollout_gradcheck_wrt_policy_parameters(form, noisy):
    spec = TaskSpec.pendulum()
    gp = _toy_gp(spec, n=8)
    gp.noise_var = _t([0.05, 0.02])
    pol = RBFPolicy(
        3, 1, u_max=2.5, num_basis=3, generator=torch.Generator().manual_seed(0), form=form, noisy_input=noisy
    )
    names = [k for k, _ in pol.named_parameters()]

    def f(*params):
        for k, p in zip(names, params, strict=True):
            setattr(pol, k, p)
        return expected_return(pol, gp, spec, horizon=3)

    params = tuple(p.detach().clone().requires_grad_(True) for p in pol.parameters())
    for k in names:
        delattr(pol, k)
    assert torch.autograd.gradcheck(f, params)


def test_rollout_recompute_gives_the_same_values_and_gradients():
    spec = TaskSpec.cartpole()
    gp = _toy_gp(spec, n=12)
    out = []
    for recompute in (False, True):
        pol = RBFPolicy(5, 1, u_max=10.0, num_basis=4, generator=torch.Generator().manual_seed(2))
        r, m, c = rollout(pol, gp, spec, horizon=5, recompute=recompute)
        r.sum().backward()
        out.append([r, m, c] + [p.grad for p in pol.parameters()])
    for x, y in zip(*out, strict=True):
        assert torch.equal(x, y)


def test_rollout_shapes_and_psd():
    spec = TaskSpec.cartpole()
    pol = RBFPolicy(5, 1, u_max=10.0, generator=torch.Generator().manual_seed(1))
    rewards, means, covs = rollout(pol, _toy_gp(spec), spec, horizon=6)
    assert rewards.shape == (1, 6) and means.shape == (1, 7, 4) and covs.shape == (1, 7, 4, 4)
    assert (torch.linalg.eigvalsh(covs.detach()) > -1e-10).all()
    assert ((rewards >= 0) & (rewards <= 1)).all()


def test_nan_in_rollout_raises_with_step():
    spec = TaskSpec.pendulum()
    gp = _toy_gp(spec)
    gp.beta[1, 3] = float("nan")
    pol = RBFPolicy(3, 1, u_max=2.5, generator=torch.Generator().manual_seed(0))
    with pytest.raises(RolloutError, match="step 0"):
        rollout(pol, gp, spec, horizon=4)
    with pytest.raises(RolloutError):
        optimise_policy(pol, gp, spec, horizon=4, iterations=2, progress=False)


def test_negative_gp_variance_is_reported_as_such():
    """A model whose weighted inverse overshoots (as an ill-conditioned FITC did) predicts a negative
    variance; the next step's error names the indefinite state covariance and the output."""
    spec = TaskSpec.pendulum()
    gp = _toy_gp(spec)
    k_inv = gp.k_inv.clone()
    k_inv[1] = 50.0 * torch.eye(k_inv.shape[-1])  # tr(K^-1 Q) far above the signal variance
    gp.k_inv = k_inv
    pol = RBFPolicy(3, 1, u_max=2.5, generator=torch.Generator().manual_seed(0))
    msg = r"step 1: .*; the state covariance after step 0 is indefinite .*output\(s\) \[1\]"
    with pytest.raises(RolloutError, match=msg):
        rollout(pol, gp, spec, horizon=4)


@pytest.mark.parametrize("method", ["lbfgs", "minimize"])
def test_policy_search_improves_expected_return(method):
    spec = TaskSpec.pendulum()
    gp = _toy_gp(spec)
    pol = RBFPolicy(3, 1, u_max=2.5, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        before = expected_return(pol, gp, spec, 10).item()
    after = optimise_policy(pol, gp, spec, horizon=10, iterations=10, progress=False, method=method)
    with torch.no_grad():
        assert abs(expected_return(pol, gp, spec, 10).item() - after) < 1e-12
    assert after >= before


def test_restarts_only_on_plateau_and_keep_the_best():
    spec = TaskSpec.pendulum()
    gp = _toy_gp(spec)
    gen = torch.Generator().manual_seed(3)
    made = []

    def fresh():
        made.append(RBFPolicy(3, 1, u_max=2.5, generator=gen))
        return made[-1]

    kw = dict(iterations=3, progress=False)
    pol = RBFPolicy(3, 1, u_max=2.5, generator=torch.Generator().manual_seed(0))
    start = pol.state_dict()
    first = optimise_policy(RBFPolicy(3, 1, u_max=2.5, generator=torch.Generator().manual_seed(0)), gp, spec, 6, **kw)
    # never stuck: no fresh policy is drawn
    assert optimise_with_restarts(pol, gp, spec, 6, fresh, restarts=2, plateau=-1.0, **kw) == first
    assert made == []
    # always "stuck": every restart is tried and the best policy is the one left in place
    pol.load_state_dict(start)
    best = optimise_with_restarts(pol, gp, spec, 6, fresh, restarts=2, plateau=float("inf"), **kw)
    assert len(made) == 2 and best >= first
    with torch.no_grad():
        assert abs(expected_return(pol, gp, spec, 6).item() - best) < 1e-12
    with pytest.raises(ValueError, match="restarts"):
        optimise_with_restarts(pol, gp, spec, 6, fresh, restarts=-1, **kw)


def test_a_start_that_cannot_be_rolled_out_hands_over_to_fresh_policies():
    """A broken starting policy (NaN centres: the first rollout raises) is replaced, not fatal."""
    spec = TaskSpec.pendulum()
    gp = _toy_gp(spec)
    kw = dict(iterations=3, progress=False)

    def broken():
        pol = RBFPolicy(3, 1, u_max=2.5, generator=torch.Generator().manual_seed(0))
        with torch.no_grad():
            pol.centres.fill_(float("nan"))
        return pol

    with pytest.raises(RolloutError, match="rollout step 0"):
        optimise_with_restarts(broken(), gp, spec, 6, broken, restarts=0, **kw)
    # the fresh policies take over, searched side by side; the result is the best of their searches
    gen = torch.Generator().manual_seed(5)
    made = []

    def fresh():
        made.append(RBFPolicy(3, 1, u_max=2.5, generator=gen))
        return made[-1]

    pol = broken()
    best = optimise_with_restarts(pol, gp, spec, 6, fresh, restarts=2, plateau=-1.0, **kw)
    again = torch.Generator().manual_seed(5)
    alone = [optimise_policy(RBFPolicy(3, 1, u_max=2.5, generator=again), gp, spec, 6, **kw) for _ in range(2)]
    assert len(made) == 2 and best == max(alone) and math.isfinite(best)
    with torch.no_grad():
        assert abs(expected_return(pol, gp, spec, 6).item() - best) < 1e-12
    # every policy broken: one error that says how many were tried
    with pytest.raises(RolloutError, match="none of the 3 policies tried could be rolled out"):
        optimise_with_restarts(broken(), gp, spec, 6, broken, restarts=2, **kw)


@pytest.mark.parametrize("form", ["tip", "state"])
@pytest.mark.parametrize("env_name", ["pendulum", "cartpole"])
def test_planner_reward_equals_env_reward(form, env_name):
    """The planner's expected reward of a (nearly) deterministic state equals the env's reward."""
    import gymnasium as gym

    from fleet_rl.envs.fleet import ENV_IDS
    from fleet_rl.pilco.rollout import _augment

    spec = TaskSpec.pendulum(reward_form=form) if env_name == "pendulum" else TaskSpec.cartpole(reward_form=form)
    env = gym.make(ENV_IDS[env_name], reward_form=form).unwrapped
    state = torch.tensor([2.5, 0.3] if env_name == "pendulum" else [0.2, -0.1, 2.8, 0.4])
    joint = _augment(spec, state[None], 1e-14 * torch.eye(len(state))[None])
    r = expected_saturating_reward(joint.mean @ spec.tip.T, spec.tip @ joint.cov @ spec.tip.T, spec.target)
    assert abs(r.item() - env.reward(state.numpy())) < 1e-9
    with pytest.raises(ValueError, match="reward_form"):
        gym.make(ENV_IDS[env_name], reward_form="height")


def test_pilco_loop_and_plateau_restarts():
    import gymnasium as gym

    from fleet_rl.envs.fleet import PENDULUM_ID
    from fleet_rl.fleet import pilco

    def run(restarts):
        env = gym.make(PENDULUM_ID)
        kw = dict(episodes=1, horizon=5, iterations=3, seed=0, model_kwargs={"fit_iterations": 10}, progress=False)
        return pilco(env, TaskSpec.pendulum(), restarts=restarts, plateau=float("inf"), **kw)

    plain, restarted = run(0), run(2)
    assert [r.episode for r in plain] == [0, 1] and plain[1].n_train == 5
    assert plain[0].ret == restarted[0].ret  # same random episode
    assert restarted[1].predicted_return >= plain[1].predicted_return


def test_pseudo_target_policy_is_the_rbf_network_with_solved_weights():
    """pilco-matlab's congp form: the same function as the weights form with w = σ_f² (K + σ_n² I)⁻¹ t."""
    g = torch.Generator().manual_seed(7)
    pseudo = RBFPolicy(3, 1, u_max=2.5, num_basis=6, generator=g, form="pseudo")
    with torch.no_grad():
        pseudo.log_signal_std.fill_(0.3)
        pseudo.log_noise_std.fill_(-1.0)
        pseudo.log_lengthscales.copy_(torch.tensor([0.2, -0.3, 0.1]))
    plain = RBFPolicy(3, 1, u_max=2.5, num_basis=6, centres=pseudo.centres.detach())
    sf2, beta = pseudo._amplitude_and_weights()
    with torch.no_grad():
        plain.log_lengthscales.copy_(pseudo.log_lengthscales)
        plain.weights.copy_(sf2 * beta)
    mean, cov = _gauss(3, 5)
    xs = _samples(mean, cov, n=1000)
    with torch.no_grad():
        torch.testing.assert_close(pseudo(xs), plain(xs), rtol=1e-12, atol=1e-12)
        for a, b in zip(pseudo.moments(mean[None], cov[None]), plain.moments(mean[None], cov[None]), strict=True):
            torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    # the pseudo-targets and hyperparameters are all differentiable through a rollout
    spec = TaskSpec.pendulum()
    expected_return(pseudo, _toy_gp(spec, n=8), spec, horizon=3).backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in pseudo.parameters())
    assert {n for n, _ in pseudo.named_parameters()} >= {"log_signal_std", "log_noise_std", "weights"}
    with pytest.raises(ValueError, match="form"):
        RBFPolicy(3, form="targets")


def test_congp_form_fixes_signal_and_noise_as_pilco_matlab():
    """congp: the pseudo form's function at sigma_f = 1, sigma_n = 0.01, with only t, mu and Lambda trained."""
    g = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    congp = RBFPolicy(3, 1, u_max=2.5, num_basis=6, generator=g(), form="congp")
    pseudo = RBFPolicy(3, 1, u_max=2.5, num_basis=6, generator=g(), form="pseudo")
    assert {n for n, _ in congp.named_parameters()} == {"centres", "weights", "log_lengthscales"}
    assert {"log_signal_std", "log_noise_std"} <= set(congp.state_dict())
    mean, cov = _gauss(3, 5)
    with torch.no_grad():
        for a, b in zip(congp.moments(mean[None], cov[None]), pseudo.moments(mean[None], cov[None]), strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert float(torch.exp(congp.log_noise_std)) == pytest.approx(0.01) and float(congp.log_signal_std) == 0.0
    spec = TaskSpec.pendulum()
    expected_return(congp, _toy_gp(spec, n=8), spec, horizon=3).backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in congp.parameters())


def test_unit_steps_search_improves_within_its_evaluation_budget(monkeypatch):
    import importlib

    lockstep = importlib.import_module("fleet_rl.pilco.lockstep")  # where the search's rollouts run
    calls = []
    real = lockstep.rollout

    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(lockstep, "rollout", counted)
    spec = TaskSpec.pendulum()
    gp = _toy_gp(spec)
    values, used = {}, {}
    for unit in (False, True):
        pol = RBFPolicy(3, 1, u_max=2.5, generator=torch.Generator().manual_seed(0))
        with torch.no_grad():
            before = expected_return(pol, gp, spec, 10).item()
        calls.clear()
        values[unit] = optimise_policy(pol, gp, spec, horizon=10, iterations=10, progress=False, unit_steps=unit)
        used[unit] = len(calls)
        with torch.no_grad():
            assert abs(expected_return(pol, gp, spec, 10).item() - values[unit]) < 1e-12
        assert values[unit] > before
    # quasi-Newton steps tried at full length first: fewer rollouts for the same 10 iterations
    # (here 13 against 23), within the budget of two rounds of 1.5 * iterations evaluations
    assert used[True] < used[False] <= 2 * (int(10 * 1.5) + 1) + 2
    assert values[True] >= values[False] - 1e-3


@pytest.mark.parametrize("method", ["lbfgs", "minimize"])
def test_search_steps_back_when_a_trial_point_breaks_the_policy_cholesky(method):
    """A line-search trial point where the pseudo-form policy's kernel matrix is not positive
    definite is rejected like a failed rollout (it crashed the search before); at the start it raises."""
    from fleet_rl.models.moments import MomentMatchingError

    class Fragile(RBFPolicy):
        def __init__(self, fail_at, *a, **k):
            super().__init__(*a, **k)
            self.fail_at, self.calls = fail_at, 0

        def prepared(self):
            self.calls += 1
            if self.calls in self.fail_at:
                raise MomentMatchingError("the policy's pseudo-input kernel matrix is not positive definite")
            return super().prepared()

    spec = TaskSpec.pendulum()
    gp = _toy_gp(spec)
    kw = dict(u_max=2.5, generator=torch.Generator().manual_seed(0), form="pseudo")
    pol = Fragile({2, 3}, 3, 1, **kw)  # the first two trial points fail
    with torch.no_grad():
        start = expected_return(RBFPolicy(3, 1, **{**kw, "generator": torch.Generator().manual_seed(0)}), gp, spec, 6)
    best = optimise_policy(pol, gp, spec, horizon=6, iterations=5, progress=False, method=method)
    assert pol.calls > 3 and best >= start.item()
    with pytest.raises(MomentMatchingError, match="positive definite"):
        optimise_policy(Fragile({1}, 3, 1, **kw), gp, spec, horizon=6, iterations=5, progress=False, method=method)


def _noisy_input_case():
    """A state without angles (so the noisy-input moments are PILCO's Gaussian approximation only
    through the action), a small predictive variance and a GP that follows the action."""
    spec = TaskSpec(2, (), (0, 1), (0, 1), torch.eye(2), torch.zeros(2), 2.0, start_cov=torch.diag(_t([0.02, 0.01])))
    g = torch.Generator().manual_seed(4)
    gp = PredictiveTerms(
        inputs=torch.randn(10, 3, generator=g),
        beta=5 * torch.randn(2, 10, generator=g),
        lengthscales=_t([[3.0, 3.0, 0.7], [3.0, 3.0, 0.7]]),
        signal_var=_t([0.02, 0.02]),
        k_inv=torch.eye(10).expand(2, 10, 10) * 0.01,
        prior_scale=torch.ones(2),
        noise_var=_t([0.3, 0.2]),
    )
    pol = RBFPolicy(2, 1, u_max=2.0, num_basis=4, generator=torch.Generator().manual_seed(5), noisy_input=True)
    with torch.no_grad():
        pol.weights.mul_(10.0)  # an action that depends clearly on the state
    return spec, gp, pol


def test_noisy_policy_input_step_against_monte_carlo():
    """pilco-matlab's propagate.m: the policy acts on s + eps, eps ~ N(0, diag(sn^2) / 2); the GP sees [s, u]."""
    spec, gp, pol = _noisy_input_case()
    with torch.no_grad():
        _, means, covs = rollout(pol, gp, spec, horizon=1)
        pol.noisy_input = False
        _, clean_means, clean_covs = rollout(pol, gp, spec, horizon=1)
        pol.noisy_input = True
        g = torch.Generator().manual_seed(6)
        n = 400_000
        s0 = torch.randn(n, 2, generator=g, dtype=torch.float64) @ torch.linalg.cholesky(spec.start_cov).T
        u = pol(s0 + torch.randn(n, 2, generator=g, dtype=torch.float64) * (gp.noise_var / 2).sqrt())
        x = torch.cat([s0, u], -1)
        k = gp.signal_var[:, None, None] * torch.exp(
            -0.5 * (((x[None, :, None] - gp.inputs[None, None]) / gp.lengthscales[:, None, None]) ** 2).sum(-1)
        )  # [E, n, N]
        mu = torch.einsum("enm,em->ne", k, gp.beta)
        var = gp.signal_var - torch.einsum("enm,emk,enk->ne", k, gp.k_inv, k)
        s1 = s0 + mu + var.clamp_min(0).sqrt() * torch.randn(n, 2, generator=g, dtype=torch.float64)
    mc_mean, mc_cov = s1.mean(0), torch.cov(s1.T)
    # Monte Carlo standard error of the mean about 3e-4; the rest is PILCO's Gaussian joint [s, u]
    torch.testing.assert_close(means[0, 1], mc_mean, rtol=0, atol=2e-3)
    torch.testing.assert_close(covs[0, 1], mc_cov, rtol=0, atol=1e-3)
    # the noise matters here: the rollout of a policy that sees the latent state is off by more
    assert (clean_means[0, 1] - mc_mean).abs().max() > 5e-3


def test_noisy_policy_input_without_noise_is_the_plain_rollout_and_needs_gp_noise():
    spec, gp, pol = _noisy_input_case()
    gp.noise_var = torch.zeros(2, dtype=torch.float64)
    noisy = rollout(pol, gp, spec, horizon=3)
    pol.noisy_input = False
    for a, b in zip(noisy, rollout(pol, gp, spec, horizon=3), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    pol.noisy_input = True
    gp.noise_var = None
    with pytest.raises(ValueError, match="noise variances"):
        rollout(pol, gp, spec, horizon=3)


def test_policy_length_scales_start_where_asked():
    from fleet_rl.pilco.episodes import make_policy

    spec = TaskSpec.cartpole()
    pol = make_policy(spec, 10, torch.Generator().manual_seed(0), trig_lengthscale=0.7)
    assert torch.exp(pol.log_lengthscales.detach()).tolist() == pytest.approx([1.0, 1.0, 1.0, 0.7, 0.7], rel=1e-15)
    with pytest.raises(ValueError, match="lengthscales"):
        RBFPolicy(2, lengthscales=_t([1.0, -1.0]))
