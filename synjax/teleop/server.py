"""The teleop's local web server: Python's `ThreadingHTTPServer`, one static page and JSON
endpoints, every request checked before it is served; images are PNGs written here (zlib only).

Specification/details: docs/security.md#the-teleop-server
"""

from __future__ import annotations

import base64
import hmac
import json
import re
import secrets
import socket
import struct
import sys
import time
import zlib
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

import numpy as np

from synjax.teleop.session import CLIFF_KEYS, RIVER_BRANCHES, ActionError, TeleopSession

__all__ = ["TeleopServer", "data_url", "encode_png"]

MAX_BODY = 64 * 1024  # bytes a request body may have (an action is a few)
TOKEN_HEADER = "X-Synjax-Token"
ROUTES = "GET /, /meta, /state or POST /step, /reset, /options"
API_ROUTES = {"GET": ("/meta", "/state"), "POST": ("/step", "/reset", "/options")}
PAGE_ROUTES = ("/", "/index.html")
LINGER_S = 1.0  # after a refusal with an unread body: how long what the client sends is drained
LINGER_BYTES = 1 << 20  # and at most how much
# The page runs only its own inline script, talks only to this server and cannot be framed.
PAGE_POLICY = (
    "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; img-src data:; "
    "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
)


def encode_png(img: np.ndarray, level: int = 6) -> bytes:
    """An RGB uint8 (H, W, 3) image as PNG bytes (8-bit truecolour, no filter)."""
    img = np.ascontiguousarray(img, np.uint8)
    h, w = img.shape[:2]
    rows = np.concatenate([np.zeros((h, 1), np.uint8), img.reshape(h, w * 3)], axis=1)

    def chunk(tag: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(tag + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", crc)

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(rows.tobytes(), level))
        + chunk(b"IEND", b"")
    )


def data_url(img: np.ndarray | None) -> str | None:
    """An image as a `data:image/png;base64,...` URL (None stays None)."""
    if img is None:
        return None
    return "data:image/png;base64," + base64.b64encode(encode_png(img, level=1)).decode()


class TeleopServer(ThreadingHTTPServer):
    """The HTTP server of one `TeleopSession` on `host:port` (0: a free one), bound at
    construction (EADDRINUSE before the env is built); set `session` before `serve_forever`.
    `token` is this run's secret, `url` the address to print, with it."""

    daemon_threads = True

    def __init__(self, port: int, host: str = "127.0.0.1", verbose: bool = False):
        super().__init__((host, port), _Handler)
        self.session: TeleopSession | None = None
        self.verbose = verbose
        self.token = secrets.token_urlsafe(32)
        self._meta: dict[str, Any] | None = None

    def handle_error(self, request, client_address) -> None:
        """A page closed mid-request (reset or broken connection) is normal: no traceback."""
        if isinstance(sys.exc_info()[1], ConnectionError):
            return
        super().handle_error(request, client_address)

    @property
    def origin(self) -> str:
        host, port = self.server_address[:2]
        return f"http://{host}:{port}"

    @property
    def url(self) -> str:
        return f"{self.origin}/?token={self.token}"

    @property
    def hosts(self) -> tuple[str, ...]:
        """The `Host` values served: the bound address, and `localhost` for the loopback one
        (each without the port too when it is HTTP's default, 80)."""
        host, port = self.server_address[:2]
        names = [host] + (["localhost"] if host == "127.0.0.1" else [])
        return tuple(f"{n}:{port}" for n in names) + (tuple(names) if port == 80 else ())

    def meta(self) -> dict[str, Any]:
        """The page's constant information (built once: the map is a few hundred KB)."""
        if self._meta is None:
            s = self.session
            e = s.engine
            meta: dict[str, Any] = {
                "env_id": e.env_id,
                "title": e.title,
                "kind": e.kind,
                "action_dims": list(e.action_dims),
                "traj_len": s.traj_len,
                "max_steps": e.max_steps,
                "out": str(s.out),
                "seed": s.seed,
            }
            if e.kind == "river":
                meta["branches"] = [
                    {"name": n, "keys": list(k), "labels": list(lab)}
                    for n, k, lab in RIVER_BRANCHES
                ]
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


