"""Overfit detectors on a few KITTI frames on CPU and score them before and after.

"Does it learn?": the frames are both the training and the evaluation set, so a detector
that learns must end near the highest AP the frames allow. Every config given runs on the
same frames with the same seed and the same overrides, one after the other in this process,
through mmengine's ``Runner`` (the config's iteration-based loop, optimizer and LR schedule;
progress through mmengine's logger). A hook scores the frames right after the weights are
initialised (BEFORE) and after the last iteration (AFTER) with ``MoGDEKittiMetric``.

Usage::

    python tools/analysis_tools/overfit_kitti_mini.py [--configs CFG [CFG ...]] \
        [--root KITTI_ROOT] [--frames 000038,000010,...] [--iters N] [--img-scale W H] \
        [--lr LR] [--seed 0] [--threads 1] [--eval-interval N] [--work-dir D] \
        [--out report.json] [--out report.md]

Defaults: the SMOKE baseline and SMOKE + MoGDE overfit configs of ``projects/SMOKE/configs``
(1000 iterations, 320x96, no DCN, random init); the KITTI root of
``mogde_plugin.utils.data_paths.kitti_root()`` (kitti_mini if found, else the embedded
frames); the six frames below when the root has them all, else every labelled frame of the
root; one torch thread.

Printed: one table per IoU level (0.7, 0.5) with a row for the ceiling and a BEFORE and an
AFTER row per config: Car AP40 3D / BEV easy / moderate / hard, depth error of the matched
cars, pitch / roll error where the model predicts a pose (`mogde_plugin.analysis.overfit`
defines every figure). ``--out`` writes the full report: JSON for ``.json``, the tables as
markdown for ``.md``; nothing is written without it.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import torch
from mmengine.config import Config
from mmengine.hooks import Hook
from mmengine.logging import print_log
from mmengine.runner import Runner

from mogde_plugin.analysis.overfit import (
    IOU_LEVELS,
    NO_POSE_SOURCES,
    car_ap_table,
    ceiling_ap,
    depth_error_summary,
    format_report_table,
    loss_trend,
    match_cars,
    pose_error_summary,
)
from mogde_plugin.analysis.synthetic_benchmark import set_max_iters
from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.utils import data_paths

CONFIG_DIR = data_paths.repo_root() / 'projects' / 'SMOKE' / 'configs'
DEFAULT_CONFIGS = (
    CONFIG_DIR / 'smoke_dla34_dlaneck-nodcn_gn-all_1xb2-1000i_kitti-mini-overfit.py',
    CONFIG_DIR / 'mogde-smoke_dla34_dlaneck-nodcn_gn-all_1xb2-1000i_kitti-mini-overfit.py',
)
#: Six kitti_mini frames with the most "moderate" cars (42 cars: 14 easy, 27 moderate, 34 hard).
PREFERRED_FRAMES = ('000038', '000010', '000008', '000021', '000025', '000032')
#: the resize steps whose input size ``--img-scale`` sets, and the key holding it
RESIZE_KEYS = {
    'MoGDEAffineResize': 'img_scale',
    'AffineResize': 'img_scale',
    'MoGDEResize3D': 'scale',
}
FRAME_FILES = (('image_2', 'png'), ('label_2', 'txt'), ('calib', 'txt'))
REPORT_SUFFIXES = ('.json', '.md')


# --------------------------------------------------------------------------- data


shown_path = data_paths.repo_relative


def frame_missing(root: Path, frame: str) -> Optional[Path]:
    """The first of the frame's image / label / calib files that ``root`` lacks, or None."""
    for sub, ext in FRAME_FILES:
        path = root / 'training' / sub / f'{frame}.{ext}'
        if not path.is_file():
            return path
    return None


def default_frames(root: Path) -> List[str]:
    """`PREFERRED_FRAMES` if ``root`` has them all, else every complete labelled frame."""
    if all(frame_missing(root, f) is None for f in PREFERRED_FRAMES):
        return list(PREFERRED_FRAMES)
    labels = sorted(p.stem for p in (root / 'training' / 'label_2').glob('*.txt'))
    frames = [f for f in labels if frame_missing(root, f) is None]
    if not frames:
        raise FileNotFoundError(
            f'{root}: no frame with training/image_2, label_2 and calib files (give --root)'
        )
    return frames


