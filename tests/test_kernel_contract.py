"""GPyTorch's kernel contract for :class:`SphericalCoregionalizationKernel`.

The tests of ``gpytorch.test.base_kernel_test_case.BaseKernelTestCase`` (batch shapes of kernel
and data, ``diag``, ``active_dims``, indexing, pickling, dtype and device) run on integer agent
indices in every input column (the kernel reads the first active one), with random correlations,
plus a ``state_dict`` round trip.
"""

from __future__ import annotations

import unittest

import torch
from gpytorch.test.base_kernel_test_case import BaseKernelTestCase

from fleet_rl.kernels import SphericalCoregionalizationKernel

NUM_TASKS = 4


def _indices(*shape: int) -> torch.Tensor:
    return torch.randint(0, NUM_TASKS, shape).to(torch.get_default_dtype())


class TestSphericalCoregionalizationKernel(BaseKernelTestCase, unittest.TestCase):
    def setUp(self) -> None:
        torch.manual_seed(0)

    def create_kernel_no_ard(self, **kwargs):
        kernel = SphericalCoregionalizationKernel(NUM_TASKS, **kwargs)
        with torch.no_grad():  # a correlation far from the identity, the same for every kernel made
            kernel.raw_angles.normal_(generator=torch.Generator().manual_seed(1))
        return kernel

    def create_data_no_batch(self):
        return _indices(50, 10)

    def create_data_single_batch(self):
        return _indices(2, 3, 2)

    def create_data_double_batch(self):
        return _indices(3, 2, 50, 2)

    def test_state_dict_round_trip(self):
        kernel = self.create_kernel_no_ard(batch_shape=torch.Size([2]))
        other = SphericalCoregionalizationKernel(NUM_TASKS, batch_shape=torch.Size([2]))
        other.load_state_dict(kernel.state_dict())
        self.assertAllClose(other.correlation, kernel.correlation, rtol=0, atol=0)
        x = self.create_data_single_batch()
        self.assertAllClose(other(x).to_dense(), kernel(x).to_dense(), rtol=0, atol=0)

    def test_matrix_is_the_correlation_at_the_indices(self):
        kernel = self.create_kernel_no_ard()
        x = self.create_data_no_batch()
        idx = x[:, 0].long()
        self.assertAllClose(kernel(x).to_dense(), kernel.correlation[idx][:, idx], rtol=0, atol=1e-12)
