import math

import gpytorch
import pytest
import torch
from conftest import icm_data

from fleet_rl import DependentGP
from fleet_rl.models.exact_mll import CholeskyError
from fleet_rl.models.posterior import kernel_matrix


@pytest.mark.parametrize("rho", [0.0, 0.5, 0.9])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_known_correlation(rho, seed):
    x, y, t = icm_data(rho, seed=seed)
    model = DependentGP(2).fit(x, y, t)
    assert abs(model.correlation[0, 1].item() - rho) <= 0.1


@pytest.mark.parametrize("coupling, expected", [("pooled", torch.ones(2, 2)), ("independent", torch.eye(2))])
def test_fixed_couplings_keep_c(coupling, expected):
    x, y, t = icm_data(0.5, n=40, outputs=2)
    model = DependentGP(2, coupling=coupling).fit(x, y, t)
    torch.testing.assert_close(model.correlation.detach(), expected, atol=1e-15, rtol=0)
    assert not model.task_kernel.raw_angles.requires_grad


def test_pooled_equals_single_task_gp():
    """With C all-ones the agent labels are irrelevant: predictions equal an unlabelled fit's."""
    x, y, t = icm_data(0.5, n=30, outputs=2)
    hyp = dict(
        lengthscales=torch.tensor([[0.6, 0.8], [1.0, 0.5]]),
        signal_variances=torch.tensor([1.2, 0.7]),
        noise_variances=torch.tensor([0.01, 0.02]),
    )
    pooled = DependentGP(2, coupling="pooled").set_data(x, y, t).set_hyperparameters(**hyp)
    single = DependentGP(1, coupling="pooled").set_data(x, y, torch.zeros_like(t)).set_hyperparameters(**hyp)
    xs = torch.randn(7, 2)
    for a, b in zip(pooled.predict(xs, 1), single.predict(xs, 0), strict=True):
        torch.testing.assert_close(a, b, atol=1e-12, rtol=0)


def test_per_output_correlation():
    x, y, t = icm_data(0.9, n=50, outputs=2)
    model = DependentGP(2, shared_correlation=False, fit_iterations=50).fit(x, y, t)
    assert model.correlation.shape == (2, 2, 2)
    assert model.correlation_per_output().shape == (2, 2, 2)


def test_predict_matches_posterior_formula():
    x, y, t = icm_data(0.5, n=30, outputs=2)
    model = DependentGP(2).set_data(x, y, t).set_hyperparameters(correlation=torch.tensor([[1.0, 0.3], [0.3, 1.0]]))
    xs = torch.randn(5, 2)
    mean, var = model.predict(xs, 1)
    post = model.posterior()
    c = model.correlation.detach()[1, t]  # [n]
    for e in range(2):
        ls = model.lengthscales[e].detach()
        kxs = model.signal_variances[e].detach() * torch.exp(-0.5 * torch.cdist(xs / ls, x / ls) ** 2) * c
        torch.testing.assert_close(mean[:, e], kxs @ post.beta[e], atol=1e-10, rtol=0)
        v = model.signal_variances[e].detach() - ((kxs @ post.k_inv[e]) * kxs).sum(-1)
        torch.testing.assert_close(var[:, e], v, atol=1e-9, rtol=0)


def test_accessor_shapes():
    x, y, t = icm_data(0.5, n=20, outputs=3)
    m = DependentGP(2).set_data(x, y, t)
    assert m.train_inputs.shape == (40, 2) and m.train_targets.shape == (40, 3)
    assert m.train_agents.dtype == torch.long and m.lengthscales.shape == (3, 2)
    assert m.signal_variances.shape == (3,) and m.noise_variances.shape == (3,)
    p = m.posterior()
    assert p.chol.shape == (3, 40, 40) and p.beta.shape == (3, 40) and p.k_inv.shape == (3, 40, 40)


@pytest.mark.parametrize(
    "case",
    ["duplicated_inputs", "constant_targets", "single_sample_agent"],
)
def test_degenerate_data_never_nan(case):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(30, 3, generator=g)
    y = torch.randn(30, 2, generator=g)
    t = torch.randint(0, 2, (30,), generator=g)
    if case == "duplicated_inputs":
        x = torch.cat([x[:10]] * 3)
    elif case == "constant_targets":
        y = torch.full_like(y, 0.3)
    else:
        t = torch.zeros(30, dtype=torch.long)
        t[-1] = 1
    try:
        model = DependentGP(2).fit(x, y, t)
    except (ValueError, RuntimeError) as err:  # a clear error is acceptable, NaN is not
        assert str(err)
        return
    mean, var = model.predict(x[:5], 1)
    assert torch.isfinite(mean).all() and torch.isfinite(var).all()
    assert torch.isfinite(model.correlation).all()


