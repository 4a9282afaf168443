"""Benchmark SMOKE against SMOKE + MoGDE: latency, peak memory and parameters per image.

Four models, each built through the registry from the project's configs (``model`` of the config,
``backbone.init_cfg=None`` so nothing downloads; random weights time the same):

- ``SMOKE``: ``configs/smoke/smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py``;
- ``SMOKE + GDE``: ``configs/mogde/mogde_smoke_dla34_gn-all_4xb8-6x_kitti-mono3d.py`` with
  ``fusion=None`` (pose head + ground depth map, the head sees the plain features);
- ``SMOKE + GDE + GDF``: the MoGDE config as shipped (ground-aware transformer fusion);
- ``SMOKE + GDE + conv fusion``: the MoGDE config with ``fusion=MoGDEConvFusion``.

Each model runs its own config's real test pipeline (``LoadImageFromFileMono3D``,
``AffineResize`` / ``MoGDEAffineResize`` to 1280 x 384, packing) on one real kitti_mini frame,
then ``model.test_step`` (data preprocessor, backbone, neck, GDE, fusion, head, SMOKE's box
decoding) at batch 1 in eval mode under ``torch.no_grad()``. Everything is measured twice: with
the published DLANeck (``use_dcn=True``, mmcv's deformable convolution, very slow on CPU) and
with ``use_dcn=False``; the overheads quoted are for ``use_dcn=False`` (the stricter case: the
MoGDE parts are a larger share of a faster detector).

Latency: the four models of one setting (DCN on / off, torch threads) are built in one process
and timed round-robin (each round calls every model once, starting one model later each round),
after one warm-up call each; the figure is the median over rounds, in wall time and in process
CPU time, plus the per-round ratio to SMOKE. All four get the same SMOKE weights (same seed,
checked), so they differ only by the MoGDE modules. Forward hooks on the sub-modules time the
stages of the same calls (backbone, neck, GDE pose head, GDE, GDF in/out projections, encoder,
decoder, head). ``use_dcn=False`` is timed at every ``--threads`` value, DCN at the first; the
headline ``overhead_latency`` / ``overhead_memory`` are ``use_dcn=False`` at the first.

Peak memory: each model runs in a fresh subprocess, which builds it, runs one warm-up call, then
one call under ``torch.profiler`` with ``profile_memory=True``: the running sum of every tensor
allocation and free the profiler records during that call, maximised over time, is the extra
tensor memory the call needs at its peak (activations and workspaces; the weights and the input
exist before and are reported apart). It counts bytes requested through torch's CPU allocator,
so it is exact and repeatable, unlike the resident set size. As a cross-check (``use_dcn=False``)
the same process also measures a plain call by the resident-set high-water mark (``VmHWM``,
reset just before, minus ``VmRSS`` just before), with glibc's dynamic mmap threshold disabled
(``MALLOC_MMAP_THRESHOLD_``) so that large freed blocks go back to the OS.

Further sections: ``options`` times ``MoGDEGroundAwareFusion`` options on the real fusion inputs
against full SMOKE calls (what each option would give); ``profile`` lists the top operators of
SMOKE + GDE + GDF (``torch.profiler``); ``allocator`` repeats the ``use_dcn=False`` timing in a
subprocess with glibc malloc tuned not to unmap freed memory (separates page-fault cost from
work); ``gdf`` is ``tools/benchmark_gdf.py``'s ``run_scaling`` (GDF alone at growing sizes, window
vs dense masked attention). The measurements are saved to ``--raw`` after every section;
``--render RAW`` writes the doc / JSON from such a file without measuring.

Usage::

    python tools/benchmark.py                   # table on stdout, written to docs/benchmarks.md
    python tools/benchmark.py --json            # one JSON object on stdout (and the doc)
    python tools/benchmark.py --repeats 7 --dcn-repeats 3 --threads 1,2 --out docs/benchmarks.md
    python tools/benchmark.py --sections nodcn,memory --threads 2 --out ''   # quick, no doc
"""

from __future__ import annotations

import argparse
import copy
import datetime
import gc
import json
import os
import pickle
import platform
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
for _p in (ROOT, os.path.join(ROOT, 'tools')):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import torch  # noqa: E402

SMOKE_CONFIG = os.path.join(
    ROOT, 'configs', 'smoke', 'smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py'
)
MOGDE_CONFIG = os.path.join(
    ROOT, 'configs', 'mogde', 'mogde_smoke_dla34_gn-all_4xb8-6x_kitti-mono3d.py'
)
KITTI_ROOT = '/work/shared/kitti_mini'
DEFAULT_FRAME = '000002'  # first frame of kitti_mini's val split

#: name -> (config, model overrides); ``fusion`` keys replace the config's fusion entry.
VARIANTS: Dict[str, Tuple[str, Dict[str, Any]]] = {
    'SMOKE': (SMOKE_CONFIG, {}),
    'SMOKE + GDE': (MOGDE_CONFIG, dict(fusion=None)),
    'SMOKE + GDE + GDF': (MOGDE_CONFIG, {}),
    'SMOKE + GDE + conv fusion': (
        MOGDE_CONFIG,
        dict(fusion=dict(type='MoGDEConvFusion', in_channels=64)),
    ),
}
BASELINE = 'SMOKE'
TARGET = 'SMOKE + GDE + GDF'
GOAL = 1.15

#: stage name -> dotted sub-module paths whose forward times add up to it (hooks).
STAGES: Dict[str, Tuple[str, ...]] = {
    'preprocess': ('data_preprocessor',),
    'backbone': ('backbone',),
    'neck': ('neck',),
    'GDE pose head': ('gde.pose_head',),
    'GDE (whole)': ('gde',),
    'fusion (whole)': ('fusion',),
    'GDF in_proj': ('fusion.in_proj',),
    'GDF depth embed': ('fusion.depth_embed',),
    'GDF encoder': ('fusion.encoder.*',),
    'GDF decoder': ('fusion.decoder.*',),
    'GDF out_proj': ('fusion.out_proj',),
    'head forward': ('bbox_head',),
}


# ----------------------------------------------------------------------------- building


def _register() -> None:
    from mmdet3d.utils import register_all_modules

    register_all_modules(init_default_scope=True)
    import mogde_plugin  # noqa: F401  (registers the MoGDE modules and transforms)


