"""A MonoPair-style monocular 3D head (CenterNet object keypoints + pair keypoints).

On one stride-``s`` feature map (DLA-34 + DLANeck: 64 channels, stride 4) each branch is a
3x3 conv + ReLU + 1x1 conv:

- objects, at the 2D box centre: class heatmap, 2D offset, 2D size, projected 3D centre
  offset with its log-variance (2 + 2), depth with its log-variance (1 + 1), log-size ratio to
  the class mean (3), observation angle bins and residuals (2 x bins);
- pairs, at the midpoint of two objects' 2D centres (range-circle pairs): pair heatmap (1),
  3D offset between the two centres in the midpoint's viewing frame with its log-variance
  (3 + 3).

Losses: Gaussian focal loss on both heatmaps, L1 on 2D offset / size and log-size,
cross-entropy + L1 on the heading, Laplacian negative log-likelihood on the 3D centre offset,
the depth (m) and the pair offset. Inference: top-k heatmap peaks, decoding
(:class:`MoGDEMonoPairCoder`), then MonoPair's adjustment of all locations of an image from
their own estimates and the pair constraints
(:func:`.pair_adjust.adjust_locations`), batched over images. The camera of each image is the
network input's (:func:`mogde_plugin.structures.camera.network_input_projection`).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from mmdet.models.utils.gaussian_target import (
    get_local_maximum,
    get_topk_from_heatmap,
    transpose_and_gather_feat,
)
from mmdet3d.models.dense_heads.base_mono3d_dense_head import BaseMono3DDenseHead
from mmdet3d.registry import MODELS, TASK_UTILS
from mmdet3d.structures import CameraInstance3DBoxes
from mmdet3d.utils import ConfigType, InstanceList, OptConfigType, OptInstanceList
from mmengine.structures import InstanceData
from torch import Tensor, nn

from mogde_plugin.models.losses.laplacian_loss import MoGDELaplacianAleatoricLoss  # noqa: F401
from mogde_plugin.structures.camera import image_name, network_input_projection

from .coder import MoGDEMonoPairCoder  # noqa: F401  (registers it)
from .pair_adjust import (
    adjust_locations,
    location_sqrt_information,
    order_pairs,
    pair_azimuth,
    range_circle_pairs,
    upper_pairs,
)

__all__ = ['MoGDEMonoPairHead']

#: log-variances are clamped to this range (sigma from 7e-3 to 150 in the quantity's unit)
LOG_VAR_RANGE = (-10.0, 10.0)
#: prior probability the heatmap biases start at (CenterNet: -2.19 = logit(0.1))
HEATMAP_PRIOR = 0.1

DEFAULT_TEST_CFG = dict(
    topk=50,
    local_maximum_kernel=3,
    score_thr=0.25,
    pair_score_thr=0.3,
    adjust_locations=True,
)


def _loss(name: str, weight: float) -> dict:
    return dict(type=name, loss_weight=weight)


@MODELS.register_module()
class MoGDEMonoPairHead(BaseMono3DDenseHead):
    """MonoPair-style head: object and pair keypoints, pair-constrained locations.

    Args:
        num_classes: object classes (heatmap channels).
        in_channels: channels of the input feature map.
        feat_channels: channels of each branch's hidden 3x3 conv.
        bbox_coder: the code (default ``MoGDEMonoPairCoder()``); its ``stride`` must be the
            feature map's.
        feat_level: which of the neck's outputs the head reads.
        loss_*: loss configs (mmdet style); defaults as CenterNet / MonoPair weight them.
        train_cfg: unused (kept for the detector's ``bbox_head.update``).
        test_cfg: ``topk`` peaks, ``local_maximum_kernel``, ``score_thr`` (kept detections and
            pair members), ``pair_score_thr`` (pair heatmap at the midpoint), and
            ``adjust_locations`` (False: the plain CenterNet locations).
        init_cfg: mmengine init config.
    """

    def __init__(
        self,
        num_classes: int = 3,
        in_channels: int = 64,
        feat_channels: int = 256,
        bbox_coder: OptConfigType = None,
        feat_level: int = 0,
        loss_cls: ConfigType = _loss('mmdet.GaussianFocalLoss', 1.0),
        loss_offset_2d: ConfigType = _loss('mmdet.L1Loss', 1.0),
        loss_size_2d: ConfigType = _loss('mmdet.L1Loss', 0.1),
        loss_offset_3d: ConfigType = _loss('MoGDELaplacianAleatoricLoss', 1.0),
        loss_depth: ConfigType = _loss('MoGDELaplacianAleatoricLoss', 1.0),
        loss_size_3d: ConfigType = _loss('mmdet.L1Loss', 1.0),
        loss_heading_cls: ConfigType = _loss('mmdet.CrossEntropyLoss', 1.0),
        loss_heading_res: ConfigType = _loss('mmdet.L1Loss', 1.0),
        loss_pair_cls: ConfigType = _loss('mmdet.GaussianFocalLoss', 1.0),
        loss_pair_offset: ConfigType = _loss('MoGDELaplacianAleatoricLoss', 1.0),
        train_cfg: OptConfigType = None,
        test_cfg: OptConfigType = None,
        init_cfg: OptConfigType = None,
    ) -> None:
        super().__init__(init_cfg=init_cfg)
        self.bbox_coder = TASK_UTILS.build(bbox_coder or dict(type='MoGDEMonoPairCoder'))
        if self.bbox_coder.num_classes != num_classes:
            raise ValueError(
                f'MoGDEMonoPairHead: num_classes={num_classes} but the coder has '
                f'{self.bbox_coder.num_classes} mean sizes'
            )
        self.num_classes = num_classes
        self.feat_level = feat_level
        nb = self.bbox_coder.num_heading_bins
        self.branch_channels = dict(
            heatmap=num_classes,
            offset_2d=2,
            size_2d=2,
            offset_3d=4,
            depth=2,
            size_3d=3,
            heading=2 * nb,
            pair_heatmap=1,
            pair_offset=6,
        )
        self.branches = nn.ModuleDict(
            {
                name: nn.Sequential(
                    nn.Conv2d(in_channels, feat_channels, 3, padding=1),
                    nn.ReLU(inplace=True),
                    nn.Conv2d(feat_channels, ch, 1),
                )
                for name, ch in self.branch_channels.items()
            }
        )
        self.loss_cls = MODELS.build(loss_cls)
        self.loss_offset_2d = MODELS.build(loss_offset_2d)
        self.loss_size_2d = MODELS.build(loss_size_2d)
        self.loss_offset_3d = MODELS.build(loss_offset_3d)
        self.loss_depth = MODELS.build(loss_depth)
        self.loss_size_3d = MODELS.build(loss_size_3d)
        self.loss_heading_cls = MODELS.build(loss_heading_cls)
        self.loss_heading_res = MODELS.build(loss_heading_res)
        self.loss_pair_cls = MODELS.build(loss_pair_cls)
        self.loss_pair_offset = MODELS.build(loss_pair_offset)
        self.train_cfg = train_cfg
        self.test_cfg = dict(DEFAULT_TEST_CFG, **(test_cfg or {}))

    def init_weights(self) -> None:
        """Default conv init, heatmap biases at the prior ``HEATMAP_PRIOR``."""
        super().init_weights()
        bias = -math.log((1 - HEATMAP_PRIOR) / HEATMAP_PRIOR)
        for name in ('heatmap', 'pair_heatmap'):
            nn.init.constant_(self.branches[name][-1].bias, bias)

    def forward(self, x: tuple[Tensor, ...]) -> tuple[dict[str, Tensor]]:
        """Raw branch outputs on ``x[feat_level]``: a 1-tuple of ``{name: (B, C, h, w)}``."""
        feat = x[self.feat_level]
        return ({name: branch(feat) for name, branch in self.branches.items()},)

    # ------------------------------------------------------------------ training

    def get_targets(
        self,
        batch_gt_instances_3d: InstanceList,
        batch_gt_instances: InstanceList,
        feat_size: tuple[int, int],
        batch_img_metas: list[dict],
    ) -> dict[str, Tensor]:
        """Targets of a batch: per-image :meth:`MoGDEMonoPairCoder.encode`, concatenated.

        Returns:
            ``heatmap`` ``(B, C, h, w)``, ``pair_heatmap`` ``(B, 1, h, w)``, ``batch`` /
            ``index`` ``(K,)`` image and cell of each object, ``pair_batch`` /
            ``pair_index`` ``(Q,)`` of each pair, and the coder's per-object / per-pair
            targets concatenated over the batch.
        """
        per_image = []
        cam2img = network_input_projection(
            batch_img_metas, torch.float64, down_ratio=self.bbox_coder.stride
        )
        for i, (gt3d, gt2d, meta) in enumerate(
            zip(batch_gt_instances_3d, batch_gt_instances, batch_img_metas)
        ):
            boxes = gt3d.bboxes_3d
            device = gt2d.bboxes.device
            if len(boxes) != len(gt2d.bboxes):
                raise ValueError(
                    f'MoGDEMonoPairHead: {len(boxes)} 3D boxes but {len(gt2d.bboxes)} 2D boxes '
                    f'in {image_name(meta, i)}'
                )
            per_image.append(
                self.bbox_coder.encode(
                    centers_3d=boxes.gravity_center.to(device),
                    dims=boxes.dims.to(device),
                    yaw=boxes.yaw.to(device),
                    labels=gt3d.labels_3d.to(device),
                    bboxes_2d=gt2d.bboxes,
                    cam2img=cam2img[i],
                    feat_size=feat_size,
                )
            )
        out = dict(
            heatmap=torch.stack([t['heatmap'] for t in per_image]),
            pair_heatmap=torch.stack([t['pair_heatmap'] for t in per_image]),
        )
        for prefix, key in (('', 'indices'), ('pair_', 'pair_indices')):
            out[f'{prefix}batch'] = torch.cat(
                [torch.full_like(t[key], b) for b, t in enumerate(per_image)]
            )
        for key in (
            'indices',
            'offset_2d',
            'size_2d',
            'offset_3d',
            'depth',
            'log_size',
            'heading_bin',
            'heading_res',
            'pair_indices',
            'pair_offset',
        ):
            out[key] = torch.cat([t[key] for t in per_image])
        return out

    @staticmethod
    def _gather(pred: Tensor, batch: Tensor, index: Tensor) -> Tensor:
        """``pred[b, :, cell]`` for each ``(b, cell)``: ``(B, C, h, w)`` -> ``(K, C)``."""
        return pred.flatten(2)[batch, :, index]

    @staticmethod
    def _log_var(x: Tensor) -> Tensor:
        return x.clamp(*LOG_VAR_RANGE)

    def loss_by_feat(
        self,
        preds: dict[str, Tensor],
        batch_gt_instances_3d: InstanceList,
        batch_gt_instances: InstanceList,
        batch_img_metas: list[dict],
        batch_gt_instances_ignore: OptInstanceList = None,
    ) -> dict[str, Tensor]:
        """Loss terms of the head (see the module docstring).

        Args:
            preds: the output of :meth:`forward` (its one element).
            batch_gt_instances_3d: per image ``bboxes_3d`` (camera boxes) and ``labels_3d``.
            batch_gt_instances: per image ``bboxes`` (2D, input pixels).
            batch_img_metas: per image metas (the network-input camera).
            batch_gt_instances_ignore: unused.

        Returns:
            ``loss_cls``, ``loss_offset_2d``, ``loss_size_2d``, ``loss_offset_3d``,
            ``loss_depth``, ``loss_size_3d``, ``loss_heading``, ``loss_pair_cls``,
            ``loss_pair_offset``.
        """
        heat = preds['heatmap']
        t = self.get_targets(
            batch_gt_instances_3d, batch_gt_instances, tuple(heat.shape[-2:]), batch_img_metas
        )
        losses = dict(
            loss_cls=self.loss_cls(
                heat.sigmoid().clamp(1e-4, 1 - 1e-4),
                t['heatmap'],
                avg_factor=max(1, int(t['heatmap'].eq(1).sum())),
            ),
            loss_pair_cls=self.loss_pair_cls(
                preds['pair_heatmap'].sigmoid().clamp(1e-4, 1 - 1e-4),
                t['pair_heatmap'],
                avg_factor=max(1, int(t['pair_heatmap'].eq(1).sum())),
            ),
        )
        zero = sum(p.sum() for p in preds.values()) * 0.0
        if len(t['indices']):
            g = {
                name: self._gather(preds[name], t['batch'], t['indices'])
                for name in ('offset_2d', 'size_2d', 'offset_3d', 'depth', 'size_3d', 'heading')
            }
            nb = self.bbox_coder.num_heading_bins
            bins = t['heading_bin']
            res = g['heading'][:, nb:].gather(1, bins[:, None])[:, 0]
            losses.update(
                loss_offset_2d=self.loss_offset_2d(g['offset_2d'], t['offset_2d']),
                loss_size_2d=self.loss_size_2d(g['size_2d'], t['size_2d']),
                loss_offset_3d=self.loss_offset_3d(
                    g['offset_3d'][:, :2], t['offset_3d'], self._log_var(g['offset_3d'][:, 2:])
                ),
                loss_depth=self.loss_depth(
                    self.bbox_coder.decode_depth(g['depth'][:, 0]),
                    t['depth'],
                    self._log_var(g['depth'][:, 1]),
                ),
                loss_size_3d=self.loss_size_3d(g['size_3d'], t['log_size']),
                loss_heading=self.loss_heading_cls(g['heading'][:, :nb], bins)
                + self.loss_heading_res(res, t['heading_res']),
            )
        else:
            for key in ('offset_2d', 'size_2d', 'offset_3d', 'depth', 'size_3d', 'heading'):
                losses[f'loss_{key}'] = zero
        if len(t['pair_indices']):
            pair = self._gather(preds['pair_offset'], t['pair_batch'], t['pair_indices'])
            losses['loss_pair_offset'] = self.loss_pair_offset(
                pair[:, :3], t['pair_offset'], self._log_var(pair[:, 3:])
            )
        else:
            losses['loss_pair_offset'] = zero
        return losses

    # ------------------------------------------------------------------ inference

    def decode_batch(
        self, preds: dict[str, Tensor], cam2img: Tensor, cfg: dict[str, Any]
    ) -> dict[str, Tensor]:
        """Top-k detections of every image, decoded and (optionally) pair-adjusted, batched.

        Args:
            preds: raw branch outputs ``{name: (B, C, h, w)}``.
            cam2img: ``(B, 3|4, 4)`` input-image projections.
            cfg: the test config (see the class docstring).

        Returns:
            ``scores`` / ``labels`` ``(B, K)``, ``boxes_3d`` ``(B, K, 7)`` (KITTI bottom
            centre, ``(x, y, z, l, h, w, yaw)``), ``centers_init`` / ``centers_3d``
            ``(B, K, 3)`` (gravity centres before / after the adjustment), ``bboxes_2d``
            ``(B, K, 4)``, ``pairs`` ``(B, Q, 2)`` (every ``i < j`` slot, ordered left to right)
            and ``pair_mask`` ``(B, Q)`` (the pairs used), ``K = topk``.
        """
        heat = preds['heatmap'].sigmoid()
        B, _, h, w = heat.shape
        k = min(int(cfg['topk']), heat[0].numel())
        peaks = get_local_maximum(heat, kernel=int(cfg['local_maximum_kernel']))
        scores, index, labels, ys, xs = get_topk_from_heatmap(peaks, k=k)
        g = {
            name: transpose_and_gather_feat(preds[name], index)
            for name in ('offset_2d', 'size_2d', 'offset_3d', 'depth', 'size_3d', 'heading')
        }
        cells = torch.stack([xs.to(heat.dtype), ys.to(heat.dtype)], dim=-1)
        P = cam2img.to(heat)[:, None]  # (B, 1, 3|4, 4)
        dec = self.bbox_coder.decode(
            labels=labels,
            cells=cells,
            offset_2d=g['offset_2d'],
            size_2d=g['size_2d'],
            offset_3d=g['offset_3d'][..., :2],
            depth_raw=g['depth'][..., 0],
            log_size=g['size_3d'],
            heading=g['heading'],
            cam2img=P,
        )
        centers = dec['centers_3d']
        valid = scores > cfg['score_thr']
        slots, pair_mask = upper_pairs(
            range_circle_pairs(
                dec['centers_2d'],
                valid,
                labels if self.bbox_coder.pair_same_class else None,
            )
        )
        if cfg['adjust_locations'] and len(slots):
            pairs = order_pairs(slots, dec['centers_2d'])  # (B, Q, 2), left to right
            bi = torch.arange(B, device=heat.device)[:, None]
            i, j = pairs[..., 0], pairs[..., 1]
            mid = 0.5 * (dec['centers_2d'][bi, i] + dec['centers_2d'][bi, j])  # (B, Q, 2)
            mid_x = mid[..., 0].floor().clamp(0, w - 1).long()
            mid_y = mid[..., 1].floor().clamp(0, h - 1).long()
            mid_index = mid_y * w + mid_x
            pair_score = transpose_and_gather_feat(preds['pair_heatmap'].sigmoid(), mid_index)
            pair = transpose_and_gather_feat(preds['pair_offset'], mid_index)
            pair_mask = pair_mask & (pair_score[..., 0] > cfg['pair_score_thr'])
            # solve in float64: information entries span many orders of magnitude
            X = centers.double()
            log_var_uv = self._log_var(g['offset_3d'][..., 2:]).double() + 2 * math.log(
                self.bbox_coder.stride
            )  # cells -> input pixels
            sqrt_info = location_sqrt_information(
                P.double(), X, log_var_uv, self._log_var(g['depth'][..., 1]).double()
            )
            adjusted = adjust_locations(
                X,
                sqrt_info,
                pairs,
                pair_mask,
                pair[..., :3].double(),
                self._log_var(pair[..., 3:]).double(),
                pair_azimuth(X[bi, i], X[bi, j]),
            )
            centers = adjusted.to(centers)
        else:
            pairs = slots.expand(B, -1, -1)
            pair_mask = pair_mask & False
        dims, yaw = dec['dims'], dec['yaw']
        bottom = centers + torch.stack(
            [torch.zeros_like(dims[..., 1]), 0.5 * dims[..., 1], torch.zeros_like(dims[..., 1])],
            dim=-1,
        )
        return dict(
            scores=scores,
            labels=labels,
            boxes_3d=torch.cat([bottom, dims, yaw[..., None]], dim=-1),
            centers_init=dec['centers_3d'],
            centers_3d=centers,
            bboxes_2d=dec['bboxes_2d'],
            pair_mask=pair_mask,
            pairs=pairs,
        )

    def predict_by_feat(
        self,
        preds: dict[str, Tensor],
        batch_img_metas: list[dict],
        rescale: bool | None = None,
        cfg: dict | None = None,
    ) -> InstanceList:
        """Detections of each image above ``score_thr``: ``bboxes_3d``
        (``CameraInstance3DBoxes`` in the labels' camera frame), ``scores_3d``, ``labels_3d``.
        ``rescale`` is unused (3D boxes do not depend on the image scale)."""
        cfg = dict(self.test_cfg, **(cfg or {}))
        heat = preds['heatmap']
        cam2img = network_input_projection(
            batch_img_metas, heat.dtype, heat.device, down_ratio=self.bbox_coder.stride
        )
        out = self.decode_batch(preds, cam2img, cfg)
        return self.instances_from_decoded(out, batch_img_metas, cfg['score_thr'])

    def instances_from_decoded(
        self, decoded: dict[str, Tensor], batch_img_metas: list[dict], score_thr: float
    ) -> InstanceList:
        """Detections of each image above ``score_thr`` from the output of
        :meth:`decode_batch`: ``bboxes_3d`` (``CameraInstance3DBoxes`` in the labels' camera
        frame), ``scores_3d``, ``labels_3d``.

        Args:
            decoded: ``scores``, ``labels`` ``(B, K)`` and ``boxes_3d`` ``(B, K, 7)``.
            batch_img_metas: one meta dict per image (``box_type_3d``).
            score_thr: the detections kept score more than this.
        """
        results = []
        for b, meta in enumerate(batch_img_metas):
            keep = decoded['scores'][b] > score_thr
            box_type = meta.get('box_type_3d', CameraInstance3DBoxes)
            inst = InstanceData()
            inst.bboxes_3d = box_type(
                decoded['boxes_3d'][b][keep], box_dim=7, origin=(0.5, 1.0, 0.5)
            )
            inst.scores_3d = decoded['scores'][b][keep]
            inst.labels_3d = decoded['labels'][b][keep]
            results.append(inst)
        return results
