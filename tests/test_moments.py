from pathlib import Path

import pytest
import torch
from conftest import reference_vectors

from fleet_rl import DependentGP
from fleet_rl.models.moments import PredictiveTerms, _PairContraction, moment_match


def _t(x):
    return torch.tensor(x, dtype=torch.float64)


def _gp0_model(num_agents=1):
    g = reference_vectors("gp0")
    x, y = _t(g["inputs"]), _t(g["targets"])
    m = DependentGP(num_agents, coupling="pooled").set_data(x, y, torch.arange(len(x)) % num_agents)
    m.set_hyperparameters(
        lengthscales=_t(g["log_lengthscales"]).exp(),
        signal_variances=(2 * _t(g["log_signal_std"])).exp(),
        noise_variances=(2 * _t(g["log_noise_std"])).exp(),
    )
    return m, g


@pytest.mark.parametrize("num_agents, agent", [(1, 0), (3, 2)])
def test_pooled_matches_pilco_gp0(num_agents, agent):
    m, g = _gp0_model(num_agents)
    mu, s, c = m.predict_moments(_t(g["input_mean"]), _t(g["input_cov"]), agent)
    torch.testing.assert_close(mu, _t(g["output_mean"]), atol=1e-8, rtol=0)
    torch.testing.assert_close(s, _t(g["output_cov"]), atol=1e-8, rtol=0)
    torch.testing.assert_close(c, _t(g["input_output_cov"]), atol=1e-8, rtol=0)


def test_pooled_equals_single_task_to_1e10():
    m1, g = _gp0_model(1)
    m3, _ = _gp0_model(3)
    args = (_t(g["input_mean"]), _t(g["input_cov"]))
    for a, b in zip(m1.predict_moments(*args, 0), m3.predict_moments(*args, 1), strict=True):
        torch.testing.assert_close(a, b, atol=1e-10, rtol=0)


def _dependent_model(**settings):
    g = torch.Generator().manual_seed(5)
    n, d = 60, 3
    x = torch.randn(n, d, generator=g)
    t = torch.arange(n) % 3
    y = torch.stack([torch.sin(x[:, 0]) + 0.2 * t, torch.cos(x[:, 1]) * x[:, 2]], -1)
    y = y + 0.05 * torch.randn(n, 2, generator=g)
    corr = torch.tensor([[1.0, 0.8, 0.3], [0.8, 1.0, 0.5], [0.3, 0.5, 1.0]])
    m = DependentGP(3, **settings).set_data(x, y, t)
    m.set_hyperparameters(
        lengthscales=torch.tensor([[1.0, 1.5, 2.0], [1.8, 0.9, 1.2]]),
        signal_variances=torch.tensor([1.0, 0.6]),
        noise_variances=torch.tensor([0.01, 0.02]),
        correlation=corr,
    )
    return m


@pytest.mark.parametrize("agent", [0, 1, 2])
def test_moments_match_monte_carlo(agent):
    m = _dependent_model()
    mean = torch.tensor([0.2, -0.3, 0.1])
    a = torch.tensor([[0.3, 0.1, 0.0], [0.0, 0.25, 0.05], [0.1, 0.0, 0.2]])
    cov = a @ a.T
    mu, s, c = m.predict_moments(mean, cov, agent)
    g = torch.Generator().manual_seed(agent)
    n = 200_000
    xs = mean + torch.randn(n, 3, generator=g) @ torch.linalg.cholesky(cov).T
    fm, fv = m.predict(xs, agent)
    mc_mean = fm.mean(0)
    mc_cov = torch.cov(fm.T) + torch.diag(fv.mean(0))  # law of total variance (outputs independent given x)
    mc_cross = ((xs - xs.mean(0)).T @ (fm - mc_mean)) / (n - 1)
    se = (fm.std(0) / n**0.5).max().item()
    torch.testing.assert_close(mu, mc_mean, atol=5 * se, rtol=0)
    torch.testing.assert_close(s, mc_cov, atol=5e-3, rtol=0)
    torch.testing.assert_close(c, mc_cross, atol=3e-3, rtol=0)


