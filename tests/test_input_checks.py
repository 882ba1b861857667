"""Bad input to the public API gets one clear ``ValueError`` line, and nothing is changed half."""

import math

import pytest
import torch

from fleet_rl import DependentGP, RBFPolicy, SphericalCoregionalizationKernel, TaskSpec, make_fleet
from fleet_rl.fleet.guard import heldout_log_likelihood
from fleet_rl.memory import keep_freed_memory
from fleet_rl.models.moments import moment_match, stack_terms
from fleet_rl.pilco.rollout import rollout

F64 = torch.float64


def _one_line(excinfo) -> str:
    text = str(excinfo.value)
    assert "\n" not in text, text
    return text


@pytest.fixture
def model():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(8, 3, generator=g, dtype=F64)
    y = torch.randn(8, 2, generator=g, dtype=F64)
    return DependentGP(2).set_data(x, y, torch.tensor([0, 1] * 4))


def test_a_failed_set_hyperparameters_changes_nothing(model):
    x = torch.randn(5, 3, generator=torch.Generator().manual_seed(1), dtype=F64)
    before = model.predict(x, 0)
    terms = model.predictive_terms(0)
    with pytest.raises(ValueError, match="signal_variances") as err:
        model.set_hyperparameters(lengthscales=2 * torch.ones(2, 3, dtype=F64), signal_variances=-torch.ones(2))
    _one_line(err)
    with pytest.raises(ValueError, match="correlation matrix is not positive definite"):
        model.set_hyperparameters(lengthscales=2 * torch.ones(2, 3, dtype=F64), correlation=[[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(ValueError, match=r"correlation must be \[2, 2\]"):
        model.set_hyperparameters(
            lengthscales=2 * torch.ones(2, 3, dtype=F64), correlation=torch.eye(2).expand(3, 2, 2)
        )
    for a, b in zip(before, model.predict(x, 0), strict=True):
        assert torch.equal(a, b)
    assert torch.equal(terms.beta, model.predictive_terms(0).beta)


def test_a_bad_initial_correlation_is_refused_by_the_constructor():
    with pytest.raises(ValueError, match="initial_correlation matrix is not positive definite") as err:
        DependentGP(2, initial_correlation=[[1.0, 2.0], [2.0, 1.0]])
    _one_line(err)


def test_the_independent_coupling_is_the_identity_to_rounding(model):
    x, y = model.train_inputs, torch.randn(8, 2, dtype=F64)
    for shared in (True, False):
        m = DependentGP(3, coupling="independent", shared_correlation=shared).set_data(x, y, torch.arange(8) % 3)
        assert (m.task_kernel.correlation - torch.eye(3, dtype=F64)).abs().max() < 1e-15


@pytest.mark.parametrize("agent", [True, "1", math.nan, math.inf, 1.5, None, -1, 2, torch.tensor([0, 1])])
def test_a_bad_agent_index_gets_one_line(model, agent):
    with pytest.raises(ValueError, match="agent") as err:
        model.predictive_terms(agent)
    _one_line(err)
    if not isinstance(agent, torch.Tensor):
        with pytest.raises(ValueError, match="agent"):
            model.predict(torch.zeros(2, 3, dtype=F64), agent)


@pytest.mark.parametrize(
    "mean, cov",
    [
        (torch.zeros(3, 3), torch.eye(3)),  # B = D, cov without its batch dimension
        (torch.zeros(3), torch.eye(3).expand(4, 3, 3)),
        (torch.zeros(0, 3), torch.zeros(0, 3, 3)),
        (torch.zeros(1, 1, 3), torch.eye(3)[None, None]),
    ],
)
def test_predict_moments_refuses_shapes_that_do_not_match(model, mean, cov):
    with pytest.raises(ValueError, match="mean|input distribution") as err:
        model.predict_moments(mean, cov, 0)
    _one_line(err)


def test_an_unbatched_shape_error_names_the_shapes_given(model):
    with pytest.raises(ValueError, match=r"mean must be \[3\] and cov \[3, 3\], got \(3,\) and \(2, 2\)") as err:
        model.predict_moments(torch.zeros(3, dtype=F64), torch.eye(2, dtype=F64), 0)
    _one_line(err)


@pytest.mark.parametrize("inducing", [[-1, 0, 1], [0.7, 1.9, 3.2], [0, 0, 1], [], [0, 1, 99], [[0, 1]], "0"])
def test_bad_inducing_indices_get_one_line(model, inducing):
    with pytest.raises(ValueError, match="inducing must be distinct integer indices") as err:
        model.sparse_posterior(inducing=inducing)
    _one_line(err)


def test_fitc_settings_are_checked_on_the_exact_path_too(model):
    with pytest.raises(TypeError, match="unknown FITC setting"):
        model.predictive_terms(0, bogus=1)
    with pytest.raises(ValueError, match="num_inducing"):
        model.predictive_terms(0, num_inducing=-5)


@pytest.mark.parametrize("flag", ["shared_correlation", "observation_noise", "sparse"])
def test_flags_must_be_booleans(model, flag):
    with pytest.raises(ValueError, match=f"{flag} must be True or False"):
        if flag == "shared_correlation":
            DependentGP(2, shared_correlation="no")
        else:
            model.predict_moments(torch.zeros(3, dtype=F64), torch.eye(3, dtype=F64), 0, **{flag: "no"})


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"num_tasks": True}, "num_tasks must be an integer >= 1"),
        ({"num_tasks": 3, "learn_scales": "no"}, "learn_scales must be True or False"),
        ({"num_tasks": 3, "initial_correlation": torch.eye(3).expand(2, 3, 3)}, r"correlation must be \[3, 3\]"),
    ],
)
def test_the_kernel_constructor_checks_its_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SphericalCoregionalizationKernel(**kwargs)


