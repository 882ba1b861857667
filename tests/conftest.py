import torch

from fleet_rl.models.simulate import sample_icm

torch.set_default_dtype(torch.float64)


def icm_data(rho: float, n: int = 100, outputs: int = 4, seed: int = 0):
    """Two agents observing the same inputs with correlation rho: ``[2n, 2], [2n, outputs], [2n]``."""
    return sample_icm(torch.tensor([[1.0, rho], [rho, 1.0]]), n, num_outputs=outputs, seed=seed)
