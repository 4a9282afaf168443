"""Ground depth fusion (GDF): the paper's ground-aware transformer, as an mmdet3d neck.

Inputs: image features ``feats (B, C, H, W)`` and the ground depth map ``ground_depth
(B, 1, H, W)`` from the GDE on the same grid (the virtual-stereo disparity over f_y, ``B / z``:
the same values at every input resolution). Output ``(B, C, H, W)``.

Structure (paper Sec. "Ground Depth Fusion"; its architecture figure is not in the text we have):

- optional coarse attention grid: with ``attn_stride = s > 1`` the features enter through an
  ``s x s`` stride-``s`` patch projection and the ground depth is ``s x s`` average-pooled; the
  output is projected back to C channels on that grid and upsampled bilinearly to ``H x W``;
- encoder (``num_encoder_layers``): windowed self-attention over the image tokens with a 2D sine
  position encoding added to queries and keys (mask ``M``: each pixel sees only the
  ``window_size ** 2`` pixels around itself), residual + LayerNorm, then the tokens are reshaped
  to 2D and pass a convolutional FFN (``ffn_kernel_size`` conv -> ReLU -> 1x1 conv), residual +
  LayerNorm. Output ``H_e``;
- decoder (``num_decoder_layers``): queries are the ground depth map embedded per pixel
  (``N x 1 -> embed_dims``, a two-layer MLP) plus the position encoding -- not learned object
  queries. Each layer: windowed self-attention (optional, ``decoder_self_attn``), windowed
  cross-attention with Q from the decoder, K from the encoder and V = the concatenation
  ``[H_e, decoder]`` (``2 * embed_dims`` channels) projected back to ``embed_dims``, then the
  convolutional FFN; residual + LayerNorm after each (post-norm, as in DETR). Output ``H_d``;
- output: ``feats + proj(H_d)``. The paper calls ``H_d`` the aggregated feature map; we return
  it as a residual on the image features, with ``proj`` (a 1x1 projection to ``C`` channels)
  zero-initialised when ``zero_init_output=True``, so that the module starts as the exact
  identity on ``feats`` and a pre-existing Mono3D head sees its usual features at the start of
  training. (Gradients still reach ``proj`` at step 0, and everything else from step 1 on.)

Tokens stay channel-last and contiguous ``(B, h, w, D)`` from the input projection to the output
projection. The defaults and what they cost are in docs/reports/benchmarks_gdf.md.
"""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from torch import Tensor, nn

from ..layers.positional_encoding import sine_position_encoding_2d
from ..layers.residual_fusion import ZeroInitResidualFusion
from ..layers.window_attention import WindowMultiheadAttention

__all__ = ['MoGDEGroundAwareFusion']


class _ConvFFN(nn.Module):
    """Convolutional FFN on channel-last maps: k x k conv -> ReLU -> dropout -> 1x1 conv."""

    def __init__(self, *, dims: int, ffn_channels: int, kernel_size: int, dropout: float) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(dims, ffn_channels, kernel_size, padding=kernel_size // 2)
        self.conv2 = nn.Conv2d(ffn_channels, dims, 1)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        """``(B, H, W, D) -> (B, H, W, D)``."""
        y = x.permute(0, 3, 1, 2)  # channels-last memory, taken as such by the conv kernels
        y = self.drop(F.relu(self.conv1(y))).permute(0, 2, 3, 1)
        # the 1x1 conv as a matrix product on the channel-last tokens (faster on CPU)
        weight = self.conv2.weight.view(self.conv2.out_channels, self.conv2.in_channels)
        return F.linear(y, weight, self.conv2.bias)


class _EncoderLayer(nn.Module):
    """Encoder layer: windowed self-attention, then the convolutional FFN (post-norm)."""

    def __init__(
        self,
        *,
        dims: int,
        num_heads: int,
        window_size: int,
        block_size: int,
        ffn_channels: int,
        ffn_kernel_size: int,
        dropout: float,
        attn_drop: float,
    ) -> None:
        super().__init__()
        self.self_attn = WindowMultiheadAttention(
            dims, num_heads, window_size, block_size, attn_drop=attn_drop
        )
        self.norm1 = nn.LayerNorm(dims)
        self.ffn = _ConvFFN(
            dims=dims, ffn_channels=ffn_channels, kernel_size=ffn_kernel_size, dropout=dropout
        )
        self.norm2 = nn.LayerNorm(dims)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor, pos: Tensor) -> Tensor:
        """``x (B, H, W, D)``, ``pos (H, W, D)`` -> ``(B, H, W, D)``."""
        qk = x + pos
        x = self.norm1(x + self.drop(self.self_attn(qk, qk, x)))
        return self.norm2(x + self.drop(self.ffn(x)))