@pytest.mark.parametrize(
    "indices, message",
    [
        ([[0], [3]], r"x1 holds task index 3, outside \[0, 3\)"),
        ([[-1], [0]], r"x1 holds task index -1, outside \[0, 3\)"),
        ([[0.5], [1.0]], "x1 must hold whole task indices"),
    ],
)
def test_the_kernel_refuses_task_indices_it_does_not_have(indices, message):
    kernel = SphericalCoregionalizationKernel(3)
    good = torch.tensor([[0], [2]])
    with pytest.raises(ValueError, match=message) as excinfo:
        kernel(torch.tensor(indices)).to_dense()
    _one_line(excinfo)
    with pytest.raises(ValueError, match=message.replace("x1", "x2")):
        kernel(good, torch.tensor(indices)).to_dense()
    # whole floating-point indices are the long ones
    assert torch.equal(kernel(good.double()).to_dense(), kernel(good).to_dense())


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"u_max": -1.0}, "u_max must be positive and finite"),
        ({"u_max": math.nan}, "u_max must be positive and finite"),
        ({"u_max": [1.0, 2.0]}, "u_max must be positive and finite"),
        ({"generator": 5}, "generator must be a torch.Generator"),
        ({"num_basis": 2.0}, "num_basis must be an integer >= 1"),
        ({"noisy_input": "no"}, "noisy_input must be True or False"),
        ({"centres": torch.full((10, 3), math.nan)}, "centres contains NaN or inf"),
        ({"lengthscales": [1.0, math.inf, 1.0]}, "lengthscales contains NaN or inf"),
    ],
)
def test_the_policy_constructor_checks_its_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RBFPolicy(3, **kwargs)
    with pytest.raises(ValueError, match="input_dim must be an integer >= 1"):
        RBFPolicy(True)


def test_the_policy_checks_its_inputs():
    policy = RBFPolicy(3)
    for s in (torch.zeros(4, 1), torch.zeros(2, 4, 3), [[0.0, 0.0, 0.0]]):
        with pytest.raises(ValueError, match=r"policy inputs must be a \[B, 3\] tensor"):
            policy(s)
    with pytest.raises(ValueError, match="policy inputs contain NaN or inf"):
        policy(torch.full((2, 3), math.nan))
    with pytest.raises(ValueError, match="cov must be symmetric"):
        policy.moments(torch.zeros(1, 3, dtype=F64), torch.triu(torch.ones(3, 3, dtype=F64))[None])


