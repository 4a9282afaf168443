"""What the integration tests share: mmdet3d's own entry points, runs as subprocesses, a
training config derived from a kitti-mini one and the per-iteration records of
``_train_support``.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / 'demo' / 'data' / 'kitti'
#: the folder of ``_train_support`` (put on the training processes' ``PYTHONPATH``)
SUPPORT_DIR = Path(__file__).resolve().parent
#: state-dict prefix of the pose head in ``MoGDEMono3D``
POSE_HEAD_PREFIX = 'gde.pose_head.'


def mim() -> list[str]:
    """The ``mim`` command (openmim)."""
    exe = shutil.which('mim')
    if exe is None:
        raise RuntimeError('openmim is not installed (tools/install.sh installs it)')
    return [exe]


def train_script() -> Path:
    """mmdet3d's ``tools/train.py``, found where ``mim train mmdet3d`` finds it."""
    spec = importlib.util.find_spec('mmdet3d')
    if spec is None or spec.origin is None:
        raise RuntimeError('mmdet3d is not installed')
    pkg = Path(spec.origin).parent
    for script in (pkg / '.mim' / 'tools' / 'train.py', pkg / 'tools' / 'train.py'):
        if script.is_file():
            return script
    raise RuntimeError(f'mmdet3d at {pkg} has no tools/train.py')


def train_command(config: Path, work_dir: Path, *args: str) -> list[str]:
    """One training process: ``tools/train.py CONFIG --work-dir DIR --launcher none ARGS``."""
    return [
        sys.executable,
        str(train_script()),
        str(config),
        '--work-dir',
        str(work_dir),
        '--launcher',
        'none',
        *args,
    ]


def free_port() -> int:
    """A TCP port of this host that is free now (for torch.distributed's rendezvous)."""
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def env(threads: int = 2) -> dict[str, str]:
    """The environment of a run: warnings off, ``threads`` OpenMP threads, and
    ``_train_support`` importable."""
    path = os.pathsep.join(p for p in (str(SUPPORT_DIR), os.environ.get('PYTHONPATH')) if p)
    return dict(os.environ, PYTHONWARNINGS='ignore', OMP_NUM_THREADS=str(threads), PYTHONPATH=path)


def run(args: list[str], cwd: Path = ROOT, threads: int = 2, timeout: float = 900) -> str:
    """Run a command to its end; its output, or an assertion error with the output's tail."""
    res = subprocess.run(
        args, cwd=cwd, env=env(threads), capture_output=True, text=True, timeout=timeout
    )
    out = res.stdout + res.stderr
    assert res.returncode == 0, f'{" ".join(args)} failed:\n{out[-6000:]}'
    return out


def start(args: list[str], log: Path, threads: int = 1) -> subprocess.Popen:
    """Start a command in the background, in a process group of its own, its output going to
    the file ``log``."""
    with log.open('w') as out:
        return subprocess.Popen(
            args,
            cwd=ROOT,
            env=env(threads),
            stdout=out,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )


def stop(procs: list[subprocess.Popen]) -> None:
    """SIGKILL the process groups of the commands of :func:`start` that still run."""
    for proc in procs:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def finish(proc: subprocess.Popen, log: Path, timeout: float = 900) -> None:
    """Wait for a command of :func:`start`; an assertion error with its log if it failed."""
    rc = proc.wait(timeout=timeout)
    assert rc == 0, f'{" ".join(proc.args)} failed:\n{log.read_text()[-6000:]}'


def convert_kitti_mini(dst: Path) -> Path:
    """The embedded frames copied to ``dst/kitti`` with infos freshly written there."""
    root = dst / 'kitti'
    shutil.copytree(DEMO, root)
    run(
        [
            sys.executable,
            'tools/dataset_converters/create_kitti_infos.py',
            '--root',
            str(root),
            '--out-dir',
            str(root),
        ]
    )
    assert (root / 'kitti_infos_train.pkl').is_file()
    return root


def write_train_config(
    path: Path,
    base: Path,
    data_root: Path,
    frames: list[int],
    body: str,
    batch_size: int = 2,
    shuffle: bool = True,
) -> Path:
    """A training-only config inheriting the kitti-mini config ``base``.

    It trains on the frames ``frames`` (dataset indices) of ``data_root`` without the random
    augmentations, at a 192x64 input, ``batch_size`` frames a batch (per process), shuffled by
    mmengine's ``DefaultSampler`` or not, with no validation, seed 0 and deterministic
    algorithms, and loads ``_train_support``; ``body`` (config text, not redefining
    ``train_dataloader``) comes last.
    """
    text = f"""_base_ = [{str(base)!r}]
custom_imports = dict(imports=['mogde_plugin', '_train_support'], allow_failed_imports=False)
train_pipeline = [
    dict(p, img_scale=(192, 64)) if p['type'] == _base_.ground_pose_resize else p
    for p in _base_.train_pipeline
    if p['type'] not in _base_.ground_pose_augmentations
]
train_dataloader = dict(
    batch_size={batch_size},
    sampler=dict(type='DefaultSampler', shuffle={shuffle}),
    dataset=dict(data_root={str(data_root) + '/'!r}, indices={frames!r}, pipeline=train_pipeline),
)
val_dataloader = None
val_cfg = None
val_evaluator = None
randomness = dict(seed=0, deterministic=True)
"""
    path.write_text(text + body)
    return path


def log_dirs(work_dir: Path) -> list[Path]:
    """The runs' log folders of a work dir (``<timestamp>/``), oldest first."""
    return sorted(p.parent for p in work_dir.glob('*/train_record_rank0.jsonl'))


def records(log_dir: Path, rank: int = 0) -> list[dict]:
    """The per-iteration records one rank of a run wrote (``MoGDETestRecordHook``)."""
    path = log_dir / f'train_record_rank{rank}.jsonl'
    assert path.is_file(), f'no training record {path.name} in {log_dir}'
    return [json.loads(line) for line in path.read_text().splitlines()]
