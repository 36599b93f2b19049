"""The one exception type users see: a one-line message that names the file and the problem."""

from __future__ import annotations

from pathlib import Path


class CosimError(Exception):
    """A user-facing error; the CLI prints ``str(err)`` on one line and exits non-zero."""

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        text = " ".join(str(message).split())
        super().__init__(f"{path}: {text}" if path is not None else text)