def test_cholesky_failure_names_output():
    x, y, t = icm_data(0.5, n=10, outputs=2)
    m = DependentGP(2, max_jitter_tries=0).set_data(x, y, t)
    k = torch.eye(20).repeat(2, 1, 1)
    k[1] = -k[1]
    with pytest.raises(CholeskyError, match="output 1"):
        m._cholesky(k)


def test_fit_steps_back_when_a_trial_point_breaks_the_cholesky(monkeypatch):
    """A line-search trial point whose kernel matrix fails (e.g. overflowing hyperparameters) makes the line
    search contract and the fit go on; a failure at the very first point raises."""
    x, y, t = icm_data(0.5, n=20, outputs=2)
    reference = DependentGP(2).fit(x, y, t)
    best = (-reference.marginal_log_likelihood() + reference.penalty()).item()
    calls = {"n": 0}
    mll = DependentGP.marginal_log_likelihood

    def failing(self, fail_at):
        calls["n"] += 1
        if calls["n"] == fail_at:
            raise CholeskyError("Cholesky of the kernel matrix of output 0 failed")
        return mll(self)

    monkeypatch.setattr(DependentGP, "marginal_log_likelihood", lambda self: failing(self, 4))
    m = DependentGP(2).fit(x, y, t)
    assert calls["n"] > 10  # it went on after the failed point
    monkeypatch.setattr(DependentGP, "marginal_log_likelihood", mll)
    loss = (-m.marginal_log_likelihood() + m.penalty()).item()
    assert math.isfinite(loss) and loss < best + 0.05 * abs(best)
    calls["n"] = 0
    monkeypatch.setattr(DependentGP, "marginal_log_likelihood", lambda self: failing(self, 1))
    with pytest.raises(CholeskyError):
        DependentGP(2).fit(x, y, t)


@pytest.mark.parametrize(
    "kwargs, msg",
    [
        (dict(inputs=torch.randn(10, 2), targets=torch.randn(9, 1), agents=torch.zeros(10).long()), "same length"),
        (dict(inputs=torch.randn(10, 2), targets=torch.randn(10, 1), agents=torch.full((10,), 2)), "out of range"),
        (dict(inputs=torch.randn(10, 2), targets=torch.randn(10, 1), agents=torch.full((10,), -1)), "out of range"),
        (dict(inputs=torch.full((10, 2), math.nan), targets=torch.randn(10, 1), agents=torch.zeros(10).long()), "NaN"),
        (dict(inputs=torch.randn(10, 2), targets=torch.full((10, 1), math.inf), agents=torch.zeros(10).long()), "NaN"),
        (dict(inputs=torch.randn(10), targets=torch.randn(10, 1), agents=torch.zeros(10).long()), "2 dimensions"),
    ],
)
def test_bad_input_raises_value_error(kwargs, msg):
    with pytest.raises(ValueError, match=msg) as info:
        DependentGP(2).fit(**kwargs)
    assert "\n" not in str(info.value)


def test_bad_constructor_and_predict_arguments():
    with pytest.raises(ValueError, match="num_agents"):
        DependentGP(0)
    with pytest.raises(ValueError, match="coupling"):
        DependentGP(2, coupling="shared")
    x, y, t = icm_data(0.5, n=10, outputs=1)
    m = DependentGP(2).set_data(x, y, t)
    with pytest.raises(ValueError, match="out of range"):
        m.predict(x[:2], 5)
    with pytest.raises(ValueError, match="columns"):
        m.predict(torch.randn(2, 3), 0)


def test_marginal_likelihood_matches_gpytorch_and_gradcheck():
    import gpytorch

    from fleet_rl.models.exact_mll import exact_mll

    x, y, t = icm_data(0.5, n=15, outputs=2)
    m = DependentGP(2).set_data(x, y, t).set_hyperparameters(correlation=torch.tensor([[1.0, 0.4], [0.4, 1.0]]))
    gp = m._gp
    gp.train()
    with gpytorch.settings.max_cholesky_size(10**6):
        ref = gpytorch.mlls.ExactMarginalLogLikelihood(gp.likelihood, gp)(gp(*gp.train_inputs), gp.train_targets)
    # GPyTorch averages over the n samples and the E batch members
    assert abs(m.marginal_log_likelihood().item() - ref.sum().item() * 30) < 1e-9

    g = torch.Generator().manual_seed(0)
    ls = (torch.rand(2, 2, generator=g) + 0.5).requires_grad_()
    sf2 = (torch.rand(2, generator=g) + 0.5).requires_grad_()
    sn2 = (0.1 * torch.rand(2, generator=g) + 0.05).requires_grad_()
    b = torch.randn(2, 2, generator=g).requires_grad_()

    def f(ls, sf2, sn2, b):
        return exact_mll(x[:12], t[:12], y[:12].T, ls, sf2, sn2, (b @ b.T + torch.eye(2)).expand(2, 2, 2))

    assert torch.autograd.gradcheck(f, (ls, sf2, sn2, b))


