"""A GUPNet-style monocular 3D head (Lu et al., ICCV 2021) for mmdet3d 1.4: the core of the
MoGDE paper's Tables 1-3.

Structure, on one stride-``s`` feature map (DLA-34 + DLANeck: 64 channels, ``s = 4``)::

    feat -> heatmap (num_classes), 2D offset (2), 2D size (2)       dense, CenterNet-style
    2D boxes -> RoIAlign 7x7 on feat + camera-coordinate maps (2) + class one-hot
             -> RoI heads: depth (2), 3D offset (2), 3D size (3 + log-variance of h3d),
                heading (12 bins + 12 residuals)
    depth = f_y h3d / h2d + bias,  log Var = logaddexp(s_net, s_h3d + 2 log(f_y / h2d))

Training RoIs sit at the ground-truth heatmap peaks (``train_roi_source='predicted'``: the 2D
box predicted there, as GUPNet's code does, so the depth loss also trains the 2D size through
h2d; ``'gt'``: the ground-truth 2D box); inference RoIs at the top-k heatmap peaks. The box code
is :class:`~.coder.MoGDEGUPNetCoder`. Scores are ``heatmap * exp(-sigma)``, ``sigma`` the
standard deviation (m) of the depth (GUPNet's decoder,
:meth:`~.coder.MoGDEGUPNetCoder.decode_score`). The camera of each image is the network input's
(:func:`mogde_plugin.structures.camera.network_input_projection`).

Loss terms, one per task of the hierarchical task learning graph (``loss_<task>``):
heatmap, offset2d, size2d, offset3d, size3d, heading, depth. When ``task_weights`` is set
(by :class:`~.hierarchical_task_learning_hook.MoGDEHierarchicalTaskLearningHook`) each term is
multiplied by its weight and the unweighted values are returned as ``raw_<task>`` (logged, not
summed).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from mmcv.ops import RoIAlign
from mmdet.models.utils.gaussian_target import get_local_maximum, get_topk_from_heatmap
from mmdet3d.models.dense_heads.base_mono3d_dense_head import BaseMono3DDenseHead
from mmdet3d.registry import MODELS, TASK_UTILS
from mmdet3d.structures.det3d_data_sample import SampleList
from mmdet3d.utils import OptConfigType, OptMultiConfig
from mmengine.structures import InstanceData
from torch import Tensor, nn

from mogde_plugin.geometry.box3d_coding import box_ray_grid
from mogde_plugin.models.losses.laplacian_loss import MoGDELaplacianAleatoricLoss  # noqa: F401
from mogde_plugin.structures.camera import image_name, network_input_projection

from .coder import MoGDEGUPNetCoder  # noqa: F401  (registers it)

__all__ = ['MoGDEGUPNetHead', 'GUPNET_TASKS']

#: The loss terms (tasks) of the head, in the order of the hierarchical task learning graph.
GUPNET_TASKS = ('heatmap', 'offset2d', 'size2d', 'offset3d', 'size3d', 'heading', 'depth')

_DEFAULT_TEST_CFG = dict(topk=50, local_maximum_kernel=3, score_thr=0.2)

#: GUPNet's losses and weights (used for every ``loss_*`` argument left at None)
DEFAULT_LOSSES: dict[str, dict] = dict(
    loss_heatmap=dict(type='mmdet.GaussianFocalLoss', loss_weight=1.0),
    loss_offset2d=dict(type='mmdet.L1Loss', loss_weight=1.0),
    loss_size2d=dict(type='mmdet.L1Loss', loss_weight=1.0),
    loss_offset3d=dict(type='mmdet.L1Loss', loss_weight=1.0),
    loss_size3d=dict(type='mmdet.L1Loss', loss_weight=2 / 3),
    loss_h3d=dict(type='MoGDELaplacianAleatoricLoss', loss_weight=1 / 3),
    loss_heading_cls=dict(type='mmdet.CrossEntropyLoss', loss_weight=1.0),
    loss_heading_res=dict(type='mmdet.L1Loss', loss_weight=1.0),
    loss_depth=dict(type='MoGDELaplacianAleatoricLoss', loss_weight=1.0),
)


def _dense_branch(in_channels: int, feat_channels: int, out_channels: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_channels, feat_channels, 3, padding=1, bias=True),
        nn.ReLU(inplace=True),
        nn.Conv2d(feat_channels, out_channels, 1, bias=True),
    )


def _roi_branch(in_channels: int, feat_channels: int, out_channels: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_channels, feat_channels, 3, padding=1, bias=True),
        nn.BatchNorm2d(feat_channels),
        nn.ReLU(inplace=True),
        nn.AdaptiveAvgPool2d(1),
        nn.Conv2d(feat_channels, out_channels, 1, bias=True),
    )


@MODELS.register_module()
class MoGDEGUPNetHead(BaseMono3DDenseHead):
    """GUPNet-style head: CenterNet 2D stage, RoI 3D stage, geometry-uncertainty depth.

    Args:
        num_classes: heatmap classes (labels ``0 .. num_classes - 1``).
        in_channels: channels of the feature map.
        feat_channels: hidden channels of every branch (GUPNet: 256).
        roi_size: RoIAlign output size.
        train_roi_source: 'predicted' (the predicted 2D box at each ground-truth peak) or 'gt'.
        bbox_coder: the box code (default ``MoGDEGUPNetCoder()``); its ``stride`` is the
            feature stride and its ``mean_sizes`` must have ``num_classes`` rows.
        loss_heatmap: focal loss on the sigmoid heatmap (normalised by the number of peaks).
        loss_offset2d, loss_size2d, loss_offset3d: L1 losses (cells).
        loss_size3d: L1 loss of the ``l`` and ``w`` offsets (GUPNet weight 2/3).
        loss_h3d: Laplacian aleatoric loss of ``h`` (GUPNet weight 1/3); part of ``size3d``.
        loss_heading_cls, loss_heading_res: bin cross-entropy and the L1 loss of the residual
            of the ground-truth bin; together ``heading``.
        loss_depth: Laplacian aleatoric loss of the depth.
            (Every ``loss_*`` left at None is GUPNet's, :data:`DEFAULT_LOSSES`.)
        train_cfg: unused (accepted from the detector).
        test_cfg: ``topk`` peaks per image, ``local_maximum_kernel``, ``score_thr``.
        init_cfg: mmengine init config.
    """

    def __init__(
        self,
        num_classes: int = 3,
        in_channels: int = 64,
        feat_channels: int = 256,
        roi_size: int = 7,
        train_roi_source: str = 'predicted',
        bbox_coder: OptConfigType = None,
        loss_heatmap: OptConfigType = None,
        loss_offset2d: OptConfigType = None,
        loss_size2d: OptConfigType = None,
        loss_offset3d: OptConfigType = None,
        loss_size3d: OptConfigType = None,
        loss_h3d: OptConfigType = None,
        loss_heading_cls: OptConfigType = None,
        loss_heading_res: OptConfigType = None,
        loss_depth: OptConfigType = None,
        train_cfg: OptConfigType = None,
        test_cfg: OptConfigType = None,
        init_cfg: OptMultiConfig = None,
    ) -> None:
        super().__init__(init_cfg=init_cfg)
        if train_roi_source not in ('predicted', 'gt'):
            raise ValueError(
                f'MoGDEGUPNetHead: train_roi_source must be "predicted" or "gt", '
                f'got {train_roi_source!r}'
            )
        self.bbox_coder = TASK_UTILS.build(bbox_coder or dict(type='MoGDEGUPNetCoder'))
        if self.bbox_coder.num_classes != num_classes:
            raise ValueError(
                f'MoGDEGUPNetHead: num_classes={num_classes} but the coder has '
                f'{self.bbox_coder.num_classes} mean sizes'
            )
        self.num_classes = num_classes
        self.roi_size = roi_size
        self.train_roi_source = train_roi_source
        self.stride = self.bbox_coder.stride
        self.num_heading_bins = self.bbox_coder.num_heading_bins
        self.train_cfg = train_cfg
        self.test_cfg = dict(_DEFAULT_TEST_CFG, **(test_cfg or {}))
        #: per-task loss weights (None: all 1, no ``raw_*`` outputs)
        self.task_weights: dict[str, float] | None = None

        self.heatmap = _dense_branch(in_channels, feat_channels, num_classes)
        self.offset_2d = _dense_branch(in_channels, feat_channels, 2)
        self.size_2d = _dense_branch(in_channels, feat_channels, 2)
        roi_in = in_channels + 2 + num_classes
        self.depth = _roi_branch(roi_in, feat_channels, 2)
        self.offset_3d = _roi_branch(roi_in, feat_channels, 2)
        self.size_3d = _roi_branch(roi_in, feat_channels, 4)
        self.heading = _roi_branch(roi_in, feat_channels, 2 * self.num_heading_bins)
        self.roi_align = RoIAlign(
            (roi_size, roi_size), spatial_scale=1.0, sampling_ratio=0, aligned=True
        )

        given = dict(
            loss_heatmap=loss_heatmap,
            loss_offset2d=loss_offset2d,
            loss_size2d=loss_size2d,
            loss_offset3d=loss_offset3d,
            loss_size3d=loss_size3d,
            loss_h3d=loss_h3d,
            loss_heading_cls=loss_heading_cls,
            loss_heading_res=loss_heading_res,
            loss_depth=loss_depth,
        )
        for name, loss_cfg in given.items():
            setattr(self, name, MODELS.build(loss_cfg or DEFAULT_LOSSES[name]))
        self._init_layers()

    def _init_layers(self) -> None:
        """GUPNet's initialisation: heatmap prior 0.1, small 2D regressors, Xavier RoI heads."""
        nn.init.constant_(self.heatmap[-1].bias, -2.19)
        for branch in (self.offset_2d, self.size_2d):
            for m in branch.modules():
                if isinstance(m, nn.Conv2d):
                    nn.init.normal_(m.weight, std=0.001)
                    nn.init.zeros_(m.bias)
        for branch in (self.depth, self.offset_3d, self.size_3d, self.heading):
            for m in branch.modules():
                if isinstance(m, nn.Conv2d):
                    nn.init.xavier_uniform_(m.weight)
                    nn.init.zeros_(m.bias)
                elif isinstance(m, nn.BatchNorm2d):
                    nn.init.ones_(m.weight)
                    nn.init.zeros_(m.bias)

    def init_weights(self) -> None:
        """Re-apply :meth:`_init_layers` after any ``init_cfg``."""
        super().init_weights()
        self._init_layers()

    # ------------------------------------------------------------------ forward
    def forward(self, x: tuple[Tensor, ...]) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Dense outputs on the first feature level.

        Args:
            x: neck outputs; ``x[0]`` is ``(B, C, h, w)``.

        Returns:
            (heatmap logits ``(B, num_classes, h, w)``, 2D offset ``(B, 2, h, w)``, 2D size
            ``(B, 2, h, w)``, the feature map itself (for the RoI stage)).
        """
        feat = x[0]
        return self.heatmap(feat), self.offset_2d(feat), self.size_2d(feat), feat

    def roi_inputs(
        self, feat: Tensor, batch_idx: Tensor, boxes: Tensor, labels: Tensor, cam2img: Tensor
    ) -> Tensor:
        """RoI features: RoIAlign crop, camera-coordinate maps and class one-hot.

        The crop box keeps each box's centre and is at least one cell wide and high; the
        coordinate maps are the ray directions at the crop's bin centres (:func:`box_ray_grid`).

        Args:
            feat: ``(B, C, h, w)``.
            batch_idx: ``(N,)`` image of each RoI.
            boxes: ``(N, 4)`` ``(x1, y1, x2, y2)`` in cells.
            labels: ``(N,)`` classes.
            cam2img: ``(N, 3, 4)`` projection of each RoI's input image.

        Returns:
            ``(N, C + 2 + num_classes, roi_size, roi_size)``.
        """
        n, k = boxes.shape[0], self.roi_size
        # at least one cell per side (a predicted size can be tiny or negative early on)
        centre, half = (
            (boxes[:, :2] + boxes[:, 2:]) / 2,
            (boxes[:, 2:] - boxes[:, :2]).clamp(min=1) / 2,
        )
        boxes = torch.cat([centre - half, centre + half], dim=1)
        rois = torch.cat([batch_idx[:, None].to(boxes), boxes], dim=1)
        crop = self.roi_align(feat, rois)
        coords = box_ray_grid(boxes * self.stride, cam2img.to(boxes), k).to(feat)
        onehot = F.one_hot(labels.long(), self.num_classes).to(feat)
        onehot = onehot[:, :, None, None].expand(n, self.num_classes, k, k)
        return torch.cat([crop, coords, onehot], dim=1)

    def roi_forward(
        self, feat: Tensor, batch_idx: Tensor, boxes: Tensor, labels: Tensor, cam2img: Tensor
    ) -> dict[str, Tensor]:
        """The 3D stage on N RoIs (arguments as :meth:`roi_inputs`).

        Returns:
            ``depth`` ``(N,)`` (m), ``depth_log_var`` ``(N,)``, ``offset_3d`` ``(N, 2)``,
            ``size_offset`` ``(N, 3)`` (l, h, w), ``h3d_log_var`` ``(N,)``, ``heading``
            ``(N, 2 * num_heading_bins)``.
        """
        x = self.roi_inputs(feat, batch_idx, boxes, labels, cam2img)
        size = self.size_3d(x)[:, :, 0, 0]
        depth_out = self.depth(x)[:, :, 0, 0]
        size_offset, h3d_log_var = size[:, :3], size[:, 3]
        h3d = self.bbox_coder.mean_sizes.to(size)[labels.long(), 1] + size_offset[:, 1]
        depth, depth_log_var = self.bbox_coder.decode_depth(
            depth_out[:, 0],
            depth_out[:, 1],
            h3d,
            h3d_log_var,
            (boxes[:, 3] - boxes[:, 1]) * self.stride,
            cam2img[:, 1, 1].to(size),
        )
        return dict(
            depth=depth,
            depth_log_var=depth_log_var,
            offset_3d=self.offset_3d(x)[:, :, 0, 0],
            size_offset=size_offset,
            h3d_log_var=h3d_log_var,
            heading=self.heading(x)[:, :, 0, 0],
        )

    # ------------------------------------------------------------------ training
    def get_targets(
        self, batch_data_samples: SampleList, feat_size: tuple[int, int], like: Tensor
    ) -> dict[str, Tensor]:
        """Encoded targets of the batch, objects concatenated over images.

        Returns:
            the coder's per-object fields concatenated (``labels``, ``cells``, ...), plus
            ``heatmap`` ``(B, num_classes, h, w)``, ``batch_idx`` ``(K,)`` and ``cam2img``
            ``(K, 3, 4)``.
        """
        per_image = []
        metas = [sample.metainfo for sample in batch_data_samples]
        cam2img = network_input_projection(metas, like.dtype, like.device, down_ratio=self.stride)
        for i, sample in enumerate(batch_data_samples):
            gt3d, gt2d = sample.gt_instances_3d, sample.gt_instances
            boxes3d = gt3d.bboxes_3d
            P = cam2img[i]
            if len(gt2d.bboxes) != len(boxes3d):
                raise ValueError(
                    f'{type(self).__name__}: {image_name(sample.metainfo, i)} has '
                    f'{len(gt2d.bboxes)} 2D boxes but {len(boxes3d)} 3D boxes'
                )
            t = self.bbox_coder.encode(
                boxes3d.gravity_center.to(like),
                boxes3d.dims.to(like),
                boxes3d.yaw.to(like),
                gt3d.labels_3d.to(like.device),
                gt2d.bboxes.to(like),
                P,
                feat_size,
            )
            t['cam2img'] = P.expand(len(t['labels']), 3, 4)
            per_image.append(t)
        out = {
            key: torch.cat([t[key] for t in per_image])
            for key in per_image[0]
            if key not in ('heatmap', 'keep')
        }
        out['heatmap'] = torch.stack([t['heatmap'] for t in per_image])
        out['batch_idx'] = torch.cat(
            [torch.full((len(t['labels']),), i, dtype=torch.long) for i, t in enumerate(per_image)]
        ).to(like.device)
        return out

    def loss(self, x: tuple[Tensor, ...], batch_data_samples: SampleList, **kwargs) -> dict:
        """Forward and losses (the RoI stage needs the ground-truth peaks, so it runs here)."""
        heatmap, offset_2d, size_2d, feat = self(x)
        return self.loss_by_feat(heatmap, offset_2d, size_2d, feat, batch_data_samples)

    def loss_by_feat(
        self,
        heatmap: Tensor,
        offset_2d: Tensor,
        size_2d: Tensor,
        feat: Tensor,
        batch_data_samples: SampleList,
    ) -> dict[str, Tensor]:
        """The seven task losses (see the module docstring); RoI stage at the GT peaks."""
        t = self.get_targets(batch_data_samples, tuple(heatmap.shape[2:]), heatmap)
        heat = torch.sigmoid(heatmap).clamp(1e-4, 1 - 1e-4)
        num_peaks = t['heatmap'].eq(1).sum().clamp(min=1).float()
        raw = dict(heatmap=self.loss_heatmap(heat, t['heatmap'], avg_factor=num_peaks))
        if len(t['labels']) == 0:
            zero = sum(out.sum() for out in (offset_2d, size_2d, feat)) * 0.0
            raw.update({task: zero for task in GUPNET_TASKS[1:]})
        else:
            b, xs, ys = t['batch_idx'], t['cells'][:, 0], t['cells'][:, 1]
            pred_off2d = offset_2d[b, :, ys, xs]
            pred_size2d = size_2d[b, :, ys, xs]
            if self.train_roi_source == 'predicted':
                centre = t['cells'].to(pred_off2d) + pred_off2d
                boxes = torch.cat([centre - pred_size2d / 2, centre + pred_size2d / 2], dim=1)
            else:
                boxes = t['boxes_2d']
            roi = self.roi_forward(feat, b, boxes, t['labels'], t['cam2img'])
            nb = self.num_heading_bins
            res_of_gt_bin = roi['heading'][:, nb:].gather(1, t['heading_bin'][:, None])[:, 0]
            raw.update(
                offset2d=self.loss_offset2d(pred_off2d, t['offset_2d']),
                size2d=self.loss_size2d(pred_size2d, t['size_2d']),
                offset3d=self.loss_offset3d(roi['offset_3d'], t['offset_3d']),
                size3d=self.loss_size3d(roi['size_offset'][:, [0, 2]], t['size_offset'][:, [0, 2]])
                + self.loss_h3d(
                    roi['size_offset'][:, 1], t['size_offset'][:, 1], roi['h3d_log_var']
                ),
                heading=self.loss_heading_cls(roi['heading'][:, :nb], t['heading_bin'])
                + self.loss_heading_res(res_of_gt_bin, t['heading_res']),
                depth=self.loss_depth(roi['depth'], t['depth'], roi['depth_log_var']),
            )
        if self.task_weights is None:
            return {f'loss_{task}': raw[task] for task in GUPNET_TASKS}
        unknown = set(self.task_weights) - set(GUPNET_TASKS)
        if unknown:
            raise KeyError(f'{type(self).__name__}: task_weights for unknown tasks {unknown}')
        losses = {
            f'loss_{task}': raw[task] * float(self.task_weights.get(task, 1.0))
            for task in GUPNET_TASKS
        }
        losses.update({f'raw_{task}': raw[task].detach() for task in GUPNET_TASKS})
        return losses

    # ------------------------------------------------------------------ inference
    def predict(
        self, x: tuple[Tensor, ...], batch_data_samples: SampleList, rescale: bool = False
    ) -> list[InstanceData]:
        """Forward and :meth:`predict_by_feat`."""
        metas = [sample.metainfo for sample in batch_data_samples]
        return self.predict_by_feat(*self(x), batch_img_metas=metas, rescale=rescale)

    def predict_by_feat(
        self,
        heatmap: Tensor,
        offset_2d: Tensor,
        size_2d: Tensor,
        feat: Tensor,
        batch_img_metas: list[dict],
        rescale: bool = False,
        cfg: OptConfigType = None,
    ) -> list[InstanceData]:
        """3D boxes from the top-k heatmap peaks of each image.

        Args:
            heatmap, offset_2d, size_2d, feat: the outputs of :meth:`forward`.
            batch_img_metas: metainfo of each image (the network-input camera,
                ``box_type_3d``).
            rescale: unused (3D boxes live in the camera frame, which no resize changes).
            cfg: overrides of ``test_cfg``.

        Returns:
            per image an ``InstanceData`` with ``bboxes_3d`` (``box_type_3d``, KITTI
            bottom-centre origin), ``scores_3d`` (:meth:`~.coder.MoGDEGUPNetCoder.decode_score`)
            and ``labels_3d``, scores above ``score_thr``.
        """
        cfg = dict(self.test_cfg, **(cfg or {}))
        peaks = self.select_peaks(heatmap, offset_2d, size_2d, cfg)
        P = network_input_projection(
            batch_img_metas, heatmap.dtype, heatmap.device, down_ratio=self.stride
        )
        P = P.index_select(0, peaks['batch_idx'])
        roi = self.roi_forward(feat, peaks['batch_idx'], peaks['boxes'], peaks['labels'], P)
        return self.boxes_from_rois(peaks, roi, P, batch_img_metas, cfg['score_thr'])

    def select_peaks(
        self, heatmap: Tensor, offset_2d: Tensor, size_2d: Tensor, cfg: dict
    ) -> dict[str, Tensor]:
        """The ``topk`` heatmap peaks of each image and the 2D box predicted at each.

        Static shapes and flat gathers only, so that the ONNX export traces it as it is.

        Args:
            heatmap: ``(B, num_classes, h, w)`` logits.
            offset_2d, size_2d: ``(B, 2, h, w)`` (cells).
            cfg: ``topk`` and ``local_maximum_kernel``.

        Returns:
            with ``k = min(topk, h w num_classes)`` peaks per image, image-major and by score
            within an image: ``batch_idx`` ``(B k,)`` the image of each peak, ``scores``
            ``(B k,)`` its sigmoid heat, ``labels`` ``(B k,)``, ``cells`` ``(B k, 2)`` int64
            ``(x, y)`` and ``boxes`` ``(B k, 4)`` the 2D box ``(x1, y1, x2, y2)`` (cells).
        """
        bsz, _, h, w = heatmap.shape
        k = min(int(cfg['topk']), h * w * self.num_classes)
        heat = torch.sigmoid(heatmap).clamp(1e-4, 1 - 1e-4)
        heat = get_local_maximum(heat, kernel=cfg['local_maximum_kernel'])
        scores, _, labels, ys, xs = get_topk_from_heatmap(heat, k=k)
        b = torch.arange(bsz, device=heat.device).repeat_interleave(k)
        ys, xs = ys.reshape(-1).long(), xs.reshape(-1).long()
        cells = torch.stack([xs, ys], dim=1)
        flat = ys * w + xs + b * (h * w)  # row of each peak in the (B h w, 2) maps
        off = offset_2d.permute(0, 2, 3, 1).reshape(bsz * h * w, 2).index_select(0, flat)
        size = size_2d.permute(0, 2, 3, 1).reshape(bsz * h * w, 2).index_select(0, flat)
        centre = cells.to(off) + off
        return dict(
            batch_idx=b,
            scores=scores.reshape(-1),
            labels=labels.reshape(-1),
            cells=cells,
            boxes=torch.cat([centre - size / 2, centre + size / 2], dim=1),
        )

    def boxes_from_rois(
        self,
        peaks: dict[str, Tensor],
        roi: dict[str, Tensor],
        cam2img: Tensor,
        batch_img_metas: list[dict],
        score_thr: float,
    ) -> list[InstanceData]:
        """Decode N peaks and their RoI outputs into the 3D boxes of each image.

        Args:
            peaks: ``batch_idx``, ``scores``, ``labels``, ``cells`` of :meth:`select_peaks`.
            roi: ``depth``, ``depth_log_var``, ``offset_3d``, ``size_offset``, ``heading`` of
                :meth:`roi_forward`.
            cam2img: ``(N, 3, 4)`` projection of each peak's input image.
            batch_img_metas: metainfo of each image (``box_type_3d``).
            score_thr: the kept detections score above it.

        Returns:
            per image an ``InstanceData`` (see :meth:`predict_by_feat`).
        """
        labels = peaks['labels']
        centres, dims, yaw = self.bbox_coder.decode(
            labels,
            peaks['cells'],
            roi['offset_3d'],
            roi['depth'],
            roi['size_offset'],
            roi['heading'],
            cam2img,
        )
        scores = self.bbox_coder.decode_score(peaks['scores'], roi['depth_log_var'])
        boxes3d = torch.cat([centres, dims, yaw[:, None]], dim=1)
        results = []
        for i, meta in enumerate(batch_img_metas):
            sel = (peaks['batch_idx'] == i) & (scores > score_thr)
            res = InstanceData()
            res.bboxes_3d = meta['box_type_3d'](boxes3d[sel], box_dim=7, origin=(0.5, 0.5, 0.5))
            res.scores_3d = scores[sel]
            res.labels_3d = labels[sel]
            results.append(res)
        return results
