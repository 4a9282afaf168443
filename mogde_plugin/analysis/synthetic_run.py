"""The synthetic-KITTI benchmark run: data folders, configs, worker processes, the report.

``tools/analysis_tools/synthetic_benchmark.py`` is the command line over `run_benchmark`
(docs/synthetic.md); the figures and tables are :mod:`mogde_plugin.analysis.synthetic_benchmark`.

Steps of `run_benchmark`:

1. ``WORK/data/train`` (frames 0 .. num_train - 1, all train, pose spread ``train_sigma``)
   and ``WORK/data/val_sigma<s>`` for every sigma (frames num_train .. num_train + num_val - 1,
   all val), each converted with ``create_kitti_infos`` (`prepare_folder`: a folder whose
   ``synthetic_meta.json`` matches the requested settings is reused, any other regenerated).
2. Each config trains with mmengine's ``Runner`` in its own spawned process
   (:mod:`mogde_plugin.analysis.synthetic_workers`, ``jobs`` at once, one torch thread each),
   work dir ``WORK/runs/<config name>``; the console output goes to
   ``WORK/runs/<config name>/console.log``, each mmengine log file is named as it appears.
3. In the same process the final checkpoint is tested on every ``val_sigma<s>`` folder
   (``WORK/runs/<config name>/test_sigma<s>``).
4. ``WORK/raw_metrics.json`` gets every metric of every test; the returned result holds the
   report document and its markdown (`header_markdown` above the tables).
"""

from __future__ import annotations

import json
import math
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

from mogde_plugin.analysis.config_pairs import config_pair_differences
from mogde_plugin.analysis.config_variants import set_max_iters
from mogde_plugin.analysis.draw_record import draw_differences
from mogde_plugin.analysis.records import git_commit, load_average, machine_info, write_text
from mogde_plugin.analysis.synthetic_benchmark import (
    benchmark_report,
    report_json,
    report_markdown,
    synthetic_meta_mismatches,
)
from mogde_plugin.analysis.synthetic_workers import (
    REUSE_KEY_FILE,
    reusable_checkpoint,
    reuse_key,
    run_all,
    say,
)
from mogde_plugin.utils import data_paths
from mogde_plugin.utils.config_checks import (
    TEST_PIPELINE_KEYS,
    TRAINING_KEYS,
    require_config_keys,
)

__all__ = [
    'DEFAULT_CONFIGS',
    'MODEL_LABELS',
    'POSE_VARIANTS',
    'check_same_draws',
    'BenchmarkResult',
    'BenchmarkSettings',
    'header_markdown',
    'input_size_of',
    'prepare_folder',
    'run_benchmark',
    'sigma_tag',
    'test_config',
    'train_config',
]

CONFIG_DIR = data_paths.repo_root() / 'projects' / 'SMOKE' / 'configs'
#: the SMOKE pair on the quarter-width ResNet-18
DEFAULT_CONFIGS = (
    CONFIG_DIR / 'smoke_r18-w32_dlaneck-nodcn_gn-all_1xb4-2000i_synthetic-kitti.py',
    CONFIG_DIR / 'mogde-smoke_r18-w32_dlaneck-nodcn_gn-all_1xb4-2000i_synthetic-kitti.py',
)
#: report names of the two configs, in their order
MODEL_LABELS = ('baseline', '+MoGDE')
RESIZE_STEP = 'MoGDEAffineResize'
POSE_DIST = 'normal'
TRAIN_ANN = 'kitti_infos_train.pkl'
VAL_ANN = 'kitti_infos_val.pkl'
EVALUATOR = 'MoGDEDistanceKittiMetric'
#: GDE pose sources the +MoGDE model can be re-tested with, and their report names
POSE_VARIANTS = ('gt', 'nominal', 'shuffled')
VARIANT_LABELS = {
    'gt': '+MoGDE (true pose)',
    'nominal': '+MoGDE (nominal pose)',
    'shuffled': "+MoGDE (another scene's ground)",
}
RAW_METRICS = 'raw_metrics.json'

shown_path = data_paths.repo_relative