def test_moment_match_checks_its_input_distribution(model):
    terms = model.predictive_terms(0)
    eye = torch.eye(3, dtype=F64)[None]
    for mean, cov, message in [
        (torch.full((1, 3), math.nan, dtype=F64), eye, "NaN or inf"),
        (torch.zeros(1, 3, dtype=F64), torch.triu(torch.ones(3, 3, dtype=F64))[None], "symmetric"),
        (torch.zeros(1, 3, dtype=F64), -eye, "positive semi-definite"),
        (torch.zeros(3, dtype=F64), eye[0], r"mean must be \[B, 3\]"),
        (torch.zeros(1, 2, dtype=F64), eye[:, :2, :2], r"mean must be \[B, 3\]"),
    ]:
        with pytest.raises(ValueError, match=message):
            moment_match(terms, mean, cov)
    with pytest.raises(ValueError, match="at least one GP"):
        stack_terms([])


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: TaskSpec.pendulum(length=-1.0), "length must be a positive finite number"),
        (lambda: TaskSpec.pendulum(u_max=math.nan), "u_max must be a positive finite number"),
        (lambda: TaskSpec.cartpole(reward_width=0), "reward_width must be a positive finite number"),
        (lambda: TaskSpec(2, (0,), (1, 2, 9), (1, 2, 3), torch.zeros(2, 4), torch.zeros(2), 2.5), "gp_inputs"),
        (lambda: TaskSpec(2, (5,), (1, 2, 3), (1, 2, 3), torch.zeros(2, 4), torch.zeros(2), 2.5), "angles"),
        (lambda: TaskSpec(2, (0,), (1, 2, 3), (1, 2, 3), torch.zeros(2, 7), torch.zeros(2), 2.5), r"tip must be"),
        (
            lambda: TaskSpec(
                2, (0,), (1, 2, 3), (1, 2, 3), torch.zeros(2, 4), torch.zeros(2), 2.5, start_cov=-torch.eye(2)
            ),
            "start_cov must be positive semi-definite",
        ),
        (
            lambda: TaskSpec(
                2, (0,), (1, 2, 3), (1, 2, 3), torch.zeros(2, 4), torch.zeros(2), 2.5, start_mean=torch.zeros(5)
            ),
            r"start_mean must be \[2\]",
        ),
    ],
)
def test_the_task_spec_checks_its_fields(build, message):
    with pytest.raises(ValueError, match=message) as err:
        build()
    _one_line(err)


def test_rollout_needs_an_integer_horizon(model):
    with pytest.raises(ValueError, match="horizon must be an integer >= 1"):
        rollout(RBFPolicy(3, u_max=2.5), model.predictive_terms(0), TaskSpec.pendulum(), 2.5)


@pytest.mark.parametrize(
    "agents, common",
    [
        ([], {}),
        ({"mass": 1.0}, {}),
        (["mass"], {}),
        ([{}], {"max_episode_steps": True}),
        ([{}], {"max_episode_steps": 2.7}),
    ],
)
def test_make_fleet_refuses_a_bad_fleet(agents, common):
    with pytest.raises(ValueError) as err:
        make_fleet("pendulum", agents, **common)
    _one_line(err)


@pytest.mark.parametrize("mass", [True, "2"])
def test_an_environment_refuses_a_mass_that_is_not_a_number(mass):
    with pytest.raises(ValueError, match="mass must be a positive finite number"):
        make_fleet("pendulum", [{"mass": mass}])


@pytest.mark.parametrize("top_pad", ["abc", None, -5, 1.5, True, 2**40])
def test_keep_freed_memory_refuses_a_bad_top_pad(top_pad):
    with pytest.raises(ValueError, match=r"top_pad must be an int in \[0, 2\*\*31\)"):
        keep_freed_memory(top_pad)


def test_heldout_log_likelihood_checks_the_held_out_rows(model):
    x, y = model.train_inputs[:4], torch.zeros(4, 2, dtype=F64)
    assert math.isfinite(heldout_log_likelihood(model, 0, x, y))
    for bad_y, message in [(y[:, :1], r"y must be \[4, 2\]"), (y[:3], r"y must be \[4, 2\]"), (y + math.nan, "NaN")]:
        with pytest.raises(ValueError, match=message):
            heldout_log_likelihood(model, 0, x, bad_y)
    with pytest.raises(ValueError, match="at least one held-out row"):
        heldout_log_likelihood(model, 0, x[:0], y[:0])