def load_config(variant: str, use_dcn: bool) -> Any:
    """The mmengine ``Config`` of ``variant`` with ``neck.use_dcn`` set and no pretrained init.

    Args:
        variant: a key of :data:`VARIANTS`.
        use_dcn: DLANeck's ``use_dcn``.

    Returns:
        the config (its ``model`` and ``test_dataloader`` are used).
    """
    from mmengine.config import Config

    if variant not in VARIANTS:
        raise KeyError(f'unknown variant {variant!r}; choose from {list(VARIANTS)}')
    path, overrides = VARIANTS[variant]
    if not os.path.isfile(path):
        raise FileNotFoundError(f'config of {variant!r} not found: {path}')
    cfg = Config.fromfile(path)
    cfg.model.backbone.init_cfg = None  # no download
    cfg.model.neck.use_dcn = use_dcn
    for key, value in overrides.items():
        cfg.model[key] = copy.deepcopy(value)
    return cfg


def build_model(cfg: Any, seed: int = 0) -> torch.nn.Module:
    """Build ``cfg.model`` through mmdet3d's registry, in eval mode, from ``seed``.

    The detector builds backbone, neck and head first, then GDE and fusion, so with the same
    seed every variant gets the same SMOKE weights (checked by :func:`check_shared_weights`):
    the models differ only by the MoGDE modules, and data-dependent speed (e.g. denormals of
    random weights) cannot differ between them."""
    from mmdet3d.registry import MODELS

    _register()
    torch.manual_seed(seed)
    return MODELS.build(cfg.model).eval()


def check_shared_weights(models: Dict[str, torch.nn.Module]) -> None:
    """Raise unless every model has the baseline's backbone, neck and head weights."""
    ref = models[BASELINE].state_dict()
    for name, model in models.items():
        state = model.state_dict()
        for key, value in ref.items():
            if key not in state or not torch.equal(state[key], value):
                raise RuntimeError(f"{name}: weight {key!r} differs from {BASELINE}'s")


def _write_info_file(frame: str, out_dir: str) -> str:
    """A one-frame mmdet3d 1.4 info file of kitti_mini ``frame`` (with its ground pose)."""
    from mogde_plugin.datasets.kitti_converter import get_frame_info

    info = get_frame_info(KITTI_ROOT, frame, 'train')
    data = dict(
        metainfo=dict(
            categories={'Pedestrian': 0, 'Cyclist': 1, 'Car': 2},
            dataset='kitti',
            info_version='1.1',
        ),
        data_list=[info],
    )
    path = os.path.join(out_dir, f'kitti_mini_{frame}_infos.pkl')
    with open(path, 'wb') as f:
        pickle.dump(data, f)
    return path


def make_batch(cfg: Any, ann_file: str) -> Dict[str, Any]:
    """Run ``cfg``'s test dataset pipeline on the frame of ``ann_file``; a batch of one.

    Args:
        cfg: a config from :func:`load_config`.
        ann_file: a one-frame info file (:func:`_write_info_file`).

    Returns:
        ``dict(inputs=dict(img=[(3, H, W)]), data_samples=[Det3DDataSample])`` as the test
        dataloader gives it (``pseudo_collate``).
    """
    from mmdet3d.registry import DATASETS
    from mmengine.dataset import pseudo_collate

    _register()
    ds_cfg = copy.deepcopy(cfg.test_dataloader.dataset)
    ds_cfg.data_root = KITTI_ROOT
    ds_cfg.ann_file = ann_file
    ds_cfg.data_prefix = dict(img='training/image_2')
    dataset = DATASETS.build(ds_cfg)
    if len(dataset) != 1:
        raise RuntimeError(f'{ann_file}: expected one frame, the dataset has {len(dataset)}')
    return pseudo_collate([dataset[0]])


def count_params(model: torch.nn.Module) -> Dict[str, int]:
    """Parameter count and bytes of parameters + buffers."""
    n = sum(p.numel() for p in model.parameters())
    nbytes = sum(t.numel() * t.element_size() for t in model.parameters())
    nbytes += sum(t.numel() * t.element_size() for t in model.buffers())
    return dict(params=n, weight_bytes=nbytes)


def run_once(model: torch.nn.Module, batch: Dict[str, Any]) -> Any:
    """One real predict call (``test_step``: preprocess, forward, decoding) under no_grad."""
    data = dict(inputs=batch['inputs'], data_samples=copy.deepcopy(batch['data_samples']))
    with torch.no_grad():
        return model.test_step(data)


# ----------------------------------------------------------------------------- stage timing


class StageTimer:
    """Wall time of sub-module forwards (forward pre/post hooks), summed per stage per call."""

    def __init__(self, model: torch.nn.Module) -> None:
        self.current: Dict[str, float] = {}
        self.handles = []
        modules = dict(model.named_modules())
        for stage, patterns in STAGES.items():
            for pattern in patterns:
                if pattern.endswith('.*'):
                    parent = modules.get(pattern[:-2])
                    targets = list(parent.children()) if parent is not None else []
                else:
                    targets = [modules[pattern]] if pattern in modules else []
                for module in targets:
                    self._hook(module, stage)

    def _hook(self, module: torch.nn.Module, stage: str) -> None:
        starts: List[float] = []

        def pre(_m: torch.nn.Module, _args: Any) -> None:
            starts.append(time.perf_counter())

        def post(_m: torch.nn.Module, _args: Any, _out: Any) -> None:
            dt = time.perf_counter() - starts.pop()
            self.current[stage] = self.current.get(stage, 0.0) + dt

        self.handles.append(module.register_forward_pre_hook(pre))
        self.handles.append(module.register_forward_hook(post))

    def take(self) -> Dict[str, float]:
        """The stage times of the calls since the last ``take``; resets."""
        out, self.current = self.current, {}
        return out

    def remove(self) -> None:
        for h in self.handles:
            h.remove()


