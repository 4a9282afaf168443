"""Run variants derived from a config: an mmengine ``Config`` in, a new ``Config`` out.

The input config is never modified. Each variant is one detector-independent rule, so every
core (SMOKE, GUPNet, M3D-RPN, MonoPair, baseline or +MoGDE) gets it the same way:

- `set_max_iters`: an iteration-based schedule of another length, its LR steps, validation
  and checkpoint intervals moved along;
- `overfit_variant`: the "does it learn?" run of a kitti-mini CPU config: a few frames are both
  the training and the evaluation set, nothing is augmented, and the schedule is the
  iteration-based one of ``configs/_base_/kitti-mini-overfit.py`` (its values are read from
  that fragment, which the demo config also lists as a base);
- `perturbed_pose_variant`: the pose-robustness test config (paper Table 3): the seeded
  ``RandomCameraPose`` of sigma degrees right after ``LoadGroundPose`` in the test pipeline and
  the metric undoing the rotation (the edit and its checks are
  :mod:`mogde_plugin.analysis.robustness`);
- `perturbed_config`: `perturbed_pose_variant` made a test run of one checkpoint (its work
  dir, experiment name, no launcher), as ``tools/analysis_tools/robustness_eval.py`` runs it.

``tools/misc/derive_config.py`` writes any of them to a file, for ``mim train`` / ``mim test``.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from functools import lru_cache
from typing import Any

from mmengine.config import Config

from mogde_plugin.analysis.robustness import check_evaluator, perturbed_test_pipeline
from mogde_plugin.utils.data_paths import repo_root

__all__ = [
    'OVERFIT_FRAGMENT',
    'PERTURBATION_SEED',
    'overfit_variant',
    'perturbed_config',
    'perturbed_pose_variant',
    'set_max_iters',
]

#: The detector-independent overfit settings (``overfit_*`` named values).
OVERFIT_FRAGMENT = repo_root() / 'configs' / '_base_' / 'kitti-mini-overfit.py'
#: The ``RandomCameraPose`` seed of the pose-robustness test configs.
PERTURBATION_SEED = 0
#: The config key naming the training steps an overfit run switches off (set by
#: ``configs/_base_/datasets/kitti-mono3d-ground-pose.py``).
AUGMENTATIONS_KEY = 'ground_pose_augmentations'


def _where(cfg: Config) -> str:
    """The config's file for error messages (``'config'`` for one built in memory)."""
    return str(cfg.filename) if getattr(cfg, 'filename', None) else 'config'


def set_max_iters(cfg: Config, iters: int) -> Config:
    """The config with its ``IterBasedTrainLoop`` run for ``iters`` iterations.

    ``train_cfg.max_iters`` and ``val_interval`` become ``iters``; every ``param_scheduler``
    milestone ``m`` becomes ``round(m * iters / old)`` (the same fraction of the run) and an
    ``end`` equal to the old length becomes ``iters`` (a warm-up keeps its length); a
    checkpoint hook saving every ``old`` iterations (i.e. at the end) saves every ``iters``.

    Args:
        cfg: an mmengine ``Config`` with an iteration-based ``train_cfg`` (not modified).
        iters: the new number of iterations (>= 1).

    Returns:
        The new ``Config``.

    Raises:
        ValueError: ``iters < 1``, or the train loop is not an ``IterBasedTrainLoop``.
    """
    iters = int(iters)
    if iters < 1:
        raise ValueError(f'iters must be >= 1, got {iters}')
    train_cfg = cfg.get('train_cfg') or {}
    if train_cfg.get('type') != 'IterBasedTrainLoop':
        raise ValueError(
            f'{_where(cfg)}: train_cfg must be an IterBasedTrainLoop to set its iterations, got '
            f'{train_cfg.get("type")!r}'
        )
    new = copy.deepcopy(cfg)
    old = int(new.train_cfg.max_iters)
    new.train_cfg.max_iters = iters
    new.train_cfg.val_interval = iters
    for sched in new.get('param_scheduler') or []:
        if 'milestones' in sched:
            sched['milestones'] = [round(m * iters / old) for m in sched['milestones']]
        if sched.get('end', 0) == old:
            sched['end'] = iters
    checkpoint = (new.get('default_hooks') or {}).get('checkpoint')
    if checkpoint is not None and checkpoint.get('interval') == old:
        checkpoint['interval'] = iters
    return new


@lru_cache(maxsize=1)
def _overfit_settings() -> Config:
    """The named values of :data:`OVERFIT_FRAGMENT` (loaded once)."""
    if not OVERFIT_FRAGMENT.is_file():
        raise FileNotFoundError(f'the overfit settings {OVERFIT_FRAGMENT} do not exist')
    return Config.fromfile(str(OVERFIT_FRAGMENT))


