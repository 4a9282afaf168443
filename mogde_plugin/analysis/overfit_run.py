"""The overfit run: a few KITTI frames as training and evaluation set, scored before and after.

``tools/analysis_tools/overfit_kitti_mini.py`` is the command line over `run_overfit`
(docs/overfit.md); every figure is defined in :mod:`mogde_plugin.analysis.overfit`.

Every config runs on the same frames with the same seed and the same overrides, one after the
other in this process, through mmengine's ``Runner``. A config is a detector's kitti-mini CPU
config (``projects/<Core>/configs/*_kitti-mini-cpu.py``) turned into its overfit run by
:func:`mogde_plugin.analysis.config_variants.overfit_variant` (no augmentation, iteration-based
schedule, train = evaluation set), then pointed at the frames (`build_config`).
`OverfitScoreHook` scores the frames right after the weights are initialised (BEFORE) and
after the last iteration (AFTER) with ``MoGDEKittiMetric`` (`score_frames`), and AFTER again
under each head test-setting override asked for (``also_score``, e.g. MonoPair's
``adjust_locations=False``).

The configs must differ only in the MoGDE parts (`comparison_differences`: the tool refuses
others before training), and every run records its first iterations' sample ids and
augmentation draws (`DrawRecordHook`); a run whose record differs from the first run's stops.
"""

from __future__ import annotations

import contextlib
import json
import math
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import torch
from mmengine.config import Config
from mmengine.hooks import Hook
from mmengine.logging import print_log
from mmengine.runner import Runner

from mogde_plugin.analysis.config_pairs import comparison_differences
from mogde_plugin.analysis.config_variants import overfit_variant
from mogde_plugin.analysis.draw_record import DrawRecordHook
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
from mogde_plugin.analysis.records import machine_info, write_text
from mogde_plugin.datasets.kitti_converter import create_kitti_infos
from mogde_plugin.models.cores.hook_utils import unwrapped_model
from mogde_plugin.utils import data_paths

__all__ = [
    'DEFAULT_CONFIGS',
    'PREFERRED_FRAMES',
    'REPORT_SUFFIXES',
    'OverfitScoreHook',
    'OverfitSettings',
    'also_score_name',
    'build_config',
    'default_frames',
    'exit_status',
    'frame_missing',
    'make_data_root',
    'parse_also_score',
    'report_markdown',
    'run_config',
    'run_names',
    'run_overfit',
    'run_settings',
    'score_frames',
    'write_reports',
]

CONFIG_DIR = data_paths.repo_root() / 'projects' / 'SMOKE' / 'configs'
#: the SMOKE baseline and SMOKE + MoGDE kitti-mini CPU configs
DEFAULT_CONFIGS = (
    CONFIG_DIR / 'smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py',
    CONFIG_DIR / 'mogde-smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py',
)
#: Six kitti_mini frames with the most "moderate" cars (42 cars: 14 easy, 27 moderate, 34 hard).
PREFERRED_FRAMES = ('000038', '000010', '000008', '000021', '000025', '000032')
#: the resize steps whose input size ``img_scale`` sets, and the key holding it
RESIZE_KEYS = {
    'MoGDEAffineResize': 'img_scale',
    'AffineResize': 'img_scale',
    'MoGDEResize3D': 'scale',
}
FRAME_FILES = (('image_2', 'png'), ('label_2', 'txt'), ('calib', 'txt'))
#: report files: JSON for ``.json``, the markdown tables for ``.md``
REPORT_SUFFIXES = ('.json', '.md')
TRAIN_ANN = 'kitti_infos_train.pkl'

shown_path = data_paths.repo_relative


