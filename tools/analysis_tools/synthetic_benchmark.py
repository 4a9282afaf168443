"""Synthetic-KITTI benchmark: does ground depth help when every frame has its own camera pose?

Renders KITTI-layout scenes from the real KITTI label layouts
(:func:`mogde_plugin.datasets.synthetic_kitti.write_synthetic_kitti`), trains a baseline and
its +MoGDE twin on the same training frames with the same seed, and tests both on the same
held-out scenes rendered at several pose spreads sigma (pitch and roll = sigma x the frame's
standard-normal draw, in degrees), scored by ``MoGDEDistanceKittiMetric`` (docs/synthetic.md).

Usage::

    python tools/analysis_tools/synthetic_benchmark.py [--work-dir work_dirs/synthetic_benchmark]
        [--configs BASE MOGDE] [--num-train 2000] [--num-val 100] [--train-sigma 1.0]
        [--sigmas 0 1 2 3] [--size 1242 375] [--seed 0] [--iters N] [--jobs 2] [--label-dir DIR]
        [--pose-variants gt nominal] [--reuse-checkpoints]
        [--out docs/synthetic_run.md] [--json docs/synthetic_run.json]

Steps:

1. ``WORK/data/train`` (frames 0 .. num_train - 1, all train, pose spread ``--train-sigma``)
   and ``WORK/data/val_sigma<s>`` for every sigma (frames num_train .. num_train + num_val - 1,
   all val), each converted with ``create_kitti_infos``; a folder whose
   ``synthetic_meta.json`` matches the requested settings is reused, any other regenerated.
2. Each config trains with mmengine's ``Runner`` in its own spawned process (``--jobs`` at
   once, one torch thread each), work dir ``WORK/runs/<config name>``; the console output
   goes to ``WORK/runs/<config name>/console.log``, the tool prints each mmengine log file
   as it appears.
3. In the same process the final checkpoint is tested on every ``val_sigma<s>`` folder
   (``WORK/runs/<config name>/test_sigma<s>``).
4. The tables of :func:`mogde_plugin.analysis.synthetic_benchmark.report_markdown` are printed;
   ``WORK/raw_metrics.json`` always gets every metric of every test; ``--out`` (markdown) and
   ``--json`` (settings, machine, timings, rows) are written only where given.

Exit status 2 for bad arguments (missing label files, configs that are not a baseline and its
+MoGDE twin), 1 when a run fails.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import datetime
import json
import math
import multiprocessing
import os
import platform
import shutil
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from mogde_plugin.analysis.synthetic_benchmark import (
    benchmark_report,
    config_pair_differences,
    report_json,
    report_markdown,
    set_max_iters,
    synthetic_meta_mismatches,
)
from mogde_plugin.utils import data_paths

CONFIG_DIR = data_paths.repo_root() / 'projects' / 'SMOKE' / 'configs'
DEFAULT_CONFIGS = (
    CONFIG_DIR / 'smoke_r18-w32_dlaneck-nodcn_gn-all_1xb4-2000i_synthetic-kitti.py',
    CONFIG_DIR / 'mogde-smoke_r18-w32_dlaneck-nodcn_gn-all_1xb4-2000i_synthetic-kitti.py',
)
#: report names of the two configs, in ``--configs`` order
MODEL_LABELS = ('baseline', '+MoGDE')
RESIZE_STEP = 'MoGDEAffineResize'
POSE_DIST = 'normal'
TRAIN_ANN = 'kitti_infos_train.pkl'
VAL_ANN = 'kitti_infos_val.pkl'
EVALUATOR = 'MoGDEDistanceKittiMetric'
POLL_S = 10.0
#: GDE pose sources the +MoGDE model can be re-tested with, and their report names
POSE_VARIANTS = ('gt', 'nominal')
VARIANT_LABELS = {'gt': '+MoGDE (true pose)', 'nominal': '+MoGDE (nominal pose)'}


shown_path = data_paths.repo_relative


def say(message: str) -> None:
    print(f'[synthetic_benchmark {time.strftime("%H:%M:%S")}] {message}', flush=True)


# --------------------------------------------------------------------------- arguments


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    """Command-line arguments."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--work-dir', default='work_dirs/synthetic_benchmark')
    parser.add_argument(
        '--configs',
        nargs=2,
        metavar=('BASE', 'MOGDE'),
        default=[str(c) for c in DEFAULT_CONFIGS],
        help='a baseline and its +MoGDE twin (default: the SMOKE synthetic-kitti pair)',
    )
    parser.add_argument('--num-train', type=int, default=2000)
    parser.add_argument('--num-val', type=int, default=100)
    parser.add_argument(
        '--train-sigma', type=float, default=1.0, help='pose spread of the training frames (deg)'
    )
    parser.add_argument(
        '--sigmas', type=float, nargs='+', default=[0.0, 1.0, 2.0, 3.0], help='test spreads (deg)'
    )
    parser.add_argument(
        '--size',
        type=int,
        nargs=2,
        metavar=('W', 'H'),
        default=[1242, 375],
        help="render size (default KITTI's own, so that the KITTI difficulty levels, which "
        'count objects by their 2D box height in pixels, mean what they mean on KITTI; the '
        "configs' pipelines resize to the network input)",
    )
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--iters', type=int, default=None, help='iterations (default: config)')
    parser.add_argument('--jobs', type=int, default=2, help='processes at once (default: 2)')
    parser.add_argument(
        '--label-dir',
        default=None,
        help='KITTI label files (folder or archive) whose layouts are rendered '
        "(default: the resolver's kitti_labels)",
    )
    parser.add_argument(
        '--pose-variants',
        nargs='*',
        choices=POSE_VARIANTS,
        default=[],
        help="also test the trained +MoGDE model with its GDE's pose_source switched: 'gt' "
        "(the frame's exact pose: what a perfect pose head would give), 'nominal' (zero pitch "
        'and roll: the ground depth of a fixed camera)',
    )
    parser.add_argument(
        '--reuse-checkpoints',
        action='store_true',
        help='skip a training whose work dir already holds the final checkpoint of the same '
        'training config (same data, iterations, seed), and test that checkpoint',
    )
    parser.add_argument('--out', default=None, help='write the markdown report here')
    parser.add_argument('--json', default=None, help='write the JSON report here')
    args = parser.parse_args(argv)
    for name in ('num_train', 'num_val', 'jobs'):
        if getattr(args, name) < 1:
            parser.error(f'--{name.replace("_", "-")} must be >= 1')
    if args.iters is not None and args.iters < 1:
        parser.error(f'--iters must be >= 1, got {args.iters}')
    for s in [args.train_sigma, *args.sigmas]:
        if not (math.isfinite(s) and s >= 0):
            parser.error(f'pose spreads must be finite and >= 0, got {s}')
    args.sigmas = sorted({0.0, *(float(s) for s in args.sigmas)})
    return args


