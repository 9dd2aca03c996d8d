"""Sphere-traced previews of a scene: an image, its depth and normals, or an animation.

    import sdfmesh
    from sdfmesh.render import render, RenderSettings, write_png
    result = render(sdfmesh.load_scene("examples/menger.toml"),
                    settings=RenderSettings(shadows="soft", ao=True))
    write_png("menger.png", result.rgb)

The tracer (kernels/render.cl) steps each ray by a free radius: at least d / L
with the scene's Lipschitz bound L, so a shape with L > 1 (fBM, warps) is never
stepped through.  Three things make the steps longer without giving that up:
far from a displaced surface the ray steps by the scene's stand-in without its
noise (codegen.generate_far: the base's distance minus the noise's amplitude, with
the base's L, 1 against the rock's 10); steps are over-relaxed and each is checked
(its free ball must reach back to the last one, else the ray goes back); and the
primary rays of a 4 x 4 tile start where a cone around them found no surface
(cone_march).  Shadow rays step in the same way, and a shadow ray is blocked where
it comes within the lit point's own hit tolerance of a surface.  Where the scene
knows a ball that holds all of its surface (the Mandelbulb's: Mandelbulb.surface_ball)
the rays are cut to it, so a hard shadow ray ends where it leaves the ball instead
of at the far side of the clip box.
`Renderer(..., stepping="lipschitz")` is the plain d / L tracer, for comparison.
A ray is a hit when d < max(hit_tolerance * t, MIN_TOLERANCE) at distance t;
rays that use up `max_steps` are counted apart from rays that miss.  Each hit
is then moved onto f = 0 by a few more SDF evaluations (bracketing the first
sign change, never passing it by more than the tolerance): depth, normals,
shadow rays and reflections start from that point.  (Not for a distance
estimate such as the Mandelbulb's, drawn at the tolerance as before.)  A camera
inside the solid is reported, and the solid around it is cut away (each ray
first marches out of it) rather than drawn as a wall that fills the picture.

Colours are linear RGB in [0, 1]; images are written as 8-bit sRGB.
"""

from __future__ import annotations

import io
import math
import time as clock
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Iterator

import numpy as np

from . import checks
from .camera import (Camera, box_corners, check_count, check_number, check_vec3, finite_bounds,
                     frame_points, framing_box)
from .checks import show as _show
from .codegen import generate, generate_far
from .compiled import CompiledScene
from .errors import SceneError, UsageError
from .export import atomic_write, check_output_path
from .interface import CONE_MARCH, LANES, RENDER, Layout
from .kernels import read_kernel
from .memory import MemoryBudgetExceeded, default_memory_budget, format_bytes
from .nodes import Node
from .runtime import Runtime, launch
from .scene import Scene

SHADOW_MODES = ("none", "hard", "soft")
IMAGE_FORMATS = {".png": "png", ".gif": "gif"}
MAX_SIDE = 32768            # pixels along either side
MIN_TOLERANCE_SCALE = 1e-5  # the absolute hit tolerance near the camera, times the scene size
TILE = math.isqrt(LANES)    # a work-item traces a TILE x TILE block of pixels, one per lane
assert TILE * TILE == LANES
MAX_LIGHTS = 16
STEPPING = ("bounds", "lipschitz")
# The largest over-relaxation of a step (kernels/render.cl: next_omega).  Each step is
# checked, and omega follows the measured slope, so this only caps it.
MAX_RELAX = 1.9
PROBE_CELLS = 32            # the default camera probes the SDF on 32^3 points to frame the solid
# Bytes per pixel of one render: rgb 3, depth 4, normals 12, status 1.
BYTES_PER_PIXEL = 20

