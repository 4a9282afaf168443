"""The MonoPair-style core (configs in ``projects/MonoPair``): head, box and pair code, and the
pair geometry (pair selection, pair targets, uncertainty-weighted least squares)."""

from .coder import MoGDEMonoPairCoder
from .export import MonoPairOnnxCore
from .head import MoGDEMonoPairHead

__all__ = ['MoGDEMonoPairCoder', 'MoGDEMonoPairHead', 'MonoPairOnnxCore']