def sigma_tag(sigma: float) -> str:
    """``'sigma0'``, ``'sigma1.5'``: the folder suffix of a pose spread."""
    return f'sigma{sigma:g}'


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
) -> Dict[str, Any]:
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


def input_size_of(cfg: Any, where: str) -> List[int]:
    """The network input size of a config's test pipeline (its resize step's ``img_scale``)."""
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
        set_max_iters(cfg, iters)
    cfg.train_dataloader.dataset.data_root = str(data_root) + '/'
    cfg.train_dataloader.dataset.ann_file = TRAIN_ANN
    for key in ('val', 'test'):
        cfg[f'{key}_dataloader'] = cfg[f'{key}_cfg'] = cfg[f'{key}_evaluator'] = None
    return cfg


def test_config(
    config: Path, work_dir: Path, data_root: Path, seed: int, pose_source: Optional[str] = None
):
    """The config that tests on ``data_root``'s val infos (``load_from`` set by the worker);
    ``pose_source`` switches the GDE's pose (``'gt'``, ``'nominal'``) of a +MoGDE config."""
    from mmengine.config import Config

    cfg = Config.fromfile(str(config))
    if pose_source is not None:
        cfg.model.gde.pose_source = pose_source
    _common(cfg, work_dir, f'{work_dir.parent.name}_{work_dir.name}', seed)
    for key in ('train_dataloader', 'train_cfg', 'optim_wrapper', 'param_scheduler'):
        cfg[key] = None
    cfg.val_dataloader = cfg.val_cfg = cfg.val_evaluator = None
    cfg.test_dataloader.dataset.data_root = str(data_root) + '/'
    cfg.test_dataloader.dataset.ann_file = VAL_ANN
    cfg.test_evaluator = dict(cfg.test_evaluator, type=EVALUATOR, ann_file=str(data_root / VAL_ANN))
    return cfg


