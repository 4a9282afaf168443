"""Score KITTI ground truth fed back as predictions through MoGDEKittiMetric's evaluation.

Every label but DontCare becomes a detection (each with a distinct score), optionally with
Gaussian noise; the AP40 figures (IoU 0.7 Car, 0.5 Pedestrian / Cyclist) are printed. With
exact ground truth they must equal the official KITTI devkit's on the same files (100.00
wherever a difficulty has at least 40 objects, fewer recall points otherwise).

Usage::

    python tools/check_eval.py --root ../shared/kitti_mini [--split trainval] [--json]
    python tools/check_eval.py --label-dir ../shared/kitti_labels [--first 3769] \
        [--noise-loc 0.1 --noise-dim 0.05 --noise-rot 0.05 --noise-bbox 2] [--json]

``--label-dir`` takes a folder of label files, a folder holding ``training/label_2`` or
``label_2``, or a ``.tar.gz`` of label files (or a folder holding exactly one). Timing goes
to stderr, so ``--json`` prints exactly one JSON object on stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
import tarfile
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from mmdet3d.evaluation.metrics import KittiMetric

from mogde_plugin.evaluation import MoGDEKittiMetric, parse_kitti_label_lines

CLASSES = ('Car', 'Pedestrian', 'Cyclist')
DIFFICULTIES = ('easy', 'moderate', 'hard')
METRICS = ('2D', 'BEV', '3D')


def _label_files_in(folder: Path) -> Optional[Path]:
    for cand in (folder / 'training' / 'label_2', folder / 'label_2', folder):
        if cand.is_dir() and any(cand.glob('*.txt')):
            return cand
    return None


def load_labels(
    root: Optional[str], split: str, label_dir: Optional[str], ids_file: Optional[str]
) -> Tuple[List[str], List[dict]]:
    """Frame ids and their ground-truth annotation dicts.

    Args:
        root: KITTI root with ``training/label_2`` and ``ImageSets/<split>.txt``.
        split: ImageSets split name (with ``root``).
        label_dir: alternative to ``root``: label files only (see module docstring); every
            file is used unless ``ids_file`` lists the frames.
        ids_file: optional file of frame ids, one per line.

    Returns:
        ``(ids, annos)``.
    """
    if (root is None) == (label_dir is None):
        raise SystemExit('give exactly one of --root and --label-dir')
    ids: Optional[List[str]] = None
    if ids_file is not None:
        ids = Path(ids_file).read_text().split()
    if root is not None:
        label_folder = Path(root) / 'training' / 'label_2'
        if not label_folder.is_dir():
            raise SystemExit(f'{label_folder} does not exist')
        if ids is None:
            split_file = Path(root) / 'ImageSets' / f'{split}.txt'
            if not split_file.is_file():
                raise SystemExit(f'{split_file} does not exist')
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
        raise SystemExit(f'{source}: no label files and not exactly one .tar.gz archive')
    return _load_archive(archives[0], ids)


def _read(path: Path) -> dict:
    if not path.is_file():
        raise SystemExit(f'missing label file {path}')
    return parse_kitti_label_lines(path.read_text().splitlines(), str(path))


def _load_archive(archive: Path, ids: Optional[List[str]]) -> Tuple[List[str], List[dict]]:
    texts: Dict[str, Tuple[str, str]] = {}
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
        raise SystemExit(f'{archive} has no label file for frames {missing[:5]}...')
    return ids, [parse_kitti_label_lines(texts[i][1].splitlines(), texts[i][0]) for i in ids]


def labels_as_predictions(
    gt_annos: Sequence[dict],
    seed: int = 0,
    noise_loc: float = 0.0,
    noise_dim: float = 0.0,
    noise_rot: float = 0.0,
    noise_bbox: float = 0.0,
) -> List[dict]:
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
) -> Dict[str, float]:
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


def format_table(result: Dict[str, float], points: str = 'AP40') -> str:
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


def main(argv: Optional[Sequence[str]] = None) -> Dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--root', help='KITTI root (training/label_2, ImageSets)')
    parser.add_argument('--split', default='trainval', help='ImageSets split (with --root)')
    parser.add_argument('--label-dir', help='label files only (folder or .tar.gz)')
    parser.add_argument('--ids', help='file of frame ids to use')
    parser.add_argument('--first', type=int, help='keep only the first N frames')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--noise-loc', type=float, default=0.0, help='std of location noise, m')
    parser.add_argument('--noise-dim', type=float, default=0.0, help='std of size noise, m')
    parser.add_argument('--noise-rot', type=float, default=0.0, help='std of ry noise, rad')
    parser.add_argument('--noise-bbox', type=float, default=0.0, help='std of 2D box noise, px')
    parser.add_argument(
        '--backend',
        choices=('mogde', 'mmdet3d'),
        default='mogde',
        help="'mmdet3d': mmdet3d's own KittiMetric, for comparison (needs CUDA or "
        'NUMBA_ENABLE_CUDASIM=1)',
    )
    parser.add_argument(
        '--repeat', type=int, default=1, help='evaluate N times (the first includes numba JIT)'
    )
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    ids, gt_annos = load_labels(args.root, args.split, args.label_dir, args.ids)
    if args.first is not None:
        ids, gt_annos = ids[: args.first], gt_annos[: args.first]
    dt_annos = labels_as_predictions(
        gt_annos, args.seed, args.noise_loc, args.noise_dim, args.noise_rot, args.noise_bbox
    )
    t1 = time.perf_counter()
    print(f'{len(ids)} images: labels read in {t1 - t0:.2f} s', file=sys.stderr)
    for run in range(max(args.repeat, 1)):
        t1 = time.perf_counter()
        result = evaluate(gt_annos, dt_annos, args.backend)
        t2 = time.perf_counter()
        print(
            f'evaluation {run + 1}: {t2 - t1:.2f} s ({1000 * (t2 - t1) / len(ids):.1f} ms/image)',
            file=sys.stderr,
        )
    print(f'total {t2 - t0:.2f} s ({1000 * (t2 - t0) / len(ids):.1f} ms/image)', file=sys.stderr)
    if args.json:
        print(json.dumps(result, sort_keys=True))
    else:
        print(f'AP40, {len(ids)} images, ground truth as predictions')
        print(format_table(result, 'AP40'))
    return result


if __name__ == '__main__':
    main()
