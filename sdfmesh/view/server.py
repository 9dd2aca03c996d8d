"""HTTP: the routes, the static page under web/, and the loopback-only guard."""

from __future__ import annotations

import http.server
import ipaddress
import json
import re
import socket
import threading
import traceback
from pathlib import Path
from urllib.parse import unquote, urlsplit

from ..errors import SdfmeshError, UsageError
from .requests import RequestError, error_status, parse_json
from .state import ViewState

WEB_ROOT = Path(__file__).resolve().parent / "web"
MAX_BODY_BYTES = 64 * 1024             # a request is a few parameters, never more
CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                 ".css": "text/css; charset=utf-8", ".png": "image/png", ".svg": "image/svg+xml",
                 ".md": "text/plain; charset=utf-8", ".txt": "text/plain; charset=utf-8"}
EXPORT_TYPES = {".stl": "model/stl", ".glb": "model/gltf-binary", ".gltf": "model/gltf+json",
                ".obj": "model/obj", ".ply": "application/octet-stream",
                ".3mf": "model/3mf"}



def static_files(root: Path = WEB_ROOT) -> dict[str, Path]:
    """URL path -> file, for every file under `root`, fixed at start."""
    files = {}
    for path in sorted(root.rglob("*")):
        if path.is_file() and path.suffix in CONTENT_TYPES:
            files["/" + path.relative_to(root).as_posix()] = path
    if "/index.html" in files:
        files["/"] = files["/index.html"]
    return files


class ViewServer(http.server.ThreadingHTTPServer):
    daemon_threads = True  # a hanging client never keeps the process alive

    def __init__(self, state: ViewState, host: str, port: int):
        self.state = state
        self.files = static_files()
        if ":" in host:
            self.address_family = socket.AF_INET6
        super().__init__((host, port), ViewHandler)
        self.allowed_hosts = allowed_hosts(host, self.server_address[1])

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        return f"http://[{host}]:{port}/" if ":" in host else f"http://{host}:{port}/"


def allowed_hosts(host: str, port: int) -> set[str] | None:
    """Host headers a loopback server answers; None (any) once it listens beyond this machine."""
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = host == "localhost"
    if not loopback:
        return None
    return {f"{name}:{port}" for name in ("127.0.0.1", "localhost", "[::1]")}


def make_server(state: ViewState, host: str = "127.0.0.1", port: int = 8000) -> ViewServer:
    """Bind the server; a port in use or an address that cannot be had is a UsageError."""
    try:
        return ViewServer(state, host, port)
    except OSError as e:
        import errno

        if e.errno == errno.EADDRINUSE:
            raise UsageError(f"--port {port}: {host}:{port} is already in use; choose another "
                             "port (--port 0 picks a free one)") from None
        raise UsageError(f"--host {host}: cannot listen there ({e.strerror or e})") from None


