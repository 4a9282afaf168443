"""mogde_plugin.models.layers: building blocks (window attention, position encoding, pure-PyTorch
modulated deformable convolution)."""

from .deform_conv import MoGDEDCNv2, modulated_deform_conv2d, use_pure_dcn
from .positional_encoding import sine_position_encoding_2d
from .window_attention import (
    WindowMultiheadAttention,
    dense_window_attention_reference,
    window_attention,
    window_attention_mask,
)

__all__ = [
    'MoGDEDCNv2',
    'WindowMultiheadAttention',
    'dense_window_attention_reference',
    'modulated_deform_conv2d',
    'sine_position_encoding_2d',
    'use_pure_dcn',
    'window_attention',
    'window_attention_mask',
]
