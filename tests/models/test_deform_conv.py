"""The pure-PyTorch modulated deformable convolution against mmcv's kernel and closed forms.

References: mmcv's ``modulated_deform_conv2d`` (its CPU op, forward and backward) on random
inputs and on real features (an embedded KITTI frame through a DLA-34 stem); ``F.conv2d`` for
zero offsets; a shifted ``F.conv2d`` for integer offsets; a hand-worked bilinear sample.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from data_helpers import EMBEDDED
from mmcv.cnn import ConvModule, build_conv_layer
from mmcv.ops import ModulatedDeformConv2dPack
from mmcv.ops import modulated_deform_conv2d as mmcv_dcn

from mogde_plugin.models.layers import MoGDEDCNv2, modulated_deform_conv2d, use_pure_dcn
from mogde_plugin.models.layers.deform_conv import bilinear_gather

#: largest |ours - mmcv| in float64 (both sum the same products in another order)
TOL_F64 = 1e-10
#: largest |ours - mmcv| / max |mmcv| in float32 (forward and every gradient)
TOL_F32_REL = 1e-5

# (C, O, kernel, stride, padding, dilation, groups, deform_groups, H, W)
CASES = [
    (4, 6, 3, 1, 1, 1, 1, 1, 5, 7),
    (4, 6, 3, 2, 2, 2, 2, 2, 9, 8),
    (6, 4, (3, 1), 1, (1, 0), 1, 1, 3, 6, 5),
    (2, 3, 1, 1, 0, 1, 1, 1, 4, 4),
]


def _inputs(case, dtype, gen):
    C, O, k, s, p, d, g, dg, H, W = case
    kh, kw = (k, k) if isinstance(k, int) else k
    ph, pw = (p, p) if isinstance(p, int) else p
    Ho = (H + 2 * ph - d * (kh - 1) - 1) // s + 1
    Wo = (W + 2 * pw - d * (kw - 1) - 1) // s + 1
    K = kh * kw

    def t(*shape, scale=1.0, uniform=False):
        v = torch.rand(*shape, generator=gen) if uniform else torch.randn(*shape, generator=gen)
        return (scale * v).to(dtype).requires_grad_()

    # offsets of a few pixels: many samples fall between pixels, some outside the map
    return dict(
        x=t(2, C, H, W),
        offset=t(2, 2 * dg * K, Ho, Wo, scale=2.5),
        mask=t(2, dg * K, Ho, Wo, uniform=True),
        weight=t(O, C // g, kh, kw),
        bias=t(O),
    ), dict(stride=s, padding=p, dilation=d, groups=g, deform_groups=dg)


def _forward_and_grads(fn, tensors, args, out_grad=None):
    leaves = {k: v.detach().clone().requires_grad_() for k, v in tensors.items()}
    out = fn(
        leaves['x'],
        leaves['offset'],
        leaves['mask'],
        leaves['weight'],
        leaves['bias'],
        args['stride'],
        args['padding'],
        args['dilation'],
        args['groups'],
        args['deform_groups'],
    )
    if out_grad is None:
        out_grad = torch.randn(out.shape, generator=torch.Generator().manual_seed(1))
    out.backward(out_grad.to(out.dtype))
    return out.detach(), {k: v.grad for k, v in leaves.items()}


@pytest.mark.parametrize('case', CASES, ids=str)
@pytest.mark.parametrize('dtype', [torch.float64, torch.float32], ids=str)
def test_matches_mmcv_forward_and_gradients(case, dtype) -> None:
    tensors, args = _inputs(case, dtype, torch.Generator().manual_seed(0))
    ref, ref_grads = _forward_and_grads(mmcv_dcn, tensors, args)
    out, grads = _forward_and_grads(modulated_deform_conv2d, tensors, args)
    assert out.shape == ref.shape
    for name, a, b in [('output', out, ref)] + [(k, grads[k], ref_grads[k]) for k in ref_grads]:
        err = float((a.double() - b.double()).abs().max())
        if dtype == torch.float64:
            assert err < TOL_F64, f'{name}: {err}'
        else:
            assert err < TOL_F32_REL * float(b.abs().max()), f'{name}: {err}'


def test_zero_offsets_are_a_convolution() -> None:
    gen = torch.Generator().manual_seed(2)
    x = torch.randn(2, 4, 6, 7, generator=gen, dtype=torch.float64)
    w = torch.randn(6, 2, 3, 3, generator=gen, dtype=torch.float64)
    b = torch.randn(6, generator=gen, dtype=torch.float64)
    Ho, Wo = 3, 4  # stride 2, padding 1
    out = modulated_deform_conv2d(
        x,
        x.new_zeros(2, 18, Ho, Wo),
        x.new_ones(2, 9, Ho, Wo),
        w,
        b,
        stride=2,
        padding=1,
        groups=2,
    )
    torch.testing.assert_close(out, F.conv2d(x, w, b, stride=2, padding=1, groups=2))


def test_integer_offsets_shift_the_input() -> None:
    # every kernel point moved by (dy, dx) = (1, -2): output (r, c) reads x[r + i, c + j - 3]
    # (kernel point (i, j), padding 1), a plain convolution of x padded by 3 columns on the
    # left, 2 rows at the bottom and cropped by 1 column on the right; scaled by the mask 0.5
    gen = torch.Generator().manual_seed(3)
    x = torch.randn(1, 3, 6, 8, generator=gen, dtype=torch.float64)
    w = torch.randn(2, 3, 3, 3, generator=gen, dtype=torch.float64)
    offset = torch.zeros(1, 18, 6, 8, dtype=torch.float64)
    offset[:, 0::2], offset[:, 1::2] = 1.0, -2.0
    mask = torch.full((1, 9, 6, 8), 0.5, dtype=torch.float64)
    out = modulated_deform_conv2d(x, offset, mask, w, padding=1)
    torch.testing.assert_close(out, 0.5 * F.conv2d(F.pad(x, (3, -1, 0, 2)), w))


def test_bilinear_gather_by_hand() -> None:
    x = torch.tensor([[1.0, 2.0], [3.0, 5.0]])[None, None]  # rows (1, 2), (3, 5)
    py = torch.tensor([[0.25, 0.5, -0.5, 1.0, 1.5, -1.0]])
    px = torch.tensor([[0.5, 0.0, 0.0, 1.0, 1.0, 0.5]])
    got = bilinear_gather(x, py, px)[0, :, 0]
    want = [
        0.75 * 1.5 + 0.25 * 4.0,  # between the two rows' midpoints 1.5 and 4
        2.0,  # halfway down the first column: (1 + 3) / 2
        0.5,  # half a pixel above the map: half of row 0's 1
        5.0,  # on the pixel (1, 1)
        2.5,  # half a pixel below (1, 1): half of 5
        0.0,  # a whole pixel above: every corner outside
    ]
    torch.testing.assert_close(got, torch.tensor(want))


def _dla34_stem_features() -> torch.Tensor:
    """An embedded KITTI frame at 160x48 through a DLA-34 stem: ``(1, 32, 24, 80)``."""
    from mmdet3d.models.backbones import DLANet

    img = cv2.imread(str(EMBEDDED / 'training' / 'image_2' / '000008.png'))[..., ::-1]
    img = cv2.resize(np.ascontiguousarray(img), (160, 48), interpolation=cv2.INTER_AREA)
    mean, std = np.array([123.675, 116.28, 103.53]), np.array([58.395, 57.12, 57.375])
    x = torch.as_tensor(((img - mean) / std).transpose(2, 0, 1)[None], dtype=torch.float32)
    torch.manual_seed(0)
    dla = DLANet(depth=34, in_channels=3, norm_cfg=dict(type='GN', num_groups=32))
    dla.init_weights()
    with torch.no_grad():
        return dla.level1(dla.level0(dla.base_layer(x)))


def test_matches_mmcv_on_real_features() -> None:
    feats = _dla34_stem_features()
    assert feats.shape == (1, 32, 24, 80) and feats.std() > 0.1
    torch.manual_seed(1)
    layer = ModulatedDeformConv2dPack(32, 16, 3, padding=1)
    with torch.no_grad():  # offsets of about a pixel from the features, masks around 0.5
        layer.conv_offset.weight.normal_(0, 0.05)
        offset_mask = layer.conv_offset(feats)
    o1, o2, m = torch.chunk(offset_mask, 3, dim=1)
    offset, mask = torch.cat((o1, o2), 1), torch.sigmoid(m)
    assert 0.3 < float(offset.abs().mean()) < 5
    tensors = dict(x=feats, offset=offset, mask=mask, weight=layer.weight, bias=layer.bias)
    args = dict(stride=1, padding=1, dilation=1, groups=1, deform_groups=1)
    ref, ref_grads = _forward_and_grads(mmcv_dcn, tensors, args)
    out, grads = _forward_and_grads(modulated_deform_conv2d, tensors, args)
    for name, a, b in [('output', out, ref)] + [(k, grads[k], ref_grads[k]) for k in ref_grads]:
        err = float((a - b).abs().max())
        assert err < TOL_F32_REL * float(b.abs().max()), f'{name}: {err}'

    # the layer itself, with the checkpoint of the mmcv layer loaded unchanged
    ours = MoGDEDCNv2(32, 16, 3, padding=1)
    assert list(ours.state_dict()) == list(layer.state_dict())
    ours.load_state_dict(layer.state_dict(), strict=True)
    with torch.no_grad():
        got, want = ours(feats), layer(feats)
    assert float((got - want).abs().max()) < TOL_F32_REL * float(want.abs().max())


def test_registered_conv_layer_and_swap() -> None:
    layer = build_conv_layer(dict(type='MoGDEDCNv2'), 4, 5, 3, padding=1)
    assert type(layer) is MoGDEDCNv2

    torch.manual_seed(0)
    model = torch.nn.Sequential(
        ConvModule(4, 8, 3, padding=1, conv_cfg=dict(type='DCNv2'), norm_cfg=None),
        ConvModule(8, 8, 3, stride=2, padding=2, dilation=2, conv_cfg=dict(type='DCNv2')),
    ).eval()
    for m in model.modules():
        if isinstance(m, ModulatedDeformConv2dPack):
            with torch.no_grad():
                m.conv_offset.weight.normal_(0, 0.1)
    x = torch.randn(1, 4, 9, 11)
    with torch.no_grad():
        want = model(x)
    weights = [m.weight for m in model.modules() if isinstance(m, ModulatedDeformConv2dPack)]
    assert use_pure_dcn(model) == 2
    swapped = [m for m in model.modules() if isinstance(m, ModulatedDeformConv2dPack)]
    assert [type(m) for m in swapped] == [MoGDEDCNv2, MoGDEDCNv2]
    assert all(m.weight is w for m, w in zip(swapped, weights))  # shared, not copied
    assert swapped[1].stride == (2, 2) and swapped[1].dilation == (2, 2)
    assert not swapped[0].training
    with torch.no_grad():
        torch.testing.assert_close(model(x), want, rtol=1e-5, atol=1e-5)
    assert use_pure_dcn(model) == 0


def test_exports_to_standard_onnx(tmp_path) -> None:
    onnx = pytest.importorskip('onnx', reason='onnx is not installed (pip install -e .[onnx])')
    ort = pytest.importorskip(
        'onnxruntime', reason='onnxruntime is not installed (pip install -e .[onnx])'
    )
    torch.manual_seed(0)
    layer = ModulatedDeformConv2dPack(8, 6, 3, stride=2, padding=1, deform_groups=2).eval()
    with torch.no_grad():
        layer.conv_offset.weight.normal_(0, 0.2)
    ours = MoGDEDCNv2(8, 6, 3, stride=2, padding=1, deform_groups=2).eval()
    ours.load_state_dict(layer.state_dict())
    x = torch.randn(1, 8, 11, 13)
    torch.onnx.export(
        ours, (x,), str(tmp_path / 'dcn.onnx'), dynamo=False, opset_version=13, input_names=['x']
    )
    kinds = {(n.domain, n.op_type) for n in onnx.load(str(tmp_path / 'dcn.onnx')).graph.node}
    assert {d for d, _ in kinds} <= {'', 'ai.onnx'}, kinds
    sess = ort.InferenceSession(str(tmp_path / 'dcn.onnx'), providers=['CPUExecutionProvider'])
    (got,) = sess.run(None, {'x': x.numpy()})
    with torch.no_grad():
        want = layer(x).numpy()
    assert np.abs(got - want).max() < TOL_F32_REL * np.abs(want).max()
