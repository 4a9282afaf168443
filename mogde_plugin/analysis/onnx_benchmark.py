"""onnxruntime against PyTorch eager on CPU: the same exported network, the same input.

``tools/analysis_tools/benchmark_onnx.py`` is the command line over `compare_runtimes` and
`summary_lines`. The input is a real frame through the config's test pipeline; the two
runtimes are timed in interleaved rounds
(:func:`~mogde_plugin.deployment.timing.interleaved_times`); the speed-up of onnxruntime is the
median of the per-round ratios PyTorch / onnxruntime with its min-max spread and a bootstrap
interval (:func:`~mogde_plugin.analysis.benchmark_stats.ratio_summary`), beside the largest
absolute difference of each raw output. The goal (`GOAL_SPEEDUP`) is met only when the whole
interval lies above it (`goal_verdict`). With ``profile_ops`` the onnxruntime profiler's time
per operator type is reported (`operator_times`): what dominates where the goal is not met.
"""

from __future__ import annotations

import collections
import json
import tempfile
from pathlib import Path
from typing import Any, Optional, Sequence

import torch
from mmengine.config import Config

from mogde_plugin.analysis.benchmark_stats import ratio_summary
from mogde_plugin.analysis.records import machine_info
from mogde_plugin.deployment import MoGDEOnnxWrapper, export_onnx, max_abs_differences
from mogde_plugin.deployment.timing import interleaved_times
from mogde_plugin.visualization import build_detector, load_camera, prepare_sample

__all__ = [
    'GOAL_SPEEDUP',
    'GRAPH_OPTIMIZATIONS',
    'compare_runtimes',
    'goal_verdict',
    'operator_times',
    'summary_lines',
]

#: the speed-up of onnxruntime over PyTorch eager aimed at
GOAL_SPEEDUP = 1.5
#: onnxruntime graph optimisation levels by their command-line names
GRAPH_OPTIMIZATIONS = {
    'disable': 'ORT_DISABLE_ALL',
    'basic': 'ORT_ENABLE_BASIC',
    'extended': 'ORT_ENABLE_EXTENDED',
    'all': 'ORT_ENABLE_ALL',
}


def goal_verdict(speedup: dict[str, float], goal: float = GOAL_SPEEDUP) -> str:
    """``'met'`` when the interval of the speed-up lies above ``goal``, ``'not met'`` when it
    lies below, else ``'not shown (interval spans the goal)'``.

    Args:
        speedup: `ratio_summary` with ``ci_low`` / ``ci_high``.
    """
    if speedup['ci_low'] >= goal:
        return 'met'
    if speedup['ci_high'] < goal:
        return 'not met'
    return 'not shown (interval spans the goal)'


def operator_times(profile_file: str, runs: int, top: int = 10) -> list[dict[str, Any]]:
    """Time per operator type from an onnxruntime profile (its JSON trace).

    Args:
        profile_file: the file ``InferenceSession.end_profiling()`` wrote.
        runs: ``session.run`` calls the profile covers (times are per run).
        top: operator types kept, the slowest first.

    Returns:
        ``[{'op': type, 'ms': per-run milliseconds, 'share': fraction of all node time}]``.
    """
    with open(profile_file) as f:
        events = json.load(f)
    per_op: collections.Counter = collections.Counter()
    for event in events:
        if event.get('cat') == 'Node' and str(event.get('name', '')).endswith('_kernel_time'):
            per_op[event.get('args', {}).get('op_name', '?')] += float(event['dur'])
    total = sum(per_op.values()) or 1.0
    return [
        dict(op=op, ms=us / 1e3 / max(1, runs), share=us / total)
        for op, us in per_op.most_common(top)
    ]


