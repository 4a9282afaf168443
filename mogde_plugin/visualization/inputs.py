"""Inputs of the demo and the picture tools: an image, its camera, one test sample.

The camera is a KITTI calibration file (its ``P2``) or the intrinsics written on the command
line; no info ``.pkl`` is needed. A missing or malformed file raises an error naming it, and so
does an image whose size cannot be the camera's (`check_image_camera`), a config without the
keys the test needs and a checkpoint of another model (`build_detector`).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mogde_plugin.datasets.kitti_io import check_image_size, pad_to_4x4, read_calib_file

__all__ = [
    'DETECTOR_PURPOSE',
    'build_detector',
    'check_image_camera',
    'load_camera',
    'load_image',
    'parse_intrinsics',
    'prepare_sample',
]

#: what the keys of a detector's config are read for (in the error of a missing one)
DETECTOR_PURPOSE = 'the detector and its test pipeline are built from it'

_NUMBER = r'[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?'


def parse_intrinsics(text: str) -> np.ndarray:
    """Intrinsics written as numbers: ``fx,fy,cx,cy``, the 9 of K or the 12 of a 3x4 P.

    Args:
        text: numbers separated by commas and/or spaces, row-major.

    Returns:
        ``(3, 4)`` float64 projection (``[K | 0]`` for 4 or 9 numbers).

    Raises:
        ValueError: not 4, 9 or 12 finite numbers, a non-positive focal length, or a K whose
            last row is not ``(0, 0, 1)``.
    """
    tokens = [t for t in re.split(r'[,\s]+', text.strip()) if t]
    if not tokens or not all(re.fullmatch(_NUMBER, t) for t in tokens):
        raise ValueError(f'intrinsics {text!r}: expected numbers "fx,fy,cx,cy" (or 9 or 12)')
    v = np.asarray([float(t) for t in tokens], dtype=np.float64)
    if v.size == 4:
        fx, fy, cx, cy = v
        P = np.array([[fx, 0, cx, 0], [0, fy, cy, 0], [0, 0, 1, 0]], dtype=np.float64)
    elif v.size == 9:
        P = np.concatenate([v.reshape(3, 3), np.zeros((3, 1))], axis=1)
    elif v.size == 12:
        P = v.reshape(3, 4)
    else:
        raise ValueError(f'intrinsics {text!r}: {v.size} numbers, expected 4, 9 or 12')
    if P[0, 0] <= 0 or P[1, 1] <= 0 or not np.allclose(P[2, :3], (0, 0, 1)):
        raise ValueError(
            f'intrinsics {text!r}: need fx, fy > 0 and a last row (0, 0, 1): {P.tolist()}'
        )
    return P


def load_camera(calib: str | Path) -> np.ndarray:
    """The projection of the image: ``P2`` of a KITTI calib file, or parsed intrinsics.

    Args:
        calib: path of a KITTI ``calib/NNNNNN.txt``, or intrinsics text (:func:`parse_intrinsics`).

    Returns:
        ``(3, 4)`` float64.

    Raises:
        FileNotFoundError: ``calib`` is neither an existing file nor numbers (names it).
        mogde_plugin.datasets.kitti_io.KittiFormatError: the file is malformed (file, line).
        ValueError: bad intrinsics numbers.
    """
    text = str(calib)
    if Path(text).is_file():
        return read_calib_file(text, required=('P2',))['P2']
    if re.fullmatch(rf'\s*{_NUMBER}(?:[,\s]+{_NUMBER})*\s*', text):
        return parse_intrinsics(text)
    raise FileNotFoundError(
        f'calibration file not found: {text} (give a KITTI calib .txt or the intrinsics as '
        '"fx,fy,cx,cy")'
    )


def load_image(path: str | Path) -> np.ndarray:
    """Read an image as BGR ``uint8`` ``(H, W, 3)``.

    Raises:
        FileNotFoundError: no such file (names it).
        ValueError: the file is not a readable image (names it).
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'image not found: {path}')
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f'{path}: not a readable image (cv2 could not decode it)')
    return img


def check_image_camera(image: str | Path, shape: Sequence[int], cam2img: np.ndarray) -> None:
    """Refuse an image whose size cannot be that of the camera given for it.

    Args:
        image: the image file (for the message).
        shape: its ``(H, W, ...)`` shape.
        cam2img: its ``(3, 4)`` projection (:func:`load_camera`).

    Raises:
        mogde_plugin.datasets.kitti_io.KittiFormatError: the principal point lies outside the
            image (:func:`~mogde_plugin.datasets.kitti_io.check_image_size`), names the image.
    """
    check_image_size(image, int(shape[0]), int(shape[1]), cam2img)


