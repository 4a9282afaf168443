"""ONNX export: onnxruntime on CPU against PyTorch on a real KITTI frame, for every core (SMOKE,
GUPNet, M3D-RPN, MonoPair) and for SMOKE's full config with deformable convolutions.

Parity is the largest absolute difference of each raw output (stated in TOLERANCES and
asserted); the wrapper itself is checked against the detector's own forward and predictions,
and the boxes decoded in Python from onnxruntime's outputs against the detector's own. The
DCN model's reference is mmcv's DCNv2 kernel; its graph holds standard ONNX operators only.
The symbolics are checked against numpy. Skips, with the reason, only when onnx / onnxruntime
are not installed (``pip install -e .[onnx]``).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from data_helpers import EMBEDDED

onnx = pytest.importorskip('onnx', reason='onnx is not installed (pip install -e .[onnx])')
ort = pytest.importorskip(
    'onnxruntime', reason='onnxruntime is not installed (pip install -e .[onnx])'
)

from mmcv.ops import ModulatedDeformConv2dPack  # noqa: E402
from mmengine import Config  # noqa: E402

from mogde_plugin.deployment import (  # noqa: E402
    MoGDEOnnxWrapper,
    export_onnx,
    max_abs_differences,
    predict_from_raw,
    register_onnx_symbolics,
    run_onnxruntime,
)
from mogde_plugin.utils.data_paths import repo_root  # noqa: E402
from mogde_plugin.visualization import build_detector, load_camera, prepare_sample  # noqa: E402

FRAME = EMBEDDED / 'training'
CONFIGS = {
    'smoke': 'projects/SMOKE/configs/'
    'mogde-smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py',
    'gupnet': 'projects/GUPNet/configs/'
    'mogde-gupnet_dla34_dlaneck-nodcn_bn_1xb2-2e_kitti-mini-cpu.py',
    'm3drpn': 'projects/M3DRPN/configs/'
    'mogde-m3drpn_dla34_dlaneck-s16_gn-all_1xb2-2e_kitti-mini-cpu.py',
    'monopair': 'projects/MonoPair/configs/'
    'mogde-monopair_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py',
    # the full config: DLANeck with mmcv's DCNv2, exported through MoGDEDCNv2
    'smoke-dcn': 'projects/SMOKE/configs/mogde-smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d.py',
}
#: network input (W, H) of the test where it is smaller than the config's (multiples of 32)
INPUT_SIZES = {'m3drpn': (320, 96), 'smoke-dcn': (192, 64)}
#: the head of each core's output tuple, as the detector's own ``_forward`` gives it
FIRST_OUTPUT = {
    'smoke': lambda own: own[0][0],
    'gupnet': lambda own: own[0],
    'm3drpn': lambda own: own[0],
    'monopair': lambda own: own[0]['heatmap'],
    'smoke-dcn': lambda own: own[0][0],
}
# Largest |onnxruntime - pytorch| allowed per output (float32 graphs; measured values are in
# docs/reports/onnx.md). Integer outputs (top-k indices) must be identical.
TOLERANCES = dict(
    cls_score=1e-4,
    bbox_pred=2e-3,
    heatmap=1e-4,
    offset_2d=1e-4,
    size_2d=1e-4,
    topk_scores=1e-5,
    topk_labels=0.0,
    topk_cells=0.0,
    topk_boxes=1e-4,
    depth=1e-3,
    depth_log_var=1e-4,
    offset_3d=1e-4,
    size_offset=1e-4,
    h3d_log_var=1e-4,
    heading=1e-4,
    ground_depth=1e-6,
    pitch=1e-4,
    roll=1e-4,
)
# The cores exported since, by core (GDE outputs as above; an output named by two cores,
# e.g. ``depth``, has each core's own). MonoPair's pairs, pair mask and labels are integers.
CORE_TOLERANCES = dict(
    m3drpn=dict(cls_logits=1e-4, deltas=1e-4),
    monopair=dict(
        heatmap=1e-4,
        offset_2d=1e-4,
        size_2d=1e-4,
        offset_3d=1e-4,
        depth=1e-4,
        size_3d=1e-4,
        heading=1e-4,
        pair_heatmap=1e-4,
        pair_offset=1e-4,
        scores=1e-5,
        labels=0.0,
        boxes_3d=1e-4,
        centers_init=1e-4,
        centers_3d=1e-4,
        bboxes_2d=1e-3,
        pairs=0.0,
        pair_mask=0.0,
    ),
)


def _tolerance(core: str, name: str) -> float:
    return CORE_TOLERANCES.get(core, {}).get(name, TOLERANCES.get(name))


def _config(core: str) -> Config:
    cfg = Config.fromfile(str(repo_root() / CONFIGS[core]))
    cfg.model.backbone.init_cfg = None  # random weights (the full config names ImageNet's)
    size = INPUT_SIZES.get(core)
    if size is not None:
        for p in cfg.test_dataloader.dataset.pipeline:
            if p['type'] == 'MoGDEResize3D':
                p['scale'] = size
            elif p['type'] == 'MoGDEAffineResize':
                p['img_scale'] = size
    return cfg


def _model_and_inputs(core: str):
    torch.manual_seed(0)
    model = build_detector(_config(core))
    with torch.no_grad():  # a pose head that predicts a non-nominal pose: the pose path counts
        model.gde.pose_head.out.weight.normal_(0, 0.01)
        for m in model.modules():  # DCNs that sample off the grid (mmcv starts them at 0)
            if isinstance(m, ModulatedDeformConv2dPack):
                m.conv_offset.weight.normal_(0, 0.01)
    if core == 'gupnet':
        # random weights put the heat of all cells within 1e-4: past the 10th peak neighbours
        # in the ranking come closer than the two runtimes' float32 differences (exact ties by
        # the 50th), where the order of the top-k is not defined. Every peak is decoded
        # (score_thr -1), so that the boxes decoded from onnxruntime's outputs are compared.
        model.bbox_head.test_cfg.update(topk=10, score_thr=-1.0)
    data = prepare_sample(
        model, FRAME / 'image_2' / '000008.png', load_camera(FRAME / 'calib' / '000008.txt')
    )
    meta = data['data_samples'][0].metainfo
    cam2img = torch.as_tensor(meta['input_cam2img'])[None, :3].float()
    return model, data, cam2img


@pytest.mark.parametrize('core', list(CONFIGS))
def test_onnxruntime_matches_pytorch(core: str, tmp_path) -> None:
    model, data, cam2img = _model_and_inputs(core)
    img = data['inputs']['imgs']
    wrapper = MoGDEOnnxWrapper(model).eval()
    with torch.no_grad():
        ref = wrapper(img, cam2img)
        own = model._forward(data['inputs'], data['data_samples'])
        sample = model.predict(data['inputs'], data['data_samples'])[0]
    # the wrapper is the detector's network: same head outputs, same pose
    torch.testing.assert_close(ref[0], FIRST_OUTPUT[core](own), rtol=1e-5, atol=1e-6)
    assert abs(float(ref[-2]) - sample.pred_ground_pose['pitch']) < 1e-5
    assert abs(float(ref[-2])) > 0.05  # the perturbed pose head moved the pose

    names = export_onnx(model, tmp_path / 'model.onnx', img, cam2img)
    out = run_onnxruntime(tmp_path / 'model.onnx', img, cam2img)
    diffs = max_abs_differences(names, out, ref)
    too_big = {n: d for n, d in diffs.items() if d > _tolerance(core, n)}
    assert not too_big, f'onnxruntime differs from pytorch: {too_big} (all: {diffs})'

    # decoding in Python from the onnxruntime outputs gives the detector's own boxes
    metas = [data['data_samples'][0].metainfo]
    boxes = predict_from_raw(model, out, metas)[0]
    want = sample.pred_instances_3d
    assert len(boxes.bboxes_3d) == len(want.bboxes_3d)
    torch.testing.assert_close(boxes.bboxes_3d.tensor, want.bboxes_3d.tensor, rtol=1e-3, atol=2e-3)
    torch.testing.assert_close(boxes.scores_3d, want.scores_3d, rtol=1e-4, atol=1e-5)

    graph = onnx.load(str(tmp_path / 'model.onnx')).graph
    assert {n.domain for n in graph.node} <= {'', 'ai.onnx'}, 'a custom operator was exported'
    if core == 'smoke-dcn':
        # the neck's 16 DCNv2 are mmcv's, before and after: the export used a copy
        dcns = [m for m in model.modules() if isinstance(m, ModulatedDeformConv2dPack)]
        assert len(dcns) == 16 and all(type(m) is ModulatedDeformConv2dPack for m in dcns)
    if core == 'monopair':  # the pair adjustment took part: pairs used, locations moved
        named = dict(zip(names, ref))
        assert named['pair_mask'].sum() >= 5
        assert float((named['centers_3d'] - named['centers_init']).abs().max()) > 0.05


def test_symbolics_against_numpy(tmp_path) -> None:
    class Ops(torch.nn.Module):
        def forward(self, A: torch.Tensor, b: torch.Tensor, x: torch.Tensor):
            n = -(-x.shape[1] // 8)  # block count as the window attention computes it
            return (
                torch.linalg.solve(A, b[..., None])[..., 0],
                torch.hypot(x, 2 * x),
                torch.logaddexp(x, 30 * x),
                torch.rad2deg(x),
                x.reshape(n, -1),
            )

    gen = np.random.default_rng(0)
    A = (gen.normal(size=(5, 3, 3)) + 3 * np.eye(3)).astype(np.float32)
    b = gen.normal(size=(5, 3)).astype(np.float32)
    x = gen.normal(size=(4, 6)).astype(np.float32)
    register_onnx_symbolics()
    torch.onnx.export(
        Ops(),
        tuple(torch.as_tensor(v) for v in (A, b, x)),
        str(tmp_path / 'ops.onnx'),
        dynamo=False,
        opset_version=17,
        input_names=['A', 'b', 'x'],
    )
    sess = ort.InferenceSession(str(tmp_path / 'ops.onnx'), providers=['CPUExecutionProvider'])
    solve, hyp, lae, deg, blocks = sess.run(None, {'A': A, 'b': b, 'x': x})
    np.testing.assert_allclose(
        solve,
        np.linalg.solve(A.astype(np.float64), b[..., None].astype(np.float64))[..., 0],
        rtol=1e-4,
        atol=1e-5,
    )
    np.testing.assert_allclose(hyp, np.hypot(x, 2 * x), rtol=1e-6)
    np.testing.assert_allclose(
        lae, np.logaddexp(x.astype(np.float64), 30 * x.astype(np.float64)), rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(deg, np.degrees(x), rtol=1e-6)
    assert blocks.shape == (1, 24)  # ceil(6 / 8) = 1; a truncating floor_divide gave 0


def test_solve_index_add_eye_atan2_triu_against_numpy(tmp_path) -> None:
    class Ops(torch.nn.Module):
        def forward(self, A, B, A32, b32, y, x, h, index, v, keep):
            # rows / columns kept: a size the exporter cannot know statically
            kept = torch.nonzero(keep)[:, 0]
            n = kept.shape[0]
            return (
                torch.linalg.solve(A[:, kept][:, :, kept], B[:, kept]),  # (2, n, n) float64
                torch.linalg.solve(A32, b32),  # (3, 5, 5) float32, a vector right-hand side
                torch.atan2(y, x),  # float64
                h.index_add(0, index, v),  # repeated indices add up
                torch.eye(n, dtype=torch.bool),
                torch.triu_indices(n, n, offset=1),
            )

    gen = np.random.default_rng(1)
    A = gen.normal(size=(2, 8, 8))
    A[0, 0, 0] = 0.0  # needs a row swap
    B = gen.normal(size=(2, 8, 2))
    keep = np.array([1, 1, 0, 1, 1, 1, 0, 1], dtype=bool)  # 6 of 8
    A32 = gen.normal(size=(3, 5, 5)).astype(np.float32) + 2 * np.eye(5, dtype=np.float32)
    b32 = gen.normal(size=(3, 5)).astype(np.float32)
    y, x = gen.normal(size=(2, 9))  # all four quadrants
    h = gen.normal(size=(4, 3))
    index = np.array([0, 1, 1, 3, 0, 0])
    v = gen.normal(size=(6, 3))
    inputs = (A, B, A32, b32, y, x, h, index, v, keep)
    names = ['A', 'B', 'A32', 'b32', 'y', 'x', 'h', 'index', 'v', 'keep']
    register_onnx_symbolics()
    torch.onnx.export(
        Ops(),
        tuple(torch.as_tensor(a) for a in inputs),
        str(tmp_path / 'ops.onnx'),
        dynamo=False,
        opset_version=17,
        input_names=names,
    )
    sess = ort.InferenceSession(str(tmp_path / 'ops.onnx'), providers=['CPUExecutionProvider'])
    solve, solve32, angle, added, eye, triu = sess.run(None, dict(zip(names, inputs)))
    sub = np.ix_(range(2), keep, keep)
    np.testing.assert_allclose(solve, np.linalg.solve(A[sub], B[:, keep]), rtol=1e-10, atol=1e-12)
    want32 = np.linalg.solve(A32.astype(np.float64), b32[..., None].astype(np.float64))[..., 0]
    np.testing.assert_allclose(solve32, want32, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(angle, np.arctan2(y, x), rtol=1e-6, atol=1e-7)  # float32 atan
    want = h.copy()
    np.add.at(want, index, v)
    np.testing.assert_allclose(added, want, rtol=1e-12)
    assert eye.dtype == bool and (eye == np.eye(6, dtype=bool)).all()
    np.testing.assert_array_equal(triu, np.stack(np.triu_indices(6, k=1)))


def test_gt_pose_source_cannot_be_exported() -> None:
    model, _, _ = _model_and_inputs('smoke')
    model.gde.pose_source = 'gt'
    with pytest.raises(ValueError, match="'gt'"):
        MoGDEOnnxWrapper(model)
