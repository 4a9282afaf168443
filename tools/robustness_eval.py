"""Pose-robustness evaluation (MoGDE paper, Table 5): one checkpoint, several pose perturbations.

For each sigma the test loop of CONFIG runs in this process (mmengine ``Runner``) with
``RandomCameraPose(pitch=sigma, roll=sigma, dist='normal', seed=SEED)`` right after
``LoadGroundPose`` in the test pipeline (sigma 0: no perturbation; a ``RandomCameraPose``
already in the pipeline is replaced), and the Car AP40 (IoU 0.7) 3D / BEV figures are printed
in the layout of the paper's Table 5, with the paper's numbers beside them for reference
(they are the paper's, from its own model on the full KITTI val split; nothing here
reproduces them). ``MoGDEKittiMetric`` maps the predictions on a rotated image back to the
camera frame of the ground truth (docs/robustness.md).

Usage::

    python tools/robustness_eval.py --config CFG --checkpoint CKPT [--sigmas 0 1 2 3] \\
        [--seed 0] [--work-dir D] [--json] [--cfg-options KEY=VALUE ...]

CFG is an unperturbed config whose test pipeline keeps the MoGDE camera bookkeeping
(``LoadGroundPose`` ... ``MoGDEPack3DDetInputs``), e.g.
``configs/mogde/mogde_smoke_dla34_gn-all_4xb8-6x_kitti-mono3d.py`` or, for the SMOKE baseline,
``configs/mogde/robustness/smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d_pose-none.py``;
one of the ``..._pose-<tiny|medium|large>.py`` configs works too (its perturbation is replaced).
With ``--json`` the runners' logs go to stderr and stdout holds exactly one JSON object.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import math
import os
import re
import sys
import time
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

DIFFICULTIES = ('easy', 'moderate', 'hard')
KINDS = ('3D', 'BEV', '2D')

#: Names of the paper's pose variances (Table 5) by sigma in degrees.
SIGMA_NAMES = {0.0: 'none', 1.0: 'tiny', 2.0: 'medium', 3.0: 'large'}

#: The paper's Table 5 (KITTI val, Car AP40, Easy / Mod. / Hard; pitch and roll ~ N(0, sigma^2)
#: degrees): 'w/o' = its baseline (the GUPNet-style core without MoGDE), 'w/' = with MoGDE.
#: The PAPER'S numbers, for reference only: not reproduced by this tool or this repository.
PAPER_TABLE5: Dict[float, Dict[str, Dict[str, Tuple[float, float, float]]]] = {
    1.0: {
        'w/o': {'3D': (20.64, 14.87, 12.47), 'BEV': (27.97, 20.78, 17.79)},
        'w/': {'3D': (22.30, 19.42, 16.84), 'BEV': (29.86, 24.28, 23.15)},
    },
    2.0: {
        'w/o': {'3D': (17.76, 12.98, 10.78), 'BEV': (24.43, 18.06, 15.46)},
        'w/': {'3D': (21.86, 19.08, 16.61), 'BEV': (29.23, 23.70, 22.84)},
    },
    3.0: {
        'w/o': {'3D': (13.29, 9.60, 8.05), 'BEV': (18.05, 13.34, 11.57)},
        'w/': {'3D': (21.10, 18.35, 16.10), 'BEV': (28.33, 22.98, 22.06)},
    },
}

#: Unperturbed reference (sigma 0) from the paper's Table 4, 3D AP40 only (no BEV given there):
#: row (a) (the core alone) for 'w/o', row (f) (full MoGDE) for 'w/'. Paper's numbers.
PAPER_TABLE4_3D: Dict[str, Tuple[float, float, float]] = {
    'w/o': (22.76, 16.46, 13.72),
    'w/': (23.35, 20.35, 17.71),
}

#: Transforms that must be in the test pipeline for the perturbation and its undo to work.
REQUIRED_BEFORE = 'LoadGroundPose'
CAMERA_META_KEYS = ('cam_rotation', 'cam2img')


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    """Command-line arguments."""
    from mmengine.config import DictAction

    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--config', required=True, help='unperturbed test config')
    parser.add_argument('--checkpoint', required=True, help='checkpoint to test')
    parser.add_argument(
        '--sigmas',
        type=float,
        nargs='+',
        default=[0.0, 1.0, 2.0, 3.0],
        help='std of the pitch and roll perturbation, degrees (default: 0 1 2 3)',
    )
    parser.add_argument('--seed', type=int, default=0, help='RandomCameraPose seed (default 0)')
    parser.add_argument(
        '--work-dir', help='runner output (default: work_dirs/robustness/<config name>)'
    )
    parser.add_argument('--json', action='store_true', help='print one JSON object instead')
    parser.add_argument(
        '--cfg-options',
        nargs='+',
        action=DictAction,
        help='override config settings (as in mmdet3d tools/test.py), applied first',
    )
    return parser.parse_args(argv)


def _type_name(transform: Dict[str, Any]) -> str:
    t = transform.get('type')
    return t if isinstance(t, str) else getattr(t, '__name__', str(t))


def _check_packs_camera(pipeline: List[dict], where: str) -> None:
    """The last transform must pack ``cam_rotation`` and ``cam2img`` (see the module doc)."""
    pack = pipeline[-1] if pipeline else {}
    name = _type_name(pack) if pack else 'nothing'
    if name == 'MoGDEPack3DDetInputs':
        return
    meta = tuple(pack.get('meta_keys', ()) or ()) if name == 'Pack3DDetInputs' else ()
    if name == 'Pack3DDetInputs' and all(k in meta for k in CAMERA_META_KEYS):
        return
    raise ValueError(
        f'{where}: the test pipeline ends with {name}, which does not pack cam_rotation: the '
        'metric could not map predictions on rotated images back to the ground truth. End it '
        'with MoGDEPack3DDetInputs (see configs/mogde/robustness/*_pose-none.py).'
    )


def perturbed_test_pipeline(
    pipeline: Sequence[dict], sigma: float, seed: int, where: str = 'config'
) -> List[dict]:
    """The test pipeline with the pose perturbation for ``sigma`` (a new list).

    Every ``RandomCameraPose`` is removed; for ``sigma > 0`` one
    ``RandomCameraPose(pitch=sigma, roll=sigma, dist='normal', seed=seed)`` is inserted right
    after ``LoadGroundPose`` (as the configs in configs/mogde/robustness do).

    Args:
        pipeline: the config's test pipeline (list of transform dicts).
        sigma: std of the pitch and roll deltas, degrees (>= 0).
        seed: the transform's seed (the draw per image is keyed on the image file name).
        where: config name for error messages.

    Returns:
        The new pipeline (deep copies of the transform dicts).

    Raises:
        ValueError: bad sigma, no (or several) ``LoadGroundPose``, or a last transform that
            does not pack the camera keys.
    """
    if not (math.isfinite(sigma) and sigma >= 0):
        raise ValueError(f'sigma must be a finite number >= 0, got {sigma}')
    kept = [copy.deepcopy(dict(p)) for p in pipeline if _type_name(p) != 'RandomCameraPose']
    names = [_type_name(p) for p in kept]
    if names.count(REQUIRED_BEFORE) != 1:
        raise ValueError(
            f'{where}: the test pipeline {names} needs exactly one {REQUIRED_BEFORE} (it starts '
            'the camera bookkeeping RandomCameraPose needs). For the SMOKE baseline use '
            'configs/mogde/robustness/smoke_dla34_dlaneck_gn-all_4xb8-6x_kitti-mono3d_pose-none.py.'
        )
    _check_packs_camera(kept, where)
    if sigma > 0:
        at = names.index(REQUIRED_BEFORE) + 1
        kept.insert(
            at,
            dict(
                type='RandomCameraPose',
                pitch=float(sigma),
                roll=float(sigma),
                dist='normal',
                seed=int(seed),
            ),
        )
    return kept


def _evaluators(cfg: Any) -> List[dict]:
    ev = cfg.get('test_evaluator')
    if ev is None:
        return []
    return list(ev) if isinstance(ev, (list, tuple)) else [ev]


def check_evaluator(cfg: Any, where: str = 'config') -> None:
    """Every test evaluator must be ``MoGDEKittiMetric`` with the undo on.

    Raises:
        ValueError: otherwise (or when there is no test evaluator).
    """
    evaluators = _evaluators(cfg)
    if not evaluators:
        raise ValueError(f'{where}: no test_evaluator')
    for ev in evaluators:
        if _type_name(ev) != 'MoGDEKittiMetric':
            raise ValueError(
                f'{where}: test_evaluator is {_type_name(ev)}; the robustness evaluation needs '
                'MoGDEKittiMetric (it undoes the camera rotation on the predictions)'
            )
        if ev.get('undo_camera_perturbation', True) is not True:
            raise ValueError(f'{where}: test_evaluator has undo_camera_perturbation off')


def perturbed_config(
    cfg: Any, sigma: float, seed: int, checkpoint: str, work_dir: Path, where: str = 'config'
) -> Any:
    """A copy of ``cfg`` that tests ``checkpoint`` under the perturbation ``sigma``.

    Sets the test dataloader's pipeline (and ``test_pipeline``) from
    :func:`perturbed_test_pipeline`, ``load_from``, ``work_dir`` and a distinct
    ``experiment_name`` (so several runners in one process keep separate loggers).

    Args:
        cfg: the loaded ``mmengine.Config``.
        sigma: degrees.
        seed: RandomCameraPose seed.
        checkpoint: checkpoint path.
        work_dir: this run's output folder.
        where: config name for error messages.

    Returns:
        The new ``mmengine.Config``.
    """
    check_evaluator(cfg, where)
    new = copy.deepcopy(cfg)
    dataset = new.test_dataloader.dataset
    if 'pipeline' not in dataset:
        raise ValueError(
            f'{where}: test_dataloader.dataset ({dataset.get("type")}) has no pipeline; wrapped '
            'datasets are not supported'
        )
    pipeline = perturbed_test_pipeline(dataset.pipeline, sigma, seed, where)
    dataset.pipeline = pipeline
    if 'test_pipeline' in new:
        new.test_pipeline = copy.deepcopy(pipeline)
    new.load_from = str(checkpoint)
    new.resume = False
    new.work_dir = str(work_dir)
    new.launcher = 'none'
    new.experiment_name = f'robustness_{_tag(sigma)}_{time.strftime("%Y%m%d_%H%M%S")}'
    return new


def car_ap40(metrics: Dict[str, float]) -> Dict[str, List[float]]:
    """``{'3D' | 'BEV' | '2D': [easy, moderate, hard]}`` Car AP40 (IoU 0.7) of the 3D predictions.

    Args:
        metrics: what ``Runner.test()`` returns (keys ending in
            ``pred_instances_3d/KITTI/Car_<kind>_AP40_<difficulty>_strict``).

    Raises:
        KeyError: a figure is missing.
    """
    out: Dict[str, List[float]] = {}
    for kind in KINDS:
        row = []
        for diff in DIFFICULTIES:
            suffix = f'pred_instances_3d/KITTI/Car_{kind}_AP40_{diff}_strict'
            hits = [v for k, v in metrics.items() if k.endswith(suffix)]
            if len(hits) != 1:
                raise KeyError(
                    f'expected one metric ending in {suffix}, found {len(hits)} among '
                    f'{sorted(metrics)[:6]}...'
                )
            row.append(float(hits[0]))
        out[kind] = row
    return out


def paper_reference(sigma: float, variant: str) -> Dict[str, Optional[Tuple[float, ...]]]:
    """The paper's figures for ``sigma`` and ``variant`` ('w/o' or 'w/'); None where none."""
    if sigma == 0:
        return {'3D': PAPER_TABLE4_3D[variant], 'BEV': None}
    row = PAPER_TABLE5.get(float(sigma))
    if row is None:
        return {'3D': None, 'BEV': None}
    return {'3D': row[variant]['3D'], 'BEV': row[variant]['BEV']}