@pytest.mark.parametrize(
    "args, kwargs, message",
    [
        ((True,), {}, "num_agents must be an integer >= 1"),
        ((2.0,), {}, "num_agents must be an integer >= 1"),
        ((2,), {"sparse_threshold": True}, "sparse_threshold must be None or a non-negative integer"),
    ],
)
def test_the_model_constructor_refuses_booleans_and_floats_for_counts(args, kwargs, message):
    with pytest.raises(ValueError, match=message):
        DependentGP(*args, **kwargs)


def test_the_model_refuses_data_without_columns():
    x, y, a = torch.zeros(4, 3, dtype=F64), torch.zeros(4, 2, dtype=F64), torch.zeros(4, dtype=torch.long)
    for bad_x, bad_y in [(x[:, :0], y), (x, y[:, :0])]:
        with pytest.raises(ValueError, match="inputs and targets need at least one column"):
            DependentGP(1).set_data(bad_x, bad_y, a)
    with pytest.raises(ValueError, match="agents must hold integer agent indices"):
        DependentGP(2).set_data(x, y, torch.tensor([True, False, True, False]))


def test_a_task_spec_moves_to_a_device_without_being_checked_again():
    moved = TaskSpec.pendulum().to("meta")  # meta tensors hold no values to check
    assert moved.tip.device.type == "meta" and moved.start_cov.device.type == "meta"


@pytest.mark.parametrize(
    "build",
    [
        lambda: make_fleet("pendulum", torch.zeros(30, 30)),
        lambda: TaskSpec.pendulum(u_max=torch.ones(30, 30)),
        lambda: RBFPolicy(3, noisy_input=torch.ones(30, 30, dtype=torch.bool)),
        lambda: TaskSpec(2, (0,), (1, 2, 3), (1, 2, 3), torch.zeros(2, 4), torch.zeros(2), 2.5, start_mean="ab"),
        lambda: TaskSpec(
            2,
            (0,),
            (1, 2, 3),
            (1, 2, 3),
            torch.zeros(2, 4),
            torch.zeros(2),
            2.5,
            start_cov=torch.eye(2, dtype=torch.long),
        ),
        lambda: DependentGP(2, initial_correlation=torch.eye(2).expand(3, 2, 2)),
    ],
)
def test_large_or_odd_values_get_a_one_line_value_error(build):
    with pytest.raises(ValueError) as err:
        build()
    _one_line(err)


def test_every_error_is_a_fleet_rl_error_and_keeps_its_builtin_kind():
    """``except fleet_rl.FleetRLError`` catches every error of the library; a bad value is still a
    ``ValueError``, a numerical failure a ``FloatingPointError``, a failed run a ``RuntimeError``."""
    import fleet_rl
    from fleet_rl.models.exact_mll import CholeskyError
    from fleet_rl.models.moments import MomentMatchingError
    from fleet_rl.pilco.rollout import RolloutError

    builtin = {
        fleet_rl.ConfigError: ValueError,
        fleet_rl.NumericalError: FloatingPointError,
        fleet_rl.RunFailedError: RuntimeError,
        CholeskyError: FloatingPointError,
        MomentMatchingError: FloatingPointError,
        RolloutError: FloatingPointError,
    }
    for error, kind in builtin.items():
        assert issubclass(error, fleet_rl.FleetRLError) and issubclass(error, kind), error
    assert issubclass(fleet_rl.RunDirectoryError, fleet_rl.FleetRLError)
    assert {e.__name__ for e in builtin if e.__module__ == "fleet_rl.errors"} <= set(fleet_rl.__all__)
    from fleet_rl.fleet.agents import make_fleet_env

    with pytest.raises(fleet_rl.FleetRLError, match="agent 1") as excinfo:  # a real one: a negative mass
        make_fleet_env("pendulum", [{"mass": 1.0}, {"mass": -1.0}])
    _one_line(excinfo)
