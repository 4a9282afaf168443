"""Depth-aware convolution (M3D-RPN): one kernel per horizontal band of rows, beside a global one.

In a driving scene the image row says much about depth, so M3D-RPN cuts the feature map into
``num_bands`` horizontal bands and gives each band its own kernel (``BandedConv2d``); a
``DepthAwareConv2d`` runs that banded convolution beside an ordinary (global) convolution and
blends the two outputs with a learned weight per output group, ``sigmoid(a) global +
(1 - sigmoid(a)) banded`` (``a`` starts at 1e-4, i.e. an even blend, as in M3D-RPN).

Band ``k`` of a map of height ``H`` covers the rows ``[floor(k H / n), floor((k + 1) H / n))``
(the bands differ by at most one row when ``n`` does not divide ``H``). A band's kernel sees the
rows of its neighbours within the kernel's reach (zero padding only at the map's border), so the
banded convolution equals a plain convolution wherever all kernels are the same. All bands run
as one grouped convolution over row windows gathered from the map.
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ['BandedConv2d', 'DepthAwareConv2d', 'band_bounds']


def band_bounds(height: int, num_bands: int) -> list[tuple[int, int]]:
    """Row ranges ``[start, end)`` of the bands of a map of ``height`` rows.

    Raises:
        ValueError: when there are fewer rows than bands.
    """
    if num_bands < 1 or height < num_bands:
        raise ValueError(
            f'depth-aware convolution: a feature map of {height} rows cannot be cut into '
            f'{num_bands} bands (need 1 <= num_bands <= rows)'
        )
    return [(k * height // num_bands, (k + 1) * height // num_bands) for k in range(num_bands)]


class BandedConv2d(nn.Module):
    """A convolution with its own kernel for each horizontal band of rows (stride 1, same size).

    Args:
        in_channels, out_channels: channels.
        kernel_size: odd kernel size (padding ``kernel_size // 2``).
        num_bands: number of bands (32 in M3D-RPN).
        bias: whether each band's kernel has a bias.

    Shapes: input ``(B, in_channels, H, W)`` with ``H >= num_bands``; output
    ``(B, out_channels, H, W)``. ``weight`` is ``(num_bands * out_channels, in_channels, k, k)``,
    band ``b``'s kernel being rows ``[b * out_channels, (b + 1) * out_channels)``.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 3,
        num_bands: int = 32,
        bias: bool = True,
    ) -> None:
        super().__init__()
        if kernel_size % 2 != 1:
            raise ValueError(f'BandedConv2d: kernel_size must be odd, got {kernel_size}')
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size = kernel_size
        self.num_bands = num_bands
        self.conv = nn.Conv2d(
            in_channels * num_bands,
            out_channels * num_bands,
            kernel_size,
            groups=num_bands,
            bias=bias,
        )

    @property
    def weight(self) -> Tensor:
        """``(num_bands * out_channels, in_channels, k, k)``."""
        return self.conv.weight

    @property
    def bias(self) -> Tensor | None:
        """``(num_bands * out_channels,)`` or None."""
        return self.conv.bias

    @torch.no_grad()
    def copy_from(self, conv: nn.Conv2d) -> None:
        """Give every band the kernel (and bias) of ``conv``, a plain convolution of the same
        shape (M3D-RPN's start of the depth-aware stage from the warm-up model); the banded
        convolution then equals ``conv`` (padding ``kernel_size // 2``).

        Raises:
            ValueError: ``conv``'s weight is not ``(out_channels, in_channels, k, k)``, or one
                of the two has a bias and the other not.
        """
        want = (self.out_channels, self.in_channels, self.kernel_size, self.kernel_size)
        if tuple(conv.weight.shape) != want or (conv.bias is None) != (self.bias is None):
            raise ValueError(
                f'BandedConv2d.copy_from: need a convolution of weight shape {want} and '
                f'bias={self.bias is not None}, got {tuple(conv.weight.shape)} and '
                f'bias={conv.bias is not None}'
            )
        self.conv.weight.copy_(conv.weight.repeat(self.num_bands, 1, 1, 1))
        if self.bias is not None:
            self.conv.bias.copy_(conv.bias.repeat(self.num_bands))

    def forward(self, x: Tensor) -> Tensor:
        """Apply band ``k``'s kernel to the rows of band ``k``."""
        B, C, H, W = x.shape
        n, p = self.num_bands, self.kernel_size // 2
        bounds = band_bounds(H, n)
        rows = max(end - start for start, end in bounds)
        starts = torch.tensor([start for start, _ in bounds], device=x.device)
        # rows of band k with a halo of p rows, in the zero-padded map (padded row = row + p)
        window = starts[:, None] + torch.arange(rows + 2 * p, device=x.device)[None]
        window = window.clamp(max=H + 2 * p - 1)  # rows past a short band are never read back
        padded = F.pad(x, (p, p, p, p))
        bands = padded[:, :, window.reshape(-1)]  # (B, C, n * (rows + 2p), W + 2p)
        bands = bands.view(B, C, n, rows + 2 * p, W + 2 * p).transpose(1, 2)
        out = self.conv(bands.reshape(B, n * C, rows + 2 * p, W + 2 * p))  # (B, n*O, rows, W)
        out = out.view(B, n, self.out_channels, rows, W).transpose(1, 2)
        out = out.reshape(B, self.out_channels, n * rows, W)
        # output row r comes from band b(r) at local row r - start(b)
        band_of_row = torch.cat(
            [
                torch.full((end - start,), k, device=x.device)
                for k, (start, end) in enumerate(bounds)
            ]
        )
        local = torch.arange(H, device=x.device) - starts[band_of_row]
        return out[:, :, band_of_row * rows + local]