@dataclass(frozen=True)
class OverfitSettings:
    """The settings of one overfit comparison (the tool's command line).

    Attributes:
        configs: kitti-mini CPU configs, each run on the same frames and settings.
        root: KITTI root the frames are taken from (None: ``data_paths.kitti_root()``).
        frames: six-digit frame ids (None: `default_frames` of ``root``).
        iters / img_scale ``(W, H)`` / lr: overrides (None: the overfit run's own).
        seed: random seed.
        work_dir: logs and the frames' data root (None: a temporary folder).
        threads: torch CPU threads (0: leave torch's setting).
        eval_interval: also score every N iterations (0: off).
        out: report files (`REPORT_SUFFIXES`).
        also_score: head test settings to score AFTER again under, each a ``(key, value)``
            of the head's ``test_cfg`` (e.g. ``('adjust_locations', False)``).
        draw_iters: iterations whose sample ids and draws are recorded and compared.

    Raises:
        ValueError: a report name without a known suffix, a missing config, ``iters < 1``,
            ``draw_iters < 1``.
    """

    configs: tuple[Path, ...] = DEFAULT_CONFIGS
    root: Optional[Path] = None
    frames: Optional[tuple[str, ...]] = None
    iters: Optional[int] = None
    img_scale: Optional[tuple[int, int]] = None
    lr: Optional[float] = None
    seed: int = 0
    work_dir: Optional[Path] = None
    threads: int = 1
    eval_interval: int = 0
    out: tuple[Path, ...] = ()
    also_score: tuple[tuple[str, Any], ...] = ()
    draw_iters: int = 8

    def __post_init__(self) -> None:
        if self.draw_iters < 1:
            raise ValueError(f'--draw-iters must be >= 1, got {self.draw_iters}')
        for out in self.out:
            if Path(out).suffix not in REPORT_SUFFIXES:
                raise ValueError(f'--out {out}: the file name must end in one of {REPORT_SUFFIXES}')
        for config in self.configs:
            if not Path(config).is_file():
                raise ValueError(f'--configs: {config} does not exist')
        if self.iters is not None and self.iters < 1:
            raise ValueError(f'--iters must be >= 1, got {self.iters}')
        object.__setattr__(self, 'configs', tuple(Path(c) for c in self.configs))
        object.__setattr__(self, 'out', tuple(Path(o) for o in self.out))


# --------------------------------------------------------------------------- data


def frame_missing(root: Path, frame: str) -> Optional[Path]:
    """The first of the frame's image / label / calib files that ``root`` lacks, or None."""
    for sub, ext in FRAME_FILES:
        path = root / 'training' / sub / f'{frame}.{ext}'
        if not path.is_file():
            return path
    return None


def default_frames(root: Path) -> list[str]:
    """`PREFERRED_FRAMES` if ``root`` has them all, else every complete labelled frame.

    Raises:
        FileNotFoundError: ``root`` has no complete labelled frame.
    """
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


# --------------------------------------------------------------------------- configs


def build_config(
    config: Path,
    data_root: Path,
    work_dir: Path,
    iters: Optional[int],
    img_scale: Optional[Sequence[int]],
    lr: Optional[float],
    seed: int,
) -> Config:
    """The overfit run of a kitti-mini config on the frames of ``data_root``.

    `overfit_variant` (with ``iters`` and ``lr``) makes the run; then the data root, work
    dir and seed are filled in, every loader and evaluator reads the train infos (train =
    evaluation set) without worker processes, checkpoints are not saved (a 231 MB file per
    run) and ``img_scale`` replaces the input size of every resize step of ``RESIZE_KEYS``
    ((MoGDE)AffineResize, MoGDEResize3D).

    Raises:
        ValueError: the run's train loop is not iteration based.
    """
    cfg = overfit_variant(Config.fromfile(str(config)), iters=iters, lr=lr)
    root = str(data_root) + '/'
    cfg.work_dir = str(work_dir)
    cfg.randomness = dict(seed=seed, deterministic=False)
    cfg.default_hooks.checkpoint = None
    if cfg.get('visualizer') is not None:
        cfg.visualizer.name = f'overfit_{work_dir.name}'  # one visualizer instance per run
    for key in ('train_dataloader', 'val_dataloader', 'test_dataloader'):
        if cfg.get(key) is not None:
            cfg[key].dataset.data_root = root
            cfg[key].dataset.ann_file = TRAIN_ANN
            cfg[key].num_workers = 0
            cfg[key].persistent_workers = False
            if img_scale is not None:
                for step in cfg[key].dataset.pipeline:
                    if step['type'] in RESIZE_KEYS:
                        step[RESIZE_KEYS[step['type']]] = (int(img_scale[0]), int(img_scale[1]))
    for key in ('val_evaluator', 'test_evaluator'):
        if cfg.get(key) is not None:
            cfg[key].ann_file = root + TRAIN_ANN
    if cfg.train_cfg.get('type') != 'IterBasedTrainLoop':
        raise ValueError(f'{config}: train_cfg must be an IterBasedTrainLoop for this tool')
    return cfg