def make_data_root(frames: Sequence[str], source: Path, root: Path) -> Path:
    """A KITTI root holding only ``frames`` (train = val), with mmdet3d info files.

    ``root/training/<sub>`` are symlinks to ``source/training/<sub>`` (image_2, calib, label_2
    and, where present, velodyne and planes, so the ground pose is fitted as for the full set);
    ``root/ImageSets/{train,val}.txt`` list the frames; ``create_kitti_infos`` writes
    ``root/kitti_infos_{train,val}.pkl``.

    Raises:
        FileNotFoundError: a frame has no image, label or calib file in ``source``.
        ValueError: no frames, or a frame id that is not six digits.
    """
    if not frames:
        raise ValueError('no frames given')
    for frame in frames:
        if len(frame) != 6 or not frame.isdigit():
            raise ValueError(f'frame id {frame!r} is not six digits (e.g. 000038)')
        missing = frame_missing(source, frame)
        if missing is not None:
            raise FileNotFoundError(f'frame {frame}: {missing} does not exist')
    (root / 'training').mkdir(parents=True, exist_ok=True)
    (root / 'ImageSets').mkdir(exist_ok=True)
    for sub in ('image_2', 'calib', 'label_2', 'velodyne', 'planes'):
        src, dst = source / 'training' / sub, root / 'training' / sub
        if src.is_dir() and not dst.exists():
            dst.symlink_to(src.resolve(), target_is_directory=True)
    listing = ''.join(f'{f}\n' for f in frames)
    for split in ('train', 'val'):
        (root / 'ImageSets' / f'{split}.txt').write_text(listing)
    create_kitti_infos(root, root, splits=['train', 'val'], progress=False)
    return root


def build_config(
    config: Path,
    data_root: Path,
    work_dir: Path,
    iters: Optional[int],
    img_scale: Optional[Sequence[int]],
    lr: Optional[float],
    seed: int,
) -> Config:
    """The config with the data root, work dir, iterations, input size and seed filled in.

    ``iters`` also moves the LR drop of a ``MultiStepLR`` to the same fraction of the run as
    in the config. Checkpoints are not saved (a 231 MB file per run); ``img_scale`` replaces
    the input size of every resize step of ``RESIZE_KEYS`` ((MoGDE)AffineResize, MoGDEResize3D).

    Raises:
        ValueError: the config's train loop is not iteration based.
    """
    cfg = Config.fromfile(str(config))
    root = str(data_root) + '/'
    cfg.work_dir = str(work_dir)
    cfg.randomness = dict(seed=seed, deterministic=False)
    cfg.default_hooks.checkpoint = None
    if cfg.get('visualizer') is not None:
        cfg.visualizer.name = f'overfit_{work_dir.name}'  # one visualizer instance per run
    for key in ('train_dataloader', 'val_dataloader', 'test_dataloader'):
        if cfg.get(key) is not None:
            cfg[key].dataset.data_root = root
            cfg[key].dataset.ann_file = 'kitti_infos_train.pkl'
            cfg[key].num_workers = 0
            cfg[key].persistent_workers = False
            if img_scale is not None:
                for step in cfg[key].dataset.pipeline:
                    if step['type'] in RESIZE_KEYS:
                        step[RESIZE_KEYS[step['type']]] = (int(img_scale[0]), int(img_scale[1]))
    for key in ('val_evaluator', 'test_evaluator'):
        if cfg.get(key) is not None:
            cfg[key].ann_file = root + 'kitti_infos_train.pkl'
    if cfg.train_cfg.get('type') != 'IterBasedTrainLoop':
        raise ValueError(f'{config}: train_cfg must be an IterBasedTrainLoop for this tool')
    if iters is not None:
        set_max_iters(cfg, iters)
    if lr is not None:
        cfg.optim_wrapper.optimizer.lr = float(lr)
    return cfg


def run_settings(cfg: Config) -> Dict[str, Any]:
    """The training settings of a built config that a fair comparison keeps equal."""
    img_scale = next(
        s[RESIZE_KEYS[s['type']]]
        for s in cfg.train_dataloader.dataset.pipeline
        if s['type'] in RESIZE_KEYS
    )
    return dict(
        iters=int(cfg.train_cfg.max_iters),
        batch_size=int(cfg.train_dataloader.batch_size),
        img_scale=list(img_scale),
        lr=float(cfg.optim_wrapper.optimizer.lr),
        param_scheduler=[dict(s) for s in cfg.param_scheduler],
        seed=int(cfg.randomness.seed),
    )


