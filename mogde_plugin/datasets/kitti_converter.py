"""KITTI -> mmdet3d 1.4 (v2-format) info files, with a per-frame ground pose.

:func:`create_kitti_infos` writes ``{prefix}_infos_{split}.pkl`` for every split listed in
``ROOT/ImageSets/`` (``train``, ``val``, ``trainval``, ``test`` where present). Each info is
what mmdet3d's own ``tools/create_data.py kitti`` followed by ``update_infos_to_v2.py`` would
write (same keys and values; see ``docs/pose_labels.md`` for the few deliberate
differences), so ``KittiDataset`` (e.g. ``load_type='fov_image_based'`` with the stock mono3d
pipeline) and ``KittiMetric`` read them unchanged, plus one key of ours::

    ground_pose = dict(pitch=deg, roll=deg, height=m, plane=[a, b, c, d],
                       source='lidar' | 'objects' | 'nominal')

``plane`` is in the rectified camera frame with KITTI's sign (unit normal pointing up,
``b < 0``, ``d`` = camera height); ``pitch``/``roll``/``height`` follow docs/conventions.md
(via :func:`mogde_plugin.geometry.pose.plane_to_pose`). Sources, tried in this order:

- ``lidar``: RANSAC plane (:func:`fit_lidar_ground`) on the Velodyne points of the ground
  candidate region (:class:`LidarGroundConfig`), in the rectified camera frame;
- ``objects``: total-least-squares plane through the bottom centres of the frame's labelled
  objects (not ``DontCare``), when there are at least 3 and they span a plane;
- ``nominal``: pitch = roll = 0, height 1.65 m.

A fitted plane whose pose is absurd (:class:`PoseLimits`: ``|pitch|`` or ``|roll|`` above
10 degrees, height outside 1.0-2.5 m) is rejected with a logged warning and the next source is
tried.

LiDAR is optional: frames without ``velodyne/NNNNNN.bin`` get ``num_lidar_pts = -1`` and no
``lidar`` pose. Calibration, label (except for ``test``) and image files are required; a missing
or malformed one stops the conversion with an error naming the file and the line
(:mod:`mogde_plugin.datasets.kitti_io`).
"""

from __future__ import annotations

import copy
import functools
import logging
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import mmengine
import numpy as np

