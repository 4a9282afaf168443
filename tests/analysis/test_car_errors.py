"""Per-car depth and location errors of an overfit report (hand-worked records)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from mogde_plugin.analysis.overfit import car_errors, car_errors_markdown
from mogde_plugin.utils.data_paths import repo_root


def _car(frame, gt, pred, difficulty=1, rule='bev_iou'):
    box = lambda c: None if c is None else [*c, 4.0, 1.5, 1.6, 0.0]  # noqa: E731
    return dict(frame=frame, gt_box=box(gt), pred_box=box(pred), difficulty=difficulty, rule=rule)


CARS = [
    _car('000001', (0.0, 1.0, 10.0), (0.0, 1.0, 10.5)),  # 0.5 m deeper
    _car('000001', (2.0, 1.0, 20.0), (5.0, 1.0, 24.0), rule='nearest'),  # 3-4-5: 5 m, depth +4
    _car('000002', (0.0, 1.0, 30.0), None),  # unmatched
]


def test_car_errors_hand_worked() -> None:
    e = car_errors(CARS, far_m=1.0, worst=5)
    assert e['num_matched'] == 2 and e['num_far_off'] == 1
    assert e['depth_abs_m'] == pytest.approx(dict(mean=2.25, median=2.25, max=4.0))
    assert e['location_m'] == pytest.approx(dict(mean=2.75, median=2.75, max=5.0))
    assert [w['location_err_m'] for w in e['worst']] == pytest.approx([5.0, 0.5])
    assert e['worst'][0] == dict(
        frame='000001', gt_z=20.0, depth_err_m=4.0, location_err_m=5.0, difficulty=1, rule='nearest'
    )
    none = car_errors(CARS[2:])
    assert none['num_matched'] == 0 and none['depth_abs_m'] is None and none['worst'] == []


def test_markdown_and_tool(tmp_path) -> None:
    report = dict(
        runs=[
            dict(
                name='monopair',
                after=dict(cars=CARS),
                also_scored={'after:adjust_locations=False': dict(cars=CARS[:1])},
            )
        ]
    )
    text = car_errors_markdown(report)
    assert '| monopair after | 2/3 | 2.250 / 2.250 / 4.00 | 2.750 / 2.750 / 5.00 | 1 |' in text
    assert '| monopair after:adjust_locations=False | 1/1 | 0.500 / 0.500 / 0.50 |' in text
    path = tmp_path / 'r.json'
    path.write_text(json.dumps(report))
    tool = repo_root() / 'tools' / 'analysis_tools' / 'overfit_car_errors.py'
    done = subprocess.run([sys.executable, str(tool), str(path)], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout == text
    bad = subprocess.run(
        [sys.executable, str(tool), str(tmp_path / 'missing.json')], capture_output=True, text=True
    )
    assert bad.returncode == 2 and 'missing.json' in bad.stderr
