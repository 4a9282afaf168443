"""The data order and augmentation draws of a training run, recorded and compared.

A fair comparison trains its configs on the same samples in the same order with the same
augmentation draws. `DrawRecordHook` records, for the first ``num_iters`` training iterations,
every sample's id and the draws its pipeline made (`sample_draws`: flip, the pixel map of
resize / crop / flip, the camera rotation and pose delta of a camera-pose augmentation); given
the record of an earlier run it raises as soon as its own record differs (`draw_differences`),
so a comparison that would not be fair stops early.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Optional

import numpy as np
from mmengine.hooks import Hook

__all__ = ['DRAW_KEYS', 'DrawRecordHook', 'draw_differences', 'sample_draws']

#: the metainfo keys recorded per sample: its id and what its pipeline drew
DRAW_KEYS = (
    'sample_idx',
    'flip',
    'pcd_horizontal_flip',
    'affine_aug',
    'img_warp',
    'cam_rotation',
    'cam_pose_delta',
    'trans_mat',
)
#: decimals kept of a drawn float (the record is compared for equality)
DECIMALS = 6


def _plain(value: Any) -> Any:
    """A metainfo value as JSON-ready Python (arrays and tensors as rounded nested lists)."""
    if hasattr(value, 'detach'):
        value = value.detach().cpu().numpy()
    if isinstance(value, (np.ndarray, np.generic, float)):
        arr = np.round(np.asarray(value, dtype=np.float64), DECIMALS)
        return arr.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (bool, int, str)) or value is None:
        return value
    return str(value)


def sample_draws(metainfo: Mapping[str, Any]) -> dict[str, Any]:
    """The `DRAW_KEYS` a sample's metainfo holds, as plain values (floats to `DECIMALS`)."""
    return {key: _plain(metainfo[key]) for key in DRAW_KEYS if key in metainfo}


def draw_differences(
    reference: Sequence[Sequence[Mapping[str, Any]]], record: Sequence[Sequence[Mapping[str, Any]]]
) -> list[str]:
    """Where two draw records differ (empty: they are equal on their common iterations).

    Args:
        reference, record: per iteration, the `sample_draws` of each sample of the batch.

    Returns:
        ``'iteration I, sample S: KEY <reference> != <record>'`` per difference, a line per
        batch whose size differs, and ``'N recorded iterations != M'`` when the records'
        lengths differ.
    """
    out = []
    for it, (ref_batch, batch) in enumerate(zip(reference, record)):
        if len(ref_batch) != len(batch):
            out.append(f'iteration {it}: {len(ref_batch)} samples != {len(batch)}')
            continue
        for s, (ref, got) in enumerate(zip(ref_batch, batch)):
            for key in sorted(set(ref) | set(got)):
                if ref.get(key) != got.get(key):
                    out.append(
                        f'iteration {it}, sample {s}: {key} {ref.get(key)!r} != {got.get(key)!r}'
                    )
    if len(reference) != len(record):
        out.append(f'{len(reference)} recorded iterations != {len(record)}')
    return out


class DrawRecordHook(Hook):
    """Records the samples and augmentation draws of the first training iterations.

    Args:
        num_iters: iterations recorded.
        reference: the ``record`` of an earlier run of the comparison; once ``num_iters``
            iterations are recorded (or training ends) they must be equal to it.
        name: the run's name, for the error.

    Attributes:
        record: per recorded iteration, the `sample_draws` of each sample of its batch.

    Raises:
        RuntimeError: (in the training loop) the record differs from ``reference``.
    """

    priority = 'VERY_HIGH'

    def __init__(
        self,
        num_iters: int = 8,
        reference: Optional[Sequence[Sequence[Mapping[str, Any]]]] = None,
        name: str = 'this run',
    ) -> None:
        if num_iters < 1:
            raise ValueError(f'num_iters must be >= 1, got {num_iters}')
        self.num_iters = int(num_iters)
        self.reference = None if reference is None else [list(b) for b in reference]
        self.name = name
        self.record: list[list[dict[str, Any]]] = []
        self._checked = False

    def before_train_iter(self, runner, batch_idx: int, data_batch: Any = None) -> None:
        """Record the batch's samples while fewer than ``num_iters`` iterations are recorded."""
        if len(self.record) >= self.num_iters or data_batch is None:
            return
        samples = data_batch.get('data_samples', []) if isinstance(data_batch, Mapping) else []
        self.record.append([sample_draws(s.metainfo) for s in samples])
        if len(self.record) == self.num_iters:
            self.check()

    def after_train(self, runner) -> None:
        """Check a record shorter than ``num_iters`` (a short run) too."""
        self.check()

    def check(self) -> None:
        """Compare the record with the reference (once); raise on a difference."""
        if self._checked or self.reference is None:
            return
        self._checked = True
        why = draw_differences(self.reference, self.record)
        if why:
            raise RuntimeError(
                f'{self.name} does not train on the samples and draws of the first run of the '
                f'comparison: {"; ".join(why[:3])}'
                + (f' (and {len(why) - 3} more)' if len(why) > 3 else '')
            )
