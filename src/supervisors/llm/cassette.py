"""Record and replay chat completions, keyed by :func:`request_key` (the request body holds
the model, the messages, the pinned sampling and the seed). Replay makes no network call:
a recorded response comes back as it was received, a recorded failure is raised again, and a
miss is an error.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import threading
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Literal

from . import errors
from .client import Completion, completion_from_json
from .errors import CassetteCorruptError, CassetteMissError, EndpointOutageError, LLMError

__all__ = ["Cassette", "request_key"]


def request_key(body: dict) -> str:
    """SHA-256 of the canonical JSON of a request body."""
    canon = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(canon.encode()).hexdigest()


class Cassette:
    """A JSON-lines file of (request key, request, response or error, latency), in the order
    made.

    Identical requests (the same body twice, e.g. two arms from the same start) are kept
    apart by their order: replay returns the n-th recording of a key to its n-th request, so
    a sampling endpoint's different replies to one request come back as they were received.
    A request that failed is recorded in its place (the error's class, message and fields)
    and raised again at its turn on replay, so the requests after it keep their replies.

    Args:
        path: the cassette file.
        mode: ``"record"`` calls the server and appends every exchange (fsync'd line by
            line, so a crash loses nothing already written); ``"replay"`` never calls it.
        fresh: in record mode, start the file anew (a rerun of a group that was killed).

    A last line cut short (a process killed mid-write) is dropped, the lines before it kept;
    any other line that is not an exchange raises :class:`CassetteCorruptError`. Record mode
    keeps nothing in memory (it only appends).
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
        self._count = 0
        if mode == "record" and fresh and self.path.exists():
            self.path.unlink()
        if self.path.exists():
            self._open_existing()
        elif mode == "replay":
            raise CassetteMissError(f"no cassette at {self.path} to replay")
        self.hits = self.misses = self.recorded = 0

    def _open_existing(self) -> None:
        entries, end = _read_tape(self.path)
        self._count = len(entries)
        if self.mode == "record":
            _mend_tail(self.path, end)  # appends start on a line of their own
            return
        for e in entries:
            self._entries.setdefault(e["key"], []).append(e)

    def __len__(self) -> int:
        return self._count

    def lookup(self, body: dict) -> Completion | None:
        """Replay: the next recording of ``body`` (a recorded failure is raised again, a miss
        raises). Record: ``None``."""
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
        if "error" in e:
            raise _rebuilt(e["error"])
        return replace(completion_from_json(e["response"], e["latency_s"]), request_hash=key)

    def store(self, body: dict, done: Completion) -> Completion:
        key = request_key(body)
        self._append(
            {"key": key, "request": body, "response": done.raw, "latency_s": done.latency_s}
        )
        return replace(done, request_hash=key)

    def store_failure(self, body: dict, exc: LLMError) -> None:
        """A request that failed, in its place among the exchanges."""
        self._append({"key": request_key(body), "request": body, "error": _described(exc)})

    def _append(self, entry: dict) -> None:
        with self._lock:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self.path.open("a") as fh:
                fh.write(json.dumps(entry, ensure_ascii=False) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
            self.recorded += 1
            self._count += 1

    @contextlib.contextmanager
    def failures_recorded(self, body: dict) -> Iterator[None]:
        """Record mode: an ``LLMError`` raised inside is stored for ``body``, then raised. An
        outage is not the endpoint's answer: it stops the sweep, and the group is rerun."""
        try:
            yield
        except EndpointOutageError:
            raise
        except LLMError as exc:
            if self.mode == "record":
                self.store_failure(body, exc)
            raise

    def play(self, body: dict, live: Callable[[], Completion]) -> Completion:
        """Replay: the recorded response (or failure). Record: a live call, stored."""
        if self.mode == "replay":
            return self.lookup(body)
        with self.failures_recorded(body):
            done = live()
        return self.store(body, done)


def _described(exc: LLMError) -> dict:
    """What rebuilds ``exc`` on replay: its class, message and plain fields (an HTTP status,
    the body, the attempts, the tokens a reply without content was billed)."""
    plain = (str, int, float, bool, type(None))
    fields = {k: v for k, v in vars(exc).items() if isinstance(v, plain)}
    return {"class": type(exc).__name__, "message": str(exc), "fields": fields}


def _rebuilt(err: dict) -> LLMError:
    """The recorded failure as the error it was (a class this version lacks: ``LLMError``)."""
    cls = getattr(errors, str(err.get("class")), None)
    if not (isinstance(cls, type) and issubclass(cls, LLMError)):
        cls = LLMError
    return errors.rebuilt(cls, (err.get("message", ""),), err.get("fields") or {})


def _read_tape(path: Path) -> tuple[list[dict], int]:
    """The tape's exchanges, and where they end (past the file's size when nothing was cut).
    A last line with no newline that does not parse was cut short by a kill mid-write: it
    is left out."""
    lines = path.read_bytes().split(b"\n")
    entries, end = [], 0
    for i, ln in enumerate(lines):
        if ln.strip():
            entry = _entry(ln)
            if entry is None:
                if i == len(lines) - 1:
                    break
                raise CassetteCorruptError(
                    f"{path}, line {i + 1}, is not a recorded exchange ({ln[:60]!r}); only a "
                    "last line cut short is dropped: record the group again"
                )
            entries.append(entry)
        end += len(ln) + 1
    return entries, end


def _entry(line: bytes) -> dict | None:
    try:
        e = json.loads(line)
    except ValueError:  # not JSON, or not UTF-8 (a character cut in two)
        return None
    return e if isinstance(e, dict) and "key" in e else None


def _mend_tail(path: Path, end: int) -> None:
    """Drop a cut-short last line (``end``: where the exchanges end) and end the file with a
    newline, so that what is appended next is a line of its own (glued to the cut one, it
    would make a corrupt line mid-file)."""
    with path.open("r+b") as fh:
        size = fh.seek(0, os.SEEK_END)
        if end < size:
            fh.truncate(end)
        elif size:
            fh.seek(size - 1)
            if fh.read(1) != b"\n":
                fh.write(b"\n")
