"""Blocked sliding-window attention against independent references.

References: an explicit per-pixel loop that slices each query's k x k window out of the image
(written here), the dense N x N masked softmax (``dense_window_attention_reference``, checked
against the loop first), hand-worked border cases, and memory counts from the torch profiler.
"""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from torch.profiler import ProfilerActivity, profile

from mogde_plugin.models.layers import (
    WindowMultiheadAttention,
    dense_window_attention_reference,
    window_attention,
    window_attention_mask,
)


def loop_reference(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, ks: int) -> torch.Tensor:
    """For every pixel: slice the in-image part of its window, softmax, weighted sum."""
    bsz, heads, h, w, d = q.shape
    r = ks // 2
    out = torch.empty(bsz, heads, h, w, v.shape[-1], dtype=q.dtype)
    for y in range(h):
        for x in range(w):
            y0, y1, x0, x1 = max(y - r, 0), min(y + r + 1, h), max(x - r, 0), min(x + r + 1, w)
            keys = k[:, :, y0:y1, x0:x1].reshape(bsz, heads, -1, d)
            vals = v[:, :, y0:y1, x0:x1].reshape(bsz, heads, -1, v.shape[-1])
            logits = torch.einsum('bhd,bhnd->bhn', q[:, :, y, x], keys) / math.sqrt(d)
            out[:, :, y, x] = torch.einsum('bhn,bhnc->bhc', logits.softmax(-1), vals)
    return out


def _qkv(shape, dv, dtype, seed=0):
    g = torch.Generator().manual_seed(seed)
    bsz, heads, h, w, d = shape
    q = torch.randn(shape, generator=g, dtype=dtype)
    k = torch.randn(shape, generator=g, dtype=dtype)
    v = torch.randn(bsz, heads, h, w, dv, generator=g, dtype=dtype)
    return q, k, v


def test_dense_reference_matches_loop() -> None:
    q, k, v = _qkv((2, 2, 5, 7, 3), 4, torch.float64)
    for ks in (1, 3, 5, 9):
        ref = loop_reference(q, k, v, ks)
        torch.testing.assert_close(
            dense_window_attention_reference(q, k, v, ks), ref, atol=1e-12, rtol=0
        )


# (H, W, window, block, heads): sizes not multiples of the block, smaller than the block,
# smaller than the window, window 1, tall and wide maps.
CASES = [
    (13, 37, 7, 8, 2),
    (16, 16, 7, 8, 1),
    (9, 20, 5, 3, 3),
    (5, 3, 7, 4, 2),
    (1, 1, 3, 8, 1),
    (4, 30, 3, 16, 2),
    (21, 6, 9, 5, 1),
    (11, 12, 1, 4, 2),
]


@pytest.mark.parametrize('h,w,ks,b,heads', CASES)
def test_matches_dense_float64(h: int, w: int, ks: int, b: int, heads: int) -> None:
    q, k, v = _qkv((2, heads, h, w, 4), 5, torch.float64)
    out = window_attention(q, k, v, ks, b)
    assert out.shape == (2, heads, h, w, 5)
    ref = dense_window_attention_reference(q, k, v, ks)
    torch.testing.assert_close(out, ref, atol=1e-12, rtol=0)


@pytest.mark.parametrize('h,w,ks,b,heads', CASES)
def test_matches_dense_float32(h: int, w: int, ks: int, b: int, heads: int) -> None:
    q, k, v = _qkv((1, heads, h, w, 8), 8, torch.float64, seed=1)
    out = window_attention(q.float(), k.float(), v.float(), ks, b)
    ref = dense_window_attention_reference(q, k, v, ks)  # float64 truth
    torch.testing.assert_close(out.double(), ref, atol=1e-5, rtol=0)