def _fmt(values: Optional[Sequence[float]]) -> str:
    if values is None:
        return f'{"-":>6} {"-":>6} {"-":>6}'
    return ' '.join(f'{v:6.2f}' for v in values)


def format_table(
    results: Dict[float, Dict[str, List[float]]], variant: str, config: str, seed: int
) -> str:
    """The paper's Table 5 layout: this run's AP40 and, beside it, the paper's numbers.

    Args:
        results: ``{sigma: car_ap40(...)}``.
        variant: 'w/' (a MoGDE model) or 'w/o' (a baseline): which paper row to show.
        config: config path, for the title.
        seed: RandomCameraPose seed, for the title.
    """
    bar = '-' * 110
    lines = [
        f'Car AP40 (IoU 0.7), pitch and roll ~ N(0, sigma^2) degrees, seed {seed}: {config}',
        bar,
        f'{"":17}| {"THIS RUN":^41} || {"PAPER (" + variant + " MoGDE), not reproduced":^41}',
        f'{"Pose var.":10}{"sigma":>6} | {"AP3D E / M / H":^20} {"AP_BEV E / M / H":^20}'
        f' || {"AP3D E / M / H":^20} {"AP_BEV E / M / H":^20}',
        bar,
    ]
    for sigma in results:
        name = SIGMA_NAMES.get(float(sigma), '')
        ours = results[sigma]
        ref = paper_reference(sigma, variant)
        lines.append(
            f'{name:10}{sigma:6g} | {_fmt(ours["3D"])} {_fmt(ours["BEV"])} || '
            f'{_fmt(ref["3D"])} {_fmt(ref["BEV"])}'
        )
    lines += [
        bar,
        "PAPER columns: the MoGDE paper's own numbers (its GUPNet-style core, full KITTI val,",
        'GPU training), shown for reference only; NOT reproduced here. Sigma 0: the paper has',
        "no unperturbed row in Table 5; its Table 4 gives 3D AP only (row (a) for 'w/o',",
        "row (f) for 'w/').",
    ]
    return '\n'.join(lines)


