"""The ground depth fusion (GDF) alone: window attention against dense, and fusion options.

``tools/analysis_tools/benchmark_gdf.py`` is the command line over `run_scaling`,
`run_options` and `markdown`. Both sections time round-robin in one process (medians of the
rounds, :func:`~mogde_plugin.analysis.benchmark.round_robin`) with the peak tensor memory of one
call (:func:`~mogde_plugin.analysis.benchmark.tensor_peak_bytes`):

- `run_scaling`: the blocked window attention (``window_attention``, C = 64 in 2 heads, window
  7, block 8) against the dense ``N x N`` masked reference at growing token grids (the dense
  one only where its estimated peak stays below a limit), with their largest difference;
- `run_options`: ``MoGDEGroundAwareFusion`` options and ``MoGDEConvFusion`` (`OPTIONS`) on
  features of SMOKE's size at 1280 x 384 (1 x 64 x 96 x 320) and the GDE's ground map of a
  KITTI camera at the nominal pose (`ground_input`), at inference and forward + backward.

A result is ``{'meta': {...}, 'scaling': [...], 'options': [...]}`` (either section may be
absent); ``meta`` holds ``command``, ``threads``, ``rounds`` and
:func:`~mogde_plugin.analysis.records.machine_info`.
"""

from __future__ import annotations

import statistics
import sys
from collections.abc import Sequence
from typing import Any, Callable, Dict, List, Tuple

import torch
from torch import nn

from mogde_plugin.analysis.benchmark import Step, round_robin, tensor_peak_bytes
from mogde_plugin.geometry import ground_normal, scale_intrinsics
from mogde_plugin.geometry.ground_depth import ground_disparity_encoding

__all__ = ['FEAT_SHAPE', 'OPTIONS', 'ground_input', 'markdown', 'run_options', 'run_scaling']

FEAT_SHAPE = (1, 64, 96, 320)  # SMOKE's stride-4 features of a 1280 x 384 input
STRIDE = 4
NOMINAL_HEIGHT = 1.65  # KITTI camera height, metres
#: KITTI P2 of frame 000000 (1242 x 375 image) and the network input size (W, H).
KITTI_K = [[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]]
KITTI_SIZE, INPUT_SIZE = (1242, 375), (1280, 384)

#: name -> (registry type, kwargs); the first is the shipped default.
OPTIONS: List[Tuple[str, str, Dict[str, Any]]] = [
    ('default (s4 D32 h2 e1d1 w7)', 'MoGDEGroundAwareFusion', {}),
    ('attention stride 2 (the default before)', 'MoGDEGroundAwareFusion', dict(attn_stride=2)),
    ('no decoder self-attention', 'MoGDEGroundAwareFusion', dict(decoder_self_attn=False)),
    ('1 head', 'MoGDEGroundAwareFusion', dict(num_heads=1)),
    ('window 5', 'MoGDEGroundAwareFusion', dict(window_size=5)),
    ('D16 h1 ffn32', 'MoGDEGroundAwareFusion', dict(embed_dims=16, num_heads=1, ffn_channels=32)),
    (
        '2 encoder + 2 decoder layers',
        'MoGDEGroundAwareFusion',
        dict(num_encoder_layers=2, num_decoder_layers=2),
    ),  # fmt: skip
    ('full resolution (s1)', 'MoGDEGroundAwareFusion', dict(attn_stride=1)),
    ('conv fusion', 'MoGDEConvFusion', {}),
]


def ground_input(size: Tuple[int, int] = FEAT_SHAPE[2:]) -> torch.Tensor:
    """The GDE's map (``B / z``) for KITTI's camera resized to the network input, nominal pose:
    ``(1, 1, h, w)`` at stride 4 (``size = (h, w)``, default ``(96, 320)``)."""
    K = torch.tensor([KITTI_K], dtype=torch.float64)
    K = scale_intrinsics(K, INPUT_SIZE[0] / KITTI_SIZE[0], INPUT_SIZE[1] / KITTI_SIZE[1])
    n = ground_normal(torch.zeros(1, dtype=torch.float64), torch.zeros(1, dtype=torch.float64))
    e = ground_disparity_encoding(K, n, NOMINAL_HEIGHT, tuple(size), STRIDE)
    return e.float()


def _build(type_name: str, kwargs: Dict[str, Any], channels: int) -> nn.Module:
    from mmdet3d.registry import MODELS

    import mogde_plugin.models  # noqa: F401  (registers the fusion necks)

    # zero_init_output=False: time real work, not a zero projection
    cfg = dict(type=type_name, in_channels=channels, zero_init_output=False, **kwargs)
    return MODELS.build(cfg)


def _timed(calls: Dict[str, Callable[[], Any]], rounds: int) -> Dict[str, float]:
    steps = {n: Step(prepare=lambda: None, run=lambda _d, f=f: f()) for n, f in calls.items()}
    rec = round_robin(steps, rounds)
    return {n: statistics.median(r['wall']) for n, r in rec.items()}