def test_pair_contraction_gradcheck():
    g = torch.Generator().manual_seed(0)
    b, p, n, d, e = 2, 3, 5, 2, 2
    args = [
        (-torch.rand(b, p, n, generator=g)).requires_grad_(),
        (-torch.rand(b, p, n, generator=g)).requires_grad_(),
        (0.3 * torch.randn(b, p, n, d, generator=g)).requires_grad_(),
        (0.3 * torch.randn(b, p, n, d, generator=g)).requires_grad_(),
        torch.randn(1, p, n, generator=g).requires_grad_(),  # one GP for both input distributions
        torch.randn(1, p, n, generator=g).requires_grad_(),
    ]
    k_inv = torch.randn(1, e, n, n, generator=g)
    k_inv = k_inv + k_inv.mT
    assert torch.autograd.gradcheck(lambda *a: _PairContraction.apply(*a, k_inv), args)
    assert torch.autograd.gradcheck(lambda *a: _PairContraction.apply(*a, None)[0], args)
    # one GP per input distribution (lockstep batches)
    per = [a.detach().expand(b, -1, -1).clone().requires_grad_() for a in args[4:]]
    k_per = torch.cat([k_inv, 2 * k_inv])
    assert torch.autograd.gradcheck(lambda *a: _PairContraction.apply(*a, k_per), args[:4] + per)


def _pair_contraction_inputs(seed: int, b: int, p: int, n: int, d: int, e: int):
    """Float64 ``(u, v, A, B, wa [1, p, n], wb)`` and ``k_inv [1, e, n, n]`` for :class:`_PairContraction`."""
    g = torch.Generator().manual_seed(seed)
    args = [
        -torch.rand(b, p, n, generator=g, dtype=torch.float64),
        -torch.rand(b, p, n, generator=g, dtype=torch.float64),
        0.3 * torch.randn(b, p, n, d, generator=g, dtype=torch.float64),
        0.3 * torch.randn(b, p, n, d, generator=g, dtype=torch.float64),
        torch.randn(1, p, n, generator=g, dtype=torch.float64),
        torch.randn(1, p, n, generator=g, dtype=torch.float64),
    ]
    return args, torch.randn(1, e, n, n, generator=g, dtype=torch.float64)


def _contract_with_grads(args, k_inv):
    """``[bqb, tr, grads of args...]`` of :class:`_PairContraction` under a fixed scalar loss."""
    leaves = [x.clone().requires_grad_() for x in args]
    bqb, tr = _PairContraction.apply(*leaves, k_inv)
    (bqb.sin().sum() + tr.cos().sum()).backward()
    return [bqb, tr] + [x.grad for x in leaves]


def test_pair_contraction_chunked_equals_whole():
    """Forming Q a pair at a time (large n) gives the same values and gradients as all at once."""
    import fleet_rl.models.moments as mm

    b, p, n = 2, 6, 7
    args, k_inv = _pair_contraction_inputs(1, b, p, n, d=3, e=3)

    whole = _contract_with_grads(args, k_inv)
    default = mm.Q_CHUNK_ELEMENTS
    with mm.q_block_elements(2 * n * n):  # per problem, blocks of two pairs, one mixed
        assert mm._pair_chunks(b, p, n) == [(i, i + 1, s, s + 2) for i in range(b) for s in (0, 2, 4)]
        blocked = _contract_with_grads(args, k_inv)
    assert mm.Q_CHUNK_ELEMENTS == default
    for x, y in zip(whole, blocked, strict=True):
        assert torch.equal(x, y)  # per-matrix products: the blocks change no bits


@pytest.mark.parametrize("bad", [0, -5, 2.5, True, "100"])
def test_q_block_elements_rejects_what_is_not_a_positive_integer(bad):
    import fleet_rl.models.moments as mm

    default = mm.Q_CHUNK_ELEMENTS
    with pytest.raises(ValueError, match="q_block_elements needs a positive integer"):
        with mm.q_block_elements(bad):
            pass
    assert mm.Q_CHUNK_ELEMENTS == default


