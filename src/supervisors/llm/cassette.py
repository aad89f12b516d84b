"""Record and replay chat completions, keyed by a hash of the request.

The key is the SHA-256 of the canonical JSON of the request body, which holds the model,
the messages, the pinned sampling and the seed. In ``replay`` mode nothing goes to the
network: a recorded response is returned as it was received, and a miss is an error.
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
    """A JSON-lines file of (request key, request, response, latency).

    Args:
        path: the cassette file.
        mode: ``"record"`` calls the server and appends every exchange (fsync'd line by
            line, so a crash loses nothing already written); ``"replay"`` never calls it.
    """

    def __init__(self, path: str | Path, *, mode: Literal["record", "replay"]) -> None:
        if mode not in ("record", "replay"):
            raise ValueError(f"Cassette mode must be 'record' or 'replay', got {mode!r}")
        self.path, self.mode = Path(path), mode
        self._lock = threading.Lock()
        self._entries: dict[str, dict] = {}
        if self.path.exists():
            for line in self.path.read_text().splitlines():
                if line.strip():
                    e = json.loads(line)
                    self._entries[e["key"]] = e
        elif mode == "replay":
            raise CassetteMissError(f"no cassette at {self.path} to replay")
        self.hits = self.misses = self.recorded = 0

    def __len__(self) -> int:
        return len(self._entries)

    def lookup(self, body: dict) -> Completion | None:
        """The recorded completion for ``body``; in replay mode a miss raises."""
        key = request_key(body)
        e = self._entries.get(key)
        if e is None:
            if self.mode == "replay":
                self.misses += 1
                raise CassetteMissError(
                    f"request {key[:12]} is not in {self.path} (replay makes no live calls)"
                )
            return None
        self.hits += 1
        return replace(completion_from_json(e["response"], e["latency_s"]), request_hash=key)

    def store(self, body: dict, done: Completion) -> Completion:
        key = request_key(body)
        entry = {"key": key, "request": body, "response": done.raw, "latency_s": done.latency_s}
        with self._lock:
            self._entries[key] = entry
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
