"""Benchmarks of fleet_rl (speed and memory; not tests).

python scripts/bench.py fit        # dependent-GP fit: 5 agents, 4 outputs, 1,500 samples (--subsets 1000 500)
python scripts/bench.py moments    # moment matching and rollouts, n in {100, 400, 1600}, vs TorchRL
python scripts/bench.py public     # DependentGP.predict_moments, one public call, vs TorchRL
python scripts/bench.py batch      # pendulum rollouts: one start distribution against a batch of 10
python scripts/bench.py device     # lockstep policy-search rollouts on the CPU against device=cuda
python scripts/bench.py trial      # target-only PILCO, 10 seeds: one lockstep process against 10 runs
python scripts/bench.py fleet      # +experiment=fleet, N = 1 ... 32 members: wall time per episode, peak memory
python scripts/bench.py profile +experiment=most_similar --episode 6   # one episode of a committed run, profiled
python scripts/bench.py heldout +experiment=all_agents --episodes 3 6  # warm refits against cold fits, held out
python scripts/bench.py floor      # the [P, n, n] floor of a cart-pole rollout step beside the whole rollout

Each n of ``moments`` runs in a fresh process, so the peak memory it prints belongs to that n alone
(the resident set of the process, libraries included; the imports alone are printed first), and
each n runs twice by default: with the heap setting the entry points use
(:func:`fleet_rl.memory.keep_freed_memory`) and with glibc's default (``--allocator``). With the
first allocator it also times the rollout through ``torch.compile`` (``rollout(compile=True)``,
what ``optim.compile=true`` runs), after the compilation, whose time it prints.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path

import torch

from fleet_rl import DependentGP
from fleet_rl.models.simulate import sample_icm


def bench_fit(args) -> None:
    """Time ``DependentGP.fit`` on a known correlation (5 agents, 4 outputs), on all samples and,
    with ``--subsets``, with ``fit_subset`` of each size, in the same run; with the error of ``C``."""
    from fleet_rl.memory import keep_freed_memory

    keep_freed_memory()
    torch.set_num_threads(args.threads)
    a = 5
    g = torch.Generator().manual_seed(0)
    m = torch.randn(a, a, generator=g, dtype=torch.float64)
    cov = m @ m.T + a * torch.eye(a, dtype=torch.float64)
    d = cov.diagonal().sqrt()
    corr = cov / d[:, None] / d[None, :]
    x, y, t = sample_icm(corr, args.n // a, num_inputs=5, num_outputs=4, lengthscale=1.0, shared_inputs=False)
    print(
        f"fit: {a} agents, 4 outputs, {x.shape[0]} samples, {args.iterations} L-BFGS iterations, {args.threads} threads"
    )
    for subset in [None, *args.subsets]:
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            model = DependentGP(a, fit_iterations=args.iterations, fit_subset=subset).fit(x, y, t)
            times.append(time.perf_counter() - t0)
        err = (model.correlation.detach() - corr).abs().max().item()
        what = "all samples" if subset is None else f"fit_subset={subset}"
        print(
            f"  {what:>16}: best {min(times):.2f} s, mean {sum(times) / len(times):.2f} s; max |C_hat - C| = {err:.3f}"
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

    def ours():  # the public call; TorchRL adds the noise variance to the predicted covariance
        dm, ds, cross = model.predict_moments(mt, st, agent=0, observation_noise=True, sparse=False)
        cross = cross[:e]
        return mt[:e] + dm, sx + ds + cross + cross.mT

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

    ``allocator="keep"`` applies :func:`fleet_rl.memory.keep_freed_memory` first, as the entry
    points do; ``"default"`` leaves glibc's defaults. ``compiled`` also times the rollout with
    ``compile=True`` (:func:`fleet_rl.pilco.rollout.compiled_advance`), after its compilation.
    """
    from fleet_rl.memory import keep_freed_memory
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
        terms = model.predictive_terms(0, sparse=sparse)
        m = torch.zeros(spec_inputs, dtype=torch.float64)
        s = 0.1 * torch.eye(spec_inputs, dtype=torch.float64)
        with torch.no_grad():  # the public call, its prepared terms kept between calls
            fwd = _timed(lambda m=m, s=s, sparse=sparse: model.predict_moments(m, s, agent=0, sparse=sparse), repeats)
        pol = RBFPolicy(len(spec.policy_inputs), 1, spec.u_max, 10, generator=g)

        def fwd_bwd(pol=pol, terms=terms, compile=False):
            pol.zero_grad()
            r, _, _ = rollout(pol, terms, spec, h, compile=compile)
            r.sum().backward()

        fb = _timed(fwd_bwd, max(1, repeats // 2))
        size = f"M={terms.inputs.shape[0]}" if sparse else "full"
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
    5 inputs; its prepared terms kept between calls, as they are) against the same moments with the
    terms rebuilt every time (``predictive_terms`` and ``moment_match``), and against TorchRL's
    ``GPWorldModel.uncertain_forward`` on ``n`` samples of the same sizes, in the same process. Best
    of ``repeats`` calls each, one Gaussian input."""
    from fleet_rl.models.moments import moment_match

    torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(0)
    for n in args.n:
        model = _synthetic_gp(2, n, 5, 4)
        a = 0.2 * torch.randn(5, 5, generator=g, dtype=torch.float64)
        s = a @ a.T + 0.05 * torch.eye(5, dtype=torch.float64)
        m = 0.1 * torch.randn(5, generator=g, dtype=torch.float64)

        def rebuilt(model=model, m=m, s=s):  # what predict_moments does without its kept terms
            return moment_match(model.predictive_terms(0, sparse=False), m[None], s[None])

        def call(model=model, m=m, s=s):
            return model.predict_moments(m, s, agent=0)

        with torch.no_grad():
            kept = _timed(call, args.repeats)
            fresh = _timed(rebuilt, args.repeats)
        # autograd on, in a model of its own whose kept terms therefore carry the graph to the
        # hyperparameters
        fresh_model = _synthetic_gp(2, n, 5, 4)
        graph = _timed(lambda m=m, s=s, model=fresh_model: model.predict_moments(m, s, agent=0), args.repeats)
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


def bench_device(args) -> None:
    """Lockstep rollouts (value and gradient) of ``B`` pendulum problems on the CPU and on ``--device``.

    Each problem has its own GP of ``n`` points and its own policy, as the lockstep trials batch
    them; every request goes through :func:`~fleet_rl.pilco.lockstep.evaluate_returns` inside one
    :func:`~fleet_rl.pilco.lockstep.lockstep_map`, so one batched rollout serves all ``B``. The
    time per round includes moving the terms to the device and the values and gradients back.
    Also prints the largest relative difference of a value between the two devices.
    """
    from fleet_rl.memory import keep_freed_memory
    from fleet_rl.pilco.lockstep import Request, evaluate_returns, lockstep_map
    from fleet_rl.pilco.policy import RBFPolicy
    from fleet_rl.pilco.rollout import TaskSpec

    try:
        device = torch.device(args.device)
    except RuntimeError:
        raise SystemExit(f"bench.py device: --device must be 'cuda' or 'cuda:<index>', got {args.device!r}") from None
    if device.type != "cuda":
        raise SystemExit("bench.py device: --device must name a CUDA device ('cuda' or 'cuda:<index>')")
    if not torch.cuda.is_available():
        raise SystemExit("bench.py device: torch sees no CUDA device (torch.cuda.is_available() is False)")
    device = str(device)
    keep_freed_memory()
    torch.set_num_threads(args.threads)
    spec = TaskSpec.pendulum()
    e, d = spec.state_dim, len(spec.gp_inputs) + 1
    name = torch.cuda.get_device_name(torch.device(device))
    print(f"device: lockstep pendulum rollouts, {args.horizon} steps, float64, CPU {args.threads} threads vs {name}")
    for n in args.n:
        for b in args.batch:
            g = torch.Generator().manual_seed(0)
            gps = [_synthetic_gp(2, n, d, e).predictive_terms(0, sparse=False) for _ in range(b)]
            pols = [RBFPolicy(len(spec.policy_inputs), 1, spec.u_max, 10, generator=g, form="pseudo") for _ in range(b)]

            def round_on(dev, gps=gps, pols=pols, b=b):
                requests = [Request(pols[i], gps[i], spec, args.horizon, device=dev) for i in range(b)]
                return lockstep_map(evaluate_returns, requests)

            cpu = _timed(lambda: round_on(None), args.repeats) / b
            gpu = _timed(lambda: round_on(device), args.repeats) / b
            diff = max(
                abs((vg - vc) / vc).item() for (vc, _), (vg, _) in zip(round_on(None), round_on(device), strict=True)
            )
            print(
                f"  n={n:4d} B={b:4d}: CPU {cpu * 1e3:8.2f} ms, {args.device} {gpu * 1e3:8.2f} ms per problem "
                f"({cpu / gpu:.1f}x); largest relative value difference {diff:.1e}"
            )


def bench_batch(args) -> None:
    """Cost per batch element of a pendulum rollout (forward+backward) with ``B`` start distributions.

    The pendulum's GP (2 outputs, 4 inputs) and one RBF policy; ``B = 1`` against ``B = args.batch``
    start distributions, and ``B = args.batch`` independent problems (each its own GP and policy, as
    lockstep trials batch them: :func:`~fleet_rl.models.moments.stack_terms`,
    :class:`~fleet_rl.pilco.policy.PolicyBatch`). Ends with the process's peak resident memory.
    """
    from fleet_rl.memory import keep_freed_memory
    from fleet_rl.models.moments import q_block_elements, stack_terms
    from fleet_rl.pilco.policy import PolicyBatch, RBFPolicy
    from fleet_rl.pilco.rollout import TaskSpec, rollout

    keep_freed_memory()
    torch.set_num_threads(args.threads)
    spec = TaskSpec.pendulum()
    e, d = spec.state_dim, len(spec.gp_inputs) + 1
    print(f"batch: pendulum rollouts, {args.horizon} steps, float64, {args.threads} threads, best of {args.repeats}")
    for n in args.n:
        g = torch.Generator().manual_seed(0)
        terms = _synthetic_gp(2, n, d, e).predictive_terms(0, sparse=False)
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

        # each Q block bound in turn, round after round (a machine's speed can drift): best per bound
        bounds, best = args.q_chunk or [None], {}  # None: the library's default bound
        for _ in range(args.repeats if len(bounds) > 1 else 1):
            for q in bounds:
                with q_block_elements(q) if q is not None else contextlib.nullcontext():
                    t = _timed(problems_fwd_bwd, 1 if len(bounds) > 1 else args.repeats) / args.batch
                best[q] = min(best.get(q, float("inf")), t)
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


# target-only PILCO in pilco-matlab's scenarios: the pendulum in the settings of the comparison
# with pilco-matlab (pseudo-input policy of 20 bases, L-BFGS, 75 iterations, 3 restarts), the cart-pole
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


_REPRODUCTION = Path(__file__).resolve().parents[1] / "results" / "reproduction"  # the committed runs


def _experiment_name(overrides: list[str]) -> str:
    names = [o.split("=", 1)[1] for o in overrides if o.startswith("+experiment=")]
    if len(names) != 1:
        raise SystemExit("name one experiment, e.g. +experiment=most_similar")
    return names[0]


def _run_overrides(run_dir: Path) -> list[str]:
    """The overrides a run directory was started with, less those of how it ran (seeds, threads)."""
    import yaml

    path = run_dir / ".hydra" / "overrides.yaml"
    if not path.exists():
        return []
    skip = ("+experiment=", "seed=", "trials=", "threads=", "progress=", "cache_dir=", "hydra.", "stop_after_episode=")
    return [o for o in yaml.safe_load(path.read_text()) if not o.startswith(skip)]


def _cached_fleet_samples(cache: Path, env: str, agents: list[int], seed: int) -> dict:
    """The fleet agents' pre-training samples of ``seed`` from a pre-training cache directory."""
    from fleet_rl.fleet.pretrain import entry_name
    from fleet_rl.fleet.state import episodes_from_state, read_checkpoint

    fixed = {}
    for a in agents:
        found = sorted(cache.glob(entry_name(env, a, seed)))
        if len(found) != 1:
            raise SystemExit(f"{len(found)} pre-training entries of agent {a}, seed {seed} in {cache}")
        fixed[a] = episodes_from_state(read_checkpoint(found[0])["episodes"])
    return fixed


def _profile_tables(trial, stats_before, stats_after, warmed: bool) -> list[str]:
    lines = [
        "",
        "fits:",
        "| model | role | n | start | iterations | evaluations | seconds |",
        "|---|---|---|---|---|---|---|",
    ]
    for f in trial.fit_reports:
        r = f["report"]
        lines.append(
            f"| {f['model'].replace('|', ',')} | {f['role']} | {r.n} | {r.start} | {r.iterations} "
            f"| {r.evaluations} | {r.seconds:.1f} |"
        )
    lines += ["", "policy searches (side by side):"]
    lines += ["| policy | policies searched | restarts | rounds | line searches | rollouts | seconds |"]
    lines += ["|---|---|---|---|---|---|---|"]
    for owner, r in trial.search_reports.items():
        lines.append(
            f"| agent {owner} | {r.policies} | {r.restarts} | {r.rounds} | {r.iterations} | {r.evaluations} "
            f"| {r.seconds:.1f} |"
        )
    sizes = {b: stats_after.sizes.get(b, 0) - stats_before.get(b, 0) for b in stats_after.sizes}
    sizes = {b: c for b, c in sorted(sizes.items()) if c}
    lines.append(
        "batched rollouts: " + ", ".join(f"{c} of B={b}" for b, c in sizes.items())
        if sizes
        else "batched rollouts: none"
    )
    t = trial.timings
    rest = t["episode"] - t["fits"] - t["searches"]
    lines += [
        "",
        f"episode: fits {t['fits']:.1f} s, policy searches {t['searches']:.1f} s, the rest {rest:.1f} s; "
        f"total {t['episode']:.1f} s" + ("" if warmed else " (no warm starts)"),
    ]
    return lines


def _run_trial(args, overrides: list[str], seed: int):
    """``(cfg, plan, trial, episodes, run_dir)``: a fresh trial of a finished run's experiment,
    configured with the run directory's own overrides plus ``overrides``, and that run's episodes
    of ``seed`` (``{agent: [Episode, ...]}``, episode 0 the random one). The fleet agents' samples
    come from the pre-training cache ``args.cache``."""
    from hydra import compose, initialize_config_module

    from fleet_rl.experiments.checkpoint import load_samples
    from fleet_rl.experiments.runner import build_plan, trial_setup
    from fleet_rl.fleet.loop import Trial

    name = _experiment_name(overrides)
    run_dir = Path(args.run_dir) if args.run_dir else _REPRODUCTION / "runs" / name
    composed = [f"+experiment={name}", *_run_overrides(run_dir)]
    composed += [o for o in overrides if not o.startswith("+experiment=")]
    composed += [f"seed={seed}", "trials=1", f"threads={args.threads}", "progress=false", "cache_dir=unused"]
    with initialize_config_module(config_module="fleet_rl.conf", version_base="1.3"):
        cfg = compose("config", overrides=composed)
    plan = build_plan(cfg)
    if plan.sweep:
        plan.close()
        raise SystemExit("a sweep's run holds several trials per seed: give one experiment of one trial")
    trials = [t for t in load_samples(run_dir) if t["seed"] == seed]
    if not trials:
        plan.close()
        raise SystemExit(f"no finished trial of seed {seed} in {run_dir}")
    fixed = _cached_fleet_samples(Path(args.cache), plan.base.name, plan.fleet_agents, seed)
    return cfg, plan, Trial(trial_setup(plan, 0, fixed, seed)), trials[0]["episodes"], run_dir


def _at_episode(trial, episodes: dict, k: int) -> None:
    """Put ``trial`` at the start of episode ``k``: the run's episodes ``0 ... k-1`` as its data."""
    trial.data = {a: list(e[:k]) for a, e in episodes.items()}
    trial.next_episode = k


def _learned_episodes(episodes: dict) -> int:
    return min(len(e) for e in episodes.values()) - 1


def bench_profile(args) -> None:
    """One learned episode of an experiment, profiled on a finished run's real data.

    The run directory's checkpoint (default ``results/reproduction/runs/NAME``) holds every finished
    trial's episodes; the trial of ``--seed`` is given its episodes ``0 ... k-1`` and runs episode
    ``k`` with this code and the run's own overrides plus the ones given here, in this process (no
    file of the run directory is written). The fleet agents' samples come from the pre-training
    cache ``--cache``. With warm starts on (the default), the models' hyperparameters at ``k - 1``
    come first from a fit of episode ``k - 1``'s data (not timed). The policies start from a fresh
    policy of the trial's seed, not from the run's own (a checkpoint of a finished trial keeps its
    samples only). Prints a table of every fit and every policy search, and the episode's wall time
    split into fits, searches and the rest (acting in the environment). ``--count`` runs the next
    episodes too, in the same process, each on the run's own data up to it: the later ones show the
    steady state of what a run reuses between episodes (``optim.compile``'s compilation).
    """
    from fleet_rl.memory import keep_freed_memory
    from fleet_rl.pilco import lockstep

    keep_freed_memory()
    torch.set_num_threads(args.threads)
    cfg, plan, trial, episodes, run_dir = _run_trial(args, args.overrides, args.seed)
    last = _learned_episodes(episodes)
    ks = list(range(args.episode, args.episode + args.count))
    if not 1 <= ks[0] <= ks[-1] <= last:
        plan.close()
        if args.count == 1:
            raise SystemExit(f"--episode must be in [1, {last}] for {run_dir}, got {args.episode}")
        raise SystemExit(f"--episode {args.episode} --count {args.count} runs past {run_dir}'s last episode {last}")
    refit = cfg.model.refit_iterations is not None
    if refit and ks[0] > 1:  # the models as they were after episode k - 1's fits
        _at_episode(trial, episodes, ks[0] - 1)
        trial.fit()
    for k in ks:  # one process: what a run's later episodes reuse (compilation, caches) is reused here
        _at_episode(trial, episodes, k)
        before = dict(lockstep.stats.sizes)
        trial.step()
        print(
            f"profile: {cfg.experiment.name} seed {args.seed}, learned episode {k} on the data of episodes 0-{k - 1} "
            f"of {run_dir}, {args.threads} thread(s), refit_iterations={cfg.model.refit_iterations}, "
            f"torch {torch.__version__}"
        )
        print("\n".join(_profile_tables(trial, before, lockstep.stats, refit and k > 1)), flush=True)
    plan.close()


def bench_heldout(args) -> None:
    """Warm refits against cold fits on a finished run's data: how well each predicts the target's
    next, held-out episode.

    For each seed, the trial's models are fitted at every learned episode ``1 ... max(--episodes)``
    as a run fits them, each refit continuing from the previous episode's hyperparameters (warm);
    at each episode ``k`` of ``--episodes`` they are also fitted from the data (cold, as with
    ``model.refit_iterations=null``). The measure is the mean log predictive density (nats per
    transition, summed over outputs, observation noise included) of the target's episode ``k``
    transitions (which neither fit saw) under the target's process of the model its policy is
    searched through, and its wall time. Prints one row per seed and episode and the mean warm-minus-
    cold difference, and writes them to ``--csv``.
    """
    import pandas as pd

    from fleet_rl.fleet.guard import heldout_log_likelihood
    from fleet_rl.memory import keep_freed_memory
    from fleet_rl.pilco.episodes import transitions

    keep_freed_memory()
    torch.set_num_threads(args.threads)
    rows = []
    for seed in args.seeds:
        _, plan, warm, episodes, _ = _run_trial(args, args.overrides, seed)
        _, cold_plan, cold, _, _ = _run_trial(args, [*args.overrides, "model.refit_iterations=null"], seed)
        owner = warm.owners[0]
        spec = warm.setup.fleet.specs[owner]
        for k in range(1, max(args.episodes) + 1):
            _at_episode(warm, episodes, k)
            plans_w, _, _ = warm.fit()
            if k not in args.episodes:
                continue
            _at_episode(cold, episodes, k)
            plans_c, _, _ = cold.fit()
            x, y = transitions(episodes[owner][k : k + 1], spec)
            for how, trial, plans in (("warm", warm, plans_w), ("cold", cold, plans_c)):
                p = plans[0]
                seconds = sum(f["report"].seconds for f in trial.fit_reports)
                iterations = sum(f["report"].iterations for f in trial.fit_reports)
                lpd = heldout_log_likelihood(p.model, p.agents.index(owner), x, y)
                rows.append(
                    {
                        "experiment": warm.setup.labels["experiment"],
                        "seed": seed,
                        "episode": k,
                        "fit": how,
                        "n": int(p.model.train_inputs.shape[0]),
                        "shared_with": p.chosen,
                        "iterations": iterations,
                        "fit_seconds": round(seconds, 2),
                        "heldout_lpd": lpd,
                    }
                )
                print(
                    f"seed {seed} episode {k} {how}: held-out {lpd:.4f} nats per transition, "
                    f"{iterations} iterations, {seconds:.1f} s",
                    flush=True,
                )
        plan.close()
        cold_plan.close()
    frame = pd.DataFrame(rows)
    if args.csv:
        frame.to_csv(args.csv, index=False)
    wide = frame.pivot_table(index=["seed", "episode"], columns="fit", values=["heldout_lpd", "fit_seconds"])
    diff = wide["heldout_lpd"]["warm"] - wide["heldout_lpd"]["cold"]
    ratio = wide["fit_seconds"]["warm"] / wide["fit_seconds"]["cold"]
    for (seed, k), d in diff.items():
        print(f"seed {seed} episode {k}: warm - cold {d:+.4f} nats per transition, fit time {ratio[(seed, k)]:.2f}x")
    print(f"mean warm - cold: {diff.mean():+.4f} nats per transition; worst {diff.min():+.4f}")


def bench_floor(args) -> None:
    """The floor of a moment-matched rollout at ``n`` GP points (``M`` inducing inputs under FITC):
    the ``[P, n, n]`` work of its output covariance that no reordering removes, beside the whole
    rollout (forward and backward) on a synthetic model of the same size.

    Per step and output pair ``P = E(E+1)/2`` the covariance needs ``Q = exp(·)`` of an ``[n, n]``
    exponent (one product of thin ``[n, D + 2]`` factors), and its gradient two thin products
    with ``Q`` (four for the ``E`` diagonal pairs). Times those alone, as one batched call each,
    and the whole 40-step rollout of the cart-pole's 4 outputs and 6 inputs.
    """
    from fleet_rl.memory import keep_freed_memory
    from fleet_rl.pilco.policy import RBFPolicy
    from fleet_rl.pilco.rollout import TaskSpec, rollout

    keep_freed_memory()
    torch.set_num_threads(args.threads)
    spec = TaskSpec.cartpole()
    e, d = spec.state_dim, len(spec.gp_inputs) + 1
    p = e * (e + 1) // 2
    g = torch.Generator().manual_seed(0)
    terms = _synthetic_gp(3, args.n, d, e).predictive_terms(0)
    m = terms.inputs.shape[0]
    left = torch.randn(p, m, d + 2, generator=g, dtype=torch.float64) * 0.1
    right = torch.randn(p, d + 2, m, generator=g, dtype=torch.float64) * 0.1
    thin = torch.randn(p, m, d + 1, generator=g, dtype=torch.float64)
    q = torch.matmul(left, right)
    t_exp = _timed(lambda: torch.exp(q), args.repeats)
    t_exponent = _timed(lambda: torch.matmul(left, right), args.repeats)
    t_products = _timed(lambda: (torch.matmul(q, thin), torch.matmul(thin.mT, q)), args.repeats)
    t_diag = _timed(lambda: (torch.matmul(q[:e], thin[:e]), torch.matmul(thin[:e].mT, q[:e])), args.repeats)
    floor = t_exp + t_exponent + t_products + t_diag
    pol = RBFPolicy(len(spec.policy_inputs), 1, spec.u_max, 10, generator=g)

    def fwd_bwd():
        pol.zero_grad()
        r, _, _ = rollout(pol, terms, spec, args.horizon)
        r.sum().backward()

    whole = _timed(fwd_bwd, args.repeats) / args.horizon
    print(
        f"floor: cart-pole GP, n={args.n} ({m} points in the covariance), {args.threads} thread(s), "
        f"best of {args.repeats}"
    )
    print(
        f"  per step: exp of [{p}, {m}, {m}] {t_exp * 1e3:.2f} ms, its exponent {t_exponent * 1e3:.2f} ms, "
        f"the gradient's products {(t_products + t_diag) * 1e3:.2f} ms: floor {floor * 1e3:.2f} ms"
    )
    print(f"  the whole rollout, forward and backward: {whole * 1e3:.2f} ms per step ({whole / floor:.1f}x the floor)")


def _at_least(low: int):
    """An argparse type: an integer >= ``low``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        return value

    return parse


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("fit", help="time DependentGP.fit")
    p.add_argument("--n", type=_at_least(1), default=1500)
    p.add_argument("--iterations", type=_at_least(0), default=100)
    p.add_argument("--repeats", type=_at_least(1), default=2)
    p.add_argument("--threads", type=_at_least(1), default=2)
    p.add_argument("--subsets", type=_at_least(1), nargs="*", default=[], help="also fit with fit_subset=S")
    p.set_defaults(func=bench_fit)
    p = sub.add_parser("moments", help="time moment matching and rollouts")
    p.add_argument("--n", type=_at_least(1), nargs="+", default=[100, 400, 1600])
    p.add_argument("--horizon", type=_at_least(1), default=40)
    p.add_argument("--torchrl-max-n", type=_at_least(0), default=800)
    p.add_argument(
        "--allocator",
        choices=["keep", "default", "both"],
        default="both",
        help="glibc heap setting: keep freed memory mapped (what the entry points use), glibc's default, or both",
    )
    p.add_argument("--repeats", type=_at_least(1), default=5)
    p.add_argument("--threads", type=_at_least(1), default=2)
    p.add_argument(
        "--no-compiled",
        dest="compiled",
        action="store_false",
        help="skip the torch.compile'd rollout (timed with the first allocator, after compiling)",
    )
    p.set_defaults(func=bench_moments)
    p = sub.add_parser("public", help="DependentGP.predict_moments, one call, against TorchRL")
    p.add_argument("--n", type=_at_least(1), nargs="+", default=[300])
    p.add_argument("--repeats", type=_at_least(1), default=30)
    p.add_argument("--threads", type=_at_least(1), default=2)
    p.set_defaults(func=bench_public)
    p = sub.add_parser("batch", help="pendulum rollouts: B=1 against a batch")
    p.add_argument("--n", type=_at_least(1), nargs="+", default=[80, 240, 560])
    p.add_argument("--batch", type=_at_least(1), default=10)
    p.add_argument("--horizon", type=_at_least(1), default=40)
    p.add_argument("--repeats", type=_at_least(1), default=3)
    p.add_argument("--threads", type=_at_least(1), default=1)
    p.add_argument(
        "--q-chunk",
        type=_at_least(1),
        nargs="+",
        default=None,
        help="bounds on Q's block size (moments.q_block_elements) to time the problems with, interleaved",
    )
    p.set_defaults(func=bench_batch)
    p = sub.add_parser("device", help="lockstep rollouts on the CPU against a GPU (device=cuda)")
    p.add_argument("--device", default="cuda")
    p.add_argument("--n", type=_at_least(1), nargs="+", default=[80, 320, 640])
    p.add_argument("--batch", type=_at_least(1), nargs="+", default=[1, 10, 80])
    p.add_argument("--horizon", type=_at_least(1), default=40)
    p.add_argument("--repeats", type=_at_least(1), default=2)
    p.add_argument("--threads", type=_at_least(1), default=1)
    p.set_defaults(func=bench_device)
    p = sub.add_parser("trial", help="target-only PILCO trials: lockstep (trials=K) against one run per seed")
    p.add_argument("--env", choices=sorted(_TRIAL_PRESETS), default="pendulum")
    p.add_argument("--seeds", type=_at_least(1), default=10, help="K: seeds seed ... seed + K - 1")
    p.add_argument("--seed", type=_at_least(0), default=0)
    p.add_argument("--episodes", type=_at_least(1), default=7)
    p.add_argument("--threads", type=_at_least(1), default=1)
    p.add_argument("--lockstep-only", action="store_true", help="skip the K single runs")
    p.add_argument("--out", default=None, help="keep the run directories here (default: a temporary directory)")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="more overrides for both")
    p.set_defaults(func=bench_trial)
    p = sub.add_parser("fleet", help="+experiment=fleet: wall time per fleet episode and peak memory against N")
    p.add_argument("--sizes", type=_at_least(1), nargs="+", default=[2, 4, 8, 16, 32])
    p.add_argument("--strategies", nargs="+", default=["independent", "top_k", "dependent"])
    p.add_argument("--episodes", type=_at_least(1), default=1, help="learned episodes after the random one")
    p.add_argument("--threads", type=_at_least(1), default=1)
    p.add_argument("--csv", default=None, help="also write the table here (fleet_report reads it)")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="more overrides for every run")
    p.set_defaults(func=bench_fleet)
    p = sub.add_parser("floor", help="the [P, n, n] floor of a rollout step beside the whole rollout")
    p.add_argument("--n", type=_at_least(1), default=1500)
    p.add_argument("--horizon", type=_at_least(1), default=40)
    p.add_argument("--repeats", type=_at_least(1), default=5)
    p.add_argument("--threads", type=_at_least(1), default=1)
    p.set_defaults(func=bench_floor)
    p = sub.add_parser("profile", help="one learned episode of a finished run, profiled: fits, searches, the rest")
    p.add_argument("--episode", type=_at_least(1), default=6, help="k: the learned episode to run")
    p.add_argument("--count", type=_at_least(1), default=1, help="run episodes k ... k + count - 1, one process")
    p.add_argument("--seed", type=_at_least(0), default=0, help="the run's trial to take the data of")
    p.add_argument("--run-dir", default=None, help="default: results/reproduction/runs/NAME")
    p.add_argument("--cache", default=str(_REPRODUCTION / "cache"), help="the fleet agents' pre-training cache")
    p.add_argument("--threads", type=_at_least(1), default=1)
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="+experiment=NAME and more overrides")
    p.set_defaults(func=bench_profile)
    p = sub.add_parser(
        "heldout", help="warm refits against cold fits: held-out prediction of a finished run's next episode"
    )
    p.add_argument("--episodes", type=_at_least(1), nargs="+", default=[3, 6])
    p.add_argument("--seeds", type=_at_least(0), nargs="+", default=[0])
    p.add_argument("--run-dir", default=None, help="default: results/reproduction/runs/NAME")
    p.add_argument("--cache", default=str(_REPRODUCTION / "cache"), help="the fleet agents' pre-training cache")
    p.add_argument("--threads", type=_at_least(1), default=1)
    p.add_argument("--csv", default=None, help="also write the rows here")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="+experiment=NAME and more overrides")
    p.set_defaults(func=bench_heldout)
    args, extra = parser.parse_known_args(argv)
    if extra and args.cmd in ("profile", "heldout"):  # overrides after the options (argparse stops at the first)
        args.overrides += [e for e in extra if not e.startswith("-")]
        extra = [e for e in extra if e.startswith("-")]
    if extra:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.func(args)


if __name__ == "__main__":
    main()
