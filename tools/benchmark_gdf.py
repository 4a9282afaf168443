"""Benchmark the ground depth fusion (GDF): linear-cost window attention and the cost budget.

Two sections (both by default):

- ``scaling``: the blocked window attention (``window_attention``, C = 64 split into heads) vs
  the dense ``N x N`` masked reference at growing token grids, until the dense one would need
  more than ``--dense-limit-gb`` (estimated before allocating); and the whole GDF neck (default
  config) at growing feature sizes. Time, peak memory, both per token, and the max difference
  window vs dense where both ran.
- ``budget``: SMOKE (DLA-34 + DLANeck without DCN + head, 1280 x 384, batch 1) against GDF
  variants and the conv fusion on its 1 x 64 x 96 x 320 features: time and peak memory of
  SMOKE + fusion relative to SMOKE alone.

Timing: everything of one section is built in one process and timed interleaved, in shuffled
order each round, median over rounds; ratios come from the same run. Absolute CPU times are
indicative only (shared machines vary several times over; ratios are what to compare).

Peak memory: each measurement runs in a fresh subprocess, which builds its modules and inputs,
resets the kernel's resident-set high-water mark (``echo 5 > /proc/self/clear_refs``), reads its
current resident set size (RSS, ``VmRSS``), runs one forward pass under ``torch.no_grad`` and
reads the high-water mark (``VmHWM``); a first forward at a small size has run the same code
paths before, so lazily loaded kernels and one-off buffers are not counted. The difference is
the extra memory the forward needed at its peak, as the OS saw it (allocator overhead
included; torch's CPU allocator has no peak counter of its own, and tracemalloc does not see
it). Where the mark cannot be reset it falls back to ``ru_maxrss``, which is only informative
when it grew during the forward; the table marks a figure that is just an upper bound with
``<=``.

Usage::

    python tools/benchmark_gdf.py                 # both sections at 1 and 2 threads,
                                                  # writes docs/benchmarks_gdf.md (~1 h here)
    python tools/benchmark_gdf.py --json          # JSON on stdout instead of the tables
    python tools/benchmark_gdf.py --sections budget --threads 2 --rounds 7
"""

from __future__ import annotations

import argparse
import json
import os
import random
import resource
import statistics
import subprocess
import sys
import time
import warnings
from typing import Any, Callable, Dict, List, Optional, Tuple

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import torch  # noqa: E402

SMOKE_CONFIG = 'smoke/smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py'
FEAT_SHAPE = (1, 64, 96, 320)  # SMOKE's stride-4 features of a 1280 x 384 image
IMAGE_SHAPE = (1, 3, 384, 1280)

# The budget variants: name -> (registry type, kwargs). The first GDF entry with
# ``default=True`` is the configuration the GDF neck ships with (its constructor defaults).
VARIANTS: List[Tuple[str, str, Dict[str, Any]]] = [
    (
        's1 D64 h8 e1d1 ffn128 (full-size)',
        'MoGDEGroundAwareFusion',
        dict(attn_stride=1, embed_dims=64, num_heads=8, ffn_channels=128),
    ),
    ('s1 D32 h2 e1d1', 'MoGDEGroundAwareFusion', dict(attn_stride=1)),
    (
        's2 D64 h4 e1d1 ffn128',
        'MoGDEGroundAwareFusion',
        dict(attn_stride=2, embed_dims=64, num_heads=4, ffn_channels=128),
    ),
    ('s2 D32 h2 e2d2', 'MoGDEGroundAwareFusion', dict(num_encoder_layers=2, num_decoder_layers=2)),
    ('s2 D32 h2 e1d1 (default)', 'MoGDEGroundAwareFusion', dict()),
    ('s2 D32 h1 e1d1', 'MoGDEGroundAwareFusion', dict(num_heads=1)),
    ('s2 D32 h2 e1d1, no dec. self-attn', 'MoGDEGroundAwareFusion', dict(decoder_self_attn=False)),
    ('s4 D32 h2 e1d1', 'MoGDEGroundAwareFusion', dict(attn_stride=4)),
    ('conv fusion (default)', 'MoGDEConvFusion', dict()),
]