def time_models(
    models: Dict[str, torch.nn.Module],
    batches: Dict[str, Dict[str, Any]],
    repeats: int,
    log: Callable[[str], None],
) -> Dict[str, Dict[str, Any]]:
    """Round-robin timing of ``models`` (same keys as ``batches``); medians over ``repeats``.

    Returns:
        name -> ``dict(wall_s, cpu_s, wall_all, cpu_all, stages={stage: median s},
        decode_s)`` where ``decode_s`` is the median of wall minus the hooked stages
        (SMOKE's box decoding and the glue between modules).
    """
    names = list(models)
    timers = {n: StageTimer(models[n]) for n in names}
    for n in names:  # warm-up
        run_once(models[n], batches[n])
        timers[n].take()
    wall: Dict[str, List[float]] = {n: [] for n in names}
    cpu: Dict[str, List[float]] = {n: [] for n in names}
    stages: Dict[str, List[Dict[str, float]]] = {n: [] for n in names}
    for r in range(repeats):
        order = names[r % len(names) :] + names[: r % len(names)]
        for n in order:
            t0, c0 = time.perf_counter(), time.process_time()
            run_once(models[n], batches[n])
            wall[n].append(time.perf_counter() - t0)
            cpu[n].append(time.process_time() - c0)
            stages[n].append(timers[n].take())
        log(f'  round {r + 1}/{repeats}: ' + ', '.join(f'{n} {wall[n][-1]:.2f}s' for n in names))
    for t in timers.values():
        t.remove()
    out: Dict[str, Dict[str, Any]] = {}
    top = ('preprocess', 'backbone', 'neck', 'GDE (whole)', 'fusion (whole)', 'head forward')
    for n in names:
        keys = sorted({k for s in stages[n] for k in s})
        med = {k: statistics.median(s.get(k, 0.0) for s in stages[n]) for k in keys}
        rest = [w - sum(s.get(k, 0.0) for k in top) for w, s in zip(wall[n], stages[n])]
        out[n] = dict(
            wall_s=statistics.median(wall[n]),
            cpu_s=statistics.median(cpu[n]),
            wall_all=wall[n],
            cpu_all=cpu[n],
            stages=med,
            decode_s=statistics.median(rest),
        )
    return out


# ----------------------------------------------------------------------------- memory


