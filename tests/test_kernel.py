import gpytorch
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet_rl.kernels import SphericalCoregionalizationKernel, spherical_cholesky


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 6), seed=st.integers(0, 10_000), scale=st.floats(0.1, 5.0))
def test_correlation_is_valid(n, seed, scale):
    k = SphericalCoregionalizationKernel(n).double()
    g = torch.Generator().manual_seed(seed)
    k.raw_angles.data = scale * torch.randn(k.raw_angles.shape, generator=g)
    c = k.correlation.detach()
    assert c.shape == (n, n)
    torch.testing.assert_close(c, c.T, atol=1e-14, rtol=0)
    torch.testing.assert_close(c.diagonal(), torch.ones(n), atol=1e-14, rtol=0)
    assert torch.linalg.eigvalsh(c).min() >= -1e-12


def test_identity_at_zero_and_first_row_is_cos():
    k = SphericalCoregionalizationKernel(4).double()
    torch.testing.assert_close(k.correlation.detach(), torch.eye(4), atol=1e-15, rtol=0)
    k.raw_angles.data = torch.randn(6)
    psi = k.angles.detach()
    first_angles = psi[[0, 1, 3]]  # psi_{r,1} for r = 1, 2, 3
    torch.testing.assert_close(k.correlation.detach()[0, 1:], torch.cos(first_angles))


@pytest.mark.parametrize("batch", [torch.Size([]), torch.Size([3])])
def test_set_correlation_round_trip(batch):
    g = torch.Generator().manual_seed(1)
    a = torch.randn(*batch, 5, 5, generator=g)
    cov = a @ a.mT + 0.5 * torch.eye(5)
    d = cov.diagonal(dim1=-2, dim2=-1).sqrt()
    corr = cov / d.unsqueeze(-1) / d.unsqueeze(-2)
    k = SphericalCoregionalizationKernel(5, batch_shape=batch).double()
    k.set_correlation(corr)
    torch.testing.assert_close(k.correlation.detach(), corr, atol=1e-10, rtol=0)


@pytest.mark.parametrize(
    "bad, msg",
    [
        (torch.tensor([[1.0, 0.5], [0.4, 1.0]]), "symmetric"),
        (torch.tensor([[2.0, 0.5], [0.5, 1.0]]), "unit diagonal"),
        (torch.tensor([[1.0, 1.0], [1.0, 1.0]]), "positive definite"),
        (torch.tensor([[1.0, float("nan")], [float("nan"), 1.0]]), "NaN"),
        (torch.eye(3), r"\[\.\.\., 2, 2\]"),
    ],
)
def test_set_correlation_rejects_invalid(bad, msg):
    with pytest.raises(ValueError, match=msg):
        SphericalCoregionalizationKernel(2).double().set_correlation(bad)


@pytest.mark.parametrize("n", [0, -1, 1.5])
def test_num_tasks_must_be_positive(n):
    with pytest.raises(ValueError, match="num_tasks"):
        SphericalCoregionalizationKernel(n)


def _gp_pair(corr, x, t, y):
    """Two GPyTorch exact GPs, SE x spherical and SE x IndexKernel with the same C."""

    class GP(gpytorch.models.ExactGP):
        def __init__(self, task_kernel):
            lik = gpytorch.likelihoods.GaussianLikelihood()
            super().__init__(torch.cat([x, t[:, None].double()], -1), y, lik)
            self.mean = gpytorch.means.ZeroMean()
            se = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel(ard_num_dims=2, active_dims=(0, 1)))
            self.covar = se * task_kernel

        def forward(self, z):
            return gpytorch.distributions.MultivariateNormal(self.mean(z), self.covar(z))

    sph = SphericalCoregionalizationKernel(3, active_dims=(2,))
    sph.set_correlation(corr)
    idx = gpytorch.kernels.IndexKernel(3, rank=3, active_dims=(2,))
    idx.covar_factor.data = torch.linalg.cholesky(corr)
    idx.var = torch.full((3,), 1e-30)  # IndexKernel adds diag(v); make it negligible
    models = [GP(sph).double(), GP(idx).double()]
    for m in models:
        m.likelihood.noise = 0.01
        m.covar.kernels[0].outputscale = 1.3
        m.covar.kernels[0].base_kernel.lengthscale = torch.tensor([[0.7, 1.2]])
    return models


def test_matches_gpytorch_index_kernel():
    g = torch.Generator().manual_seed(3)
    x = torch.randn(30, 2, generator=g)
    t = torch.randint(0, 3, (30,), generator=g)
    y = torch.randn(30, generator=g)
    corr = torch.tensor([[1.0, 0.6, -0.2], [0.6, 1.0, 0.1], [-0.2, 0.1, 1.0]])
    ours, ref = _gp_pair(corr, x, t, y)
    z = ours.train_inputs[0]
    torch.testing.assert_close(ours.covar(z).to_dense(), ref.covar(z).to_dense(), atol=1e-12, rtol=0)
    mlls = []
    for m in (ours, ref):
        m.train()
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(m.likelihood, m)
        with gpytorch.settings.max_cholesky_size(10**6):
            mlls.append(mll(m(z), y).item())
    assert abs(mlls[0] - mlls[1]) < 1e-10
    # diag mode agrees with the full matrix
    k = ours.covar.kernels[1]
    torch.testing.assert_close(k(z, diag=True), k(z).to_dense().diagonal())


def test_gradients_match_finite_differences():
    k = SphericalCoregionalizationKernel(4).double()
    theta0 = torch.randn(6, dtype=torch.float64)
    idx = torch.tensor([[0], [1], [2], [3], [1]])

    def fn(theta):
        psi = torch.pi * torch.sigmoid(theta)
        chol = spherical_cholesky(psi, 4)
        return (chol @ chol.mT)[idx[:, 0]][:, idx[:, 0]]

    assert torch.autograd.gradcheck(fn, (theta0.clone().requires_grad_(True),))
    k.raw_angles.data = theta0
    torch.testing.assert_close(k.forward(idx, idx), fn(theta0))


def test_covariance_variant_scales_rows():
    k = SphericalCoregionalizationKernel(3, learn_scales=True).double()
    k.raw_angles.data = torch.randn(3)
    k.raw_log_scale.data = torch.tensor([0.0, 0.5, -0.3])
    s = torch.exp(k.raw_log_scale.detach())
    torch.testing.assert_close(k.covar_matrix.detach(), s[:, None] * k.correlation.detach() * s[None, :])
