"""A second OpenAI-compatible server for the tests: a counting, fault-injecting reverse proxy
in front of a real upstream (the embedded llama.cpp server).

It measures what only the server side can see — requests received, requests in flight at
once, requests per ``X-Columna-Group`` — and can answer the first N chat requests with an
HTTP status and a ``Retry-After`` header before it forwards any.

``hold_until=N`` makes the first requests wait (before they are forwarded) until N are in
flight at once — a barrier, so that a test of a concurrency bound sees the bound reached
whatever the machine's speed, and then whether it is ever exceeded; a request waits at most
``hold_timeout_s``. The first time out ends the holding (``held_out`` is set): with N one
more than a bound, the first request is held that long, an open door for a request the
bound should keep out, and the rest go through unheld.
"""

from __future__ import annotations

import json
import threading
import time
from collections import Counter
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import httpx


class OpenAIProxy:
    def __init__(
        self,
        upstream: str,
        *,
        fail_first: int = 0,
        status: int = 429,
        retry_after="1",
        hold_until: int | None = None,
        hold_timeout_s: float = 300.0,
    ):
        self.upstream = upstream.rstrip("/")
        self.fail_first, self.status, self.retry_after = fail_first, status, retry_after
        self.hold_until, self.hold_timeout_s = hold_until, hold_timeout_s
        self.peak_reached = threading.Event()
        self.held_out = threading.Event()
        self.lock = threading.Lock()
        self.arrivals: list[float] = []  # time.monotonic() of each chat request received
        self.authorization: set[str] = set()  # the Authorization headers received
        self.bodies: list[dict] = []  # the chat requests received, as JSON
        self.requests = 0  # chat requests received (faulted ones included)
        self.faulted = 0
        self.in_flight = 0
        self.max_in_flight = 0
        self.by_group: Counter[str] = Counter()
        self._server = ThreadingHTTPServer(("127.0.0.1", 0), self._handler())
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self._server.server_address[1]}/v1"

    def __enter__(self) -> OpenAIProxy:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._server.shutdown()
        self._server.server_close()

    def _handler(self):
        proxy = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # quiet
                pass

            def _reply(self, status: int, body: bytes, headers: dict | None = None):
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                for k, v in (headers or {}).items():
                    self.send_header(k, v)
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self):
                r = httpx.get(proxy.upstream + self.path.removeprefix("/v1"), timeout=30)
                self._reply(r.status_code, r.content)

            def do_POST(self):
                body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
                with proxy.lock:
                    proxy.arrivals.append(time.monotonic())
                    proxy.authorization.add(self.headers.get("Authorization", ""))
                    proxy.bodies.append(json.loads(body))
                    proxy.requests += 1
                    proxy.by_group[self.headers.get("X-Columna-Group", "")] += 1
                    fault = proxy.faulted < proxy.fail_first
                    if fault:
                        proxy.faulted += 1
                    proxy.in_flight += 1
                    proxy.max_in_flight = max(proxy.max_in_flight, proxy.in_flight)
                    if proxy.hold_until is not None and proxy.in_flight >= proxy.hold_until:
                        proxy.peak_reached.set()
                if proxy.hold_until is not None and not proxy.held_out.is_set():
                    if not proxy.peak_reached.wait(proxy.hold_timeout_s):
                        proxy.held_out.set()
                try:
                    if fault:
                        status, content = proxy.status, b'{"error": {"message": "injected"}}'
                    else:
                        r = httpx.post(
                            proxy.upstream + self.path.removeprefix("/v1"),
                            content=body,
                            headers={"Content-Type": "application/json"},
                            timeout=120,
                        )
                        status, content = r.status_code, r.content
                finally:
                    # out of flight before the reply is written: once the client has the
                    # answer it may send the next request, which must not count this one
                    with proxy.lock:
                        proxy.in_flight -= 1
                self._reply(status, content, {"Retry-After": proxy.retry_after} if fault else None)

        return Handler
