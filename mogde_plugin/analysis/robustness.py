"""Pose-robustness benchmark (paper Table 3): the test-pipeline edit and its checks, the
fairness checks, the comparison labels and the report (rows, CSV, markdown).

Every model is tested once per sigma with ``RandomCameraPose(pitch=sigma, roll=sigma,
dist='normal', seed=SEED)`` right after ``LoadGroundPose`` in its test pipeline, scored by
``MoGDEKittiMetric`` with the camera rotation undone on the predictions (the whole test config
is :func:`mogde_plugin.analysis.config_variants.perturbed_pose_variant`). The seeded draw is
keyed on the image file name, so every model sees the same perturbed images. A report row
holds one model's Car AP40 (IoU 0.7) 3D / BEV Easy / Mod. / Hard at one sigma and the drop
from sigma 0; the paper's own Table 3 is kept beside for reference (its model and data,
nothing here reproduces it).
"""

from __future__ import annotations

import copy
import csv
import io
import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

DIFFICULTIES = ('easy', 'moderate', 'hard')
KINDS = ('3D', 'BEV', '2D')
#: The kinds a benchmark report shows (the paper's Table 3 columns).
REPORT_KINDS = ('3D', 'BEV')

#: The paper's names of the pose variances (Table 3) by sigma in degrees.
SIGMA_NAMES = {0.0: 'none', 1.0: 'tiny', 2.0: 'medium', 3.0: 'large'}

#: The paper's Table 3 (KITTI val, Car AP40, Easy / Mod. / Hard; pitch and roll ~ N(0, sigma^2)
#: degrees): 'w/o' = its baseline (the GUPNet-style core without MoGDE), 'w/' = with MoGDE.
PAPER_TABLE3: dict[float, dict[str, dict[str, tuple[float, float, float]]]] = {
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

#: The unperturbed reference (sigma 0) from the paper's Table 2, 3D AP40 only (no BEV there):
#: row (a) (the core alone) for 'w/o', row (f) (full MoGDE) for 'w/'.
PAPER_TABLE2_3D: dict[str, tuple[float, float, float]] = {
    'w/o': (22.76, 16.46, 13.72),
    'w/': (23.35, 20.35, 17.71),
}

#: The transform the perturbation goes right after (it starts the camera bookkeeping).
REQUIRED_BEFORE = 'LoadGroundPose'
#: The metas the last transform must pack for the metric to undo the rotation.
CAMERA_META_KEYS = ('cam_rotation', 'cam2img')


def _type_name(transform: Mapping[str, Any]) -> str:
    t = transform.get('type')
    return t if isinstance(t, str) else getattr(t, '__name__', str(t))


def check_packs_camera(pipeline: Sequence[Mapping[str, Any]], where: str = 'config') -> None:
    """The last transform must pack ``cam_rotation`` and ``cam2img``.

    Accepted: ``MoGDEPack3DDetInputs``, or ``Pack3DDetInputs`` whose ``meta_keys`` hold both.

    Raises:
        ValueError: otherwise (the metric could not map predictions on rotated images back).
    """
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
        'with MoGDEPack3DDetInputs.'
    )


