"""The GPU check's metric part: the KITTI evaluation on CPU, on CUDA and through mmdet3d agree.

`metric_check` evaluates the same detections with several evaluations and compares every AP
with ``package_cpu``'s (`REFERENCE`) to `AP_TOLERANCE`: ``package_cpu`` is
:func:`mogde_plugin.evaluation.kitti_eval.kitti_eval` (rotated IoU in float64 on the CPU),
``package_cuda`` the same with its rotated IoU on the CUDA device (`package_evaluator`),
``mmdet3d_cuda`` mmdet3d's own ``kitti_eval`` (`mmdet3d_evaluate`, rotated IoU by its numba
CUDA kernel). The detections are the ground truth of the embedded frames
(`embedded_ground_truth`) and noisier copies of it (`NOISE_CASES`, `noisy_predictions`).
`difference_table` and `metric_section` are its part of the report.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from mogde_plugin.analysis.gpu_check_base import error_text, say, start_memory_count
from mogde_plugin.utils import data_paths

__all__ = [
    'AP_TOLERANCE',
    'CLASSES',
    'Evaluator',
    'NOISE_CASES',
    'NoiseCase',
    'REFERENCE',
    'ap_differences',
    'difference_table',
    'drop_boxes',
    'embedded_ground_truth',
    'metric_check',
    'metric_group',
    'metric_section',
    'mmdet3d_evaluate',
    'noisy_predictions',
    'package_evaluator',
]

#: the largest AP difference (AP in percent) between two evaluations that still agree
AP_TOLERANCE = 0.01
#: the evaluation every other one is compared with
REFERENCE = 'package_cpu'
#: the classes evaluated
CLASSES = ('Car', 'Pedestrian', 'Cyclist')


@dataclass(frozen=True)
class NoiseCase:
    """Detections made from the ground truth (`noisy_predictions`).

    Attributes:
        name: the case's name in the report.
        seed: seed of the scores, the jitter and the dropped boxes.
        loc, dim: standard deviations (m) of the location / dimension jitter.
        rot: standard deviation (rad) of the yaw jitter (alpha moves with it).
        bbox: standard deviation (px) of each 2D box coordinate's jitter.
        drop: fraction of the boxes removed.
    """

    name: str
    seed: int = 0
    loc: float = 0.0
    dim: float = 0.0
    rot: float = 0.0
    bbox: float = 0.0
    drop: float = 0.0


#: the ground truth itself, then two noisier copies (IoUs spread across the 0.5 / 0.7 levels)
NOISE_CASES = (
    NoiseCase('ground truth'),
    NoiseCase('noisy', seed=1, loc=0.1, dim=0.05, rot=0.03, bbox=2.0, drop=0.2),
    NoiseCase('very noisy', seed=2, loc=0.2, dim=0.1, rot=0.1, bbox=5.0, drop=0.4),
)


def drop_boxes(dets: Sequence[dict], fraction: float, seed: int | Sequence[int]) -> list[dict]:
    """The detections without ``round(fraction * total)`` boxes, drawn uniformly over all images.

    Args:
        dets: KITTI annotation dicts, one per image.
        fraction: share of all boxes removed, in [0, 1].
        seed: seed of the draw (what ``numpy.random.default_rng`` takes).

    Returns:
        New dicts (the kept rows in their order; images may end up empty).
    """
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f'drop fraction must be in [0, 1], got {fraction}')
    sizes = [len(d['name']) for d in dets]
    total = sum(sizes)
    dropped = np.random.default_rng(seed).permutation(total)[: round(fraction * total)]
    keep = np.ones(total, dtype=bool)
    keep[dropped] = False
    out, start = [], 0
    for det, n in zip(dets, sizes):
        k = keep[start : start + n]
        out.append({key: np.asarray(value)[k] for key, value in det.items()})
        start += n
    return out


def noisy_predictions(gt_annos: Sequence[dict], case: NoiseCase) -> list[dict]:
    """Detections of ``case``: the labels but DontCare with random distinct scores and jitter
    (:func:`mogde_plugin.analysis.check_eval.labels_as_predictions`, seed ``case.seed``), then
    `drop_boxes` (seed ``[case.seed, 1]``: a stream of its own)."""
    from mogde_plugin.analysis.check_eval import labels_as_predictions

    dets = labels_as_predictions(
        gt_annos,
        seed=case.seed,
        noise_loc=case.loc,
        noise_dim=case.dim,
        noise_rot=case.rot,
        noise_bbox=case.bbox,
    )
    return drop_boxes(dets, case.drop, [case.seed, 1])


Evaluator = Callable[[Sequence[dict], Sequence[dict]], dict[str, float]]


def package_evaluator(device: str) -> Evaluator:
    """The package's KITTI evaluation with its rotated IoU computed on ``device``.

    ``kitti_eval`` has no device argument: its overlaps (:mod:`mogde_plugin.evaluation.
    rotated_iou`) turn numpy boxes into tensors with ``torch.as_tensor``, which follows
    torch's default device, so the evaluation runs under ``with torch.device(device)``. On a
    CUDA device the call must allocate CUDA memory (else RuntimeError: the overlaps did not
    run there).

    Returns:
        ``evaluate(gt_annos, dt_annos) -> {'KITTI/<Class>_<2D|BEV|3D>_AP<11|40>_...': AP}``.
    """
    from mogde_plugin.evaluation.kitti_eval import kitti_eval

    dev = torch.device(device)

    def evaluate(gt_annos: Sequence[dict], dt_annos: Sequence[dict]) -> dict[str, float]:
        start = start_memory_count(dev)
        with torch.device(dev):
            _, ap = kitti_eval(gt_annos, dt_annos, list(CLASSES))
        if dev.type == 'cuda' and torch.cuda.max_memory_allocated(dev) <= start:
            raise RuntimeError(f'the rotated IoU allocated no memory on {dev}: it ran elsewhere')
        return {k: float(v) for k, v in ap.items()}

    return evaluate


def mmdet3d_evaluate(gt_annos: Sequence[dict], dt_annos: Sequence[dict]) -> dict[str, float]:
    """mmdet3d's own ``kitti_eval`` (its rotated IoU is a numba CUDA kernel, on numba's
    current device: the first GPU); same keys as `package_evaluator`'s."""
    from mmdet3d.evaluation.functional import kitti_eval

    # mmdet3d appends 'aos' to the list it is given: pass a fresh one.
    _, ap = kitti_eval(list(gt_annos), list(dt_annos), list(CLASSES), ['bbox', 'bev', '3d'])
    return {k: float(v) for k, v in ap.items()}


