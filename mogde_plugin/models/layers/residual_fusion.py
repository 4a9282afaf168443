"""Base of the fusion necks: ``feats + out_proj(...)`` with a zero-initialised ``out_proj``."""

from __future__ import annotations

from mmengine.model import BaseModule
from torch import Tensor, nn


class ZeroInitResidualFusion(BaseModule):
    """A fusion module whose output is ``feats + self.out_proj(...)``.

    With ``zero_init_output=True`` the ``out_proj`` (a ``nn.Conv2d`` that the subclass creates
    and then calls :meth:`_init_output`) starts at zero, so the module is exactly the identity
    on the image features when plugged into a pre-trained detector; :meth:`init_weights`
    restores the zeros after mmengine's initialisation.
    """

    out_proj: nn.Conv2d
    zero_init_output: bool
    in_channels: int

    def check_inputs(self, feats: Tensor, ground_depth: Tensor) -> tuple[int, int, int]:
        """Checks ``feats (B, in_channels, H, W)`` and ``ground_depth (B, 1, H, W)``.

        Returns:
            (B, H, W).

        Raises:
            ValueError: naming the module, when either shape is off.
        """
        name = type(self).__name__
        if feats.dim() != 4 or feats.shape[1] != self.in_channels:
            raise ValueError(
                f'{name}: feats must be (B, {self.in_channels}, H, W), got {tuple(feats.shape)}'
            )
        b, _, h, w = feats.shape
        if ground_depth.shape != (b, 1, h, w):
            raise ValueError(
                f'{name}: ground_depth must be (B, 1, H, W) = {(b, 1, h, w)} to match feats, '
                f'got {tuple(ground_depth.shape)}'
            )
        return b, h, w

    def _init_output(self) -> None:
        if self.zero_init_output:
            nn.init.zeros_(self.out_proj.weight)
            nn.init.zeros_(self.out_proj.bias)

    def init_weights(self) -> None:
        """mmengine hook: run the children's / ``init_cfg`` init, then the zero output."""
        super().init_weights()
        self._init_output()
