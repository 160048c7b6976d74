"""The one error type for a user's mistake, and one line for what the user must see.

:class:`UserError` is raised where the cause is known (a bad file, an option out of range, a
dataset that cannot be trained on): its message is one line that names the file or the option and
says what is wrong. Both command lines (``vis-annotate``, ``insta-dm``) print it as that line and
exit 2. An :class:`OSError` (a missing file, no space left, a read-only disk) is the user's to fix
too: :func:`error_line` turns it into one line naming the path. Anything else is a bug of this code
or of a library, and keeps its traceback.

It is a :class:`ValueError`, so code that caught the ``ValueError`` of a bad input before still does.
"""

from __future__ import annotations

import errno
import os

__all__ = ["UserError", "error_line", "is_user_error"]


class UserError(ValueError):
    """A mistake in the input or the options: ``str(error)`` is one line naming the file or option
    and the cause."""


def is_user_error(error: BaseException) -> bool:
    """Whether ``error`` is the user's to fix (one line, no traceback): a :class:`UserError`, an
    :class:`OSError`, or a missing package (:class:`ImportError`)."""
    return isinstance(error, (UserError, OSError, ImportError))


def error_line(error: BaseException) -> str:
    """One line for a user's error: the message of a :class:`UserError`; for an :class:`OSError`
    raised by the system, ``"<path>: <cause>"`` (both paths of a rename or link)."""
    if isinstance(error, OSError) and error.filename is not None and error.strerror:
        paths = os.fsdecode(error.filename)
        if error.filename2 is not None:
            paths += f" -> {os.fsdecode(error.filename2)}"
        cause = error.strerror[:1].lower() + error.strerror[1:]
        if error.errno == errno.ENOSPC:
            cause = "no space left on the device"
        return f"{paths}: {cause}"
    return str(error) or type(error).__name__