def test_se_ard_times_c_is_the_gpytorch_model_kernel():
    from fleet_rl.models.exact_mll import se_ard

    x, y, t = icm_data(0.5, n=20, outputs=2)
    corr = torch.tensor([[1.0, 0.3], [0.3, 1.0]])
    m = DependentGP(2).set_data(x, y, t).set_hyperparameters(correlation=corr)
    ls, sf2 = m.lengthscales.detach(), m.signal_variances.detach()
    ours = se_ard(x, None, ls, sf2) * corr[t][:, t]
    gp = m._require_data()
    with gpytorch.settings.lazily_evaluate_kernels(False):
        theirs = gp.covar_module(gp.train_inputs[0]).to_dense().detach()
    torch.testing.assert_close(ours, theirs, rtol=1e-12, atol=1e-14)
    c = m.task_kernel.covar_matrix.detach()
    assert torch.equal(kernel_matrix(m, x, t).detach(), se_ard(x, None, ls, sf2) * c[t][:, t])  # the MLL's kernel
    # against other points, and the in-place (no-grad) build gives the gradient path's bits
    z = x[:7]
    assert torch.equal(se_ard(z, x, ls, sf2), se_ard(z, x, ls.clone().requires_grad_(), sf2).detach())
    assert torch.equal(se_ard(z, None, ls, sf2), se_ard(z, z, ls, sf2))
    args = (z[:4].clone().requires_grad_(), x[:5].clone().requires_grad_(), ls.clone().requires_grad_(), sf2.clone())
    assert torch.autograd.gradcheck(se_ard, args)


@pytest.mark.parametrize(
    "kwargs, msg",
    [
        (dict(num_inducing=0), "num_inducing"),
        (dict(sparse_threshold=-1), "sparse"),
        (dict(inducing_jitter=-1e-6), "inducing_jitter"),
        (dict(inducing_jitter=float("nan")), "inducing_jitter"),
    ],
)
def test_bad_sparse_settings(kwargs, msg):
    with pytest.raises(ValueError, match=msg):
        DependentGP(2, **kwargs)


def test_fitc_settings_are_arguments_not_attributes_to_change():
    x, y, t = icm_data(0.8, n=30)
    m = DependentGP(2, num_inducing=20).fit(x, y, t)
    with pytest.raises(AttributeError):
        m.num_inducing = 10
    idx, _ = m.sparse_posterior(num_inducing=10)
    assert len(idx) == 10 and len(m.sparse_posterior()[0]) == 20  # the call's own settings; the model's unchanged
    assert m.predictive_terms(0, sparse=True, num_inducing=10).inputs.shape[0] == 10
    with pytest.raises(TypeError, match="unknown FITC setting"):
        m.predictive_terms(0, sparse=True, jitter=1e-6)
    with pytest.raises(ValueError, match="inducing_jitter"):
        m.sparse_posterior(inducing_jitter=-1.0)


@pytest.mark.parametrize(
    "kwargs, msg",
    [
        (dict(fit_iterations=-1), "fit_iterations"),
        (dict(max_jitter_tries=1.5), "max_jitter_tries"),
        (dict(noise_floor=-1e-6), "noise_floor"),
        (dict(snr_max=1.0), "snr_max"),
        (dict(lengthscale_max=float("nan")), "lengthscale_max"),
    ],
)
def test_bad_model_settings_raise_one_line(kwargs, msg):
    with pytest.raises(ValueError, match=msg) as info:
        DependentGP(2, **kwargs)
    assert "\n" not in str(info.value)


def test_a_fractional_agent_index_is_refused():
    x, y, t = icm_data(0.8, n=20)
    m = DependentGP(2).fit(x, y, t)
    with pytest.raises(ValueError, match="integer agent indices"):
        m.predict(x[:2], 0.5)