class DepthAwareConv2d(nn.Module):
    """A global convolution and a :class:`BandedConv2d` blended by learned weights.

    Args:
        in_channels, out_channels: channels.
        kernel_size: odd kernel size (padding ``kernel_size // 2``).
        num_bands: bands of the banded convolution.
        blend_groups: sizes of consecutive output-channel groups that each get one blend
            weight (they must add up to ``out_channels``); default one group.
        blend_init: initial logit of every blend weight (M3D-RPN: 1e-4).

    ``forward(x, x_banded=None)``: ``(B, in, H, W)`` -> ``(B, out, H, W)``; the banded branch
    reads ``x_banded`` when given (M3D-RPN's separate local tower), else ``x``.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int = 1,
        num_bands: int = 32,
        blend_groups: Sequence[int] | None = None,
        blend_init: float = 1e-4,
    ) -> None:
        super().__init__()
        groups = [out_channels] if blend_groups is None else [int(g) for g in blend_groups]
        if sum(groups) != out_channels or min(groups) < 1:
            raise ValueError(
                f'DepthAwareConv2d: blend_groups {groups} must be positive and add up to '
                f'out_channels={out_channels}'
            )
        self.global_conv = nn.Conv2d(
            in_channels, out_channels, kernel_size, padding=kernel_size // 2
        )
        self.banded_conv = BandedConv2d(in_channels, out_channels, kernel_size, num_bands)
        self.blend_init = float(blend_init)
        self.blend_logits = nn.Parameter(torch.full((len(groups),), self.blend_init))
        self.register_buffer(
            'group_index',
            torch.repeat_interleave(torch.arange(len(groups)), torch.tensor(groups)),
            persistent=False,
        )

    @torch.no_grad()
    def banded_from_global(self) -> None:
        """Every band's kernel set to the global convolution's, every blend logit back to
        ``blend_init`` (M3D-RPN's start of the depth-aware stage from the warm-up model)."""
        self.banded_conv.copy_from(self.global_conv)
        self.blend_logits.fill_(self.blend_init)

    def blend_weights(self) -> Tensor:
        """``(out_channels,)``: the weight of the global branch for every output channel."""
        return torch.sigmoid(self.blend_logits)[self.group_index]

    def forward(self, x: Tensor, x_banded: Tensor | None = None) -> Tensor:
        """Blend of the global and the banded convolution."""
        wg = self.blend_weights().to(x.dtype)[None, :, None, None]
        banded = self.banded_conv(x if x_banded is None else x_banded)
        return wg * self.global_conv(x) + (1 - wg) * banded
