"""The one exception type that rawnerf raises for bad input."""

from __future__ import annotations

import os


class RawnerfError(Exception):
    """Bad input or an impossible request, explained for a person.

    The message always names the file (when there is one) and says what is wrong
    and, where it can, what to do about it. The command-line tools print it on one
    line and exit non-zero; they never show a traceback for it.

    Attributes:
        path: the offending file, or None when the problem is not about a file.
        reason: what is wrong, without the file name, on one line (whitespace runs,
            newlines included, are collapsed to single spaces).
    """

    def __init__(self, path: str | os.PathLike[str] | None, reason: str):
        self.path = None if path is None else os.fspath(path)
        # One line, always: reasons quoting a library's message can hold newlines.
        self.reason = " ".join(str(reason).split())
        super().__init__(reason if self.path is None else f"{self.path}: {reason}")