# ----------------------------------------------------------------------------- helpers


def _status_kib(field: str) -> int:
    with open('/proc/self/status') as f:
        for line in f:
            if line.startswith(field + ':'):
                return int(line.split()[1])
    raise RuntimeError(f'/proc/self/status has no {field} line (Linux only)')


def _rss_now() -> int:
    return _status_kib('VmRSS') * 1024


def _reset_peak() -> bool:
    """Reset the RSS high-water mark (VmHWM) to the current RSS (Linux >= 4.0)."""
    try:
        with open('/proc/self/clear_refs', 'w') as f:
            f.write('5')
        return True
    except OSError:
        return False


def _rss_peak() -> int:
    try:
        return _status_kib('VmHWM') * 1024
    except RuntimeError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: KiB


def _median_time(fn: Callable[[], Any], reps: int) -> float:
    fn()  # warm-up (caches, weight reorders)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _dense_bytes(h: int, w: int, heads: int) -> int:
    """Estimated peak of ``dense_window_attention_reference``: two float32 (heads, N, N) score
    tensors alive at once, the int32 offsets and the bool mask."""
    n = h * w
    return n * n * (2 * 4 * heads + 4 + 1)


def _ground_ramp(h: int, w: int) -> torch.Tensor:
    """A plausible ground disparity map ``(1, 1, h, w)``: 0 above a horizon at 40 % of the
    height, growing linearly to 65 (input pixels) at the bottom row, like the GDE's map of a
    zero-pose KITTI frame."""
    v = torch.arange(h, dtype=torch.float32)
    col = 65.0 * ((v - 0.4 * h) / (0.6 * h)).clamp(min=0.0)
    return col.view(1, 1, h, 1).expand(1, 1, h, w).contiguous()


def _build_fusion(type_name: str, kwargs: Dict[str, Any]) -> torch.nn.Module:
    from mmdet3d.registry import MODELS

    import mogde_plugin.models.necks.conv_fusion  # noqa: F401  (registers)
    import mogde_plugin.models.necks.gdf  # noqa: F401  (registers)

    cfg = dict(type=type_name, in_channels=FEAT_SHAPE[1], **kwargs)
    if 'zero_init_output' not in kwargs:
        cfg['zero_init_output'] = False  # time real work, not a zero projection
    return MODELS.build(cfg).eval()


def _build_smoke() -> torch.nn.Module:
    import mmdet3d
    from mmdet3d.registry import MODELS
    from mmdet3d.utils import register_all_modules
    from mmengine.config import Config

    register_all_modules(init_default_scope=True)
    path = os.path.join(os.path.dirname(mmdet3d.__file__), '.mim', 'configs', SMOKE_CONFIG)
    if not os.path.isfile(path):
        raise FileNotFoundError(f'SMOKE config not found at {path} (mmdet3d 1.4 package data)')
    cfg = Config.fromfile(path)
    cfg.model.neck.use_dcn = False  # mmcv's DCN is very slow on CPU (DESIGN.md §6)
    cfg.model.backbone.init_cfg = None  # no download; random weights time the same
    return MODELS.build(cfg.model).eval()


# KITTI's P2 focal length and principal point, rescaled to the 1280 x 384 network input.
_KITTI_K = [[721.54, 0.0, 609.56 * 1280 / 1242], [0.0, 721.54, 172.85 * 384 / 375], [0, 0, 1]]
GDE_METAS = [dict(input_cam2img=_KITTI_K, batch_input_shape=IMAGE_SHAPE[2:])]


def _build_gde() -> Optional[torch.nn.Module]:
    """The project's GDE neck (pose head + ground disparity map), or None if unavailable."""
    try:
        from mmdet3d.registry import MODELS

        import mogde_plugin.models.necks.gde  # noqa: F401  (registers)

        return MODELS.build(dict(type='MoGDEGroundDepthEstimator')).eval()
    except (ImportError, KeyError) as err:  # not written yet / not registered
        print(f'GDE unavailable ({err!r}): budget without it', file=sys.stderr)
        return None


