"""DenseNet-121 backbone (M3D-RPN's): torchvision's ``densenet121().features``, optionally dilated.

The modules carry exactly torchvision's names (``features.conv0``, ``features.denseblock1.
denselayer1.norm1`` ... ``features.norm5``), so an ImageNet checkpoint in torchvision's key
layout loads by ``init_cfg=dict(type='Pretrained', checkpoint=<local .pth>)``, no ``prefix``
(``prefix='backbone.'`` reads the backbone of a detector checkpoint). The older layout of
torchvision's published file (``denselayer1.norm.1`` for ``norm1`` ...) is renamed on load and
its ``classifier.*`` keys are dropped.

M3D-RPN's variant (``dilate_last_block=True``) removes the last transition's 2x2 average
pooling and dilates the 3x3 convs of dense block 4 by 2 (padding 2): the last stage keeps
stride 16 and the same weights apply.
"""

from __future__ import annotations

import re
from collections import OrderedDict
from typing import Optional, Sequence

import torch
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from torch import Tensor, nn

__all__ = ['MoGDEDenseNet121']

GROWTH_RATE = 32
BN_SIZE = 4
BLOCK_CONFIG = (6, 12, 24, 16)
NUM_INIT_FEATURES = 64

# torchvision's published checkpoint names a dense layer's modules 'norm.1', 'conv.2', ...
_LEGACY_LAYER_KEY = re.compile(r'^(.*denselayer\d+\.(?:norm|relu|conv))\.([12]\..+)$')


class _DenseLayer(nn.Module):
    """BN-ReLU-conv1x1 (to ``BN_SIZE * GROWTH_RATE``) then BN-ReLU-conv3x3 (to ``GROWTH_RATE``).

    (B, C, H, W) -> (B, GROWTH_RATE, H, W); the 3x3 conv is dilated by ``dilation``.
    """

    def __init__(self, in_channels: int, dilation: int) -> None:
        super().__init__()
        mid = BN_SIZE * GROWTH_RATE
        self.norm1 = nn.BatchNorm2d(in_channels)
        self.relu1 = nn.ReLU(inplace=True)
        self.conv1 = nn.Conv2d(in_channels, mid, 1, bias=False)
        self.norm2 = nn.BatchNorm2d(mid)
        self.relu2 = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(mid, GROWTH_RATE, 3, padding=dilation, dilation=dilation, bias=False)

    def forward(self, x: Tensor) -> Tensor:
        x = self.conv1(self.relu1(self.norm1(x)))
        return self.conv2(self.relu2(self.norm2(x)))


class _DenseBlock(nn.ModuleDict):
    """``num_layers`` dense layers, each fed the concatenation of the block input and all
    previous layers' outputs: (B, C, H, W) -> (B, C + num_layers * GROWTH_RATE, H, W)."""

    def __init__(self, num_layers: int, in_channels: int, dilation: int) -> None:
        super().__init__(
            {
                f'denselayer{i + 1}': _DenseLayer(in_channels + i * GROWTH_RATE, dilation)
                for i in range(num_layers)
            }
        )

    def forward(self, x: Tensor) -> Tensor:
        for layer in self.values():
            x = torch.cat([x, layer(x)], 1)
        return x


