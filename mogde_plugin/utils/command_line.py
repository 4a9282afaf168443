"""How every command line of the package ends on bad input: one error line, exit status 2.

A tool's ``main(argv)`` raises the package's own errors for a bad input: ``FileNotFoundError``
(a missing file, named), ``ValueError`` (a malformed file or value, named, with what was
expected; :class:`~mogde_plugin.datasets.kitti_io.KittiFormatError` is one), ``KeyError`` (a
config key that is missing or unknown, named) and ``FileExistsError`` (an output in the way).
`run_command` runs ``main`` and turns any of them into

    error: <the message on one line>

on stderr and exit status :data:`EXIT_BAD_INPUT` (2, as argparse uses for a bad command line).
Any other exception is a bug and keeps its traceback. Setting the environment variable
:data:`TRACEBACK_ENV` (``MOGDE_TRACEBACK=1``) re-raises the bad-input errors too, with their
traceback, for debugging.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from typing import Optional

__all__ = [
    'BAD_INPUT_ERRORS',
    'EXIT_BAD_INPUT',
    'TRACEBACK_ENV',
    'error_message',
    'report_bad_input',
    'run_command',
]

#: exit status of a command stopped by a bad input
EXIT_BAD_INPUT = 2
#: the exceptions that mean "bad input" (and not a bug)
BAD_INPUT_ERRORS: tuple[type[BaseException], ...] = (
    FileNotFoundError,
    FileExistsError,
    NotADirectoryError,
    IsADirectoryError,
    ValueError,
    KeyError,
)
#: set to a non-empty value to see the traceback of a bad-input error
TRACEBACK_ENV = 'MOGDE_TRACEBACK'


def error_message(err: BaseException) -> str:
    """The message of ``err`` on one line.

    A ``KeyError``'s message is its argument (``str(KeyError('x'))`` would quote it); the lines
    of a message that has several are joined with ``'; '``.

    Args:
        err: the exception.

    Returns:
        one line, never empty (the exception's class name when it has no message).
    """
    if type(err) is KeyError and len(err.args) == 1 and isinstance(err.args[0], str):
        text = err.args[0]
    else:
        text = str(err)
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return '; '.join(lines) or type(err).__name__


def report_bad_input(err: BaseException) -> int:
    """Print ``error: <message>`` (:func:`error_message`) to stderr; returns
    :data:`EXIT_BAD_INPUT`."""
    print(f'error: {error_message(err)}', file=sys.stderr, flush=True)
    return EXIT_BAD_INPUT


def run_command(
    main: Callable[[Optional[Sequence[str]]], Optional[int]],
    argv: Optional[Sequence[str]] = None,
) -> int:
    """Run a tool's ``main(argv)``; its exit status.

    Args:
        main: the tool's entry point; returns its exit status (None counts as 0).
        argv: the arguments (None: ``sys.argv[1:]``, as argparse reads them).

    Returns:
        ``main``'s status, or :data:`EXIT_BAD_INPUT` after printing one error line when it
        raised one of :data:`BAD_INPUT_ERRORS`.
    """
    try:
        status = main(argv)
    except BAD_INPUT_ERRORS as err:
        if os.environ.get(TRACEBACK_ENV):
            raise
        return report_bad_input(err)
    return 0 if status is None else int(status)
