import json
import os
from pathlib import Path

import pytest
import torch

from fleet_rl.models.moments import PredictiveTerms
from fleet_rl.models.simulate import sample_icm

# pilco-matlab's outputs on fixed inputs (v0.9 under GNU Octave 7.3; tests/data/README.md)
VECTORS = Path(__file__).resolve().parent / "data" / "pilco_reference_vectors.json"


def reference_vectors(section: str) -> dict:
    """One section of the reference vectors (``tests/data/pilco_reference_vectors.json``)."""
    return json.loads(VECTORS.read_text())[section]


torch.set_default_dtype(torch.float64)
if "PYTEST_XDIST_WORKER_COUNT" in os.environ:  # the cores shared among pytest-xdist's workers
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // int(os.environ["PYTEST_XDIST_WORKER_COUNT"])))


def pytest_report_header(config) -> str:
    """Say in the header whether the tests marked ``cuda`` run here."""
    if torch.cuda.is_available():
        return f"cuda tests: run on {torch.cuda.get_device_name()}"
    return "cuda tests: deselected (torch sees no CUDA device)"


def pytest_collection_modifyitems(config, items: list[pytest.Item]) -> None:
    """Deselect the tests marked ``cuda`` where torch sees no GPU: they cannot run here, and a
    CPU-only run reports them as deselected, not as skipped."""
    if torch.cuda.is_available():
        return
    gpu = [item for item in items if item.get_closest_marker("cuda")]
    if gpu:
        config.hook.pytest_deselected(items=gpu)
        items[:] = [item for item in items if not item.get_closest_marker("cuda")]


def icm_data(rho: float, n: int = 100, outputs: int = 4, seed: int = 0):
    """Two agents observing the same inputs with correlation rho: ``[2n, 2], [2n, outputs], [2n]``."""
    return sample_icm(torch.tensor([[1.0, rho], [rho, 1.0]]), n, num_outputs=outputs, seed=seed)


def random_terms(seed: int, n: int = 40, d: int = 4, e: int = 2) -> PredictiveTerms:
    """A GP's terms over random inputs ``[n, d]`` with random targets ``[n, e]`` (default pendulum
    sizes: ``D = 4``, ``E = 2``)."""
    g = torch.Generator().manual_seed(seed)
    x = 2 * torch.randn(n, d, generator=g, dtype=torch.float64)
    ls = 1 + torch.rand(e, d, generator=g, dtype=torch.float64)
    sf2 = 0.5 + torch.rand(e, generator=g, dtype=torch.float64)
    dist = (x[None, :, None] - x[None, None]) / ls[:, None, None]  # [E, n, n, D]
    k = sf2[:, None, None] * torch.exp(-0.5 * (dist**2).sum(-1)) + 1e-2 * torch.eye(n, dtype=torch.float64)
    k_inv = torch.cholesky_inverse(torch.linalg.cholesky(k))
    y = torch.randn(e, n, 1, generator=g, dtype=torch.float64)
    ones = torch.ones(e, dtype=torch.float64)
    return PredictiveTerms(x, (k_inv @ y)[..., 0], ls, sf2, k_inv, ones, torch.full((e,), 1e-2, dtype=torch.float64))
