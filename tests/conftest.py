import json
import os
from pathlib import Path

import pytest
import torch

from fleet_rl.models.simulate import sample_icm

# pilco-matlab's outputs on fixed inputs: ../shared/vectors beside the checkout (FLEET_RL_VECTORS overrides)
VECTORS = Path(
    os.environ.get(
        "FLEET_RL_VECTORS",
        Path(__file__).resolve().parents[2] / "shared" / "vectors" / "pilco_reference_vectors.json",
    )
)


def reference_vectors(section: str) -> dict:
    """One section of the reference vectors; skipped where they are missing, a failure under CI."""
    if not VECTORS.exists():
        message = f"reference vectors not found at {VECTORS} (set FLEET_RL_VECTORS)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    return json.loads(VECTORS.read_text())[section]


torch.set_default_dtype(torch.float64)


def icm_data(rho: float, n: int = 100, outputs: int = 4, seed: int = 0):
    """Two agents observing the same inputs with correlation rho: ``[2n, 2], [2n, outputs], [2n]``."""
    return sample_icm(torch.tensor([[1.0, rho], [rho, 1.0]]), n, num_outputs=outputs, seed=seed)
