"""`sdfmesh view`: the live view in the browser.

    sdfmesh view examples/menger.toml [--port 8000]

A small HTTP server (the standard library's ThreadingHTTPServer: the routes
are few and simple, and it adds no dependency) that serves the page in
`sdfmesh/web/` and five JSON routes:

    GET  /api/scene    the scene's numeric parameters with slider ranges, the camera,
                       the lighting and the limits
    POST /api/render   parameters + camera + lighting -> PNG (image/png); the tracer's
                       time in the X-Render-Ms header.  "draft": true (the page's frames
                       while a slider or the camera moves) stops rays within a pixel of
                       the surface instead of half a pixel: cheaper for high-L scenes,
                       the silhouette at most about a pixel fuller
    POST /api/mesh     parameters + resolution -> GLB (model/gltf-binary); a summary of
                       the mesh report in the X-Sdfmesh-Report header (JSON)
    POST /api/export   the same validated export as `sdfmesh mesh`, as a download;
                       422 with the reason for a mesh that fails validation
    POST /api/compare  IoU and Hausdorff of the current mesh against the SDF (JSON)

Every error is JSON {"error": "<one line naming the field>"} with status 400 (a bad
parameter), 413 (over the memory or time budget), 409 (a mesh is already being
made), 422 (the mesh failed validation), 504 (the mesh ran past its time limit).

Safety on a shared machine:
* it binds to 127.0.0.1 unless told otherwise, and then answers only requests whose
  Host header names the loopback address (a web page elsewhere cannot reach it by
  a DNS rebinding);
* it serves only the files it found under `sdfmesh/web/` at start (a fixed table:
  no request path is ever joined to a folder);
* each parameter is applied with `scene.apply_override` to a copy of the scene table
  and validated by `scene_from_table`, exactly like `--set` on a scene file; only the
  numeric parameters listed by /api/scene may be set;
* images are limited in pixels, meshes in resolution (time) and memory, and a mesh
  job that runs past its time limit is stopped;
* meshing runs in a worker process, so a slow mesh never holds up rendering (which
  stays in this process, one frame at a time on the OpenCL device).
"""

from __future__ import annotations

import copy
import http.server
import ipaddress
import json
import math
import re
import socket
import tempfile
import threading
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from urllib.parse import unquote, urlsplit

from .camera import Camera, check_count
from .errors import SceneError, SdfmeshError, UsageError, ValidationError
from .export import FORMATS
from .meshing import default_memory_budget, estimate_peak_bytes, format_bytes
from .nodes import Node, Param
from .render import settings_from_table, view_from_table
from .scene import Scene, apply_override, load_scene, parse_toml, scene_from_table

WEB_ROOT = Path(__file__).resolve().parent / "web"
# The camera's shape for /api/scene (4:3); the page renders at its panel's displayed size
# times devicePixelRatio, within Limits.max_pixels, and drafts at a fraction of that.
VIEW_WIDTH, VIEW_HEIGHT = 640, 480
COMPARE_WIDTH, COMPARE_HEIGHT = 160, 120
# The page's drafts are multiples of 16 pixels wide: 4-pixel tiles in work-groups of 4, 8 or 16
# (runtime.local_size); a frame of each of these widths prepares all three (ViewState.warm_up).
DRAFT_WARM_WIDTHS = (16, 32, 64)
MESH_RESOLUTION = 96                   # the page's first resolution (the scene's, if lower)
MAX_BODY_BYTES = 64 * 1024             # a request is a few parameters, never more
CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                 ".css": "text/css; charset=utf-8", ".png": "image/png", ".svg": "image/svg+xml",
                 ".md": "text/plain; charset=utf-8", ".txt": "text/plain; charset=utf-8"}
EXPORT_TYPES = {".stl": "model/stl", ".glb": "model/gltf-binary", ".gltf": "model/gltf+json",
                ".obj": "model/obj", ".ply": "application/octet-stream",
                ".3mf": "model/3mf"}


@dataclass(frozen=True)
class Limits:
    """What one request may cost.  Over a limit the request is refused with the reason."""

    max_pixels: int = 1600 * 1200       # one rendered image
    max_side: int = 4096
    max_resolution: int = 256           # mesh cells along the longest edge: the time budget
    max_memory: int | None = None       # bytes for one mesh; None: 70% of what is free now
    mesh_seconds: float = 300.0         # a mesh job running longer is stopped

    def memory(self) -> int:
        return self.max_memory or default_memory_budget()


