"""The one exception type users see: a one-line message that names the file and the problem."""

from __future__ import annotations

import warnings
from pathlib import Path


class CosimError(Exception):
    """A user-facing error; the CLI prints ``str(err)`` on one line and exits non-zero."""

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        text = " ".join(str(message).split())
        super().__init__(f"{path}: {text}" if path is not None else text)


class CosimWarning(UserWarning):
    """Something a user should know that does not stop the command (the CLI prints it as one line)."""


def warn(message: str, path: str | Path | None = None) -> None:
    """Issue a CosimWarning naming the file, in the one-line form of CosimError."""
    text = " ".join(str(message).split())
    warnings.warn(f"{path}: {text}" if path is not None else text, CosimWarning, stacklevel=2)
