"""KITTI ground truth fed back as predictions, scored by ``MoGDEKittiMetric``'s evaluation.

Every label but DontCare becomes a detection with a distinct score, optionally with Gaussian
noise, and the AP (strict overlaps: IoU 0.7 Car, 0.5 Pedestrian / Cyclist) is read back keyed
like ``Car_3D_AP40_moderate``. With exact ground truth the figures must equal the official KITTI
devkit's on the same files (100.00 wherever a difficulty has at least 40 objects, fewer recall
points otherwise).

The labels come from a KITTI root (``training/label_2`` and an ``ImageSets`` split), from a
folder of label files, or from a ``.tar.gz`` of them (`load_labels`).
"""

from __future__ import annotations

import tarfile
from collections.abc import Sequence
from pathlib import Path
from typing import Optional

import numpy as np
from mmdet3d.evaluation.metrics import KittiMetric

from mogde_plugin.evaluation import MoGDEKittiMetric, parse_kitti_label_lines
from mogde_plugin.utils import data_paths

CLASSES = ('Car', 'Pedestrian', 'Cyclist')
DIFFICULTIES = ('easy', 'moderate', 'hard')
METRICS = ('2D', 'BEV', '3D')


def labels_as_predictions(
    gt_annos: Sequence[dict],
    seed: int = 0,
    noise_loc: float = 0.0,
    noise_dim: float = 0.0,
    noise_rot: float = 0.0,
    noise_bbox: float = 0.0,
) -> list[dict]:
    """Detections made from the labels: every object but DontCare, distinct scores in (0, 1).

    Args:
        gt_annos: ground-truth annotation dicts.
        seed: seed of the score permutation and the noise.
        noise_loc, noise_dim: standard deviations (m) added to location / dimensions.
        noise_rot: standard deviation (rad) added to rotation_y (alpha moves with it).
        noise_bbox: standard deviation (px) added to each 2D box coordinate.

    Returns:
        One detection dict per image.
    """
    rng = np.random.default_rng(seed)
    keep = [np.asarray(a['name']) != 'DontCare' for a in gt_annos]
    total = int(sum(k.sum() for k in keep))
    scores = (rng.permutation(total) + 1.0) / (total + 1.0)
    dets, start = [], 0
    for anno, k in zip(gt_annos, keep):
        det = {key: np.array(value)[k] for key, value in anno.items()}
        n = int(k.sum())
        det['location'] = det['location'] + rng.normal(0.0, noise_loc, (n, 3))
        det['dimensions'] = np.abs(det['dimensions'] + rng.normal(0.0, noise_dim, (n, 3)))
        d_rot = rng.normal(0.0, noise_rot, n)
        det['rotation_y'] = det['rotation_y'] + d_rot
        det['alpha'] = det['alpha'] + d_rot
        det['bbox'] = det['bbox'] + rng.normal(0.0, noise_bbox, (n, 4))
        det['score'] = scores[start : start + n]
        start += n
        dets.append(det)
    return dets


def evaluate(
    gt_annos: Sequence[dict], dt_annos: Sequence[dict], backend: str = 'mogde'
) -> dict[str, float]:
    """AP through ``MoGDEKittiMetric.kitti_evaluate``, keyed like ``Car_3D_AP40_moderate``.

    The strict overlaps (0.7 Car, 0.5 Pedestrian / Cyclist, as the devkit) are used.
    ``backend='mmdet3d'`` runs mmdet3d's own ``KittiMetric`` instead, for comparison (it
    needs CUDA, or ``NUMBA_ENABLE_CUDASIM=1`` set before Python starts).
    """
    if backend not in ('mogde', 'mmdet3d'):
        raise ValueError(f"backend must be 'mogde' or 'mmdet3d', got {backend!r}")
    metric_cls = MoGDEKittiMetric if backend == 'mogde' else KittiMetric
    metric = metric_cls(ann_file='', metric='bbox')  # ann_file is not read here
    ap = metric.kitti_evaluate(
        {'pred_instances_3d': list(dt_annos)},
        list(gt_annos),
        metric='bbox',
        classes=list(CLASSES),
        logger='silent',
    )
    out = {}
    for cls in CLASSES:
        for kind in METRICS:
            for points in ('AP40', 'AP11'):
                for diff in DIFFICULTIES:
                    key = f'pred_instances_3d/KITTI/{cls}_{kind}_{points}_{diff}_strict'
                    out[f'{cls}_{kind}_{points}_{diff}'] = ap[key]
    return out