def sigma_tag(sigma: float) -> str:
    """``'sigma0'``, ``'sigma1.5'``: the folder suffix of a pose spread."""
    return f'sigma{sigma:g}'


@dataclass(frozen=True)
class BenchmarkSettings:
    """The settings of one benchmark run (the tool's command line).

    Attributes:
        work_dir: data, runs and ``raw_metrics.json`` go here.
        configs: a baseline and its +MoGDE twin.
        num_train / num_val: training frames / held-out scenes (>= 1).
        train_sigma: pose spread of the training frames (degrees, finite, >= 0).
        sigmas: test spreads; stored ascending, without repeats, with 0 added.
        size: render size ``(W, H)``.
        seed: data and training seed.
        iters: training iterations (None: the config's).
        jobs: processes at once (>= 1).
        label_dir: KITTI label files whose layouts are rendered (None: the resolver's).
        pose_variants: GDE pose sources (`POSE_VARIANTS`) the +MoGDE model is also tested with.
        reuse_checkpoints: test the final checkpoint of an identical earlier training.

    Raises:
        ValueError: a count < 1, a negative or non-finite spread, an unknown pose variant.
    """

    work_dir: Path
    configs: tuple[Path, Path] = DEFAULT_CONFIGS
    num_train: int = 2000
    num_val: int = 100
    train_sigma: float = 1.0
    sigmas: tuple[float, ...] = (0.0, 1.0, 2.0, 3.0)
    size: tuple[int, int] = (1242, 375)
    seed: int = 0
    iters: Optional[int] = None
    jobs: int = 2
    label_dir: Optional[Path] = None
    pose_variants: tuple[str, ...] = ()
    reuse_checkpoints: bool = False

    def __post_init__(self) -> None:
        for name in ('num_train', 'num_val', 'jobs'):
            if getattr(self, name) < 1:
                raise ValueError(f'--{name.replace("_", "-")} must be >= 1')
        if self.iters is not None and self.iters < 1:
            raise ValueError(f'--iters must be >= 1, got {self.iters}')
        for s in [self.train_sigma, *self.sigmas]:
            if not (math.isfinite(s) and s >= 0):
                raise ValueError(f'pose spreads must be finite and >= 0, got {s}')
        unknown = [v for v in self.pose_variants if v not in POSE_VARIANTS]
        if unknown:
            raise ValueError(f'pose variants must be among {POSE_VARIANTS}, got {unknown}')
        object.__setattr__(self, 'sigmas', tuple(sorted({0.0, *(float(s) for s in self.sigmas)})))
        object.__setattr__(self, 'configs', tuple(Path(c) for c in self.configs))
        object.__setattr__(self, 'size', tuple(int(v) for v in self.size))


@dataclass
class BenchmarkResult:
    """What `run_benchmark` made.

    Attributes:
        doc: settings, machine, timings and checkpoints of the run.
        report: `benchmark_report` of the tests.
        markdown: `header_markdown` of ``doc`` above `report_markdown` of ``report``.
        raw_metrics: the ``raw_metrics.json`` written (``doc`` with every metric).
    """

    doc: dict[str, Any]
    report: dict[str, Any]
    markdown: str
    raw_metrics: Path

    def json_text(self) -> str:
        """The JSON report (``doc`` with ``report``, NaN as null)."""
        return json.dumps(report_json(dict(self.doc, report=self.report)), indent=1) + '\n'


# --------------------------------------------------------------------------- data


