"""Atomic file output: write to a temporary file in the target folder, then rename.

A failed write never leaves a partial file at the destination.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_write_bytes", "atomic_write_text", "replacing"]


def _target(path: str | os.PathLike) -> Path:
    """Where a write lands: through a symbolic link to its target (the link stays a link)."""
    path = Path(path)
    return path.resolve() if path.is_symlink() else path


def _mode(path: Path) -> int:
    """An existing file keeps its permissions; a new one gets what a plain open() would give."""
    try:
        return path.stat().st_mode & 0o7777
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


STALE_SECONDS = 3600


def _sweep(path: Path) -> None:
    """Remove this target's temporary files that a killed write left behind (older than an hour, so never a
    write still in progress)."""
    import time
    now = time.time()
    for p in path.parent.glob(f".{glob_escape(path.name)}.*.tmp*"):
        try:
            if now - p.stat().st_mtime > STALE_SECONDS:
                p.unlink()
        except OSError:
            pass


def glob_escape(name: str) -> str:
    return "".join(f"[{c}]" if c in "*?[" else c for c in name)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (flushed to disk before it takes the name); returns the path. A
    symbolic link is written through, and an existing file keeps its mode."""
    with replacing(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically (LF line endings); returns the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))


@contextmanager
def replacing(path: str | os.PathLike, *, exists: bool = True):
    """A temporary name beside ``path`` (same suffix) for writers that need a file name of their own.

    The temporary file becomes ``path`` when the block ends without an error and is removed otherwise, so a
    failed or refused export never leaves a partial file. ``exists=False`` hands over a name with no file
    behind it yet (for writers that refuse to overwrite, such as USD's ``CreateNew``).
    """
    path = _target(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _sweep(path)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    if not exists:
        tmp.unlink()
    try:
        yield tmp
        os.chmod(tmp, _mode(path))
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
