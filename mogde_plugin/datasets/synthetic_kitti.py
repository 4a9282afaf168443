"""KITTI-layout synthetic data sets: real object layouts rendered under a known camera pose.

A world we control, to test on CPU whether ground depth helps (docs/synthetic.md). Each frame
takes the objects of one real KITTI label file (all 7481 training files, DontCare dropped) and a
real P2, puts every object's bottom centre on a flat ground plane ``camera height`` below the
camera, and renders the scene from a camera with its own pitch, roll and height
(:mod:`~mogde_plugin.datasets.synthetic_scene`: settings, pose and geometry;
:mod:`~mogde_plugin.datasets.synthetic_render`: the image and its labels).

Each frame also gets the planes file of its ground (KITTI format) and a synthetic ground scan
(``velodyne/``: points on the visible ground in front of the camera, through the source
calibration's ``Tr_velo_to_cam`` and ``R0_rect``), so that
:func:`~mogde_plugin.datasets.kitti_converter.create_kitti_infos` reads the output unchanged and
fits the frame's exact ground pose (source ``lidar``).

Determinism: frame ``i`` (its id) draws everything (source layout, textures, colours, the
standard-normal / uniform variates of its pitch and roll, its height) from
``numpy.random.default_rng([seed, i])`` and the seed's permutation of the label files; its
angles are ``pose_sigma * variate``. The same ``seed`` and ids at another ``pose_sigma``
therefore render the same scenes under a scaled pose perturbation.

Pure numpy + OpenCV (no mmdet3d import).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence

import cv2
import numpy as np

from ..geometry.pose import pose_to_plane
from .kitti_io import (
    KittiMissingFileError,
    check_image_size,
    read_calib_file,
    read_image_size,
    read_label_collection,
)
from .synthetic_render import render_frame
from .synthetic_scene import (
    KITTI_IMAGE_SIZE,
    SyntheticKittiConfig,
    draw_pose_variates,
    frame_pose,
    pose_rotation,
    scaled_projection,
)

__all__ = ['META_FILE', 'kitti_label_line', 'write_synthetic_kitti']

#: the file holding the generator's arguments and every frame's pose, in the output root
META_FILE = 'synthetic_meta.json'


def kitti_label_line(label: Mapping[str, Any]) -> str:
    """One KITTI label line (15 fields, 2 decimals as the official files)."""
    h, w, length = label['dimensions']
    x, y, z = label['location']
    x1, y1, x2, y2 = label['bbox']
    return (
        f'{label["type"]} {label["truncated"]:.2f} {label["occluded"]:d} {label["alpha"]:.2f} '
        f'{x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f} {h:.2f} {w:.2f} {length:.2f} '
        f'{x:.2f} {y:.2f} {z:.2f} {label["rotation_y"]:.2f}'
    )


# --------------------------------------------------------------------------- writing


def _matrix_line(name: str, mat: np.ndarray) -> str:
    return f'{name}: ' + ' '.join(f'{v:.12e}' for v in np.asarray(mat).reshape(-1))


def _ground_scan(
    rng: np.random.Generator, A: np.ndarray, height: float, calib: Mapping[str, np.ndarray], n: int
) -> np.ndarray:
    """``(n, 4)`` float32 Velodyne points on the ground ahead (x in +-20 m, z in 3-40 m of the
    ground-aligned frame), in the source calibration's Velodyne frame, reflectance 0.5."""
    ground = np.stack(
        [rng.uniform(-20.0, 20.0, n), np.full(n, height), rng.uniform(3.0, 40.0, n)], axis=1
    )
    rect = ground @ A.T
    R0 = np.eye(4)
    R0[:3, :3] = calib['R0_rect']
    tr = np.eye(4)
    tr[:3, :4] = calib['Tr_velo_to_cam']
    rect_from_velo = R0 @ tr
    velo = np.c_[rect, np.ones(n)] @ np.linalg.inv(rect_from_velo).T
    return np.c_[velo[:, :3], np.full(n, 0.5)].astype(np.float32)


_CTX: Dict[str, Any] = {}


def _set_context(ctx: Dict[str, Any]) -> None:
    _CTX.clear()
    _CTX.update(ctx)


def _render_task(frame_id: int) -> Dict[str, Any]:
    return _write_frame(frame_id, **_CTX)