def profiler_peak(fn: Callable[[], Any]) -> int:
    """Peak extra tensor memory (bytes) of ``fn()``: the maximum over time of the running sum
    of the CPU allocations and frees ``torch.profiler`` records during the call."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        fn()
    events = [e for e in prof.profiler.kineto_results.events() if e.name() == '[memory]']
    events.sort(key=lambda e: e.start_ns())
    running, peak = 0, 0
    for e in events:
        if str(e.device_type()).endswith('CPU'):
            running += e.nbytes()
            peak = max(peak, running)
    return peak


def _memory_worker(spec: Dict[str, Any]) -> Dict[str, Any]:
    """In a fresh process: build ``spec['variant']``, warm up, measure one call by the RSS
    high-water mark (if ``spec['rss']``, default True), then one under torch.profiler."""
    from benchmark_gdf import _reset_peak, _rss_now, _rss_peak

    torch.set_num_threads(spec['threads'])
    torch.manual_seed(0)
    cfg = load_config(spec['variant'], spec['use_dcn'])
    model = build_model(cfg)
    batch = make_batch(cfg, spec['ann_file'])
    run_once(model, batch)  # warm-up: lazily loaded kernels, thread pools, cached masks
    out = count_params(model)
    if spec.get('rss', True):
        gc.collect()
        out['rss_reset_ok'] = _reset_peak()
        before = _rss_now()
        run_once(model, batch)
        out['rss_peak_delta_bytes'] = _rss_peak() - before
    gc.collect()
    out['alloc_peak_bytes'] = profiler_peak(lambda: run_once(model, batch))
    return out


def measure_memory(spec: Dict[str, Any]) -> Dict[str, Any]:
    """Run :func:`_memory_worker` in a fresh subprocess (glibc mmap threshold fixed)."""
    env = dict(os.environ, MALLOC_MMAP_THRESHOLD_='131072', PYTHONWARNINGS='ignore')
    proc = subprocess.run(
        [sys.executable, os.path.abspath(__file__), '--worker', json.dumps(spec)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
    )
    if proc.returncode != 0:
        raise RuntimeError(f'memory worker failed for {spec}:\n{proc.stderr[-3000:]}')
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ----------------------------------------------------------------------------- profile


def profile_ops(model: torch.nn.Module, batch: Dict[str, Any], top: int = 15) -> List[dict]:
    """The ``top`` operators of one call by self CPU time (torch.profiler)."""
    from torch.profiler import ProfilerActivity, profile

    run_once(model, batch)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        run_once(model, batch)
    rows = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in rows) or 1.0
    return [
        dict(
            op=e.key,
            calls=e.count,
            self_ms=e.self_cpu_time_total / 1e3,
            share=e.self_cpu_time_total / total,
        )
        for e in rows[:top]
    ]


# ----------------------------------------------------------------------------- GDF options

#: GDF configurations timed on the real features (options of ``MoGDEGroundAwareFusion``).
GDF_OPTIONS: List[Tuple[str, Dict[str, Any]]] = [
    ('default (s2 D32 h2 e1d1 w7 b8 ffn64 k3)', {}),
    ('no decoder self-attn', dict(decoder_self_attn=False)),
    ('h1', dict(num_heads=1)),
    ('ffn kernel 1', dict(ffn_kernel_size=1)),
    ('block 16', dict(block_size=16)),
    ('window 5', dict(window_size=5)),
    ('D16 h1 ffn32', dict(embed_dims=16, num_heads=1, ffn_channels=32)),
    ('s4', dict(attn_stride=4)),
    ('s4, no decoder self-attn', dict(attn_stride=4, decoder_self_attn=False)),
    (
        's4 D16 h1 ffn32, no decoder self-attn',
        dict(attn_stride=4, embed_dims=16, num_heads=1, ffn_channels=32, decoder_self_attn=False),
    ),
    ('s1 (full resolution)', dict(attn_stride=1)),
]


def time_gdf_options(
    use_dcn: bool, ann_file: str, repeats: int, log: Callable[[str], None]
) -> Dict[str, Any]:
    """What each GDF option would give: SMOKE + GDE + GDF(option) / SMOKE, measured.

    Per round (round-robin): one full call of SMOKE and of SMOKE + GDE (the real predict path),
    then every GDF option on the real inputs of the fusion (the neck's stride-4 features and
    the GDE's ground depth map of the same frame). The estimate of an option is
    ``(t[SMOKE + GDE] + t[option]) / t[SMOKE]``; the shipped default is also run as a full
    model in the latency table, so the two can be compared.
    """
    from mmdet3d.registry import MODELS

    cfgs = {n: load_config(n, use_dcn) for n in (BASELINE, 'SMOKE + GDE', TARGET)}
    models = {n: build_model(c) for n, c in cfgs.items()}
    batches = {n: make_batch(c, ann_file) for n, c in cfgs.items()}
    captured: Dict[str, Any] = {}

    def grab(_m: torch.nn.Module, args: Tuple[Any, ...]) -> None:
        captured['args'] = tuple(a.detach().clone() for a in args)

    handle = models[TARGET].fusion.register_forward_pre_hook(grab)
    run_once(models[TARGET], batches[TARGET])
    handle.remove()
    feats, ground = captured['args']
    del models[TARGET]
    modules = {
        name: MODELS.build(dict(type='MoGDEGroundAwareFusion', in_channels=64, **kw)).eval()
        for name, kw in GDF_OPTIONS
    }
    calls: Dict[str, Callable[[], Any]] = {
        n: (lambda n=n: run_once(models[n], batches[n])) for n in models
    }
    for name, module in modules.items():
        calls[name] = lambda m=module: m(feats, ground)
    with torch.no_grad():
        for fn in calls.values():
            fn()  # warm-up
        names = list(calls)
        wall: Dict[str, List[float]] = {n: [] for n in names}
        for r in range(repeats):
            order = names[r % len(names) :] + names[: r % len(names)]
            for n in order:
                t0 = time.perf_counter()
                calls[n]()
                wall[n].append(time.perf_counter() - t0)
            log(f'  GDF options round {r + 1}/{repeats}')
    med = {n: statistics.median(ts) for n, ts in wall.items()}
    rows = []
    for name, kw in GDF_OPTIONS:
        rows.append(
            dict(
                name=name,
                kwargs=kw,
                params=sum(p.numel() for p in modules[name].parameters()),
                fusion_s=med[name],
                overhead_latency=(med['SMOKE + GDE'] + med[name]) / med[BASELINE],
            )
        )
    return dict(
        smoke_s=med[BASELINE],
        smoke_gde_s=med['SMOKE + GDE'],
        feats_shape=list(feats.shape),
        repeats=repeats,
        rows=rows,
    )


# ----------------------------------------------------------------------------- machine


def machine_info(threads: Sequence[int]) -> Dict[str, Any]:
    """CPU model (``lscpu``), cores, torch version, threads, date, load average."""
    model = platform.processor() or 'unknown'
    try:
        out = subprocess.run(['lscpu'], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith('Model name:'):
                model = line.split(':', 1)[1].strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    import mmcv
    import mmdet3d

    return dict(
        cpu_model=model,
        cpu_count=os.cpu_count(),
        torch=torch.__version__,
        mmcv=mmcv.__version__,
        mmdet3d=mmdet3d.__version__,
        python=platform.python_version(),
        threads=list(threads),
        gpu='none (no GPU available to this task: CPU only)',
        date=datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC'),
        loadavg_start=' '.join(f'{x:.2f}' for x in os.getloadavg()),
    )


# ----------------------------------------------------------------------------- report


def _mib(b: float) -> str:
    return f'{b / 2**20:.1f}'


def _fmt(x: Optional[float], spec: str) -> str:
    return '-' if x is None else format(x, spec)


def setting_key(use_dcn: bool, threads: int) -> str:
    """Name of one measured setting, e.g. ``'use_dcn=False, threads=1'``."""
    return f'use_dcn={use_dcn}, threads={threads}'


def summarise(result: Dict[str, Any]) -> None:
    """Add per-model ratios and the headline ``overhead_latency`` / ``overhead_memory``.

    The headline is the ``use_dcn=False`` setting at the first ``--threads`` value."""
    for setting in result['settings'].values():
        lat, mem = setting.get('latency'), setting.get('memory')
        setting['ratios'] = {}
        for name in VARIANTS:
            r: Dict[str, float] = {}
            if lat:
                r['latency_ratio'] = lat[name]['wall_s'] / lat[BASELINE]['wall_s']
                r['cpu_ratio'] = lat[name]['cpu_s'] / lat[BASELINE]['cpu_s']
                # paired: each round's time over SMOKE's in the same round
                paired = [w / b for w, b in zip(lat[name]['wall_all'], lat[BASELINE]['wall_all'])]
                r['round_ratio_median'] = statistics.median(paired)
                r['round_ratio_min'], r['round_ratio_max'] = min(paired), max(paired)
            if mem:
                base, m = mem[BASELINE], mem[name]
                r['memory_ratio'] = m['alloc_peak_bytes'] / base['alloc_peak_bytes']
                r['memory_total_ratio'] = (m['alloc_peak_bytes'] + m['weight_bytes']) / (
                    base['alloc_peak_bytes'] + base['weight_bytes']
                )
                if 'rss_peak_delta_bytes' in m:
                    r['rss_ratio'] = m['rss_peak_delta_bytes'] / base['rss_peak_delta_bytes']
            setting['ratios'][name] = r
    head = result['settings'].get(result['headline_setting'], {}).get('ratios', {}).get(TARGET, {})
    result['overhead_latency'] = head.get('latency_ratio')
    result['overhead_memory'] = head.get('memory_ratio')
    result['overhead_latency_by_setting'] = {
        k: s['ratios'][TARGET].get('latency_ratio') for k, s in result['settings'].items()
    }
    opts = result.get('gdf_options')
    lat_opts = result['settings'].get(result.get('gdf_options_setting', ''), {}).get('latency')
    if opts and lat_opts:
        # additive estimate: SMOKE + (hook-timed GDE stage of the full SMOKE + GDE model in the
        # latency rounds) + option; free of the noise between two full-model medians
        gde_s = lat_opts['SMOKE + GDE']['stages'].get('GDE (whole)', 0.0)
        opts['gde_stage_s'] = gde_s
        for row in opts['rows']:
            row['overhead_latency_additive'] = 1.0 + (gde_s + row['fusion_s']) / opts['smoke_s']
    alloc = result.get('allocator')
    if alloc:
        tuned = alloc['latency']
        result['overhead_latency_tuned_malloc'] = (
            tuned[TARGET]['wall_s'] / tuned[BASELINE]['wall_s']
        )
    result['goal'] = GOAL
    result['goal_met'] = {
        k: None if result[f'overhead_{k}'] is None else result[f'overhead_{k}'] <= GOAL
        for k in ('latency', 'memory')
    }


def _model_table(setting: Dict[str, Any]) -> List[str]:
    lat, mem, rat = setting.get('latency'), setting.get('memory'), setting['ratios']
    lines = [
        '| model | params | wall s | x SMOKE | per-round x SMOKE | CPU s | x SMOKE '
        '| alloc peak MiB | x SMOKE | + weights MiB | x SMOKE | RSS peak MiB | x SMOKE |',
        '|---|---|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    for name in VARIANTS:
        r, lt, mm = rat[name], (lat or {}).get(name, {}), (mem or {}).get(name, {})
        cells = [
            name,
            f'{setting["params"][name]:,}',
            _fmt(lt.get('wall_s'), '.3f'),
            _fmt(r.get('latency_ratio'), '.3f'),
            (
                f'{r["round_ratio_median"]:.3f} [{r["round_ratio_min"]:.2f}, '
                f'{r["round_ratio_max"]:.2f}]'
                if 'round_ratio_median' in r
                else '-'
            ),
            _fmt(lt.get('cpu_s'), '.3f'),
            _fmt(r.get('cpu_ratio'), '.3f'),
            _mib(mm['alloc_peak_bytes']) if mm else '-',
            _fmt(r.get('memory_ratio'), '.3f'),
            _mib(mm['alloc_peak_bytes'] + mm['weight_bytes']) if mm else '-',
            _fmt(r.get('memory_total_ratio'), '.3f'),
            _mib(mm['rss_peak_delta_bytes']) if 'rss_peak_delta_bytes' in mm else '-',
            _fmt(r.get('rss_ratio'), '.3f'),
        ]
        lines.append('| ' + ' | '.join(cells) + ' |')
    return lines


def _stage_table(lat: Dict[str, Any]) -> List[str]:
    lines = ['| stage | ' + ' | '.join(VARIANTS) + ' |', '|---|' + '---|' * len(VARIANTS)]
    for s in STAGES:
        if not any(s in lat[n]['stages'] for n in VARIANTS):
            continue
        cells = [
            _fmt(lat[n]['stages'][s] * 1e3 if s in lat[n]['stages'] else None, '.1f')
            for n in VARIANTS
        ]
        lines.append(f'| {s} | ' + ' | '.join(cells) + ' |')
    decode = ' | '.join(f'{lat[n]["decode_s"] * 1e3:.1f}' for n in VARIANTS)
    lines.append(f'| decode + glue | {decode} |')
    lines.append(
        '| **total** | ' + ' | '.join(f'{lat[n]["wall_s"] * 1e3:.1f}' for n in VARIANTS) + ' |'
    )
    return lines


def markdown(result: Dict[str, Any]) -> str:
    """The report (docs/benchmarks.md)."""
    m = result['meta']
    lines = [
        '# Benchmarks: SMOKE vs SMOKE + MoGDE',
        '',
        f'Written by `{m["command"]}` on {m["date"]}.',
        '',
        f'Machine: {m["cpu_count"]}-core CPU, {m["cpu_model"]}; torch {m["torch"]}, mmcv '
        f'{m["mmcv"]}, mmdet3d {m["mmdet3d"]}, Python {m["python"]}; torch threads '
        f'{", ".join(str(t) for t in m["threads"])} (one setting each, see below). **No GPU is '
        'available to this task: every figure is CPU.** The machine was shared with other jobs '
        f'(load average {m["loadavg_start"]} at the start, {m.get("loadavg_end", "?")} at the '
        f'end, on {m["cpu_count"]} cores): absolute times are indicative only; the ratios, '
        'measured side by side in one run, are what count.',
        '',
        f"Input: kitti_mini frame {m['frame']} through each config's own test pipeline "
        '(1280 x 384), batch 1, eval mode, `torch.no_grad()`, `model.test_step` (data '
        'preprocessor + backbone + neck + GDE + fusion + SMOKE head + box decoding). Models '
        'built from the configs through the registry (`backbone.init_cfg=None`, random '
        'weights). Memory is measured at the first thread count.',
        '',
        '## Result',
        '',
    ]
    ol, om = result.get('overhead_latency'), result.get('overhead_memory')
    met = result['goal_met']
    lines += [
        f'Headline setting: `{result["headline_setting"]}`.',
        '',
        f'- `overhead_latency` (SMOKE + GDE + GDF / SMOKE, median wall time): '
        f'**{_fmt(ol, ".3f")}** (goal <= {GOAL}: {"met" if met["latency"] else "NOT met"})',
        f'- `overhead_memory` (same, peak extra tensor memory of one call): '
        f'**{_fmt(om, ".3f")}** (goal <= {GOAL}: {"met" if met["memory"] else "NOT met"})',
    ]
    for k, v in result['overhead_latency_by_setting'].items():
        lines.append(f'- latency ratio at `{k}`: {_fmt(v, ".3f")}')
    if result.get('overhead_latency_tuned_malloc') is not None:
        lines.append(
            f'- latency ratio at `{result["allocator"]["setting_key"]}` with glibc malloc '
            f'tuned (see "Allocator effect"): {result["overhead_latency_tuned_malloc"]:.3f}'
        )
    lines.append('')
    for key, setting in result['settings'].items():
        lines += [
            f'## `{key}`' + (' (published DLANeck, mmcv DCN)' if 'use_dcn=True' in key else ''),
            '',
            f'Median of {setting["repeats"]} round-robin rounds. "wall" = latency per image; '
            '"per-round" = median [min, max] over the rounds of the time over SMOKE\'s in the '
            'same round (the spread shows the noise); '
            '"CPU" = process CPU time (all threads); "alloc peak" = peak extra tensor memory of '
            'one call (torch.profiler, exact); "+ weights" adds parameters and buffers; "RSS '
            'peak" = resident-set high-water mark of a plain call (cross-check).',
            '',
        ]
        lines += _model_table(setting)
        if setting.get('latency'):
            lines += [
                '',
                f'Stage breakdown (`{key}`): median wall ms of each stage over the same calls '
                '(forward hooks); "GDE (whole)" includes its pose head, "fusion (whole)" its '
                'GDF parts; "decode + glue" = total minus the top-level stages (SMOKE\'s box '
                'decoding, Python between modules).',
                '',
            ]
            lines += _stage_table(setting['latency'])
        lines.append('')
    opts = result.get('gdf_options')
    if opts:
        lines += [
            f'## GDF options (`{result["gdf_options_setting"]}`), measured',
            '',
            f'Median of {opts["repeats"]} round-robin rounds: SMOKE '
            f'{opts["smoke_s"] * 1e3:.0f} ms and SMOKE + GDE {opts["smoke_gde_s"] * 1e3:.0f} ms '
            'as full calls, each `MoGDEGroundAwareFusion` option alone on the real fusion inputs '
            f"(features {tuple(opts['feats_shape'])} and the GDE's ground depth map of the same "
            'frame). "direct" = (SMOKE + GDE + option) / SMOKE with the two full-model medians '
            'of this section; "additive" = 1 + (GDE + option) / SMOKE with the GDE stage time '
            f'({opts.get("gde_stage_s", float("nan")) * 1e3:.1f} ms, hook-timed in the latency '
            'rounds above), less noisy: the difference between two full models of the same '
            'backbone is mostly load noise here. sN = `attn_stride`, '
            'D = `embed_dims`, h = `num_heads`, eXdY = encoder / decoder layers, w = '
            '`window_size`, b = `block_size`, ffn = `ffn_channels`, k = `ffn_kernel_size`.',
            '',
            '| option | kwargs | GDF params | GDF ms | est. overhead_latency: direct '
            '| additive | additive <= goal |',
            '|---|---|---|---|---|---|---|',
        ]
        for r in opts['rows']:
            kw = ', '.join(f'{k}={v}' for k, v in r['kwargs'].items()) or '(defaults)'
            add = r.get('overhead_latency_additive')
            lines.append(
                f'| {r["name"]} | `{kw}` | {r["params"]:,} | {r["fusion_s"] * 1e3:.1f} | '
                f'{r["overhead_latency"]:.3f} | {_fmt(add, ".3f")} | '
                + ('-' if add is None else ('yes' if add <= GOAL else 'no'))
                + ' |'
            )
        lines.append('')
    if result.get('profile'):
        lines += [
            f'## torch.profiler: top operators of {TARGET} (`{result["profile_setting"]}`, '
            'one call)',
            '',
            '| operator | calls | self CPU ms | share |',
            '|---|---|---|---|',
        ]
        for row in result['profile']:
            lines.append(
                f'| `{row["op"]}` | {row["calls"]} | {row["self_ms"]:.1f} | '
                f'{row["share"] * 100:.1f} % |'
            )
        lines.append('')
    alloc = result.get('allocator')
    base = result['settings'].get(alloc['setting_key'], {}).get('latency') if alloc else None
    if alloc and base:
        tuned = alloc['latency']
        env = ' '.join(f'{k}={v}' for k, v in alloc['env'].items())
        lines += [
            f'## Allocator effect (`{alloc["setting_key"]}`)',
            '',
            f'The same timing again in a subprocess run with `{env}` (glibc malloc keeps freed '
            'memory for reuse instead of unmapping it), next to the default-glibc figures '
            'above. With the defaults, large blocks are mmapped and unmapped per allocation, so '
            'the allocation pattern of a module changes how many fresh pages (page faults, '
            'kernel zeroing) the modules after it touch. Where the head-forward times differ '
            'between the models with the defaults (same head, same input values) but not when '
            'tuned, the difference is that allocator effect, not work of the MoGDE modules.',
            '',
            '| model | default: wall s | x SMOKE | head forward ms | tuned: wall s | x SMOKE '
            '| head forward ms |',
            '|---|---|---|---|---|---|---|',
        ]
        for n in VARIANTS:
            d, t = base[n], tuned[n]
            lines.append(
                f'| {n} | {d["wall_s"]:.3f} | {d["wall_s"] / base[BASELINE]["wall_s"]:.3f} | '
                f'{d["stages"].get("head forward", 0.0) * 1e3:.1f} | {t["wall_s"]:.3f} | '
                f'{t["wall_s"] / tuned[BASELINE]["wall_s"]:.3f} | '
                f'{t["stages"].get("head forward", 0.0) * 1e3:.1f} |'
            )
        lines.append('')
    if result.get('gdf_scaling'):
        lines += [
            '## GDF alone at growing sizes: window attention vs dense masked attention',
            '',
            'From `tools/benchmark_gdf.py` (`run_scaling`, with its own timing and memory '
            f'method), run inside this benchmark at {m["threads"][0]} thread(s). Time and '
            'memory per token of the window attention stay flat (memory exactly: the bytes per '
            'token column) as N grows 64x: linear cost. The dense reference grows as N^2 and is '
            "skipped where its estimated peak exceeds the limit (at 96 x 320, the GDF's "
            'full-resolution grid, it would need about 20 GB; this machine has 23 GB in all).',
            '',
        ]
        lines += render_scaling(result['gdf_scaling'], result['gdf_scaling_meta'])
        lines.append('')
    lines += [
        '## Method',
        '',
        '- Latency: the four models of one setting live in one process and are called '
        'round-robin (each round calls each model once, the starting model rotating), after '
        'one warm-up call each, so load from other jobs hits all four alike; medians over the '
        'rounds. The ratio of medians is the figure; the CPU-time ratio is a cross-check.',
        '- Threads: on a loaded 2-core machine, two torch threads make every parallel operator '
        'wait at its barrier for a thread that may be descheduled; that costs many small '
        'operators (the GDF is mostly small ones, on 48 x 160 tokens) more than a few '
        'large convolutions, so the 2-thread ratio is inflated by the load. One thread has no '
        'barrier and gives the ratio of the work itself.',
        '- Peak memory (`alloc peak`): each model in a fresh subprocess; after one warm-up '
        'call, one call runs under `torch.profiler.profile(profile_memory=True)`; the running '
        "sum of the recorded allocations and frees (bytes requested from torch's CPU "
        'allocator), maximised over the call, is the extra tensor memory the call needs at its '
        'peak. It excludes the weights and the input (allocated before; "+ weights" adds the '
        "parameters and buffers) and allocations made outside torch's allocator. It is exact "
        'and repeatable, unlike RSS, which is why it is the headline. RSS cross-check '
        '(`use_dcn=False` only, to save time): `VmHWM` reset through `/proc/self/clear_refs` '
        'just before a plain call, minus `VmRSS` just before, with '
        '`MALLOC_MMAP_THRESHOLD_=131072` so that freed large blocks go back to the OS.',
        '- Parameters: `sum(p.numel())` of the built model.',
    ]
    return '\n'.join(lines) + '\n'


def print_table(result: Dict[str, Any]) -> None:
    """The model tables and the headline on stdout."""
    for key, setting in result['settings'].items():
        print(f'\n{key}')
        print('\n'.join(_model_table(setting)))
    print(
        f'\noverhead_latency = {_fmt(result["overhead_latency"], ".3f")}, '
        f'overhead_memory = {_fmt(result["overhead_memory"], ".3f")} (goal <= {GOAL}; '
        f'{result["headline_setting"]})'
    )


# ----------------------------------------------------------------------------- allocator

#: glibc malloc settings that keep freed memory for reuse: no mmap for large blocks, no trim.
TUNED_MALLOC_ENV = {
    'MALLOC_MMAP_THRESHOLD_': str(4 << 30),
    'MALLOC_TRIM_THRESHOLD_': str(16 << 30),
    'MALLOC_TOP_PAD_': str(512 << 20),
}


def run_tuned_allocator(args: argparse.Namespace, tmp: str) -> Dict[str, Any]:
    """The ``use_dcn=False`` latency of the first thread count again, in a subprocess whose
    glibc malloc never returns memory to the OS (:data:`TUNED_MALLOC_ENV`).

    With glibc's defaults, large blocks are mmapped and unmapped per allocation (dynamic
    threshold), so a module's allocation pattern decides how many fresh pages (page faults,
    kernel zeroing) the modules after it touch; this separates that effect from the work."""
    raw = os.path.join(tmp, 'tuned_allocator_raw.json')
    cmd = [
        sys.executable,
        os.path.abspath(__file__),
        '--sections',
        'nodcn',
        '--threads',
        str(args.threads[0]),
        '--repeats',
        str(args.repeats),
        '--frame',
        args.frame,
        '--out',
        '',
        '--raw',
        raw,
    ]
    proc = subprocess.run(
        cmd, env=dict(os.environ, **TUNED_MALLOC_ENV), capture_output=True, text=True, cwd=ROOT
    )
    if proc.returncode != 0:
        raise RuntimeError(f'tuned-allocator run failed:\n{proc.stderr[-3000:]}')
    with open(raw) as f:
        sub = json.load(f)
    key = setting_key(False, args.threads[0])
    return dict(env=TUNED_MALLOC_ENV, setting_key=key, latency=sub['settings'][key]['latency'])


# ----------------------------------------------------------------------------- main


def _scaling_rows_md(scaling: Dict[str, Any]) -> List[str]:
    """Own rendering of ``run_scaling``'s rows (used if benchmark_gdf's renderer fails)."""

    def mem(m: Optional[Dict[str, Any]]) -> str:
        if not m:
            return '-'
        parts = [f'{m[k] / 2**20:.1f}' for k in ('tensor_peak', 'peak_delta') if k in m]
        return ' / '.join(parts) or '-'

    lines = [
        f'Attention: C = {scaling.get("channels")} in {scaling.get("heads")} heads, window '
        f'{scaling.get("window_size")}, block {scaling.get("block_size")}; memory MiB '
        '(tensors / RSS where measured).',
        '',
        '| H x W | tokens N | window ms | window us/token | window MiB | dense ms | dense MiB '
        '| dense est. GB | max abs diff | GDF ms | GDF us/token | GDF MiB |',
        '|---|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    for r in scaling['rows']:
        n = r['tokens']
        dense = (
            (f'{r["dense_s"] * 1e3:.1f}', mem(r.get('dense_mem')), f'{r["max_abs_diff"]:.1e}')
            if 'dense_s' in r
            else ('skipped', '-', '-')
        )
        lines.append(
            f'| {r["h"]} x {r["w"]} | {n} | {r["window_s"] * 1e3:.1f} | '
            f'{r["window_s"] / n * 1e6:.2f} | {mem(r.get("window_mem"))} | {dense[0]} | '
            f'{dense[1]} | {r["dense_est_gb"]:.2f} | {dense[2]} | {r["gdf_s"] * 1e3:.1f} | '
            f'{r["gdf_s"] / n * 1e6:.2f} | {mem(r.get("gdf_mem"))} |'
        )
    return lines


def render_scaling(scaling: Dict[str, Any], meta: Dict[str, Any]) -> List[str]:
    """The scaling table as ``tools/benchmark_gdf.py`` renders it, else :func:`_scaling_rows_md`.

    benchmark_gdf's private renderer is still changing; a failure there must not lose a run."""
    try:
        import benchmark_gdf

        text = benchmark_gdf._markdown_run(
            dict(threads=meta['threads'], loadavg=meta['loadavg'], scaling=scaling), meta
        )
        start = next(i for i, line in enumerate(text) if 'Scaling' in line and '#' in line)
        out = text[start + 1 :]
        while out and not out[0].strip():
            out.pop(0)
        return out
    except Exception as err:  # noqa: BLE001  (any renderer change: fall back, say so)
        print(f'benchmark_gdf renderer failed ({err!r}); own table', file=sys.stderr)
        return _scaling_rows_md(scaling)