def prepare_folder(
    folder: Path,
    split: str,
    *,
    num: int,
    first: int,
    val_fraction: float,
    pose_sigma: float,
    seed: int,
    size: Sequence[int],
    label_dir: Path,
    workers: int,
) -> dict[str, Any]:
    """Generate and convert one synthetic folder, or reuse it when it is the one asked for.

    Returns:
        ``{'folder', 'reused', 'generate_s', 'convert_s'}``.

    Raises:
        FileExistsError: ``folder`` exists, is not empty and holds no synthetic_meta.json
            (it is not the tool's to delete).
    """
    from mogde_plugin.datasets.kitti_converter import create_kitti_infos
    from mogde_plugin.datasets.synthetic_kitti import META_FILE, write_synthetic_kitti

    wanted = dict(
        num=num,
        first=first,
        seed=seed,
        val_fraction=val_fraction,
        pose_sigma=pose_sigma,
        pose_dist=POSE_DIST,
        size=list(size),
        label_dir=str(label_dir),
    )
    meta_path = folder / META_FILE
    info = folder / f'kitti_infos_{split}.pkl'
    out = dict(folder=shown_path(folder), reused=False, generate_s=0.0, convert_s=0.0)
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
            why = synthetic_meta_mismatches(meta, **wanted)
        except (json.JSONDecodeError, AttributeError) as err:
            why = [f'{meta_path} is unreadable ({err})']
        if not why:
            out['reused'] = True
        else:
            say(f'{shown_path(folder)}: regenerating ({"; ".join(why)})')
            shutil.rmtree(folder)
    elif folder.exists() and any(folder.iterdir()):
        raise FileExistsError(
            f'{folder} exists, is not empty and has no {META_FILE}: not a synthetic folder '
            'this tool wrote; move it or pick another --work-dir'
        )
    if not out['reused']:
        t0 = time.perf_counter()
        write_synthetic_kitti(
            folder,
            num,
            seed,
            first=first,
            val_fraction=val_fraction,
            pose_sigma=pose_sigma,
            pose_dist=POSE_DIST,
            size=tuple(size),
            label_dir=label_dir,
            workers=workers,
            progress=False,
        )
        out['generate_s'] = time.perf_counter() - t0
    if not out['reused'] or not info.is_file():
        t0 = time.perf_counter()
        create_kitti_infos(folder, folder, splits=[split], workers=workers, progress=False)
        out['convert_s'] = time.perf_counter() - t0
    return out


# --------------------------------------------------------------------------- configs


def input_size_of(cfg: Any, where: str) -> list[int]:
    """The network input size of a config's test pipeline (its resize step's ``img_scale``).

    Raises:
        ValueError: the test pipeline has no ``MoGDEAffineResize`` (the message names
            ``where``).
    """
    for step in cfg.test_dataloader.dataset.pipeline:
        if step['type'] == RESIZE_STEP:
            return [int(v) for v in step['img_scale']]
    raise ValueError(f'{where}: no {RESIZE_STEP} in the test pipeline to read the input size from')


def _common(cfg: Any, work_dir: Path, name: str, seed: int) -> None:
    cfg.work_dir = str(work_dir)
    cfg.randomness = dict(seed=seed, deterministic=False)
    cfg.experiment_name = name
    if cfg.get('visualizer') is not None:
        cfg.visualizer.name = f'synthetic_{name}'  # one visualizer instance per runner


def train_config(config: Path, run_dir: Path, data_root: Path, iters: Optional[int], seed: int):
    """The config that trains on ``data_root`` (no validation loop: testing follows)."""
    from mmengine.config import Config

    cfg = Config.fromfile(str(config))
    _common(cfg, run_dir, f'{run_dir.name}_train', seed)
    if iters is not None:
        cfg = set_max_iters(cfg, iters)
    cfg.train_dataloader.dataset.data_root = str(data_root) + '/'
    cfg.train_dataloader.dataset.ann_file = TRAIN_ANN
    for key in ('val', 'test'):
        cfg[f'{key}_dataloader'] = cfg[f'{key}_cfg'] = cfg[f'{key}_evaluator'] = None
    return cfg


