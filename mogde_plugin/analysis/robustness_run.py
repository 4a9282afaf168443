"""Running the pose-robustness benchmark planned from :mod:`mogde_plugin.analysis.robustness`.

``tools/analysis_tools/robustness_eval.py`` is the command line over `main`:

- `parse_args`: the command line (``--models NAME=CONFIG:CHECKPOINT ...``, ``--sigmas``,
  ``--seed``, ``--work-dir``, ``--out-dir``, ``--json``, ``--cfg-options``);
- `plan_runs`: every model loaded and checked (files, names, same test data), and one test
  config per model and sigma (:func:`mogde_plugin.analysis.config_variants.perturbed_config`),
  before any test loop runs;
- `run_test`: one config's test loop through mmengine's ``Runner`` in this process;
- `main`: the plan, the runs (runner output sent to stderr by `stdout_to_stderr`) and the
  report (markdown or JSON on stdout; ``robustness.csv`` / ``robustness.md`` with
  ``--out-dir``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Optional

from mogde_plugin.analysis.config_variants import perturbed_config
from mogde_plugin.analysis.records import write_text
from mogde_plugin.analysis.robustness import (
    benchmark_rows,
    car_ap40,
    check_same_test_data,
    comparison_label,
    evaluation_data_key,
    parse_model_spec,
    rows_to_csv,
    rows_to_markdown,
    sigma_list,
    trained_config_differences,
)

__all__ = [
    'DEFAULT_SIGMAS',
    'DEFAULT_WORK_ROOT',
    'checkpoint_training',
    'main',
    'parse_args',
    'plan_runs',
    'run_test',
    'stdout_to_stderr',
]

#: The sigmas (degrees) of a benchmark when ``--sigmas`` is not given (the paper's Table 3).
DEFAULT_SIGMAS = (0.0, 1.0, 2.0, 3.0)
#: The work-dir root of the runs when ``--work-dir`` is not given.
DEFAULT_WORK_ROOT = Path('work_dirs') / 'robustness'


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    """The benchmark's command-line arguments (``sys.argv[1:]`` when ``argv`` is None)."""
    from mmengine.config import DictAction

    parser = argparse.ArgumentParser(
        description='Pose-robustness benchmark (paper Table 3): several checkpoints, the same '
        'perturbed images.'
    )
    parser.add_argument(
        '--models',
        nargs='+',
        required=True,
        metavar='NAME=CONFIG:CHECKPOINT',
        help='the models to compare, each an unperturbed test config and its checkpoint',
    )
    parser.add_argument(
        '--sigmas',
        type=float,
        nargs='+',
        default=list(DEFAULT_SIGMAS),
        help='std of the pitch and roll perturbation, degrees (default: 0 1 2 3; 0 is added)',
    )
    parser.add_argument('--seed', type=int, default=0, help='RandomCameraPose seed (default 0)')
    parser.add_argument(
        '--work-dir', help='runner output (default: work_dirs/robustness/<name>/sigma_<s>)'
    )
    parser.add_argument('--out-dir', help='write robustness.csv and robustness.md here')
    parser.add_argument('--json', action='store_true', help='print one JSON object instead')
    parser.add_argument(
        '--cfg-options',
        nargs='+',
        action=DictAction,
        help='override settings of every config (as in mmdet3d tools/test.py), applied first',
    )
    return parser.parse_args(argv)


def _tag(sigma: float) -> str:
    """Work-dir folder name of one sigma (``sigma_0``, ``sigma_1p5``)."""
    return 'sigma_' + re.sub(r'[^0-9]', 'p', f'{sigma:g}')


def checkpoint_training(checkpoint: str, tested: Any, name: str) -> dict[str, Any]:
    """What a checkpoint records of its training, checked against the config it is tested as.

    mmengine's ``Runner`` stores the training config as ``meta['cfg']``;
    ``MoGDEProvenanceHook`` adds the code's commit (``meta['mogde_provenance']``).

    Args:
        checkpoint: the checkpoint file.
        tested: the loaded config it is tested under (after ``--cfg-options``).
        name: the model's name, for the error.

    Returns:
        ``trained_commit`` (None: not recorded), ``trained_uncommitted`` (None: not recorded),
        ``trained_at`` (``meta['time']``, None: not recorded) and ``experiment``.

    Raises:
        ValueError: the file is no readable checkpoint, its meta holds no training config,
            or that config's model differs from the tested one (`trained_config_differences`).
    """
    import pickle
    import zipfile

    import torch
    from mmengine.config import Config

    from mogde_plugin.utils.checkpoint import allow_mmengine_checkpoint_globals
    from mogde_plugin.utils.provenance import PROVENANCE_KEY

    allow_mmengine_checkpoint_globals()
    try:
        data = torch.load(checkpoint, map_location='cpu', weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, zipfile.BadZipFile, OSError) as err:
        first = (str(err).strip().splitlines() or [type(err).__name__])[0][:200]
        raise ValueError(
            f'model {name!r}: {checkpoint} is not a readable checkpoint ({first})'
        ) from None
    meta = data.get('meta') if isinstance(data, dict) else None
    if not isinstance(meta, dict) or not isinstance(meta.get('cfg'), str):
        raise ValueError(
            f"model {name!r}: {checkpoint} has no training config in its meta (meta['cfg'], "
            "which mmengine's Runner saves): cannot check that it is the tested model"
        )
    trained = Config.fromstring(meta['cfg'], '.py')
    why = trained_config_differences(trained.get('model', {}), tested.get('model', {}))
    if why:
        raise ValueError(
            f'model {name!r}: {checkpoint} was trained as another model than its config '
            f'describes: {"; ".join(why)}'
        )
    provenance = meta.get(PROVENANCE_KEY) or {}
    return dict(
        trained_commit=provenance.get('git_commit'),
        trained_uncommitted=provenance.get('git_uncommitted'),
        trained_at=meta.get('time'),
        experiment=meta.get('experiment_name'),
    )


