"""A scripted OpenAI-compatible server for sweeps at an endpoint's speed and through its
outages: every chat request is answered after ``latency_s`` with the same valid proposal (a
deterministic server, so a sweep's records do not depend on the order requests arrive), and
the server can go away — connections refused — for a while, as a remote endpoint does.

It measures what only the server side sees: requests received, requests in flight at once.
With ``hold_until=N`` it holds every request until N are in flight at once (or
``hold_timeout_s`` has passed), so a test of concurrency waits for the peak it expects
instead of hoping that requests overlap in time, then checks the peak was not exceeded.
With ``answer=`` it answers by the prompt: a function of the request's messages giving the
proposal (a server that proposes one pair first and another when its prompt carries a
verdict, say); the messages of every request are kept in ``prompts``.
Run it alone for a measurement: ``python tests/scripted_openai.py --port 8099 --latency 0.5``.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

MODEL = "scripted-model"
PROPOSAL = {"y_D_target": 0.99, "x_B_target": 0.01, "rationale": "hold the operator's spec"}


class ScriptedServer:
    """``with ScriptedServer(latency_s=0.5) as s:`` — ``s.base_url``, ``s.max_in_flight``.

    Args:
        latency_s: how long each chat request takes.
        down_after: after this many chat requests, refuse connections for ``down_s`` seconds
            (once), then listen again on the same port.
        port: 0 for a free one.
        hold_until: hold requests until this many are in flight at once (then never again).
        hold_timeout_s: the longest a request is held.
        answer: the proposal (a dict of y_D_target, x_B_target, rationale) for a request's
            messages; default: always :data:`PROPOSAL`.
    """

    def __init__(
        self,
        *,
        latency_s: float = 0.0,
        down_after: int | None = None,
        down_s: float = 0.0,
        port: int = 0,
        hold_until: int | None = None,
        hold_timeout_s: float = 120.0,
        answer: Callable[[list[dict]], dict] | None = None,
    ):
        self.answer = answer
        self.prompts: list[list[dict]] = []
        self.latency_s, self.down_after, self.down_s = latency_s, down_after, down_s
        self.hold_until, self.hold_timeout_s = hold_until, hold_timeout_s
        self.peak_reached = threading.Event()
        self.lock = threading.Lock()
        self.requests = self.in_flight = self.max_in_flight = 0
        self.outages: list[tuple[float, float]] = []  # (start, end), time.monotonic()
        self.up = threading.Event()
        self._server = self._listen(port)
        self.port = self._server.server_address[1]
        self._stopped = False

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}/v1"

    def _listen(self, port: int) -> ThreadingHTTPServer:
        srv = ThreadingHTTPServer(("127.0.0.1", port), self._handler())
        srv.daemon_threads = True
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        self.up.set()
        return srv

    def go_down(self, seconds: float) -> None:
        """Close the listening socket now; listen again after ``seconds`` (in a thread)."""
        self.up.clear()
        srv, self._server = self._server, None
        srv.shutdown()
        srv.server_close()
        start = time.monotonic()

        def back():
            time.sleep(seconds)
            if not self._stopped:
                self._server = self._listen(self.port)
                self.outages.append((start, time.monotonic()))

        threading.Thread(target=back, daemon=True).start()

    def __enter__(self) -> ScriptedServer:
        return self

    def __exit__(self, *exc) -> None:
        self._stopped = True
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()

    def _answer(self, messages: list[dict] | None = None) -> bytes:
        proposal = PROPOSAL if self.answer is None else self.answer(messages or [])
        body = {
            "id": "scripted",
            "object": "chat.completion",
            "model": MODEL,
            "choices": [
                {
                    "index": 0,
                    "message": {"role": "assistant", "content": json.dumps(proposal)},
                    "finish_reason": "stop",
                }
            ],
            "usage": {"prompt_tokens": 100, "completion_tokens": 20, "total_tokens": 120},
        }
        return json.dumps(body).encode()

    def _handler(self):
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # quiet
                pass

            def _reply(self, body: bytes) -> None:
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self):
                self._reply(json.dumps({"data": [{"id": MODEL, "object": "model"}]}).encode())

            def do_POST(self):
                raw = self.rfile.read(int(self.headers.get("Content-Length", 0)))
                try:
                    messages = json.loads(raw or b"{}").get("messages") or []
                except ValueError:
                    messages = []
                with server.lock:
                    server.prompts.append(messages)
                    server.requests += 1
                    n = server.requests
                    server.in_flight += 1
                    server.max_in_flight = max(server.max_in_flight, server.in_flight)
                    if server.hold_until is not None and server.in_flight >= server.hold_until:
                        server.peak_reached.set()
                try:
                    if server.hold_until is not None:
                        server.peak_reached.wait(server.hold_timeout_s)
                    time.sleep(server.latency_s)
                finally:
                    with server.lock:
                        server.in_flight -= 1
                self._reply(server._answer(messages))
                if server.down_after is not None and n == server.down_after:
                    threading.Thread(target=server.go_down, args=(server.down_s,)).start()

        return Handler


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--port", type=int, default=8099)
    ap.add_argument("--latency", type=float, default=0.5)
    ap.add_argument("--down-after", type=int, default=None)
    ap.add_argument("--down-s", type=float, default=60.0)
    a = ap.parse_args()
    with ScriptedServer(
        latency_s=a.latency, down_after=a.down_after, down_s=a.down_s, port=a.port
    ) as s:
        print(f"scripted OpenAI server at {s.base_url}", flush=True)
        try:
            while True:
                time.sleep(5)
                print(f"requests {s.requests} peak in flight {s.max_in_flight}", flush=True)
        except KeyboardInterrupt:
            pass


if __name__ == "__main__":
    main()