def test_config(
    config: Path, work_dir: Path, data_root: Path, seed: int, pose_source: Optional[str] = None
):
    """The config that tests on ``data_root``'s val infos (``load_from`` set by the worker);
    ``pose_source`` switches the GDE's pose of a +MoGDE config: ``'gt'``, ``'nominal'``, or
    ``'shuffled'`` (the true pose of another scene: ``pose_source='gt'`` after
    ``ShuffledGroundPose``, inserted right after ``LoadGroundPose``)."""
    from mmengine.config import Config

    cfg = Config.fromfile(str(config))
    if pose_source == 'shuffled':
        cfg.model.gde.pose_source = 'gt'
        pipeline = cfg.test_dataloader.dataset.pipeline
        at = [i for i, step in enumerate(pipeline) if step['type'] == 'LoadGroundPose']
        if not at:
            raise ValueError(
                f'{config}: the shuffled-ground test needs LoadGroundPose in the test pipeline'
            )
        pipeline.insert(
            at[0] + 1, dict(type='ShuffledGroundPose', ann_file=str(data_root / VAL_ANN))
        )
    elif pose_source is not None:
        cfg.model.gde.pose_source = pose_source
    _common(cfg, work_dir, f'{work_dir.parent.name}_{work_dir.name}', seed)
    for key in ('train_dataloader', 'train_cfg', 'optim_wrapper', 'param_scheduler'):
        cfg[key] = None
    cfg.val_dataloader = cfg.val_cfg = cfg.val_evaluator = None
    cfg.test_dataloader.dataset.data_root = str(data_root) + '/'
    cfg.test_dataloader.dataset.ann_file = VAL_ANN
    cfg.test_evaluator = dict(cfg.test_evaluator, type=EVALUATOR, ann_file=str(data_root / VAL_ANN))
    return cfg


# --------------------------------------------------------------------------- report


def _seconds(value: Optional[float]) -> str:
    return 'reused (trained earlier)' if value is None else f'{value:.0f} s'


def header_markdown(doc: dict[str, Any]) -> str:
    """Settings, machine and timings of a run, as markdown lines above the tables."""
    s, m, t = doc['settings'], doc['machine'], doc['timings']
    lines = [
        '## Synthetic-KITTI benchmark run',
        '',
        f'- configs: {", ".join(f"{k} `{v}`" for k, v in s["configs"].items())}',
        f'- data: {s["num_train"]} training frames at pose sigma {s["train_sigma"]:g} deg; '
        f'{s["num_val"]} held-out scenes tested at sigma {", ".join(f"{x:g}" for x in s["sigmas"])}'
        f' deg; rendered at {s["size"][0]}x{s["size"][1]}, network input '
        f'{s["input_size"][0]}x{s["input_size"][1]}, labels `{s["label_dir"]}`, seed {s["seed"]}',
        f'- training: {s["iters"]} iterations, batch {s["batch_size"]}, {s["jobs"]} job(s) at '
        'once, one torch thread each',
        f'- machine: {m["platform"]}, Python {m["python"]}, torch {m["torch"]}, '
        f'{m["cpu_count"]} CPUs, load average {m["loadavg_start"]} (start) / '
        f'{m["loadavg_end"]} (end), {m["date"]}',
        f'- time: data {t["data_s"]:.0f} s; '
        + '; '.join(
            (
                f'{name} training {_seconds(t["train_s"][name])}, '
                if name in t['train_s']
                else f'{name} '
            )
            + 'tests '
            + ', '.join(f'{x:.0f} s (sigma {sig})' for sig, x in t['test_s'][name].items())
            for name in t['test_s']
        )
        + f'; total {t["total_s"]:.0f} s',
        '',
    ]
    return '\n'.join(lines)


# --------------------------------------------------------------------------- the run


def checked_configs(configs: Sequence[Path]) -> list[Any]:
    """The two configs loaded, once they are found to be a baseline and its +MoGDE twin.

    Raises:
        FileNotFoundError: a config file does not exist.
        ValueError: the configs are not such a pair (`config_pair_differences`).
        ConfigKeyError: they lack a key the benchmark reads (`require_config_keys`).
    """
    from mmengine.config import Config

    for c in configs:
        if not c.is_file():
            raise FileNotFoundError(f'--configs: {c} does not exist')
    loaded = [Config.fromfile(str(c)) for c in configs]
    why = config_pair_differences(*loaded)
    if why:
        raise ValueError(
            f'--configs {configs[0].name} {configs[1].name} are not a baseline and its '
            f'+MoGDE twin: {"; ".join(why)}'
        )
    require_config_keys(loaded[0], TRAINING_KEYS + TEST_PIPELINE_KEYS, configs[0])
    return loaded


