"""Modulated deformable convolution (DCNv2) in plain PyTorch, exportable to standard ONNX.

:func:`modulated_deform_conv2d` computes what mmcv's ``modulated_deform_conv2d`` computes:
for output cell ``(y, x)`` and kernel point ``k = i kw + j`` the input is read at
``(y s_h - p_h + i d_h + dy_k, x s_w - p_w + j d_w + dx_k)`` by bilinear interpolation (a
corner outside the map reads zero), multiplied by the mask ``m_k`` and summed with the kernel
weight. Offsets are laid out as mmcv's: channel ``2 (g K + k)`` is ``dy`` and ``2 (g K + k) + 1``
is ``dx`` of kernel point ``k`` of deformable group ``g``; mask channel ``g K + k``. The four
corners are read with index gathers (``Floor``, ``Gather``, ``MatMul`` in ONNX, any opset), so
the exported graph needs no custom operator; autograd gives the gradients of the input, the
offsets, the mask, the weight and the bias.

:class:`MoGDEDCNv2` is mmcv's ``ModulatedDeformConv2dPack`` (config type ``'DCNv2'``, what
mmdet3d's ``DLANeck`` builds with ``use_dcn=True``) with that forward: the same parameters
(``weight``, ``bias``, ``conv_offset.weight``, ``conv_offset.bias``), the same
initialisation and checkpoint loading, registered in mmcv's conv-layer registry as
``'MoGDEDCNv2'`` (``conv_cfg=dict(type='MoGDEDCNv2')`` of a ``ConvModule``).
:func:`use_pure_dcn` puts it in place of every mmcv DCNv2 of a built model, parameters shared,
so a model trained with mmcv's kernel runs (and exports) through this one.
"""

from __future__ import annotations

import torch
from mmcv.ops import ModulatedDeformConv2dPack
from mmengine.registry import MODELS
from torch import Tensor, nn
from torch.nn.modules.utils import _pair

__all__ = ['MoGDEDCNv2', 'bilinear_gather', 'modulated_deform_conv2d', 'use_pure_dcn']

IntPair = int | tuple[int, int]


def bilinear_gather(x: Tensor, py: Tensor, px: Tensor) -> Tensor:
    """Bilinear samples of ``x`` at pixel coordinates, zero for corners outside the map.

    Pixel ``(r, c)`` of the map is at ``(py, px) = (r, c)``; a point reads its four
    neighbours ``(floor(py) + a, floor(px) + b)``, ``a, b`` in ``{0, 1}``, with the weights
    ``(1 - |py - r|) (1 - |px - c|)``.

    Args:
        x: ``(N, C, H, W)`` maps.
        py, px: ``(N, P)`` row and column of each sample point in map ``n``.

    Returns:
        ``(N, P, C)`` the sampled values.
    """
    N, C, H, W = x.shape
    P = py.shape[1]
    flat = x.permute(0, 2, 3, 1).reshape(N * H * W, C)
    y0, x0 = torch.floor(py), torch.floor(px)
    ly, lx = (py - y0)[:, None], (px - x0)[:, None]  # (N, 1, P)
    # the corners (0, 0), (0, 1), (1, 0), (1, 1) below and right of each point: (N, 4, P)
    dy = torch.tensor([0, 0, 1, 1], device=x.device)[None, :, None]
    dx = torch.tensor([0, 1, 0, 1], device=x.device)[None, :, None]
    yy, xx = y0.long()[:, None] + dy, x0.long()[:, None] + dx
    weight = torch.where(dy == 1, ly, 1 - ly) * torch.where(dx == 1, lx, 1 - lx)
    inside = (yy >= 0) & (yy < H) & (xx >= 0) & (xx < W)
    first = (torch.arange(N, device=x.device) * (H * W))[:, None, None]
    index = first + yy.clamp(0, H - 1) * W + xx.clamp(0, W - 1)
    values = flat[index.reshape(-1)].view(N, 4, P, C)
    return (values * (weight * inside.to(x.dtype))[..., None]).sum(1)


