"""The panel's web server: one page, its state as JSON, its controls as POSTs (standard library only).

``PanelServer(panel, host="127.0.0.1", port=0)`` serves on loopback:

* ``GET /``            the page (``page.html``: readouts, controls, the Meshcat view in a frame);
* ``GET /api/state``   ``Panel.state()`` as JSON (the page polls it every 100 ms);
* ``GET /api/alive``   an event stream the page keeps open while it lives (``Panel.stream_opened``
  / ``stream_closed``: the browser closing it is the sign of a closed page, hidden tabs keep it);
* ``POST /api/action`` ``{"action": "home" | "jog" | "goto" | "ptmeas" | "program" | "stop" | "clear", ...}``
  answers ``{"ok": bool, "message": str}`` (HTTP 200 either way; a refused action moved nothing).

A closed page stops what the panel started (its ``/api/alive`` stream closes; without
such a stream: no request for ``Panel.client_timeout`` s); the server keeps serving.
"""
from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

PAGE = Path(__file__).with_name("page.html")
ALIVE_PERIOD = 0.25  # a closed page's /api/alive stream fails at the second write after it closed [s]


def _json_default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _clean(o):
    """NaN and infinities as null (JSON has neither), recursively."""
    import math

    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


def dispatch(panel, body: dict):
    """Call the panel action named in ``body``; (ok, message)."""
    a = str(body.get("action", ""))
    if a == "stop":
        return panel.stop(source=str(body.get("source", "the Stop control"))[:80])
    if a == "home":
        return panel.home()
    if a == "jog":
        return panel.jog(body.get("axis"), body.get("step_mm"))
    if a == "goto":
        return panel.goto(body.get("x_mm"), body.get("y_mm"), body.get("z_mm"))
    if a == "ptmeas":
        return panel.ptmeas(body.get("direction", "-z"), body.get("distance_mm"))
    if a == "program":
        return panel.run_program(body.get("program", ""))
    if a == "clear":
        return panel.clear_fault()
    return False, f"unknown action {a!r} (home, jog, goto, ptmeas, program, stop, clear)"


class PanelServer:
    """HTTP on ``host:port`` (0 = any free port) for one ``Panel``; ``url`` once started."""

    def __init__(self, panel, host: str = "127.0.0.1", port: int = 0):
        self.panel = panel
        self._closing = threading.Event()
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *a):  # quiet: the panel logs actions itself
                pass

            def _send(self, code, body: bytes, ctype: str):
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self):
                server.panel.note_client()
                path = self.path.split("?", 1)[0]
                if path in ("/", "/index.html"):
                    self._send(200, PAGE.read_bytes(), "text/html; charset=utf-8")
                elif path == "/api/alive":
                    self._alive_stream()
                elif path == "/api/state":
                    body = json.dumps(_clean(server.panel.state()), default=_json_default)
                    self._send(200, body.encode(), "application/json")
                else:
                    self._send(404, b"not found", "text/plain")

            def _alive_stream(self):
                """Server-sent events, one every ALIVE_PERIOD s, for as long as the page keeps it open; a
                write that fails (the browser closed the connection) ends it: ``Panel.stream_closed``."""
                self.close_connection = True
                self.send_response(200)
                self.send_header("Content-Type", "text/event-stream")
                self.send_header("Cache-Control", "no-store")
                self.send_header("Connection", "close")
                self.end_headers()
                server.panel.stream_opened()
                try:
                    while not server._closing.is_set():
                        self.wfile.write(f"data: {server.panel.m.snapshot().t:.3f}\n\n".encode())
                        self.wfile.flush()
                        server._closing.wait(ALIVE_PERIOD)
                except OSError:  # BrokenPipe / ConnectionReset: the page is gone
                    pass
                finally:
                    server.panel.stream_closed()

            def do_POST(self):
                server.panel.note_client()
                path = self.path.split("?", 1)[0]
                n = int(self.headers.get("Content-Length") or 0)
                raw = self.rfile.read(n) if n > 0 else b"{}"
                if path != "/api/action":
                    self._send(404, b"not found", "text/plain")
                    return
                try:
                    body = json.loads(raw.decode() or "{}")
                    if not isinstance(body, dict):
                        raise ValueError("not an object")
                except ValueError as e:
                    ok, msg = False, f"bad request body: {e}"
                else:
                    ok, msg = dispatch(server.panel, body)
                self._send(200, json.dumps({"ok": bool(ok), "message": str(msg)}).encode(), "application/json")

        self.httpd = ThreadingHTTPServer((host, port), Handler)
        self.httpd.daemon_threads = True
        self.address = self.httpd.server_address
        self.url = f"http://{self.address[0]}:{self.address[1]}/"
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.1},
                                        name="panel-http", daemon=True)

    def start(self) -> "PanelServer":
        self._thread.start()
        return self

    def stop(self):
        self._closing.set()
        self.httpd.shutdown()
        self.httpd.server_close()
        self._thread.join(5.0)