def _label_dir(given: Optional[Path]) -> Path:
    label_dir = data_paths.require(
        given if given is not None else data_paths.kitti_labels_dir(),
        '--label-dir',
        'the KITTI label files whose layouts are rendered',
    )
    if not label_dir.exists():
        raise FileNotFoundError(f'--label-dir {label_dir} does not exist')
    return label_dir


def _plan_tasks(
    settings: BenchmarkSettings,
    names: Sequence[str],
    runs: dict[str, Path],
    train_cfgs: Sequence[Any],
    val_roots: dict[float, Path],
    iters: int,
    train_folder: Path,
    commit: Optional[str],
) -> list[dict[str, Any]]:
    """One :func:`~mogde_plugin.analysis.synthetic_workers.run_model` task per config: its
    dumped train config, its test configs."""
    tasks = []
    for k, (name, cfg) in enumerate(zip(names, train_cfgs)):
        run_dir = runs[name]
        run_dir.mkdir(parents=True, exist_ok=True)
        text = cfg.pretty_text
        key = reuse_key(train_folder, commit)
        reuse = (
            reusable_checkpoint(run_dir, text, iters, key) if settings.reuse_checkpoints else None
        )
        (run_dir / 'train_config.py').write_text(text)
        (run_dir / REUSE_KEY_FILE).write_text(json.dumps(key, indent=1, sort_keys=True))
        variants: list[Optional[str]] = [None] + (list(settings.pose_variants) if k == 1 else [])
        tests = []
        for variant in variants:
            for s, root in val_roots.items():
                tag = sigma_tag(s) if variant is None else f'{sigma_tag(s)}_pose-{variant}'
                test_dir = run_dir / f'test_{tag}'
                test_dir.mkdir(parents=True, exist_ok=True)
                path = test_dir / 'test_config.py'
                cfg_k = test_config(settings.configs[k], test_dir, root, settings.seed, variant)
                cfg_k.dump(str(path))
                tests.append((variant, s, str(path)))
        tasks.append(
            dict(
                name=name,
                run_dir=str(run_dir),
                train_config=str(run_dir / 'train_config.py'),
                checkpoint=str(reuse) if reuse else None,
                tests=tests,
            )
        )
        what = f'reusing {shown_path(reuse)}' if reuse else f'{iters} iterations'
        say(f'{name}: {what}, console output in {shown_path(run_dir)}/console.log')
    return tasks


def check_same_draws(draws: dict[str, Optional[list]]) -> None:
    """Refuse trainings that did not see the same samples and augmentation draws.

    Args:
        draws: per run name (in run order) its `DrawRecordHook` record, or None for a reused
            training that did not record one (not compared).

    Raises:
        RuntimeError: a recorded run whose record differs from the first recorded one
            (`draw_differences`), naming both and the first differences.
    """
    recorded = [(n, d) for n, d in draws.items() if d is not None]
    for name, record in recorded[1:]:
        first, ref = recorded[0]
        why = draw_differences(ref, record)
        if why:
            raise RuntimeError(
                f'{name} did not train on the samples and draws of {first}: ' + '; '.join(why[:3])
            )


