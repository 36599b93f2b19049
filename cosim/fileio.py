"""Writing outputs so that a reader never sees half of one: build beside the target, then rename."""

from __future__ import annotations

import os
import shutil
import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_folder(final: Path, keep_existing: bool = False) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``final``; when the block succeeds it becomes ``final``.

    An existing ``final`` is replaced: it is first renamed aside, so that at every moment either the old or the new
    folder is in place, and removed once the new one is. With ``keep_existing`` (caches that another process may
    have filled meanwhile) an existing ``final`` is kept and the new folder dropped. On any error the temporary
    folder is removed and the old ``final`` stays.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=final.parent))
    try:
        yield tmp
        if final.exists() and keep_existing:
            shutil.rmtree(tmp, ignore_errors=True)
            return
        aside = None
        if final.exists():
            aside = final.with_name(f".{final.name}.old.{uuid.uuid4().hex[:12]}")
            final.rename(aside)
        try:
            tmp.rename(final)
        except OSError:
            if keep_existing and final.exists():  # another process put its copy there first
                shutil.rmtree(tmp, ignore_errors=True)
                return
            if aside is not None:
                aside.rename(final)
            raise
        if aside is not None:
            shutil.rmtree(aside, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Write a text file through a uniquely named temporary sibling and a rename (concurrent writers of one path
    never share a temporary file; the last rename wins)."""
    atomic_write_bytes(path, text.encode())


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """:func:`atomic_write_text` for bytes."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:12]}.tmp")
    try:
        with open(tmp, "xb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def content_hash(path: str | Path) -> str:
    """SHA-256 (hex, 20 digits) of a file's bytes, or of a folder's files (relative names and bytes, sorted)."""
    import hashlib

    path = Path(path)
    digest = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for file in files:
        digest.update(str(file.relative_to(path) if file != path else file.name).encode() + b"\0")
        digest.update(file.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()[:20]


def cache_root() -> Path:
    """Where derived data is cached (converted networks, learning samples): ``$COSIM_CACHE`` or ``~/.cache/cosim``."""
    return Path(os.environ.get("COSIM_CACHE", Path.home() / ".cache" / "cosim"))