def perturbed_test_pipeline(
    pipeline: Sequence[Mapping[str, Any]], sigma: float, seed: int, where: str = 'config'
) -> list[dict]:
    """The test pipeline with the pose perturbation of ``sigma`` (a new list).

    Every ``RandomCameraPose`` is removed, then one
    ``RandomCameraPose(pitch=sigma, roll=sigma, dist='normal', seed=seed)`` is inserted right
    after ``LoadGroundPose``, for sigma 0 too.

    Args:
        pipeline: the config's test pipeline (transform dicts).
        sigma: std of the pitch and roll deltas, degrees (>= 0).
        seed: the transform's seed (the draw per image is keyed on the image file name).
        where: config name for error messages.

    Returns:
        The new pipeline (deep copies of the transform dicts).

    Raises:
        ValueError: bad sigma, no (or several) ``LoadGroundPose``, or a last transform that
            does not pack the camera metas.
    """
    if not (math.isfinite(sigma) and sigma >= 0):
        raise ValueError(f'sigma must be a finite number >= 0, got {sigma}')
    kept = [copy.deepcopy(dict(p)) for p in pipeline if _type_name(p) != 'RandomCameraPose']
    names = [_type_name(p) for p in kept]
    if names.count(REQUIRED_BEFORE) != 1:
        raise ValueError(
            f'{where}: the test pipeline {names} needs exactly one {REQUIRED_BEFORE} (it starts '
            "the camera bookkeeping RandomCameraPose needs); use one of the package's "
            'pose-aware pipelines (configs/_base_/datasets/kitti-mono3d-ground-pose.py)'
        )
    check_packs_camera(kept, where)
    sigma = float(sigma)
    perturb = dict(type='RandomCameraPose', pitch=sigma, roll=sigma, dist='normal', seed=int(seed))
    kept.insert(names.index(REQUIRED_BEFORE) + 1, perturb)
    return kept


def check_evaluator(evaluators: Any, where: str = 'config') -> None:
    """Every test evaluator must be ``MoGDEKittiMetric`` with the undo on.

    Args:
        evaluators: the config's ``test_evaluator`` (one dict or a list of them, or None).
        where: config name for error messages.

    Raises:
        ValueError: otherwise (or when there is none).
    """
    if evaluators is None:
        raise ValueError(f'{where}: no test_evaluator')
    if isinstance(evaluators, Mapping):
        evaluators = [evaluators]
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


def car_ap40(metrics: Mapping[str, float]) -> dict[str, list[float]]:
    """``{'3D' | 'BEV' | '2D': [easy, moderate, hard]}`` Car AP40 (IoU 0.7, 'strict').

    Args:
        metrics: what ``Runner.test()`` returns (keys ending in
            ``pred_instances_3d/KITTI/Car_<kind>_AP40_<difficulty>_strict``).

    Raises:
        KeyError: a figure is missing or ambiguous.
    """
    out: dict[str, list[float]] = {}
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


def paper_reference(sigma: float, variant: str) -> dict[str, tuple[float, ...] | None]:
    """The paper's figures for ``sigma`` and ``variant`` ('w/o' or 'w/'); None where none.

    Sigma 0 has no row in Table 3: its 3D figures come from Table 2 (rows (a) / (f)).
    """
    if variant not in PAPER_TABLE2_3D:
        raise ValueError(f"variant must be 'w/o' or 'w/', got {variant!r}")
    if sigma == 0:
        return {'3D': PAPER_TABLE2_3D[variant], 'BEV': None}
    row = PAPER_TABLE3.get(float(sigma))
    if row is None:
        return {'3D': None, 'BEV': None}
    return {'3D': row[variant]['3D'], 'BEV': row[variant]['BEV']}


# ------------------------------------------------------------------- the benchmark's models
#: Report label of each model of the fair comparison by (has MoGDE, trains with pose aug).
COMPARISON_LABELS: dict[tuple[bool, bool], str] = {
    (False, False): 'baseline (no pose aug)',
    (False, True): 'baseline + pose aug',
    (True, True): 'MoGDE',
    (True, False): 'MoGDE (no pose aug)',
}


def parse_model_spec(spec: str) -> tuple[str, str, str]:
    """``NAME=CONFIG:CHECKPOINT`` -> ``(name, config, checkpoint)``.

    The checkpoint is what follows the last ``:`` (a config path may not end in ``:...``).

    Raises:
        ValueError: a part is missing or the name holds characters other than letters,
            digits, ``-``, ``_``, ``.`` and ``+`` (it names files and CSV rows).
    """
    name, eq, rest = spec.partition('=')
    config, colon, checkpoint = rest.rpartition(':')
    if not (eq and colon and name and config and checkpoint):
        raise ValueError(f'model {spec!r}: expected NAME=CONFIG:CHECKPOINT')
    if not all(c.isalnum() or c in '-_.+' for c in name):
        raise ValueError(f'model {spec!r}: the name may hold only letters, digits and -_.+')
    return name, config, checkpoint


