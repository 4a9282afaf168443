"""Base of the fusion necks: ``feats + out_proj(...)`` with a zero-initialised ``out_proj``."""

from __future__ import annotations

from mmengine.model import BaseModule
from torch import nn


class ZeroInitResidualFusion(BaseModule):
    """A fusion module whose output is ``feats + self.out_proj(...)``.

    With ``zero_init_output=True`` the ``out_proj`` (a ``nn.Conv2d`` that the subclass creates
    and then calls :meth:`_init_output`) starts at zero, so the module is exactly the identity
    on the image features when plugged into a pre-trained detector; :meth:`init_weights`
    restores the zeros after mmengine's initialisation.
    """

    out_proj: nn.Conv2d
    zero_init_output: bool

    def _init_output(self) -> None:
        if self.zero_init_output:
            nn.init.zeros_(self.out_proj.weight)
            nn.init.zeros_(self.out_proj.bias)

    def init_weights(self) -> None:
        """mmengine hook: run the children's / ``init_cfg`` init, then the zero output."""
        super().init_weights()
        self._init_output()
