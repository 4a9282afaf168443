"""KITTI -> mmdet3d 1.4 (v2-format) info files, with a per-frame ground pose.

:func:`create_kitti_infos` writes ``{prefix}_infos_{split}.pkl`` for every split listed in
``ROOT/ImageSets/`` (``train``, ``val``, ``trainval``, ``test`` where present). Each info is
what mmdet3d's own ``tools/create_data.py kitti`` followed by ``update_infos_to_v2.py`` would
write (same keys and values; see ``docs/pose_labels.md`` for the few deliberate
differences), so ``KittiDataset`` (e.g. ``load_type='fov_image_based'`` with the stock mono3d
pipeline) and ``KittiMetric`` read them unchanged, plus one key of ours, ``ground_pose``: the
dict of :func:`mogde_plugin.datasets.ground_pose_labels.estimate_ground_pose` (LiDAR plane,
else objects plane, else nominal pose).

Each ``cam_instances`` record (mmdet3d's mono3d view of an object: ``bbox`` there is the
projected 3D box clipped to the image) also carries three fields of its label line, which
mmdet3d keeps only in ``instances``: ``truncated``, ``occluded`` and ``annotated_bbox`` (the
label's own 2D box ``(x1, y1, x2, y2)``). ``KittiDataset`` turns them into per-instance
arrays of ``ann_info`` like every other field, so a pipeline can filter objects by KITTI's
visibility fields (e.g. GUPNet's object filter).

This module writes infos; the ground-pose labelling lives in
:mod:`mogde_plugin.datasets.ground_pose_labels`, which imports nothing from here.

LiDAR is optional: frames without ``velodyne/NNNNNN.bin`` get ``num_lidar_pts = -1`` and no
``lidar`` pose. Calibration, label (except for ``test``) and image files are required; a missing
or malformed one stops the conversion with an error naming the file and the line
(:mod:`mogde_plugin.datasets.kitti_io`), and so does an image whose size contradicts its
calibration or its labels (:func:`~mogde_plugin.datasets.kitti_io.check_image_size`). Every
frame is read before any info file is written, and each file is written under a temporary name
and moved onto its own at the end (:mod:`mogde_plugin.utils.atomic_output`): a failed
conversion leaves the output folder as it was.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import asdict
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import mmengine
import numpy as np

from ..utils.atomic_output import atomic_output
from .ground_pose_labels import (
    NOMINAL_HEIGHT,
    SOURCES,
    LidarGroundConfig,
    PoseLimits,
    estimate_ground_pose,
)
from .kitti_io import (
    check_image_size,
    pad_to_4x4,
    read_calib_file,
    read_image_size,
    read_imageset_file,
    read_label_file,
    read_plane_file,
    read_velodyne,
)

PathLike = Union[str, Path]

__all__ = [
    'KITTI_CLASSES',
    'SPLITS',
    'create_kitti_infos',
    'get_frame_info',
    'kitti_difficulty',
]

logger = logging.getLogger(__name__)

#: Class list of mmdet3d's KITTI infos (``bbox_label`` indexes it; others get -1).
KITTI_CLASSES: Tuple[str, ...] = (
    'Pedestrian',
    'Cyclist',
    'Car',
    'Van',
    'Truck',
    'Person_sitting',
    'Tram',
    'Misc',
)
#: Splits looked for in ``ROOT/ImageSets/``; ``test`` frames live under ``ROOT/testing``.
SPLITS: Tuple[str, ...] = ('train', 'val', 'trainval', 'test')


def kitti_difficulty(box_height: float, occluded: int, truncated: float) -> int:
    """KITTI difficulty of a labelled object (devkit thresholds, as mmdet3d's converter).

    Easy: 2D box taller than 40 px, fully visible, truncation <= 0.15; moderate: > 25 px,
    occlusion <= 1, truncation <= 0.3; hard: > 25 px, occlusion <= 2, truncation <= 0.5.

    Args:
        box_height: 2D box height ``y2 - y1``, pixels.
        occluded: KITTI occlusion state.
        truncated: KITTI truncation.

    Returns:
        0 (easy), 1 (moderate), 2 (hard) or -1 (none of them).
    """
    for level, (min_h, max_occ, max_trunc) in enumerate(
        ((40, 0, 0.15), (25, 1, 0.3), (25, 2, 0.5))
    ):
        if box_height > min_h and occluded <= max_occ and truncated <= max_trunc:
            return level
    return -1


def _frame_paths(root: Path, frame_id: str, split: str) -> Dict[str, Path]:
    base = root / ('testing' if split == 'test' else 'training')
    return dict(
        image=base / 'image_2' / f'{frame_id}.png',
        calib=base / 'calib' / f'{frame_id}.txt',
        label=base / 'label_2' / f'{frame_id}.txt',
        velodyne=base / 'velodyne' / f'{frame_id}.bin',
        plane=base / 'planes' / f'{frame_id}.txt',
    )


def _annos_from_objects(objects: Sequence[Dict[str, Any]]) -> Dict[str, np.ndarray]:
    """mmdet3d's v1 ``annos`` dict (arrays, dimensions in l, h, w order)."""
    n = len(objects)
    annos: Dict[str, np.ndarray] = dict(
        name=np.array([o['type'] for o in objects]),
        truncated=np.array([o['truncated'] for o in objects], dtype=np.float64),
        occluded=np.array([o['occluded'] for o in objects], dtype=np.int64),
        alpha=np.array([o['alpha'] for o in objects], dtype=np.float64),
        bbox=np.array([o['bbox'] for o in objects], dtype=np.float64).reshape(n, 4),
        dimensions=np.array([o['dimensions'] for o in objects], dtype=np.float64).reshape(n, 3)[
            :, [2, 0, 1]
        ],
        location=np.array([o['location'] for o in objects], dtype=np.float64).reshape(n, 3),
        rotation_y=np.array([o['rotation_y'] for o in objects], dtype=np.float64),
        score=np.array([o.get('score', 0.0) for o in objects], dtype=np.float64),
    )
    care = annos['name'] != 'DontCare'
    index = np.full(n, -1, dtype=np.int32)
    index[care] = np.arange(int(care.sum()), dtype=np.int32)
    annos['index'] = index
    annos['group_ids'] = np.arange(n, dtype=np.int32)
    heights = annos['bbox'][:, 3] - annos['bbox'][:, 1]
    annos['difficulty'] = np.array(
        [
            kitti_difficulty(h, o, t)
            for h, o, t in zip(heights, annos['occluded'], annos['truncated'])
        ],
        dtype=np.int32,
    )
    return annos


def _cam_instances(v1_info: Dict[str, Any], annos: Dict[str, np.ndarray]) -> List[Dict[str, Any]]:
    """mmdet3d's mono3d records of a frame (``get_kitti_style_2d_boxes``), each with the
    ``truncated``, ``occluded`` and ``annotated_bbox`` of its label line.

    mmdet3d's function skips objects (DontCare, other classes, boxes outside the image or
    behind the camera) and its records do not say which label line they came from, so it is
    called once per object: every record it returns belongs to that object.
    """
    from mmdet3d.datasets.convert_utils import get_kitti_style_2d_boxes

    records: List[Dict[str, Any]] = []
    for i in range(len(annos['name'])):
        one = {key: value[i : i + 1].copy() for key, value in annos.items()}
        for record in get_kitti_style_2d_boxes(v1_info, occluded=[0, 1, 2, 3], annos=one):
            record.update(
                truncated=float(annos['truncated'][i]),
                occluded=int(annos['occluded'][i]),
                annotated_bbox=[float(v) for v in annos['bbox'][i]],
            )
            records.append(record)
    return records


def _num_points_in_boxes(
    points: Optional[np.ndarray],
    annos: Dict[str, np.ndarray],
    calib4: Dict[str, np.ndarray],
    image_shape: np.ndarray,
) -> np.ndarray:
    """LiDAR points (inside the image) in each labelled box; -1 for DontCare or without LiDAR."""
    from mmdet3d.structures.ops import box_np_ops

    counts = np.full(len(annos['name']), -1, dtype=np.int32)
    care = annos['name'] != 'DontCare'
    if points is None or not care.any():
        return counts
    rect, trv2c = calib4['R0_rect'], calib4['Tr_velo_to_cam']
    inside = box_np_ops.remove_outside_points(points, rect, trv2c, calib4['P2'], image_shape)
    boxes_cam = np.concatenate(
        [annos['location'][care], annos['dimensions'][care], annos['rotation_y'][care, None]],
        axis=1,
    )
    boxes_lidar = box_np_ops.box_camera_to_lidar(boxes_cam, rect, trv2c)
    counts[care] = box_np_ops.points_in_rbbox(inside[:, :3], boxes_lidar).sum(0)
    return counts


def get_frame_info(
    root: PathLike,
    frame_id: str,
    split: str = 'train',
    *,
    with_plane: bool = False,
    lidar_config: LidarGroundConfig = LidarGroundConfig(),
    limits: PoseLimits = PoseLimits(),
) -> Dict[str, Any]:
    """The v2 info dict of one frame (mmdet3d 1.4 layout + ``ground_pose``).

    Args:
        root: KITTI root (``training/`` and ``testing/`` below it).
        frame_id: e.g. ``'000123'``.
        split: ``'test'`` reads ``testing/`` without labels; anything else ``training/``.
        with_plane: also store ``planes/NNNNNN.txt`` as ``plane`` (mmdet3d's ``--with-plane``);
            the file is then required.
        lidar_config: ground candidate region and RANSAC settings.
        limits: plausibility limits of a fitted ground pose.

    Returns:
        dict with ``sample_idx``, ``images`` (``CAM0``..``CAM3``, ``R0_rect``),
        ``lidar_points``, ``instances``, ``cam_instances``, ``ground_pose`` (and ``plane``).

    Raises:
        KittiMissingFileError / KittiFormatError: a missing or malformed calib, label, image
            (or planes, with ``with_plane``) file, a malformed velodyne scan, or an image whose
            size contradicts the calibration or the labels.
    """
    return _frame_info(root, frame_id, split, with_plane, lidar_config, limits)[0]


def _frame_info(
    root: PathLike,
    frame_id: str,
    split: str,
    with_plane: bool,
    lidar_config: LidarGroundConfig,
    limits: PoseLimits,
) -> Tuple[Dict[str, Any], List[str]]:
    """:func:`get_frame_info` plus the object types outside :data:`KITTI_CLASSES`."""
    from mmdet3d.structures import points_cam2img

    root = Path(root)
    name = f'{int(frame_id):06d}'
    paths = _frame_paths(root, name, split)
    calib = read_calib_file(paths['calib'])
    height, width = read_image_size(paths['image'])
    objects = None if split == 'test' else read_label_file(paths['label'])
    check_image_size(
        paths['image'],
        height,
        width,
        calib['P2'],
        objects or (),
        label=paths['label'],
        calib=paths['calib'],
    )
    points = read_velodyne(paths['velodyne']) if paths['velodyne'].is_file() else None

    calib4 = {k: pad_to_4x4(calib[k]) for k in ('P0', 'P1', 'P2', 'P3')}
    calib4['R0_rect'] = pad_to_4x4(calib['R0_rect'])
    calib4['Tr_velo_to_cam'] = pad_to_4x4(calib['Tr_velo_to_cam'])
    calib4['Tr_imu_to_velo'] = pad_to_4x4(calib['Tr_imu_to_velo'])
    image_shape = np.array([height, width], dtype=np.int32)

    # Matrices exactly as mmdet3d's update_infos_to_v2 stores them (lidar2cam in float32).
    rect32 = calib4['R0_rect'].astype(np.float32)
    trv2c32 = calib4['Tr_velo_to_cam'].astype(np.float32)
    lidar2cam = rect32 @ trv2c32
    images: Dict[str, Any] = {}
    for cam in range(4):
        proj = calib4[f'P{cam}']
        images[f'CAM{cam}'] = dict(cam2img=proj.tolist(), lidar2img=(proj @ lidar2cam).tolist())
    images['CAM2'].update(
        img_path=f'{name}.png', height=int(height), width=int(width), lidar2cam=lidar2cam.tolist()
    )
    images['R0_rect'] = rect32.tolist()
    info: Dict[str, Any] = dict(
        sample_idx=int(frame_id),
        images=images,
        lidar_points=dict(
            num_pts_feats=4,
            lidar_path=f'{name}.bin',
            Tr_velo_to_cam=trv2c32.tolist(),
            Tr_imu_to_velo=calib4['Tr_imu_to_velo'].astype(np.float32).tolist(),
        ),
    )

    instances: List[Dict[str, Any]] = []
    cam_instances: List[Dict[str, Any]] = []
    ignored: List[str] = []
    if objects is not None:
        annos = _annos_from_objects(objects)
        annos['num_points_in_gt'] = _num_points_in_boxes(points, annos, calib4, image_shape)
        cam2img = calib4['P2']
        half = np.array([0.0, -0.5, 0.0])  # bottom centre -> gravity centre (dims l, h, w)
        for i, obj_type in enumerate(annos['name']):
            if obj_type in KITTI_CLASSES:
                label = KITTI_CLASSES.index(obj_type)
            else:
                label = -1
                ignored.append(str(obj_type))
            loc, dims = annos['location'][i], annos['dimensions'][i]
            centre = points_cam2img((loc + dims * half).reshape(1, 3), cam2img, with_depth=True)
            centre = centre.squeeze().tolist()
            instances.append(
                dict(
                    bbox=annos['bbox'][i].tolist(),
                    bbox_label=label,
                    bbox_3d=np.concatenate([loc, dims, annos['rotation_y'][i : i + 1]]).tolist(),
                    bbox_label_3d=label,
                    depth=centre[2],
                    center_2d=centre[:2],
                    num_lidar_pts=int(annos['num_points_in_gt'][i]),
                    difficulty=int(annos['difficulty'][i]),
                    truncated=float(annos['truncated'][i]),
                    occluded=int(annos['occluded'][i]),
                    alpha=float(annos['alpha'][i]),
                    score=float(annos['score'][i]),
                    index=int(annos['index'][i]),
                    group_id=int(annos['group_ids'][i]),
                )
            )
        v1_info = dict(image=dict(image_idx=int(frame_id), image_shape=image_shape), calib=calib4)
        cam_instances = _cam_instances(v1_info, annos)
    info['instances'] = instances
    info['cam_instances'] = dict(CAM2=cam_instances)
    if with_plane:
        info['plane'] = read_plane_file(paths['plane'])
    info['ground_pose'] = estimate_ground_pose(
        objects, calib, points, lidar_config=lidar_config, limits=limits, frame=name
    )
    return info, ignored


def _convert_task(
    task: Tuple[str, str],
    root: str,
    with_plane: bool,
    lidar_config: LidarGroundConfig,
    limits: PoseLimits,
) -> Tuple[Dict[str, Any], List[str]]:
    frame_id, split = task
    return _frame_info(root, frame_id, split, with_plane, lidar_config, limits)


def create_kitti_infos(
    root: PathLike,
    out_dir: PathLike,
    prefix: str = 'kitti',
    workers: int = 1,
    *,
    splits: Optional[Sequence[str]] = None,
    with_plane: bool = False,
    lidar_config: LidarGroundConfig = LidarGroundConfig(),
    limits: PoseLimits = PoseLimits(),
    progress: bool = True,
) -> Dict[str, Path]:
    """Write ``{out_dir}/{prefix}_infos_{split}.pkl`` for every split in ``root/ImageSets``.

    Each frame is converted once, even when it is in several splits. The metainfo holds
    mmdet3d's ``categories`` (every class outside :data:`KITTI_CLASSES` found in the split,
    e.g. ``DontCare``, maps to -1), ``dataset='kitti'``, ``info_version='1.1'`` and a
    ``ground_pose`` entry recording the settings used.

    Args:
        root: KITTI root with ``ImageSets/``, ``training/`` (and ``testing/``).
        out_dir: output folder (created).
        prefix: file name prefix.
        workers: processes (1: serial).
        splits: which of :data:`SPLITS` to write (default: those with an ImageSets file, and
            ``trainval`` as ``train`` + ``val`` when it has none, as mmdet3d does).
        with_plane: store the planes files as ``plane`` (mmdet3d's ``--with-plane``).
        lidar_config: ground candidate region and RANSAC settings.
        limits: plausibility limits of fitted ground poses.
        progress: show a progress bar.

    Returns:
        dict split -> written path.

    Raises:
        FileNotFoundError: no ImageSets file for a requested split (or none at all).
        KittiMissingFileError / KittiFormatError: see :func:`get_frame_info`.
    """
    root = Path(root)
    out_dir = Path(out_dir)
    imagesets = root / 'ImageSets'
    if splits is None:
        splits = [s for s in SPLITS if (imagesets / f'{s}.txt').is_file()]
        if 'trainval' not in splits and 'train' in splits and 'val' in splits:
            splits.insert(2, 'trainval')
        if not splits:
            raise FileNotFoundError(
                f'{imagesets}: none of {", ".join(s + ".txt" for s in SPLITS)} found'
            )
    split_ids: Dict[str, List[str]] = {}
    for split in splits:
        if split not in SPLITS:
            raise ValueError(f'unknown split {split!r}; expected one of {SPLITS}')
        path = imagesets / f'{split}.txt'
        if (
            split == 'trainval'
            and not path.is_file()
            and 'train' in split_ids
            and 'val' in split_ids
        ):
            # mmdet3d's converter always writes trainval as train + val.
            split_ids[split] = split_ids['train'] + split_ids['val']
        else:
            split_ids[split] = read_imageset_file(path)

    tasks: List[Tuple[str, str]] = []
    seen = set()
    for split, ids in split_ids.items():
        kind = 'test' if split == 'test' else 'train'
        for frame_id in ids:
            if (frame_id, kind) not in seen:
                seen.add((frame_id, kind))
                tasks.append((frame_id, kind))

    func = functools.partial(
        _convert_task,
        root=str(root),
        with_plane=with_plane,
        lidar_config=lidar_config,
        limits=limits,
    )
    if not tasks:
        results: List[Tuple[Dict[str, Any], List[str]]] = []
    elif workers > 1 and progress:
        results = mmengine.track_parallel_progress(func, tasks, workers)
    elif workers > 1:
        import multiprocessing

        with multiprocessing.Pool(workers) as pool:
            results = pool.map(func, tasks, chunksize=max(1, len(tasks) // (4 * workers)))
    elif progress:
        results = mmengine.track_progress(func, tasks)
    else:
        results = [func(t) for t in tasks]
    by_task = dict(zip(tasks, results))

    out_dir.mkdir(parents=True, exist_ok=True)
    written: Dict[str, Path] = {}
    for split, ids in split_ids.items():
        kind = 'test' if split == 'test' else 'train'
        frames = [by_task[(i, kind)] for i in ids]
        data_list = [info for info, _ in frames]
        categories = {name: i for i, name in enumerate(KITTI_CLASSES)}
        for name in sorted({n for _, names in frames for n in names}):
            categories[name] = -1
        metainfo = dict(
            categories=categories,
            dataset='kitti',
            info_version='1.1',
            ground_pose=dict(
                sources=list(SOURCES),
                nominal_height=NOMINAL_HEIGHT,
                lidar_config=asdict(lidar_config),
                limits=asdict(limits),
            ),
        )
        path = out_dir / f'{prefix}_infos_{split}.pkl'
        with atomic_output(path) as tmp:
            mmengine.dump(dict(metainfo=metainfo, data_list=data_list), str(tmp))
        written[split] = path
        sources = {s: 0 for s in SOURCES}
        for info in data_list:
            sources[info['ground_pose']['source']] += 1
        logger.info('%s: %d frames, ground pose sources %s', path, len(data_list), sources)
    return written
