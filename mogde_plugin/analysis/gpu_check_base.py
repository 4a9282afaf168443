"""What every part of the GPU check (:mod:`mogde_plugin.analysis.gpu_check`) shares.

- `cuda_problem`: why a device cannot run the check (None when it can);
- `gpu_info`: the GPU's name, memory, compute capability and CUDA / cuDNN / driver / numba
  versions, for the report;
- `start_memory_count`: the CUDA memory counter a check reads to show that it ran on the GPU;
- `say`, `error_text`, `number_text`: the progress line and the texts of an error and a figure.
"""

from __future__ import annotations

import subprocess
from typing import Any, Optional

import torch

__all__ = [
    'cuda_problem',
    'error_text',
    'gpu_info',
    'number_text',
    'say',
    'start_memory_count',
]


def say(message: str) -> None:
    """One progress line on stdout, flushed."""
    print(f'[gpu_check] {message}', flush=True)


def error_text(err: BaseException) -> str:
    """An exception as one line: ``'<type>: <message>'``."""
    return f'{type(err).__name__}: {err}'


def number_text(value: Optional[float], digits: int = 3) -> str:
    """A figure with ``digits`` decimals, ``'none'`` for None."""
    return 'none' if value is None else f'{value:.{digits}f}'


def cuda_problem(device: str) -> Optional[str]:
    """Why ``device`` cannot be used (one line), or None when it is a usable CUDA device."""
    try:
        dev = torch.device(device)
    except RuntimeError as err:
        return f'--device {device!r} is not a torch device ({err})'
    if dev.type != 'cuda':
        return f'--device {device!r} is not a CUDA device (give cuda or cuda:N)'
    if not torch.cuda.is_available():
        return (
            f'CUDA is not available (torch {torch.__version__}, built for CUDA '
            f'{torch.version.cuda or "none"}): this check needs an NVIDIA GPU'
        )
    count = torch.cuda.device_count()
    if dev.index is not None and dev.index >= count:
        return f'--device {device}: CUDA is available with {count} device(s) only'
    return None


def _driver_version() -> Optional[str]:
    try:
        out = subprocess.run(
            ['nvidia-smi', '--query-gpu=driver_version', '--format=csv,noheader'],
            capture_output=True,
            text=True,
            check=True,
            timeout=30,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    lines = out.strip().splitlines()
    return lines[0].strip() if lines else None


def gpu_info(device: str) -> dict[str, Any]:
    """The GPU the check runs on: name, memory, compute capability, CUDA / cuDNN / driver.

    Returns:
        ``gpu_name``, ``gpu_memory_gib``, ``compute_capability`` (``'9.0'``), ``gpu_count``,
        ``cuda_runtime`` (torch's CUDA version), ``cudnn`` (its version number), ``driver``
        (``nvidia-smi``'s driver version, None without it) and ``numba`` (its version).
    """
    import numba

    dev = torch.device(device)
    props = torch.cuda.get_device_properties(dev)
    return dict(
        gpu_name=props.name,
        gpu_memory_gib=round(props.total_memory / 2**30, 1),
        compute_capability=f'{props.major}.{props.minor}',
        gpu_count=torch.cuda.device_count(),
        cuda_runtime=torch.version.cuda,
        cudnn=torch.backends.cudnn.version(),
        driver=_driver_version(),
        numba=numba.__version__,
    )


def start_memory_count(dev: torch.device) -> int:
    """On CUDA: reset the peak-memory counter and return the bytes allocated now (after
    this, ``torch.cuda.max_memory_allocated(dev) > start`` means something new was allocated
    there); 0 elsewhere."""
    if dev.type != 'cuda':
        return 0
    torch.cuda.synchronize(dev)
    torch.cuda.reset_peak_memory_stats(dev)
    return torch.cuda.memory_allocated(dev)
