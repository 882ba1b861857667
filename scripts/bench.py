"""Benchmarks of fleet_rl (speed and memory; not tests).

python scripts/bench.py fit        # dependent-GP fit: 5 agents, 4 outputs, 1,500 samples
python scripts/bench.py moments    # moment matching and rollouts, n in {100, 400, 1600}, vs TorchRL
python scripts/bench.py batch      # pendulum rollouts: one start distribution against a batch of 10
python scripts/bench.py trial      # target-only PILCO, 10 seeds: one lockstep process against 10 runs
python scripts/bench.py fleet      # +experiment=fleet, N = 1 ... 32 members: wall time per episode, peak memory
python scripts/bench.py search     # policy search, eager against compiled, from perturbed starts of one search problem
python scripts/bench.py precision  # rounding error of one search problem's expected return (threads, compile, order)
python scripts/bench.py ridge RUN_DIR ...  # plain FITC against FITC with the ridge on a run's checkpointed problem

Each n of ``moments`` runs in a fresh process, so the peak memory it prints belongs to that n alone
(the resident set of the process, libraries included; the imports alone are printed first), and
each n runs twice by default: with the heap setting the entry points use
(:func:`fleet_rl._malloc.keep_freed_memory`) and with glibc's default (``--allocator``). With the
first allocator it also times the rollout through ``torch.compile`` (``rollout(compile=True)``,
what ``optim.compile=true`` runs), after the compilation, whose time it prints.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from fleet_rl import DependentGP
from fleet_rl.models.simulate import sample_icm


def bench_fit(args) -> None:
    from fleet_rl._malloc import keep_freed_memory

    keep_freed_memory()
    torch.set_num_threads(args.threads)
    a = 5
    g = torch.Generator().manual_seed(0)
    m = torch.randn(a, a, generator=g, dtype=torch.float64)
    cov = m @ m.T + a * torch.eye(a, dtype=torch.float64)
    d = cov.diagonal().sqrt()
    corr = cov / d[:, None] / d[None, :]
    x, y, t = sample_icm(corr, args.n // a, num_inputs=5, num_outputs=4, lengthscale=1.0, shared_inputs=False)
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        model = DependentGP(a, fit_iterations=args.iterations).fit(x, y, t)
        times.append(time.perf_counter() - t0)
    err = (model.correlation.detach() - corr).abs().max().item()
    print(
        f"fit: {a} agents, 4 outputs, {x.shape[0]} samples, {args.iterations} L-BFGS iterations, "
        f"{args.threads} threads: best {min(times):.2f} s, mean {sum(times) / len(times):.2f} s "
        f"(target <= 30 s); max |C_hat - C| = {err:.3f}"
    )


def _timed(fn, repeats):
    """Best wall time of ``repeats`` calls (after one warm-up call)."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _torchrl_step(n: int, repeats: int):
    """Time TorchRL's GPWorldModel.uncertain_forward and ours on the same data and hyperparameters.

    Returns ``(ours_s, torchrl_s, max_mean_diff, max_cov_diff)``, or ``None`` if torchrl is missing.
    """
    try:
        from tensordict import TensorDict
        from torchrl.modules.models import GPWorldModel
    except ImportError:
        return None
    from fleet_rl.models.moments import moment_match, prepare

    e, f = 4, 1
    g = torch.Generator().manual_seed(0)
    x = torch.randn(n, e + f, generator=g, dtype=torch.float64)
    y = 0.3 * torch.sin(x[:, :e]) + 0.01 * torch.randn(n, e, generator=g, dtype=torch.float64)
    ls = 1 + torch.rand(e, e + f, generator=g, dtype=torch.float64)
    sf2 = 0.1 + torch.rand(e, generator=g, dtype=torch.float64)
    sn2 = torch.full((e,), 1e-3, dtype=torch.float64)
    model = DependentGP(1, coupling="pooled").set_data(x, y, torch.zeros(n, dtype=torch.long))
    model.set_hyperparameters(lengthscales=ls, signal_variances=sf2, noise_variances=sn2)
    post = model.posterior()
    peer = GPWorldModel(e, f)
    peer.X_tilde_train, peer.ell, peer.alpha_sq, peer.sigma_sq_eps = x, ls, sf2.unsqueeze(-1), sn2
    peer._cached_inv_K_noisy, peer._cached_beta = post.k_inv, post.beta
    a = 0.2 * torch.randn(e + f, e + f, generator=g, dtype=torch.float64)
    st = a @ a.T + 0.05 * torch.eye(e + f, dtype=torch.float64)
    mt = 0.1 * torch.randn(e + f, generator=g, dtype=torch.float64)
    sx = st[:e, :e]
    td = TensorDict(
        {
            ("action", "mean"): mt[e:],
            ("action", "var"): st[e:, e:],
            ("action", "cross_covariance"): torch.linalg.solve(sx, st[:e, e:]),
            ("observation", "mean"): mt[:e],
            ("observation", "var"): sx,
        },
        batch_size=[],
    )
    terms = prepare(model.predictive_terms(0, sparse=False))
    terms.terms.noise_var = sn2  # TorchRL adds the noise variance to the predicted covariance

    def ours():
        dm, ds, v = moment_match(terms, mt[None], st[None], observation_noise=True)
        cross = (st[None] @ v)[:, :e]
        return mt[:e] + dm[0], (sx + ds + cross + cross.mT)[0]

    with torch.no_grad():
        t_ours = _timed(ours, repeats)
        t_peer = _timed(lambda: peer.uncertain_forward(td.clone()), max(1, repeats // 2))
        mu, cov = ours()
        out = peer.uncertain_forward(td.clone())
    dmu = (out[("next", "observation", "mean")] - mu).abs().max().item()
    dcov = (out[("next", "observation", "var")] - 1e-8 * torch.eye(e, dtype=torch.float64) - cov).abs().max().item()
    return t_ours, t_peer, dmu, dcov


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _synthetic_gp(agents: int, n: int, inputs: int, outputs: int) -> DependentGP:
    """A dependent GP on ``n`` samples of a known ICM (correlations 0.8), hyperparameters set, not fitted."""
    corr = torch.full((agents, agents), 0.8, dtype=torch.float64) + 0.2 * torch.eye(agents, dtype=torch.float64)
    x, y, t = sample_icm(
        corr, n // agents + 1, num_inputs=inputs, num_outputs=outputs, lengthscale=1.5, shared_inputs=False, seed=1
    )
    model = DependentGP(agents).set_data(x[:n], 0.3 * y[:n], t[:n])
    return model.set_hyperparameters(
        lengthscales=torch.full((outputs, inputs), 1.5, dtype=torch.float64),
        signal_variances=torch.full((outputs,), 0.1, dtype=torch.float64),
        noise_variances=torch.full((outputs,), 1e-3, dtype=torch.float64),
        correlation=corr,
    )


def _moments_at(n: int, threads: int, horizon: int, repeats: int, allocator: str, compiled: bool) -> list[str]:
    """Time moment matching and a rollout's forward+backward at ``n`` training points (one process).

    ``allocator="keep"`` applies :func:`fleet_rl._malloc.keep_freed_memory` first, as the entry
    points do; ``"default"`` leaves glibc's defaults. ``compiled`` also times the rollout with
    ``compile=True`` (:func:`fleet_rl.pilco.rollout.compiled_advance`), after its compilation.
    """
    from fleet_rl._malloc import keep_freed_memory
    from fleet_rl.models.moments import moment_match, prepare
    from fleet_rl.pilco.policy import RBFPolicy
    from fleet_rl.pilco.rollout import TaskSpec, rollout

    if allocator == "keep":
        keep_freed_memory()

    torch.set_num_threads(threads)
    e, h = 4, horizon
    spec = TaskSpec.cartpole()  # 4 outputs; GP input: 5 augmented-state dims + 1 action
    spec_inputs = len(spec.gp_inputs) + 1
    g = torch.Generator().manual_seed(0)
    model = _synthetic_gp(3, n, spec_inputs, e)
    lines = []
    modes = [("exact", False)] + ([("sparse", True)] if model.uses_sparse() else [])
    for label, sparse in modes:
        terms = prepare(model.predictive_terms(0, sparse=sparse))
        m = torch.zeros(1, spec_inputs, dtype=torch.float64)
        s = 0.1 * torch.eye(spec_inputs, dtype=torch.float64).unsqueeze(0)
        with torch.no_grad():
            fwd = _timed(lambda terms=terms, m=m, s=s: moment_match(terms, m, s), repeats)
        pol = RBFPolicy(len(spec.policy_inputs), 1, spec.u_max, 10, generator=g)

        def fwd_bwd(pol=pol, terms=terms, compile=False):
            pol.zero_grad()
            r, _, _ = rollout(pol, terms, spec, h, compile=compile)
            r.sum().backward()

        fb = _timed(fwd_bwd, max(1, repeats // 2))
        size = f"M={terms.terms.inputs.shape[0]}" if sparse else "full"
        line = (
            f"  n={n:5d} {label:6s} ({size}, {allocator} allocator): moment matching forward {fwd * 1e3:7.2f} ms/step; "
            f"rollout forward+backward {fb / h * 1e3:7.2f} ms/step ({h} steps)"
        )
        if compiled:
            t0 = time.perf_counter()
            fwd_bwd(compile=True)  # compiles (the first time in this process)
            first = time.perf_counter() - t0
            fbc = _timed(lambda: fwd_bwd(compile=True), max(1, repeats // 2))
            line += f", compiled {fbc / h * 1e3:7.2f} ms/step (first call {first:.0f} s)"
        lines.append(line + f"; peak RSS of this process {_peak_rss_mb():.0f} MB")
    return lines


def bench_public(args) -> None:
    """The public one-call path: ``DependentGP.predict_moments`` (2 agents, ``n`` samples, 4 outputs,
    5 inputs; its prepared terms kept between calls, as they are) against the same call with the terms
    rebuilt every time, and against TorchRL's ``GPWorldModel.uncertain_forward`` on ``n`` samples of
    the same sizes, in the same process. Best of ``repeats`` calls each, one Gaussian input."""
    torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(0)
    for n in args.n:
        model = _synthetic_gp(2, n, 5, 4)
        a = 0.2 * torch.randn(5, 5, generator=g, dtype=torch.float64)
        s = a @ a.T + 0.05 * torch.eye(5, dtype=torch.float64)
        m = 0.1 * torch.randn(5, generator=g, dtype=torch.float64)

        def rebuilt(model=model, m=m, s=s):
            model.__dict__.pop("_prepared", None)
            return model.predict_moments(m, s, agent=0)

        def call(model=model, m=m, s=s):
            return model.predict_moments(m, s, agent=0)

        with torch.no_grad():
            kept = _timed(call, args.repeats)
            fresh = _timed(rebuilt, args.repeats)
        model.__dict__.pop("_prepared", None)
        graph = _timed(call, args.repeats)  # autograd on: the moments' graph to the hyperparameters
        peer = _torchrl_step(n, args.repeats)
        line = (
            f"  n={n}: predict_moments under no_grad {kept * 1e3:.3f} ms per call (terms rebuilt every call: "
            f"{fresh * 1e3:.3f} ms; with autograd {graph * 1e3:.3f} ms)"
        )
        if peer is None:
            line += "; TorchRL not installed (pip install -e '.[bench]')"
        else:
            line += f"; TorchRL uncertain_forward (no_grad) {peer[1] * 1e3:.2f} ms: {peer[1] / kept:.0f}x"
        print(line)


def bench_moments(args) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    torch.set_num_threads(args.threads)  # the TorchRL comparison runs in this process
    spawn = multiprocessing.get_context("spawn")
    print(
        f"moments: E=4 outputs, 6 GP inputs (5 augmented-state dims + action), float64, "
        f"{args.threads} threads, best of {args.repeats}"
    )
    with ProcessPoolExecutor(1, mp_context=spawn) as pool:
        print(f"  peak RSS of a process that only imported the libraries: {pool.submit(_peak_rss_mb).result():.0f} MB")
    allocators = ["keep", "default"] if args.allocator == "both" else [args.allocator]
    for n in args.n:
        for allocator in allocators:
            with ProcessPoolExecutor(1, mp_context=spawn) as pool:  # a fresh process per n and allocator
                compiled = args.compiled and allocator == allocators[0]
                job = pool.submit(_moments_at, n, args.threads, args.horizon, args.repeats, allocator, compiled)
                for line in job.result():
                    print(line, flush=True)
    print(
        "TorchRL GPWorldModel.uncertain_forward vs ours "
        "(4 outputs, 5 inputs, C all-ones, same data and hyperparameters):"
    )
    for n in args.n:
        if n > args.torchrl_max_n:
            print(f"  n={n:5d}: TorchRL skipped (it materialises [B, E, E, n*n, D] tensors; --torchrl-max-n)")
            continue
        res = _torchrl_step(n, args.repeats)
        if res is None:
            print("  torchrl/tensordict/botorch not installed (pip install -e '.[bench]')")
            break
        t_ours, t_peer, dmu, dcov = res
        print(
            f"  n={n:5d}: ours {t_ours * 1e3:8.2f} ms, TorchRL {t_peer * 1e3:9.2f} ms, ratio {t_peer / t_ours:6.1f}x; "
            f"max |mean diff| {dmu:.1e}, max |cov diff| {dcov:.1e}"
        )


def bench_batch(args) -> None:
    """Cost per batch element of a pendulum rollout (forward+backward) with ``B`` start distributions.

    The pendulum's GP (2 outputs, 4 inputs) and one RBF policy; ``B = 1`` against ``B = args.batch``
    start distributions, and ``B = args.batch`` independent problems (each its own GP and policy, as
    lockstep trials batch them: :func:`~fleet_rl.models.moments.stack_terms`,
    :class:`~fleet_rl.pilco.policy.PolicyBatch`). Ends with the process's peak resident memory.
    """
    import fleet_rl.models.moments as mm
    from fleet_rl._malloc import keep_freed_memory
    from fleet_rl.models.moments import prepare, stack_terms
    from fleet_rl.pilco.policy import PolicyBatch, RBFPolicy
    from fleet_rl.pilco.rollout import TaskSpec, rollout

    keep_freed_memory()
    torch.set_num_threads(args.threads)
    spec = TaskSpec.pendulum()
    e, d = spec.state_dim, len(spec.gp_inputs) + 1
    print(f"batch: pendulum rollouts, {args.horizon} steps, float64, {args.threads} threads, best of {args.repeats}")
    for n in args.n:
        g = torch.Generator().manual_seed(0)
        terms = prepare(_synthetic_gp(2, n, d, e).predictive_terms(0, sparse=False))
        pol = RBFPolicy(len(spec.policy_inputs), 1, spec.u_max, 10, generator=g)
        per = {}
        for b in (1, args.batch):
            sm = spec.start_mean + 0.1 * torch.randn(b, spec.state_dim, generator=g, dtype=torch.float64)
            sc = spec.start_cov.expand(b, -1, -1).clone()

            def fwd_bwd(sm=sm, sc=sc, pol=pol, terms=terms):
                pol.zero_grad()
                r, _, _ = rollout(pol, terms, spec, args.horizon, sm, sc)
                r.sum().backward()

            per[b] = _timed(fwd_bwd, args.repeats) / b
        gps = stack_terms([_synthetic_gp(2, n, d, e).predictive_terms(0, sparse=False) for _ in range(args.batch)])
        policies = PolicyBatch([RBFPolicy(len(spec.policy_inputs), 1, spec.u_max, 10, generator=g) for _ in gps.inputs])

        def problems_fwd_bwd(policies=policies, gps=gps):
            for p in policies.policies:
                p.zero_grad()
            r, _, _ = rollout(policies, gps, spec, args.horizon)
            r.sum().backward()

        # each Q block bound in turn, round after round (this machine's speed drifts): best per bound
        bounds = args.q_chunk or [mm.Q_CHUNK_ELEMENTS]
        default, best = mm.Q_CHUNK_ELEMENTS, {}
        try:
            for _ in range(args.repeats if len(bounds) > 1 else 1):
                for q in bounds:
                    mm.Q_CHUNK_ELEMENTS = q
                    t = _timed(problems_fwd_bwd, 1 if len(bounds) > 1 else args.repeats) / args.batch
                    best[q] = min(best.get(q, float("inf")), t)
        finally:
            mm.Q_CHUNK_ELEMENTS = default
        per_problem = best[bounds[0]]
        print(
            f"  n={n:4d}: B=1 {per[1] * 1e3:7.1f} ms per rollout; B={args.batch} {per[args.batch] * 1e3:7.1f} ms "
            f"per element: {per[1] / per[args.batch]:.1f}x less per element; {args.batch} problems "
            f"{per_problem * 1e3:7.1f} ms per problem: {per[1] / per_problem:.1f}x less"
            + (f" (Q blocks of <= {bounds[0]} elements)" if len(bounds) > 1 else "")
        )
        for q in bounds[1:]:
            print(
                f"          {args.batch} problems with Q blocks of <= {q} elements: {best[q] * 1e3:7.1f} ms per "
                f"problem ({best[q] / per_problem:.2f}x the first bound's)"
            )
    print(f"  peak resident memory of the process: {_peak_rss_mb():.0f} MB")


def bench_ridge(args) -> None:
    """Plain FITC against FITC with the ridge, on the planning problems a run's checkpoint holds.

    For each run directory (an unfinished trial's checkpoint, of an experiment without fleet
    agents), its last finished learned episode ``k``: the episode's model is fitted again to the
    samples of episodes ``< k`` as the trial fits it (deterministic; the largest relative difference
    from the hyperparameters the run recorded is printed), and each policy found at ``k`` is rolled
    out through it with plain FITC (``inducing_jitter=0``), with the ridge (``--jitter``, default
    ``ModelConfig.inducing_jitter``, the config's) and through the exact GP. Printed beside the ``predicted_return``
    the run recorded (a plain-FITC value that matches it checks the rebuild), with each FITC value's
    relative distance from the exact GP's: plain FITC far from it, and far from the ridge's, would
    mean lost digits.
    """
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from fleet_rl.fleet.checkpoint import CHECKPOINT, config_hash
    from fleet_rl.fleet.cli import CONFIG_DIR
    from fleet_rl.fleet.config import Coupling, ModelConfig
    from fleet_rl.fleet.runner import build_plan, trial_setup
    from fleet_rl.fleet.trial import Trial
    from fleet_rl.pilco.search import expected_return

    torch.set_num_threads(args.threads)
    ridge = ModelConfig.inducing_jitter if args.jitter is None else args.jitter
    for run in map(Path, args.runs):
        state = torch.load(run / CHECKPOINT, weights_only=True)
        overrides = [str(o) for o in OmegaConf.load(run / ".hydra" / "overrides.yaml")]
        with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
            cfg = compose("config", overrides=[*overrides, "model.inducing_jitter=0", "progress=false"])
        if config_hash(cfg) != state["config_hash"]:
            raise SystemExit(f"bench.py ridge: {run} was not run as plain FITC with {overrides}")
        plan = build_plan(cfg)
        ts = state["trial_state"]
        if plan.fleet_agents or ts is None or ts["next_episode"] < 2:
            raise SystemExit(
                f"bench.py ridge: {run} holds no learned episode of an unfinished trial without fleet agents"
            )
        trial = Trial(trial_setup(plan, state["trial"], {}))
        trial.restore(ts)
        k = trial.next_episode - 1
        mass = plan.sweep_values[state["trial"]]
        ((key, rec),) = ts["models"].items()  # the episode's one model (shared by per-agent policies)
        names, coupling = key.split(":")
        agents = tuple(int(a) for a in names.split("|"))
        trial.data = {a: eps[:k] for a, eps in trial.data.items()}  # the samples episode k planned with
        model, _, _ = trial._fit(agents, Coupling(coupling), {}, [], "plan")  # deterministic: the run's fit
        drift = max(
            float(((getattr(model, h).detach() - rec[h]).abs() / rec[h].abs()).max())
            for h in ("lengthscales", "signal_variances", "noise_variances")
        )
        for owner, policy in zip(trial.owners, trial.policies, strict=True):
            spec = plan.fleets[state["trial"]].specs[owner]
            values = {}
            with torch.no_grad():
                for label, jitter, sparse in (
                    ("plain", 0.0, None),
                    ("ridge", ridge, None),
                    ("exact", 0.0, False),
                ):
                    model.inducing_jitter = jitter
                    terms = model.predictive_terms(agents.index(owner), sparse=sparse)
                    values[label] = float(expected_return(policy, terms, spec, int(cfg.horizon)))
            recorded = [
                r["predicted_return"]
                for r in state["rows"]
                if r["agent"] == owner and r["episode"] == k and r.get("mass_b") == mass
            ][-1]
            print(
                f"{run.name} mass_b={mass} episode {k} agent {owner} (n={model.train_inputs.shape[0]}, "
                f"FITC: {model.uses_sparse()}, refit drift {drift:.1e}): recorded {recorded:.10g}, "
                f"plain {values['plain']:.10g}, ridge {ridge!r} {values['ridge']:.10g}, exact {values['exact']:.10g}; "
                f"relative to exact: plain {abs(values['plain'] / values['exact'] - 1):.2e}, "
                f"ridge {abs(values['ridge'] / values['exact'] - 1):.2e}; "
                f"|plain - recorded| / recorded {abs(values['plain'] - recorded) / abs(recorded):.2e}"
            )
        plan.close()


def _search_problem(overrides: list[str], episode: int = 1):
    """The policy search an experiment poses at learned episode ``episode`` (agent 0's).

    Runs the experiment's random episode and its learned episodes before ``episode`` through the
    real trial loop, then that episode's model fit, and captures the arguments of its first policy
    search instead of running it. Returns ``(policy, terms, spec, horizon)``.
    """
    from hydra import compose, initialize_config_dir

    import fleet_rl.fleet.trial as trial_module
    from fleet_rl.fleet.cli import CONFIG_DIR
    from fleet_rl.fleet.runner import build_plan, trial_setup

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    plan = build_plan(cfg)
    if plan.fleet_agents:
        raise SystemExit("bench.py search: pick an experiment without pre-training (e.g. dependent_gp)")
    captured = []

    class _Captured(Exception):
        pass

    def capture(policy, terms, spec, horizon, *args, **kwargs):
        captured.append((policy, terms, spec, horizon))
        raise _Captured

    trial = trial_module.Trial(trial_setup(plan, 0, {}))
    for _ in range(episode):  # the random episode and the learned ones before ``episode``
        trial.step()
    original, trial_module.optimise_with_restarts = trial_module.optimise_with_restarts, capture
    try:
        try:
            trial.step()
        except _Captured:
            pass
    finally:
        trial_module.optimise_with_restarts = original
        plan.close()
    # the first policy's problem (a trial's policies search side by side, so they are captured in any order)
    return next(c for c in captured if c[0] is trial.policies[0])


def _search_problem_in_worker(overrides: list[str], threads: int):
    """:func:`_search_problem` in a benchmark worker process: the entry points' heap setting and ``threads``."""
    from fleet_rl._malloc import keep_freed_memory

    keep_freed_memory()
    torch.set_num_threads(threads)
    return _search_problem(overrides)


def _search_starts(overrides: list[str], starts: list[int], iterations: int, scale: float, threads: int):
    """Eager and compiled :func:`~fleet_rl.pilco.search.optimise_policy` from each perturbed start (one process)."""
    import copy

    from fleet_rl.pilco.search import optimise_policy

    policy0, terms, spec, horizon = _search_problem_in_worker(overrides, threads)
    out = []
    for start in starts:
        for compiled in (False, True):
            policy = copy.deepcopy(policy0)
            g = torch.Generator().manual_seed(100 + start)
            with torch.no_grad():
                for p in policy.parameters():
                    p.add_(scale * torch.randn(p.shape, generator=g, dtype=p.dtype))
            t0 = time.perf_counter()
            value = optimise_policy(policy, terms, spec, horizon, iterations, progress=False, compile=compiled)
            out.append((start, compiled, value, time.perf_counter() - t0))
    return out


def _evaluation_seconds(overrides: list[str], threads: int, repeats: int = 10) -> dict[bool, float]:
    """Median seconds of one expected return + gradient at the unperturbed policy, eager and compiled."""
    from fleet_rl.pilco.search import expected_return

    policy, terms, spec, horizon = _search_problem_in_worker(overrides, threads)
    medians = {}
    for compiled in (False, True):
        times = []
        for _ in range(repeats + 2):  # the first two: compilation and warm-up
            policy.zero_grad()
            t0 = time.perf_counter()
            (-expected_return(policy, terms, spec, horizon, compiled)).backward()
            times.append(time.perf_counter() - t0)
        medians[compiled] = sorted(times[2:])[repeats // 2]
    return medians


def bench_search(args) -> None:
    """Eager against compiled policy search on one search problem, from ``--starts`` perturbed starts.

    The problem is agent 0's first learned episode of ``--experiment`` (seed ``--seed``); every start
    adds ``N(0, scale^2)`` noise (generator seed ``100 + start``) to the experiment's initial policy and
    runs :func:`~fleet_rl.pilco.search.optimise_policy` (L-BFGS, no restarts) once eagerly and once
    with ``compile=True``. Compiled and eager rollouts agree to rounding, which the search amplifies;
    this measures whether the searches' outcomes differ in distribution. A start "leaves the plateau"
    when its best expected return exceeds ``--threshold``. The first compiled search of each process
    includes the compilation.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from scipy.stats import fisher_exact

    overrides = [f"+experiment={args.experiment}", f"seed={args.seed}", f"threads={args.threads}", "progress=false"]
    overrides += args.overrides
    starts = list(range(args.starts))
    chunks = [starts[i :: args.jobs] for i in range(args.jobs) if starts[i :: args.jobs]]
    print(
        f"search: {args.experiment} seed {args.seed}, agent 0's first learned episode; {args.starts} starts "
        f"(policy + N(0, {args.scale}^2)), L-BFGS {args.iterations} iterations, {args.threads} thread(s) "
        f"per process, {len(chunks)} process(es)"
    )
    spawn = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(len(chunks), mp_context=spawn) as pool:
        jobs = [pool.submit(_search_starts, overrides, c, args.iterations, args.scale, args.threads) for c in chunks]
        results = sorted(r for job in jobs for r in job.result())
        per_eval = pool.submit(_evaluation_seconds, overrides, args.threads).result()
    for start in starts:
        pair = {c: (v, s) for st, c, v, s in results if st == start}
        print(
            f"  start {start:3d}: eager {pair[False][0]:8.4f} ({pair[False][1]:5.1f} s), "
            f"compiled {pair[True][0]:8.4f} ({pair[True][1]:5.1f} s)"
        )
    table = []
    for compiled in (False, True):
        values = torch.tensor([v for _, c, v, _ in results if c == compiled], dtype=torch.float64)
        seconds = torch.tensor([s for _, c, _, s in results if c == compiled], dtype=torch.float64)
        left = int((values > args.threshold).sum())
        table.append([left, len(values) - left])
        print(
            f"  {'compiled' if compiled else 'eager':8s}: left the plateau (V > {args.threshold}) in "
            f"{left}/{len(values)}; mean best V {values.mean():.3f}; median {seconds.median():.1f} s per search"
        )
    print(f"  Fisher's exact test, eager vs compiled plateau exits: two-sided p = {fisher_exact(table).pvalue:.3f}")
    print(
        f"  one evaluation (expected return + gradient, unperturbed policy, median of 10): "
        f"eager {per_eval[False] * 1e3:.0f} ms, compiled {per_eval[True] * 1e3:.0f} ms"
    )


def bench_precision(args) -> None:
    """How exactly one search problem's expected return is computed in float64.

    The problem is agent 0's policy search at learned episode ``--episode`` of ``--experiment``
    (the episodes before it run as the experiment runs them, eagerly). It prints:

    * the expected return ``V`` and how far ``V`` and its gradient move when only the rounding
      changes: two threads instead of one, the compiled step (``--compile``), and random
      permutations of the GP's points (``--perms``; the same sums in another order);
    * for the dynamics GP's diagonal output pairs at three rollout steps, the relative error of the
      two contractions of :class:`~fleet_rl.models.moments._PairContraction`, ``beta^T Q beta`` and
      ``sum(K^{-1} ∘ Q)``, against numpy's extended precision (``longdouble``) evaluated from the same
      float64 inputs, and their condition ``sum |terms| / |result|``.
    """
    import copy

    import numpy as np

    import fleet_rl.models.moments as mm
    from fleet_rl._malloc import keep_freed_memory
    from fleet_rl.models.moments import PredictiveTerms
    from fleet_rl.pilco.rollout import rollout

    keep_freed_memory()
    torch.set_num_threads(1)
    overrides = [f"+experiment={args.experiment}", f"seed={args.seed}", "threads=1", "progress=false"]
    overrides += args.overrides
    policy, terms, spec, horizon = _search_problem(overrides, args.episode)
    n = terms.inputs.shape[0]
    print(
        f"precision: {args.experiment} seed {args.seed}, agent 0's search at learned episode {args.episode}; "
        f"{n} GP points, horizon {horizon}; max |beta| {terms.beta.abs().max():.3g}, max |K^-1| "
        f"{terms.k_inv.abs().max():.3g}, length-scales up to {terms.lengthscales.max():.3g}"
    )

    def value_grad(threads: int = 1, compile: bool = False, gp=terms):
        torch.set_num_threads(threads)
        pol = copy.deepcopy(policy)
        r, _, _ = rollout(pol, gp, spec, horizon, compile=compile)
        v = r.sum()
        v.backward()
        torch.set_num_threads(1)
        return v.item(), torch.cat([p.grad.reshape(-1) for p in pol.parameters() if p.grad is not None])

    v1, g1 = value_grad()
    print(f"  V = {v1:.12g}, |dV/dtheta| = {g1.norm():.3g}")
    for label, kw in [("2 threads", {"threads": 2})] + ([("compiled", {"compile": True})] if args.compile else []):
        v, g = value_grad(**kw)
        print(
            f"  {label:9s}: V differs by {abs(v - v1) / abs(v1):.1e} relative, the gradient by "
            f"{(g - g1).norm() / g1.norm():.1e} (relative norm)"
        )
    gen = torch.Generator().manual_seed(0)
    values = []
    with torch.no_grad():
        for _ in range(args.perms):
            perm = torch.randperm(n, generator=gen)
            fields = dict(terms.__dict__, inputs=terms.inputs[perm], beta=terms.beta[:, perm])
            fields["k_inv"] = terms.k_inv[:, perm][:, :, perm]
            r, _, _ = rollout(policy, PredictiveTerms(**fields), spec, horizon)
            values.append(r.sum().item())
    values = torch.tensor(values, dtype=torch.float64)
    print(
        f"  V over {args.perms} permutations of the GP points: std {values.std():.2e}, range "
        f"{values.max() - values.min():.2e}"
    )

    if np.finfo(np.longdouble).eps > 1e-18:
        print("  (numpy's longdouble is not extended precision here: no reference for the contractions)")
        return
    captured = []
    original = mm._PairContraction.apply

    def capture(*a):
        if a[6] is not None:  # the dynamics GP's contraction (the policy's has no K^-1)
            captured.append(a[:7])
        return original(*a)

    mm._PairContraction.apply = capture
    try:
        with torch.no_grad():
            rollout(policy, terms, spec, horizon)
    finally:
        mm._PairContraction.apply = original
    ld = np.longdouble
    for step in sorted({0, len(captured) // 2, len(captured) - 1}):
        u, v, a, bm, wa, wb, k_inv = captured[step]
        bqb, tr = original(u, v, a, bm, wa, wb, k_inv)
        for pair in range(k_inv.shape[0]):
            uu, vv, aa, bb, kk, xa, xb = (
                x.numpy().astype(ld)
                for x in (u[0, pair], v[0, pair], a[0, pair], bm[0, pair], k_inv[pair], wa[pair], wb[pair])
            )
            q = np.exp(2 * (aa @ bb.T) + uu[:, None] + vv[None, :])
            ref_b, ref_t = xa @ q @ xb, (kk * q).sum()
            cond_b = (np.abs(xa)[:, None] * q * np.abs(xb)[None, :]).sum() / abs(ref_b)
            cond_t = (np.abs(kk) * q).sum() / abs(ref_t)
            err_b = float((bqb[0, pair].item() - ref_b) / ref_b)
            err_t = float((tr[0, pair].item() - ref_t) / ref_t)
            print(
                f"  step {step + 1:2d}, output {pair}: relative error (condition) of beta^T Q beta "
                f"{err_b:.1e} ({float(cond_b):.1e}), of sum(K^-1 ∘ Q) {err_t:.1e} ({float(cond_t):.1e})"
            )


_OVERRIDES_HELP = (
    "Hydra overrides for the experiment that poses the problem, after all options, e.g. "
    "model.inducing_jitter=0 for the plain FITC that Figures 1 and 2 ran"
)


# target-only PILCO in pilco-matlab's scenarios: the pendulum as it was run against
# pilco-matlab (pseudo-input policy of 20 bases, L-BFGS, 75 iterations, 3 restarts), the cart-pole
# as the cart-pole experiments run it (conf/scenario/cartpole.yaml)
_TRIAL_PRESETS = {
    "pendulum": [
        "+experiment=target_only",
        "env=pendulum",
        "policy.form=pseudo",
        "policy.num_basis=20",
        "policy.squash=sin",
        "policy.trig_lengthscale=1.0",
        "policy.noisy_input=false",
        "optim.method=lbfgs",
        "optim.iterations=75",
    ],
    "cartpole": ["+experiment=target_only"],
}


def _run_cli(overrides: list[str]) -> float:
    """Wall seconds of one ``scripts/run.py`` process (start-up included); raises if it fails."""
    import subprocess
    import sys

    t0 = time.perf_counter()
    subprocess.run([sys.executable, str(Path(__file__).parent / "run.py"), *overrides], check=True)
    return time.perf_counter() - t0


def _rows(csv: Path):
    import pandas as pd

    frame = pd.read_csv(csv).drop(columns=["fit_seconds", "policy_seconds"])  # wall-clock columns
    return frame.sort_values(["seed", "episode", "agent"]).reset_index(drop=True)


def bench_trial(args) -> None:
    """Target-only PILCO, 1 random + ``episodes`` learned episodes, ``seeds`` seeds, on ``threads`` threads:
    one process running the seeds in lockstep (``trials=K``) against one process per seed
    (``trials=1``), one after another. Both through the command line, start-up included. Prints
    both wall times, their ratio, the time per trial, and whether every seed's rows agree
    (timings aside).
    """
    import tempfile

    base = [*_TRIAL_PRESETS[args.env], f"episodes={args.episodes}", f"threads={args.threads}", "progress=false"]
    base += list(args.overrides)
    seeds = list(range(args.seed, args.seed + args.seeds))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        lock_dir = out / "lockstep"
        t_lock = _run_cli([*base, f"seed={args.seed}", f"trials={args.seeds}", f"hydra.run.dir={lock_dir}"])
        t_single = 0.0
        singles = []
        if not args.lockstep_only:
            for s in seeds:
                d = out / f"seed{s}"
                t_single += _run_cli([*base, f"seed={s}", f"hydra.run.dir={d}"])
                singles.append(_rows(d / "episodes.csv"))
        together = _rows(lock_dir / "episodes.csv")
    print(
        f"trial: target-only {args.env}, 1 + {args.episodes} episodes, seeds {seeds[0]}-{seeds[-1]}, "
        f"{args.threads} thread(s), {torch.__version__}"
    )
    print(f"  trials={args.seeds} in one process: {t_lock:8.1f} s ({t_lock / args.seeds:.1f} s per trial)")
    if singles:
        import pandas as pd

        alone = pd.concat(singles).sort_values(["seed", "episode", "agent"]).reset_index(drop=True)
        same = alone.equals(together)
        print(f"  {args.seeds} runs of trials=1:     {t_single:8.1f} s ({t_single / args.seeds:.1f} s per trial)")
        print(f"  lockstep is {t_single / t_lock:.2f}x faster; rows identical (timings aside): {same}")
    mean = together.groupby("episode")["return"].mean()
    print("  mean return per episode: " + " ".join(f"{v:.1f}" for v in mean))


def _run_measured(overrides: list[str]) -> tuple[float, float]:
    """``(wall seconds, peak resident set in MiB)`` of one ``scripts/run.py`` process; raises if it fails."""
    import os
    import subprocess
    import sys

    t0 = time.perf_counter()
    command = [sys.executable, str(Path(__file__).parent / "run.py"), *overrides]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(overrides)} failed: {err.strip().splitlines()[-1:]}")
    return time.perf_counter() - t0, usage.ru_maxrss / 1024  # ru_maxrss: KiB on Linux


def _learned_episode_seconds(run_dir: Path, episodes: int) -> float:
    """Wall seconds per learned episode: from the log line of episode 0 to that of the last, over ``episodes``."""
    import datetime
    import re

    stamps = {}
    for line in (run_dir / "fleet_rl.log").read_text().splitlines():
        m = re.match(r"\[([0-9-]+ [0-9:,]+)\].* episode (\d+)/\d+:", line)
        if m:
            stamps[int(m.group(2))] = datetime.datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f")
    return (stamps[episodes] - stamps[0]).total_seconds() / episodes


def bench_fleet(args) -> None:
    """``+experiment=fleet`` for each fleet size and strategy, each in a fresh process (one thread):
    wall time per learned fleet episode and per member-episode, and the process's peak memory;
    beside them, one single-agent run (``fleet.size=1``, the 1.0 kg member, ``strategy=independent``)
    and N times its time per episode, i.e. N single-agent runs one after another."""
    import tempfile

    base = ["+experiment=fleet", f"episodes={args.episodes}", f"threads={args.threads}", "progress=false"]
    base += list(args.overrides)
    print(
        f"fleet: pendulum, 1 random + {args.episodes} learned episode(s), {args.threads} thread(s), "
        f"{torch.__version__}; {' '.join(args.overrides) or 'default budget'}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        single = Path(tmp) / "single"
        one = ["fleet.size=1", "fleet.dissimilar=null", "fleet.spread=[1.0,1.0]", "strategy=independent"]
        wall, rss = _run_measured([*base, *one, f"hydra.run.dir={single}"])
        alone = _learned_episode_seconds(single, args.episodes)
        print(f"  single-agent run: {alone:.1f} s per episode, peak {rss:.0f} MiB (process {wall:.0f} s)")
        print("  strategy      N   s/episode  s/member-episode  x single  peak MiB  N single runs s/episode")
        rows = []
        for strategy in args.strategies:
            for n in args.sizes:
                out = Path(tmp) / f"{strategy}_{n}"
                over = [f"fleet.size={n}", f"strategy={strategy}", f"hydra.run.dir={out}"]
                wall, peak = _run_measured([*base, *over])
                per = _learned_episode_seconds(out, args.episodes)
                rows.append(
                    {
                        "strategy": strategy,
                        "size": n,
                        "s_per_episode": per,
                        "s_per_member_episode": per / n,
                        "ratio_to_single": per / n / alone,
                        "peak_mib": peak,
                        "single_s_per_episode": alone,
                        "single_peak_mib": rss,
                    }
                )
                print(
                    f"  {strategy:<11} {n:>3} {per:>11.1f} {per / n:>17.2f} {per / n / alone:>9.2f} "
                    f"{peak:>9.0f} {n * alone:>24.1f}",
                    flush=True,
                )
                if args.csv:  # after every size, so that a stopped benchmark keeps what it measured
                    import pandas as pd

                    pd.DataFrame(rows).to_csv(args.csv, index=False)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("fit", help="time DependentGP.fit")
    p.add_argument("--n", type=int, default=1500)
    p.add_argument("--iterations", type=int, default=100)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    p.set_defaults(func=bench_fit)
    p = sub.add_parser("moments", help="time moment matching and rollouts")
    p.add_argument("--n", type=int, nargs="+", default=[100, 400, 1600])
    p.add_argument("--horizon", type=int, default=40)
    p.add_argument("--torchrl-max-n", type=int, default=800)
    p.add_argument(
        "--allocator",
        choices=["keep", "default", "both"],
        default="both",
        help="glibc heap setting: keep freed memory mapped (what the entry points use), glibc's default, or both",
    )
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument(
        "--no-compiled",
        dest="compiled",
        action="store_false",
        help="skip the torch.compile'd rollout (timed with the first allocator, after compiling)",
    )
    p.set_defaults(func=bench_moments)
    p = sub.add_parser("public", help="DependentGP.predict_moments, one call, against TorchRL")
    p.add_argument("--n", type=int, nargs="+", default=[300])
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--threads", type=int, default=2)
    p.set_defaults(func=bench_public)
    p = sub.add_parser("batch", help="pendulum rollouts: B=1 against a batch")
    p.add_argument("--n", type=int, nargs="+", default=[80, 240, 560])
    p.add_argument("--batch", type=int, default=10)
    p.add_argument("--horizon", type=int, default=40)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument(
        "--q-chunk",
        type=int,
        nargs="+",
        default=None,
        help="bounds on Q's block size (moments.Q_CHUNK_ELEMENTS) to time the problems with, interleaved",
    )
    p.set_defaults(func=bench_batch)
    p = sub.add_parser("trial", help="target-only PILCO trials: lockstep (trials=K) against one run per seed")
    p.add_argument("--env", choices=sorted(_TRIAL_PRESETS), default="pendulum")
    p.add_argument("--seeds", type=int, default=10, help="K: seeds seed ... seed + K - 1")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=int, default=7)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--lockstep-only", action="store_true", help="skip the K single runs")
    p.add_argument("--out", default=None, help="keep the run directories here (default: a temporary directory)")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="more overrides for both")
    p.set_defaults(func=bench_trial)
    p = sub.add_parser("fleet", help="+experiment=fleet: wall time per fleet episode and peak memory against N")
    p.add_argument("--sizes", type=int, nargs="+", default=[2, 4, 8, 16, 32])
    p.add_argument("--strategies", nargs="+", default=["independent", "top_k", "dependent"])
    p.add_argument("--episodes", type=int, default=1, help="learned episodes after the random one")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--csv", default=None, help="also write the table here (fleet_report reads it)")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="more overrides for every run")
    p.set_defaults(func=bench_fleet)
    p = sub.add_parser("search", help="policy search outcomes: eager against compiled rollouts")
    p.add_argument("--experiment", default="dependent_gp")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--starts", type=int, default=48)
    p.add_argument("--scale", type=float, default=0.05, help="std of the noise added to the initial policy")
    p.add_argument("--iterations", type=int, default=75)
    p.add_argument("--threshold", type=float, default=1.0, help="expected return that counts as off the plateau")
    p.add_argument("--jobs", type=int, default=2, help="processes (starts are split between them)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help=_OVERRIDES_HELP)
    p.set_defaults(func=bench_search)
    p = sub.add_parser("ridge", help="plain FITC against FITC with the ridge on checkpointed planning problems")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run directories of unfinished plain-FITC trials")
    p.add_argument(
        "--jitter",
        type=float,
        default=None,
        help="the ridge (model.inducing_jitter) to compare (default: the config's)",
    )
    p.add_argument("--threads", type=int, default=1)
    p.set_defaults(func=bench_ridge)
    p = sub.add_parser("precision", help="rounding error of one search problem's expected return")
    p.add_argument("--experiment", default="dependent_gp")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episode", type=int, default=4, help="learned episode whose search problem is examined")
    p.add_argument("--perms", type=int, default=8)
    p.add_argument("--compile", action="store_true", help="also compare the compiled step")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help=_OVERRIDES_HELP)
    p.set_defaults(func=bench_precision)
    args = parser.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
