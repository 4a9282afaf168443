"""onnxruntime against PyTorch eager on CPU: the same exported network, the same input.

``tools/analysis_tools/benchmark_onnx.py`` is the command line over `compare_runtimes` and
`summary_lines`. The input is a real frame through the config's test pipeline; the two
runtimes are timed in interleaved rounds
(:func:`~mogde_plugin.deployment.timing.interleaved_times`); the speed-up of onnxruntime is the
median of the per-round ratios PyTorch / onnxruntime with its min-max spread and a bootstrap
interval (:func:`~mogde_plugin.analysis.benchmark_stats.ratio_summary`), beside the largest
absolute difference of each raw output.
"""

from __future__ import annotations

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

__all__ = ['GOAL_SPEEDUP', 'compare_runtimes', 'summary_lines']

#: the speed-up of onnxruntime over PyTorch eager aimed at
GOAL_SPEEDUP = 1.5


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
) -> dict[str, Any]:
    """Export the detector of ``config``, time both runtimes on one frame, compare outputs.

    Args:
        config: a config without DCN (e.g. a kitti-mini CPU config).
        checkpoint: its weights (None: random init).
        image, calib: the KITTI frame's image and calib files.
        img_scale: ``(W, H)`` replacing the test pipeline's AffineResize size.
        rounds, warmup: of `interleaved_times`.
        threads: threads of both runtimes.

    Returns:
        ``config``, ``input_shape``, ``threads``, ``onnxruntime_version``, ``torch_version``,
        ``median_s`` (per runtime), ``speedup`` (`ratio_summary` of PyTorch over onnxruntime),
        ``goal``, ``goal_met``, ``max_abs_diff`` (per output), ``times_s`` (per runtime, per
        round) and ``machine`` (`machine_info`).
    """
    import onnxruntime as ort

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
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        sess = ort.InferenceSession(str(onnx_file), so, providers=['CPUExecutionProvider'])
    feed = {'img': img.numpy(), 'cam2img': cam2img.numpy()}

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
        goal_met=bool(speedup['median'] >= GOAL_SPEEDUP),
        max_abs_diff=diffs,
        times_s=times,
        machine=machine_info(),
    )


def summary_lines(report: dict[str, Any], rounds: int) -> list[str]:
    """The printed summary of a `compare_runtimes` report timed over ``rounds`` rounds."""
    med, speedup, diffs = report['median_s'], report['speedup'], report['max_abs_diff']
    return [
        f'input {tuple(report["input_shape"])}, {report["threads"]} threads, {rounds} rounds '
        'interleaved',
        f'pytorch eager median {med["pytorch"] * 1e3:.1f} ms, '
        f'onnxruntime median {med["onnxruntime"] * 1e3:.1f} ms',
        f'speed-up of onnxruntime (median of per-round pytorch/onnxruntime): '
        f'{speedup["median"]:.2f}x (min {speedup["min"]:.2f}, max {speedup["max"]:.2f}, '
        f'95% CI {speedup["ci_low"]:.2f}-{speedup["ci_high"]:.2f}); goal >= {report["goal"]}x '
        f'{"met" if report["goal_met"] else "NOT met"}',
        'largest |onnxruntime - pytorch|: ' + ', '.join(f'{k} {v:.2e}' for k, v in diffs.items()),
    ]