class RequestError(Exception):
    """A request refused with an HTTP status and a one-line reason."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


class OverBudget(RequestError):
    def __init__(self, message: str):
        super().__init__(413, message)


# -- the scene's parameters ----------------------------------------------------------------
def list_parameters(root: Node) -> list[dict]:
    """Every numeric parameter of the tree (vec3 components one by one), in tree order,
    with a slider range: [{"path", "node", "name", "type", "value", "min", "max", "step"}]."""
    out = []
    for node in _walk(root):
        for param in node.params:
            value = node.values[param.name]
            if param.kind == "vec3":
                for i, component in enumerate(value):
                    out.append(_parameter(node, param, f"{param.name}[{i}]", component, "float"))
            else:
                out.append(_parameter(node, param, param.name, value, param.kind))
    return out


def _walk(node: Node):
    yield node
    for child in node.children:
        yield from _walk(child)


def _parameter(node: Node, param: Param, name: str, value, kind: str) -> dict:
    low, high, step = slider_range(param, value)
    low, high = (_tidy(_within_checks(node, param, name, value, end, kind)) for end in (low, high))
    return {"path": f"{node.path}.{name}", "node": node.type_name, "node_path": node.path,
            "name": name, "type": kind, "value": value, "min": low, "max": high, "step": step,
            "doc": param.doc}


def _tidy(x):
    """4.199999999999999 -> 4.2: slider ends are shown to the user."""
    return x if isinstance(x, int) else float(f"{x:.10g}")


def _within_checks(node: Node, param: Param, name: str, value, end, kind: str):
    """`end`, or a point nearer `value` that the node accepts: a Param has no limits for
    what its node checks across values (a box's edges > 0, a rotation axis not zero)."""
    for _ in range(12):
        if end == value or _accepts(node, param, name, end):
            return end
        end = value + (end - value) / 2
        if kind == "int":
            end = int(round(end))
    return value


def _accepts(node: Node, param: Param, name: str, candidate) -> bool:
    values = dict(node.values)
    if param.kind == "vec3":
        component = int(name[name.index("[") + 1:-1])
        vector = list(values[param.name])
        vector[component] = candidate
        values[param.name] = vector
    else:
        values[param.name] = candidate
    try:
        type(node)(*node.children, path=node.path, **values)
    except SceneError:
        return False
    return True


def slider_range(param: Param, value: float) -> tuple[float, float, float]:
    """(min, max, step) of a slider for `param` at `value`.

    The Param's own limits where it has them; an open lower limit is not offered
    (its slider starts one step above).  Where a side is unlimited the slider spans
    about twice the current value.  Whole numbers step by 1 and, since each level
    of a fractal multiplies its cost, reach at most twice the current value (+4).
    """
    if param.kind == "int":
        low = param.low if param.low is not None else min(0, value)
        high = max(2 * value, value + 4)
        if param.high is not None:
            high = min(param.high, high)
        return int(low), int(max(high, value)), 1
    if param.name == "degrees":  # an angle: one full turn
        low, high = min(-180.0, value), max(180.0, value)
    else:
        reach = 2 * max(abs(value), 1.0)
        low = param.low if param.low is not None else value - reach
        span = 2 * (value - low) if value > low else max(1.0, abs(low))
        high = param.high if param.high is not None else low + span
    step = nice_step((high - low) / 200)
    if param.low_open and low == param.low:
        low += step
    return float(min(low, value)), float(max(high, value)), step


def nice_step(x: float) -> float:
    """The 1, 2 or 5 times a power of ten nearest below x."""
    if x <= 0:
        return 0.01
    power = 10.0 ** math.floor(math.log10(x))
    for m in (5, 2, 1):
        if m * power <= x:
            return float(f"{m * power:.12g}")
    return power


# -- validation of what the page sends ------------------------------------------------------
def parse_json(body: bytes) -> dict:
    def no_constant(name):  # NaN and Infinity are not JSON, whatever Python accepts
        raise ValueError(f"{name} is not a number")

    try:
        data = json.loads(body.decode("utf-8") or "{}", parse_constant=no_constant)
    except (UnicodeDecodeError, ValueError) as e:
        raise RequestError(400, f"the request body is not valid JSON ({e})") from None
    except RecursionError:  # JSON nested deeper than Python's stack: no scene is that deep
        raise RequestError(400, "the request body is nested too deeply") from None
    if not isinstance(data, dict):
        raise RequestError(400, "the request body must be a JSON object")
    return data


def check_fields(data: dict, known: set[str]) -> None:
    for key in data:
        if key not in known:
            raise RequestError(400, f"{key}: unknown field (known: {', '.join(sorted(known))})")


def finite_number(value, path: str) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SceneError(path, f"must be a number, got {json.dumps(value)}")
    if isinstance(value, int) and abs(value) > 2 ** 53 or not math.isfinite(value):
        raise SceneError(path, f"must be a finite number of sensible size, got {value}")
    return value


def toml_number(value: int | float) -> str:
    return str(value) if isinstance(value, int) else repr(float(value))


def parse_camera(data, width: int, height: int) -> Camera:
    """The page's camera (position, target, up, fov); Camera names a bad field."""
    if not isinstance(data, dict):
        raise SceneError("camera", "must be an object with position, target, up and fov")
    check_fields(data, {"position", "target", "up", "fov"})
    missing = [k for k in ("position", "target") if k not in data]
    if missing:
        raise SceneError(f"camera.{missing[0]}", "missing")
    return Camera(position=data["position"], target=data["target"], up=data.get("up", (0, 1, 0)),
                  fov=data.get("fov", 45.0), width=width, height=height)


# -- the server's state -----------------------------------------------------------------------
class ViewState:
    """The scene as loaded, and the expensive things: the renderer and the mesh worker."""

    def __init__(self, scene_path, overrides=(), limits: Limits | None = None,
                 start_worker: bool = True):
        self.limits = limits or Limits()
        scene = load_scene(scene_path, list(overrides))  # its errors name the file and field
        self.table = base_table(scene_path, overrides, scene)
        # The page's scenes are built from this table: build this one from it too, so that
        # they cannot differ (the file might change between the two reads).
        self.scene = scene = scene_from_table(copy.deepcopy(self.table), source=scene.source)
        self.parameters = list_parameters(scene.root)
        self.parameter_paths = {p["path"] for p in self.parameters}
        self.settings = settings_from_table(scene.render)
        self.view = view_from_table(scene.render)
        self._render_lock = threading.Lock()  # one frame at a time: a Renderer is not thread-safe
        self._renderer = None
        self._renderer_key = None
        self.worker = MeshWorker(self.limits.mesh_seconds)
        if start_worker:
            self.worker.start()  # it imports and builds while the page loads

    def close(self):
        self.worker.close()

    # -- scenes from the page's parameters ---------------------------------------------
    def scene_with(self, params) -> tuple[Scene, dict]:
        """The scene with the page's parameters applied, validated like a scene file."""
        if params is None:
            params = {}
        if not isinstance(params, dict):
            raise SceneError("params", "must be an object of PATH: number")
        table = copy.deepcopy(self.table)
        for path, value in params.items():
            if path not in self.parameter_paths:
                raise SceneError(path, "not a numeric parameter of this scene "
                                       "(GET /api/scene lists them)")
            apply_override(table, f"{path}={toml_number(finite_number(value, path))}")
        return scene_from_table(table, source=self.scene.source), table

    # -- /api/scene ----------------------------------------------------------------------
    def describe(self) -> dict:
        from .render import make_camera

        camera = make_camera(self.scene.root, {**self.view, "width": VIEW_WIDTH,
                                               "height": VIEW_HEIGHT})
        s = self.settings
        lo, hi = self.scene.root.bounds()
        return {
            "source": self.scene.source,
            "name": Path(self.scene.source).stem,
            "tree": self.scene.root.to_dict(),
            "parameters": self.parameters,
            "camera": {"position": list(camera.position), "target": list(camera.target),
                       "up": list(camera.up), "fov": camera.fov},
            "view": {"width": VIEW_WIDTH, "height": VIEW_HEIGHT},
            "lighting": {"shadows": s.shadows, "reflections": s.reflection_depth, "ao": s.ao,
                         "time": s.time},
            "look": {"color": list(s.color), "background": list(s.background),
                     "color_rates": list(s.color_rates), "color_phases": list(s.color_phases),
                     "ambient": s.ambient, "diffuse": s.diffuse, "specular": s.specular,
                     "shininess": s.shininess,
                     "lights": [{"direction": list(light.direction) if light.direction else None,
                                 "position": list(light.position) if light.position else None,
                                 "color": list(light.color), "intensity": light.intensity}
                                for light in s.lights]},
            "bounds": [[_finite_or_none(v) for v in lo], [_finite_or_none(v) for v in hi]],
            "mesh": {"resolution": self.default_resolution(),
                     "formats": [f.lstrip(".") for f in FORMATS]},
            "limits": {"max_pixels": self.limits.max_pixels, "max_side": self.limits.max_side,
                       "max_resolution": self.limits.max_resolution},
        }

    # -- /api/render -----------------------------------------------------------------------
    def render_png(self, data: dict) -> tuple[bytes, float]:
        """The PNG, and the seconds the tracer took (the rest is HTTP and PNG encoding)."""
        check_fields(data, {"params", "camera", "width", "height", "shadows", "reflections",
                            "ao", "time", "draft"})
        scene, _ = self.scene_with(data.get("params"))
        width = check_count(data.get("width", VIEW_WIDTH), "width")
        height = check_count(data.get("height", VIEW_HEIGHT), "height")
        self.check_image_size(width, height)
        camera = parse_camera(data.get("camera"), width, height)
        settings = self.lighting(data)
        draft = data.get("draft", False)
        if not isinstance(draft, bool):
            raise SceneError("draft", f"must be true or false, got {json.dumps(draft)}")
        if draft:
            settings = replace(settings, hit_tolerance=draft_tolerance(camera, settings))
        with self._render_lock:
            result = self._renderer_for(scene.root).render(camera, settings)
        return png_bytes(result.rgb), result.seconds

    def warm_up(self, widths=DRAFT_WARM_WIDTHS):
        """Build the scene's program and let the OpenCL driver prepare the work-group
        shapes of the page's drafts, before the page asks: PoCL compiles each new
        work-group size on first use (about 0.4 s each here), which would otherwise stall
        the first drag.  Tiny frames, one at a time, under the render lock."""
        from .render import make_camera

        camera = make_camera(self.scene.root, {**self.view, "width": VIEW_WIDTH,
                                               "height": VIEW_HEIGHT})
        settings = replace(self.settings, shadows="none", reflection_depth=0, ao=False)
        for width in widths:
            small = replace(camera, width=width, height=max(1, width * 3 // 4))
            with self._render_lock:
                self._renderer_for(self.scene.root).render(small, settings)

    def check_image_size(self, width: int, height: int):
        lim = self.limits
        if max(width, height) > lim.max_side:
            raise OverBudget(f"width x height: {width}x{height} has a side over the live view's "
                             f"limit of {lim.max_side} pixels")
        if width * height > lim.max_pixels:
            raise OverBudget(f"width x height: {width}x{height} = {width * height:,} pixels, over "
                             f"the live view's limit of {lim.max_pixels:,}")

    def lighting(self, data: dict):
        """The scene's render settings with the page's lighting; RenderSettings names a bad one."""
        changes = {}
        for key, field_name in (("shadows", "shadows"), ("reflections", "reflection_depth"),
                                ("ao", "ao"), ("time", "time")):
            if key in data:
                changes[field_name] = data[key]
        return replace(self.settings, **changes)

    def _renderer_for(self, root: Node):
        """A Renderer per tree: cheap to make (the program is cached by source, so only new
        numbers are uploaded), but keeping the last one saves even that while orbiting."""
        from .render import Renderer

        key = json.dumps(root.to_dict(), sort_keys=True)
        if key != self._renderer_key:
            self._renderer, self._renderer_key = Renderer(root), key
        return self._renderer

    # -- /api/mesh, /api/export, /api/compare ---------------------------------------------------
    def mesh_request(self, data: dict, kind: str) -> dict:
        """Validate a mesh-type request here (fast, so a mistake is a 400 at once), then run it
        in the worker."""
        known = {"params", "resolution"} | {"export": {"format"},
                                            "compare": {"camera"}}.get(kind, set())
        check_fields(data, known)
        scene, table = self.scene_with(data.get("params"))
        resolution = check_count(data.get("resolution", self.default_resolution()),
                                 "resolution", low=8)
        self.check_mesh_budget(scene, resolution)
        job = {"kind": kind, "table": table, "source": scene.source, "resolution": resolution,
               "max_memory": self.limits.memory()}
        if kind == "export":
            job["format"] = export_format(data.get("format", "stl"))
        if kind == "compare":
            camera = parse_camera(data.get("camera"), COMPARE_WIDTH, COMPARE_HEIGHT)
            job["camera"] = camera
            job["settings"] = self.lighting({})
        return self.worker.run(job)

    def default_resolution(self) -> int:
        return min(self.scene.mesh.resolution, MESH_RESOLUTION)

    def check_mesh_budget(self, scene: Scene, resolution: int):
        from .pipeline import plan

        lim = self.limits
        if resolution > lim.max_resolution:
            raise OverBudget(f"resolution: {resolution} is over the live view's limit of "
                             f"{lim.max_resolution} (its time budget); use `sdfmesh mesh` for "
                             f"finer meshes, or start the view with a larger --max-resolution")
        grid = plan(scene, resolution)  # an unbounded scene is refused here, by name
        itemsize = 8 if scene.mesh.precision == "double" else 4
        need = estimate_peak_bytes(grid, itemsize)
        budget = lim.memory()
        if need > budget:
            raise OverBudget(f"resolution: {resolution} needs about {format_bytes(need)}, more "
                             f"than the memory budget of {format_bytes(budget)}")


def draft_tolerance(camera: Camera, settings) -> float:
    """Twice the hit tolerance of a sharp frame (a pixel's footprint instead of half)."""
    from .render import default_tolerance

    base = settings.hit_tolerance or default_tolerance(camera, settings.supersample)
    return min(0.1, 2 * base)


def _finite_or_none(v):
    return float(v) if math.isfinite(v) else None


def base_table(scene_path, overrides, scene: Scene) -> dict:
    """The scene file's table with every parameter written out (defaults included), so
    that each path /api/scene lists exists for apply_override."""
    data = parse_toml(Path(scene_path).read_text(encoding="utf-8"), str(scene_path))
    for item in overrides:
        apply_override(data, item)
    data["sdf"] = scene.root.to_dict()
    return data


def export_format(value) -> str:
    names = [f.lstrip(".") for f in FORMATS]
    if not isinstance(value, str) or value.lower() not in names:
        raise SceneError("format", f"must be one of {', '.join(names)}, got {json.dumps(value)}")
    return value.lower()


def png_bytes(rgb) -> bytes:
    import io

    import numpy as np
    from PIL import Image

    data = io.BytesIO()
    # compress_level 1: a live frame is sent once; speed matters more than size.
    Image.fromarray(np.ascontiguousarray(rgb), "RGB").save(data, format="PNG", compress_level=1)
    return data.getvalue()


# -- the mesh worker ----------------------------------------------------------------------------
class MeshWorker:
    """Meshing, export and comparison in a separate process.

    Meshing holds the GIL for long stretches (marching cubes) and fills the OpenCL
    queue; in a process of its own it cannot delay a frame, and a job that runs
    past `seconds` is stopped by ending the process (and its process group: the
    validator starts a child of its own).  One job at a time: a second one is
    refused (409) rather than queued behind a slow one.

    The worker is a fresh interpreter (`python -c ...`) talking over a socket pair,
    not a multiprocessing child: "spawn" would re-run the caller's main script, and
    forking a process that runs OpenCL threads is unsafe.
    """

    def __init__(self, seconds: float):
        self.seconds = seconds
        self._busy = threading.Lock()
        self._start_lock = threading.Lock()
        self._process = None
        self._conn = None

    def start(self):
        import subprocess
        import sys
        from multiprocessing.connection import Connection

        with self._start_lock:
            if self._process is not None and self._process.poll() is None:
                return
            mine, theirs = socket.socketpair()
            code = f"from sdfmesh.view import worker_main; worker_main({theirs.fileno()})"
            self._process = subprocess.Popen([sys.executable, "-c", code],
                                             pass_fds=(theirs.fileno(),), start_new_session=True)
            theirs.close()
            self._conn = Connection(mine.detach())

    def run(self, job: dict) -> dict:
        if not self._busy.acquire(blocking=False):
            raise RequestError(409, "busy: a mesh is being made; try again when it is done")
        try:
            self.start()
            try:
                self._conn.send(job)
                if not self._conn.poll(self.seconds):
                    self._stop()
                    raise RequestError(504, f"the mesh took longer than {self.seconds:g} s and "
                                            "was stopped; use a lower resolution")
                answer = self._conn.recv()
            except (EOFError, OSError):
                self._stop()
                raise RequestError(500, "the mesh worker ended unexpectedly (out of memory?); "
                                        "it restarts with the next request") from None
        finally:
            self._busy.release()
        if not answer["ok"]:
            raise RequestError(answer["status"], answer["error"])
        return answer

    def _stop(self):
        import os
        import signal

        with self._start_lock:
            if self._process is None:
                return
            try:
                os.killpg(self._process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self._process.wait(5)
            self._conn.close()
            self._process = None

    def close(self):
        import subprocess

        if self._process is None:
            return
        try:
            self._conn.send(None)  # ask it to leave
            self._process.wait(2)
        except (OSError, subprocess.TimeoutExpired):
            pass
        self._stop()


def worker_main(fd: int):
    """The worker's loop: one job per message, None to stop.  Keeps the last mesh, so
    that Export and Compare after Mesh do not mesh again."""
    from multiprocessing.connection import Connection

    conn = Connection(fd)
    last: dict = {}
    while True:
        try:
            job = conn.recv()
        except EOFError:  # the server has gone
            return
        if job is None:
            return
        try:
            answer = {"ok": True, **run_job(job, last)}
        except SdfmeshError as e:
            answer = {"ok": False, "status": error_status(e), "error": str(e)}
        except Exception as e:  # report it to the page; the worker stays up
            traceback.print_exc()
            answer = {"ok": False, "status": 500, "error": f"internal error: {type(e).__name__}: {e}"}
        conn.send(answer)


def error_status(e: SdfmeshError) -> int:
    """400 for a mistake; 413 for the memory checks of mesh_scene (with its triangle
    estimate) and of the renderer, which say so in their message; 422 for a failed mesh."""
    if isinstance(e, ValidationError):
        return 422
    if isinstance(e, UsageError) and "memory budget" in str(e):
        return 413
    return 400


def run_job(job: dict, last: dict) -> dict:
    result = mesh_for(job, last)
    if job["kind"] == "mesh":
        import io

        from .export import write_glb

        buffer = io.BytesIO()
        write_glb(buffer, result.vertices, result.faces)
        return {"glb": buffer.getvalue(), "summary": mesh_summary(result)}
    if job["kind"] == "export":
        return {"file": export_bytes(result, job["format"]), "summary": mesh_summary(result)}
    if job["kind"] == "compare":
        return {"comparison": compare_mesh(job, result)}
    raise ValueError(f"unknown job {job['kind']!r}")


def mesh_for(job: dict, last: dict):
    from .pipeline import mesh_scene

    key = json.dumps([job["table"], job["resolution"]], sort_keys=True)
    if last.get("key") != key:
        last.clear()
        scene = scene_from_table(job["table"], source=job["source"])
        result = mesh_scene(scene, resolution=job["resolution"], max_memory=job["max_memory"])
        last.update(key=key, result=result)
    return last["result"]


def mesh_summary(result) -> dict:
    r, check = result.report, result.check
    return {"triangles": check.triangles, "vertices": check.vertices, "manifold": check.manifold,
            "watertight": check.watertight, "genus": check.genus, "components": check.components,
            "volume": check.volume, "problems": list(check.problems),
            "resolution": r["resolution"], "voxel_size": r["voxel_size"],
            "seconds": r["timings"]["total"], "warnings": list(r["warnings"])}


def export_bytes(result, file_type: str) -> bytes:
    """The mesh as a file of `file_type`, written by MeshResult.write (the validated,
    atomic export of `sdfmesh mesh`); a mesh that fails validation raises ValidationError."""
    if not result.check.manifold:
        raise ValidationError("the mesh is not a closed manifold (" + "; ".join(result.check.problems)
                              + "); it was not exported")
    with tempfile.TemporaryDirectory(prefix="sdfmesh-view-") as folder:
        path = result.write(Path(folder) / f"mesh.{file_type}")
        return path.read_bytes()


def compare_mesh(job: dict, result) -> dict:
    from .compare import compare_scene

    scene = scene_from_table(job["table"], source=job["source"])
    comparison = compare_scene(scene, job["resolution"], mesh=(result.vertices, result.faces),
                               camera=job["camera"], settings=job["settings"])
    image, geometry = comparison.report["image"], comparison.report["geometry"]
    return {"silhouette_iou": image["silhouette_iou"],
            "hausdorff": geometry["hausdorff"], "hausdorff_voxels": geometry["hausdorff_voxels"],
            "rms_voxels": geometry["rms_voxels"], "voxel_size": comparison.report["voxel_size"],
            "image_size": [job["camera"].width, job["camera"].height]}


# -- HTTP ----------------------------------------------------------------------------------------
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