# -- what kernels/render.cl reads: its offsets and codes go to the build as -D constants ---
# The settings, packed in this order (Renderer._pack); the kernel reads slot `name` at S_NAME.
SETTINGS = Layout("S", (
    ("origin", 3),        # camera position
    ("forward", 3),       # unit view direction
    ("right", 3),         # right * tan(fov / 2) * aspect
    ("up", 3),            # up * tan(fov / 2)
    ("box_lo", 3),        # rays are clipped to this box; may be infinite
    ("box_hi", 3),
    ("max_dist", 1),      # no ray goes further than this
    ("inv_l", 1),         # 1 / Lipschitz bound: the step is d / L
    ("hit_tol", 1),       # a hit is d < HIT_TOL * t ...
    ("min_tol", 1),       # ... or d < MIN_TOL near the camera
    ("ambient", 1),
    ("diffuse", 1),
    ("specular", 1),
    ("shininess", 1),
    ("softness", 1),      # k in the soft shadow min(k h / t)
    ("reflect", 1),       # reflection coefficient
    ("ao_strength", 1),
    ("ao_dist", 1),       # AO samples reach this far along the normal
    ("tex_strength", 1),
    ("tex_freq", 1),
    ("tex_gain", 1),
    ("color", 3),         # linear base colour
    ("background", 3),    # linear background colour
    ("relax", 1),         # largest over-relaxation factor omega of a step (1: none)
    ("inv_l_far", 1),     # 1 / Lipschitz bound of scene_far
    ("near", 1),          # below this free radius from scene_far, scene_sdf is evaluated too
    ("ball_centre", 3),   # all of the surface lies in this ball: rays end where they leave it
    ("ball_radius", 1),   # inf: no ball (Renderer.surface_ball)
))
# The integer settings, read at I_NAME.
INTEGERS = Layout("I", (
    ("width", 1),
    ("height", 1),
    ("max_steps", 1),
    ("shadows", 1),       # SHADOW_MODES.index: 0 none, 1 hard, 2 soft
    ("bounces", 1),       # reflection depth
    ("ao", 1),            # 0 off, 1 on
    ("tex_octaves", 1),   # 0: no lighting texture
    ("tex_seed", 1),
    ("supersample", 1),   # n: n x n sub-pixels
    ("lights", 1),        # number of lights
    ("refine", 1),        # 1: move hits onto f = 0 (refine_hit); 0 for a distance estimate
))
# One row per light: kind (0 direction, 1 point), x, y, z, r, g, b, casts shadows (0/1).
LIGHT_STRIDE = 8
# Per-pixel status (RenderResult.status; ST_* in the kernel): the low two bits say how
# the ray ended, STATUS_STARTED_INSIDE is a flag (the ray began inside the solid).
STATUS_MISS, STATUS_HIT, STATUS_OUT_OF_STEPS, STATUS_STARTED_INSIDE = 0, 1, 2, 4


def build_defines() -> dict[str, int]:
    """The -D constants kernels/render.cl is built with (besides interface.build_defines)."""
    return {**SETTINGS.defines(), **INTEGERS.defines(), "LIGHT_STRIDE": LIGHT_STRIDE, "TILE": TILE,
            "ST_MISS": STATUS_MISS, "ST_HIT": STATUS_HIT, "ST_OUT_OF_STEPS": STATUS_OUT_OF_STEPS,
            "ST_STARTED_INSIDE": STATUS_STARTED_INSIDE}


def program_sources(root: Node, generated=None, far=None) -> list[str]:
    """What is pasted after root's scene_sdf() for the tracer: the lighting texture's
    fbm() (unless the scene has it), scene_far (if given) and kernels/render.cl."""
    generated = generated or generate(root)
    parts = []
    if "noise.cl" not in generated.files:  # the lighting texture needs fbm()
        parts.append(read_kernel("nodes/noise.cl"))
    if far is not None:
        parts.append(far.source)
    parts.append(read_kernel("render.cl"))
    return parts


# -- validation (names each field as render.<field>) -------------------------------------
def _number_at_least(low, open_=False, high=None):
    def check(value, path):
        check_number(value, path)  # camera's wording for what is not a finite number
        v = checks.number(value, path, low=low, low_open=open_, error=SceneError)
        # Each bound on its own, so that the message names the one crossed.
        return v if high is None else checks.number(value, path, high=high, error=SceneError)
    return check


def _optional(check):
    return lambda value, path: None if value is None else check(value, path)


def _whole(low, high):
    return lambda value, path: check_count(value, path, low=low, high=high)


def _boolean(value, path):
    return checks.boolean(value, path, error=SceneError)


def _colour(value, path):
    c = check_vec3(value, path)
    if not all(0 <= v <= 1 for v in c):
        raise SceneError(path, f"each component must be in [0, 1], got {list(c)}")
    return c


def _shadow_mode(value, path):
    if isinstance(value, bool):  # `shadows = true` in a scene file means hard shadows
        return "hard" if value else "none"
    if value not in SHADOW_MODES:
        raise SceneError(path, f"must be one of {', '.join(SHADOW_MODES)}, got {_show(value)}")
    return value


