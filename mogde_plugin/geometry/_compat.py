"""numpy <-> torch bridge for the geometry functions (one decorator, used everywhere).

Every public geometry function is written once, in torch. Decorated with
:func:`numpy_compatible`, it also accepts numpy arrays: when at least one positional or keyword
argument is a ``numpy.ndarray``, every ndarray argument is converted to a float64 torch tensor
(boolean arrays stay boolean), the torch function runs, and every tensor in the result (a
tensor, or a tuple / list of tensors) comes back as a numpy array (float64, or bool for masks).
Python scalars pass through unchanged, so ``pose_to_rotation(np.array([0.1]), 0.0)`` works.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, TypeVar

import numpy as np
import torch

F = TypeVar('F', bound=Callable[..., Any])

__all__ = ['numpy_compatible', 'as_tensor', 'solve3']


def _np_to_torch(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        if x.dtype == np.bool_:
            return torch.from_numpy(x.copy())
        return torch.from_numpy(np.asarray(x, dtype=np.float64).copy())
    return x


def _torch_to_np(x: Any) -> Any:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    if isinstance(x, tuple):
        return tuple(_torch_to_np(v) for v in x)
    if isinstance(x, list):
        return [_torch_to_np(v) for v in x]
    return x


def numpy_compatible(fn: F) -> F:
    """Let a torch geometry function take numpy arrays and then return numpy arrays.

    Args:
        fn: A function whose array arguments and results are torch tensors.

    Returns:
        The wrapped function. With no ndarray among its arguments it behaves exactly like ``fn``
        (tensors in, tensors out, autograd intact); with any ndarray argument, all ndarrays are
        converted to float64 tensors and all tensor results back to ndarrays.
    """

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        use_np = any(isinstance(a, np.ndarray) for a in args) or any(
            isinstance(v, np.ndarray) for v in kwargs.values()
        )
        if not use_np:
            return fn(*args, **kwargs)
        args = tuple(_np_to_torch(a) for a in args)
        kwargs = {k: _np_to_torch(v) for k, v in kwargs.items()}
        return _torch_to_np(fn(*args, **kwargs))

    return wrapper  # type: ignore[return-value]


def as_tensor(x: Any, like: torch.Tensor | None = None) -> torch.Tensor:
    """Convert a Python number / tensor to a floating tensor (on ``like``'s device / dtype).

    Args:
        x: A tensor, Python number or sequence of numbers.
        like: Optional reference tensor; when ``x`` is not already a floating tensor it is created
            with ``like``'s dtype and device.

    Returns:
        A floating-point tensor. Existing floating tensors are returned unchanged (no copy).
    """
    if isinstance(x, torch.Tensor) and x.is_floating_point():
        return x
    if like is not None:
        return torch.as_tensor(x, dtype=like.dtype, device=like.device)
    t = torch.as_tensor(x)
    return t if t.is_floating_point() else t.to(torch.get_default_dtype())


def solve3(M: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``M^-1 x`` for a batch of 3x3 matrices and 3-vectors, broadcasting the batch dims.

    Args:
        M: ``(..., 3, 3)``.
        x: ``(..., 3)``.

    Returns:
        ``(..., 3)`` (batch dims broadcast).
    """
    batch = torch.broadcast_shapes(M.shape[:-2], x.shape[:-1])
    M = M.expand(*batch, 3, 3)
    x = x.expand(*batch, 3)
    return torch.linalg.solve(M, x[..., None])[..., 0]
