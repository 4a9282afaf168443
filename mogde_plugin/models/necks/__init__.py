"""Necks: ground depth estimation (GDE) and the fusion modules (GDF, conv fusion)."""

from .conv_fusion import MoGDEConvFusion
from .gde import MoGDEGroundDepthEstimator
from .gdf import MoGDEGroundAwareFusion

__all__ = ['MoGDEConvFusion', 'MoGDEGroundAwareFusion', 'MoGDEGroundDepthEstimator']