# --------------------------------------------------------------------------- workers


def run_model(task: Dict[str, Any]) -> Dict[str, Any]:
    """In a spawned worker: train one config, then test its final checkpoint on every folder.

    Args:
        task: ``name``, ``run_dir``, ``train_config`` (a config file), ``checkpoint`` (reuse
            it instead of training, or None), ``tests`` (``[(pose variant, sigma, config file)]``).

    Returns:
        ``name``, ``checkpoint``, ``train_s`` (None: reused), ``tests``
        (``{pose variant or None: {sigma: {'metrics', 'test_s'}}}``).
    """
    import torch

    torch.set_num_threads(1)
    run_dir = Path(task['run_dir'])
    console = open(run_dir / 'console.log', 'a', buffering=1)  # kept open: the worker's output
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(console.fileno(), 1)
    os.dup2(console.fileno(), 2)

    from mmengine.config import Config
    from mmengine.runner import Runner

    import mogde_plugin  # noqa: F401  (registers the modules and the checkpoint allow-list)
    from mogde_plugin.analysis.sweep import last_checkpoint

    if task.get('checkpoint'):
        checkpoint, train_s = Path(task['checkpoint']), None
    else:
        started = time.time()
        t0 = time.perf_counter()
        Runner.from_cfg(Config.fromfile(task['train_config'])).train()
        train_s = time.perf_counter() - t0
        checkpoint = last_checkpoint(run_dir, newer_than=started)
    tests: Dict[str, Dict[float, Dict[str, Any]]] = {}
    for variant, sigma, path in task['tests']:
        cfg = Config.fromfile(path)
        cfg.load_from = str(checkpoint)
        t0 = time.perf_counter()
        metrics = dict(Runner.from_cfg(cfg).test())
        tests.setdefault(variant, {})[sigma] = dict(
            metrics=metrics, test_s=time.perf_counter() - t0
        )
    return dict(name=task['name'], checkpoint=str(checkpoint), train_s=train_s, tests=tests)


def reusable_checkpoint(run_dir: Path, train_cfg_text: str, iters: int) -> Optional[Path]:
    """The final checkpoint of an earlier training of the same config in ``run_dir``, or None.

    Reused only when the ``train_config.py`` dumped there is the one this run would write and
    ``last_checkpoint`` names ``iter_<iters>.pth``.
    """
    from mogde_plugin.analysis.sweep import last_checkpoint

    dumped = run_dir / 'train_config.py'
    if not dumped.is_file() or dumped.read_text() != train_cfg_text:
        return None
    try:
        ckpt = last_checkpoint(run_dir)
    except FileNotFoundError:
        return None
    return ckpt if ckpt.name == f'iter_{iters}.pth' else None


def _log_files(run_dir: Path) -> List[Path]:
    from mogde_plugin.analysis.sweep import timestamp_dirs

    out = []
    for sub in [run_dir, *(p for p in run_dir.glob('test_sigma*') if p.is_dir())]:
        for stamp in timestamp_dirs(sub):
            log = sub / stamp / f'{stamp}.log'
            if log.is_file():
                out.append(log)
    return out