def run_benchmark(settings: BenchmarkSettings) -> BenchmarkResult:
    """Generate, train, test; write ``WORK/raw_metrics.json``; return the report.

    Raises:
        FileNotFoundError: a config or the label files are missing.
        FileExistsError: a data folder is in the way (`prepare_folder`).
        ValueError: the configs are not a baseline and its +MoGDE twin, or have no input
            size to read.
        RuntimeError: a training or test failed, or the two trainings' first sample ids and
            augmentation draws differ (`draw_differences`); nothing is reported.

    Every error but RuntimeError is raised before anything is generated or trained, except
    FileExistsError, raised before that folder is written.
    """
    t_start = time.perf_counter()
    machine = machine_info()
    import mogde_plugin  # noqa: F401  (registers the modules)

    work = Path(settings.work_dir).resolve()
    configs = list(settings.configs)
    loaded = checked_configs(configs)
    input_size = input_size_of(loaded[0], str(configs[0]))
    size = list(settings.size)
    label_dir = _label_dir(settings.label_dir)
    names = [c.stem for c in configs]
    runs = {n: work / 'runs' / n for n in names}
    train_cfgs = [
        train_config(c, runs[n], work / 'data' / 'train', settings.iters, settings.seed)
        for c, n in zip(configs, names)
    ]
    val_roots = {s: work / 'data' / f'val_{sigma_tag(s)}' for s in settings.sigmas}
    iters = int(train_cfgs[0].train_cfg.max_iters)
    batch_size = int(train_cfgs[0].train_dataloader.batch_size)

    # 1. data
    t0 = time.perf_counter()
    common = dict(seed=settings.seed, size=size, label_dir=label_dir, workers=settings.jobs)
    folders = [
        prepare_folder(
            work / 'data' / 'train',
            'train',
            num=settings.num_train,
            first=0,
            val_fraction=0.0,
            pose_sigma=settings.train_sigma,
            **common,
        )
    ]
    for s, root in val_roots.items():
        folders.append(
            prepare_folder(
                root,
                'val',
                num=settings.num_val,
                first=settings.num_train,
                val_fraction=1.0,
                pose_sigma=s,
                **common,
            )
        )
    data_s = time.perf_counter() - t0
    for f in folders:
        how = 'reused' if f['reused'] else f'generated in {f["generate_s"]:.1f} s'
        say(f'{f["folder"]}: {how}, converted in {f["convert_s"]:.1f} s')

    # 2. + 3. train and test, one process per config
    tasks = _plan_tasks(
        settings, names, runs, train_cfgs, val_roots, iters, work / 'data' / 'train', git_commit()
    )
    results = run_all(tasks, settings.jobs)
    draws = {n: results[n].get('draws') for n in names}
    check_same_draws(draws)

    # 4. report
    labels = dict(zip(names, MODEL_LABELS))
    rows_of = {labels[n]: (n, None) for n in names}  # report name -> (run, pose variant)
    rows_of.update({VARIANT_LABELS[v]: (names[1], v) for v in settings.pose_variants})
    sigmas = list(settings.sigmas)
    metrics = {
        label: {s: results[n]['tests'][v][s]['metrics'] for s in sigmas}
        for label, (n, v) in rows_of.items()
    }
    report = benchmark_report(metrics)
    machine['loadavg_end'] = load_average()
    doc = dict(
        settings=dict(
            configs={labels[n]: shown_path(c) for n, c in zip(names, configs)},
            num_train=settings.num_train,
            num_val=settings.num_val,
            train_sigma=settings.train_sigma,
            sigmas=sigmas,
            seed=settings.seed,
            iters=iters,
            batch_size=batch_size,
            size=size,
            input_size=input_size,
            jobs=settings.jobs,
            label_dir=label_dir.name,
            work_dir=shown_path(work),
        ),
        machine=machine,
        timings=dict(
            data_s=data_s,
            folders=folders,
            train_s={labels[n]: results[n]['train_s'] for n in names},
            test_s={
                label: {f'{s:g}': results[n]['tests'][v][s]['test_s'] for s in sigmas}
                for label, (n, v) in rows_of.items()
            },
            total_s=time.perf_counter() - t_start,
        ),
        checkpoints={labels[n]: shown_path(Path(results[n]['checkpoint'])) for n in names},
        draws={
            labels[n]: 'not recorded (a reused training from before the record)'
            if draws[n] is None
            else draws[n]
            for n in names
        },
    )
    raw = dict(doc, metrics={m: {f'{s:g}': v for s, v in by.items()} for m, by in metrics.items()})
    raw_path = write_text(
        work / RAW_METRICS, json.dumps(report_json(raw), indent=1, allow_nan=False)
    )
    text = header_markdown(doc) + '\n' + report_markdown(report)
    return BenchmarkResult(doc=doc, report=report, markdown=text, raw_metrics=raw_path)