# --------------------------------------------------------------------------- scoring


@torch.no_grad()
def score_frames(
    runner: Runner,
    dataloader,
    evaluator_cfg: dict,
    tag: str,
    no_pose_sources: Sequence[str] = NO_POSE_SOURCES,
) -> Tuple[Dict[str, Any], List[dict]]:
    """Predict every frame of ``dataloader`` and score it (AP, depth error, pose).

    Args:
        runner: the runner whose model is scored (put in eval mode, then back).
        dataloader: the evaluation dataloader (train = eval frames).
        evaluator_cfg: config of the KITTI metric (``MoGDEKittiMetric``).
        tag: 'before' / 'after' / 'iter N', for the log.
        no_pose_sources: ground-pose sources that are not a label (`pose_error_summary`).

    Returns:
        ``(scores, gt_annos)``: scores with ``car_ap40``, ``depth``, ``cars`` (the matches),
        ``pose``, ``num_detections``, ``num_car_detections``, ``seconds``; the ground-truth
        KITTI annotation dicts of the frames.
    """
    t0 = time.perf_counter()
    model = runner.model
    was_training = model.training
    model.eval()
    metric = runner.build_evaluator(evaluator_cfg).metrics[0]
    metric.dataset_meta = dataloader.dataset.metainfo
    poses = []
    for data in dataloader:
        outputs = model.test_step(data)
        for sample in outputs:
            poses.append((sample.metainfo.get('ground_pose'), sample.get('pred_ground_pose')))
        metric.process(data, [sample.to_dict() for sample in outputs])
    results, metric.results = metric.results, []
    ap = metric.compute_metrics(results)  # also loads metric.data_infos from ann_file
    formatted, tmp_dir = metric.format_results(results, classes=metric.classes)
    if tmp_dir is not None:
        tmp_dir.cleanup()
    dets = formatted['pred_instances_3d']
    gts = [metric.data_infos[r['sample_idx']]['kitti_annos'] for r in results]
    frames = [
        Path(dataloader.dataset.get_data_info(r['sample_idx'])['img_path']).stem for r in results
    ]
    matches = [
        dict(frame=frame, **m)
        for frame, gt, det in zip(frames, gts, dets)
        for m in match_cars(gt, det)
    ]
    if was_training:
        model.train()
    out = dict(
        car_ap40=car_ap_table(ap, 'pred_instances_3d/'),
        depth=depth_error_summary(matches),
        cars=matches,
        pose=pose_error_summary(poses, no_pose_sources),
        num_detections=int(sum(len(d['name']) for d in dets)),
        num_car_detections=int(sum(int((d['name'] == 'Car').sum()) for d in dets)),
        seconds=time.perf_counter() - t0,
    )
    print_log(
        f'[{tag}] Car 3D AP40 mod {out["car_ap40"].get("3D_AP40_moderate_strict")} '
        f'BEV {out["car_ap40"].get("BEV_AP40_moderate_strict")}, depth {out["depth"]}, '
        f'pose {out["pose"]}, {out["num_detections"]} detections',
        logger='current',
    )
    return out, gts