def run_settings(cfg: Config) -> dict[str, Any]:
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
) -> tuple[dict[str, Any], list[dict]]:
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
        also_score: Sequence[tuple[str, Any]] = (),
    ) -> None:
        self.dataloader = dataloader
        self.evaluator_cfg = evaluator_cfg
        self.interval = int(interval)
        self.no_pose_sources = tuple(no_pose_sources)
        self.also_score = tuple(also_score)
        self.progress: list[dict[str, Any]] = []
        self.scores: dict[str, dict[str, Any]] = {}
        self.gt_annos: list[dict] = []
        self.losses: list[float] = []
        self.train_start: Optional[float] = None
        self.train_seconds: Optional[float] = None

    def _head_test_cfg(self, runner: Runner) -> dict:
        """The head's ``test_cfg``, checked to hold every ``also_score`` key."""
        head = getattr(unwrapped_model(runner), 'bbox_head', None)
        test_cfg = getattr(head, 'test_cfg', None)
        for key, _ in self.also_score:
            if not isinstance(test_cfg, dict):
                raise AttributeError(f'also_score {key}: the model has no bbox_head.test_cfg')
            if key not in test_cfg:
                raise KeyError(
                    f'also_score {key}: not a test setting of {type(head).__name__} '
                    f'(it has {sorted(test_cfg)})'
                )
        return test_cfg

    def before_train(self, runner: Runner) -> None:
        """Check the ``also_score`` keys (before any training); score the initial model; start
        the training clock."""
        self._head_test_cfg(runner)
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
        """Stop the training clock; score the trained model, also under each ``also_score``."""
        self.train_seconds = time.perf_counter() - self.train_start
        self.scores['after'], _ = score_frames(
            runner, self.dataloader, self.evaluator_cfg, 'after', self.no_pose_sources
        )
        test_cfg = self._head_test_cfg(runner)
        for key, value in self.also_score:
            kept = test_cfg[key]
            test_cfg[key] = value
            try:
                tag = also_score_name(key, value)
                self.scores[tag], _ = score_frames(
                    runner, self.dataloader, self.evaluator_cfg, tag, self.no_pose_sources
                )
            finally:
                test_cfg[key] = kept


def also_score_name(key: str, value: Any) -> str:
    """The report key of the AFTER scores under a head test setting: ``after:<key>=<value>``."""
    return f'after:{key}={value}'


