"""Ground truth fed back as predictions (mogde_plugin.analysis.check_eval), on hand-made labels."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from data_helpers import EMBEDDED

from mogde_plugin.analysis.check_eval import (
    CLASSES,
    DIFFICULTIES,
    METRICS,
    evaluate,
    format_table,
    labels_as_predictions,
    load_labels,
)
from mogde_plugin.utils.data_paths import repo_root


def anno(objects: list[tuple[str, float, float]]) -> dict:
    """One image's annotation dict (the layout of ``parse_kitti_label_lines``).

    Each object ``(name, x, z)``: an easy (untruncated, unoccluded, 100 px tall) box with
    length 4 m along x (ry = 0), bottom centre (x, 1.6, z), its 2D box in column ``x``.
    """
    n = len(objects)
    return dict(
        name=np.array([o[0] for o in objects]),
        truncated=np.zeros(n),
        occluded=np.zeros(n, dtype=int),
        alpha=np.zeros(n),
        bbox=np.array([[100.0 * k, 100, 100.0 * k + 80, 200] for k in range(n)]).reshape(n, 4),
        dimensions=np.tile([4.0, 1.5, 1.8], (n, 1)),  # l, h, w
        location=np.array([[o[1], 1.6, o[2]] for o in objects]).reshape(n, 3),
        rotation_y=np.zeros(n),
        score=np.zeros(n),
    )


def test_exact_predictions_drop_dontcare_and_score_distinctly() -> None:
    gt = [
        anno([('Car', -3.0, 12.0), ('DontCare', 0.0, 20.0), ('Pedestrian', 2.0, 9.0)]),
        anno([]),
        anno([('Cyclist', 1.0, 15.0)]),
    ]
    dets = labels_as_predictions(gt, seed=4)
    assert [list(d['name']) for d in dets] == [['Car', 'Pedestrian'], [], ['Cyclist']]
    for key in ('location', 'dimensions', 'rotation_y', 'alpha', 'bbox'):
        np.testing.assert_array_equal(dets[0][key], gt[0][key][[0, 2]])  # no noise: copies
    scores = np.concatenate([d['score'] for d in dets])
    # a permutation of k / (n + 1), k = 1..n: distinct, inside (0, 1)
    assert sorted(scores) == pytest.approx([1 / 4, 2 / 4, 3 / 4])
    again = labels_as_predictions(gt, seed=4)
    assert all(np.array_equal(a['score'], b['score']) for a, b in zip(dets, again))


def test_noise_has_the_requested_spread() -> None:
    gt = [anno([('Car', 0.5 * k, 10.0 + k) for k in range(50)]) for _ in range(40)]
    dets = labels_as_predictions(gt, 1, noise_loc=0.1, noise_dim=0.05, noise_rot=0.02, noise_bbox=2)
    diff = {
        key: np.concatenate([d[key] - g[key] for d, g in zip(dets, gt)])
        for key in ('location', 'dimensions', 'rotation_y', 'bbox')
    }
    # 2000 objects: the sample std is within 5 % of sigma (its relative error is ~1.6 %)
    for key, sigma in (('location', 0.1), ('dimensions', 0.05), ('rotation_y', 0.02), ('bbox', 2)):
        assert diff[key].std() == pytest.approx(sigma, rel=0.05), key
        assert abs(diff[key].mean()) < 0.1 * sigma, key
    # alpha moves with rotation_y, sizes stay positive
    for d, g in zip(dets, gt):
        np.testing.assert_allclose(d['alpha'] - g['alpha'], d['rotation_y'] - g['rotation_y'])
        assert (d['dimensions'] > 0).all()


def test_evaluate_keys_and_full_marks_with_forty_cars() -> None:
    """45 easy cars fed back exactly: every one of the 40 recall points is reached (100.00)."""
    gt = [anno([('Car', x, 10.0 + 3 * i) for x in (-6.0, 0.0, 6.0)]) for i in range(15)]
    result = evaluate(gt, labels_as_predictions(gt))
    assert set(result) == {
        f'{c}_{m}_{p}_{d}'
        for c in CLASSES
        for m in METRICS
        for p in ('AP40', 'AP11')
        for d in DIFFICULTIES
    }
    for m in METRICS:
        for d in DIFFICULTIES:
            assert result[f'Car_{m}_AP40_{d}'] == pytest.approx(100.0, abs=1e-9), (m, d)
    with pytest.raises(ValueError, match='backend'):
        evaluate(gt, gt, backend='devkit')


def test_format_table_rows() -> None:
    result = {
        f'{c}_{m}_AP40_{d}': 10.0 * i + j
        for i, c in enumerate(CLASSES)
        for m in METRICS
        for j, d in enumerate(DIFFICULTIES)
    }
    lines = format_table(result).splitlines()
    assert lines[0] == '| class | metric | easy | moderate | hard |'
    assert lines[2] == '| Car | 2D | 0.00 | 1.00 | 2.00 |'
    assert lines[-1] == '| Cyclist | 3D | 20.00 | 21.00 | 22.00 |'
    assert len(lines) == 2 + len(CLASSES) * len(METRICS)


def test_tool_prints_the_scores_of_the_labels_it_reads(tmp_path) -> None:
    """The command line on the embedded val split: one JSON object on stdout, the scores
    of ``load_labels`` + ``labels_as_predictions`` + ``evaluate``. A folder without label
    files is refused."""
    tool = repo_root() / 'tools' / 'analysis_tools' / 'check_eval.py'
    args = ['--root', str(EMBEDDED), '--split', 'val', '--json']
    done = subprocess.run(
        [sys.executable, str(tool), *args], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    ids, gt = load_labels(str(EMBEDDED), 'val', None, None)
    assert json.loads(done.stdout) == pytest.approx(evaluate(gt, labels_as_predictions(gt)))
    assert f'{len(ids)} images' in done.stderr
    with pytest.raises(FileNotFoundError, match='no label files'):
        load_labels(None, 'val', str(tmp_path), None)