def metric_group(key: str) -> str:
    """A metric key without its prefix, difficulty and overlap level:
    ``'KITTI/Car_3D_AP40_moderate_strict'`` -> ``'Car_3D_AP40'``."""
    name = key.split('/', 1)[-1]
    match = re.fullmatch(r'(.+?)_(?:easy|moderate|hard)(?:_(?:strict|loose))?', name)
    return match.group(1) if match else name


def ap_differences(
    results: Mapping[str, Mapping[str, Mapping[str, float]]], reference: str = REFERENCE
) -> dict[str, Any]:
    """The largest difference of each evaluation from ``reference`` over the cases.

    Args:
        results: case -> evaluation name -> ``{metric key: AP}`` (every case holds
            ``reference``; an evaluation may be missing from a case where it failed).

    Returns:
        ``per_key`` (evaluation -> key -> largest ``|AP - reference AP|`` over the cases),
        ``largest`` (evaluation -> the largest of those, None without a shared key) and
        ``key_mismatch`` (evaluation -> sorted keys that only one of the two has, where any).
    """
    per_key: dict[str, dict[str, float]] = {}
    mismatch: dict[str, list[str]] = {}
    for by_eval in results.values():
        ref = by_eval[reference]
        for name, ap in by_eval.items():
            if name == reference:
                continue
            diffs = per_key.setdefault(name, {})
            for key in ref.keys() & ap.keys():
                diff = abs(float(ap[key]) - float(ref[key]))
                diffs[key] = max(diffs.get(key, 0.0), diff)
            odd = sorted(ref.keys() ^ ap.keys())
            if odd:
                mismatch[name] = sorted(set(mismatch.get(name, [])) | set(odd))
    ref_order = {k: i for by_eval in results.values() for i, k in enumerate(by_eval[reference])}
    per_key = {
        name: dict(sorted(d.items(), key=lambda kv: ref_order.get(kv[0], 0)))
        for name, d in per_key.items()
    }
    largest = {name: (max(d.values()) if d else None) for name, d in per_key.items()}
    return dict(per_key=per_key, largest=largest, key_mismatch=mismatch)