def run_all(tasks: List[Dict[str, Any]], jobs: int) -> Dict[str, Dict[str, Any]]:
    """Run the tasks in spawned processes, ``jobs`` at once, printing each new log file.

    Raises:
        RuntimeError: a task failed (its traceback is printed).
    """
    seen = {log for t in tasks for log in _log_files(Path(t['run_dir']))}
    kwargs: Dict[str, Any] = dict(mp_context=multiprocessing.get_context('spawn'))
    if sys.version_info >= (3, 11):
        kwargs['max_tasks_per_child'] = 1
    results: Dict[str, Dict[str, Any]] = {}
    failed = []
    with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, **kwargs) as pool:
        futures = {pool.submit(run_model, t): t for t in tasks}
        pending = set(futures)
        while pending:
            done, pending = concurrent.futures.wait(
                pending, timeout=POLL_S, return_when=concurrent.futures.FIRST_COMPLETED
            )
            for t in tasks:
                for log in _log_files(Path(t['run_dir'])):
                    if log not in seen:
                        seen.add(log)
                        say(f'{t["name"]}: follow {shown_path(log)}')
            for future in done:
                task = futures[future]
                try:
                    results[task['name']] = future.result()
                except Exception:  # reported, then raised below
                    failed.append(task['name'])
                    say(
                        f'{task["name"]} failed (see {shown_path(Path(task["run_dir"]))}/'
                        f'console.log):\n{traceback.format_exc()}'
                    )
                else:
                    r = results[task['name']]
                    how = 'reused' if r['train_s'] is None else f'trained in {r["train_s"]:.0f} s'
                    say(f'{task["name"]}: {how}, tested')
    if failed:
        raise RuntimeError(f'runs failed: {", ".join(failed)}')
    return results


# --------------------------------------------------------------------------- report


def machine_info() -> Dict[str, Any]:
    """Platform, Python, torch, CPU count, date and load average."""
    import torch

    return dict(
        platform=platform.platform(),
        python=platform.python_version(),
        torch=torch.__version__,
        cpu_count=os.cpu_count(),
        date=datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC'),
        loadavg_start=' '.join(f'{x:.2f}' for x in os.getloadavg()),
    )


def _seconds(value: Optional[float]) -> str:
    return 'reused (trained earlier)' if value is None else f'{value:.0f} s'


def header_markdown(doc: Dict[str, Any]) -> str:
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


