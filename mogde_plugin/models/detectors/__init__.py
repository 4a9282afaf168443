"""Detectors."""

from .mogde_mono3d import MoGDEMono3D

__all__ = ['MoGDEMono3D']
