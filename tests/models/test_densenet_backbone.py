"""M3D-RPN's DenseNet-121 backbone against references built from the architecture's numbers.

References: DenseNet-121's hyper-parameters (growth 32, bottleneck 4 x growth, blocks
(6, 12, 24, 16), 64 initial features, compression 0.5) give torchvision's key layout and the
parameter count in closed form; a functional forward written from a state dict (dilated 3x3
convs as zero-stuffed 5x5 kernels) gives the feature maps.
"""

from __future__ import annotations

import re
from unittest import mock

import pytest
import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from torch import Tensor, nn

from mogde_plugin.models.backbones.densenet import MoGDEDenseNet121

GROWTH, BOTTLENECK, BLOCKS, INIT, NUM_CLASSES = 32, 4 * 32, (6, 12, 24, 16), 64, 1000
BN_KEYS = ('weight', 'bias', 'running_mean', 'running_var', 'num_batches_tracked')


def _block_input_channels() -> list[int]:
    """Input channels of dense blocks 1..4: 64, then half of each previous block's output."""
    channels, out = INIT, []
    for n in BLOCKS:
        out.append(channels)
        channels = (channels + n * GROWTH) // 2
    return out


def _expected_parameter_count() -> int:
    """Closed form: a dense layer reading c channels has 2c (BN) + 128c (1x1 conv) + 2 * 128
    (BN) + 128 * 32 * 9 (3x3 conv) parameters; a transition reading c has 2c + c * c / 2."""
    total = 3 * INIT * 7 * 7 + 2 * INIT  # conv0, norm0
    for b, (c0, n) in enumerate(zip(_block_input_channels(), BLOCKS)):
        total += sum(
            130 * (c0 + i * GROWTH) + 2 * BOTTLENECK + BOTTLENECK * GROWTH * 9 for i in range(n)
        )
        c_out = c0 + n * GROWTH
        total += 2 * c_out + (c_out * c_out // 2 if b < 3 else 0)  # transition, or norm5
    return total


def _torchvision_layout(legacy: bool = False) -> dict[str, tuple[int, ...]]:
    """Key -> shape of torchvision's ``densenet121()`` state dict, classifier included.

    ``legacy``: the layout of torchvision's published file (``norm.1`` for ``norm1`` ...,
    no ``num_batches_tracked``)."""
    layout: dict[str, tuple[int, ...]] = {}

    def bn(name: str, c: int) -> None:
        for k in BN_KEYS if not legacy else BN_KEYS[:4]:
            layout[f'{name}.{k}'] = () if k == 'num_batches_tracked' else (c,)

    layout['features.conv0.weight'] = (INIT, 3, 7, 7)
    bn('features.norm0', INIT)
    for b, (c0, n) in enumerate(zip(_block_input_channels(), BLOCKS), start=1):
        for i in range(n):
            c, sep = c0 + i * GROWTH, '.' if legacy else ''
            pre = f'features.denseblock{b}.denselayer{i + 1}.'
            bn(f'{pre}norm{sep}1', c)
            layout[f'{pre}conv{sep}1.weight'] = (BOTTLENECK, c, 1, 1)
            bn(f'{pre}norm{sep}2', BOTTLENECK)
            layout[f'{pre}conv{sep}2.weight'] = (GROWTH, BOTTLENECK, 3, 3)
        c_out = c0 + n * GROWTH
        if b < 4:
            bn(f'features.transition{b}.norm', c_out)
            layout[f'features.transition{b}.conv.weight'] = (c_out // 2, c_out, 1, 1)
    bn('features.norm5', 1024)
    layout['classifier.weight'] = (NUM_CLASSES, 1024)
    layout['classifier.bias'] = (NUM_CLASSES,)
    return layout


def _random_state_dict(legacy: bool = False, seed: int = 0) -> dict[str, Tensor]:
    """A random tensor per key of the layout (BN variances positive, counters integers)."""
    g = torch.Generator().manual_seed(seed)
    sd = {}
    for key, shape in _torchvision_layout(legacy).items():
        if key.endswith('num_batches_tracked'):
            sd[key] = torch.tensor(7)
        elif key.endswith('running_var'):
            sd[key] = torch.rand(shape, generator=g) + 0.5
        else:
            sd[key] = torch.randn(shape, generator=g) * 0.1
    return sd


def _modern_key(key: str) -> str:
    return re.sub(r'(denselayer\d+\.(?:norm|conv))\.([12])\.', r'\1\2.', key)


def _reference_forward(sd: dict[str, Tensor], x: Tensor, dilate: bool) -> list[Tensor]:
    """Eval-mode DenseNet-121 features written from the state dict: the 4 stage outputs."""

    def bn(name: str, t: Tensor) -> Tensor:
        mean, var = sd[f'{name}.running_mean'], sd[f'{name}.running_var']
        return F.batch_norm(t, mean, var, sd[f'{name}.weight'], sd[f'{name}.bias'], eps=1e-5)

    def conv3x3(t: Tensor, w: Tensor, dilation: int) -> Tensor:
        if dilation == 1:
            return F.conv2d(t, w, padding=1)
        stuffed = w.new_zeros(w.shape[0], w.shape[1], 5, 5)
        stuffed[:, :, ::2, ::2] = w  # a 3x3 kernel with holes of 1 = a dilation of 2
        return F.conv2d(t, stuffed, padding=2)

    t = F.conv2d(x, sd['features.conv0.weight'], stride=2, padding=3)
    t = F.max_pool2d(F.relu(bn('features.norm0', t)), 3, stride=2, padding=1)
    stages = []
    for b, n in enumerate(BLOCKS, start=1):
        for i in range(1, n + 1):
            pre = f'features.denseblock{b}.denselayer{i}.'
            h = F.conv2d(F.relu(bn(pre + 'norm1', t)), sd[pre + 'conv1.weight'])
            h = conv3x3(
                F.relu(bn(pre + 'norm2', h)),
                sd[pre + 'conv2.weight'],
                2 if dilate and b == 4 else 1,
            )
            t = torch.cat([t, h], 1)
        if b < 4:
            stages.append(t)
            t = F.conv2d(
                F.relu(bn(f'features.transition{b}.norm', t)),
                sd[f'features.transition{b}.conv.weight'],
            )
            if not (dilate and b == 3):
                t = F.avg_pool2d(t, 2, stride=2)
    stages.append(bn('features.norm5', t))
    return stages


def _build(**kwargs) -> MoGDEDenseNet121:
    return MODELS.build(dict(type='MoGDEDenseNet121', **kwargs))


def test_parameter_count_is_densenet121_features() -> None:
    expected = _expected_parameter_count()
    assert expected == 6_953_856  # torchvision's densenet121 (7,978,856) minus its classifier
    for dilate in (True, False):
        model = _build(dilate_last_block=dilate)
        assert sum(p.numel() for p in model.parameters()) == expected


def test_state_dict_has_torchvision_names_and_shapes() -> None:
    layout = _torchvision_layout()
    expected = {k: v for k, v in layout.items() if not k.startswith('classifier.')}
    got = {k: tuple(v.shape) for k, v in _build().state_dict().items()}
    assert got == expected


@pytest.mark.parametrize(
    'dilate,last_hw', [(True, (6, 20)), (False, (3, 10))], ids=['stride16', 'stride32']
)
def test_stage_strides_and_channels(dilate: bool, last_hw: tuple[int, int]) -> None:
    model = _build(dilate_last_block=dilate, out_indices=(0, 1, 2, 3)).eval()
    with torch.no_grad():
        outs = model(torch.randn(1, 3, 96, 320))
    # 96x320 at strides 4, 8, 16, then 16 (dilated) or 32
    expected = [(256, 24, 80), (512, 12, 40), (1024, 6, 20), (1024, *last_hw)]
    assert [tuple(o.shape[1:]) for o in outs] == expected
    assert model.out_channels == tuple(c for c, _, _ in expected)
    with torch.no_grad():
        (last,) = _build(dilate_last_block=dilate).eval()(torch.randn(2, 3, 96, 320))
    assert last.shape == (2, 1024, *last_hw)


def test_block4_convs_are_dilated_and_keep_the_size() -> None:
    model = _build(out_indices=(2, 3)).eval()
    for b, n in enumerate(BLOCKS, start=1):
        block = getattr(model.features, f'denseblock{b}')
        for i in range(1, n + 1):
            conv2 = getattr(block, f'denselayer{i}').conv2
            d = 2 if b == 4 else 1
            assert (conv2.dilation, conv2.padding, conv2.stride) == ((d, d), (d, d), (1, 1))
    assert not hasattr(model.features.transition3, 'pool')
    assert hasattr(model.features.transition2, 'pool')
    plain = _build(dilate_last_block=False).features
    assert plain.denseblock4.denselayer16.conv2.dilation == (1, 1)
    assert isinstance(plain.transition3.pool, nn.AvgPool2d)

    sizes: list[tuple[int, ...]] = []
    model.features.denseblock4.register_forward_hook(
        lambda m, args, out: sizes.extend([tuple(args[0].shape[2:]), tuple(out.shape[2:])])
    )
    with torch.no_grad():
        block3, block4 = model(torch.randn(1, 3, 64, 96))
    assert sizes == [(4, 6), (4, 6)]  # block 4 input and output at stride 16
    assert block3.shape[2:] == block4.shape[2:] == (4, 6)


@pytest.mark.parametrize('dilate', [True, False], ids=['dilated', 'plain'])
def test_forward_matches_functional_reference(dilate: bool) -> None:
    sd = {k: v.double() if v.is_floating_point() else v for k, v in _random_state_dict().items()}
    model = _build(dilate_last_block=dilate, out_indices=(0, 1, 2, 3)).double().eval()
    model.load_state_dict(sd, strict=True)
    x = torch.randn(1, 3, 64, 96, dtype=torch.float64)
    with torch.no_grad():
        outs = model(x)
    refs = _reference_forward(sd, x, dilate)
    for out, ref in zip(outs, refs, strict=True):
        torch.testing.assert_close(out, ref, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize('legacy', [False, True], ids=['torchvision-module', 'published-file'])
@pytest.mark.parametrize('wrapped', [False, True], ids=['plain', 'state_dict-key'])
def test_pretrained_init_loads_a_torchvision_checkpoint(
    tmp_path, legacy: bool, wrapped: bool
) -> None:
    sd = _random_state_dict(legacy=legacy, seed=1)
    path = tmp_path / 'densenet121.pth'
    torch.save(dict(state_dict=sd) if wrapped else sd, path)
    model = _build(init_cfg=dict(type='Pretrained', checkpoint=str(path)))
    with mock.patch('mmengine.runner.checkpoint.print_log') as log:
        model.init_weights()
    messages = ' '.join(str(c.args[0]) for c in log.call_args_list)
    assert 'do not match' not in messages, messages

    loaded = model.state_dict()
    expected = {_modern_key(k): v for k, v in sd.items() if not k.startswith('classifier.')}
    assert set(loaded) - set(expected) <= {k for k in loaded if k.endswith('num_batches_tracked')}
    for key, value in expected.items():
        torch.testing.assert_close(loaded[key], value, rtol=0, atol=0, msg=key)
    # torch's strict loading accepts the same file (nothing missing or unexpected)
    _build().load_state_dict(torch.load(path)['state_dict'] if wrapped else torch.load(path))


def test_pretrained_prefix_reads_a_detector_checkpoint(tmp_path) -> None:
    sd = _random_state_dict(seed=2)
    detector = {f'backbone.{k}': v for k, v in sd.items() if not k.startswith('classifier.')}
    detector['bbox_head.conv.weight'] = torch.zeros(3)
    path = tmp_path / 'detector.pth'
    torch.save(dict(state_dict=detector), path)
    model = _build(init_cfg=dict(type='Pretrained', checkpoint=str(path), prefix='backbone.'))
    model.init_weights()
    torch.testing.assert_close(model.features.norm5.running_var, sd['features.norm5.running_var'])
    w = model.features.denseblock4.denselayer16.conv2.weight
    torch.testing.assert_close(w, sd['features.denseblock4.denselayer16.conv2.weight'])


def _bn_training(module: nn.Module) -> set[bool]:
    return {m.training for m in module.modules() if isinstance(m, nn.BatchNorm2d)}


@pytest.mark.parametrize('frozen', [0, 2, 4])
def test_frozen_stages(frozen: int) -> None:
    model = _build(frozen_stages=frozen).train()
    f = model.features
    stages: list[list[nn.Module]] = [[f.conv0, f.norm0]]
    for b in range(1, 5):
        stages.append([getattr(f, f'denseblock{b}')])
        stages[-1] += [getattr(f, f'transition{b - 1}')] if b > 1 else []
    stages[4].append(f.norm5)
    for s, modules in enumerate(stages):
        for m in modules:
            assert all(p.requires_grad == (s > frozen) for p in m.parameters())
            assert _bn_training(m) <= {s > frozen}


def test_norm_eval_keeps_batch_norms_frozen() -> None:
    model = _build(norm_eval=True).train()
    assert _bn_training(model) == {False}
    assert all(p.requires_grad for p in model.parameters())
    model.eval().train()
    assert _bn_training(model) == {False}


@pytest.mark.parametrize(
    'kwargs', [dict(out_indices=()), dict(out_indices=(4,)), dict(frozen_stages=5)]
)
def test_invalid_arguments_are_rejected(kwargs: dict) -> None:
    with pytest.raises(ValueError, match='MoGDEDenseNet121'):
        MoGDEDenseNet121(**kwargs)


def test_default_init_is_kaiming_fan_in() -> None:
    torch.manual_seed(0)
    model = _build()
    model.init_weights()
    w = model.features.denseblock4.denselayer16.conv1.weight  # 992 inputs, 1x1
    assert abs(w.std().item() - (2 / 992) ** 0.5) < 0.05 * (2 / 992) ** 0.5
    n5 = model.features.norm5
    assert torch.equal(n5.weight, torch.ones(1024)) and torch.equal(n5.bias, torch.zeros(1024))
