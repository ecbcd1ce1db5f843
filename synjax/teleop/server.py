"""The teleop's local web server: Python's `ThreadingHTTPServer`, one static page, JSON endpoints.

Endpoints (all answers JSON except the page):

* `GET /`: the page (`page.html`, package data);
* `GET /meta`: what does not change: env id, the keys of each action branch, the river map
  (a PNG data URL) with its bridges, the trajectory length, the output file;
* `GET /state`: the session's view (`TeleopSession.snapshot`), the frame (and CliffCircular's
  grid) as PNG data URLs;
* `POST /step` with `{"action": A}`: one step, answered with the new view; a malformed body or
  an action that is not one of the env's is HTTP 400 with `{"error": "..."}` naming the bad value
  and what was expected;
* `POST /reset`: a new random start (the unfinished trajectory is dropped);
* `POST /options` with `{"keep_failed": true|false}`.

The session serialises env access with its own lock, so the server's threads may call it at
once. Images are PNGs written here (zlib, no image library needed).
"""

from __future__ import annotations

import base64
import json
import struct
import sys
import zlib
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

import numpy as np

from synjax.teleop.session import CLIFF_KEYS, RIVER_BRANCHES, ActionError, TeleopSession

__all__ = ["TeleopServer", "data_url", "encode_png"]

MAX_BODY = 64 * 1024  # bytes a request body may have (an action is a few)


def encode_png(img: np.ndarray, level: int = 6) -> bytes:
    """An RGB uint8 (H, W, 3) image as PNG bytes (8-bit truecolour, no filter)."""
    img = np.ascontiguousarray(img, np.uint8)
    h, w = img.shape[:2]
    rows = np.concatenate([np.zeros((h, 1), np.uint8), img.reshape(h, w * 3)], axis=1)

    def chunk(tag: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(tag + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", crc)

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
            + chunk(b"IDAT", zlib.compress(rows.tobytes(), level)) + chunk(b"IEND", b""))  # fmt: skip


def data_url(img: np.ndarray | None) -> str | None:
    """An image as a `data:image/png;base64,...` URL (None stays None)."""
    if img is None:
        return None
    return "data:image/png;base64," + base64.b64encode(encode_png(img, level=1)).decode()


class TeleopServer(ThreadingHTTPServer):
    """The HTTP server of one `TeleopSession`, on `host:port` (port 0: a free one).

    The socket is bound at construction (an `OSError` with errno EADDRINUSE when the port is
    taken), before the session exists, so a busy port is reported before the env is built; set
    `session` before `serve_forever`. Requests wait in the socket's queue until then.
    """

    daemon_threads = True

    def __init__(self, port: int, host: str = "127.0.0.1", verbose: bool = False):
        super().__init__((host, port), _Handler)
        self.session: TeleopSession | None = None
        self.verbose = verbose
        self._meta: dict[str, Any] | None = None

    def handle_error(self, request, client_address) -> None:
        """A page closed mid-request (reset or broken connection) is normal: no traceback."""
        if isinstance(sys.exc_info()[1], ConnectionError):
            return
        super().handle_error(request, client_address)

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        return f"http://{host}:{port}/"

    def meta(self) -> dict[str, Any]:
        """The page's constant information (built once: the map is a few hundred KB)."""
        if self._meta is None:
            s = self.session
            e = s.engine
            meta: dict[str, Any] = {
                "env_id": e.env_id, "kind": e.kind, "action_dims": list(e.action_dims),
                "traj_len": s.traj_len, "max_steps": e.max_steps, "out": str(s.out),
                "seed": s.seed,
            }  # fmt: skip
            if e.kind == "river":
                meta["branches"] = [{"name": n, "keys": list(k), "labels": list(lab)}
                                    for n, k, lab in RIVER_BRANCHES]  # fmt: skip
                img, _ = e.map_image()
                meta["map"] = data_url(img)
                meta["bridges"] = e.bridges_uv()
            else:
                meta["keys"] = [{"key": k, "action": a, "label": lab} for k, a, lab in CLIFF_KEYS]
            self._meta = meta
        return self._meta

    def view(self) -> dict[str, Any]:
        v = self.session.snapshot()
        v["frame"] = data_url(v["frame"])
        v["grid"] = data_url(v["grid"])
        return v


class _Handler(BaseHTTPRequestHandler):
    server: TeleopServer
    protocol_version = "HTTP/1.1"

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (the base's name)
        if self.server.verbose:
            super().log_message(format, *args)

    def _send(self, code: int, body: bytes, content_type: str) -> None:
        self.send_response(code)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, code: int, value: Any) -> None:
        self._send(code, json.dumps(value).encode(), "application/json")

    def _error(self, code: int, message: str) -> None:
        self._json(code, {"error": message})

    def _unknown(self) -> None:
        self._error(404, f"unknown request {self.command} {self.path}: expected GET /, /meta, "
                         "/state or POST /step, /reset, /options")  # fmt: skip

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        path = self.path.split("?", 1)[0]
        if path in ("/", "/index.html"):
            page = resources.files("synjax.teleop").joinpath("page.html").read_bytes()
            self._send(200, page, "text/html; charset=utf-8")
        elif path == "/meta":
            self._json(200, self.server.meta())
        elif path == "/state":
            self._json(200, self.server.view())
        else:
            self._unknown()

    def _body(self) -> dict[str, Any] | None:
        """The request's JSON object, or None after answering 400."""
        try:
            n = int(self.headers.get("Content-Length", "0"))
        except ValueError:
            n = -1
        if not 0 <= n <= MAX_BODY:
            self._error(400, f"Content-Length {self.headers.get('Content-Length')!r}: expected "
                             f"0 to {MAX_BODY} bytes")  # fmt: skip
            return None
        raw = self.rfile.read(n) if n else b"{}"
        try:
            body = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            self._error(400, f"the request body is not JSON ({e}): expected an object such as "
                             '{"action": [1, 0, 1, 1]}')  # fmt: skip
            return None
        if not isinstance(body, dict):
            self._error(400, f"the request body {body!r} is not a JSON object")
            return None
        return body

    def do_POST(self) -> None:  # noqa: N802 (http.server's name)
        path = self.path.split("?", 1)[0]
        if path not in ("/step", "/reset", "/options"):
            self._unknown()
            return
        body = self._body()
        if body is None:
            return
        session = self.server.session
        try:
            if path == "/step":
                if "action" not in body:
                    self._error(400, f"POST /step {body!r}: expected {{\"action\": ...}}")
                    return
                session.step(body["action"])
            elif path == "/reset":
                session.reset()
            else:
                keep = body.get("keep_failed")
                if not isinstance(keep, bool):
                    self._error(400, f"POST /options {body!r}: expected {{\"keep_failed\": "
                                     "true or false}")  # fmt: skip
                    return
                session.set_keep_failed(keep)
        except ActionError as e:
            self._error(400, str(e))
            return
        except Exception as e:  # noqa: BLE001 (reported to the page and the terminal)
            print(f"teleop: {path} failed: {type(e).__name__}: {e}", file=sys.stderr)
            self._error(500, f"{type(e).__name__}: {e}")
            return
        self._json(200, self.server.view())