def _gdf_scaling(args: argparse.Namespace) -> Tuple[Dict[str, Any], Dict[str, Any]]:
    """``tools/benchmark_gdf.py``'s ``run_scaling`` at the first thread count."""
    import benchmark_gdf

    ns = argparse.Namespace(
        rounds=args.gdf_rounds,
        threads=args.threads[0],
        heads=2,
        sizes=args.gdf_sizes,
        dense_limit_gb=args.dense_limit_gb,
    )
    meta = dict(
        command='python tools/benchmark.py (gdf section)',
        torch=torch.__version__,
        threads=args.threads[0],
        cpu_count=os.cpu_count(),
        rounds=args.gdf_rounds,
        loadavg=' '.join(f'{x:.2f}' for x in os.getloadavg()),
        dense_limit_gb=args.dense_limit_gb,
    )
    return benchmark_gdf.run_scaling(ns), meta


def _int_list(text: str, what: str) -> List[int]:
    try:
        values = [int(v) for v in text.split(',') if v.strip()]
    except ValueError as err:
        raise SystemExit(f'{what} must be comma separated integers, got {text!r}') from err
    if not values or min(values) < 1:
        raise SystemExit(f'{what} must be integers >= 1, got {text!r}')
    return values


SECTIONS = ('dcn', 'nodcn', 'memory', 'options', 'profile', 'allocator', 'gdf')


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--json', action='store_true', help='print one JSON object on stdout')
    parser.add_argument('--repeats', type=int, default=7, help='rounds, use_dcn=False')
    parser.add_argument('--dcn-repeats', type=int, default=3, help='rounds, use_dcn=True')
    parser.add_argument(
        '--threads',
        default='1,2',
        help='torch.set_num_threads, comma separated: use_dcn=False is timed at each, '
        'everything else at the first; the headline is use_dcn=False at the first',
    )
    parser.add_argument('--frame', default=DEFAULT_FRAME, help='kitti_mini frame id')
    parser.add_argument(
        '--sections',
        default=','.join(SECTIONS),
        help='comma separated: dcn (time use_dcn=True), nodcn (time use_dcn=False), memory, '
        'options (GDF options), profile (torch.profiler ops), allocator (use_dcn=False '
        'again with glibc malloc tuned), gdf (GDF scaling)',
    )
    parser.add_argument('--gdf-sizes', default='24x80,48x160,96x320,192x640')
    parser.add_argument('--gdf-rounds', type=int, default=3)
    parser.add_argument('--dense-limit-gb', type=float, default=4.0)
    parser.add_argument('--out', default=os.path.join(ROOT, 'docs', 'benchmarks.md'))
    parser.add_argument(
        '--raw',
        default=os.path.join(tempfile.gettempdir(), 'mogde_benchmark_raw.json'),
        help='the measurements are saved here after every section (a crash loses nothing)',
    )
    parser.add_argument(
        '--render', metavar='RAW_JSON', help='no measuring: write the doc / JSON from --raw output'
    )
    parser.add_argument('--worker', help=argparse.SUPPRESS)
    raw_argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(raw_argv)

    if args.worker is not None:
        print(json.dumps(_memory_worker(json.loads(args.worker))))
        return
    sections = {s.strip() for s in args.sections.split(',') if s.strip()}
    unknown = sections - set(SECTIONS)
    if unknown:
        raise SystemExit(f'unknown --sections {sorted(unknown)}; choose from {SECTIONS}')
    if args.repeats < 1 or args.dcn_repeats < 1:
        raise SystemExit('--repeats and --dcn-repeats must be >= 1')
    args.threads = _int_list(args.threads, '--threads')
    try:
        args.gdf_sizes = [tuple(int(v) for v in s.split('x')) for s in args.gdf_sizes.split(',')]
    except ValueError as err:
        raise SystemExit(
            f'--gdf-sizes must look like 24x80,48x160, got {args.gdf_sizes!r}'
        ) from err

    # stdout carries only the table / the JSON: everything else (mmengine's dataset log too)
    # goes to stderr.
    real_stdout, sys.stdout = sys.stdout, sys.stderr

    def log(msg: str) -> None:
        print(f'[{time.strftime("%H:%M:%S")}] {msg}', file=sys.stderr, flush=True)

    if args.render:
        with open(args.render) as f:
            result = json.load(f)
        _report(result, args, real_stdout, log)
        return

    t_start = time.perf_counter()
    torch.manual_seed(0)
    _register()
    meta = machine_info(args.threads)
    meta['command'] = shlex.join(['python', 'tools/benchmark.py'] + raw_argv)
    meta['frame'] = args.frame
    t0 = args.threads[0]
    result: Dict[str, Any] = dict(meta=meta, settings={}, headline_setting=setting_key(False, t0))
    tmp = tempfile.mkdtemp(prefix='mogde_bench_')
    ann_file = _write_info_file(args.frame, tmp)

    def save_raw() -> None:
        with open(args.raw, 'w') as f:
            json.dump(result, f)
        log(f'measurements so far saved to {args.raw}')

    plan = [(True, t0)] + [(False, t) for t in args.threads]
    for use_dcn, threads in plan:
        key = setting_key(use_dcn, threads)
        do_time = ('dcn' if use_dcn else 'nodcn') in sections
        do_mem = 'memory' in sections and threads == t0
        if not (do_time or do_mem):
            continue
        torch.set_num_threads(threads)
        reps = args.dcn_repeats if use_dcn else args.repeats
        setting: Dict[str, Any] = dict(use_dcn=use_dcn, threads=threads, repeats=reps)
        cfgs = {n: load_config(n, use_dcn) for n in VARIANTS}
        if do_time:
            log(f'{key}: building the four models')
            models = {n: build_model(c) for n, c in cfgs.items()}
            batches = {n: make_batch(c, ann_file) for n, c in cfgs.items()}
            ref = batches[BASELINE]['inputs']['img'][0]
            for n, b in batches.items():
                if not torch.equal(b['inputs']['img'][0], ref):
                    raise RuntimeError(f'{n}: its test pipeline gives another image than SMOKE')
            check_shared_weights(models)
            setting['params'] = {n: count_params(m)['params'] for n, m in models.items()}
            log(f'{key}: timing, {reps} rounds')
            setting['latency'] = time_models(models, batches, reps, log)
            if not use_dcn and threads == t0 and 'profile' in sections:
                log(f'{key}: torch.profiler of {TARGET}')
                result['profile'] = profile_ops(models[TARGET], batches[TARGET])
                result['profile_setting'] = key
            del models, batches
            gc.collect()
        else:
            setting['params'] = {n: count_params(build_model(c))['params'] for n, c in cfgs.items()}
        if do_mem:
            setting['memory'] = {}
            for n in VARIANTS:
                log(f'{key}: memory of {n} (fresh subprocess)')
                spec = dict(
                    variant=n, use_dcn=use_dcn, threads=threads, ann_file=ann_file, rss=not use_dcn
                )
                setting['memory'][n] = measure_memory(spec)
        result['settings'][key] = setting
        save_raw()
    if 'options' in sections:
        torch.set_num_threads(t0)
        log(f'GDF options at {setting_key(False, t0)}')
        result['gdf_options'] = time_gdf_options(False, ann_file, args.repeats, log)
        result['gdf_options_setting'] = setting_key(False, t0)
        save_raw()
    if 'allocator' in sections:
        log(f'{setting_key(False, t0)} again in a subprocess with glibc malloc tuned')
        result['allocator'] = run_tuned_allocator(args, tmp)
        save_raw()
    if 'gdf' in sections:
        torch.set_num_threads(t0)
        log('GDF scaling (tools/benchmark_gdf.py run_scaling)')
        result['gdf_scaling'], result['gdf_scaling_meta'] = _gdf_scaling(args)
        save_raw()
    meta['loadavg_end'] = ' '.join(f'{x:.2f}' for x in os.getloadavg())
    meta['run_minutes'] = (time.perf_counter() - t_start) / 60
    save_raw()
    _report(result, args, real_stdout, log)


def _report(
    result: Dict[str, Any], args: argparse.Namespace, stdout: Any, log: Callable[[str], None]
) -> None:
    """Ratios, the doc (``--out``) and the table or JSON on ``stdout``."""
    summarise(result)
    text = markdown(result)
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, 'w') as f:
            f.write(text)
        log(f'written {args.out}')
    sys.stdout = stdout
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print_table(result)


if __name__ == '__main__':
    main()