def _lights(value, path):
    if isinstance(value, (Light, dict)) or not isinstance(value, (list, tuple)):
        raise SceneError(path, f"must be a list of lights, got {_show(value)}")
    if len(value) > MAX_LIGHTS:
        raise SceneError(path, f"at most {MAX_LIGHTS} lights, got {len(value)}")
    out = []
    for i, item in enumerate(value):
        where = f"{path}[{i}]"
        if isinstance(item, Light):
            out.append(item)
        elif isinstance(item, dict):
            out.append(_light_from_table(item, where))
        else:
            raise SceneError(where, f"must be a light table, got {_show(item)}")
    return tuple(out)


def _light_from_table(table: dict, path: str) -> Light:
    known = {f.name for f in fields(Light)}
    for key in table:
        if key not in known:
            raise SceneError(f"{path}.{key}",
                             f"unknown light setting (known: {', '.join(sorted(known))})")
    probe = Light.__new__(Light)  # validate with this light's path before building it
    for f in fields(Light):
        object.__setattr__(probe, f.name, table.get(f.name, f.default))
    _validate_light(probe, path)
    return Light(**{f.name: getattr(probe, f.name) for f in fields(Light)})


def _validate_light(light: Light, path: str):
    if (light.direction is None) == (light.position is None):
        raise SceneError(path, "needs exactly one of `direction` (toward the light) or `position`")
    if light.direction is not None:
        d = check_vec3(light.direction, f"{path}.direction")
        if not any(d):
            raise SceneError(f"{path}.direction", "must not be zero, got [0, 0, 0]")
        object.__setattr__(light, "direction", d)
    else:
        object.__setattr__(light, "position", check_vec3(light.position, f"{path}.position"))
    object.__setattr__(light, "color", _colour(light.color, f"{path}.color"))
    object.__setattr__(light, "intensity", _number_at_least(0)(light.intensity, f"{path}.intensity"))
    object.__setattr__(light, "shadows", _boolean(light.shadows, f"{path}.shadows"))


def _rates(value, path):
    r = check_vec3(value, path)
    if min(r) < 0:
        raise SceneError(path, f"each rate must be >= 0, got {list(r)}")
    return r


# -- settings -------------------------------------------------------------------------
@dataclass(frozen=True)
class Light:
    """A light toward `direction` (a sun, from the scene toward it) or at `position`.

    Its colour is `color * intensity`; `shadows=False` makes it a fill light that
    casts none (and costs no shadow rays).  Point lights do not fall off with distance.
    """

    direction: tuple[float, float, float] | None = None
    position: tuple[float, float, float] | None = None
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 1.0
    shadows: bool = True

    def __post_init__(self):
        _validate_light(self, "light")


# A warm key light from the upper left (it casts the shadows) and a cool fill from the right.
DEFAULT_LIGHTS = (
    Light(direction=(-0.5, 1.0, 0.6), color=(1.0, 0.96, 0.9), intensity=1.0),
    Light(direction=(0.8, 0.3, -0.2), color=(0.6, 0.7, 1.0), intensity=0.3, shadows=False),
)


@dataclass(frozen=True)
class RenderSettings:
    """Everything but the camera.  Validated on construction: a bad value raises
    SceneError naming `render.<field>` (the same names as the scene's [render] table)."""

    lights: tuple[Light, ...] = DEFAULT_LIGHTS
    ambient: float = 0.12          # Phong terms
    diffuse: float = 0.85
    specular: float = 0.25
    shininess: float = 32.0
    color: tuple[float, float, float] = (0.72, 0.52, 0.34)  # used when `time` is None
    background: tuple[float, float, float] = (0.06, 0.07, 0.09)
    shadows: str = "hard"          # none | hard | soft
    softness: float = 12.0         # k of the soft shadow: larger is sharper
    reflection_depth: int = 0      # bounces
    reflectivity: float = 0.3      # each surface reflects this share of what reaches it
    ao: bool = False               # ambient occlusion
    ao_strength: float = 1.0
    ao_distance: float | None = None   # None: 5% of the scene's bounding radius
    texture: float = 0.0           # strength of the fBM texture on the lighting, 0 = off
    texture_frequency: float = 3.0
    texture_octaves: int = 4
    texture_hurst: float = 1.0
    texture_seed: int = 0
    time: float | None = None      # colour over time; None: a fixed `color`
    color_rates: tuple[float, float, float] = (0.9, 1.3, 1.7)   # radians per unit of time
    color_phases: tuple[float, float, float] = (2.2, 1.6, 0.9)
    supersample: int = 1           # n: n x n samples per pixel
    max_steps: int | None = None   # None: auto_max_steps(L), more for shapes with L > 1
    hit_tolerance: float | None = None  # relative to distance; None: half a pixel
    max_distance: float | None = None   # None: from the camera and the scene bounds

    def __post_init__(self):
        for f in fields(self):
            value = _CHECKS[f.name](getattr(self, f.name), f"render.{f.name}")
            object.__setattr__(self, f.name, value)

    def base_color(self) -> tuple[float, float, float]:
        return self.color if self.time is None else time_color(self.time, self.color_rates,
                                                                self.color_phases)