def modulated_deform_conv2d(
    x: Tensor,
    offset: Tensor,
    mask: Tensor,
    weight: Tensor,
    bias: Tensor | None = None,
    stride: IntPair = 1,
    padding: IntPair = 0,
    dilation: IntPair = 1,
    groups: int = 1,
    deform_groups: int = 1,
) -> Tensor:
    """Modulated deformable convolution (see the module docstring for the layout).

    Args:
        x: ``(B, C, H, W)`` input.
        offset: ``(B, 2 G K, Ho, Wo)`` offsets ``(dy, dx)`` in input pixels, ``G`` =
            ``deform_groups``, ``K = kh kw``.
        mask: ``(B, G K, Ho, Wo)`` modulation of each kernel point (mmcv: after a sigmoid).
        weight: ``(O, C / groups, kh, kw)``.
        bias: ``(O,)`` or None.
        stride, padding, dilation: as ``nn.Conv2d``'s.
        groups: convolution groups (``C`` and ``O`` divisible by it).
        deform_groups: groups of input channels that share one set of offsets and masks.

    Returns:
        ``(B, O, Ho, Wo)``, ``Ho = (H + 2 p_h - d_h (kh - 1) - 1) // s_h + 1`` (same for W).
    """
    B, C, H, W = x.shape
    O, c_per_group, kh, kw = weight.shape
    (sh, sw), (ph, pw), (dh, dw) = _pair(stride), _pair(padding), _pair(dilation)
    Ho = (H + 2 * ph - dh * (kh - 1) - 1) // sh + 1
    Wo = (W + 2 * pw - dw * (kw - 1) - 1) // sw + 1
    K, G, L = kh * kw, deform_groups, Ho * Wo
    if C % G or C != c_per_group * groups or O % groups:
        raise ValueError(
            f'modulated_deform_conv2d: {C} input channels, weight {tuple(weight.shape)}, '
            f'groups={groups}, deform_groups={G} do not fit'
        )
    if offset.shape != (B, 2 * G * K, Ho, Wo) or mask.shape != (B, G * K, Ho, Wo):
        raise ValueError(
            f'modulated_deform_conv2d: offset {tuple(offset.shape)} and mask '
            f'{tuple(mask.shape)} must be ({B}, {2 * G * K}, {Ho}, {Wo}) and '
            f'({B}, {G * K}, {Ho}, {Wo})'
        )
    dev, dt = x.device, x.dtype
    # regular grid positions of every kernel point: (K, Ho, Wo)
    ky = (torch.arange(kh, device=dev, dtype=dt) * dh).repeat_interleave(kw)
    kx = (torch.arange(kw, device=dev, dtype=dt) * dw).repeat(kh)
    oy = torch.arange(Ho, device=dev, dtype=dt) * sh - ph
    ox = torch.arange(Wo, device=dev, dtype=dt) * sw - pw
    base_y = ky[:, None, None] + oy[None, :, None]  # (K, Ho, 1)
    base_x = kx[:, None, None] + ox[None, None, :]  # (K, 1, Wo)
    off = offset.reshape(B, G, K, 2, Ho, Wo)
    py = (base_y + off[:, :, :, 0]).reshape(B * G, K * L)
    px = (base_x + off[:, :, :, 1]).reshape(B * G, K * L)
    samples = bilinear_gather(x.reshape(B * G, C // G, H, W), py, px)  # (B G, K L, C / G)
    samples = samples.view(B, G, K, L, C // G) * mask.reshape(B, G, K, L, 1)
    # columns (B, groups, C / groups * K, L), channel-major as the weight's (c, i, j)
    cols = samples.permute(0, 1, 4, 2, 3).reshape(B, groups, c_per_group * K, L)
    out = weight.reshape(groups, O // groups, c_per_group * K) @ cols  # (B, groups, O / g, L)
    out = out.reshape(B, O, Ho, Wo)
    return out if bias is None else out + bias[None, :, None, None]


@MODELS.register_module('MoGDEDCNv2')
class MoGDEDCNv2(ModulatedDeformConv2dPack):
    """mmcv's ``ModulatedDeformConv2dPack`` computed by :func:`modulated_deform_conv2d`.

    Arguments, parameters, initialisation and checkpoint loading are mmcv's: ``conv_offset``
    (a ``Conv2d`` with the layer's kernel, stride, padding and dilation) gives ``3 G K``
    channels, the first two thirds the offsets and the last third the mask logits.

    Shapes: ``(B, in_channels, H, W)`` -> ``(B, out_channels, Ho, Wo)``.
    """

    def forward(self, x: Tensor) -> Tensor:  # type: ignore[override]
        """The convolution at the offsets and masks that ``conv_offset`` predicts from ``x``."""
        o1, o2, mask = torch.chunk(self.conv_offset(x), 3, dim=1)
        return modulated_deform_conv2d(
            x,
            torch.cat((o1, o2), dim=1),
            torch.sigmoid(mask),
            self.weight,
            self.bias,
            self.stride,
            self.padding,
            self.dilation,
            self.groups,
            self.deform_groups,
        )


def use_pure_dcn(model: nn.Module) -> int:
    """Put a :class:`MoGDEDCNv2` in place of every mmcv DCNv2 of ``model``, in place.

    Every module of exactly the class ``ModulatedDeformConv2dPack`` is replaced by a
    :class:`MoGDEDCNv2` with the same hyper-parameters, holding the same parameter objects
    (and the same train / eval mode).

    Args:
        model: a built model.

    Returns:
        the number of layers replaced.
    """
    found = [
        (parent, name, child)
        for parent in model.modules()
        for name, child in parent.named_children()
        if type(child) is ModulatedDeformConv2dPack
    ]
    for parent, name, old in found:
        new = MoGDEDCNv2(
            old.in_channels,
            old.out_channels,
            old.kernel_size,
            stride=old.stride,
            padding=old.padding,
            dilation=old.dilation,
            groups=old.groups,
            deform_groups=old.deform_groups,
            bias=old.bias is not None,
        ).to(old.weight.device)
        new.weight, new.bias, new.conv_offset = old.weight, old.bias, old.conv_offset
        new.train(old.training)
        setattr(parent, name, new)
    return len(found)
