"""``MoGDEGroundPoseHook``: the ground-pose labels of the info files in any mmdet3d pipeline.

One line in any config (stock mmdet3d pipelines included)::

    custom_hooks = [dict(type='MoGDEGroundPoseHook')]

Before the training, validation and test loops read their data, the hook edits the built
pipeline of each loop's dataset (through ``ConcatDataset`` / ``RepeatDataset`` /
``ClassBalancedDataset`` wrappers), once:

- a pipeline of stock transforms gets :class:`~.ground_pose.LoadStockGroundPose` right before
  its last ``Pack3DDetInputs`` and ``'ground_pose'`` in that packer's ``meta_keys``;
- a pipeline with MoGDE transforms (:class:`~.camera_state.CameraTrackingTransform`) gets
  :class:`~.ground_pose.LoadGroundPose` before its first one if it has none, and a stock
  ``Pack3DDetInputs`` the MoGDE meta keys (``MOGDE_META_KEYS``).

When the model needs the labels (a GDE whose ``needs_ground_pose`` is true: a pose head while
training, a ``'gt'`` pose or height source), the hook first checks that every info of the
dataset has a ``ground_pose`` and stops with a ``KeyError`` naming the info file and the
frames without one; the loaders it inserts are then ``strict``. Otherwise frames without
labels get the nominal pose (``source='nominal'``).
"""

from __future__ import annotations

from typing import Any, Iterator, Optional

from mmcv.transforms import RandomFlip, RandomResize, Resize
from mmdet.datasets.transforms import RandomCrop
from mmdet3d.datasets.transforms import AffineResize, Pack3DDetInputs
from mmdet3d.registry import HOOKS, TRANSFORMS
from mmengine.hooks import Hook
from mmengine.model import is_model_wrapper

from .camera_state import CameraTrackingTransform
from .formatting import MOGDE_META_KEYS
from .ground_pose import LoadGroundPose, LoadStockGroundPose

__all__ = ['MoGDEGroundPoseHook', 'add_ground_pose']

#: frames named in the missing-label error
_SHOWN = 5

#: stock transforms that move pixels (the MoGDE variants subclass them)
_STOCK_GEOMETRIC = (AffineResize, RandomCrop, RandomFlip, RandomResize, Resize)


def _leaf_datasets(dataset: Any) -> Iterator[Any]:
    """The datasets holding a pipeline, below any mmengine / mmdet3d dataset wrappers."""
    inner = getattr(dataset, 'datasets', None)
    if inner is not None:
        for ds in inner:
            yield from _leaf_datasets(ds)
    elif getattr(dataset, 'dataset', None) is not None:
        yield from _leaf_datasets(dataset.dataset)
    else:
        yield dataset


def _frame(info: dict, index: int) -> str:
    for key in ('img_path', 'sample_idx'):
        if info.get(key) is not None:
            return str(info[key])
    return f'index {index}'


def check_ground_pose_labels(dataset: Any, why: str) -> None:
    """Raise unless every info of ``dataset`` has a ``ground_pose``.

    Args:
        dataset: an mmengine ``BaseDataset`` (``get_data_info``, ``ann_file``).
        why: what needs the labels, for the message.

    Raises:
        KeyError: naming the info file, the number of frames without labels and the first few.
    """
    if hasattr(dataset, 'full_init'):
        dataset.full_init()
    missing = []
    for i in range(len(dataset)):
        info = dataset.get_data_info(i)
        if info.get('ground_pose') is None:
            missing.append(_frame(info, i))
    if missing:
        shown = ', '.join(missing[:_SHOWN]) + (', ...' if len(missing) > _SHOWN else '')
        raise KeyError(
            f'MoGDEGroundPoseHook: {len(missing)} of {len(dataset)} frames of the info file '
            f"{getattr(dataset, 'ann_file', '?')} have no 'ground_pose' ({shown}), and {why} "
            'needs them. Write the infos with tools/dataset_converters/create_kitti_infos.py '
            "(it adds the labels), or use pose_source='nominal' without a pose head."
        )


