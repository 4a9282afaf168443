"""The SMOKE core: mmdet3d's own ``SMOKEMono3DHead`` (configs in ``projects/SMOKE``); this
folder holds only its ONNX outputs and decoding."""

from .export import SMOKEOnnxCore

__all__ = ['SMOKEOnnxCore']