def time_color(t: float, rates, phases) -> tuple[float, float, float]:
    """Each RGB coefficient rises from 0 to 1 and falls back, smoothly, at its own rate."""
    return tuple(float(0.5 - 0.5 * math.cos(r * t + p)) for r, p in zip(rates, phases))


_CHECKS = {
    "lights": _lights,
    "ambient": _number_at_least(0),
    "diffuse": _number_at_least(0),
    "specular": _number_at_least(0),
    "shininess": _number_at_least(1, high=10000),
    "color": _colour,
    "background": _colour,
    "shadows": _shadow_mode,
    "softness": _number_at_least(0, open_=True),
    "reflection_depth": _whole(0, 8),
    "reflectivity": _number_at_least(0, high=1),
    "ao": _boolean,
    "ao_strength": _number_at_least(0),
    "ao_distance": _optional(_number_at_least(0, open_=True)),
    "texture": _number_at_least(0, high=1),
    "texture_frequency": _number_at_least(0, open_=True),
    "texture_octaves": _whole(1, 12),
    "texture_hurst": _number_at_least(0, open_=True, high=2),
    "texture_seed": _whole(0, 2 ** 24 - 1),
    "time": _optional(lambda v, p: check_number(v, p)),
    "color_rates": _rates,
    "color_phases": check_vec3,
    "supersample": _whole(1, 8),
    "max_steps": _optional(_whole(1, 100000)),
    "hit_tolerance": _optional(_number_at_least(1e-6, high=0.1)),
    "max_distance": _optional(_number_at_least(0, open_=True)),
}


# -- the [render] table: camera keys and settings ----------------------------------------
CAMERA_KEYS = {"camera": "position", "target": "target", "up": "up", "fov": "fov",
               "width": "width", "height": "height"}


def view_from_table(table: dict) -> dict:
    """The camera keys of a [render] table, validated: {"position": ..., "fov": ...}."""
    view = {}
    for key, name in CAMERA_KEYS.items():
        if key not in table:
            continue
        path, value = f"render.{key}", table[key]
        if name in ("position", "target", "up"):
            view[name] = check_vec3(value, path)
        elif name == "fov":
            fov = check_number(value, path)
            if not 0 < fov < 180:
                raise SceneError(path, f"must be between 0 and 180 degrees, got {_show(value)}")
            view[name] = fov
        else:
            view[name] = check_count(value, path, high=MAX_SIDE)
    return view


def settings_from_table(table: dict) -> RenderSettings:
    """The render settings of a [render] table; unknown keys are refused by name."""
    known = set(CAMERA_KEYS) | {f.name for f in fields(RenderSettings)}
    for key in table:
        if key not in known:
            raise SceneError(f"render.{key}", f"unknown setting (known: {', '.join(sorted(known))})")
    return RenderSettings(**{k: v for k, v in table.items() if k not in CAMERA_KEYS})