def _write(path: str, text: str) -> None:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Generate, train, test, report; returns the exit status."""
    args = parse_args(argv)
    t_start = time.perf_counter()
    machine = machine_info()
    from mmengine.config import Config

    import mogde_plugin  # noqa: F401  (registers the modules)

    work = Path(args.work_dir).resolve()
    configs = [Path(c) for c in args.configs]
    try:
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
        input_size = input_size_of(loaded[0], str(configs[0]))
        size = [int(v) for v in args.size]
        label_dir = data_paths.require(
            Path(args.label_dir) if args.label_dir else data_paths.kitti_labels_dir(),
            '--label-dir',
            'the KITTI label files whose layouts are rendered',
        )
        if not label_dir.exists():
            raise FileNotFoundError(f'--label-dir {label_dir} does not exist')
        names = [c.stem for c in configs]
        runs = {n: work / 'runs' / n for n in names}
        train_cfgs = [
            train_config(c, runs[n], work / 'data' / 'train', args.iters, args.seed)
            for c, n in zip(configs, names)
        ]
        val_roots = {s: work / 'data' / f'val_{sigma_tag(s)}' for s in args.sigmas}
    except (FileNotFoundError, ValueError) as err:
        print(f'error: {err}', file=sys.stderr)
        return 2
    iters = int(train_cfgs[0].train_cfg.max_iters)
    batch_size = int(train_cfgs[0].train_dataloader.batch_size)

    # 1. data
    t0 = time.perf_counter()
    common = dict(seed=args.seed, size=size, label_dir=label_dir, workers=args.jobs)
    try:
        folders = [
            prepare_folder(
                work / 'data' / 'train',
                'train',
                num=args.num_train,
                first=0,
                val_fraction=0.0,
                pose_sigma=args.train_sigma,
                **common,
            )
        ]
        for s, root in val_roots.items():
            folders.append(
                prepare_folder(
                    root,
                    'val',
                    num=args.num_val,
                    first=args.num_train,
                    val_fraction=1.0,
                    pose_sigma=s,
                    **common,
                )
            )
    except (FileExistsError, FileNotFoundError, ValueError) as err:
        print(f'error: {err}', file=sys.stderr)
        return 2
    data_s = time.perf_counter() - t0
    for f in folders:
        how = 'reused' if f['reused'] else f'generated in {f["generate_s"]:.1f} s'
        say(f'{f["folder"]}: {how}, converted in {f["convert_s"]:.1f} s')

    # 2. + 3. train and test, one process per config
    tasks = []
    for k, (name, cfg) in enumerate(zip(names, train_cfgs)):
        run_dir = runs[name]
        run_dir.mkdir(parents=True, exist_ok=True)
        text = cfg.pretty_text
        reuse = reusable_checkpoint(run_dir, text, iters) if args.reuse_checkpoints else None
        (run_dir / 'train_config.py').write_text(text)
        variants: List[Optional[str]] = [None] + (list(args.pose_variants) if k == 1 else [])
        tests = []
        for variant in variants:
            for s, root in val_roots.items():
                tag = sigma_tag(s) if variant is None else f'{sigma_tag(s)}_pose-{variant}'
                test_dir = run_dir / f'test_{tag}'
                test_dir.mkdir(parents=True, exist_ok=True)
                path = test_dir / 'test_config.py'
                test_config(configs[k], test_dir, root, args.seed, variant).dump(str(path))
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
    try:
        results = run_all(tasks, args.jobs)
    except RuntimeError as err:
        print(f'error: {err}', file=sys.stderr)
        return 1

    # 4. report
    labels = dict(zip(names, MODEL_LABELS))
    rows_of = {labels[n]: (n, None) for n in names}  # report name -> (run, pose variant)
    rows_of.update({VARIANT_LABELS[v]: (names[1], v) for v in args.pose_variants})
    metrics = {
        label: {s: results[n]['tests'][v][s]['metrics'] for s in args.sigmas}
        for label, (n, v) in rows_of.items()
    }
    report = benchmark_report(metrics)
    machine['loadavg_end'] = ' '.join(f'{x:.2f}' for x in os.getloadavg())
    doc = dict(
        settings=dict(
            configs={labels[n]: shown_path(c) for n, c in zip(names, configs)},
            num_train=args.num_train,
            num_val=args.num_val,
            train_sigma=args.train_sigma,
            sigmas=args.sigmas,
            seed=args.seed,
            iters=iters,
            batch_size=batch_size,
            size=size,
            input_size=input_size,
            jobs=args.jobs,
            label_dir=label_dir.name,
            work_dir=shown_path(work),
        ),
        machine=machine,
        timings=dict(
            data_s=data_s,
            folders=folders,
            train_s={labels[n]: results[n]['train_s'] for n in names},
            test_s={
                label: {f'{s:g}': results[n]['tests'][v][s]['test_s'] for s in args.sigmas}
                for label, (n, v) in rows_of.items()
            },
            total_s=time.perf_counter() - t_start,
        ),
        checkpoints={labels[n]: shown_path(Path(results[n]['checkpoint'])) for n in names},
    )
    raw = dict(doc, metrics={m: {f'{s:g}': v for s, v in by.items()} for m, by in metrics.items()})
    _write(str(work / 'raw_metrics.json'), json.dumps(report_json(raw), indent=1, allow_nan=False))
    text = header_markdown(doc) + '\n' + report_markdown(report)
    print(text, flush=True)
    if args.out:
        _write(args.out, text)
    if args.json:
        _write(args.json, json.dumps(report_json(dict(doc, report=report)), indent=1) + '\n')
    say(f'raw metrics: {shown_path(work / "raw_metrics.json")}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