#: model fields a test may set differently from the training (test-time settings only)
TEST_TIME_MODEL_KEYS = ('test_cfg',)


def trained_config_differences(
    trained_model: Mapping[str, Any], tested_model: Mapping[str, Any]
) -> list[str]:
    """How the model a checkpoint was trained as differs from the model it is tested as.

    Args:
        trained_model: the ``model`` of the training config (a checkpoint's ``meta['cfg']``).
        tested_model: the ``model`` of the config the checkpoint is tested under.

    Returns:
        ``'model.<key> differs'`` per top-level model field outside `TEST_TIME_MODEL_KEYS`
        whose values are not equal (empty: the same model).
    """
    keys = sorted((set(trained_model) | set(tested_model)) - set(TEST_TIME_MODEL_KEYS))
    return [f'model.{k} differs' for k in keys if trained_model.get(k) != tested_model.get(k)]


def has_mogde(model: Mapping[str, Any]) -> bool:
    """Whether a model config is a MoGDE detector: a ``MoGDEMono3D`` with a ``gde`` (the
    MonoPair-style baseline is a ``MoGDEMono3D`` without one)."""
    return _type_name(model) == 'MoGDEMono3D' and model.get('gde') is not None


def trains_with_pose_aug(pipeline: Sequence[Mapping[str, Any]]) -> bool:
    """Whether a training pipeline perturbs the camera pose: a ``RandomCameraPose`` with
    ``prob > 0`` and a pitch or roll spread above 0 (the transform's defaults: 1, 1, 1)."""
    for step in pipeline:
        if _type_name(step) == 'RandomCameraPose':
            spread = max(float(step.get('pitch', 1.0)), float(step.get('roll', 1.0)))
            if float(step.get('prob', 1.0)) > 0 and spread > 0:
                return True
    return False


def train_pipeline_of(cfg: Mapping[str, Any], where: str = 'config') -> list:
    """The training pipeline of a config (through dataset wrappers such as RepeatDataset).

    Raises:
        ValueError: the config has no ``train_dataloader`` with a pipeline.
    """
    dataset = (cfg.get('train_dataloader') or {}).get('dataset')
    while isinstance(dataset, Mapping) and 'pipeline' not in dataset:
        dataset = dataset.get('dataset')
    if not isinstance(dataset, Mapping):
        raise ValueError(
            f'{where}: no train_dataloader.dataset.pipeline: the benchmark labels a model by '
            'whether it trained with RandomCameraPose'
        )
    return list(dataset['pipeline'])


def comparison_label(cfg: Mapping[str, Any], where: str = 'config') -> str:
    """The model's label in the fair comparison (:data:`COMPARISON_LABELS`), read from its
    config: MoGDE or not (:func:`has_mogde`), pose augmentation in training or not
    (:func:`trains_with_pose_aug`)."""
    pose_aug = trains_with_pose_aug(train_pipeline_of(cfg, where))
    return COMPARISON_LABELS[(has_mogde(cfg['model']), pose_aug)]


def evaluation_data_key(cfg: Mapping[str, Any], where: str = 'config') -> tuple[str, str, str]:
    """What decides the test images and labels of a config: ``(test dataset's ann_file under
    its data_root, its image prefix, the evaluator's ann_file)``, paths normalised.

    Raises:
        ValueError: no test dataset with an ``ann_file``.
    """
    dataset = (cfg.get('test_dataloader') or {}).get('dataset') or {}
    if 'ann_file' not in dataset:
        raise ValueError(f'{where}: test_dataloader.dataset has no ann_file')
    root = str(dataset.get('data_root') or '')
    prefix = dataset.get('data_prefix') or {}
    evaluators = cfg.get('test_evaluator')
    if isinstance(evaluators, Mapping):
        evaluators = [evaluators]
    ann = sorted({str(ev.get('ann_file', '')) for ev in evaluators or []})
    return (
        os.path.normpath(os.path.join(root, str(dataset['ann_file']))),
        os.path.normpath(os.path.join(root, str(prefix.get('img', '')))),
        ','.join(os.path.normpath(a) for a in ann),
    )