def _dataset(loader: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    dataset = loader.get('dataset')
    if not isinstance(dataset, Mapping) or 'pipeline' not in dataset:
        raise ValueError(
            f'{where}: {key}.dataset has no pipeline (wrapped datasets are not supported)'
        )
    return dataset


def overfit_variant(cfg: Config, *, iters: int | None = None, lr: float | None = None) -> Config:
    """The overfit run of a kitti-mini CPU config: train = evaluation set, no augmentation.

    Merged into ``cfg`` as a child config would be (``configs/_base_/kitti-mini-overfit.py``'s
    ``overfit_*`` values): the training pipeline (the dataloader's and ``train_pipeline``)
    without the steps of ``cfg.ground_pose_augmentations``; an ``InfiniteSampler``; the
    training ann file (``kitti_infos_train.pkl``) for training, validation and test, with
    batch size 1 for the latter two and each evaluator's ``ann_file`` under its dataset's
    ``data_root``; Adam with gradient clipping; an ``IterBasedTrainLoop`` of
    ``overfit_max_iters`` validated once at the end; a 50-iteration linear warm-up and x0.1
    for the last fifth; one checkpoint at the end; logs every 10 iterations. The model, the
    test pipeline and everything else are ``cfg``'s.

    Args:
        cfg: a detector's kitti-mini CPU config (not modified).
        iters: the run's length instead of the fragment's (`set_max_iters` moves the
            schedule along).
        lr: Adam's learning rate instead of the fragment's.

    Returns:
        The new ``Config``.

    Raises:
        ValueError: ``cfg`` has no ``ground_pose_augmentations`` or no training dataset with
            a pipeline, or ``iters < 1``.
    """
    where = _where(cfg)
    dropped = cfg.get(AUGMENTATIONS_KEY)
    if dropped is None:
        raise ValueError(
            f'{where}: no {AUGMENTATIONS_KEY} (the augmenting steps an overfit run drops); '
            'base the config on configs/_base_/datasets/kitti-mono3d-ground-pose.py'
        )
    settings = _overfit_settings()
    ann_file = settings.overfit_ann_file
    train_set = _dataset(cfg.get('train_dataloader') or {}, 'train_dataloader', where)
    train_pipeline = [p for p in train_set['pipeline'] if p['type'] not in dropped]
    override: dict[str, Any] = dict(
        train_dataloader=dict(
            sampler=settings.overfit_sampler,
            dataset=dict(ann_file=ann_file, pipeline=train_pipeline),
        ),
        optim_wrapper=settings.overfit_optim_wrapper,
        train_cfg=settings.overfit_train_cfg,
        param_scheduler=settings.overfit_param_scheduler,
        default_hooks=settings.overfit_hooks,
        log_processor=settings.overfit_log_processor,
    )
    if 'train_pipeline' in cfg:
        override['train_pipeline'] = train_pipeline
    for split in ('val', 'test'):
        loader = cfg.get(f'{split}_dataloader')
        if loader is None:
            continue
        override[f'{split}_dataloader'] = dict(batch_size=1, dataset=dict(ann_file=ann_file))
        if cfg.get(f'{split}_evaluator') is not None:
            root = str(loader.get('dataset', {}).get('data_root') or '')
            override[f'{split}_evaluator'] = dict(ann_file=root + ann_file)
    new = copy.deepcopy(cfg)
    new.merge_from_dict(copy.deepcopy(override), allow_list_keys=False)
    if iters is not None:
        new = set_max_iters(new, iters)
    if lr is not None:
        new.optim_wrapper.optimizer.lr = float(lr)
    return new


def perturbed_pose_variant(
    cfg: Config, sigma_deg: float, *, seed: int = PERTURBATION_SEED, where: str | None = None
) -> Config:
    """The pose-robustness test config: pitch and roll ~ N(0, sigma_deg^2) degrees.

    The test dataloader's pipeline (and ``test_pipeline``) becomes
    :func:`~mogde_plugin.analysis.robustness.perturbed_test_pipeline` of it (every
    ``RandomCameraPose`` removed, ``RandomCameraPose(pitch=sigma_deg, roll=sigma_deg,
    dist='normal', seed=seed)`` right after ``LoadGroundPose``, for sigma 0 too) and every test
    evaluator gets ``undo_camera_perturbation=True``. Training and validation are ``cfg``'s.

    Args:
        cfg: an unperturbed config whose test pipeline keeps the camera bookkeeping
            (``LoadGroundPose`` ... ``MoGDEPack3DDetInputs``) and whose test evaluator is
            ``MoGDEKittiMetric`` (not modified).
        sigma_deg: std of the pitch and roll deltas, degrees (>= 0).
        seed: the transform's seed (the draw per image is keyed on the image file name).
        where: config name for error messages (default: the config's file).

    Returns:
        The new ``Config``.

    Raises:
        ValueError: a bad sigma, a test set-up the perturbation cannot be undone on, or a
            wrapped test dataset.
    """
    where = where or _where(cfg)
    check_evaluator(cfg.get('test_evaluator'), where)
    new = copy.deepcopy(cfg)
    dataset = _dataset(new.get('test_dataloader') or {}, 'test_dataloader', where)
    pipeline = perturbed_test_pipeline(dataset['pipeline'], sigma_deg, seed, where)
    dataset['pipeline'] = pipeline
    if 'test_pipeline' in new:
        new.test_pipeline = copy.deepcopy(pipeline)
    evaluators = new.test_evaluator
    for evaluator in [evaluators] if isinstance(evaluators, Mapping) else evaluators:
        evaluator['undo_camera_perturbation'] = True
    return new


def perturbed_config(
    cfg: Config,
    sigma: float,
    seed: int,
    checkpoint: str,
    work_dir: str,
    experiment_name: str,
    where: str = 'config',
) -> Config:
    """A copy of ``cfg`` that tests ``checkpoint`` under the perturbation ``sigma``.

    :func:`perturbed_pose_variant` with ``load_from``, ``resume=False``, ``work_dir``,
    ``launcher='none'`` and ``experiment_name`` (distinct per run, so several runners in one
    process keep separate loggers).

    Args:
        cfg: the loaded ``mmengine.Config`` (not modified).
        sigma: degrees.
        seed: RandomCameraPose seed.
        checkpoint: checkpoint path.
        work_dir: this run's output folder.
        experiment_name: this run's name.
        where: config name for error messages.

    Returns:
        The new ``mmengine.Config``.

    Raises:
        ValueError: as :func:`perturbed_pose_variant`.
    """
    new = perturbed_pose_variant(cfg, sigma, seed=seed, where=where)
    new.load_from = str(checkpoint)
    new.resume = False
    new.work_dir = str(work_dir)
    new.launcher = 'none'
    new.experiment_name = experiment_name
    return new