class ViewHandler(http.server.BaseHTTPRequestHandler):
    server: ViewServer
    server_version = "sdfmesh-view"
    protocol_version = "HTTP/1.1"
    # The headers and the body are two writes: without TCP_NODELAY, Nagle's algorithm and
    # delayed ACKs hold each small reply for about 40 ms (measured: a 4 ms draft took 52 ms).
    disable_nagle_algorithm = True

    def log_message(self, format, *args):  # a live view sends many frames: stay quiet
        pass

    # -- dispatch ------------------------------------------------------------------------
    def do_GET(self):
        self._handle(self._get)

    def do_HEAD(self):
        self._send_error(405, "HEAD is not supported")

    def do_POST(self):
        self._handle(self._post)

    def do_PUT(self):
        self._send_error(405, "only GET and POST are supported")

    do_DELETE = do_PATCH = do_OPTIONS = do_PUT

    def _handle(self, route):
        try:
            self._check_host()
            route(urlsplit(self.path).path)
        except RequestError as e:
            self._send_error(e.status, e.message)
        except SdfmeshError as e:  # a SceneError names the field: "sdf.level: must be ..."
            self._send_error(error_status(e), str(e))
        except (BrokenPipeError, ConnectionResetError):
            pass  # the page went on to a newer frame
        except Exception as e:
            traceback.print_exc()
            self._send_error(500, f"internal error: {type(e).__name__}: {e}")

    def _check_host(self):
        allowed = self.server.allowed_hosts
        if allowed is not None and self.headers.get("Host", "") not in allowed:
            raise RequestError(403, "this server answers only requests to its loopback address")

    def _get(self, path: str):
        if path == "/api/scene":
            return self._send_json(self.server.state.describe())
        if path.startswith("/api/"):
            raise RequestError(405 if path in POST_ROUTES else 404, f"{path}: no such GET route")
        file = self.server.files.get(unquote(path))
        if file is None:
            raise RequestError(404, f"{path}: not found")
        self._send(200, file.read_bytes(), CONTENT_TYPES[file.suffix],
                   {"Cache-Control": "no-cache"})

    def _post(self, path: str):
        if path not in POST_ROUTES:
            raise RequestError(405 if path in self.server.files or path == "/api/scene" else 404,
                               f"{path}: no such POST route")
        data = parse_json(self._body())
        state = self.server.state
        if path == "/api/render":
            png, seconds = state.render_png(data)
            return self._send(200, png, "image/png", {"X-Render-Ms": f"{1000 * seconds:.1f}"})
        answer = state.mesh_request(data, POST_ROUTES[path])
        summary = {"X-Sdfmesh-Report": json.dumps(answer.get("summary", {}))}
        if path == "/api/mesh":
            return self._send(200, answer["glb"], "model/gltf-binary", summary)
        if path == "/api/export":
            fmt = data.get("format", "stl").lower()
            name = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(state.scene.source).stem) or "mesh"
            return self._send(200, answer["file"], EXPORT_TYPES[f".{fmt}"],
                              {"Content-Disposition": f'attachment; filename="{name}.{fmt}"',
                               **summary})
        return self._send_json(answer["comparison"])

    def _body(self) -> bytes:
        try:
            length = int(self.headers.get("Content-Length", "0"))
        except ValueError:
            raise RequestError(400, "Content-Length: not a number") from None
        if length < 0:
            raise RequestError(400, "Content-Length: must be >= 0")
        if length > MAX_BODY_BYTES:
            self.close_connection = True  # the body is not read
            raise RequestError(413, f"the request body of {length:,} bytes is over the limit of "
                                    f"{MAX_BODY_BYTES:,}")
        ctype = self.headers.get("Content-Type", "application/json").split(";")[0].strip()
        if ctype != "application/json":
            self.close_connection = True
            raise RequestError(415, f"Content-Type: must be application/json, got {ctype}")
        return self.rfile.read(length)

    # -- replies -------------------------------------------------------------------------
    def _send_json(self, data: dict, status: int = 200):
        self._send(status, json.dumps(data).encode(), "application/json")

    def _send_error(self, status: int, message: str):
        self._send(status, json.dumps({"error": message}).encode(), "application/json")

    def _send(self, status: int, body: bytes, content_type: str, headers: dict | None = None):
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("X-Frame-Options", "DENY")
        self.send_header("Referrer-Policy", "no-referrer")
        if "Cache-Control" not in (headers or {}):
            self.send_header("Cache-Control", "no-store")
        for key, value in (headers or {}).items():
            self.send_header(key, value)
        self.end_headers()
        self.wfile.write(body)


POST_ROUTES = {"/api/render": "render", "/api/mesh": "mesh", "/api/export": "export",
               "/api/compare": "compare"}


def serve_in_thread(state: ViewState, host: str = "127.0.0.1", port: int = 0):
    """Start a server in a background thread (for tests and benchmarks): (server, thread)."""
    server = make_server(state, host, port)
    thread = threading.Thread(target=server.serve_forever, name="sdfmesh-view", daemon=True)
    thread.start()
    return server, thread