def format_table(result: dict[str, float], points: str = 'AP40') -> str:
    """Markdown table of one kind of AP."""
    rows = [
        f'| class | metric | {" | ".join(DIFFICULTIES)} |',
        '|---|---|---|---|---|',
    ]
    for cls in CLASSES:
        for kind in METRICS:
            vals = ' | '.join(f'{result[f"{cls}_{kind}_{points}_{d}"]:.2f}' for d in DIFFICULTIES)
            rows.append(f'| {cls} | {kind} | {vals} |')
    return '\n'.join(rows)


# --------------------------------------------------------------------------- labels


def _label_files_in(folder: Path) -> Optional[Path]:
    for cand in (folder / 'training' / 'label_2', folder / 'label_2', folder):
        if cand.is_dir() and any(cand.glob('*.txt')):
            return cand
    return None


def _read(path: Path) -> dict:
    if not path.is_file():
        raise FileNotFoundError(f'missing label file {path}')
    return parse_kitti_label_lines(path.read_text().splitlines(), str(path))


def _load_archive(archive: Path, ids: Optional[list[str]]) -> tuple[list[str], list[dict]]:
    texts: dict[str, tuple[str, str]] = {}
    with tarfile.open(archive) as tar:
        for member in tar:
            if member.isfile() and member.name.endswith('.txt'):
                stem = Path(member.name).stem
                data = tar.extractfile(member).read().decode()
                texts[stem] = (f'{archive}:{member.name}', data)
    if ids is None:
        ids = sorted(texts)
    missing = [i for i in ids if i not in texts]
    if missing:
        raise FileNotFoundError(f'{archive} has no label file for frames {missing[:5]}...')
    return ids, [parse_kitti_label_lines(texts[i][1].splitlines(), texts[i][0]) for i in ids]


def load_labels(
    root: Optional[str], split: str, label_dir: Optional[str], ids_file: Optional[str]
) -> tuple[list[str], list[dict]]:
    """Frame ids and their ground-truth annotation dicts.

    Args:
        root: KITTI root with ``training/label_2`` and ``ImageSets/<split>.txt``; with
            neither ``root`` nor ``label_dir``, the resolver's (``data_paths.kitti_root()``).
        split: ImageSets split name (with ``root``).
        label_dir: alternative to ``root``: a folder of label files, a folder holding
            ``training/label_2`` or ``label_2``, or a ``.tar.gz`` of label files (or a folder
            holding exactly one); every file is used unless ``ids_file`` lists the frames.
        ids_file: optional file of frame ids, one per line.

    Returns:
        ``(ids, annos)``: annotation dicts of ``parse_kitti_label_lines``.

    Raises:
        ValueError: both ``root`` and ``label_dir``; a malformed label file (named).
        FileNotFoundError: a missing label file, split file or archive (named).
    """
    if root is not None and label_dir is not None:
        raise ValueError('give at most one of --root and --label-dir')
    if root is None and label_dir is None:
        try:
            root = str(data_paths.kitti_root())
        except FileNotFoundError as err:  # MOGDE_DATA is not a directory
            raise FileNotFoundError(f'--root not given: {err}') from None
    ids: Optional[list[str]] = None
    if ids_file is not None:
        ids = Path(ids_file).read_text().split()
    if root is not None:
        label_folder = Path(root) / 'training' / 'label_2'
        if not label_folder.is_dir():
            raise FileNotFoundError(f'{label_folder} does not exist')
        if ids is None:
            split_file = Path(root) / 'ImageSets' / f'{split}.txt'
            if not split_file.is_file():
                raise FileNotFoundError(f'{split_file} does not exist')
            ids = split_file.read_text().split()
        return ids, [_read(label_folder / f'{i}.txt') for i in ids]

    source = Path(label_dir)
    folder = _label_files_in(source) if source.is_dir() else None
    if folder is not None:
        if ids is None:
            ids = sorted(p.stem for p in folder.glob('*.txt'))
        return ids, [_read(folder / f'{i}.txt') for i in ids]
    archives = [source] if source.is_file() else sorted(source.glob('*.tar.gz'))
    if len(archives) != 1:
        raise FileNotFoundError(f'{source}: no label files and not exactly one .tar.gz archive')
    return _load_archive(archives[0], ids)