def plan_runs(
    args: argparse.Namespace,
) -> tuple[dict[str, dict[str, str]], list[tuple[str, float, Any]]]:
    """Load and check every model and make every run's config, before any test loop runs.

    Args:
        args: what `parse_args` returns.

    Returns:
        ``({name: {'comparison', 'config', 'checkpoint', 'trained_commit', ...}},
        [(name, sigma, run config)])`` (`checkpoint_training` for the training's record),
        the runs in the order of the models, then of :func:`sigma_list` (0 first); each run
        works in ``<work dir>/<name>/sigma_<s>``.

    Raises:
        FileNotFoundError: a config or checkpoint that does not exist.
        ValueError: a bad model spec, a repeated name, models tested on different data, a
            test set-up the perturbation cannot be undone on, a checkpoint trained as another
            model than its config (`checkpoint_training`) or whose weights are not that
            model's (``check_checkpoint_file``).
        ConfigKeyError: a bad ``--cfg-options`` override (``load_config``).
    """
    from mogde_plugin.utils.checkpoint import check_checkpoint_file
    from mogde_plugin.utils.config_checks import load_config

    specs = [parse_model_spec(s) for s in args.models]
    names = [name for name, _, _ in specs]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f'model names must be distinct; repeated: {", ".join(repeated)}')
    sigmas = sigma_list(args.sigmas)
    work_root = Path(args.work_dir or DEFAULT_WORK_ROOT)
    stamp = time.strftime('%Y%m%d_%H%M%S')
    models: dict[str, dict[str, str]] = {}
    keys = {}
    runs: list[tuple[str, float, Any]] = []
    for name, config, checkpoint in specs:
        for what, path in (('config', config), ('checkpoint', checkpoint)):
            if not Path(path).is_file():
                raise FileNotFoundError(f'model {name!r}: {what} {path} does not exist')
        cfg = load_config(config, cfg_options=args.cfg_options)
        models[name] = dict(
            comparison=comparison_label(cfg, config),
            config=config,
            checkpoint=checkpoint,
            **checkpoint_training(checkpoint, cfg, name),
        )
        keys[name] = evaluation_data_key(cfg, config)
        check_checkpoint_file(cfg, checkpoint, config)
        for sigma in sigmas:
            run = perturbed_config(
                cfg,
                sigma,
                args.seed,
                checkpoint,
                str(work_root / name / _tag(sigma)),
                f'robustness_{name}_{_tag(sigma)}_{stamp}',
                config,
            )
            runs.append((name, sigma, run))
    check_same_test_data(keys)
    return models, runs


def run_test(cfg: Any) -> dict[str, float]:
    """Build a ``Runner`` from ``cfg`` (an mmengine ``Config``) and run its test loop; returns
    the metrics."""
    from mmengine.runner import Runner

    runner = Runner.from_cfg(cfg)
    return dict(runner.test())


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[None]:
    """Send everything written to file descriptor 1 to 2 meanwhile (runner logs, progress bars
    that hold the original ``sys.stdout``), so that stdout is left to the report."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the benchmark of the command line ``argv``; returns the exit status (2, with the
    reason on stderr, for missing files or an unfair or malformed plan; 0 otherwise)."""
    args = parse_args(argv)
    import mogde_plugin  # noqa: F401  (registers the transforms, the metric, the checkpoint fix)

    try:
        models, runs = plan_runs(args)
    except (FileNotFoundError, ValueError) as err:
        print(f'error: {err}', file=sys.stderr)
        return 2

    results: dict[str, dict[float, dict[str, list[float]]]] = {name: {} for name in models}
    for name, sigma, cfg in runs:
        with stdout_to_stderr():
            print(
                f'=== {name} ({models[name]["comparison"]}), sigma = {sigma:g} degrees ===',
                flush=True,
            )
            results[name][sigma] = car_ap40(run_test(cfg))

    rows = benchmark_rows(results, models, args.seed)
    markdown = rows_to_markdown(rows, args.seed)
    if args.out_dir:
        out = Path(args.out_dir)
        write_text(out / 'robustness.csv', rows_to_csv(rows))
        write_text(out / 'robustness.md', markdown)
    if args.json:
        print(json.dumps(dict(seed=args.seed, models=models, rows=rows)))
    else:
        print(markdown)
    return 0