@MODELS.register_module()
class MoGDEDenseNet121(BaseModule):
    """DenseNet-121 feature extractor, M3D-RPN's dilated last block by default.

    Stages (output of ``forward`` for each index in ``out_indices``), for an input
    (B, 3, H, W): stage ``i < 3`` is the raw output of dense block ``i + 1`` (256, 512, 1024
    channels at strides 4, 8, 16); stage 3 is dense block 4 after ``norm5`` (1024 channels,
    stride 16 with ``dilate_last_block``, else 32; no final ReLU, as torchvision's features).
    Sizes follow torchvision's rounding: stride 4 is ``ceil(ceil(H / 2) / 2)`` (conv0 and the
    max pooling), each transition pooling then floors a halving.

    Args:
        dilate_last_block: M3D-RPN's stride-16 variant (see the module docstring).
        out_indices: stages to return, in order.
        frozen_stages: how much of the network gets no gradient and keeps its BNs in eval
            mode (mmdet's ResNet convention): ``-1`` nothing, ``0`` the stem (conv0, norm0),
            ``k`` in 1..4 the stem and dense blocks 1..k with the transitions between them
            (``4`` also norm5, i.e. everything).
        norm_eval: keep every BatchNorm in eval mode (frozen statistics) while training.
        init_cfg: mmengine init config; ``None`` is torchvision's random init (Kaiming-normal
            convs, fan-in; BNs at weight 1, bias 0), ``dict(type='Pretrained', checkpoint=...)``
            loads ImageNet weights.
    """

    out_channels = (256, 512, 1024, 1024)

    def __init__(
        self,
        dilate_last_block: bool = True,
        out_indices: Sequence[int] = (3,),
        frozen_stages: int = -1,
        norm_eval: bool = False,
        init_cfg: Optional[dict | list[dict]] = None,
    ) -> None:
        if init_cfg is None:
            init_cfg = dict(type='Kaiming', layer='Conv2d', mode='fan_in', nonlinearity='relu')
        super().__init__(init_cfg=init_cfg)
        if not out_indices or any(i not in range(4) for i in out_indices):
            raise ValueError(f'MoGDEDenseNet121: out_indices must be in 0..3, got {out_indices}')
        if frozen_stages not in range(-1, 5):
            raise ValueError(
                f'MoGDEDenseNet121: frozen_stages must be in -1..4, got {frozen_stages}'
            )
        self.out_indices = tuple(out_indices)
        self.frozen_stages = frozen_stages
        self.norm_eval = norm_eval
        layers: OrderedDict[str, nn.Module] = OrderedDict(
            conv0=nn.Conv2d(3, NUM_INIT_FEATURES, 7, stride=2, padding=3, bias=False),
            norm0=nn.BatchNorm2d(NUM_INIT_FEATURES),
            relu0=nn.ReLU(inplace=True),
            pool0=nn.MaxPool2d(3, stride=2, padding=1),
        )
        channels = NUM_INIT_FEATURES
        for i, num_layers in enumerate(BLOCK_CONFIG):
            dilation = 2 if dilate_last_block and i == 3 else 1
            layers[f'denseblock{i + 1}'] = _DenseBlock(num_layers, channels, dilation)
            channels += num_layers * GROWTH_RATE
            if i < 3:
                transition = nn.Sequential(
                    OrderedDict(
                        norm=nn.BatchNorm2d(channels),
                        relu=nn.ReLU(inplace=True),
                        conv=nn.Conv2d(channels, channels // 2, 1, bias=False),
                        pool=nn.AvgPool2d(2, stride=2),
                    )
                )
                if dilate_last_block and i == 2:
                    del transition.pool
                layers[f'transition{i + 1}'] = transition
                channels //= 2
        layers['norm5'] = nn.BatchNorm2d(channels)
        self.features = nn.Sequential(layers)
        self._freeze_stages()

    def _stage_modules(self, stage: int) -> list[nn.Module]:
        """Modules of frozen stage ``stage``: 0 the stem, ``k >= 1`` dense block k with the
        transition before it (and norm5 for k = 4)."""
        f = self.features
        if stage == 0:
            return [f.conv0, f.norm0]
        modules = [getattr(f, f'denseblock{stage}')]
        if stage > 1:
            modules.append(getattr(f, f'transition{stage - 1}'))
        if stage == 4:
            modules.append(f.norm5)
        return modules

    def _freeze_stages(self) -> None:
        for stage in range(self.frozen_stages + 1):
            for module in self._stage_modules(stage):
                module.eval()
                for param in module.parameters():
                    param.requires_grad = False

    def train(self, mode: bool = True) -> MoGDEDenseNet121:
        """Train mode, keeping frozen stages (and with ``norm_eval`` every BN) in eval mode."""
        super().train(mode)
        self._freeze_stages()
        if mode and self.norm_eval:
            for module in self.modules():
                if isinstance(module, nn.BatchNorm2d):
                    module.eval()
        return self

    def forward(self, x: Tensor) -> tuple[Tensor, ...]:
        """(B, 3, H, W) images -> one (B, out_channels[i], h_i, w_i) map per ``out_indices``."""
        stages: list[Tensor] = []
        for name, module in self.features.named_children():
            if name.startswith('transition'):
                stages.append(x)  # a dense block's output, before its transition
                if len(stages) > max(self.out_indices):
                    break
            x = module(x)
        else:
            stages.append(x)  # dense block 4 after norm5
        return tuple(stages[i] for i in self.out_indices)

    def _load_from_state_dict(self, state_dict: dict, prefix: str, *args, **kwargs) -> None:
        """Rename torchvision's legacy dense-layer keys and drop ``classifier.*`` under
        ``prefix`` before the usual loading (both ``load_state_dict`` and mmengine's loader
        call this on the module before its children)."""
        for key in [k for k in state_dict if k.startswith(prefix)]:
            local = key[len(prefix) :]
            if local.startswith('classifier.'):
                del state_dict[key]
            elif _LEGACY_LAYER_KEY.match(local):
                state_dict[prefix + _LEGACY_LAYER_KEY.sub(r'\1\2', local)] = state_dict.pop(key)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
