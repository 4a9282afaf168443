"""Utilities: checkpoint compatibility with torch >= 2.6; the code provenance of a result."""

from .checkpoint import allow_mmengine_checkpoint_globals
from .provenance import MoGDEProvenanceHook

allow_mmengine_checkpoint_globals()

__all__ = ['MoGDEProvenanceHook', 'allow_mmengine_checkpoint_globals']