def check_same_test_data(keys: Mapping[str, tuple[str, str, str]]) -> None:
    """All models must be tested on the same images and labels.

    Args:
        keys: ``{model name: evaluation_data_key(cfg)}``.

    Raises:
        ValueError: two models differ; the message names both and what differs.
    """
    items = list(keys.items())
    if not items:
        return
    first, ref = items[0]
    parts = ('test ann_file', 'test image folder', 'test_evaluator ann_file')
    for name, key in items[1:]:
        for part, a, b in zip(parts, ref, key):
            if a != b:
                raise ValueError(
                    f'models {first!r} and {name!r} are tested on different data ({part}: '
                    f'{a} vs {b}); every model must see the same perturbed images (set it with '
                    '--cfg-options)'
                )


def sigma_list(sigmas: Sequence[float]) -> list[float]:
    """The sigmas of a benchmark: 0 first (the drop is measured from it, so it is added when
    missing), then the others in the order given, duplicates dropped.

    Raises:
        ValueError: a sigma that is negative or not finite.
    """
    out = [0.0]
    for s in sigmas:
        s = float(s)
        if not (math.isfinite(s) and s >= 0):
            raise ValueError(f'sigma must be a finite number >= 0, got {s}')
        if s not in out:
            out.append(s)
    return out


# --------------------------------------------------------------------------- the report
def column_names() -> list[str]:
    """The CSV columns of a report row, in order."""
    figures = [f'ap_{k.lower()}_{d}' for k in REPORT_KINDS for d in DIFFICULTIES]
    drops = [f'drop_{f[3:]}' for f in figures]
    return [
        'model',
        'comparison',
        'sigma',
        *figures,
        *drops,
        'seed',
        'config',
        'checkpoint',
        'trained_commit',
    ]


def benchmark_rows(
    results: Mapping[str, Mapping[float, Mapping[str, Sequence[float]]]],
    models: Mapping[str, Mapping[str, str]],
    seed: int,
) -> list[dict[str, Any]]:
    """One report row per model and sigma: its AP40 and its drop from sigma 0.

    ``drop = AP(sigma 0) - AP(sigma)`` for the same model and figure (positive: lost AP).

    Args:
        results: ``{model name: {sigma: car_ap40(...)}}``; every model needs sigma 0.
        models: ``{model name: {'comparison': label, 'config': path, 'checkpoint': path}}``.
        seed: RandomCameraPose seed.

    Returns:
        Rows with the keys of :func:`column_names`, in the order of ``results`` then sigma.

    Raises:
        KeyError: a model without a sigma-0 result or without its ``models`` entry.
    """
    rows = []
    for name, by_sigma in results.items():
        if 0.0 not in {float(s) for s in by_sigma}:
            raise KeyError(f'model {name!r} has no sigma-0 result to measure the drop from')
        ref = next(ap for s, ap in by_sigma.items() if float(s) == 0.0)
        info = models[name]
        for sigma, ap in by_sigma.items():
            row: dict[str, Any] = dict(
                model=name, comparison=info['comparison'], sigma=float(sigma)
            )
            for kind in REPORT_KINDS:
                for i, diff in enumerate(DIFFICULTIES):
                    row[f'ap_{kind.lower()}_{diff}'] = float(ap[kind][i])
            for kind in REPORT_KINDS:
                for i, diff in enumerate(DIFFICULTIES):
                    row[f'drop_{kind.lower()}_{diff}'] = float(ref[kind][i]) - float(ap[kind][i])
            row.update(
                seed=int(seed),
                config=info['config'],
                checkpoint=info['checkpoint'],
                trained_commit=info.get('trained_commit') or 'not recorded',
            )
            rows.append(row)
    return rows