def _smoke_forward(
    smoke: torch.nn.Module,
    image: torch.Tensor,
    fusion: Optional[torch.nn.Module] = None,
    ground: Optional[torch.Tensor] = None,
    gde: Optional[torch.nn.Module] = None,
    metas: Optional[List[dict]] = None,
) -> Any:
    feats = smoke.neck(smoke.backbone(image))
    if gde is not None:
        ground = gde(feats[0], GDE_METAS if metas is None else metas)['ground_depth']
    if fusion is not None:
        feats = [fusion(feats[0], ground)]
    return smoke.bbox_head(feats)


# ----------------------------------------------------------------------------- worker


def _worker(spec: Dict[str, Any]) -> Dict[str, Any]:
    """Run one forward described by ``spec`` in this (fresh) process; return its peak memory.

    A first forward at a small size runs the same code paths (lazily loaded kernels, thread
    pools, one-off buffers) so that they do not count as the measured forward's memory."""
    torch.set_num_threads(spec['threads'])
    torch.manual_seed(0)
    kind = spec['kind']
    if kind == 'attn':
        from mogde_plugin.models.layers.window_attention import (
            dense_window_attention_reference,
            window_attention,
        )

        heads, dims = spec['heads'], spec['channels'] // spec['heads']

        def make(h: int, w: int) -> Callable[[], Any]:
            q, k, v = (torch.randn(1, heads, h, w, dims) for _ in range(3))
            if spec['method'] == 'window':
                return lambda: window_attention(q, k, v, spec['window_size'], spec['block_size'])
            return lambda: dense_window_attention_reference(q, k, v, spec['window_size'])

        small, full = make(8, 16), make(spec['h'], spec['w'])
    elif kind == 'gdf':
        module = _build_fusion('MoGDEGroundAwareFusion', spec.get('kwargs', {}))

        def make(h: int, w: int) -> Callable[[], Any]:
            feats, ground = torch.randn(1, FEAT_SHAPE[1], h, w), _ground_ramp(h, w)
            return lambda: module(feats, ground)

        small, full = make(8, 16), make(spec['h'], spec['w'])
    elif kind == 'smoke':
        smoke = _build_smoke()
        fusion = None
        if spec.get('fusion') is not None:
            fusion = _build_fusion(spec['fusion']['type'], spec['fusion']['kwargs'])
        gde = _build_gde() if spec.get('gde') else None

        def make(h: int, w: int) -> Callable[[], Any]:
            image, ground = torch.randn(1, 3, h, w), _ground_ramp(h // 4, w // 4)
            metas = [dict(GDE_METAS[0], batch_input_shape=(h, w))]
            return lambda: _smoke_forward(smoke, image, fusion, ground, gde, metas)

        small, full = make(64, 128), make(*IMAGE_SHAPE[2:])
    else:
        raise ValueError(f'unknown worker kind {kind!r}')
    import gc

    with torch.no_grad():
        small()
    gc.collect()
    _reset_peak()  # else the mark may still hold an import-time peak
    before, peak_before = _rss_now(), _rss_peak()
    with torch.no_grad():
        out = full()
    peak_after = _rss_peak()
    del out
    gc.collect()
    result = dict(
        peak_delta=peak_after - before,
        valid=peak_after > peak_before,
        tensor_peak=_tensor_peak(full),
    )
    if spec.get('train'):
        result['train_tensor_peak'] = _tensor_peak(full, train=True)
    return result


def _tensor_peak(fn: Callable[[], Any], train: bool = False) -> int:
    """Peak bytes of live CPU tensors during ``fn()`` (``train``: forward + backward of the sum
    of all outputs) beyond those alive when it starts, from the torch profiler's memory timeline
    (allocations and frees of every tensor, in time order; independent of the allocator and of
    fragmentation)."""
    import tempfile

    from torch.profiler import ProfilerActivity, profile
    from torch.utils._pytree import tree_flatten

    with profile(
        activities=[ProfilerActivity.CPU], profile_memory=True, record_shapes=True, with_stack=True
    ) as prof:
        with torch.set_grad_enabled(train):
            out = fn()
            if train:
                leaves = [t for t in tree_flatten(out)[0] if isinstance(t, torch.Tensor)]
                sum(t.float().sum() for t in leaves).backward()
        del out
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, 'timeline.json')
        with warnings.catch_warnings():  # deprecated in favour of a CUDA-only API
            warnings.simplefilter('ignore', FutureWarning)
            prof.export_memory_timeline(path, device='cpu')
        with open(path) as f:
            _, sizes = json.load(f)
    totals = [sum(row) for row in sizes]
    return max(totals) - totals[0] if totals else 0


