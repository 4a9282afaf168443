"""M3D-RPN's two training stages: the warm-up head (global tower only) against the tower written
out with plain convolutions, the depth-aware stage started from it (same outputs), the saved
stage, and the hook's switch with a fresh optimizer state and a restarted poly schedule."""

from __future__ import annotations

import logging
from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from mmengine.optim import OptimWrapper
from mmengine.optim.scheduler import PolyLR
from mmengine.registry import init_default_scope
from torch import nn

import mogde_plugin  # noqa: F401
from mogde_plugin.models.cores.m3drpn import MoGDEM3DRPNTwoStageHook
from mogde_plugin.models.cores.m3drpn.anchors import anchor_sizes
from mogde_plugin.models.cores.m3drpn.depth_aware_conv import BandedConv2d


def _head(**kwargs):
    init_default_scope('mmdet3d')
    sizes = anchor_sizes()
    fragment = dict(
        sizes=sizes.tolist(),
        priors=[[20.0, 1.6, 1.5, 3.9, 0.0]] * len(sizes),
        target_means=[0.0] * 11,
        target_stds=[1.0] * 11,
    )
    head = MODELS.build(
        dict(
            type='MoGDEM3DRPNHead',
            num_classes=3,
            in_channels=6,
            feat_channels=8,
            num_bands=3,
            bbox_coder=dict(type='MoGDEM3DRPNAnchorCoder', anchors=fragment, stride=16),
            **kwargs,
        )
    )
    head.init_weights()
    with torch.no_grad():
        for p in head.parameters():
            p.normal_(std=0.2)
    return head


def _global_tower(head, x: torch.Tensor) -> torch.Tensor:
    """M3D-RPN's warm-up model: 3x3 conv + ReLU, then the 1x1 outputs (plain convolutions)."""
    prop = F.relu(F.conv2d(x, head.prop_global.weight, head.prop_global.bias, padding=1))
    out = head.outputs.global_conv
    return F.conv2d(prop, out.weight, out.bias)


def test_banded_conv_copied_from_a_plain_conv_equals_it() -> None:
    torch.manual_seed(0)
    conv = nn.Conv2d(4, 5, 3, padding=1)
    banded = BandedConv2d(4, 5, 3, num_bands=3)
    banded.copy_from(conv)
    x = torch.randn(2, 4, 9, 7)
    assert torch.allclose(banded(x), F.conv2d(x, conv.weight, conv.bias, padding=1), atol=1e-5)
    with pytest.raises(ValueError, match='weight shape'):
        banded.copy_from(nn.Conv2d(4, 5, 1))


def test_warm_up_head_then_depth_aware_stage_from_it() -> None:
    torch.manual_seed(0)
    head = _head(depth_aware=False)
    x = torch.randn(2, 6, 6, 5)
    cls, deltas = head((x,))
    raw = torch.cat([cls, deltas], 1)
    assert torch.allclose(raw, _global_tower(head, x), atol=1e-5)
    # the depth-aware model differs from the warm-up model before the switch ...
    head.depth_aware = True
    assert not torch.allclose(torch.cat(head((x,)), 1), raw, atol=1e-3)
    head.depth_aware = False
    # ... and equals it right after: banded kernels = global kernels, blend weights at 1e-4
    head.init_depth_aware_from_global()
    assert head.depth_aware
    assert torch.allclose(head.outputs.blend_logits, torch.full((12,), 1e-4))
    assert torch.allclose(torch.cat(head((x,)), 1), raw, atol=1e-5)


def test_the_stage_is_saved_with_the_weights() -> None:
    warm_up = _head(depth_aware=False)
    fresh = _head()
    assert fresh.depth_aware
    fresh.load_state_dict(warm_up.state_dict())
    assert not fresh.depth_aware


def _runner(head, lr: float):
    model = nn.Module()
    model.bbox_head = head
    wrapper = OptimWrapper(torch.optim.SGD(head.parameters(), lr=lr, momentum=0.9))
    return SimpleNamespace(model=model, iter=0, optim_wrapper=wrapper, logger=logging.getLogger())


def test_hook_switches_with_a_fresh_optimizer_and_a_restarted_poly_schedule() -> None:
    warmup, base, eta, power = 6, 0.004, 4e-8, 0.9
    head = _head()
    runner = _runner(head, base)
    opt = runner.optim_wrapper.optimizer
    schedulers = [
        PolyLR(opt, power=power, eta_min=eta, by_epoch=False, begin=0, end=warmup),
        PolyLR(opt, power=power, eta_min=eta, by_epoch=False, begin=warmup, end=2 * warmup),
    ]
    hook = MoGDEM3DRPNTwoStageHook(warmup_iters=warmup)
    hook.before_train(runner)
    assert not head.depth_aware
    x = torch.randn(1, 6, 6, 5)
    lrs, stages = [], []
    for it in range(2 * warmup):
        runner.iter = it
        hook.before_train_iter(runner, it)
        if it == warmup:
            assert not opt.state  # momentum buffers cleared
        lrs.append(opt.param_groups[0]['lr'])
        stages.append(head.depth_aware)
        opt.zero_grad()
        sum(t.sum() for t in head((x,))).backward()
        opt.step()
        for s in schedulers:
            s.step()
    assert stages == [False] * warmup + [True] * warmup
    # mmengine's poly schedule over [begin, end): lr_k = (base - eta) (1 - k / (T - 1))^p + eta,
    # T = end - begin; the second stage restarts it from the base learning rate
    for k in range(warmup):
        want = (base - eta) * (1 - k / (warmup - 1)) ** power + eta
        assert lrs[k] == pytest.approx(want, rel=1e-6)
        assert lrs[warmup + k] == pytest.approx(want, rel=1e-6)


def test_hook_leaves_a_resumed_depth_aware_stage_alone() -> None:
    head = _head()
    runner = _runner(head, 0.004)
    runner.iter = 9
    hook = MoGDEM3DRPNTwoStageHook(warmup_iters=6)
    hook.before_train(runner)
    hook.before_train_iter(runner, 9)
    assert head.depth_aware
    with pytest.raises(AttributeError, match='no M3D-RPN head'):
        hook.before_train(SimpleNamespace(model=nn.Module(), iter=0))
