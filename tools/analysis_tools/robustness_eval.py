"""Pose-robustness benchmark (paper Table 3): several checkpoints, the same perturbed images.

For every model (a config and its checkpoint) and every sigma, the config's test loop runs in
this process (mmengine ``Runner``) with ``RandomCameraPose(pitch=sigma, roll=sigma,
dist='normal', seed=SEED)`` right after ``LoadGroundPose`` in the test pipeline (a
``RandomCameraPose`` already there is replaced). The draw is keyed on the image file name, so
every model sees the same perturbed images; the tool refuses models tested on different data.
``MoGDEKittiMetric`` maps the predictions on a rotated image back to the camera frame of the
ground truth (docs/robustness.md).

Printed (markdown; or one JSON object with ``--json``): Car AP40 (IoU 0.7) 3D / BEV
Easy / Mod. / Hard per model and sigma, the drop from sigma 0 (added when not listed), each
model's place in the fair comparison read from its config ("baseline (no pose aug)",
"baseline + pose aug", "MoGDE", "MoGDE (no pose aug)"), and the paper's Table 3 for reference.
Each run's config is :func:`mogde_plugin.analysis.config_variants.perturbed_config`; the
checks and the report are :mod:`mogde_plugin.analysis.robustness`, the plan and the runs
:mod:`mogde_plugin.analysis.robustness_run`.

Usage::

    python tools/analysis_tools/robustness_eval.py \
        --models NAME=CONFIG:CHECKPOINT [NAME=CONFIG:CHECKPOINT ...] \
        [--sigmas 0 1 2 3] [--seed 0] [--work-dir D] [--out-dir D] [--json] \
        [--cfg-options KEY=VALUE ...]

CONFIG is an unperturbed config whose test pipeline keeps the MoGDE camera bookkeeping
(``LoadGroundPose`` ... ``MoGDEPack3DDetInputs``): for the three-way comparison of one
detector, ``projects/<D>/configs/<baseline>.py`` (the published recipe),
``<baseline>_pose-aug.py`` and ``mogde-<baseline>.py``. ``--cfg-options`` applies to every
model. ``--out-dir`` writes ``robustness.csv`` and ``robustness.md`` there (nothing is written
without it, besides the runners' own logs under ``--work-dir``, default
``work_dirs/robustness/<name>/sigma_<s>``).

A bad input (a missing config or checkpoint, a malformed model spec, a checkpoint trained as
another model than its config, models tested on different data, a config without the test
set-up) stops it before any test runs with one ``error:`` line naming the file or key and exit
status 2.
"""

from __future__ import annotations

import sys

from mogde_plugin.analysis.robustness_run import main
from mogde_plugin.utils.command_line import run_command

if __name__ == '__main__':
    sys.exit(run_command(main))