class _DecoderLayer(nn.Module):
    """Decoder layer: optional self-attention, cross-attention (V = [encoder, decoder]), FFN."""

    def __init__(
        self,
        *,
        dims: int,
        num_heads: int,
        window_size: int,
        block_size: int,
        ffn_channels: int,
        ffn_kernel_size: int,
        dropout: float,
        attn_drop: float,
        self_attn: bool,
    ) -> None:
        super().__init__()
        self.self_attn: Optional[WindowMultiheadAttention] = None
        if self_attn:
            self.self_attn = WindowMultiheadAttention(
                dims, num_heads, window_size, block_size, attn_drop=attn_drop
            )
            self.norm1 = nn.LayerNorm(dims)
        self.cross_attn = WindowMultiheadAttention(
            dims, num_heads, window_size, block_size, vdim=2 * dims, attn_drop=attn_drop
        )
        self.norm2 = nn.LayerNorm(dims)
        self.ffn = _ConvFFN(
            dims=dims, ffn_channels=ffn_channels, kernel_size=ffn_kernel_size, dropout=dropout
        )
        self.norm3 = nn.LayerNorm(dims)
        self.drop = nn.Dropout(dropout)

    def forward(self, t: Tensor, memory: Tensor, pos: Tensor) -> Tensor:
        """``t`` (decoder tokens) and ``memory`` (encoder output) ``(B, H, W, D)``, ``pos``
        ``(H, W, D)`` -> ``(B, H, W, D)``."""
        if self.self_attn is not None:
            qk = t + pos
            t = self.norm1(t + self.drop(self.self_attn(qk, qk, t)))
        value = torch.cat([memory, t], dim=-1)  # image and depth information, (B, H, W, 2D)
        t = self.norm2(t + self.drop(self.cross_attn(t + pos, memory + pos, value)))
        return self.norm3(t + self.drop(self.ffn(t)))


