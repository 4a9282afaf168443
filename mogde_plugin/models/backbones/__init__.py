"""Backbones: M3D-RPN's DenseNet-121 (torchvision's layout, optionally dilated to stride 16)."""

from .densenet import MoGDEDenseNet121

__all__ = ['MoGDEDenseNet121']
