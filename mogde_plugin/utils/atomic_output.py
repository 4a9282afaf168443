"""Output files that appear whole or not at all.

Every file a command writes is first written under a temporary name in the same folder
(``.<name>.<pid>-<token>.tmp<suffix>``: hidden, and with the suffix of the final name, so
writers that choose the format by the suffix, such as ``cv2.imwrite``, ``mmengine.dump`` or
``torch.onnx.export``, write the right format), then moved onto the final name with
``os.replace``, which is atomic on one file system. When writing fails, the temporary file is
removed and the final name is left as it was: a reader never sees a half-written output, and a
failed command leaves nothing behind.

`atomic_output` is for writers that take a file name (images, ONNX graphs, pickles, and text
written below the analysis layer); the report tools write text with
:func:`mogde_plugin.analysis.records.write_text`, which does the same.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path

__all__ = ['atomic_output', 'temporary_name']


def temporary_name(path: str | os.PathLike) -> Path:
    """The temporary name an output is written under before it is moved onto ``path``.

    Args:
        path: the final file.

    Returns:
        ``<folder of path>/.<name>.<pid>-<8 hex digits>.tmp<suffix of path>``.
    """
    out = Path(path)
    token = f'{os.getpid()}-{secrets.token_hex(4)}'
    return out.with_name(f'.{out.name}.{token}.tmp{out.suffix}')


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path to write ``path`` under; moved onto ``path`` when the block succeeds.

    Args:
        path: the final file (its folder is made first).

    Yields:
        the temporary path (:func:`temporary_name`); the block writes it.

    Raises:
        FileNotFoundError: the block ended without writing the temporary file.
        Whatever the block raises, after the temporary file is removed (``path`` untouched).
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_name(out)
    try:
        yield tmp
        if not tmp.is_file():
            raise FileNotFoundError(f'{out}: nothing was written')
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