def add_ground_pose(dataset: Any, strict: bool) -> bool:
    """Put the ground-pose loader and its meta keys into the built pipeline of ``dataset``.

    Args:
        dataset: a dataset with ``pipeline.transforms`` (mmengine ``Compose``).
        strict: build an inserted loader with ``strict=True``.

    Returns:
        True if the pipeline was changed, False if it already loads and packs the pose.

    Raises:
        ValueError: the pipeline has no ``Pack3DDetInputs`` at its top level, or it mixes
            MoGDE transforms with stock geometric ones (its camera state would be stale).
    """
    transforms = dataset.pipeline.transforms
    where = f'the pipeline of the dataset of {getattr(dataset, "ann_file", "?")}'
    packs = [i for i, t in enumerate(transforms) if isinstance(t, Pack3DDetInputs)]
    if not packs:
        raise ValueError(f'MoGDEGroundPoseHook: {where} has no Pack3DDetInputs at its top level')
    pack = transforms[packs[-1]]
    tracked = [i for i, t in enumerate(transforms) if isinstance(t, CameraTrackingTransform)]
    changed = False
    if tracked:
        stock = [
            type(t).__name__
            for t in transforms
            if isinstance(t, _STOCK_GEOMETRIC) and not isinstance(t, CameraTrackingTransform)
        ]
        if stock:
            raise ValueError(
                f'MoGDEGroundPoseHook: {where} mixes MoGDE transforms with the stock {stock}, '
                'which do not update the MoGDE camera state; use their MoGDE variants'
            )
        if not any(isinstance(t, LoadGroundPose) for t in transforms):
            loader = TRANSFORMS.build(dict(type='LoadGroundPose', strict=strict))
            transforms.insert(tracked[0], loader)
            changed = True
        keys = MOGDE_META_KEYS
    else:
        if not any(isinstance(t, LoadStockGroundPose) for t in transforms):
            loader = TRANSFORMS.build(dict(type='LoadStockGroundPose', strict=strict))
            transforms.insert(packs[-1], loader)
            changed = True
        keys = ('ground_pose',)
    missing = tuple(k for k in keys if k not in pack.meta_keys)
    if missing:
        pack.meta_keys = tuple(pack.meta_keys) + missing
    return changed or bool(missing)


@HOOKS.register_module()
class MoGDEGroundPoseHook(Hook):
    """Loads the info files' ground-pose labels into every loop's pipeline (module docstring).

    No arguments: whether the labels are required follows from the model's GDE.
    """

    priority = 'VERY_HIGH'

    def before_train(self, runner) -> None:
        """Edit the training pipeline (labels required for a pose head or a ``'gt'`` source)."""
        self._prepare(runner, runner.train_loop, training=True)

    def before_val(self, runner) -> None:
        """Edit the validation pipeline (labels required for a ``'gt'`` source)."""
        self._prepare(runner, runner.val_loop, training=False)

    def before_test(self, runner) -> None:
        """Edit the test pipeline (labels required for a ``'gt'`` source)."""
        self._prepare(runner, runner.test_loop, training=False)

    @staticmethod
    def _why_needed(runner, training: bool) -> Optional[str]:
        model = runner.model.module if is_model_wrapper(runner.model) else runner.model
        gde = getattr(model, 'gde', None)
        if gde is None or not gde.needs_ground_pose(training):
            return None
        what = 'training' if training else 'testing'
        return f'{what} {type(model).__name__} with pose_source={gde.pose_source!r}'

    def _prepare(self, runner, loop: Any, training: bool) -> None:
        why = self._why_needed(runner, training)
        for dataset in _leaf_datasets(loop.dataloader.dataset):
            if getattr(dataset, '_mogde_ground_pose', False):
                continue
            if why is not None:
                check_ground_pose_labels(dataset, why)
            add_ground_pose(dataset, strict=why is not None)
            dataset._mogde_ground_pose = True
