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
