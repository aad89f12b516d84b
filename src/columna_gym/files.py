"""Writing a file whole or not at all, for every layer (the compile cache's manifests, the
operating points, the endpoint breaker, the sweep store)."""

from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path

__all__ = ["atomic_write"]


def atomic_write(path: str | Path, data: bytes | str) -> None:
    """Write ``data`` (text as UTF-8) to ``path`` so that a reader sees the old file or the
    new one, never a part: a temporary file of a unique name beside it (created with the
    mode ``open()`` gives, the umask applied), flushed to disk (fsync), then renamed over
    it. Concurrent writers each publish a whole file. An ``OSError`` propagates, the
    temporary file removed."""
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    while True:
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            break
        except FileExistsError:  # 48 random bits taken: draw again
            continue
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
