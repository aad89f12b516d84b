"""Record and replay chat completions, keyed by :func:`request_key` (the request body holds
the model, the messages, the pinned sampling and the seed). Replay makes no network call:
a recorded response comes back as it was received, and a miss is an error.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Literal

from .client import Completion, completion_from_json
from .errors import CassetteMissError

__all__ = ["Cassette", "request_key"]


def request_key(body: dict) -> str:
    """SHA-256 of the canonical JSON of a request body."""
    canon = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(canon.encode()).hexdigest()


class Cassette:
    """A JSON-lines file of (request key, request, response, latency), in the order made.

    Identical requests (the same body twice, e.g. two arms from the same start) are kept
    apart by their order: replay returns the n-th recording of a key to its n-th request, so
    a sampling endpoint's different replies to one request come back as they were received.

    Args:
        path: the cassette file.
        mode: ``"record"`` calls the server and appends every exchange (fsync'd line by
            line, so a crash loses nothing already written); ``"replay"`` never calls it.
        fresh: in record mode, start the file anew (a rerun of a group that was killed).
    """

    def __init__(
        self, path: str | Path, *, mode: Literal["record", "replay"], fresh: bool = False
    ) -> None:
        if mode not in ("record", "replay"):
            raise ValueError(f"Cassette mode must be 'record' or 'replay', got {mode!r}")
        self.path, self.mode = Path(path), mode
        self._lock = threading.Lock()
        self._entries: dict[str, list[dict]] = {}
        self._next: dict[str, int] = {}
        if mode == "record" and fresh and self.path.exists():
            self.path.unlink()
        if self.path.exists():
            for e in (json.loads(ln) for ln in self.path.read_text().splitlines() if ln.strip()):
                self._entries.setdefault(e["key"], []).append(e)
        elif mode == "replay":
            raise CassetteMissError(f"no cassette at {self.path} to replay")
        self.hits = self.misses = self.recorded = 0

    def __len__(self) -> int:
        return sum(len(v) for v in self._entries.values())

    def lookup(self, body: dict) -> Completion | None:
        """Replay: the next recording of ``body`` (a miss raises). Record: ``None``."""
        if self.mode == "record":
            return None
        key = request_key(body)
        with self._lock:
            seen = self._entries.get(key, [])
            n = self._next.get(key, 0)
            if n >= len(seen):
                self.misses += 1
                raise CassetteMissError(
                    f"request {key[:12]} (occurrence {n + 1}) is not in {self.path} "
                    "(replay makes no live calls)"
                )
            self._next[key] = n + 1
            self.hits += 1
            e = seen[n]
        return replace(completion_from_json(e["response"], e["latency_s"]), request_hash=key)

    def store(self, body: dict, done: Completion) -> Completion:
        key = request_key(body)
        entry = {"key": key, "request": body, "response": done.raw, "latency_s": done.latency_s}
        with self._lock:
            self._entries.setdefault(key, []).append(entry)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self.path.open("a") as fh:
                fh.write(json.dumps(entry, ensure_ascii=False) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
            self.recorded += 1
        return replace(done, request_hash=key)

    def play(self, body: dict, live: Callable[[], Completion]) -> Completion:
        """Replay: the recorded response. Record: a live call, stored."""
        if self.mode == "replay":
            return self.lookup(body)
        return self.store(body, live())
