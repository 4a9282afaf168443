"""The demo end to end on an embedded KITTI frame, with and without weights."""

from __future__ import annotations

import subprocess
import sys

import cv2
import pytest
import torch
from data_helpers import EMBEDDED
from mmdet3d.registry import MODELS
from mmengine.config import Config

from mogde_plugin.utils.data_paths import repo_root
from mogde_plugin.visualization import NO_WEIGHTS_NOTE
from mogde_plugin.visualization.demo import main as demo_main

FRAME = EMBEDDED / 'training'
IMAGE = FRAME / 'image_2' / '000008.png'
CALIB = FRAME / 'calib' / '000008.txt'
CONFIG = (
    repo_root()
    / 'projects/SMOKE/configs/mogde-smoke_dla34_dlaneck-nodcn_gn-all_1xb2-2e_kitti-mini-cpu.py'
)


def test_demo_without_checkpoint(tmp_path, capsys) -> None:
    out = tmp_path / 'demo.png'
    assert demo_main([str(IMAGE), str(CONFIG), '--calib', str(CALIB), '--out', str(out)]) == 0
    printed = capsys.readouterr().out
    assert NO_WEIGHTS_NOTE in printed and 'pitch +0.00 deg' in printed and '(nominal)' in printed
    png = cv2.imread(str(out))
    assert png is not None and png.shape[0] > 500 and png.std() > 10


def test_demo_with_checkpoint_draws_boxes_and_the_predicted_pose(tmp_path, capsys) -> None:
    import mogde_plugin  # noqa: F401

    torch.manual_seed(0)
    model = MODELS.build(Config.fromfile(str(CONFIG)).model)
    with torch.no_grad():  # a pose head that predicts a non-nominal pose
        model.gde.pose_head.out.weight.normal_(0, 0.01)
    ckpt = tmp_path / 'weights.pth'
    torch.save({'state_dict': model.state_dict(), 'meta': {}}, ckpt)
    out = tmp_path / 'demo.png'
    args = [str(IMAGE), str(CONFIG), str(ckpt), '--calib', str(CALIB), '--out', str(out)]
    assert demo_main(args + ['--score-thr', '0']) == 0
    printed = capsys.readouterr().out
    assert '(predicted)' in printed and ' 0 boxes' not in printed
    assert 'pitch +0.00 deg, roll +0.00 deg' not in printed
    assert cv2.imread(str(out)) is not None


@pytest.mark.parametrize('which', ['image', 'calib', 'bad_calib'])
def test_demo_errors_name_the_input(tmp_path, capsys, which: str) -> None:
    image, calib = str(IMAGE), str(CALIB)
    if which == 'image':
        image = str(tmp_path / 'no_such.png')
    elif which == 'calib':
        calib = str(tmp_path / 'no_such.txt')
    else:
        calib = str(tmp_path / 'broken.txt')
        (tmp_path / 'broken.txt').write_text('P2: 7 7\n')
    out = tmp_path / 'x.png'
    assert demo_main([image, str(CONFIG), '--calib', calib, '--out', str(out)]) == 2
    err = capsys.readouterr().err
    assert {'image': 'no_such.png', 'calib': 'no_such.txt', 'bad_calib': 'broken.txt'}[which] in err
    assert not out.exists()


def test_the_script_is_the_command_line_of_main() -> None:
    """``demo/mono_det_demo.py`` runs `main`: its help is the demo's (the flags and CALIB)."""
    done = subprocess.run(
        [sys.executable, str(repo_root() / 'demo' / 'mono_det_demo.py'), '--help'],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert '--calib' in done.stdout and '--score-thr' in done.stdout
    assert '"fx,fy,cx,cy"' in done.stdout