from ..geometry.plane import (
    DegeneratePlaneError,
    fit_plane_lstsq,
    fit_plane_ransac,
    normalize_plane,
)
from ..geometry.pose import plane_to_pose
from .kitti_io import (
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
    'NOMINAL_HEIGHT',
    'SPLITS',
    'LidarGroundConfig',
    'LidarGroundFit',
    'PoseLimits',
    'create_kitti_infos',
    'estimate_ground_pose',
    'fit_lidar_ground',
    'fit_objects_ground',
    'get_frame_info',
    'kitti_difficulty',
    'lidar_to_rect',
    'plane_to_ground_pose',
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
#: KITTI's nominal camera height above the ground, metres (KITTI setup page).
NOMINAL_HEIGHT = 1.65
#: Splits looked for in ``ROOT/ImageSets/``; ``test`` frames live under ``ROOT/testing``.
SPLITS: Tuple[str, ...] = ('train', 'val', 'trainval', 'test')


@dataclass(frozen=True)
class LidarGroundConfig:
    """Ground candidate region and RANSAC settings for the ``lidar`` ground pose.

    Candidates are Velodyne points, transformed to the rectified camera frame, that lie in front
    of the camera (``z_min < z <= z_max``), within ``|x| <= x_max`` of its axis and at least
    ``y_min`` below it (``y >= y_min``; the ground is about 1.65 m below, car roofs about 0.2 m,
    so this drops most of the bodies of cars, walls and trees while keeping the ground up to a
    slope of ``atan((1.65 - y_min) / z_max)``, about 0.9 degrees at 40 m). ``z_max = 40`` m keeps
    the fit to the ground near the car, where the plane model holds and LiDAR is dense; the
    RANSAC hypotheses are restricted to within ``max_angle_deg`` of the nominal normal.

    ``threshold = 0.1`` m tolerates road camber and kerbs better than 5 cm (on the 11 kitti_mini
    frames with planes files the median normal angle to them is 0.35-0.38 degrees with 0.1 m
    against 0.40-0.52 with 0.05 m, depending on the seed); see docs/pose_labels.md. Hypotheses
    are scored on at most ``max_score_points`` random candidates (3x faster on a full scan,
    same planes on those frames); the refit uses all of them.
    """

    z_min: float = 0.0
    z_max: float = 40.0
    x_max: float = 20.0
    y_min: float = 1.0
    threshold: float = 0.1
    iterations: int = 200
    seed: int = 0
    max_angle_deg: float = 15.0
    refit_rounds: int = 10
    max_score_points: int = 5000
    min_inliers: int = 100


@dataclass(frozen=True)
class PoseLimits:
    """A fitted ground pose outside these limits is rejected (next source is tried)."""

    max_pitch_deg: float = 10.0
    max_roll_deg: float = 10.0
    min_height: float = 1.0
    max_height: float = 2.5

    def violation(self, pose: Dict[str, Any]) -> Optional[str]:
        """Return why ``pose`` (degrees / metres) is absurd, or ``None`` when it is plausible."""
        problems = []
        if not abs(pose['pitch']) <= self.max_pitch_deg:
            problems.append(f'|pitch| = {abs(pose["pitch"]):.2f} > {self.max_pitch_deg} deg')
        if not abs(pose['roll']) <= self.max_roll_deg:
            problems.append(f'|roll| = {abs(pose["roll"]):.2f} > {self.max_roll_deg} deg')
        if not self.min_height <= pose['height'] <= self.max_height:
            problems.append(
                f'height {pose["height"]:.3f} m outside {self.min_height}-{self.max_height} m'
            )
        return '; '.join(problems) if problems else None


@dataclass
class LidarGroundFit:
    """Result of :func:`fit_lidar_ground`.

    Attributes:
        plane: ``(4,)`` KITTI-sign plane in the rectified camera frame.
        points_rect: ``(N, 3)`` all scan points in the rectified camera frame.
        candidates: ``(N,)`` bool, points of the candidate region.
        inliers: ``(N,)`` bool, candidates within ``threshold`` of ``plane`` (ground points).
    """

    plane: np.ndarray
    points_rect: np.ndarray
    candidates: np.ndarray
    inliers: np.ndarray


def _extend(mat: np.ndarray) -> np.ndarray:
    """``(3, 4)`` -> ``(4, 4)`` with last row ``(0, 0, 0, 1)``; ``(3, 3)`` -> block diagonal."""
    out = np.eye(4, dtype=np.float64)
    out[: mat.shape[0], : mat.shape[1]] = mat
    return out


def lidar_to_rect(points: np.ndarray, calib: Dict[str, np.ndarray]) -> np.ndarray:
    """Velodyne points to the rectified camera frame: ``X_rect = R0_rect @ Tr_velo_to_cam @ X``.

    Args:
        points: ``(N, 3+)`` Velodyne points (extra columns ignored).
        calib: from :func:`read_calib_file`.

    Returns:
        ``(N, 3)`` float64.
    """
    lidar2cam = _extend(calib['R0_rect']) @ _extend(calib['Tr_velo_to_cam'])
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    return xyz @ lidar2cam[:3, :3].T + lidar2cam[:3, 3]


def fit_lidar_ground(
    points: np.ndarray,
    calib: Dict[str, np.ndarray],
    config: LidarGroundConfig = LidarGroundConfig(),
) -> LidarGroundFit:
    """RANSAC ground plane of a Velodyne scan, in the rectified camera frame.

    Args:
        points: ``(N, 3+)`` Velodyne points (:func:`read_velodyne`).
        calib: from :func:`read_calib_file`.
        config: candidate region and RANSAC settings.

    Returns:
        LidarGroundFit (plane, the points in the rectified frame, candidate and inlier masks).

    Raises:
        DegeneratePlaneError: fewer than ``config.min_inliers`` candidates or inliers.
    """
    rect = lidar_to_rect(points, calib)
    x, y, z = rect[:, 0], rect[:, 1], rect[:, 2]
    cand = (z > config.z_min) & (z <= config.z_max) & (np.abs(x) <= config.x_max)
    cand &= y >= config.y_min
    if int(cand.sum()) < config.min_inliers:
        raise DegeneratePlaneError(
            f'only {int(cand.sum())} LiDAR points in the ground candidate region '
            f'(need {config.min_inliers})'
        )
    plane, mask = fit_plane_ransac(
        rect[cand],
        threshold=config.threshold,
        iterations=config.iterations,
        seed=config.seed,
        reference_normal=np.array([0.0, 1.0, 0.0]),
        max_angle_deg=config.max_angle_deg,
        refit_rounds=config.refit_rounds,
        max_score_points=config.max_score_points,
    )
    if int(mask.sum()) < config.min_inliers:
        raise DegeneratePlaneError(
            f'only {int(mask.sum())} LiDAR ground inliers (need {config.min_inliers})'
        )
    inliers = np.zeros(len(rect), dtype=bool)
    inliers[np.flatnonzero(cand)[mask]] = True
    return LidarGroundFit(plane=plane, points_rect=rect, candidates=cand, inliers=inliers)


def fit_objects_ground(
    objects: Sequence[Dict[str, Any]], min_objects: int = 3, min_spread: float = 0.5
) -> np.ndarray:
    """Total-least-squares plane through the bottom centres of labelled objects.

    Args:
        objects: from :func:`read_label_file`; ``DontCare`` entries are ignored.
        min_objects: fewest objects to fit.
        min_spread: the objects must spread at least this much (metres, RMS distance from
            their best-fit line on the ground, in ``(x, z)``) across their main direction;
            objects nearly in one line (e.g. a queue in one lane) leave the roll (or pitch)
            undetermined. Measured on all 7481 KITTI training label files: with a spread under
            0.5 m, 53 % of the fits had ``|roll| > 5`` degrees, against 0.5 % above 1 m.

    Returns:
        ``(4,)`` KITTI-sign plane.

    Raises:
        DegeneratePlaneError: too few objects, or too little spread.
    """
    bottoms = np.array(
        [o['location'] for o in objects if o['type'] != 'DontCare'], dtype=np.float64
    ).reshape(-1, 3)
    if len(bottoms) < min_objects:
        raise DegeneratePlaneError(
            f'{len(bottoms)} labelled object(s), need {min_objects} for a ground plane'
        )
    xz = bottoms[:, [0, 2]] - bottoms[:, [0, 2]].mean(0)
    spread = np.linalg.svd(xz, compute_uv=False)[1] / math.sqrt(len(bottoms))
    if spread < min_spread:
        raise DegeneratePlaneError(
            f'the {len(bottoms)} objects lie nearly on one line (spread {spread:.2f} m < '
            f'{min_spread} m)'
        )
    return fit_plane_lstsq(bottoms)


def plane_to_ground_pose(plane: Sequence[float], source: str) -> Dict[str, Any]:
    """The ``ground_pose`` dict of a plane.

    Args:
        plane: ``(4,)`` plane, either sign (stored in KITTI's: unit normal up, ``b < 0``).
        source: ``'lidar'``, ``'objects'`` or ``'nominal'``.

    Returns:
        dict(pitch=deg, roll=deg, height=m, plane=[a, b, c, d], source=source), plain floats.
    """
    stored = normalize_plane(np.asarray(plane, dtype=np.float64))  # d is now the height
    pitch, roll, height = plane_to_pose(stored)
    # ``+ 0.0`` turns the -0.0 of sign flips into 0.0.
    return dict(
        pitch=math.degrees(float(pitch)) + 0.0,
        roll=math.degrees(float(roll)) + 0.0,
        height=float(height),
        plane=[float(v) + 0.0 for v in stored],
        source=source,
    )


def estimate_ground_pose(
    objects: Optional[Sequence[Dict[str, Any]]],
    calib: Optional[Dict[str, np.ndarray]] = None,
    points: Optional[np.ndarray] = None,
    *,
    lidar_config: LidarGroundConfig = LidarGroundConfig(),
    limits: PoseLimits = PoseLimits(),
    nominal_height: float = NOMINAL_HEIGHT,
    frame: str = '',
) -> Dict[str, Any]:
    """Per-frame ground pose: ``lidar`` if possible, else ``objects``, else ``nominal``.

    Args:
        objects: labelled objects (:func:`read_label_file`), or ``None`` (no labels).
        calib: calibration (needed with ``points``).
        points: ``(N, 4)`` Velodyne scan or ``None``.
        lidar_config: see :class:`LidarGroundConfig`.
        limits: a fitted pose outside them is rejected with a warning.
        nominal_height: camera height of the ``nominal`` pose.
        frame: frame name for the warnings.

    Returns:
        The ``ground_pose`` dict (see the module docstring).
    """
    if points is not None:
        if calib is None:
            raise ValueError('estimate_ground_pose: points given without calib')
        try:
            pose = plane_to_ground_pose(
                fit_lidar_ground(points, calib, lidar_config).plane, 'lidar'
            )
        except DegeneratePlaneError as exc:
            logger.warning('frame %s: no lidar ground plane (%s); trying objects', frame, exc)
        else:
            reason = limits.violation(pose)
            if reason is None:
                return pose
            logger.warning(
                'frame %s: lidar ground plane rejected (%s); trying objects', frame, reason
            )
    if objects is not None:
        try:
            pose = plane_to_ground_pose(fit_objects_ground(objects), 'objects')
        except DegeneratePlaneError as exc:
            logger.debug('frame %s: no objects ground plane (%s); nominal pose', frame, exc)
        else:
            reason = limits.violation(pose)
            if reason is None:
                return pose
            logger.warning(
                'frame %s: objects ground plane rejected (%s); nominal pose', frame, reason
            )
    return plane_to_ground_pose([0.0, -1.0, 0.0, nominal_height], 'nominal')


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
            (or planes, with ``with_plane``) file, or a malformed velodyne scan.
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
    from mmdet3d.datasets.convert_utils import get_kitti_style_2d_boxes
    from mmdet3d.structures import points_cam2img

    root = Path(root)
    name = f'{int(frame_id):06d}'
    paths = _frame_paths(root, name, split)
    calib = read_calib_file(paths['calib'])
    height, width = read_image_size(paths['image'])
    objects = None if split == 'test' else read_label_file(paths['label'])
    points = read_velodyne(paths['velodyne']) if paths['velodyne'].is_file() else None

    calib4 = {k: _extend(calib[k]) for k in ('P0', 'P1', 'P2', 'P3')}
    calib4['R0_rect'] = _extend(calib['R0_rect'])
    calib4['Tr_velo_to_cam'] = _extend(calib['Tr_velo_to_cam'])
    calib4['Tr_imu_to_velo'] = _extend(calib['Tr_imu_to_velo'])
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
        cam_instances = get_kitti_style_2d_boxes(
            v1_info, occluded=[0, 1, 2, 3], annos=copy.deepcopy(annos)
        )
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
    elif workers > 1:
        results = mmengine.track_parallel_progress(func, tasks, workers)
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
                sources=['lidar', 'objects', 'nominal'],
                nominal_height=NOMINAL_HEIGHT,
                lidar_config=asdict(lidar_config),
                limits=asdict(limits),
            ),
        )
        path = out_dir / f'{prefix}_infos_{split}.pkl'
        mmengine.dump(dict(metainfo=metainfo, data_list=data_list), str(path))
        written[split] = path
        sources = {s: 0 for s in ('lidar', 'objects', 'nominal')}
        for info in data_list:
            sources[info['ground_pose']['source']] += 1
        logger.info('%s: %d frames, ground pose sources %s', path, len(data_list), sources)
    return written