def parse_also_score(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` of the command line as ``(key, value)``; the value read as a Python
    literal (``False``, ``0.3``), else kept as text.

    Raises:
        ValueError: no ``=`` or an empty key.
    """
    import ast

    key, eq, value = text.partition('=')
    if not eq or not key.strip():
        raise ValueError(f'--also-score {text!r}: expected KEY=VALUE, e.g. adjust_locations=False')
    try:
        parsed = ast.literal_eval(value.strip())
    except (ValueError, SyntaxError):
        parsed = value.strip()
    return key.strip(), parsed


def run_names(configs: Sequence[Path]) -> list[str]:
    """Short row names: the config name up to its first ``_`` (``smoke``, ``mogde-smoke``),
    the whole file stem where two configs would share one."""
    short = [c.name.split('_')[0] for c in configs]
    return short if len(set(short)) == len(short) else [c.stem for c in configs]


def run_config(
    name: str,
    config: Path,
    cfg: Config,
    eval_interval: int,
    also_score: Sequence[tuple[str, Any]] = (),
    draw_iters: int = 8,
    reference_draws: Optional[Sequence[Sequence[dict]]] = None,
) -> tuple[dict[str, Any], list[dict]]:
    """Train one built config, scoring before and after; the run's report and ground truth.

    The report's ``draws`` are the sample ids and draws of its first ``draw_iters`` iterations
    (`DrawRecordHook`); with ``reference_draws`` training stops (RuntimeError) once they differ.
    """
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
    hook = OverfitScoreHook(loader, evaluator_cfg, eval_interval, no_pose, also_score)
    runner.register_hook(hook)
    draws = DrawRecordHook(draw_iters, reference_draws, name)
    runner.register_hook(draws)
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
        also_scored={k: v for k, v in hook.scores.items() if k not in ('before', 'after')},
        progress=hook.progress,
        draws=draws.record,
    )
    return report, hook.gt_annos


# --------------------------------------------------------------------------- the run


def run_overfit(settings: OverfitSettings) -> dict[str, Any]:
    """Build the frames' data root, train and score every config.

    Returns:
        The report: ``frames``, ``root``, ``seed``, ``torch_threads``, ``machine``
        (`machine_info`), ``ceiling`` (`ceiling_ap` of the frames) and ``runs`` (one
        `run_config` report per config, in order).

    Raises:
        FileNotFoundError / ValueError: no usable frames (`default_frames`, `make_data_root`)
            or a config that is not iteration based once made an overfit run.
    """
    if settings.threads:
        torch.set_num_threads(settings.threads)
    machine = machine_info()
    root = Path(settings.root) if settings.root is not None else data_paths.kitti_root()
    frames = list(settings.frames) if settings.frames is not None else default_frames(root)
    if settings.work_dir is None:
        where = tempfile.TemporaryDirectory(prefix='mogde_overfit_')
    else:
        where = contextlib.nullcontext(str(settings.work_dir))
    with where as folder:
        work_dir = Path(folder)
        work_dir.mkdir(parents=True, exist_ok=True)
        data_root = make_data_root(frames, root, work_dir / 'data')
        configs = list(settings.configs)
        cfgs = [
            build_config(
                c,
                data_root,
                work_dir / f'{i}_{c.stem}',
                settings.iters,
                settings.img_scale,
                settings.lr,
                settings.seed,
            )
            for i, c in enumerate(configs)
        ]
        names = run_names(configs)
        why = comparison_differences(cfgs, names)
        if why:
            raise ValueError(
                '--configs: these runs would differ outside the MoGDE parts, so the comparison '
                f'would measure more than MoGDE: {"; ".join(why)}'
            )
        runs, gts = [], None
        for name, config, cfg in zip(names, configs, cfgs):
            run, run_gts = run_config(
                name,
                config,
                cfg,
                settings.eval_interval,
                settings.also_score,
                settings.draw_iters,
                runs[0]['draws'] if runs else None,
            )
            runs.append(run)
            gts = gts if gts is not None else run_gts
    return dict(
        frames=frames,
        root=shown_path(root),
        seed=settings.seed,
        torch_threads=torch.get_num_threads(),
        machine=machine,
        ceiling=ceiling_ap(gts),
        runs=runs,
    )


def report_markdown(report: dict[str, Any]) -> str:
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


def write_reports(report: dict[str, Any], paths: Sequence[Path]) -> None:
    """Each path gets the report: JSON for ``.json``, `report_markdown` for ``.md``."""
    for path in paths:
        if Path(path).suffix == '.json':
            write_text(path, json.dumps(report, indent=2, default=float) + '\n')
        else:
            write_text(path, report_markdown(report))


def exit_status(report: dict[str, Any]) -> int:
    """1 when a run ended with a non-finite mean loss, else 0."""
    last = [r['loss_last_mean'] for r in report['runs']]
    return 1 if any(v is not None and not math.isfinite(v) for v in last) else 0
