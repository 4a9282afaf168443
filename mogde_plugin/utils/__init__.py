"""Utilities: checkpoint compatibility with torch >= 2.6."""

from .checkpoint import allow_mmengine_checkpoint_globals

allow_mmengine_checkpoint_globals()

__all__ = ['allow_mmengine_checkpoint_globals']
