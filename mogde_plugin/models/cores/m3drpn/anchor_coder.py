"""M3D-RPN anchors: their 3D priors from training labels, and the anchor box coder.

``MoGDEM3DRPNAnchorCoder`` (registered in mmdet3d's ``TASK_UTILS``) holds the anchor shapes,
their 3D priors and the regression-target statistics, and encodes / decodes boxes with the
pure functions of :mod:`.anchors`. ``anchor_statistics`` computes those numbers from the
objects of a set of frames, read from KITTI infos (mmdet3d v2 format, ``frame_objects``) or
from KITTI label files (``label_frame_objects``); the command
``tools/dataset_converters/m3drpn_anchor_priors.py`` writes them as a JSON config fragment
``{"m3drpn_anchor_priors": {...}}`` that a config lists in its ``_base_``.

The fragment's fields: ``sizes`` (A x 2 anchor ``(w, h)`` in units of the input image height),
``priors`` (A x 5 ``(z, w, h, l, alpha)``), ``counts`` (objects per anchor), ``target_means``
and ``target_stds`` (11 each, in ``DELTA_FIELDS`` order: the statistics of the foreground
regression targets, used to normalise them), ``img_height`` and ``stride`` (the input height
and stride the target statistics were taken at), ``classes`` and ``source``.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import torch
from mmdet3d.registry import TASK_UTILS
from torch import Tensor

from mogde_plugin.geometry.angles import alpha_to_yaw, yaw_to_alpha

from .anchors import (
    DELTA_FIELDS,
    PRIOR_FIELDS,
    anchor_grid,
    anchor_priors,
    anchor_sizes,
    assign_anchors,
    backproject,
    box_iou,
    centred_box_iou,
    decode_deltas,
    encode_deltas,
)
from .sampling import visibility

__all__ = ['MoGDEM3DRPNAnchorCoder', 'anchor_statistics', 'frame_objects', 'label_frame_objects']

#: the fields of the anchor-priors fragment that the coder needs
REQUIRED_FIELDS = ('sizes', 'priors', 'target_means', 'target_stds')


def frame_objects(info: Mapping[str, Any], class_ids: Sequence[int]) -> dict[str, np.ndarray]:
    """The objects of one KITTI info (mmdet3d v2 ``data_list`` entry) of the given classes.

    Args:
        info: one frame's info (``images.CAM2.height/width``, ``instances`` with ``bbox``,
            ``bbox_label``, ``bbox_3d`` (bottom centre, ``l, h, w``, ry), ``center_2d``,
            ``depth`` and optionally ``occluded``).
        class_ids: the ``bbox_label`` values to keep.

    Returns:
        dict with ``img_shape`` ``(2,)`` (h, w), ``boxes_2d`` ``(N, 4)``, ``centers_2d``
        ``(N, 2)``, ``depths`` ``(N,)``, ``dims`` ``(N, 3)`` ``(l, h, w)``, ``alphas`` ``(N,)``
        (from ry and the box centre), ``labels`` ``(N,)``, ``occluded`` ``(N,)`` (KITTI
        occlusion state, -1 where the info has none).

    Raises:
        KeyError: a field is missing (the message names the frame).
    """
    name = info.get('sample_idx', '?')
    try:
        cam = info['images']['CAM2']
        shape = np.array([cam['height'], cam['width']], dtype=np.float64)
        objs = [o for o in info.get('instances', []) if o['bbox_label'] in class_ids]
        boxes = np.array([o['bbox'] for o in objs], dtype=np.float64).reshape(-1, 4)
        box3d = np.array([o['bbox_3d'] for o in objs], dtype=np.float64).reshape(-1, 7)
        centers = np.array([o['center_2d'] for o in objs], dtype=np.float64).reshape(-1, 2)
        depths = np.array([o['depth'] for o in objs], dtype=np.float64)
        labels = np.array([o['bbox_label'] for o in objs], dtype=np.int64)
    except KeyError as err:
        raise KeyError(f'frame {name}: info has no {err} (not an mmdet3d v2 KITTI info)') from None
    occluded = np.array([o.get('occluded', -1) for o in objs], dtype=np.int64)
    alphas = yaw_to_alpha(box3d[:, 6], box3d[:, 0], box3d[:, 2])
    return dict(
        img_shape=shape,
        boxes_2d=boxes,
        centers_2d=centers,
        depths=depths,
        dims=box3d[:, 3:6],
        alphas=np.asarray(alphas),
        labels=labels,
        occluded=occluded,
    )


def label_frame_objects(
    objects: Sequence[Mapping[str, Any]],
    classes: Sequence[str],
    cam2img: np.ndarray,
    img_shape: Sequence[float],
) -> dict[str, np.ndarray]:
    """The objects of one KITTI label file of the given classes, as :func:`frame_objects`.

    Args:
        objects: the file's objects (``mogde_plugin.datasets.kitti_io.read_label_file``:
            ``type``, ``occluded``, ``bbox``, ``dimensions`` (h, w, l), ``location`` (bottom
            centre), ``rotation_y``).
        classes: the object types to keep; an object's label is its type's index here.
        cam2img: ``(3, 4)`` projection of the frame's image (KITTI's P2).
        img_shape: ``(h, w)`` of the frame's image.

    Returns:
        :func:`frame_objects`'s dict: ``centers_2d`` is the projection of the gravity centre
        (bottom centre raised by h / 2), ``depths`` its homogeneous depth (the third
        coordinate of ``P2 [X; 1]``), ``alphas`` from ``rotation_y`` and the position.
    """
    P = np.asarray(cam2img, dtype=np.float64)[:3]
    objs = [o for o in objects if o['type'] in classes]
    n = len(objs)
    boxes = np.array([o['bbox'] for o in objs], dtype=np.float64).reshape(n, 4)
    hwl = np.array([o['dimensions'] for o in objs], dtype=np.float64).reshape(n, 3)
    loc = np.array([o['location'] for o in objs], dtype=np.float64).reshape(n, 3)
    ry = np.array([o['rotation_y'] for o in objs], dtype=np.float64)
    centre = loc - np.stack([np.zeros(n), hwl[:, 0] / 2, np.zeros(n)], -1)
    proj = np.concatenate([centre, np.ones((n, 1))], -1) @ P.T
    return dict(
        img_shape=np.asarray(img_shape, dtype=np.float64),
        boxes_2d=boxes,
        centers_2d=proj[:, :2] / proj[:, 2:],
        depths=proj[:, 2],
        dims=hwl[:, [2, 0, 1]],
        alphas=np.asarray(yaw_to_alpha(ry, loc[:, 0], loc[:, 2])),
        labels=np.array([list(classes).index(o['type']) for o in objs], dtype=np.int64),
        occluded=np.array([o['occluded'] for o in objs], dtype=np.int64),
    )


def anchor_statistics(
    frames: Iterable[Mapping[str, np.ndarray]],
    sizes: np.ndarray | None = None,
    min_height: float = 0.0625,
    min_visibility: float = 0.0,
    prior_min_iou: float = 0.2,
    img_height: int = 512,
    stride: int = 16,
    fg_iou: float = 0.5,
    bg_iou: float = 0.5,
    best_iou: float = 0.35,
) -> dict[str, Any]:
    """Anchor priors and regression-target statistics of a training set (M3D-RPN's recipe).

    Objects whose 2D height is below ``min_height`` image heights (M3D-RPN's ``min_gt_h``) or
    whose visibility (:func:`~.sampling.visibility` of ``occluded``, when the frames have it)
    is below ``min_visibility`` (M3D-RPN's ``min_gt_vis``, 0.65) are left out. Priors:
    :func:`~.anchors.anchor_priors` over all objects in image-height units; an anchor that no
    object matched takes the priors of the matched anchor shape it overlaps most (M3D-RPN
    stops with an error instead; ``counts`` shows which). Target statistics: every frame
    resized to ``img_height``, the anchors laid out at ``stride``, assigned with
    :func:`~.anchors.assign_anchors`, foreground targets encoded and their mean and standard
    deviation taken over all foreground anchors.

    Args:
        frames: per frame the dict of :func:`frame_objects` / :func:`label_frame_objects`.
        sizes: ``(A, 2)`` anchor shapes; default :func:`anchor_sizes`.
        min_height, min_visibility, prior_min_iou, img_height, stride, fg_iou, bg_iou,
            best_iou: as above.

    Returns:
        The fragment's fields (plain lists and numbers), see the module docstring.
    """
    sizes = np.asarray(anchor_sizes(), dtype=np.float64) if sizes is None else np.asarray(sizes)
    frames = list(frames)
    wh, values, kept = [], [], []
    for f in frames:
        h_img = f['img_shape'][0]
        bw = (f['boxes_2d'][:, 2] - f['boxes_2d'][:, 0]) / h_img
        bh = (f['boxes_2d'][:, 3] - f['boxes_2d'][:, 1]) / h_img
        keep = bh >= min_height
        if 'occluded' in f:
            keep &= visibility(f['occluded']).numpy() >= min_visibility
        kept.append(keep)
        wh.append(np.stack([bw, bh], -1)[keep])
        l, h, w = f['dims'][keep].T
        values.append(np.stack([f['depths'][keep], w, h, l, f['alphas'][keep]], -1))
    wh_all = np.concatenate(wh) if wh else np.zeros((0, 2))
    val_all = np.concatenate(values) if values else np.zeros((0, 5))
    if not len(wh_all):
        raise ValueError('anchor_statistics: no object of the requested classes and size')
    priors, counts = anchor_priors(wh_all, val_all, sizes, min_iou=prior_min_iou)
    used = counts > 0
    if not used.any():
        raise ValueError('anchor_statistics: no object matched any anchor shape')
    # an unused anchor borrows the priors of the used anchor shape it overlaps most
    nearest = np.asarray(centred_box_iou(sizes, sizes[used])).argmax(1)
    priors = np.where(used[:, None], priors, priors[used][nearest])

    deltas = []
    t_sizes = torch.from_numpy(sizes)
    t_priors = torch.from_numpy(priors)
    for f, keep in zip(frames, kept):
        if not keep.any():
            continue
        s = img_height / f['img_shape'][0]
        feat_h = math.ceil(img_height / stride)
        feat_w = math.ceil(f['img_shape'][1] * s / stride)
        anchors = anchor_grid(t_sizes, feat_h, feat_w, stride, img_height)
        boxes = torch.from_numpy(f['boxes_2d'][keep] * s)
        assigned = assign_anchors(box_iou(anchors, boxes), fg_iou, bg_iou, best_iou)
        fg = torch.nonzero(assigned >= 0)[:, 0]
        gt = assigned[fg]
        a_prior = t_priors[fg % len(sizes)]
        deltas.append(
            encode_deltas(
                anchors[fg],
                a_prior,
                boxes[gt],
                torch.from_numpy(f['centers_2d'][keep] * s)[gt],
                torch.from_numpy(f['depths'][keep])[gt],
                torch.from_numpy(f['dims'][keep])[gt],
                torch.from_numpy(f['alphas'][keep])[gt],
            )
        )
    all_deltas = torch.cat(deltas).numpy()
    return dict(
        sizes=sizes.tolist(),
        priors=priors.tolist(),
        counts=[int(c) for c in counts],
        target_means=all_deltas.mean(0).tolist(),
        target_stds=all_deltas.std(0).tolist(),
        img_height=int(img_height),
        stride=int(stride),
        num_frames=len(frames),
        num_objects=int(len(wh_all)),
        num_foreground_anchors=int(len(all_deltas)),
        prior_fields=list(PRIOR_FIELDS),
        delta_fields=list(DELTA_FIELDS),
    )


@TASK_UTILS.register_module()
class MoGDEM3DRPNAnchorCoder:
    """Anchors with 3D priors and M3D-RPN's box coding, in normalised deltas.

    Args:
        anchors: the anchor-priors fragment (``sizes``, ``priors``, ``target_means``,
            ``target_stds``; other fields are kept as metadata), see the module docstring.
        stride: feature stride of the head's input.
    """

    def __init__(self, anchors: Mapping[str, Any], stride: int = 16) -> None:
        missing = [k for k in REQUIRED_FIELDS if k not in anchors]
        if missing:
            raise KeyError(
                f'MoGDEM3DRPNAnchorCoder: the anchor priors lack {missing}; write them with '
                'tools/dataset_converters/m3drpn_anchor_priors.py'
            )
        self.sizes = torch.as_tensor(anchors['sizes'], dtype=torch.float32)
        self.priors = torch.as_tensor(anchors['priors'], dtype=torch.float32)
        self.means = torch.as_tensor(anchors['target_means'], dtype=torch.float32)
        self.stds = torch.as_tensor(anchors['target_stds'], dtype=torch.float32)
        a = self.sizes.shape[0]
        shapes = dict(
            sizes=(tuple(self.sizes.shape), (a, 2)),
            priors=(tuple(self.priors.shape), (a, len(PRIOR_FIELDS))),
            target_means=(tuple(self.means.shape), (len(DELTA_FIELDS),)),
            target_stds=(tuple(self.stds.shape), (len(DELTA_FIELDS),)),
        )
        for key, (got, want) in shapes.items():
            if got != want:
                raise ValueError(f'MoGDEM3DRPNAnchorCoder: {key} has shape {got}, expected {want}')
        if not (torch.isfinite(self.priors).all() and (self.stds > 0).all()):
            raise ValueError('MoGDEM3DRPNAnchorCoder: priors must be finite and stds positive')
        self.stride = int(stride)

    @property
    def num_anchors(self) -> int:
        """Anchor shapes per cell (A)."""
        return int(self.sizes.shape[0])

    def grid(
        self, feat_h: int, feat_w: int, img_height: float, device: torch.device | str = 'cpu'
    ) -> tuple[Tensor, Tensor]:
        """Anchors of a feature map and their priors.

        Returns:
            (anchors ``(H W A, 4)`` input pixels, priors ``(H W A, 5)``), float32.
        """
        anchors = anchor_grid(self.sizes.to(device), feat_h, feat_w, self.stride, img_height)
        priors = self.priors.to(device).repeat(feat_h * feat_w, 1)
        return anchors, priors

    def encode(
        self,
        anchors: Tensor,
        priors: Tensor,
        boxes_2d: Tensor,
        centers_2d: Tensor,
        depths: Tensor,
        dims: Tensor,
        alphas: Tensor,
    ) -> Tensor:
        """Normalised regression targets ``(N, 11)`` (see ``encode_deltas``)."""
        d = encode_deltas(anchors, priors, boxes_2d, centers_2d, depths, dims, alphas)
        return (d - self.means.to(d)) / self.stds.to(d)

    def decode(self, anchors: Tensor, priors: Tensor, deltas: Tensor):
        """Inverse of :meth:`encode`: (boxes_2d, centers_2d, depths, dims, alphas)."""
        d = deltas * self.stds.to(deltas) + self.means.to(deltas)
        return decode_deltas(anchors, priors, d)

    def decode_boxes_3d(
        self, centers_2d: Tensor, depths: Tensor, dims: Tensor, alphas: Tensor, cam2img: Tensor
    ) -> Tensor:
        """KITTI camera boxes ``(N, 7)`` ``(x, y, z, l, h, w, ry)`` around the GRAVITY centre.

        The centre is the back-projection of the projected centre at its depth through
        ``cam2img`` (3x3 / 3x4 / 4x4, the input image's), the yaw ``alpha + atan2(x, z)``.
        """
        centers = backproject(centers_2d, depths, cam2img.to(centers_2d))
        yaws = alpha_to_yaw(alphas, centers[:, 0], centers[:, 2])
        return torch.cat([centers, dims, yaws[:, None]], -1)
