"""Smoke tests of ``scripts/bench.py``: each public-API benchmark runs at a tiny size and prints its
figures, and bad arguments get one line. They check that the benchmarks run, not their numbers."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "scripts" / "bench.py"
NUMBER = r"[0-9]+\.[0-9]+"


def _bench(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(BENCH), *args], capture_output=True, text=True, check=check, timeout=600)


def test_bench_public_times_the_kept_and_the_rebuilt_terms():
    out = _bench("public", "--n", "20", "--repeats", "1", "--threads", "1").stdout
    assert re.search(
        rf"n=20: predict_moments under no_grad {NUMBER} ms per call \(terms rebuilt every call: {NUMBER} ms", out
    )


def test_bench_batch_times_each_q_block_bound():
    out = _bench(
        "batch", "--n", "12", "--batch", "2", "--horizon", "2", "--repeats", "1", "--q-chunk", "200000", "144"
    ).stdout
    assert re.search(rf"n=  12: B=1 +{NUMBER} ms per rollout; B=2 +{NUMBER} ms per element", out)
    assert re.search(rf"2 problems with Q blocks of <= 144 elements: +{NUMBER} ms per problem", out)
    assert "peak resident memory of the process" in out


def test_bench_batch_runs_with_the_default_q_block_bound():
    out = _bench("batch", "--n", "12", "--batch", "2", "--horizon", "2", "--repeats", "1").stdout
    assert re.search(rf"n=  12: B=1 +{NUMBER} ms per rollout; B=2 .* 2 problems +{NUMBER} ms per problem", out)
    assert "Q blocks" not in out


def test_bench_moments_times_the_public_call_and_the_rollout():
    out = _bench(
        "moments",
        "--n",
        "30",
        "--horizon",
        "2",
        "--repeats",
        "1",
        "--threads",
        "1",
        "--allocator",
        "keep",
        "--no-compiled",
        "--torchrl-max-n",
        "0",
    ).stdout
    assert re.search(
        rf"n=   30 exact  \(full, keep allocator\): moment matching forward +{NUMBER} ms/step; "
        rf"rollout forward\+backward +{NUMBER} ms/step \(2 steps\)",
        out,
    )
    assert "n=   30: TorchRL skipped" in out


def test_bench_fit_times_the_dependent_gp_fit():
    out = _bench("fit", "--n", "40", "--iterations", "2", "--repeats", "1", "--threads", "1").stdout
    assert re.search(NUMBER, out)


@pytest.mark.parametrize("device", ["cpu", "tpu"])
def test_bench_device_refuses_what_is_not_a_cuda_device_in_one_line(device):
    run = _bench("device", "--device", device, check=False)
    assert run.returncode != 0
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bench.py device: "), run.stderr


@pytest.mark.parametrize("args", [["fit", "--threads", "0"], ["fleet", "--sizes", "0"], ["batch", "--n", "abc"]])
def test_bench_refuses_a_count_below_its_minimum(args):
    run = _bench(*args, check=False)
    assert run.returncode == 2 and "error: argument" in run.stderr.strip().splitlines()[-1], run.stderr


PROFILE = ["+experiment=dependent_gp", "optim.iterations=1", "optim.restarts=0", "model.fit_iterations=3"]


def test_bench_profile_tables_every_fit_and_search_of_a_committed_episode():
    warm = _bench("profile", *PROFILE, "model.refit_iterations=2", "--episode", "2", "--count", "2").stdout
    assert re.findall(r"learned episode ([0-9]) on the data of episodes 0-", warm) == ["2", "3"]
    # episode 2 of the committed dependent_gp run: 2 agents x 2 episodes x 40 steps
    assert re.search(r"\| 0,1:dependent \| plan \| 160 \| warm \| [0-2] \| [0-9]+ \| [0-9.]+ \|", warm)
    assert re.search(r"\| 0,1:dependent \| plan \| 240 \| warm \|", warm)  # episode 3 continues from 2
    assert re.search(r"\| agent 0 \| 1 \| 0 \| 1 \| [0-9]+ \| [0-9]+ \| [0-9.]+ \|", warm)
    assert re.search(rf"episode: fits {NUMBER} s, policy searches {NUMBER} s, the rest {NUMBER} s", warm)
    cold = _bench("profile", *PROFILE, "model.refit_iterations=null", "--episode", "2").stdout
    assert re.search(r"\| 0,1:dependent \| plan \| 160 \| data \| [0-3] \|", cold)
    assert "(no warm starts)" in cold


def test_bench_profile_refuses_an_episode_the_run_does_not_have():
    bad = _bench("profile", *PROFILE, "--episode", "9", check=False)
    assert bad.returncode != 0
    assert bad.stderr.strip().splitlines()[-1] == (
        f"--episode must be in [1, 7] for {BENCH.parents[1] / 'results/reproduction/runs/dependent_gp'}, got 9"
    )


def test_bench_heldout_compares_warm_refits_with_cold_fits():
    out = _bench("heldout", *PROFILE, "model.refit_iterations=2", "--episodes", "2").stdout
    assert re.search(rf"seed 0 episode 2 warm: held-out -?{NUMBER} nats per transition, [0-9]+ iterations", out)
    assert re.search(rf"seed 0 episode 2 cold: held-out -?{NUMBER} nats per transition", out)
    assert re.search(rf"mean warm - cold: [+-]{NUMBER} nats per transition", out)


def test_bench_floor_sets_the_rollout_beside_its_floor():
    out = _bench("floor", "--n", "40", "--horizon", "2", "--repeats", "1").stdout
    assert re.search(rf"exp of \[10, 40, 40\] {NUMBER} ms, .* floor {NUMBER} ms", out)
    assert re.search(rf"forward and backward: {NUMBER} ms per step \({NUMBER}x the floor\)", out)