def test_non_contiguous_views_and_cross_attention() -> None:
    """Queries from one map, keys / values from another, passed as permuted views."""
    g = torch.Generator().manual_seed(2)
    q_map = torch.randn(2, 10, 14, 3, 4, generator=g, dtype=torch.float64)  # (B, H, W, h, d)
    kv_map = torch.randn(2, 10, 14, 3, 4, generator=g, dtype=torch.float64)
    q, k = q_map.permute(0, 3, 1, 2, 4), kv_map.permute(0, 3, 1, 2, 4)
    v = (kv_map * 2 + 1).permute(0, 3, 1, 2, 4)
    assert not q.is_contiguous()
    out = window_attention(q, k, v, 5, 4)
    ref = loop_reference(q.contiguous(), k.contiguous(), v.contiguous(), 5)
    torch.testing.assert_close(out, ref, atol=1e-12, rtol=0)


def test_borders_exclude_outside_keys() -> None:
    """With constant values, zero-padded keys would pull border outputs below the constant;
    with zero logits (uniform weights) the corner averages exactly its in-image window."""
    h, w, ks = 6, 9, 5
    q = torch.zeros(1, 1, h, w, 2, dtype=torch.float64)
    ones = torch.ones(1, 1, h, w, 1, dtype=torch.float64)
    out = window_attention(q, q, ones * 3.0, ks, 4)
    torch.testing.assert_close(out, ones * 3.0, atol=1e-14, rtol=0)
    vals = torch.arange(h * w, dtype=torch.float64).view(1, 1, h, w, 1)
    out = window_attention(q, q, vals, ks, 4)
    # corner (0, 0): rows 0..2, cols 0..2 -> mean of {0,1,2, 9,10,11, 18,19,20} = 10
    assert out[0, 0, 0, 0, 0].item() == pytest.approx(10.0, abs=1e-12)
    # pixel (5, 8) (bottom-right): rows 3..5, cols 6..8 -> mean = 9 * 4 + 7 = 43
    assert out[0, 0, 5, 8, 0].item() == pytest.approx(43.0, abs=1e-12)
    # interior pixel (3, 4): full 5 x 5 window rows 1..5, cols 2..6 -> mean = 9 * 3 + 4 = 31
    assert out[0, 0, 3, 4, 0].item() == pytest.approx(31.0, abs=1e-12)


