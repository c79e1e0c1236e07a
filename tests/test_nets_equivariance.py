"""ERP networks respect the wrap: shifting the input in longitude by a multiple of the total stride
shifts every output by the matching amount, exactly (eval mode, float64)."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from fova_warp.nets import CostRegulariser, ErpPadding, FeatureNet, RefinementNet


def randomise_batch_norm(net: nn.Module, gen: torch.Generator) -> nn.Module:
    """Non-trivial eval-mode statistics, so BN is not the identity."""
    for m in net.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            m.running_mean.copy_(torch.randn(m.running_mean.shape, generator=gen, dtype=torch.float64) * 0.1)
            m.running_var.copy_(torch.rand(m.running_var.shape, generator=gen, dtype=torch.float64) + 0.5)
    return net


def shift_error(net: nn.Module, x: torch.Tensor, shift: int, out_shift: int, pad) -> tuple[float, float]:
    """(max |f(roll(x)) - roll(f(x))|, max |f(x)|)."""
    with torch.no_grad():
        y = net(x, pad)
        y_shifted = net(torch.roll(x, shift, dims=-1), pad)
    return float((y_shifted - torch.roll(y, out_shift, dims=-1)).abs().max()), float(y.abs().max())


CASES = {
    # name: (factory, input shape, total stride in longitude, output/input resolution)
    "features": (lambda: FeatureNet(), (1, 3, 32, 64), 16, 4),
    "regulariser": (lambda: CostRegulariser(8, 8), (1, 8, 8, 8, 16), 8, 1),
    "refinement": (lambda: RefinementNet(4), (1, 4, 32, 64), 32, 1),
}


def case_inputs(name: str):
    """A case's network (float64, eval, random BatchNorm statistics) and input, seeded, with its
    stride and downsampling."""
    factory, shape, stride, down = CASES[name]
    gen = torch.Generator().manual_seed(3)
    net = randomise_batch_norm(factory().double().eval(), gen)
    return net, torch.randn(shape, generator=gen, dtype=torch.float64), stride, down


@pytest.mark.parametrize("name", sorted(CASES))
def test_erp_network_is_exactly_equivariant_to_longitude_shifts_by_its_stride(name):
    net, x, stride, down = case_inputs(name)
    for k in (1, x.shape[-1] // stride - 1):
        err, scale = shift_error(net, x, k * stride, k * stride // down, ErpPadding())
        assert scale > 1e-3
        assert err <= 1e-9 * max(1.0, scale), f"{name}: shift {k * stride} breaks equivariance by {err}"


@pytest.mark.parametrize("name", sorted(CASES))
def test_zero_padded_network_is_not_equivariant(name):
    """The control: the same net with plain zero padding feels the seam."""
    net, x, stride, down = case_inputs(name)
    err, scale = shift_error(net, x, stride, stride // down, None)
    assert err > 1e-4 * scale
