"""Atomic file writes (temp file in the same folder, fsync, rename): a reader never sees half a file. No torch."""

from __future__ import annotations

import os
import secrets
from pathlib import Path


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temp file in the same folder, fsync, rename.
    The file gets the permissions a plain open() would give it (0666 less the umask, applied by
    the kernel), not mkstemp's private 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = str(path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(6)}.tmp")
    fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def is_writable_dir(path: Path) -> bool:
    """Writable as far as the OS and the folder's own permission bits say, without writing a byte.

    Root passes ``os.access`` almost everywhere, so a folder whose mode grants nobody write access
    (``chmod a-w``, or /proc) counts as unwritable for root too: it says the owner wants it left alone.
    """
    try:
        st = os.stat(path)
        readonly_fs = bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False
    return os.access(path, os.W_OK | os.X_OK) and bool(st.st_mode & 0o222) and not readonly_fs