def _write_frame(
    frame_id: int,
    out: str,
    seed: int,
    source_ids: Sequence[str],
    labels: Mapping[str, List[Dict[str, Any]]],
    calib: Mapping[str, np.ndarray],
    P_all: Mapping[str, np.ndarray],
    config: SyntheticKittiConfig,
) -> Dict[str, Any]:
    rng = np.random.default_rng([seed, frame_id])
    variates = draw_pose_variates(rng)
    pitch, roll, height = frame_pose(variates, config)
    source = source_ids[frame_id % len(source_ids)]
    image, objs, _ = render_frame(labels[source], P_all['P2'], pitch, roll, height, rng, config)
    name = f'{frame_id:06d}'
    base = Path(out) / 'training'
    cv2.imwrite(str(base / 'image_2' / f'{name}.png'), image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    (base / 'label_2' / f'{name}.txt').write_text(''.join(kitti_label_line(o) + '\n' for o in objs))
    lines = [_matrix_line(k, P_all[k]) for k in ('P0', 'P1', 'P2', 'P3')]
    lines += [_matrix_line(k, calib[k]) for k in ('R0_rect', 'Tr_velo_to_cam', 'Tr_imu_to_velo')]
    (base / 'calib' / f'{name}.txt').write_text('\n'.join(lines) + '\n')
    A = pose_rotation(pitch, roll)
    plane = pose_to_plane(
        np.array(math.radians(pitch)), np.array(math.radians(roll)), np.array(height)
    )
    (base / 'planes' / f'{name}.txt').write_text(
        '# Matrix\nWIDTH 4\nHEIGHT 1\n' + ' '.join(f'{v:.6e}' for v in plane) + '\n'
    )
    _ground_scan(rng, A, height, calib, config.lidar_points).tofile(
        base / 'velodyne' / f'{name}.bin'
    )
    return dict(
        id=name,
        source=source,
        pitch=pitch,
        roll=roll,
        height=height,
        num_objects=len(objs),
        num_source_objects=sum(o['type'] != 'DontCare' for o in labels[source]),
    )


def write_synthetic_kitti(
    out: str | os.PathLike,
    num: int,
    seed: int = 0,
    *,
    first: int = 0,
    val_fraction: float = 0.2,
    pose_sigma: float = 1.0,
    pose_dist: str = 'normal',
    size: Sequence[int] = (1242, 375),
    label_dir: Optional[str | os.PathLike] = None,
    calib_file: Optional[str | os.PathLike] = None,
    workers: int = 1,
    progress: bool = True,
    config: Optional[SyntheticKittiConfig] = None,
) -> Dict[str, Any]:
    """Render a KITTI-format synthetic data set (see the module docstring).

    Writes ``out/training/{image_2,label_2,calib,planes,velodyne}/NNNNNN.*`` for the frame ids
    ``first .. first + num - 1``, ``out/ImageSets/{train,val,trainval}.txt`` (the last
    ``round(num * val_fraction)`` frames are ``val``; an empty list is not written) and
    ``out/synthetic_meta.json`` (the arguments, the source files and each frame's pose).

    Args:
        out: output KITTI root (created; existing frame files are overwritten).
        num: number of frames.
        seed: seed of the layout permutation and of every frame's generator.
        first: id of the first frame (frames of another range use other layouts).
        val_fraction: share of the frames listed in ``val.txt``.
        pose_sigma / pose_dist / size: see :class:`SyntheticKittiConfig`.
        label_dir: the KITTI label files (folder or archive,
            :func:`~mogde_plugin.datasets.kitti_io.read_label_collection`); default: the
            resolver's ``kitti_labels`` (all 7481), else the labels of its KITTI root.
        calib_file: the calibration whose P2 (rescaled to ``size``), R0_rect and Velodyne
            transform every frame uses; default: frame 000008 of the resolver's KITTI root.
        workers: processes (1: serial).
        progress: show a progress bar.
        config: every setting at once (overrides ``pose_sigma``, ``pose_dist``, ``size``).

    Returns:
        The meta dict written to ``out/synthetic_meta.json``.

    Raises:
        ValueError: ``num < 1``, ``first < 0``, a bad ``val_fraction`` or setting.
        KittiMissingFileError / KittiFormatError: missing or malformed labels or calibration,
            or an image beside the calibration (``../image_2/<stem>.png``, whose size the P2 is
            rescaled from) that is not readable or whose size contradicts the calibration
            (:func:`~mogde_plugin.datasets.kitti_io.check_image_size`). All of them are raised
            before anything is written; ``out/synthetic_meta.json`` is written last, so a
            folder without it is an unfinished one.
    """
    from ..utils import data_paths

    if num < 1 or first < 0:
        raise ValueError(f'need num >= 1 and first >= 0, got num={num}, first={first}')
    if not 0.0 <= val_fraction <= 1.0:
        raise ValueError(f'val_fraction must be in [0, 1], got {val_fraction}')
    if config is None:
        config = SyntheticKittiConfig(
            size=(int(size[0]), int(size[1])), pose_sigma=float(pose_sigma), pose_dist=pose_dist
        )
    if label_dir is None:
        label_dir = data_paths.kitti_labels_dir() or (
            data_paths.kitti_root() / 'training' / 'label_2'
        )
    if calib_file is None:
        calib_file = data_paths.kitti_root() / 'training' / 'calib' / '000008.txt'
    calib_file = Path(calib_file)
    labels = read_label_collection(label_dir)
    calib = read_calib_file(calib_file)
    image = calib_file.parent.parent / 'image_2' / f'{calib_file.stem}.png'
    if image.is_file():
        src_h, src_w = read_image_size(image)
        check_image_size(image, src_h, src_w, calib['P2'], calib=calib_file)
        src_size = (src_w, src_h)
    else:
        src_size = KITTI_IMAGE_SIZE
    P_all = {
        k: scaled_projection(calib[k], src_size, config.size) for k in ('P0', 'P1', 'P2', 'P3')
    }
    ordered = sorted(labels)
    source_ids = [ordered[i] for i in np.random.default_rng(seed).permutation(len(ordered))]
    if not any(any(o['type'] != 'DontCare' for o in labels[s]) for s in source_ids):
        raise KittiMissingFileError(label_dir, 'label files with at least one object')

    out = Path(out)
    for sub in ('image_2', 'label_2', 'calib', 'planes', 'velodyne'):
        (out / 'training' / sub).mkdir(parents=True, exist_ok=True)
    used = {source_ids[i % len(source_ids)] for i in range(first, first + num)}
    ctx = dict(
        out=str(out),
        seed=int(seed),
        source_ids=source_ids,
        labels={k: labels[k] for k in used},
        calib=calib,
        P_all=P_all,
        config=config,
    )
    ids = list(range(first, first + num))
    if workers > 1:
        from multiprocessing import get_context

        method = 'fork' if os.name == 'posix' else 'spawn'
        with get_context(method).Pool(workers, _set_context, (ctx,)) as pool:
            frames = _with_progress(pool.imap(_render_task, ids, chunksize=8), num, progress)
    else:
        _set_context(ctx)
        frames = _with_progress(map(_render_task, ids), num, progress)

    num_val = int(round(num * val_fraction))
    names = [f'{i:06d}' for i in ids]
    splits = dict(train=names[: num - num_val], val=names[num - num_val :], trainval=names)
    (out / 'ImageSets').mkdir(exist_ok=True)
    for split, listing in splits.items():
        path = out / 'ImageSets' / f'{split}.txt'
        if listing:
            path.write_text(''.join(f'{n}\n' for n in listing))
        elif path.exists():
            path.unlink()
    meta = dict(
        generator='mogde_plugin.datasets.synthetic_kitti',
        num=int(num),
        seed=int(seed),
        first=int(first),
        val_fraction=float(val_fraction),
        config=dict(asdict(config), size=list(config.size)),
        label_dir=os.path.basename(os.path.normpath(str(label_dir))),
        calib_file=calib_file.name,
        source_image_size=list(src_size),
        splits={k: len(v) for k, v in splits.items()},
        frames=frames,
    )
    (out / META_FILE).write_text(json.dumps(meta, indent=1) + '\n')
    return meta


def _with_progress(it, total: int, progress: bool) -> List[Dict[str, Any]]:
    if not progress:
        return list(it)
    from mmengine.utils import ProgressBar

    bar = ProgressBar(total)
    done = []
    for item in it:
        done.append(item)
        bar.update()
    return done
