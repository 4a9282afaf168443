"""Let torch >= 2.6 load mmengine 0.10.7's own checkpoints with ``weights_only=True``.

Since torch 2.6 ``torch.load`` defaults to ``weights_only=True``, which refuses any global
that is not allow-listed. mmengine 0.10.7 calls ``torch.load`` without ``weights_only`` and
its checkpoints hold, besides tensors, a few plain objects:

- the message hub's ``HistoryBuffer`` (``mmengine.logging.history_buffer``), whose
  ``_statistics_methods`` dict is pickled as ``getattr(HistoryBuffer, 'min')`` etc.;
- numpy arrays, scalars and dtypes (log scalars, the RNG seed, metric values).

so ``mim train ... --resume`` and ``mim test ... --checkpoint`` fail with an
``UnpicklingError``. Rather than turning ``weights_only`` off (which would let any pickle in
the process run arbitrary code), :func:`allow_mmengine_checkpoint_globals` adds exactly those
types to torch's allow-list. ``getattr`` is not allow-listed: the pickle's
``__builtin__.getattr`` reference is mapped to :func:`_history_buffer_attribute`, which only
returns HistoryBuffer's own statistics methods and refuses everything else.

A checkpoint given to a command must also be one of the model the command builds: mmengine's
``load_checkpoint`` (and mmdet3d's ``init_model``) load non-strictly and only log the weights
that do not fit, so a checkpoint of another model would run with random weights.
:func:`read_checkpoint` reads a checkpoint (a file that is none is named) and
:func:`check_checkpoint_matches` refuses one whose weights are not exactly the model's, in
one line that names the file and counts what differs.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

_REGISTERED = False


def _history_buffer_attribute(obj: Any, name: str) -> Any:
    """Restricted ``getattr`` for unpickling: only ``HistoryBuffer.<statistics method>``.

    Raises:
        ValueError: for any other object or attribute.
    """
    from mmengine.logging.history_buffer import HistoryBuffer

    allowed = set(getattr(HistoryBuffer, '_statistics_methods', {})) | {
        'min',
        'max',
        'mean',
        'current',
    }
    if obj is HistoryBuffer and name in allowed and not name.startswith('_'):
        return getattr(HistoryBuffer, name)
    raise ValueError(
        f'checkpoint asks for getattr({obj!r}, {name!r}); only HistoryBuffer statistics '
        'methods are allowed when loading with weights_only=True'
    )


def _numpy_globals() -> list:
    """Numpy types that appear in mmengine checkpoints (arrays, scalars, dtypes)."""
    try:  # numpy >= 2 moved numpy.core to numpy._core
        from numpy._core import multiarray
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core import multiarray
    dtype_classes = {type(np.dtype(t)) for t in set(np.sctypeDict.values())}
    scalar_types = set(np.sctypeDict.values())
    core = 'numpy.core.multiarray'
    return [
        (multiarray._reconstruct, f'{core}._reconstruct'),
        (multiarray.scalar, f'{core}.scalar'),
        np.ndarray,
        np.dtype,
        *sorted(dtype_classes, key=str),
        *sorted(scalar_types, key=str),
    ]


def allow_mmengine_checkpoint_globals() -> None:
    """Allow-list the globals of mmengine checkpoints for ``torch.load(weights_only=True)``.

    Idempotent; a no-op on torch versions without ``torch.serialization.add_safe_globals``.
    Called when :mod:`mogde_plugin` is imported (``custom_imports`` in a config does that
    before mmengine's runner loads or resumes a checkpoint).
    """
    global _REGISTERED
    if _REGISTERED or not hasattr(torch.serialization, 'add_safe_globals'):
        return
    from mmengine.logging.history_buffer import HistoryBuffer

    torch.serialization.add_safe_globals(
        [
            HistoryBuffer,
            (_history_buffer_attribute, '__builtin__.getattr'),
            (_history_buffer_attribute, 'builtins.getattr'),
            *_numpy_globals(),
        ]
    )
    _REGISTERED = True


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read a checkpoint on the CPU with ``weights_only=True`` (the allow-list above).

    Args:
        path: a ``.pth`` file: mmengine's ``{'meta': ..., 'state_dict': ...}`` or a bare
            state dict.

    Returns:
        ``{'meta': dict, 'state_dict': {name: tensor}}``, the ``module.`` prefix of a
        DataParallel model removed from the names (as mmengine's ``load_checkpoint`` does).

    Raises:
        FileNotFoundError: no such file (named).
        ValueError: the file is not a torch checkpoint, or holds no state dict (named).
    """
    import pickle
    import zipfile

    if not os.path.isfile(path):
        raise FileNotFoundError(f'checkpoint not found: {path}')
    allow_mmengine_checkpoint_globals()
    try:
        data = torch.load(str(path), map_location='cpu', weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, zipfile.BadZipFile, OSError) as err:
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise ValueError(f'{path}: not a readable torch checkpoint ({first[:200]})') from None
    if isinstance(data, Mapping) and isinstance(data.get('state_dict'), Mapping):
        state, meta = data['state_dict'], data.get('meta') or {}
    elif (
        isinstance(data, Mapping)
        and data
        and all(isinstance(v, torch.Tensor) for v in data.values())
    ):
        state, meta = data, {}
    else:
        raise ValueError(
            f'{path}: no state dict (expected {{"meta": ..., "state_dict": ...}} as mmengine '
            'saves, or a dict of tensors)'
        )
    state = {re.sub(r'^module\.', '', str(k)): v for k, v in state.items()}
    return dict(meta=dict(meta), state_dict=state)


def check_checkpoint_matches(
    model: torch.nn.Module,
    state_dict: Mapping[str, torch.Tensor],
    path: str | os.PathLike,
    where: str = 'the model',
) -> None:
    """Refuse a checkpoint whose weights are not exactly those of ``model``.

    Args:
        model: the built model.
        state_dict: the checkpoint's weights (:func:`read_checkpoint`).
        path: the checkpoint file, for the message.
        where: what the model is, for the message (e.g. its config file).

    Raises:
        ValueError: ``"<path>: not a checkpoint of <where>: N of its M weights missing (e.g.
            backbone.conv1.weight), K unexpected (e.g. weight), J of another shape (e.g.
            head.cls.weight (3, 64) here, (8, 64) in the model)"``.
    """
    own = model.state_dict()
    missing = [k for k in own if k not in state_dict]
    unexpected = [k for k in state_dict if k not in own]
    reshaped = [
        k
        for k in own
        if k in state_dict
        and hasattr(state_dict[k], 'shape')
        and tuple(state_dict[k].shape) != tuple(own[k].shape)
    ]
    if not (missing or unexpected or reshaped):
        return
    parts = []
    if missing:
        parts.append(f'{len(missing)} of its {len(own)} weights missing (e.g. {missing[0]})')
    if unexpected:
        parts.append(f'{len(unexpected)} unexpected (e.g. {unexpected[0]})')
    if reshaped:
        k = reshaped[0]
        parts.append(
            f'{len(reshaped)} of another shape (e.g. {k} {tuple(state_dict[k].shape)} here, '
            f'{tuple(own[k].shape)} in the model)'
        )
    raise ValueError(
        f'{path}: not a checkpoint of {where}: {", ".join(parts)}; expected a checkpoint '
        'saved from this config'
    )


def check_checkpoint_file(cfg: Any, path: str | os.PathLike, where: str = 'the config') -> None:
    """Build ``cfg.model`` (mmengine ``Config``; registries filled by the caller) and refuse
    the checkpoint ``path`` unless its weights are exactly that model's.

    For commands that hand the checkpoint to mmengine's ``Runner`` (``load_from``), which
    loads it non-strictly: call this before the runner starts.

    Raises:
        FileNotFoundError / ValueError: as :func:`read_checkpoint` and
            :func:`check_checkpoint_matches`.
    """
    from mmdet3d.registry import MODELS
    from mmengine.registry import init_default_scope

    state = read_checkpoint(path)['state_dict']
    init_default_scope(cfg.get('default_scope', 'mmdet3d'))
    check_checkpoint_matches(MODELS.build(cfg.model), state, path, where)
