"""Depth-aware convolution: band locality, and equality with per-band plain convolutions."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from mogde_plugin.models.cores.m3drpn.depth_aware_conv import (
    BandedConv2d,
    DepthAwareConv2d,
    band_bounds,
)


def _brute_force(x: torch.Tensor, conv: BandedConv2d) -> torch.Tensor:
    """Each band's rows from a plain convolution of the whole map with that band's kernel."""
    out = []
    O, p = conv.out_channels, conv.kernel_size // 2
    for k, (start, end) in enumerate(band_bounds(x.shape[2], conv.num_bands)):
        w = conv.weight[k * O : (k + 1) * O]
        b = conv.bias[k * O : (k + 1) * O]
        out.append(F.conv2d(x, w, b, padding=p)[:, :, start:end])
    return torch.cat(out, 2)


@pytest.mark.parametrize('height,bands,kernel', [(12, 4, 3), (13, 4, 3), (7, 7, 3), (11, 2, 5)])
def test_banded_conv_equals_per_band_convolutions(height: int, bands: int, kernel: int) -> None:
    torch.manual_seed(0)
    conv = BandedConv2d(5, 6, kernel, bands).double()
    x = torch.randn(2, 5, height, 9, dtype=torch.float64)
    assert torch.allclose(conv(x), _brute_force(x, conv), atol=1e-12)


@pytest.mark.parametrize('band', [0, 2, 3])
def test_changing_one_band_kernel_changes_only_that_band(band: int) -> None:
    torch.manual_seed(1)
    conv = DepthAwareConv2d(4, 3, kernel_size=3, num_bands=4).double()
    x = torch.randn(1, 4, 13, 10, dtype=torch.float64)  # bands of 3, 3, 3, 4 rows
    before = conv(x)
    with torch.no_grad():
        conv.banded_conv.weight[band * 3 : (band + 1) * 3] += 1.0
    changed = (conv(x) - before).abs().amax(dim=(0, 1, 3)) > 1e-9
    start, end = band_bounds(13, 4)[band]
    expected = torch.zeros(13, dtype=torch.bool)
    expected[start:end] = True
    assert changed.tolist() == expected.tolist()


def test_blend_is_the_learned_sigmoid_weight_per_group() -> None:
    torch.manual_seed(2)
    conv = DepthAwareConv2d(3, 5, kernel_size=1, num_bands=2, blend_groups=[2, 3]).double()
    with torch.no_grad():
        conv.blend_logits.copy_(torch.tensor([0.3, -1.2]))
    x, xl = torch.randn(2, 1, 3, 6, 7, dtype=torch.float64)
    g = F.conv2d(x, conv.global_conv.weight, conv.global_conv.bias)
    b = _brute_force(xl, conv.banded_conv)
    w = torch.sigmoid(torch.tensor([0.3, 0.3, -1.2, -1.2, -1.2], dtype=torch.float64))
    ref = w[None, :, None, None] * g + (1 - w[None, :, None, None]) * b
    assert torch.allclose(conv(x, xl), ref, atol=1e-12)
    # the initial blend is even (M3D-RPN's logit 1e-4)
    assert torch.allclose(DepthAwareConv2d(3, 5).blend_weights(), torch.full((5,), 0.5), atol=1e-4)


def test_too_few_rows_or_bad_groups_raise() -> None:
    with pytest.raises(ValueError, match='cannot be cut into 8 bands'):
        BandedConv2d(2, 2, 3, 8)(torch.randn(1, 2, 5, 5))
    with pytest.raises(ValueError, match='add up to'):
        DepthAwareConv2d(2, 4, blend_groups=[1, 2])