def _dataset_meta(meta: dict, cfg: Any) -> dict:
    """``model.dataset_meta`` from a checkpoint's meta, as mmdet3d's ``init_model`` sets it
    (its ``dataset_meta``, else its ``CLASSES``, else the config's ``class_names``)."""
    if 'dataset_meta' in meta:
        return dict(meta['dataset_meta'])
    if 'CLASSES' in meta:
        return dict(classes=meta['CLASSES'])
    return dict(classes=cfg.get('class_names'))


def build_detector(config: Any, checkpoint: str | Path | None = None) -> Any:
    """Build the detector of ``config`` on CPU, in eval mode, loading ``checkpoint`` if given.

    The model is built by mmdet3d's ``init_model`` without weights; the checkpoint is then
    read, checked to hold exactly this model's weights and loaded strictly (``init_model``
    itself would load any checkpoint and only log what does not fit).

    Args:
        config: mmengine config file (or a loaded ``Config``); it must hold ``model`` and
            ``test_dataloader.dataset.pipeline``.
        checkpoint: weights (``.pth``) or None (random initialisation).

    Returns:
        the model, with ``model.cfg`` set and, with a checkpoint, ``model.dataset_meta``
        (``classes`` from the checkpoint's meta or the config, as ``init_model`` sets them).

    Raises:
        FileNotFoundError: the config or the checkpoint does not exist (names it).
        mogde_plugin.utils.config_checks.ConfigKeyError: the config lacks ``model`` or the
            test pipeline (names the file and the key).
        ValueError: the checkpoint is not a torch checkpoint, or not one of this model
            (names the file; :func:`~mogde_plugin.utils.checkpoint.check_checkpoint_matches`).
    """
    from mmdet3d.apis import init_model

    import mogde_plugin  # noqa: F401  (registers the package's modules)
    from mogde_plugin.utils.checkpoint import check_checkpoint_matches, read_checkpoint
    from mogde_plugin.utils.config_checks import (
        TEST_PIPELINE_KEYS,
        load_config,
        require_config_keys,
    )

    if isinstance(config, (str, Path)):
        where = str(config)
        cfg = load_config(config, TEST_PIPELINE_KEYS, purpose=DETECTOR_PURPOSE)
    else:
        where = 'the config'
        cfg = config
        require_config_keys(cfg, TEST_PIPELINE_KEYS, where, DETECTOR_PURPOSE)
    ckpt = None if checkpoint is None else read_checkpoint(checkpoint)
    model = init_model(cfg, None, device='cpu')
    if ckpt is not None:
        check_checkpoint_matches(model, ckpt['state_dict'], checkpoint, where)
        model.load_state_dict(ckpt['state_dict'], strict=True)
        model.dataset_meta = _dataset_meta(ckpt['meta'], cfg)
    return model


def prepare_sample(model: Any, image_path: str | Path, cam2img: np.ndarray) -> dict:
    """One image through the config's test pipeline and the model's data preprocessor.

    Args:
        model: from :func:`build_detector`.
        image_path: the image (checked with :func:`load_image` first).
        cam2img: ``(3, 4)`` projection of the image (:func:`load_camera`).

    Returns:
        dict with ``inputs`` (``{'imgs': (1, 3, H, W)}``, normalised) and ``data_samples``
        (one ``Det3DDataSample``), as ``model.data_preprocessor`` gives them.

    Raises:
        FileNotFoundError / ValueError: the image is missing or unreadable, or its size is not
            the camera's (:func:`check_image_camera`); each names the image.
    """
    from copy import deepcopy

    from mmdet3d.structures import get_box_type
    from mmengine.dataset import Compose, pseudo_collate

    from mogde_plugin.structures.ground_pose import NOMINAL_GROUND_POSE, make_ground_pose

    check_image_camera(image_path, load_image(image_path).shape, cam2img)
    cfg = model.cfg
    pipeline = Compose(deepcopy(cfg.test_dataloader.dataset.pipeline))
    box_type_3d, box_mode_3d = get_box_type(
        cfg.test_dataloader.dataset.get('box_type_3d', 'Camera')
    )
    info = dict(
        images=dict(CAM2=dict(img_path=str(image_path), cam2img=pad_to_4x4(cam2img).tolist())),
        box_type_3d=box_type_3d,
        box_mode_3d=box_mode_3d,
        # no label for a user's image: the nominal pose, marked as such (the model predicts its own)
        ground_pose=make_ground_pose(**NOMINAL_GROUND_POSE, source='nominal'),
    )
    data = pseudo_collate([pipeline(info)])
    return model.data_preprocessor(data, False)