def make_camera(root: Node, view: dict | None = None, runtime: Runtime | None = None) -> Camera:
    """A camera from explicit view values; what is missing frames the solid (solid_samples):
    the bounded parts of the scene, as far as a coarse probe of the SDF finds them."""
    view = dict(view or {})
    width = view.pop("width", None) or 800
    height = view.pop("height", None) or 600
    fov = view.pop("fov", None) or 45.0
    up = view.pop("up", None) or (0.0, 1.0, 0.0)
    position, target = view.pop("position", None), view.pop("target", None)
    if view:
        raise UsageError(f"unknown camera values: {', '.join(view)}")
    try:
        if position is not None and target is not None:  # the user's view, as it is
            return Camera(position=position, target=target, up=up, fov=fov, width=width,
                          height=height)
        points, grow = solid_samples(root, runtime)
        if position is not None:
            target = tuple((points.min(axis=0) + points.max(axis=0)) / 2)
            if np.allclose(target, position):
                target = tuple(np.asarray(position) - (0.0, 0.0, 1.0))
        return frame_points(points, grow, width, height, fov, up=up, target=target,
                            position=position)
    except SceneError as e:  # name the [render] key (camera = position), not the Camera field
        field_name = e.path.removeprefix("camera.")
        key = "camera" if field_name == "position" else field_name
        raise SceneError(f"render.{key}", e.message) from None


