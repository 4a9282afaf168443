"""The config file of a command: found, holding the keys the command reads, overridden only
where the config has a place for the override.

- `load_config`: the file read with mmengine (a missing file or a file that is not Python is
  named), ``--cfg-options`` overrides checked (`check_cfg_options`) and merged, then the keys
  the command needs checked (`require_config_keys`);
- `require_config_keys`: dotted keys (``'test_dataloader.dataset.pipeline'``) that must be
  there; a missing one raises :class:`ConfigKeyError` naming the file and the key, with the
  config's closest key when there is one (a misspelling: ``did you mean 'test_dataloadr'?``);
- `check_cfg_options`: an override ``a.b.c=v`` may add a new last key ``c``, as mmengine's
  ``--cfg-options`` does, but ``a`` and ``a.b`` must be in the config (or ``a`` one of the
  top-level keys mmengine's ``Runner`` reads, `RUNNER_KEYS`): mmengine would otherwise add
  ``foo.bar=1`` as a new key that nothing reads, and the run would go on as if the option had
  not been given.

The key sets of :data:`TEST_PIPELINE_KEYS` and :data:`TRAINING_KEYS` are what the commands
that build a detector and run its test pipeline (demo, ONNX export, benchmark inference) and
the commands that train (sweep, benchmark training step) read.
"""

from __future__ import annotations

import difflib
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Optional

__all__ = [
    'RUNNER_KEYS',
    'TEST_PIPELINE_KEYS',
    'TRAINING_KEYS',
    'ConfigKeyError',
    'check_cfg_options',
    'load_config',
    'require_config_keys',
]

#: keys of a detector's test: the model and the test pipeline
TEST_PIPELINE_KEYS: tuple[str, ...] = ('model', 'test_dataloader.dataset.pipeline')
#: keys of a training: the model, the training data, loop and optimiser
TRAINING_KEYS: tuple[str, ...] = ('model', 'train_dataloader.dataset', 'train_cfg', 'optim_wrapper')
#: the top-level keys mmengine's ``Runner.from_cfg`` reads (the arguments of ``Runner``)
RUNNER_KEYS: frozenset[str] = frozenset(
    {
        'model',
        'work_dir',
        'train_dataloader',
        'val_dataloader',
        'test_dataloader',
        'train_cfg',
        'val_cfg',
        'test_cfg',
        'auto_scale_lr',
        'optim_wrapper',
        'param_scheduler',
        'val_evaluator',
        'test_evaluator',
        'default_hooks',
        'custom_hooks',
        'data_preprocessor',
        'load_from',
        'resume',
        'launcher',
        'env_cfg',
        'log_processor',
        'log_level',
        'visualizer',
        'default_scope',
        'randomness',
        'experiment_name',
    }
)


class ConfigKeyError(KeyError):
    """A config key a command needs is missing, or an override names no key of the config.

    Args:
        message: the whole message (file, key, what was expected); ``str()`` gives it
            unquoted, unlike ``KeyError``'s.
    """

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:
        return self.message


def _keys(node: Any) -> list[str]:
    """The keys below a config node (dict keys, or the indices of a list) as strings."""
    if isinstance(node, (list, tuple)):
        return [str(i) for i in range(len(node))]
    if hasattr(node, 'keys'):
        return [str(k) for k in node.keys()]
    return []


def _child(node: Any, part: str) -> tuple[bool, Any]:
    """``(found, value)`` of one part of a dotted key below ``node``."""
    if isinstance(node, (list, tuple)):
        if part.isdigit() and int(part) < len(node):
            return True, node[int(part)]
        return False, None
    if hasattr(node, 'keys') and part in node.keys():
        return True, node[part]
    return False, None


def _suggestion(part: str, node: Any, prefix: str) -> str:
    """``"; did you mean 'prefix.close'?"`` for the closest key below ``node``, else ''."""
    close = difflib.get_close_matches(part, _keys(node), n=1, cutoff=0.6)
    return f"; did you mean '{prefix}{close[0]}'?" if close else ''


