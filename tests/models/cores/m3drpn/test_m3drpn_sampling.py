"""M3D-RPN's training-sample rules (mogde_plugin.models.cores.m3drpn.sampling, the ignore part
of assign_anchors, box_ioa) against hand-worked examples."""

from __future__ import annotations

import pytest
import torch

from mogde_plugin.models.cores.m3drpn.anchors import assign_anchors, box_ioa
from mogde_plugin.models.cores.m3drpn.sampling import (
    foreground_weight,
    hardest,
    ignored_objects,
    sample_counts,
    visibility,
)


def test_visibility_of_kitti_occlusion_states() -> None:
    # M3D-RPN's read_kitti_label: 0 -> 1, 1 -> 0.66, 2 -> 0.33, 3 (unknown) -> 0; -1 (not
    # recorded) is taken as fully visible
    assert torch.allclose(
        visibility(torch.tensor([0, 1, 2, 3, -1])), torch.tensor([1.0, 0.66, 0.33, 0.0, 1.0])
    )
    with pytest.raises(ValueError, match='0..3'):
        visibility(torch.tensor([4]))


def test_ignored_objects_by_hand() -> None:
    labels = torch.tensor([2, -1, 0, 1, 2, 2])  # the second is a Van (ignore class)
    occluded = torch.tensor([0, 0, 2, 1, 3, -1])
    heights = torch.tensor([40.0, 80.0, 50.0, 32.0, 60.0, 31.9])
    # a 512 px input: min height 0.0625 * 512 = 32 px
    out = ignored_objects(labels, occluded, heights, 512.0, min_visibility=0.65, min_height=0.0625)
    # Van; occlusion 2 (0.33 < 0.65); occlusion 1 (0.66) at exactly 32 px is kept; occlusion 3
    # (0); 31.9 px is too low
    assert out.tolist() == [False, True, True, False, True, True]


def test_sample_counts_by_hand() -> None:
    # a 1696x512 input at stride 16: 106 x 32 cells x 36 anchors = 122112 anchors;
    # 122112 * 0.2 * 0.2 = 4884.48 -> 4884 foreground, 24422.4 - 4884 = 19538.4 -> 19538
    assert sample_counts(122112, 10000, 100000) == (4884, 19538)
    # fewer foreground anchors than the cap: all of them, the rest of the samples background
    assert sample_counts(122112, 30, 100000) == (30, 24392)  # round(24392.4)
    # fewer background anchors than asked for
    assert sample_counts(122112, 30, 500) == (30, 500)
    # 50 anchors: 50 * 0.04 = 2 foreground, 10 - 2 = 8 background
    assert sample_counts(50, 10, 100) == (2, 8)


def test_hardest_takes_the_lowest_scores() -> None:
    idx = torch.tensor([10, 11, 12, 13, 14])
    scores = torch.tensor([0.9, 0.1, 0.5, 0.05, 0.7])
    assert hardest(idx, scores, 2).tolist() == [13, 11]
    assert hardest(idx, scores, 4).tolist() == [13, 11, 12, 14]
    # all of them when k is 0 or not smaller than the candidates (M3D-RPN's rule)
    assert hardest(idx, scores, 5).tolist() == idx.tolist()
    assert hardest(idx, scores, 0).tolist() == idx.tolist()


def test_foreground_weight_by_hand() -> None:
    # 0.2 / 0.8 * 990 / 10 = 24.75: 10 fg samples then weigh 247.5 against 990 background
    assert foreground_weight(10, 990, 0.2) == pytest.approx(24.75)
    assert 10 * foreground_weight(10, 990, 0.2) / (990 + 10 * 24.75) == pytest.approx(0.2)
    with pytest.raises(ValueError):
        foreground_weight(0, 10)


def test_box_ioa_by_hand() -> None:
    boxes = torch.tensor([[0.0, 0.0, 4.0, 2.0], [10.0, 10.0, 12.0, 12.0], [5.0, 5.0, 5.0, 6.0]])
    regions = torch.tensor([[2.0, 1.0, 10.0, 10.0]])
    # box 0: overlap 2 x 1 = 2 of its 8; box 1: none; box 2: no area -> 0
    assert torch.allclose(box_ioa(boxes, regions), torch.tensor([[0.25], [0.0], [0.0]]))


def test_assign_anchors_with_ignore_regions() -> None:
    ious = torch.tensor(
        [
            [0.6, 0.1],  # fg of object 0 (inside an ignore region, still fg)
            [0.2, 0.1],  # background, but 0.7 inside an ignore region: ignored
            [0.1, 0.38],  # best anchor of object 1: fg
            [0.0, 0.1],  # background, 0.49 inside the region: still background
            [0.45, 0.0],  # between bg_iou 0.4 and fg_iou 0.5: ignored
        ]
    )
    ioa = torch.tensor([[0.9], [0.7], [0.0], [0.49], [0.0]])
    out = assign_anchors(ious, 0.5, 0.4, 0.35, ignore_ioa=ioa, ignore_thr=0.5)
    assert out.tolist() == [0, -2, 1, -1, -2]
    # no target object: everything background except what the ignore regions cover
    assert assign_anchors(torch.zeros(5, 0), ignore_ioa=ioa).tolist() == [-2, -2, -1, -1, -1]