class OverfitScoreHook(Hook):
    """Scores the frames before the first and after the last training iteration.

    ``before_train`` runs after ``Runner.train`` has initialised the weights, so BEFORE is
    the model that training starts from. With ``interval > 0`` it also scores them every
    ``interval`` iterations (not counted as training time). Records the total loss of every
    iteration.
    """

    priority = 'LOW'

    def __init__(
        self,
        dataloader,
        evaluator_cfg: dict,
        interval: int = 0,
        no_pose_sources: Sequence[str] = NO_POSE_SOURCES,
    ) -> None:
        self.dataloader = dataloader
        self.evaluator_cfg = evaluator_cfg
        self.interval = int(interval)
        self.no_pose_sources = tuple(no_pose_sources)
        self.progress: List[Dict[str, Any]] = []
        self.scores: Dict[str, Dict[str, Any]] = {}
        self.gt_annos: List[dict] = []
        self.losses: List[float] = []
        self.train_start: Optional[float] = None
        self.train_seconds: Optional[float] = None

    def before_train(self, runner: Runner) -> None:
        """Score the initial model; start the training clock."""
        self.scores['before'], self.gt_annos = score_frames(
            runner, self.dataloader, self.evaluator_cfg, 'before', self.no_pose_sources
        )
        self.train_start = time.perf_counter()

    def after_train_iter(self, runner, batch_idx, data_batch=None, outputs=None) -> None:
        """Keep the iteration's total loss; score every ``interval`` iterations."""
        if outputs is not None and 'loss' in outputs:
            self.losses.append(float(torch.as_tensor(outputs['loss']).detach()))
        done = runner.iter + 1
        if self.interval > 0 and done % self.interval == 0 and done < runner.max_iters:
            t0 = time.perf_counter()
            score, _ = score_frames(
                runner, self.dataloader, self.evaluator_cfg, f'iter {done}', self.no_pose_sources
            )
            score.pop('cars')  # the per-car records are kept for BEFORE and AFTER only
            self.progress.append(dict(iter=done, **score))
            self.train_start += time.perf_counter() - t0  # scoring is not training time

    def after_train(self, runner: Runner) -> None:
        """Stop the training clock; score the trained model."""
        self.train_seconds = time.perf_counter() - self.train_start
        self.scores['after'], _ = score_frames(
            runner, self.dataloader, self.evaluator_cfg, 'after', self.no_pose_sources
        )


def run_names(configs: Sequence[Path]) -> List[str]:
    """Short row names: the config name up to its first ``_`` (``smoke``, ``mogde-smoke``),
    the whole file stem where two configs would share one."""
    short = [c.name.split('_')[0] for c in configs]
    return short if len(set(short)) == len(short) else [c.stem for c in configs]


def run_config(
    name: str, config: Path, cfg: Config, eval_interval: int
) -> Tuple[Dict[str, Any], List[dict]]:
    """Train one built config, scoring before and after; the run's report and ground truth."""
    # The frames are scored by OverfitScoreHook, not by the runner's validation loop.
    eval_loader_cfg, evaluator_cfg = cfg.val_dataloader, cfg.val_evaluator
    settings = run_settings(cfg)
    for key in ('val', 'test'):
        cfg[f'{key}_dataloader'] = cfg[f'{key}_cfg'] = cfg[f'{key}_evaluator'] = None
    # Images whose pose the model's loss ignores have no pose label for the pose error either.
    gde = cfg.model.get('gde') or {}
    no_pose = tuple(NO_POSE_SOURCES) + tuple(gde.get('ignore_pose_sources', ()))
    runner = Runner.from_cfg(cfg)
    loader = runner.build_dataloader(eval_loader_cfg)
    hook = OverfitScoreHook(loader, evaluator_cfg, eval_interval, no_pose)
    runner.register_hook(hook)
    wall0 = time.perf_counter()
    runner.train()
    wall = time.perf_counter() - wall0
    trend = loss_trend(hook.losses)
    report = dict(
        name=name,
        config=shown_path(config),
        model=str(cfg.model.type),
        **settings,
        no_pose_sources=list(no_pose),
        train_seconds=hook.train_seconds,
        seconds_per_iter=hook.train_seconds / max(1, settings['iters']),
        wall_seconds=wall,
        loss_first_mean=trend[0] if trend else None,
        loss_last_mean=trend[1] if trend else None,
        before=hook.scores['before'],
        after=hook.scores['after'],
        progress=hook.progress,
    )
    return report, hook.gt_annos


# --------------------------------------------------------------------------- report