class _Refused(Exception):
    """A request answered with `code` and `{"error": message}`; `close`: its body is unread."""

    def __init__(self, code: int, message: str, close: bool):
        super().__init__(message)
        self.code, self.message, self.close = code, message, close


def _shown(value: str, limit: int = 80) -> str:
    """A client's header value, quoted and cut for an error message."""
    return repr(value if len(value) <= limit else value[:limit] + "...")


def _linger_close(sock: socket.socket) -> None:
    """Half-close `sock`, then drop what the client still sends (`LINGER_S`, `LINGER_BYTES`):
    closed with unread bytes, it would be reset, which can discard the refusal unread."""
    try:
        sock.shutdown(socket.SHUT_WR)
        deadline = time.monotonic() + LINGER_S
        dropped = 0
        while dropped < LINGER_BYTES and (left := deadline - time.monotonic()) > 0:
            sock.settimeout(left)
            data = sock.recv(65536)
            if not data:
                return
            dropped += len(data)
    except OSError:  # the client is gone, or the time is up
        pass


class _Handler(BaseHTTPRequestHandler):
    server: TeleopServer
    protocol_version = "HTTP/1.1"
    _drain = False  # set by a refusal that closes: drain what the client sends, then close

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (the base's name)
        if self.server.verbose:  # the page's address holds the token: not in the log
            token = self.server.token
            args = tuple(a.replace(token, "<token>") if isinstance(a, str) else a for a in args)
            super().log_message(format, *args)

    def finish(self) -> None:
        super().finish()
        if self._drain:
            _linger_close(self.connection)

    def _send(
        self, code: int, body: bytes, content_type: str, *, close: bool = False, page: bool = False
    ) -> None:
        self.send_response(code)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        if page:
            self.send_header("Content-Security-Policy", PAGE_POLICY)
            self.send_header("X-Frame-Options", "DENY")
            self.send_header("Referrer-Policy", "no-referrer")
        if close:
            self.send_header("Connection", "close")
            self.close_connection = True
            self._drain = True
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, code: int, value: Any, *, close: bool = False) -> None:
        self._send(code, json.dumps(value).encode(), "application/json", close=close)

    def _error(self, code: int, message: str, *, close: bool = False) -> None:
        self._json(code, {"error": message}, close=close)

    def send_error(self, code: int, message: str | None = None, explain: str | None = None):
        """http.server's own refusals (a malformed request line or header, an unknown method
        such as OPTIONS or PUT) as JSON, the connection closed: the body is unread."""
        self.log_error("code %d, message %s", code, message)
        if code == 501:
            message = f"method {_shown(str(self.command))} is not served: expected {ROUTES}"
        elif message is None:
            message = self.responses.get(code, ("error",))[0]
        self._error(code, message, close=True)

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        self._serve()

    def do_POST(self) -> None:  # noqa: N802 (http.server's name)
        self._serve()

    def _serve(self) -> None:
        try:
            path, raw = self._admitted()
            if self.command == "GET" and path in PAGE_ROUTES:
                page = resources.files("synjax.teleop").joinpath("page.html").read_bytes()
                self._send(200, page, "text/html; charset=utf-8", page=True)
                return
            if path not in API_ROUTES[self.command]:
                raise _Refused(
                    404,
                    f"unknown request {self.command} {self.path}: expected {ROUTES}",
                    close=False,
                )
            self._check_token(path)
            if self.command == "GET":
                self._json(200, self.server.meta() if path == "/meta" else self.server.view())
            else:
                self._post(path, self._json_body(raw))
        except _Refused as r:
            self._error(r.code, r.message, close=r.close)

    def _one(self, name: str) -> str | None:
        """The value of header `name` (None when absent); given twice, refused."""
        values = self.headers.get_all(name) or []
        if len(values) > 1:
            raise _Refused(400, f"{name} given {len(values)} times: expected one", close=True)
        return values[0].strip(" \t") if values else None

    def _admitted(self) -> tuple[str, bytes]:
        """The request's path (without the query) and body, after the checks that come before
        reading it (Host, Origin, Sec-Fetch-Site, the body's length): `_Refused` otherwise."""
        hosts = self.server.hosts
        host = self._one("Host")
        if host is None or host.lower() not in hosts:
            raise _Refused(
                403,
                f"Host {_shown(host) if host else 'header missing'}: expected "
                f"{' or '.join(hosts)}, the address this server serves (any "
                "other name may be a DNS-rebinding page)",
                close=True,
            )
        served = f"http://{host.lower()}"
        origin = self._one("Origin")
        if origin is not None and origin.lower() != served:
            raise _Refused(
                403,
                f"Origin {_shown(origin)}: expected {served} or none; requests "
                "from other pages are refused",
                close=True,
            )
        site = self._one("Sec-Fetch-Site")
        if site is not None and site not in ("same-origin", "none"):
            raise _Refused(
                403,
                f"Sec-Fetch-Site {_shown(site)}: expected same-origin or none; "
                "requests from other sites are refused",
                close=True,
            )
        path = self.path.split("?", 1)[0]
        n = self._content_length()
        if n and self.command == "GET":
            raise _Refused(
                400, f"GET {path} with a body (Content-Length {n}): expected none", close=True
            )
        raw = self.rfile.read(n) if n else b""
        if len(raw) < n:
            raise _Refused(
                400,
                f"the body ended after {len(raw)} of its {n} bytes (Content-Length)",
                close=True,
            )
        return path, raw

    def _content_length(self) -> int:
        """The body's length: one `Content-Length` of 0 to `MAX_BODY` (none: 0)."""
        coding = self._one("Transfer-Encoding")
        if coding is not None:
            raise _Refused(
                411,
                f"Transfer-Encoding {_shown(coding)}: expected none; send the "
                f"body with a Content-Length (at most {MAX_BODY} bytes)",
                close=True,
            )
        length = self._one("Content-Length")
        if length is None:
            return 0
        if not re.fullmatch(r"[0-9]{1,12}", length):
            raise _Refused(
                400, f"Content-Length {_shown(length)}: expected a number of bytes", close=True
            )
        if int(length) > MAX_BODY:
            raise _Refused(
                413, f"Content-Length {length}: expected at most {MAX_BODY} bytes", close=True
            )
        return int(length)

    def _check_token(self, path: str) -> None:
        given = self._one(TOKEN_HEADER)
        if given is None:
            raise _Refused(
                403,
                f"{self.command} {path} without the {TOKEN_HEADER} header: "
                "expected this run's token, which is in the address the "
                f"server printed ({self.server.origin}/?token=...): open "
                "that address",
                close=False,
            )
        token = self.server.token.encode()
        if not hmac.compare_digest(given.encode("utf-8", "replace"), token):
            raise _Refused(
                403,
                f"{TOKEN_HEADER} is not this run's token: expected the one in "
                "the address the server printed (each run has a new one): "
                "open that address",
                close=False,
            )

    def _json_body(self, raw: bytes) -> dict[str, Any]:
        """A POST's JSON object (no body: `{}`)."""
        kind = self._one("Content-Type")
        if kind is None or self.headers.get_content_type() != "application/json":
            raise _Refused(
                415,
                f"Content-Type {_shown(kind) if kind else 'header missing'}: "
                "expected application/json",
                close=False,
            )
        try:
            body = json.loads(raw or b"{}")
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise _Refused(
                400,
                f"the request body is not JSON ({e}): expected an object such "
                'as {"action": [1, 0, 1, 1]}',
                close=False,
            ) from None
        if not isinstance(body, dict):
            raise _Refused(400, f"the request body {body!r} is not a JSON object", close=False)
        return body

    def _post(self, path: str, body: dict[str, Any]) -> None:
        session = self.server.session
        try:
            if path == "/step":
                if "action" not in body:
                    self._error(400, f'POST /step {body!r}: expected {{"action": ...}}')
                    return
                session.step(body["action"])
            elif path == "/reset":
                session.reset()
            else:
                keep = body.get("keep_failed")
                if not isinstance(keep, bool):
                    self._error(
                        400, f'POST /options {body!r}: expected {{"keep_failed": true or false}}'
                    )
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