def test_fit_subset_takes_an_equal_share_of_every_agent():
    model = DependentGP(3, fit_subset=12, inducing_seed=4)
    agents = torch.tensor([0] * 20 + [1] * 3 + [2] * 10)
    rows = model._fit_rows(agents)
    assert rows.shape == (12,) and torch.equal(rows, rows.sort().values) and len(set(rows.tolist())) == 12
    assert torch.bincount(agents[rows], minlength=3).tolist() == [5, 3, 4]  # agent 1 has only 3
    assert torch.equal(rows, DependentGP(3, fit_subset=12, inducing_seed=4)._fit_rows(agents))  # seeded
    assert DependentGP(3, fit_subset=33)._fit_rows(agents) is None  # no more samples than the subset: all
    with pytest.raises(ValueError, match="fit_subset must be an integer >= 3"):
        DependentGP(3, fit_subset=2)  # some agent would be left out of the fit


def test_a_subset_fit_keeps_every_sample_with_the_hyperparameters_of_the_subset():
    x, y, t = icm_data(0.7, n=60, outputs=2)
    model = DependentGP(2, fit_subset=50).fit(x, y, t)
    rows = model._fit_rows(t)
    alone = DependentGP(2).fit(x[rows], y[rows], t[rows])
    assert model.train_inputs.shape[0] == x.shape[0]
    for name in ("lengthscales", "signal_variances", "noise_variances", "correlation"):
        assert torch.equal(getattr(model, name), getattr(alone, name)), name
    # conditioned on all samples: the posterior mean at the training inputs is that of the full data
    mean, _ = model.predict(x + 0.1, t)
    full = DependentGP(2).set_data(x, y, t)
    full._require_data().load_state_dict(alone._require_data().state_dict())
    torch.testing.assert_close(mean, full.predict(x + 0.1, t)[0], rtol=0, atol=0)


@pytest.mark.parametrize("observation_noise", [False, True])
def test_predict_is_gpytorchs_exact_posterior(observation_noise):
    """``predict`` (built on the model's own factorisation) against GPyTorch's ExactGP prediction of
    the same model, for every agent and a mix of agents, chunked and not."""
    x, y, t = icm_data(0.6, n=30, outputs=2)
    corr = torch.tensor([[1.0, 0.6], [0.6, 1.0]], dtype=torch.float64)
    m = DependentGP(2).set_data(x, y, t).set_hyperparameters(correlation=corr)
    xs = torch.randn(9, x.shape[1], generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    gp = m._require_data()
    gp.eval()
    for agent in (torch.zeros(9, dtype=torch.long), torch.ones(9, dtype=torch.long), torch.arange(9) % 2):
        with torch.no_grad(), gpytorch.settings.fast_pred_var(False), gpytorch.settings.max_cholesky_size(10**6):
            out = gp(m._stack(xs, agent, 2))
            out = gp.likelihood(out) if observation_noise else out
        mean, var = m.predict(xs, agent, observation_noise=observation_noise)
        torch.testing.assert_close(mean, out.mean.mT, rtol=1e-9, atol=1e-11)
        torch.testing.assert_close(var, out.variance.mT, rtol=1e-9, atol=1e-11)
        chunked = m.predict(xs, agent, observation_noise=observation_noise, chunk=4)
        torch.testing.assert_close(chunked[0], mean, rtol=1e-14, atol=1e-15)
        torch.testing.assert_close(chunked[1], var, rtol=1e-14, atol=1e-15)
    gp.train()


def test_se_ard_keeps_its_digits_for_inputs_far_from_the_origin():
    """Against an 80-bit (numpy longdouble) reference: the centred expansion stays within a few
    ulps for inputs shifted well away from 0 (uncentred, the cancellation costs several times more)."""
    np = pytest.importorskip("numpy")
    from fleet_rl.models.exact_mll import se_ard

    g = torch.Generator().manual_seed(0)
    scale = torch.tensor([1.0, 2.0, 3.0, 5.0, 0.7, 0.7], dtype=torch.float64)
    x = torch.randn(200, 6, generator=g, dtype=torch.float64) * scale + 3.0
    ls = torch.tensor([[1.0, 2.0, 3.0, 4.0, 0.8, 0.9], [2.0, 1.0, 5.0, 3.0, 1.2, 0.6]], dtype=torch.float64)
    sf2 = torch.tensor([0.5, 1.5], dtype=torch.float64)
    xl, lsl, sl = (v.numpy().astype(np.longdouble) for v in (x, ls, sf2))
    diff = (xl[None, :, None, :] - xl[None, None, :, :]) / lsl[:, None, None, :]
    ref = sl[:, None, None] * np.exp(-0.5 * (diff**2).sum(-1))
    err = np.abs(se_ard(x, None, ls, sf2).numpy().astype(np.longdouble) - ref).max()
    assert err < 1e-14 * float(sf2.max())  # centred 5.3e-15; uncentred 3.2e-14 (GPyTorch's: 3.6e-15)
