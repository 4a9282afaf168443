"""The worker processes of the synthetic-KITTI benchmark run: one spawned process per config.

:func:`mogde_plugin.analysis.synthetic_run.run_benchmark` hands each config to `run_all` as a
task: `run_model` trains it (or reuses the final checkpoint of an identical earlier training,
`reusable_checkpoint`) and tests the checkpoint on every held-out folder, with its console
output in ``<run dir>/console.log``.
"""

from __future__ import annotations

import concurrent.futures
import json
import multiprocessing
import os
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Optional

from mogde_plugin.utils import data_paths

__all__ = [
    'DRAWS_FILE',
    'POLL_S',
    'REUSE_KEY_FILE',
    'reusable_checkpoint',
    'reuse_key',
    'run_all',
    'run_model',
    'say',
]

#: seconds between looks for new log files while the workers run
POLL_S = 10.0

shown_path = data_paths.repo_relative


def say(message: str) -> None:
    """A progress line on stdout, prefixed with the tool's name and the time."""
    print(f'[synthetic_benchmark {time.strftime("%H:%M:%S")}] {message}', flush=True)


def run_model(task: dict[str, Any]) -> dict[str, Any]:
    """In a spawned worker: train one config, then test its final checkpoint on every folder.

    Args:
        task: ``name``, ``run_dir``, ``train_config`` (a config file), ``checkpoint`` (reuse
            it instead of training, or None), ``tests`` (``[(pose variant, sigma, config file)]``).

    Returns:
        ``name``, ``checkpoint``, ``train_s`` (None: reused), ``tests``
        (``{pose variant or None: {sigma: {'metrics', 'test_s'}}}``), ``draws`` (the
        training's first sample ids and augmentation draws, `DrawRecordHook`, kept in
        `DRAWS_FILE`; None for a reused checkpoint whose training did not record them).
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
    from mogde_plugin.analysis.draw_record import DrawRecordHook
    from mogde_plugin.analysis.records import write_text
    from mogde_plugin.analysis.sweep import last_checkpoint

    draws_file = run_dir / DRAWS_FILE
    if task.get('checkpoint'):
        checkpoint, train_s = Path(task['checkpoint']), None
        draws = json.loads(draws_file.read_text()) if draws_file.is_file() else None
    else:
        started = time.time()
        t0 = time.perf_counter()
        runner = Runner.from_cfg(Config.fromfile(task['train_config']))
        recorder = DrawRecordHook(int(task.get('draw_iters', 8)))
        runner.register_hook(recorder)
        runner.train()
        train_s = time.perf_counter() - t0
        checkpoint = last_checkpoint(run_dir, newer_than=started)
        draws = recorder.record
        write_text(draws_file, json.dumps(draws) + '\n')
    tests: dict[Optional[str], dict[float, dict[str, Any]]] = {}
    for variant, sigma, path in task['tests']:
        cfg = Config.fromfile(path)
        cfg.load_from = str(checkpoint)
        t0 = time.perf_counter()
        metrics = dict(Runner.from_cfg(cfg).test())
        tests.setdefault(variant, {})[sigma] = dict(
            metrics=metrics, test_s=time.perf_counter() - t0
        )
    return dict(
        name=task['name'], checkpoint=str(checkpoint), train_s=train_s, tests=tests, draws=draws
    )


#: the file beside ``train_config.py`` that holds what else a reused training must match
REUSE_KEY_FILE = 'reuse_key.json'
#: the file beside it with the training's first sample ids and draws (`DrawRecordHook`)
DRAWS_FILE = 'draws.json'


def reuse_key(train_folder: Path, commit: Optional[str]) -> dict[str, Any]:
    """What a training depends on beyond its config text: the training data's generator
    metadata (``synthetic_meta.json``: sizes, pose sigma, seed, label source ...) and the code's
    commit (None outside a git checkout: then nothing is ever reused)."""
    from mogde_plugin.datasets.synthetic_kitti import META_FILE

    meta_path = Path(train_folder) / META_FILE
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else None
    return {'data': meta, 'commit': commit}


def reusable_checkpoint(
    run_dir: Path, train_cfg_text: str, iters: int, key: Optional[dict[str, Any]] = None
) -> Optional[Path]:
    """The final checkpoint of an earlier training of the same config in ``run_dir``, or None.

    Reused only when the ``train_config.py`` dumped there is the one this run would write, the
    :data:`REUSE_KEY_FILE` there equals ``key`` (:func:`reuse_key`: the same training data and
    the same code; a key with no commit or no data never matches), and ``last_checkpoint``
    names ``iter_<iters>.pth``.
    """
    from mogde_plugin.analysis.sweep import last_checkpoint

    dumped = run_dir / 'train_config.py'
    if not dumped.is_file() or dumped.read_text() != train_cfg_text:
        return None
    if key is None or key.get('commit') is None or key.get('data') is None:
        return None
    key_file = run_dir / REUSE_KEY_FILE
    if not key_file.is_file() or json.loads(key_file.read_text()) != key:
        return None
    try:
        ckpt = last_checkpoint(run_dir)
    except FileNotFoundError:
        return None
    return ckpt if ckpt.name == f'iter_{iters}.pth' else None


def _log_files(run_dir: Path) -> list[Path]:
    from mogde_plugin.analysis.sweep import timestamp_dirs

    out = []
    for sub in [run_dir, *(p for p in run_dir.glob('test_sigma*') if p.is_dir())]:
        for stamp in timestamp_dirs(sub):
            log = sub / stamp / f'{stamp}.log'
            if log.is_file():
                out.append(log)
    return out


def run_all(tasks: list[dict[str, Any]], jobs: int) -> dict[str, dict[str, Any]]:
    """Run the tasks (`run_model`) in spawned processes, ``jobs`` at once, naming each new
    log file.

    Raises:
        RuntimeError: a task failed (its traceback is printed).
    """
    seen = {log for t in tasks for log in _log_files(Path(t['run_dir']))}
    kwargs: dict[str, Any] = dict(mp_context=multiprocessing.get_context('spawn'))
    if sys.version_info >= (3, 11):
        kwargs['max_tasks_per_child'] = 1
    results: dict[str, dict[str, Any]] = {}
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