def test_mask_counts_keys_in_window_and_image() -> None:
    """Allowed keys per real query = (in-image window rows) x (in-image window cols)."""
    h, w, ks, b = 11, 13, 5, 4
    r = ks // 2
    mask = window_attention_mask(h, w, ks, b, dtype=torch.float64)
    nbh, nbw = 3, 4
    assert mask.shape == (nbh * nbw, 1, b * b, (b + ks - 1) ** 2)
    allowed = (mask == 0).sum(-1).view(nbh, nbw, b, b)  # (block row, block col, i, j)
    for y in range(h):
        for x in range(w):
            n_rows = min(y + r, h - 1) - max(y - r, 0) + 1
            n_cols = min(x + r, w - 1) - max(x - r, 0) + 1
            assert allowed[y // b, x // b, y % b, x % b].item() == n_rows * n_cols
    assert torch.isin(mask, torch.tensor([0.0, float('-inf')], dtype=torch.float64)).all()


def test_gradients_match_dense() -> None:
    q, k, v = _qkv((2, 2, 7, 10, 3), 4, torch.float64, seed=3)
    w_out = torch.randn(2, 2, 7, 10, 4, dtype=torch.float64)
    grads = []
    for fn in (
        lambda a, b_, c: window_attention(a, b_, c, 5, 4),
        lambda a, b_, c: dense_window_attention_reference(a, b_, c, 5),
    ):
        leaves = [t.clone().requires_grad_(True) for t in (q, k, v)]
        (fn(*leaves) * w_out).sum().backward()
        grads.append([t.grad for t in leaves])
    for g_win, g_dense in zip(*grads):
        assert g_win.abs().max() > 0
        torch.testing.assert_close(g_win, g_dense, atol=1e-12, rtol=0)


def test_gradcheck_tiny() -> None:
    q, k, v = _qkv((1, 1, 5, 6, 2), 2, torch.float64, seed=4)
    leaves = tuple(t.requires_grad_(True) for t in (q, k, v))
    assert torch.autograd.gradcheck(lambda a, b_, c: window_attention(a, b_, c, 3, 4), leaves)


def _allocations(fn) -> tuple[int, int]:
    """(largest single op allocation, total bytes allocated) of fn() in forward + backward."""
    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        fn()
    sizes = [e.self_cpu_memory_usage for e in prof.events() if e.self_cpu_memory_usage > 0]
    return max(sizes), sum(sizes)


def test_memory_is_linear_in_pixels() -> None:
    """No N x N buffer: doubling the number of pixels about doubles both the largest single
    allocation and the bytes allocated in all (forward + backward); the largest allocation stays
    within a per-token budget (the mask holds (b + k - 1)^2 = 196 floats per query) far below
    the 4 N bytes per token a dense float score matrix needs."""

    def run(h: int, w: int) -> None:
        q = torch.randn(1, 1, h, w, 4, requires_grad=True)
        window_attention(q, q, q, 7, 8).sum().backward()

    big1, total1 = _allocations(lambda: run(32, 48))
    big2, total2 = _allocations(lambda: run(64, 48))
    n2 = 64 * 48
    assert big2 <= n2 * 196 * 4 * 1.05 < n2 * n2 * 4 / 10
    assert big2 / big1 < 2.3
    assert total2 / total1 < 2.3


def test_bad_arguments() -> None:
    q = torch.zeros(1, 1, 4, 4, 2)
    with pytest.raises(ValueError, match='odd'):
        window_attention(q, q, q, 4)
    with pytest.raises(ValueError, match='block_size'):
        window_attention(q, q, q, 3, 0)
    with pytest.raises(ValueError, match='key shape'):
        window_attention(q, torch.zeros(1, 1, 4, 5, 2), q, 3)
    with pytest.raises(ValueError, match='value shape'):
        window_attention(q, q, torch.zeros(1, 1, 3, 4, 2), 3)
    with pytest.raises(ValueError, match=r'\(B, heads, H, W, dims\)'):
        window_attention(q[0], q[0], q[0], 3)
    with pytest.raises(ValueError, match='divide'):
        WindowMultiheadAttention(10, 3)


def test_module_matches_projections_and_dense() -> None:
    """WindowMultiheadAttention = the four linear maps around the dense reference, per head,
    including a value input with a different channel count (the GDF's concatenated V)."""
    torch.manual_seed(5)
    dims, heads, vdim = 8, 2, 12
    attn = WindowMultiheadAttention(dims, heads, window_size=3, block_size=4, vdim=vdim).double()
    query = torch.randn(2, 6, 9, dims, dtype=torch.float64)
    key = torch.randn(2, 6, 9, dims, dtype=torch.float64)
    value = torch.randn(2, 6, 9, vdim, dtype=torch.float64)
    out = attn(query, key, value)
    assert out.shape == (2, 6, 9, dims)

    def split(x: torch.Tensor) -> torch.Tensor:
        return x.view(2, 6, 9, heads, dims // heads).permute(0, 3, 1, 2, 4)

    q = split(F.linear(query, attn.q_proj.weight, attn.q_proj.bias))
    k = split(F.linear(key, attn.k_proj.weight, attn.k_proj.bias))
    v = split(F.linear(value, attn.v_proj.weight, attn.v_proj.bias))
    o = dense_window_attention_reference(q, k, v, 3).permute(0, 2, 3, 1, 4).reshape(2, 6, 9, dims)
    ref = F.linear(o, attn.out_proj.weight, attn.out_proj.bias)
    torch.testing.assert_close(out, ref, atol=1e-12, rtol=0)
    # self-attention default: key = value = query
    self_attn = WindowMultiheadAttention(dims, heads, 3, 4).double()
    torch.testing.assert_close(self_attn(query), self_attn(query, query, query), atol=0, rtol=0)