def run_scaling(sizes: Sequence[Tuple[int, int]], rounds: int, dense_limit_gb: float) -> list:
    """Window vs dense attention per token grid ``(h, w)``.

    Returns:
        Per grid ``h``, ``w``, ``tokens``, ``dense_est_gb`` (the dense reference's estimated
        peak), ``window_ms`` / ``window_peak_bytes`` and, where ``dense_est_gb`` is within
        ``dense_limit_gb``, ``dense_ms`` / ``dense_peak_bytes`` and ``max_abs_diff``.
    """
    from mogde_plugin.models.layers import dense_window_attention_reference, window_attention

    heads, dims, k, b = 2, 32, 7, 8
    rows = []
    for h, w in sizes:
        g = torch.Generator().manual_seed(0)
        q, kk, v = (torch.randn(1, heads, h, w, dims, generator=g) for _ in range(3))
        n = h * w
        dense_gb = n * n * (2 * 4 * heads + 5) / 1e9  # two float (heads, N, N) + int32 + bool
        calls = {'window': lambda q=q, kk=kk, v=v: window_attention(q, kk, v, k, b)}
        if dense_gb <= dense_limit_gb:
            calls['dense'] = lambda q=q, kk=kk, v=v: dense_window_attention_reference(q, kk, v, k)
        with torch.no_grad():
            times = _timed(calls, rounds)
            row = dict(h=h, w=w, tokens=n, dense_est_gb=dense_gb)
            for name, fn in calls.items():
                row[f'{name}_ms'] = times[name] * 1e3
                row[f'{name}_peak_bytes'] = tensor_peak_bytes(fn)
            if 'dense' in calls:
                row['max_abs_diff'] = float((calls['window']() - calls['dense']()).abs().max())
        rows.append(row)
        print(f'scaling {h} x {w} done', file=sys.stderr)
    return rows


def run_options(
    rounds: int,
    options: Sequence[Tuple[str, str, Dict[str, Any]]] = OPTIONS,
    feat_shape: Tuple[int, int, int, int] = FEAT_SHAPE,
) -> list:
    """Each fusion option: params, inference and forward + backward ms and peak MiB.

    Args:
        rounds: timed rounds.
        options: ``(name, registry type, kwargs)`` of the fusions (default `OPTIONS`).
        feat_shape: ``(1, C, h, w)`` of the features (default SMOKE's at 1280 x 384).
    """
    torch.manual_seed(0)
    feats = torch.randn(*feat_shape)
    ground = ground_input(feat_shape[2:])
    modules = {name: _build(t, kw, feat_shape[1]) for name, t, kw in options}

    def infer(m: nn.Module) -> Callable[[], Any]:
        def run() -> Any:
            with torch.no_grad():
                return m.eval()(feats, ground)

        return run

    def train(m: nn.Module) -> Callable[[], Any]:
        def run() -> None:
            x = feats.clone().requires_grad_(True)
            m.train()(x, ground).square().mean().backward()
            m.zero_grad(set_to_none=True)

        return run

    t_inf = _timed({n: infer(m) for n, m in modules.items()}, rounds)
    t_train = _timed({n: train(m) for n, m in modules.items()}, rounds)
    rows = []
    for name, t, kw in options:
        m = modules[name]
        rows.append(
            dict(
                name=name,
                type=t,
                kwargs=kw,
                params=sum(p.numel() for p in m.parameters()),
                inference_ms=t_inf[name] * 1e3,
                train_ms=t_train[name] * 1e3,
                inference_peak_bytes=tensor_peak_bytes(infer(m)),
                train_peak_bytes=tensor_peak_bytes(train(m)),
            )
        )
        print(f'option {name} done', file=sys.stderr)
    return rows


def markdown(result: Dict[str, Any]) -> str:
    """The report."""
    m = result['meta']
    lines = [
        '# GDF benchmarks',
        '',
        f'Written by `{m["command"]}`: torch {m["torch"]}, {m["cpu_count"]} CPU cores shared '
        f'with other jobs, {m["threads"]} torch thread(s), medians of {m["rounds"]} round-robin '
        'rounds; memory = peak tensor bytes of one call beyond its inputs (torch.profiler).',
    ]
    if 'scaling' in result:
        lines += [
            '',
            '## Window attention vs dense masked attention',
            '',
            'C = 64 in 2 heads, window 7, block 8, float32, batch 1, inference.',
            '',
            '| H x W | tokens N | window ms | window us/token | window MiB | window B/token '
            '| dense ms | dense MiB | dense est. GB | max abs diff |',
            '|---|---|---|---|---|---|---|---|---|---|',
        ]
        for r in result['scaling']:
            n = r['tokens']
            dense = (
                (f'{r["dense_ms"]:.1f}', f'{r["dense_peak_bytes"] / 2**20:.1f}')
                if 'dense_ms' in r
                else ('skipped', '-')
            )
            diff = f'{r["max_abs_diff"]:.1e}' if 'max_abs_diff' in r else '-'
            lines.append(
                f'| {r["h"]} x {r["w"]} | {n} | {r["window_ms"]:.1f} | '
                f'{r["window_ms"] * 1e3 / n:.2f} | {r["window_peak_bytes"] / 2**20:.1f} | '
                f'{r["window_peak_bytes"] / n:.0f} | {dense[0]} | {dense[1]} | '
                f'{r["dense_est_gb"]:.2f} | {diff} |'
            )
    if 'options' in result:
        lines += [
            '',
            '## Fusion options on 1 x 64 x 96 x 320 features (SMOKE at 1280 x 384)',
            '',
            'sN = attention stride, D = embed_dims, h = heads, eXdY = encoder / decoder layers; '
            '"train" = forward + backward of the fusion alone (input gradient included).',
            '',
            '| option | kwargs | params | inference ms | train ms | inference MiB | train MiB |',
            '|---|---|---|---|---|---|---|',
        ]
        for r in result['options']:
            kw = ', '.join(f'{k}={v}' for k, v in r['kwargs'].items()) or '-'
            lines.append(
                f'| {r["name"]} | `{r["type"]}` {kw} | {r["params"]:,} | '
                f'{r["inference_ms"]:.1f} | {r["train_ms"]:.1f} | '
                f'{r["inference_peak_bytes"] / 2**20:.1f} | {r["train_peak_bytes"] / 2**20:.1f} |'
            )
    return '\n'.join(lines) + '\n'
