"""Registered models: importing this package registers them in mmdet3d's MODELS."""

from . import backbones, cores, dense_heads, detectors, layers, losses, necks  # noqa: F401