def _missing_part(cfg: Any, key: str) -> Optional[tuple[str, str]]:
    """The first part of the dotted ``key`` that ``cfg`` lacks, as ``(the key up to it, the
    suggestion text)``; None when the whole key is there."""
    node, done = cfg, []
    for part in key.split('.'):
        found, value = _child(node, part)
        if not found:
            prefix = '.'.join(done) + '.' if done else ''
            return prefix + part, _suggestion(part, node, prefix)
        node = value
        done.append(part)
    return None


def require_config_keys(
    cfg: Any, keys: Iterable[str], where: str | os.PathLike, purpose: str = ''
) -> None:
    """Check that ``cfg`` holds every dotted key of ``keys``.

    Args:
        cfg: an mmengine ``Config`` (or any nested mapping).
        keys: dotted keys, e.g. ``'test_dataloader.dataset.pipeline'``.
        where: the config file, for the message.
        purpose: what the keys are needed for (``'the demo builds the detector ...'``).

    Raises:
        ConfigKeyError: ``"<where>: no key 'test_dataloader' (needed by ...); did you mean
            'test_dataloadr'?"`` for the first missing key.
    """
    for key in keys:
        missing = _missing_part(cfg, key)
        if missing is not None:
            part, hint = missing
            need = f' ({purpose})' if purpose else ''
            what = f"no key '{part}'" if part == key else f"no key '{part}' (of '{key}')"
            raise ConfigKeyError(f'{where}: {what}{need}{hint}')


def check_cfg_options(cfg: Any, options: Mapping[str, Any], where: str | os.PathLike) -> None:
    """Check that every ``--cfg-options`` key has its place in ``cfg`` (module docstring).

    Args:
        cfg: the config before the overrides.
        options: ``{dotted key: value}``, as mmengine's ``DictAction`` parses ``key=value``.
        where: the config file, for the message.

    Raises:
        ConfigKeyError: naming the option, the config and the part of the key it lacks (and
            the config's closest key), or the part that is a value, not a dict.
    """
    for key in options:
        parts = str(key).split('.')
        found, _ = _child(cfg, parts[0])
        if not found and parts[0] in RUNNER_KEYS:
            continue  # a Runner key the config leaves at its default: anything may go below it
        node, done = cfg, []
        for part in parts[:-1] if found else parts[:1]:
            ok, value = _child(node, part)
            if not ok:
                prefix = '.'.join(done) + '.' if done else ''
                hint = _suggestion(part, node, prefix)
                raise ConfigKeyError(
                    f"--cfg-options {key}: {where} has no key '{prefix}{part}'{hint} (an "
                    'override may add a last key to a dict the config has, or set a key '
                    "mmengine's Runner reads)"
                )
            done.append(part)
            if not isinstance(value, (list, tuple)) and not hasattr(value, 'keys'):
                raise ConfigKeyError(
                    f"--cfg-options {key}: in {where}, '{'.'.join(done)}' is {value!r}, not a "
                    'dict or list to set a key in'
                )
            node = value


def load_config(
    path: str | os.PathLike,
    required: Sequence[str] = (),
    cfg_options: Optional[Mapping[str, Any]] = None,
    purpose: str = '',
) -> Any:
    """Read a config file for a command, checked.

    Args:
        path: the config file.
        required: dotted keys the command reads (`require_config_keys`), checked after the
            overrides are merged.
        cfg_options: ``--cfg-options`` overrides (``{dotted key: value}``), checked by
            `check_cfg_options` and merged.
        purpose: what the keys are needed for, for the message.

    Returns:
        the mmengine ``Config``.

    Raises:
        FileNotFoundError: no such file (named).
        ValueError: the file is not valid Python (named, with the line).
        ConfigKeyError: a bad override or a missing key.
    """
    from mmengine.config import Config

    if not Path(path).is_file():
        raise FileNotFoundError(f'config not found: {path}')
    try:
        cfg = Config.fromfile(str(path))
    except SyntaxError as err:
        raise ValueError(
            f'{path}: not a valid config file ({err.msg}, line {err.lineno})'
        ) from None
    if cfg_options:
        check_cfg_options(cfg, cfg_options, path)
        cfg.merge_from_dict(dict(cfg_options))
    require_config_keys(cfg, required, path, purpose)
    return cfg