def test_pair_contraction_blocks_of_problems_equal_all_at_once(monkeypatch):
    """Blocks of whole problems (small n) give each problem the bits it gets in one block."""
    import fleet_rl.models.moments as mm

    b, p, n = 5, 3, 6
    args, k_inv = _pair_contraction_inputs(3, b, p, n, d=2, e=2)
    k_inv = k_inv.expand(b, -1, -1, -1).contiguous()
    per = [x.expand(b, *x.shape[1:]).contiguous() if x.shape[0] == 1 else x for x in args]

    whole = _contract_with_grads(per, k_inv)
    monkeypatch.setattr(mm, "Q_CHUNK_ELEMENTS", 2 * p * n * n)
    assert mm._pair_chunks(b, p, n) == [(0, 2, 0, p), (2, 4, 0, p), (4, 5, 0, p)]
    for x, y in zip(whole, _contract_with_grads(per, k_inv), strict=True):
        assert torch.equal(x, y)


def test_pair_contraction_without_gradient_gives_the_same_values():
    """The forward pass forms other products when a gradient is wanted (a gemm per pair, and the
    traces as sums of ``K^{-1} ∘ Q``) than without one (a gemv, and dot products)."""
    args, k_inv = _pair_contraction_inputs(2, b=2, p=6, n=9, d=3, e=3)
    plain = _PairContraction.apply(*args, k_inv)
    with_grad = _PairContraction.apply(*(x.clone().requires_grad_() for x in args), k_inv)
    for x, y in zip(plain, with_grad, strict=True):
        assert not x.requires_grad and y.requires_grad
        torch.testing.assert_close(x, y.detach(), rtol=1e-12, atol=1e-12)
    # under no_grad, inputs that require a gradient take the path without one (the same bits)
    with torch.no_grad():
        off = _PairContraction.apply(*(x.clone().requires_grad_() for x in args), k_inv, torch.is_grad_enabled())
    assert all(torch.equal(x, y) for x, y in zip(plain, off, strict=True))
    with pytest.raises(ValueError, match="k_inv are not supported"):
        _PairContraction.apply(*args, k_inv.clone().requires_grad_())


def test_moment_match_gradcheck_in_mean_and_cov():
    m = _dependent_model()
    terms = m.predictive_terms(1)
    terms = PredictiveTerms(
        terms.inputs[:15],
        terms.beta[:, :15],
        terms.lengthscales,
        terms.signal_var,
        terms.k_inv[:, :15, :15],
        terms.prior_scale,
    )
    mean = torch.tensor([[0.2, -0.3, 0.1]], requires_grad=True)
    a = torch.tensor([[0.3, 0.1, 0.0], [0.0, 0.25, 0.05], [0.1, 0.0, 0.2]], requires_grad=True)

    def f(mean, a):
        return moment_match(terms, mean, (a @ a.T).unsqueeze(0))

    assert torch.autograd.gradcheck(f, (mean, a))


def test_sparse_with_all_points_inducing_equals_full_model():
    m = _dependent_model()
    mean, cov = torch.tensor([0.1, -0.2, 0.3]), 0.2 * torch.eye(3)
    full = moment_match(m.predictive_terms(2, sparse=False), mean[None], cov[None])
    every = {"num_inducing": 60}  # every training point is inducing
    sparse = moment_match(m.predictive_terms(2, sparse=True, inducing_jitter=0.0, **every), mean[None], cov[None])
    for a, b in zip(full, sparse, strict=True):  # plain FITC on every point: the exact GP
        torch.testing.assert_close(a, b, atol=1e-8, rtol=0)
    for jitter, atol in ((1e-8, 1e-6), (1e-6, 1e-4)):  # the ridge is a small perturbation, linear in
        terms = m.predictive_terms(2, sparse=True, inducing_jitter=jitter, **every)  # it: 1.1e-7 (1.1e-5)
        ridged = moment_match(terms, mean[None], cov[None])
        for a, b in zip(full, ridged, strict=True):
            torch.testing.assert_close(a, b, atol=atol, rtol=0)


def _ill_conditioned_fitc(jitter):
    """The pooled cart-pole fleet model (5 agents, n = 1360) whose plain FITC moments broke a run."""
    d = torch.load(Path(__file__).parent / "data" / "fitc_ill_conditioned.pt")
    m = DependentGP(5, coupling="pooled", inducing_jitter=jitter).set_data(d["inputs"], d["targets"], d["agents"])
    m.set_hyperparameters(d["lengthscales"], d["signal_variances"], d["noise_variances"])
    return m, d["input_mean"], d["input_cov"]


