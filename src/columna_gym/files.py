"""Writing a file whole or not at all, for every layer (the compile cache's manifests, the
operating points, the endpoint breaker, the sweep store)."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

__all__ = ["atomic_write"]

# the process's umask, read once (os.umask can only be read by setting it): a temporary file
# from mkstemp is 0600 whatever the umask, and the file it becomes gets the usual mode
_UMASK = os.umask(0o022)
os.umask(_UMASK)


def atomic_write(path: str | Path, data: bytes | str) -> None:
    """Write ``data`` (text as UTF-8) to ``path`` so that a reader sees the old file or the
    new one, never a part: a temporary file of a unique name beside it, flushed to disk
    (fsync), then renamed over it. Concurrent writers each publish a whole file. An
    ``OSError`` propagates, the temporary file removed."""
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # as open() would create it
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