def compare_runtimes(
    config: str,
    *,
    checkpoint: Optional[str],
    image: str,
    calib: str,
    img_scale: Optional[Sequence[int]] = None,
    rounds: int = 20,
    warmup: int = 3,
    threads: int = 2,
    graph_optimization: str = 'all',
    profile_ops: bool = False,
) -> dict[str, Any]:
    """Export the detector of ``config``, time both runtimes on one frame, compare outputs.

    Args:
        config: a config without DCN (e.g. a kitti-mini CPU config).
        checkpoint: its weights (None: random init).
        image, calib: the KITTI frame's image and calib files.
        img_scale: ``(W, H)`` replacing the test pipeline's AffineResize size.
        rounds, warmup: of `interleaved_times`.
        threads: threads of both runtimes.
        graph_optimization: onnxruntime's graph optimisation level (`GRAPH_OPTIMIZATIONS`).
        profile_ops: also run the onnxruntime profiler over 3 runs (`operator_times`).

    Returns:
        ``config``, ``input_shape``, ``threads``, ``onnxruntime_version``, ``torch_version``,
        ``median_s`` (per runtime), ``speedup`` (`ratio_summary` of PyTorch over onnxruntime),
        ``goal``, ``goal_verdict`` (`goal_verdict`), ``goal_met`` (verdict ``'met'``),
        ``graph_optimization``, ``max_abs_diff`` (per output), ``times_s`` (per runtime, per
        round), ``operator_times`` (with ``profile_ops``, else None) and ``machine``
        (`machine_info`).

    Raises:
        ValueError: an unknown ``graph_optimization``.
    """
    import onnxruntime as ort

    if graph_optimization not in GRAPH_OPTIMIZATIONS:
        raise ValueError(
            f'graph_optimization {graph_optimization!r}: expected one of '
            f'{tuple(GRAPH_OPTIMIZATIONS)}'
        )

    cfg = Config.fromfile(config)
    if img_scale:
        for step in cfg.test_dataloader.dataset.pipeline:
            if step['type'].endswith('AffineResize'):
                step['img_scale'] = tuple(img_scale)
    torch.set_num_threads(threads)
    model = build_detector(cfg, checkpoint)
    data = prepare_sample(model, image, load_camera(calib))
    img = data['inputs']['imgs']
    cam2img = torch.as_tensor(data['data_samples'][0].metainfo['input_cam2img'])[None, :3].float()
    wrapper = MoGDEOnnxWrapper(model).eval()
    with tempfile.TemporaryDirectory() as tmp:
        onnx_file = Path(tmp) / 'model.onnx'
        names = export_onnx(model, onnx_file, img, cam2img)
        feed = {'img': img.numpy(), 'cam2img': cam2img.numpy()}

        def session(profile: bool):
            so = ort.SessionOptions()
            so.intra_op_num_threads = threads
            so.inter_op_num_threads = 1
            so.graph_optimization_level = getattr(
                ort.GraphOptimizationLevel, GRAPH_OPTIMIZATIONS[graph_optimization]
            )
            if profile:
                so.enable_profiling = True
                so.profile_file_prefix = str(Path(tmp) / 'ort_profile')
            return ort.InferenceSession(str(onnx_file), so, providers=['CPUExecutionProvider'])

        sess = session(False)
        ops = None
        if profile_ops:
            prof = session(True)
            for _ in range(3):
                prof.run(None, feed)
            ops = operator_times(prof.end_profiling(), runs=3)

    def run_torch() -> object:
        with torch.no_grad():
            return wrapper(img, cam2img)

    diffs = max_abs_differences(names, sess.run(None, feed), run_torch())
    times = interleaved_times(
        {'pytorch': run_torch, 'onnxruntime': lambda: sess.run(None, feed)}, rounds, warmup
    )
    speedup = ratio_summary(times['pytorch'], times['onnxruntime'])
    return dict(
        config=config,
        input_shape=list(img.shape),
        threads=threads,
        onnxruntime_version=ort.__version__,
        torch_version=torch.__version__,
        median_s={k: sorted(v)[len(v) // 2] for k, v in times.items()},
        speedup=speedup,
        goal=GOAL_SPEEDUP,
        goal_verdict=goal_verdict(speedup),
        goal_met=goal_verdict(speedup) == 'met',
        graph_optimization=graph_optimization,
        max_abs_diff=diffs,
        times_s=times,
        operator_times=ops,
        machine=machine_info(),
    )


def summary_lines(report: dict[str, Any], rounds: int) -> list[str]:
    """The printed summary of a `compare_runtimes` report timed over ``rounds`` rounds."""
    med, speedup, diffs = report['median_s'], report['speedup'], report['max_abs_diff']
    lines = [
        f'input {tuple(report["input_shape"])}, {report["threads"]} threads, {rounds} rounds '
        'interleaved',
        f'pytorch eager median {med["pytorch"] * 1e3:.1f} ms, '
        f'onnxruntime median {med["onnxruntime"] * 1e3:.1f} ms',
        f'speed-up of onnxruntime (median of per-round pytorch/onnxruntime): '
        f'{speedup["median"]:.2f}x (min {speedup["min"]:.2f}, max {speedup["max"]:.2f}, '
        f'95% CI {speedup["ci_low"]:.2f}-{speedup["ci_high"]:.2f}); goal >= {report["goal"]}x: '
        f'{report["goal_verdict"]}',
        'largest |onnxruntime - pytorch|: ' + ', '.join(f'{k} {v:.2e}' for k, v in diffs.items()),
    ]
    if report.get('operator_times'):
        lines.append(
            'onnxruntime time per operator type: '
            + ', '.join(
                f'{o["op"]} {o["ms"]:.1f} ms ({100 * o["share"]:.0f} %)'
                for o in report['operator_times']
            )
        )
    return lines
