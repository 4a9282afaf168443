"""mogde_plugin.models.layers: building blocks (window attention, position encoding)."""

from .positional_encoding import sine_position_encoding_2d
from .window_attention import (
    WindowMultiheadAttention,
    dense_window_attention_reference,
    window_attention,
    window_attention_mask,
)

__all__ = [
    'WindowMultiheadAttention',
    'dense_window_attention_reference',
    'sine_position_encoding_2d',
    'window_attention',
    'window_attention_mask',
]