def rows_to_csv(rows: Sequence[Mapping[str, Any]]) -> str:
    """The rows as CSV text with a header (:func:`column_names`); figures with 4 decimals."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=column_names(), lineterminator='\n')
    writer.writeheader()
    for row in rows:
        writer.writerow(
            {k: f'{v:.4f}' if isinstance(v, float) and k != 'sigma' else v for k, v in row.items()}
        )
    return buf.getvalue()


def _md_table(header: Sequence[str], body: Sequence[Sequence[str]]) -> list[str]:
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    return lines + ['| ' + ' | '.join(cells) + ' |' for cells in body]


def _sigma_cell(sigma: float) -> str:
    name = SIGMA_NAMES.get(float(sigma))
    return f'{float(sigma):g} ({name})' if name else f'{float(sigma):g}'


def _paper_cells(values: Sequence[float] | None) -> list[str]:
    return ['-'] * 3 if values is None else [f'{v:.2f}' for v in values]


def rows_to_markdown(rows: Sequence[Mapping[str, Any]], seed: int) -> str:
    """The report as markdown: the models, the AP40 table, the drop table and, for reference,
    the paper's Table 3 at the same sigmas (labelled as not reproduced)."""
    diffs = ('Easy', 'Mod.', 'Hard')
    figure_cols = [f'{k} {d}' for k in REPORT_KINDS for d in diffs]
    keys = [f'{k.lower()}_{d}' for k in REPORT_KINDS for d in DIFFICULTIES]
    models = list(dict.fromkeys(r['model'] for r in rows))
    first = {r['model']: r for r in reversed(rows)}
    sigmas = list(dict.fromkeys(float(r['sigma']) for r in rows))
    out = [
        '# Pose robustness (paper Table 3 protocol)',
        '',
        f'Car AP40 (IoU 0.7, KITTI strict) with pitch and roll ~ N(0, sigma^2) degrees, '
        f'RandomCameraPose seed {seed}: every model sees the same perturbed images. '
        'drop = AP at sigma 0 minus AP at sigma (positive: AP lost).',
        '',
        *_md_table(
            ['model', 'comparison', 'config', 'checkpoint', 'trained at commit'],
            [
                [m, first[m]['comparison'], f'`{first[m]["config"]}`']
                + [f'`{first[m]["checkpoint"]}`', first[m].get('trained_commit', 'not recorded')]
                for m in models
            ],
        ),
        '',
        '## AP40',
        '',
        *_md_table(
            ['model', 'comparison', 'sigma', *figure_cols],
            [
                [r['model'], r['comparison'], _sigma_cell(r['sigma'])]
                + [f'{r["ap_" + k]:.2f}' for k in keys]
                for r in rows
            ],
        ),
        '',
        '## Drop from sigma 0',
        '',
        *_md_table(
            ['model', 'comparison', 'sigma', *figure_cols],
            [
                [r['model'], r['comparison'], _sigma_cell(r['sigma'])]
                + [f'{r["drop_" + k]:.2f}' for k in keys]
                for r in rows
                if float(r['sigma']) != 0.0
            ],
        ),
        '',
        "## The paper's figures (reference only, NOT reproduced here)",
        '',
        'Its GUPNet-style core on full KITTI val, GPU training; sigma 0 is Table 2 (a) / (f), '
        '3D only. Whether its baseline trained with pose augmentation is not stated.',
        '',
    ]
    body = []
    for sigma in sigmas:
        for variant, label in (('w/o', 'baseline'), ('w/', 'MoGDE')):
            ref = paper_reference(sigma, variant)
            body.append(
                [_sigma_cell(sigma), f'{label} ({variant} MoGDE)']
                + _paper_cells(ref['3D'])
                + _paper_cells(ref['BEV'])
            )
    out += _md_table(['sigma', 'paper model', *figure_cols], body)
    return '\n'.join(out) + '\n'