def difference_table(per_key: Mapping[str, Mapping[str, float]]) -> str:
    """Markdown table: one row per `metric_group` (first-seen order), one column per
    evaluation, the largest difference of the group's keys."""
    names = list(per_key)
    groups: dict[str, dict[str, float]] = {}
    for name in names:
        for key, diff in per_key[name].items():
            row = groups.setdefault(metric_group(key), {})
            row[name] = max(row.get(name, 0.0), diff)
    lines = [
        '| metric | ' + ' | '.join(f'max abs diff {n} - {REFERENCE}' for n in names) + ' |',
        '|---|' + '---|' * len(names),
    ]
    for group, row in groups.items():
        cells = ' | '.join('-' if n not in row else f'{row[n]:.4f}' for n in names)
        lines.append(f'| {group} | {cells} |')
    return '\n'.join(lines)


def _case_counts(dets: Sequence[dict]) -> dict[str, int]:
    names = np.concatenate([np.asarray(d['name']) for d in dets]) if dets else np.array([])
    return {c: int((names == c).sum()) for c in CLASSES}


def metric_check(
    gt_annos: Sequence[dict],
    evaluators: Mapping[str, Evaluator],
    cases: Sequence[NoiseCase] = NOISE_CASES,
    tolerance: float = AP_TOLERANCE,
    reference: str = REFERENCE,
) -> dict[str, Any]:
    """Every evaluation of every case's detections, compared with ``reference``'s.

    Args:
        gt_annos: ground-truth KITTI annotation dicts, one per image.
        evaluators: name -> ``evaluate(gt_annos, dt_annos) -> {key: AP}``; holds
            ``reference``.
        cases: the detections (`noisy_predictions`).
        tolerance: the largest AP difference that agrees.

    Returns:
        ``cases`` (each case's settings and detections per class), ``results`` (case ->
        evaluation -> AP dict), ``errors`` (``'case / evaluation'`` -> error text),
        `ap_differences`'s ``per_key`` / ``largest`` / ``key_mismatch``, ``table``
        (`difference_table`), ``tolerance``, ``failures`` (lines) and ``ok``.
    """
    if reference not in evaluators:
        raise ValueError(f'the evaluators {sorted(evaluators)} lack the reference {reference!r}')
    results: dict[str, dict[str, dict[str, float]]] = {}
    errors: dict[str, str] = {}
    case_info = []
    for case in cases:
        dets = noisy_predictions(gt_annos, case)
        case_info.append(dict(asdict(case), detections=_case_counts(dets)))
        results[case.name] = {}
        for name, evaluate in evaluators.items():
            t0 = time.perf_counter()
            try:
                results[case.name][name] = evaluate(gt_annos, dets)
            except Exception as err:  # recorded: the other evaluations still run
                errors[f'{case.name} / {name}'] = error_text(err)
                say(f'metric: {case.name} / {name} FAILED: {error_text(err)}')
                continue
            say(f'metric: {case.name} / {name}: {time.perf_counter() - t0:.1f} s')
    usable = {c: r for c, r in results.items() if reference in r}
    diffs = ap_differences(usable, reference)
    failures = [f'metric: {where} failed: {text}' for where, text in errors.items()]
    for name, largest in diffs['largest'].items():
        if largest is not None and largest > tolerance:
            worst = max(diffs['per_key'][name].items(), key=lambda kv: kv[1])
            failures.append(
                f'metric: {name} differs from {reference} by up to {largest:.4f} AP '
                f'(> {tolerance}; largest at {worst[0]})'
            )
    for name, keys in diffs['key_mismatch'].items():
        failures.append(f'metric: {name} and {reference} differ in their keys: {keys[:5]}')
    return dict(
        cases=case_info,
        num_images=len(gt_annos),
        results=results,
        errors=errors,
        **diffs,
        table=difference_table(diffs['per_key']),
        tolerance=tolerance,
        failures=failures,
        ok=not failures,
    )


def embedded_ground_truth() -> list[dict]:
    """The ground truth of the embedded frames (``demo/data/kitti``, trainval split)."""
    from mogde_plugin.analysis.check_eval import load_labels

    _, annos = load_labels(str(data_paths.embedded_kitti_root()), 'trainval', None, None)
    return annos


def metric_section(m: Mapping[str, Any]) -> list[str]:
    """The report's metric section (markdown lines) of `metric_check`'s result."""
    detections = '; '.join(
        f'{c["name"]} ({", ".join(f"{n} {k}" for k, n in c["detections"].items())})'
        for c in m['cases']
    )
    return [
        f'{m["num_images"]} embedded frames; detections: {detections}. Largest |AP '
        f'difference| from {REFERENCE} over the cases, per metric (over difficulties and '
        f'overlap levels); tolerance {m["tolerance"]} AP.',
        '',
        m['table'],
    ]
