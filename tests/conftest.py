import json
from pathlib import Path

import torch

from fleet_rl.models.simulate import sample_icm

# pilco-matlab's outputs on fixed inputs (v0.9 under GNU Octave 7.3; tests/data/README.md)
VECTORS = Path(__file__).resolve().parent / "data" / "pilco_reference_vectors.json"


def reference_vectors(section: str) -> dict:
    """One section of the reference vectors (``tests/data/pilco_reference_vectors.json``)."""
    return json.loads(VECTORS.read_text())[section]


torch.set_default_dtype(torch.float64)


def icm_data(rho: float, n: int = 100, outputs: int = 4, seed: int = 0):
    """Two agents observing the same inputs with correlation rho: ``[2n, 2], [2n, outputs], [2n]``."""
    return sample_icm(torch.tensor([[1.0, rho], [rho, 1.0]]), n, num_outputs=outputs, seed=seed)