def _measure_memory(spec: Dict[str, Any]) -> Dict[str, Any]:
    proc = subprocess.run(
        [sys.executable, os.path.abspath(__file__), '--worker', json.dumps(spec)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    if proc.returncode != 0:
        raise RuntimeError(f'memory worker failed for {spec}:\n{proc.stderr[-2000:]}')
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _fmt_mem(m: Dict[str, Any]) -> str:
    """'tensor peak / RSS peak' in MiB."""
    mib = m['peak_delta'] / 2**20
    rss = f'{mib:.1f}' if m['valid'] else f'<= {mib:.1f}'
    return f'{m["tensor_peak"] / 2**20:.1f} / {rss}'


def _mib_ratio(m: Dict[str, Any], ref: Dict[str, Any], key: str) -> str:
    return f'{m[key] / 2**20:.1f} ({m[key] / ref[key]:.3f})'


# ----------------------------------------------------------------------------- sections


def _scaling_row(
    args: argparse.Namespace, gdf: torch.nn.Module, h: int, w: int, channels: int, heads: int
) -> Dict[str, Any]:
    from mogde_plugin.models.layers.window_attention import (
        dense_window_attention_reference,
        window_attention,
    )

    k, b, n = 7, 8, h * w
    torch.manual_seed(0)
    q, kk, v = (torch.randn(1, heads, h, w, channels // heads) for _ in range(3))
    feats, ground = torch.randn(1, channels, h, w), _ground_ramp(h, w)
    reps = max(1, min(args.rounds, int(2e5 // n)))
    row: Dict[str, Any] = dict(h=h, w=w, tokens=n, dense_est_gb=_dense_bytes(h, w, heads) / 1e9)
    spec = dict(kind='attn', h=h, w=w, heads=heads, channels=channels, window_size=k,
                block_size=b, threads=args.threads)  # fmt: skip
    with torch.no_grad():
        row['window_s'] = _median_time(lambda: window_attention(q, kk, v, k, b), reps)
        row['window_mem'] = _measure_memory(dict(spec, method='window'))
        if _dense_bytes(h, w, heads) <= args.dense_limit_gb * 1e9:
            row['dense_s'] = _median_time(
                lambda: dense_window_attention_reference(q, kk, v, k), reps
            )
            row['dense_mem'] = _measure_memory(dict(spec, method='dense'))
            diff = window_attention(q, kk, v, k, b) - dense_window_attention_reference(q, kk, v, k)
            row['max_abs_diff'] = float(diff.abs().max())
        row['gdf_s'] = _median_time(lambda: gdf(feats, ground), reps)
    row['gdf_mem'] = _measure_memory(dict(kind='gdf', h=h, w=w, threads=args.threads))
    return row


def run_scaling(args: argparse.Namespace) -> Dict[str, Any]:
    channels, heads = 64, args.heads
    gdf = _build_fusion('MoGDEGroundAwareFusion', {})
    rows = []
    for h, w in args.sizes:
        rows.append(_scaling_row(args, gdf, h, w, channels, heads))
        print(f'scaling {h}x{w} done', file=sys.stderr)
    return dict(channels=channels, heads=heads, window_size=7, block_size=8, rows=rows)


def run_budget(args: argparse.Namespace) -> Dict[str, Any]:
    smoke = _build_smoke()
    gde = _build_gde()
    image = torch.randn(*IMAGE_SHAPE)
    fusions = {name: _build_fusion(t, kw) for name, t, kw in VARIANTS}
    with torch.no_grad():
        feats = smoke.neck(smoke.backbone(image))[0]
        if gde is not None:
            ground = gde(feats, GDE_METAS)['ground_depth']
        else:
            ground = _ground_ramp(*FEAT_SHAPE[2:])
        items: Dict[str, Callable[[], Any]] = {'SMOKE': lambda: _smoke_forward(smoke, image)}
        if gde is not None:
            items['GDE'] = lambda: gde(feats, GDE_METAS)
        for name, module in fusions.items():
            items[name] = lambda m=module: m(feats, ground)
        for fn in items.values():
            fn()  # warm-up
        wall: Dict[str, List[float]] = {name: [] for name in items}
        cpu: Dict[str, List[float]] = {name: [] for name in items}
        rng = random.Random(0)
        for r in range(args.rounds):
            order = list(items)
            rng.shuffle(order)
            for name in order:
                t0, c0 = time.perf_counter(), time.process_time()
                items[name]()
                wall[name].append(time.perf_counter() - t0)
                cpu[name].append(time.process_time() - c0)
            print(f'budget round {r + 1}/{args.rounds} done', file=sys.stderr)
    med = {name: statistics.median(ts) for name, ts in wall.items()}
    med_cpu = {name: statistics.median(ts) for name, ts in cpu.items()}
    t_gde, c_gde = med.get('GDE', 0.0), med_cpu.get('GDE', 0.0)
    with_gde = gde is not None
    smoke_mem = _measure_memory(dict(kind='smoke', train=True, threads=args.threads))
    rows = []
    for name, t, kw in VARIANTS:
        mem = _measure_memory(
            dict(
                kind='smoke',
                fusion=dict(type=t, kwargs=kw),
                gde=with_gde,
                train=True,
                threads=args.threads,
            )
        )
        print(f'budget memory {name} done', file=sys.stderr)
        params = sum(p.numel() for p in fusions[name].parameters())
        rows.append(
            dict(
                name=name,
                type=t,
                kwargs=kw,
                params=params,
                time_s=med[name],
                cpu_s=med_cpu[name],
                time_ratio=(med['SMOKE'] + med[name]) / med['SMOKE'],
                total_ratio=(med['SMOKE'] + t_gde + med[name]) / med['SMOKE'],
                cpu_total_ratio=(med_cpu['SMOKE'] + c_gde + med_cpu[name]) / med_cpu['SMOKE'],
                mem=mem,
                tensor_ratio=mem['tensor_peak'] / smoke_mem['tensor_peak'],
                rss_ratio=mem['peak_delta'] / smoke_mem['peak_delta'],
                train_ratio=mem['train_tensor_peak'] / smoke_mem['train_tensor_peak'],
            )
        )
    return dict(
        smoke_time_s=med['SMOKE'],
        smoke_cpu_s=med_cpu['SMOKE'],
        gde_time_s=t_gde if with_gde else None,
        gde_cpu_s=c_gde if with_gde else None,
        smoke_mem=smoke_mem,
        rows=rows,
    )


# ----------------------------------------------------------------------------- report


def _markdown(result: Dict[str, Any]) -> str:
    meta = result['meta']
    lines = ['# GDF benchmarks', '', f'Written by `{meta["command"]}`.']
    lines += [
        '',
        f'torch {meta["torch"]}, {meta["cpu_count"]} CPU(s) visible, rounds = {meta["rounds"]}. '
        'Times are medians of interleaved runs in one process; absolute CPU times are '
        'indicative only, compare the ratios. On a machine shared with other jobs (load '
        'average above the core count) 2-thread timings of small operators are dominated by '
        'waits for a descheduled OpenMP thread; the 1-thread ratios are then the reliable ones.',
        '',
        'Memory, each in a fresh process, beyond what was alive before the pass: **tensors** = '
        "peak bytes of live tensors from the torch profiler's memory timeline (deterministic "
        'and independent of the allocator and fragmentation; per-thread kernel buffers make it '
        'differ slightly between thread counts); **RSS** = resident-set '
        'high-water mark during the pass (reset just before) minus the RSS before it: what the '
        'OS saw, allocator caching and fragmentation included, so it varies between repeats '
        '(about +-15 % seen for SMOKE here; `<=`: the mark did not move, an upper bound).',
    ]
    summary = []
    for run in result['runs']:
        for r in run.get('budget', {}).get('rows', []):
            if r['name'].endswith('(default)') and r['type'] == 'MoGDEGroundAwareFusion':
                summary.append(
                    f'{run["threads"]} thread(s): SMOKE + GDE + GDF = {r["total_ratio"]:.3f} x '
                    f'SMOKE in time ({r["cpu_total_ratio"]:.3f} in CPU time), '
                    f'{r["tensor_ratio"]:.3f} x in inference peak tensor memory, '
                    f'{r["train_ratio"]:.3f} x in training peak tensor memory'
                )
    if summary:
        lines += ['', 'Default GDF (`MoGDEGroundAwareFusion()`): ' + '; '.join(summary) + '.']
    for run in result['runs']:
        lines += _markdown_run(run, meta)
    return '\n'.join(lines) + '\n'


def _markdown_run(result: Dict[str, Any], meta: Dict[str, Any]) -> List[str]:
    lines = [
        '',
        f'## {result["threads"]} thread(s) (load average at start: {result["loadavg"]})',
    ]
    if 'scaling' in result:
        s = result['scaling']
        lines += [
            '',
            '### Scaling: window attention vs dense masked attention, and the GDF neck',
            '',
            f'Attention: C = {s["channels"]} in {s["heads"]} heads, window {s["window_size"]}, '
            f'block {s["block_size"]}, float32, batch 1, inference. Dense = `dense_window_'
            'attention_reference` (N x N mask and scores); skipped where its estimated peak '
            f'exceeds {meta["dense_limit_gb"]} GB. GDF = `MoGDEGroundAwareFusion()` defaults on '
            'features (1, 64, H, W) (its attention runs on the H/2 x W/2 grid). Memory columns: '
            'tensors / RSS, MiB.',
            '',
            '| H x W | tokens N | window ms | window us/token | window MiB | window B/token '
            '(tensors) | dense ms | dense MiB | dense est. GB | max abs diff | GDF ms '
            '| GDF us/token | GDF MiB |',
            '|---|---|---|---|---|---|---|---|---|---|---|---|---|',
        ]
        for r in s['rows']:
            n = r['tokens']
            wm = r['window_mem']
            dense = (
                (f'{r["dense_s"] * 1e3:.1f}', _fmt_mem(r['dense_mem']), f'{r["max_abs_diff"]:.1e}')
                if 'dense_s' in r
                else ('skipped', '-', '-')
            )
            lines.append(
                f'| {r["h"]} x {r["w"]} | {n} | {r["window_s"] * 1e3:.1f} | '
                f'{r["window_s"] / n * 1e6:.2f} | {_fmt_mem(wm)} | {wm["tensor_peak"] / n:.0f} | '
                f'{dense[0]} | {dense[1]} | {r["dense_est_gb"]:.2f} | {dense[2]} | '
                f'{r["gdf_s"] * 1e3:.1f} | {r["gdf_s"] / n * 1e6:.2f} | {_fmt_mem(r["gdf_mem"])} |'
            )
    if 'budget' in result:
        b = result['budget']
        sm = b['smoke_mem']
        gde = (
            f'GDE (`MoGDEGroundDepthEstimator()`, pose head + disparity map): '
            f'{b["gde_time_s"] * 1e3:.1f} ms wall, {b["gde_cpu_s"] * 1e3:.1f} ms CPU. '
            if b['gde_time_s'] is not None
            else 'GDE unavailable: the totals leave it out. '
        )
        lines += [
            '',
            '### Budget: SMOKE + GDE + fusion vs SMOKE at 1280 x 384, batch 1',
            '',
            'SMOKE = DLA-34 + DLANeck (`use_dcn=False`) + SMOKEMono3DHead forward (no decoding), '
            f'random weights: {b["smoke_time_s"] * 1e3:.0f} ms wall, '
            f'{b["smoke_cpu_s"] * 1e3:.0f} ms CPU; inference peak {_fmt_mem(sm)} MiB '
            f'(tensors / RSS), training (forward + backward) tensor peak '
            f'{sm["train_tensor_peak"] / 2**20:.1f} MiB. '
            + gde
            + "Fusion modules run on its 1 x 64 x 96 x 320 features and the GDE's ground map; "
            '"fusion ms" = the fusion alone (wall); "+fusion" = (SMOKE + fusion) / SMOKE; '
            '"+GDE+fusion" = (SMOKE + GDE + fusion) / SMOKE, in wall and in process CPU time '
            '(CPU time is less sensitive to other load on a shared machine). Memory = peak of a '
            'whole SMOKE + GDE + fusion pass, MiB (ratio to SMOKE alone). sN = attention '
            'stride, D = embed_dims, h = heads, eXdY = encoder / decoder layers; window 7, '
            'block 8, FFN 64 unless named.',
            '',
            '| variant | params | fusion ms | +fusion | +GDE+fusion | +GDE+fusion (CPU) '
            '| inference tensors | inference RSS | training tensors |',
            '|---|---|---|---|---|---|---|---|---|',
        ]
        for r in b['rows']:
            m = r['mem']
            rss = '' if m['valid'] else '<= '
            lines.append(
                f'| {r["name"]} | {r["params"]} | {r["time_s"] * 1e3:.1f} | '
                f'{r["time_ratio"]:.3f} | {r["total_ratio"]:.3f} | {r["cpu_total_ratio"]:.3f} | '
                f'{_mib_ratio(m, sm, "tensor_peak")} | {rss}{_mib_ratio(m, sm, "peak_delta")} | '
                f'{_mib_ratio(m, sm, "train_tensor_peak")} |'
            )
    return lines


def main(argv: Optional[List[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--json', action='store_true', help='print JSON instead of tables')
    parser.add_argument('--sections', default='scaling,budget', help='scaling,budget')
    parser.add_argument(
        '--threads', default='1,2', help='torch.set_num_threads values, one run each: 1,2'
    )
    parser.add_argument('--rounds', type=int, default=5, help='timing repetitions')
    parser.add_argument('--heads', type=int, default=2, help='heads in the scaling section')
    parser.add_argument(
        '--sizes',
        default='24x80,48x160,96x320,192x640',
        help='token grids HxW for the scaling section, comma separated',
    )
    parser.add_argument('--dense-limit-gb', type=float, default=4.0)
    parser.add_argument('--out', default=os.path.join(ROOT, 'docs', 'benchmarks_gdf.md'))
    parser.add_argument('--worker', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.worker is not None:
        print(json.dumps(_worker(json.loads(args.worker))))
        return
    try:
        args.sizes = [tuple(int(v) for v in s.split('x')) for s in args.sizes.split(',')]
    except ValueError as err:
        raise SystemExit(f'--sizes must look like 24x80,48x160; got {args.sizes!r}') from err
    sections = [s.strip() for s in args.sections.split(',') if s.strip()]
    unknown = set(sections) - {'scaling', 'budget'}
    if unknown:
        raise SystemExit(f'unknown --sections {sorted(unknown)}; choose from scaling, budget')
    try:
        thread_counts = [int(t) for t in args.threads.split(',')]
    except ValueError as err:
        raise SystemExit(f'--threads must look like 1,2; got {args.threads!r}') from err
    command = 'python tools/benchmark_gdf.py' + ''.join(
        f' {a}' for a in (sys.argv[1:] if argv is None else argv)
    )
    result: Dict[str, Any] = dict(
        meta=dict(
            command=command,
            torch=torch.__version__,
            cpu_count=os.cpu_count(),
            rounds=args.rounds,
            dense_limit_gb=args.dense_limit_gb,
        ),
        runs=[],
    )
    for n in thread_counts:
        args.threads = n
        torch.set_num_threads(n)
        run: Dict[str, Any] = dict(threads=n, loadavg=' '.join(f'{x:.2f}' for x in os.getloadavg()))
        if 'scaling' in sections:
            run['scaling'] = run_scaling(args)
        if 'budget' in sections:
            run['budget'] = run_budget(args)
        result['runs'].append(run)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        text = _markdown(result)
        print(text)
        if args.out:
            os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
            with open(args.out, 'w') as f:
                f.write(text)
            print(f'written {args.out}', file=sys.stderr)


if __name__ == '__main__':
    main()
