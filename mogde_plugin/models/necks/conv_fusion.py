"""Convolutional ground depth fusion: the paper's "Conv. Fusion" ablation (Table 2, row e).

The ground depth map is embedded by a few 3x3 convolutions, concatenated with the image
features, and a 3x3 conv + 1x1 conv maps the concatenation back to C channels, added to the
image features as a residual. The final 1x1 conv is zero-initialised (``zero_init_output``),
so the module starts as the exact identity on ``feats``.
"""

from __future__ import annotations

from typing import Optional

import torch
from mmcv.cnn import ConvModule
from mmdet3d.registry import MODELS
from torch import Tensor, nn

from ..layers.residual_fusion import ZeroInitResidualFusion

__all__ = ['MoGDEConvFusion']


@MODELS.register_module()
class MoGDEConvFusion(ZeroInitResidualFusion):
    """Fuse the ground depth map into image features with plain convolutions.

    Args:
        in_channels: channels C of ``feats`` (and of the output).
        embed_channels: channels of the ground depth embedding.
        num_embed_convs: 3x3 convs (each followed by the activation) embedding the depth map.
        fuse_channels: hidden channels of the fusion conv (default ``in_channels``).
        ground_depth_scale: the ground depth map is multiplied by this first, to bring it to
            O(1): the GDE's map is ``B / z`` (B = 0.54 m) at any input resolution, so 10 gives
            ``5.4 m / z`` (as ``MoGDEGroundAwareFusion``).
        norm_cfg: norm after each hidden conv (mmcv config, e.g. ``dict(type='GN',
            num_groups=8)``); ``None`` for none. Per-sample norms only keep samples independent.
        act_cfg: activation config.
        zero_init_output: zero-initialise the last 1x1 conv (module starts as identity).
        init_cfg: mmengine init config.
    """

    def __init__(
        self,
        in_channels: int = 64,
        embed_channels: int = 16,
        num_embed_convs: int = 2,
        fuse_channels: Optional[int] = None,
        ground_depth_scale: float = 10.0,
        norm_cfg: Optional[dict] = None,
        act_cfg: Optional[dict] = None,
        zero_init_output: bool = True,
        init_cfg: Optional[dict] = None,
    ) -> None:
        super().__init__(init_cfg=init_cfg)
        if num_embed_convs < 1:
            raise ValueError(f'num_embed_convs must be >= 1, got {num_embed_convs}')
        act_cfg = dict(type='ReLU') if act_cfg is None else act_cfg
        fuse_channels = in_channels if fuse_channels is None else fuse_channels
        self.in_channels = in_channels
        self.ground_depth_scale = ground_depth_scale
        self.zero_init_output = zero_init_output
        self.depth_embed = nn.Sequential(
            *(
                ConvModule(
                    1 if i == 0 else embed_channels,
                    embed_channels,
                    3,
                    padding=1,
                    norm_cfg=norm_cfg,
                    act_cfg=act_cfg,
                )
                for i in range(num_embed_convs)
            )
        )
        self.fuse = ConvModule(
            in_channels + embed_channels,
            fuse_channels,
            3,
            padding=1,
            norm_cfg=norm_cfg,
            act_cfg=act_cfg,
        )
        self.out_proj = nn.Conv2d(fuse_channels, in_channels, 1)
        self._init_output()

    def forward(self, feats: Tensor, ground_depth: Tensor) -> Tensor:
        """Args:
            feats: ``(B, C, H, W)`` image features.
            ground_depth: ``(B, 1, H, W)`` ground depth map (the GDE's ``B / z``), same grid.

        Returns:
            ``(B, C, H, W)``: ``feats + out_proj(fuse([feats, embed(ground_depth)]))``.
        """
        self.check_inputs(feats, ground_depth)
        emb = self.depth_embed(ground_depth.to(feats.dtype) * self.ground_depth_scale)
        return feats + self.out_proj(self.fuse(torch.cat([feats, emb], dim=1)))