def report_markdown(report: Dict[str, Any]) -> str:
    """The tables of a report under a short header (frames, settings)."""
    runs = report['runs']
    lines = [
        f'Frames (train = eval): {", ".join(report["frames"])} from {report["root"]}',
        f'Seed {report["seed"]}, {report["torch_threads"]} torch thread(s).',
    ]
    for run in runs:
        lines.append(
            f'- {run["name"]}: {run["config"]} ({run["model"]}), {run["iters"]} iterations, '
            f'batch {run["batch_size"]}, {run["img_scale"][0]}x{run["img_scale"][1]}, '
            f'lr {run["lr"]:g}, {run["train_seconds"]:.0f} s training'
        )
    for iou, thr in IOU_LEVELS.items():
        lines += ['', f'Car AP40, IoU {thr}:', '']
        lines.append(format_report_table(report['ceiling'], runs, iou))
    return '\n'.join(lines) + '\n'


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    """Command-line arguments."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--configs',
        nargs='+',
        default=[str(c) for c in DEFAULT_CONFIGS],
        help='configs to compare, each run on the same frames and settings '
        '(default: the SMOKE and SMOKE + MoGDE overfit configs)',
    )
    parser.add_argument(
        '--root',
        default=str(data_paths.kitti_root()),
        help='KITTI root to take the frames from (default: %(default)s)',
    )
    parser.add_argument(
        '--frames',
        default=None,
        help='comma-separated KITTI frame ids (default: '
        f'{",".join(PREFERRED_FRAMES)} if the root has them, else all its labelled frames)',
    )
    parser.add_argument('--iters', type=int, default=None, help='iterations (default: config)')
    parser.add_argument(
        '--img-scale',
        type=int,
        nargs=2,
        metavar=('W', 'H'),
        default=None,
        help='network input size (default: config)',
    )
    parser.add_argument('--lr', type=float, default=None, help='learning rate (default: config)')
    parser.add_argument('--seed', type=int, default=0, help='random seed (default: 0)')
    parser.add_argument('--work-dir', default=None, help='logs and data root (default: a temp dir)')
    parser.add_argument(
        '--threads',
        type=int,
        default=1,
        help='torch CPU threads (default: 1; 2 threads on 2 busy cores ran ~10x slower)',
    )
    parser.add_argument(
        '--eval-interval', type=int, default=0, help='also score every N iterations (0: off)'
    )
    parser.add_argument(
        '--out',
        action='append',
        default=[],
        help='write the report here: JSON for .json, markdown tables for .md (repeatable)',
    )
    args = parser.parse_args(argv)
    for out in args.out:
        if Path(out).suffix not in REPORT_SUFFIXES:
            parser.error(f'--out {out}: the file name must end in one of {REPORT_SUFFIXES}')
    for config in args.configs:
        if not Path(config).is_file():
            parser.error(f'--configs: {config} does not exist')
    if args.iters is not None and args.iters < 1:
        parser.error(f'--iters must be >= 1, got {args.iters}')
    return args


def main(argv: Optional[List[str]] = None) -> int:
    """Build the frames' data root, train and score every config; returns the exit status."""
    args = parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    root = Path(args.root)
    if args.frames is None:
        frames = default_frames(root)
    else:
        frames = [f.strip() for f in args.frames.split(',') if f.strip()]
    tmp = None
    if args.work_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix='mogde_overfit_')
        work_dir = Path(tmp.name)
    else:
        work_dir = Path(args.work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    data_root = make_data_root(frames, root, work_dir / 'data')

    configs = [Path(c) for c in args.configs]
    cfgs = [
        build_config(
            c, data_root, work_dir / f'{i}_{c.stem}', args.iters, args.img_scale, args.lr, args.seed
        )
        for i, c in enumerate(configs)
    ]
    settings = [run_settings(c) for c in cfgs]
    if any(s != settings[0] for s in settings[1:]):
        print_log(
            'the configs differ in their training settings, so the comparison measures more '
            f'than the model: {dict(zip(map(shown_path, configs), settings))}',
            logger='current',
            level=logging.WARNING,
        )
    runs, gts = [], None
    for name, config, cfg in zip(run_names(configs), configs, cfgs):
        run, run_gts = run_config(name, config, cfg, args.eval_interval)
        runs.append(run)
        gts = gts if gts is not None else run_gts
    report = dict(
        frames=frames,
        root=shown_path(root),
        seed=args.seed,
        torch_threads=torch.get_num_threads(),
        ceiling=ceiling_ap(gts),
        runs=runs,
    )
    text = report_markdown(report)
    print(text)
    for out in args.out:
        path = Path(out)
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == '.json':
            path.write_text(json.dumps(report, indent=2, default=float) + '\n')
        else:
            path.write_text(text)
    if tmp is not None:
        tmp.cleanup()
    last = [r['loss_last_mean'] for r in runs]
    return 1 if any(v is not None and not math.isfinite(v) for v in last) else 0


if __name__ == '__main__':
    sys.exit(main())