@MODELS.register_module()
class MoGDEGroundAwareFusion(ZeroInitResidualFusion):
    """Ground-aware transformer fusing image features with the ground depth map.

    Args:
        in_channels: channels C of ``feats`` (and of the output).
        embed_dims: channels D inside the transformer (projected in from C and back out).
        num_heads: attention heads (must divide ``embed_dims``).
        num_encoder_layers: encoder layers (>= 1).
        num_decoder_layers: decoder layers (>= 1).
        window_size: odd side of the attention window, in attention-grid pixels (so it covers
            ``window_size * attn_stride`` feature pixels).
        block_size: query block side of the blocked window attention (speed only).
        attn_stride: run the transformer on a grid ``attn_stride`` times coarser than ``feats``
            (patch-conv in, bilinear upsampling out); 1 = full resolution.
        ffn_channels: hidden channels of the convolutional FFN.
        ffn_kernel_size: kernel of the FFN's first conv (odd).
        decoder_self_attn: whether decoder layers start with a self-attention.
        dropout: dropout on the residual branches and inside the FFN.
        attn_drop: dropout on the attention probabilities.
        ground_depth_scale: the ground depth map is multiplied by this before the embedding,
            to bring it to O(1). The GDE's map is ``B / z`` (baseline B = 0.54 m), whatever the
            input resolution; times 10 it is ``5.4 m / z``: about 0.9 at the nearest ground a
            KITTI camera sees (6 m), 0.1 at 54 m.
        zero_init_output: zero-initialise the output projection (module starts as identity).
        init_cfg: mmengine init config.
    """

    def __init__(
        self,
        in_channels: int = 64,
        embed_dims: int = 32,
        num_heads: int = 2,
        num_encoder_layers: int = 1,
        num_decoder_layers: int = 1,
        window_size: int = 7,
        block_size: int = 8,
        attn_stride: int = 4,
        ffn_channels: int = 64,
        ffn_kernel_size: int = 3,
        decoder_self_attn: bool = True,
        dropout: float = 0.0,
        attn_drop: float = 0.0,
        ground_depth_scale: float = 10.0,
        zero_init_output: bool = True,
        init_cfg: Optional[dict] = None,
    ) -> None:
        super().__init__(init_cfg=init_cfg)
        if num_encoder_layers < 1 or num_decoder_layers < 1:
            raise ValueError(
                'MoGDEGroundAwareFusion needs >= 1 encoder and decoder layer, got '
                f'{num_encoder_layers} and {num_decoder_layers}'
            )
        if attn_stride < 1:
            raise ValueError(f'attn_stride must be >= 1, got {attn_stride}')
        if ffn_kernel_size % 2 == 0:
            raise ValueError(f'ffn_kernel_size must be odd, got {ffn_kernel_size}')
        self.in_channels = in_channels
        self.embed_dims = embed_dims
        self.attn_stride = attn_stride
        self.ground_depth_scale = ground_depth_scale
        self.zero_init_output = zero_init_output

        if attn_stride == 1 and embed_dims == in_channels:
            self.in_proj: nn.Module = nn.Identity()
        else:
            self.in_proj = nn.Conv2d(in_channels, embed_dims, attn_stride, stride=attn_stride)
        self.depth_embed = nn.Sequential(
            nn.Linear(1, embed_dims), nn.ReLU(inplace=True), nn.Linear(embed_dims, embed_dims)
        )
        layer_args = dict(
            dims=embed_dims,
            num_heads=num_heads,
            window_size=window_size,
            block_size=block_size,
            ffn_channels=ffn_channels,
            ffn_kernel_size=ffn_kernel_size,
            dropout=dropout,
            attn_drop=attn_drop,
        )
        self.encoder = nn.ModuleList(_EncoderLayer(**layer_args) for _ in range(num_encoder_layers))
        self.decoder = nn.ModuleList(
            _DecoderLayer(**layer_args, self_attn=decoder_self_attn)
            for _ in range(num_decoder_layers)
        )
        self.out_proj = nn.Conv2d(embed_dims, in_channels, 1)
        self._init_output()

    def forward(self, feats: Tensor, ground_depth: Tensor) -> Tensor:
        """Fuse the ground depth into the image features.

        Args:
            feats: ``(B, C, H, W)`` image features.
            ground_depth: ``(B, 1, H, W)`` ground depth map (the GDE's ``B / z``), same grid.

        Returns:
            ``(B, C, H, W)``: ``feats + proj(H_d)``.
        """
        _, h, w = self.check_inputs(feats, ground_depth)
        s = self.attn_stride
        hp, wp = -(-h // s) * s, -(-w // s) * s
        x, g = feats, ground_depth.to(feats.dtype) * self.ground_depth_scale
        if (hp, wp) != (h, w):
            x = F.pad(x, (0, wp - w, 0, hp - h), mode='replicate')
            g = F.pad(g, (0, wp - w, 0, hp - h), mode='replicate')
        if s > 1:
            g = F.avg_pool2d(g, s)
        x = self._tokens_in(x)  # (B, h', w', D), contiguous
        g = g.permute(0, 2, 3, 1)  # (B, h', w', 1)
        pos = sine_position_encoding_2d(
            x.shape[1], x.shape[2], self.embed_dims, device=x.device, dtype=x.dtype
        )

        memory = x
        for layer in self.encoder:
            memory = layer(memory, pos)
        t = self.depth_embed(g)
        for layer in self.decoder:
            t = layer(t, memory, pos)

        # Project to C channels on the token grid, then upsample: the same map as upsampling
        # first (both linear, bilinear weights sum to 1) at 1 / s^2 of the projection's cost.
        weight = self.out_proj.weight.view(self.in_channels, self.embed_dims)
        out = F.linear(t, weight, self.out_proj.bias).permute(0, 3, 1, 2).contiguous()
        if s > 1:
            out = F.interpolate(out, size=(hp, wp), mode='bilinear', align_corners=False)
        return feats + out[:, :, :h, :w]

    def _tokens_in(self, x: Tensor) -> Tensor:
        """``(B, C, Hp, Wp)`` -> channel-last tokens ``(B, Hp / s, Wp / s, D)``: the stride-s
        patch convolution ``in_proj``, computed as a 1x1 convolution of the space-to-depth
        rearranged input (its channels in the ``(c, dy, dx)`` order of the weight)."""
        if isinstance(self.in_proj, nn.Identity):
            return x.permute(0, 2, 3, 1).contiguous()
        s = self.attn_stride
        if s > 1:
            x = F.pixel_unshuffle(x, s)
        weight = self.in_proj.weight.reshape(self.embed_dims, -1, 1, 1)
        return F.conv2d(x, weight, self.in_proj.bias).permute(0, 2, 3, 1).contiguous()