def model_variant(cfg: Any) -> str:
    """'w/' for a MoGDE detector (``MoGDEMono3D``), 'w/o' for anything else."""
    return 'w/' if _type_name(cfg.model) == 'MoGDEMono3D' else 'w/o'


def run_test(cfg: Any) -> Dict[str, float]:
    """Build a Runner from ``cfg`` and run its test loop; returns the metrics."""
    from mmengine.runner import Runner

    runner = Runner.from_cfg(cfg)
    return dict(runner.test())


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[None]:
    """Send everything written to file descriptor 1 to 2 meanwhile (runner logs, progress bars
    that hold the original ``sys.stdout``), so that ``--json`` leaves stdout to the result."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _tag(sigma: float) -> str:
    """Work-dir folder name of one sigma (``sigma_0``, ``sigma_1p5``)."""
    return 'sigma_' + re.sub(r'[^0-9]', 'p', f'{sigma:g}')


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the evaluation; returns the exit status."""
    args = parse_args(argv)
    from mmengine.config import Config

    import mogde_plugin  # noqa: F401  (registers the transforms, the metric, the checkpoint fix)

    config_path = Path(args.config)
    if not config_path.is_file():
        print(f'error: config {config_path} does not exist', file=sys.stderr)
        return 2
    if not Path(args.checkpoint).is_file():
        print(f'error: checkpoint {args.checkpoint} does not exist', file=sys.stderr)
        return 2
    sigmas = list(dict.fromkeys(float(s) for s in args.sigmas))
    cfg = Config.fromfile(str(config_path))
    if args.cfg_options:
        cfg.merge_from_dict(args.cfg_options)
    work_root = Path(args.work_dir or REPO / 'work_dirs' / 'robustness' / config_path.stem)
    where = str(config_path)
    # fail on a bad config before any test loop runs
    runs = {
        s: perturbed_config(cfg, s, args.seed, args.checkpoint, work_root / _tag(s), where)
        for s in sigmas
    }

    results: Dict[float, Dict[str, List[float]]] = {}
    raw: Dict[float, Dict[str, float]] = {}
    for sigma, run_cfg in runs.items():
        with stdout_to_stderr() if args.json else contextlib.nullcontext():
            print(f'=== sigma = {sigma:g} degrees ===', flush=True)
            raw[sigma] = run_test(run_cfg)
        results[sigma] = car_ap40(raw[sigma])

    variant = model_variant(cfg)
    if args.json:
        out = dict(
            config=where,
            checkpoint=str(args.checkpoint),
            seed=args.seed,
            model='MoGDE' if variant == 'w/' else 'baseline',
            car_ap40={f'{s:g}': results[s] for s in results},
            paper_reference_not_reproduced={f'{s:g}': paper_reference(s, variant) for s in results},
        )
        print(json.dumps(out))
    else:
        print(format_table(results, variant, where, args.seed))
    return 0


if __name__ == '__main__':
    sys.exit(main())
