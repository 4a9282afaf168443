"""2D sine position encoding (DETR style, normalised coordinates) for channel-last maps."""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Optional

import torch
from torch import Tensor

__all__ = ['sine_position_encoding_2d']


@lru_cache(maxsize=16)
def _cached(
    height: int, width: int, dims: int, temperature: float, device: str, dtype: torch.dtype
) -> Tensor:
    dev = torch.device(device)
    half = dims // 2
    n_freq = half // 2
    # Pixel centres normalised to (0, 2 pi): the encoding does not depend on the map size.
    y = (torch.arange(height, device=dev, dtype=torch.float64) + 0.5) / height * 2 * math.pi
    x = (torch.arange(width, device=dev, dtype=torch.float64) + 0.5) / width * 2 * math.pi
    freq = temperature ** (
        -torch.arange(n_freq, device=dev, dtype=torch.float64) / max(n_freq, 1)
    )  # (F,)
    ey = torch.cat([torch.sin(y[:, None] * freq), torch.cos(y[:, None] * freq)], dim=1)  # (H, 2F)
    ex = torch.cat([torch.sin(x[:, None] * freq), torch.cos(x[:, None] * freq)], dim=1)  # (W, 2F)
    pos = torch.zeros(height, width, dims, device=dev, dtype=torch.float64)
    pos[..., : 2 * n_freq] = ey[:, None, :]
    pos[..., half : half + 2 * n_freq] = ex[None, :, :]
    return pos.to(dtype)


def sine_position_encoding_2d(
    height: int,
    width: int,
    dims: int,
    temperature: float = 10000.0,
    device: Optional[torch.device] = None,
    dtype: torch.dtype = torch.float32,
) -> Tensor:
    """Fixed sine/cosine encoding of each pixel's (row, column).

    The first ``dims // 2`` channels encode the row, the rest the column; each half holds
    ``sin`` and ``cos`` at ``dims // 4`` geometric frequencies ``temperature ** (-i / F)`` of the
    normalised coordinate ``2 pi (idx + 0.5) / size`` (channels left over when ``dims`` is not a
    multiple of 4 are 0). Cached per arguments.

    Args:
        height, width: map size (H, W).
        dims: channels D (>= 4).
        temperature: frequency base.
        device, dtype: of the result.

    Returns:
        ``(H, W, D)``.
    """
    if dims < 4:
        raise ValueError(f'sine position encoding needs dims >= 4, got {dims}')
    dev = torch.device('cpu') if device is None else torch.device(device)
    return _cached(int(height), int(width), int(dims), float(temperature), str(dev), dtype)