def solid_samples(root: Node, runtime: Runtime | None = None,
                  cells: int = PROBE_CELLS) -> tuple[np.ndarray, float]:
    """Points of the solid and how far beyond them its surface may reach, for framing.

    Bounds can be loose (the Mandelbulb's box reaches far past the bulb) or infinite (a
    floor), so the SDF is probed at the centres of a cells^3 grid in the box of the
    scene's bounded parts (camera.framing_box): the samples inside the solid, each grown
    by a cell, hold every part of it that the grid resolves (a part thinner than a cell
    may be missed).  With nothing bounded, or no sample inside, the box's corners are
    framed instead.
    """
    from .sampling import Evaluator

    lo, hi, bounded = framing_box(root)
    if not bounded:
        return box_corners(lo, hi), 0.0
    h = (hi - lo) / cells
    axes = [lo[a] + (np.arange(cells) + 0.5) * h[a] for a in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = grid[Evaluator(root, runtime=runtime).points(grid) < 0]
    if not len(inside):
        return box_corners(lo, hi), 0.0
    return inside, float(np.linalg.norm(h))


# -- results -----------------------------------------------------------------------------
@dataclass
class RenderResult:
    rgb: np.ndarray            # (H, W, 3) uint8, sRGB
    depth: np.ndarray          # (H, W) float32: distance along the ray, NaN where nothing was hit
    normals: np.ndarray        # (H, W, 3) float32 unit normals, NaN where nothing was hit
    status: np.ndarray         # (H, W) uint8, STATUS_* (kernels/render.cl: ST_*)
    camera: Camera
    settings: RenderSettings
    camera_inside: bool        # the camera is inside the solid (the solid around it is cut away)
    camera_distance: float     # the SDF at the camera (float64 reference)
    tolerance: float           # the relative hit tolerance used
    seconds: float

    @property
    def hit(self) -> np.ndarray:
        return (self.status & 3) == STATUS_HIT

    @property
    def hits(self) -> int:
        return int(np.count_nonzero(self.hit))

    @property
    def out_of_steps(self) -> int:
        return int(np.count_nonzero((self.status & 3) == STATUS_OUT_OF_STEPS))

    @property
    def misses(self) -> int:
        return int(np.count_nonzero((self.status & 3) == STATUS_MISS))



# -- the renderer -------------------------------------------------------------------------
class Renderer:
    """A scene compiled once for sphere tracing; call render() for each frame.

    stepping="bounds" (the default) steps by the larger of f / L and what the scene's
    cheap stand-in allows (codegen.generate_far: a displaced shape without its noise,
    minus the noise's amplitude), over-relaxed and checked (kernels/render.cl).
    stepping="lipschitz" is the plain d / L sphere tracer of before, for comparison.
    """

    def __init__(self, root: Node, runtime: Runtime | None = None, stepping: str = "bounds"):
        if stepping not in STEPPING:
            raise UsageError(f"stepping must be one of {', '.join(STEPPING)}, got {stepping!r}")
        self.root = root
        self.stepping = stepping
        generated = generate(root)
        self.far = generate_far(root) if stepping == "bounds" else None
        self.compiled = CompiledScene(root, program_sources(root, generated, self.far),
                                      runtime=runtime, generated=generated,
                                      defines=build_defines())
        self.runtime = self.compiled.runtime
        self.program = self.compiled.program
        self.lipschitz = self.compiled.lipschitz  # an attribute: tests set it to step recklessly
        self._params = self.compiled.params
        far_params = self.far.params if self.far is not None else np.zeros(1)
        self._far_params = self._input(far_params.astype(self.compiled.real))
        # Over-relaxed steps and cones pay where L > 1 or the distance is an estimate (the
        # rock: 2.5x with the stand-in; the Mandelbulb: 1.4x).  A bound with L = 1 (the
        # sponge) falls at slope ~1 toward its surfaces, where no step can be over-relaxed,
        # and its first steps are long already: there both only cost (3-8% measured).
        eager = stepping == "bounds" and (self.lipschitz > 1 or not root.lipschitz_is_bound())
        self.relax = MAX_RELAX if eager else 1.0  # the cap of omega; 1: no over-relaxation
        self.cones = eager  # primary rays start where their 4 x 4 tile's cone found no surface
        # Hits move onto f = 0 where f is a distance bound; a distance estimate's zero
        # set lies deep inside the shell it is drawn at (kernels/render.cl: refine_hit).
        self.refine = root.lipschitz_is_bound()
        # A ball that holds all of the surface drawn at a tolerance, from the nodes that know
        # one (the Mandelbulb's: tolerance -> (centre, radius) or None); None: no ball.
        self.surface_ball = getattr(root, "surface_ball", None)
        lo, hi = root.bounds()
        self.bounds = (np.asarray(lo, dtype=float), np.asarray(hi, dtype=float))
        flo, fhi = finite_bounds(lo, hi)
        self.radius = float(np.linalg.norm(fhi - flo) / 2) or 1.0
        self.centre = (flo + fhi) / 2

    def _input(self, array: np.ndarray):
        return self.compiled.input(array)

    def render(self, camera: Camera, settings: RenderSettings | None = None) -> RenderResult:
        settings = settings or RenderSettings()
        check_image_memory(camera.width, camera.height)
        start = clock.perf_counter()
        tolerance = settings.hit_tolerance or default_tolerance(camera, settings.supersample)
        s, i, lights = self._pack(camera, settings, tolerance)
        h, w = camera.height, camera.width
        out = {"rgb": np.empty((h, w, 3), np.uint8), "depth": np.empty((h, w), np.float32),
               "normals": np.empty((h, w, 3), np.float32), "status": np.empty((h, w), np.uint8)}
        self._run(out, s, i, lights, (-(-w // TILE), -(-h // TILE)))
        distance = float(self.root.reference(np.asarray([camera.position], dtype=float))[0])
        return RenderResult(camera=camera, settings=settings, tolerance=tolerance,
                            camera_inside=bool(np.any(out["status"] & STATUS_STARTED_INSIDE)),
                            camera_distance=distance, seconds=clock.perf_counter() - start, **out)

    def _run(self, out: dict, s, i, lights, global_size):
        cl, queue = self.runtime.cl, self.runtime.queue
        # Device buffers of their own, copied out: USE_HOST_PTR on NumPy arrays not
        # aligned as the device asks crashed PoCL 3.0 now and then (sampling.py).
        names = ("rgb", "depth", "normals", "status")
        bufs = {n: self.compiled.buffer(out[n].nbytes, cl.mem_flags.WRITE_ONLY) for n in names}
        # Held here until the kernel is done: set_args keeps no reference to a buffer.
        inputs = {"S": self._input(s), "I": self._input(i), "lights": self._input(lights)}
        t_free = self._cone_march(inputs, global_size)
        kernel = self.compiled.bind(RENDER, **bufs, **inputs, P=self._params, F=self._far_params,
                                    t_free=t_free)
        launch(queue, kernel, global_size)  # small work-groups: runtime.local_size
        for n in names:
            cl.enqueue_copy(queue, out[n], bufs[n])
        queue.finish()

    def _cone_march(self, inputs, global_size):
        """A device buffer of float32 per tile: how far its rays are free of surface
        (kernels/render.cl: cone_march); zeros without cones."""
        queue = self.runtime.queue
        tiles = global_size[0] * global_size[1]
        t_free = self.compiled.buffer(4 * tiles)
        if self.cones:  # one lane per tile: work-items of TILE x TILE tiles
            kernel = self.compiled.bind(CONE_MARCH, t_free=t_free, P=self._params,
                                        F=self._far_params, S=inputs["S"], I=inputs["I"])
            launch(queue, kernel, (-(-global_size[0] // TILE), -(-global_size[1] // TILE)))
        else:
            self.runtime.cl.enqueue_fill_buffer(queue, t_free, np.float32(0), 0, 4 * tiles)
        return t_free

    def cone_starts(self, camera: Camera, settings: RenderSettings | None = None) -> np.ndarray:
        """(ceil(H / 4), ceil(W / 4)) float32: where the primary rays of each 4 x 4 tile
        of pixels start, every one of them free of surface before it (for tests)."""
        settings = settings or RenderSettings()
        tolerance = settings.hit_tolerance or default_tolerance(camera, settings.supersample)
        s, i, lights = self._pack(camera, settings, tolerance)
        size = (-(-camera.width // TILE), -(-camera.height // TILE))
        inputs = {"S": self._input(s), "I": self._input(i)}
        out = np.empty((size[1], size[0]), np.float32)
        self.runtime.cl.enqueue_copy(self.runtime.queue, out, self._cone_march(inputs, size))
        self.runtime.queue.finish()
        return out

    def _pack(self, camera: Camera, st: RenderSettings, tolerance: float):
        """The settings as kernels/render.cl reads them: SETTINGS, INTEGERS and the lights."""
        forward, right, up = camera.image_plane()
        pad = 1e-3 * self.radius  # the bounds are tight; keep the surface strictly inside
        lo, hi = self.bounds[0] - pad, self.bounds[1] + pad
        max_distance = st.max_distance or (
            float(np.linalg.norm(np.subtract(camera.position, self.centre))) + 4 * self.radius)
        ao_distance = st.ao_distance or 0.05 * self.radius
        relax, inv_l_far, near = self._stepping_settings()
        min_tol = MIN_TOLERANCE_SCALE * max(1.0, self.radius)
        ball_centre, ball_radius = self._ball(max(tolerance * max_distance, min_tol), pad)
        s = SETTINGS.pack(
            self.compiled.real, origin=camera.position, forward=forward, right=right, up=up,
            box_lo=lo, box_hi=hi, max_dist=max_distance, inv_l=1.0 / self.lipschitz,
            hit_tol=tolerance, min_tol=min_tol,
            ambient=st.ambient, diffuse=st.diffuse, specular=st.specular, shininess=st.shininess,
            softness=st.softness, reflect=st.reflectivity, ao_strength=st.ao_strength,
            ao_dist=ao_distance, tex_strength=st.texture, tex_freq=st.texture_frequency,
            tex_gain=2.0 ** -st.texture_hurst, color=st.base_color(), background=st.background,
            relax=relax, inv_l_far=inv_l_far, near=near, ball_centre=ball_centre,
            ball_radius=ball_radius)
        steps = st.max_steps or auto_max_steps(self.lipschitz)
        i = INTEGERS.pack(
            np.int32, width=camera.width, height=camera.height, max_steps=steps,
            shadows=SHADOW_MODES.index(st.shadows), bounces=st.reflection_depth, ao=int(st.ao),
            tex_octaves=st.texture_octaves if st.texture > 0 else 0, tex_seed=st.texture_seed,
            supersample=st.supersample, lights=len(st.lights), refine=int(self.refine))
        # one row a light, and one row with none: no empty buffer
        lights = np.zeros((max(1, len(st.lights)), LIGHT_STRIDE), dtype=self.compiled.real)
        for row, light in zip(lights, st.lights):
            row[0] = 0 if light.direction is not None else 1
            row[1:4] = light.direction if light.direction is not None else light.position
            row[4:7] = np.asarray(light.color) * light.intensity
            row[7] = 1 if light.shadows else 0
        return s, i, lights.ravel()

    def _ball(self, tolerance: float, pad: float):
        """S_BALL_CENTRE, S_BALL_RADIUS: the surface ball for the largest tolerance any
        ray is drawn at (no ray goes past max_dist), padded like the box; inf: none."""
        ball = self.surface_ball(tolerance) if self.surface_ball is not None else None
        if ball is None:
            return np.zeros(3), math.inf
        return ball[0], ball[1] + pad

    def _stepping_settings(self) -> list[float]:
        """S_RELAX, S_INV_L_FAR, S_NEAR (kernels/render.cl; GeneratedFar.stepping)."""
        if self.far is None:
            return [self.relax, 0.0, math.inf]
        return [self.relax, *self.far.stepping(self.lipschitz)]


def auto_max_steps(lipschitz: float) -> int:
    """Steps of d / L shrink with L: a grazing ray near an fBM surface needs about L times
    as many.  256 for L = 1; 100 L up to 10000 beyond."""
    return int(max(256, min(10000, math.ceil(100 * lipschitz))))


def default_tolerance(camera: Camera, supersample: int = 1) -> float:
    """Half the angle a (sub-)pixel subtends: a hit is closer than half a pixel's footprint."""
    return 0.5 * 2 * camera.tan_half_fov / camera.height / supersample


def check_image_memory(width: int, height: int, frames: int = 1, budget: int | None = None,
                       per_frame_pixel: int = 0):
    """Refuse an image (or animation) that would not fit in memory, before allocating it."""
    for name, side in (("width", width), ("height", height)):
        if side > MAX_SIDE:
            raise UsageError(f"--{name}: must be <= {MAX_SIDE}, got {side}")
    need = width * height * (BYTES_PER_PIXEL + frames * per_frame_pixel)
    budget = budget or default_memory_budget()
    if need > budget:
        of_frames = f" of {frames} frames" if frames > 1 else ""
        raise MemoryBudgetExceeded(
            f"a {width}x{height} render{of_frames} needs about {format_bytes(need)}, more than "
            f"the memory budget of {format_bytes(budget)}; use a smaller --width/--height or "
            "fewer --frames")
    return need


def _as_scene(scene_or_node) -> Scene:
    if isinstance(scene_or_node, Scene):
        return scene_or_node
    if isinstance(scene_or_node, Node):
        return Scene(root=scene_or_node)
    raise UsageError(f"render() needs a Scene or a Node, got {type(scene_or_node).__name__}")


def render(scene_or_node, camera: Camera | None = None, settings: RenderSettings | None = None,
           runtime: Runtime | None = None) -> RenderResult:
    """Render a scene (or a bare node tree).  Missing camera or settings come from the
    scene's [render] table, then from its bounds and the defaults."""
    scene = _as_scene(scene_or_node)
    if settings is None:
        settings = settings_from_table(scene.render)
    if camera is None:
        camera = make_camera(scene.root, view_from_table(scene.render))
    return Renderer(scene.root, runtime).render(camera, settings)


def turntable(renderer: Renderer, camera: Camera, settings: RenderSettings, frames: int,
              fps: float = 12.0, orbit: bool = True) -> Iterator[RenderResult]:
    """Frame k at time settings.time + k / fps, the camera turned 360 k / frames degrees."""
    start = settings.time or 0.0
    for k in range(frames):
        cam = camera.orbit(360.0 * k / frames) if orbit else camera
        yield renderer.render(cam, replace(settings, time=start + k / fps))


# -- files ------------------------------------------------------------------------------
def linear_to_srgb8(c) -> np.ndarray:
    """The sRGB transfer of linear colour in [0, 1], rounded to 8 bits (as the kernel does)."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0, 1)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    return np.round(s * 255).astype(np.uint8)


def write_png(path, rgb: np.ndarray) -> Path:
    from PIL import Image

    path = check_output_path(path, {".png": "png"})
    data = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb), "RGB").save(data, format="PNG")
    return atomic_write(path, lambda f: f.write(data.getvalue()))


def write_npy(path, array: np.ndarray) -> Path:
    path = check_output_path(path, {".npy": "npy"})
    return atomic_write(path, lambda f: np.save(f, array))


def write_gif(path, frames: list[np.ndarray], fps: float = 12.0) -> Path:
    """An endlessly looping GIF; each frame gets its own 256-colour palette."""
    from PIL import Image

    path = check_output_path(path, {".gif": "gif"})
    images = [Image.fromarray(np.ascontiguousarray(f), "RGB").quantize(256) for f in frames]
    data = io.BytesIO()
    images[0].save(data, format="GIF", save_all=True, append_images=images[1:],
                   duration=max(20, round(1000 / fps)), loop=0)
    return atomic_write(path, lambda f: f.write(data.getvalue()))


def frame_paths(path, count: int) -> list[Path]:
    """`out.png` -> out-0000.png, out-0001.png, ..."""
    path = Path(path)
    return [path.with_name(f"{path.stem}-{k:04d}{path.suffix}") for k in range(count)]


def write_png_frames(path, frames: list[np.ndarray]) -> list[Path]:
    return [write_png(p, f) for p, f in zip(frame_paths(path, len(frames)), frames)]
