"""The server's state: the scene, and the page's requests made into images and mesh jobs.

It keeps the expensive things: the renderer and the mesh worker.
"""

from __future__ import annotations

import copy
import json
import math
import threading
from dataclasses import replace
from pathlib import Path

from ..camera import Camera, check_count
from ..errors import SceneError
from ..export import FORMATS
from ..grid import MIN_RESOLUTION
from ..memory import estimate_peak_bytes, format_bytes
from ..nodes import Node
from ..render import settings_from_table, view_from_table
from ..scene import Scene, apply_override, load_scene, parse_toml, scene_from_table
from .requests import (Limits, OverBudget, check_fields, export_format, finite_number,
                       parse_camera, toml_number)
from .sliders import list_parameters
from .worker import MeshWorker

# The camera's shape for /api/scene (4:3); the page renders at its panel's displayed size
# times devicePixelRatio, within Limits.max_pixels, and drafts at a fraction of that.
VIEW_WIDTH, VIEW_HEIGHT = 640, 480
COMPARE_WIDTH, COMPARE_HEIGHT = 160, 120
# The page's drafts are multiples of 16 pixels wide: 4-pixel tiles in work-groups of 4, 8 or 16
# (runtime.local_size); a frame of each of these widths prepares all three (ViewState.warm_up).
DRAFT_WARM_WIDTHS = (16, 32, 64)
MESH_RESOLUTION = 96                   # the page's first resolution (the scene's, if lower)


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
        from ..render import make_camera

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

    def warm_up(self, widths=DRAFT_WARM_WIDTHS, stop=None):
        """Build the scene's program and let the OpenCL driver prepare the work-group
        shapes of the page's drafts, before the page asks: PoCL compiles each new
        work-group size on first use (about 0.4 s each here), which would otherwise stall
        the first drag.  Tiny frames, one at a time, under the render lock; `stop` (an
        Event) ends it between frames."""
        from ..render import make_camera

        camera = make_camera(self.scene.root, {**self.view, "width": VIEW_WIDTH,
                                               "height": VIEW_HEIGHT})
        settings = replace(self.settings, shadows="none", reflection_depth=0, ao=False)
        for width in widths:
            if stop is not None and stop.is_set():
                return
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
        from ..render import Renderer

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
                                 "resolution", low=MIN_RESOLUTION)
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
        from ..pipeline import plan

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
    from ..render import default_tolerance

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



def png_bytes(rgb) -> bytes:
    import io

    import numpy as np
    from PIL import Image

    data = io.BytesIO()
    # compress_level 1: a live frame is sent once; speed matters more than size.
    Image.fromarray(np.ascontiguousarray(rgb), "RGB").save(data, format="PNG", compress_level=1)
    return data.getvalue()