@pytest.mark.parametrize("jitter", [1e-8, 1e-6])  # the default, and a hundred times it
def test_inducing_ridge_keeps_the_digits_of_an_ill_conditioned_fitc(jitter):
    # all_agents seed 2, episode 2: 300 of 1360 near-duplicate cart-pole inputs; output 2's
    # lengthscales are long, so plain FITC's K_mm^{-1} - Σ^{-1} reaches 1e11-1e15, its size set by
    # rounding: under MKL's default mode the plain variance was noise, under its strict mode (which
    # fleet_rl selects) it happens to keep its digits. The ridge bounds the entries whatever the BLAS
    m, mean, cov = _ill_conditioned_fitc(0.0)
    exact = moment_match(m.predictive_terms(0, sparse=False), mean, cov)[1].diagonal(dim1=-2, dim2=-1)
    assert m.predictive_terms(0, sparse=True).k_inv.abs().max() > 1e10
    m, mean, cov = _ill_conditioned_fitc(jitter)
    terms = m.predictive_terms(0)
    assert m.uses_sparse() and terms.k_inv.abs().max() < 1e7
    mu, sigma, _ = moment_match(terms, mean, cov)
    assert (torch.linalg.eigvalsh(sigma) > 0).all()
    # FITC's own approximation error (300 of 1360 points) is a few per cent; rounding no longer adds to it
    torch.testing.assert_close(sigma.diagonal(dim1=-2, dim2=-1), exact, rtol=0.06, atol=0)


def test_sparse_is_the_default_above_the_threshold():
    assert not _dependent_model().uses_sparse()
    m = _dependent_model(sparse_threshold=40, num_inducing=30)
    assert m.uses_sparse()
    terms = m.predictive_terms(0)
    assert terms.inputs.shape == (30, 3) and terms.k_inv.shape == (2, 30, 30)
    mu, s, v = moment_match(terms, torch.zeros(1, 3), 0.1 * torch.eye(3)[None])
    assert torch.isfinite(mu).all() and (torch.linalg.eigvalsh(s) > 0).all()


def test_predict_moments_reuses_its_terms_until_the_model_changes():
    """The public one-call path keeps its prepared terms per agent; new hyperparameters, data or
    data give the moments of the new model."""
    m = _dependent_model()
    mean, cov = torch.tensor([0.1, -0.2, 0.3]), 0.05 * torch.eye(3)

    def fresh(agent, sparse=False):
        return moment_match(m.predictive_terms(agent, sparse=sparse), mean[None], cov[None])[0][0]

    first = m.predict_moments(mean, cov, agent=1)[0]
    assert torch.equal(m.predict_moments(mean, cov, agent=1)[0], first) and torch.equal(first, fresh(1))
    assert torch.equal(m.predict_moments(mean, cov, agent=2)[0], fresh(2))
    m.set_hyperparameters(lengthscales=torch.tensor([[2.0, 1.5, 2.0], [1.8, 0.9, 1.2]]))
    changed = m.predict_moments(mean, cov, agent=1)[0]
    assert not torch.equal(changed, first) and torch.equal(changed, fresh(1))
    assert torch.equal(m.predict_moments(mean, cov, agent=1, sparse=True)[0], fresh(1, sparse=True))


@pytest.mark.parametrize(
    "mean, cov, message",
    [
        (torch.tensor([float("nan"), 0.0, 0.0]), 0.05 * torch.eye(3), "NaN or inf"),
        (torch.zeros(3), -torch.eye(3), "positive semi-definite"),
        (torch.zeros(3), torch.tensor([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "symmetric"),
        (torch.zeros(3), torch.full((3, 3), float("inf")), "NaN or inf"),
        (torch.zeros(2), torch.eye(2), "mean must be"),
    ],
)
def test_predict_moments_rejects_an_input_that_is_not_a_gaussian(mean, cov, message):
    """A NaN mean, a negative-definite or asymmetric covariance gets one clear error, not moments."""
    m = _dependent_model()
    with pytest.raises(ValueError, match=message) as err:
        m.predict_moments(mean, cov, agent=0)
    assert "\n" not in str(err.value)
    mu, s, _ = m.predict_moments(torch.zeros(3), torch.zeros(3, 3), agent=0)  # a point input is a Gaussian too
    assert torch.isfinite(mu).all() and torch.isfinite(s).all()
