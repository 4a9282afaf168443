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
"""

from __future__ import annotations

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
