"""Spheres that fall, bounce, slide and collide in a scene's distance field.

    import sdfmesh
    from sdfmesh.simulate import SimulationSettings, drop, simulate
    scene = sdfmesh.load_scene("examples/menger.toml")
    balls = drop(scene, count=200, seed=1)
    track = simulate(scene, balls, seconds=4.0, settings=SimulationSettings(restitution=0.6))
    track.save("drop.npz")       # time (T,), position (T, N, 3), velocity (T, N, 3), radius, mass

How a step works (kernels/simulate.cl has the details):

1. Ball against ball (NumPy, optional): pairs are found on a uniform grid whose cell
   is the largest diameter, sorted by cell.  Each touching pair that approaches gets
   an impulse along the centre line, equal and opposite, and each overlapping pair is
   pushed apart, mass-weighted, so the centre of mass does not move.
2. Ball against scene (OpenCL, 16 spheres per work-item): sub-steps of semi-implicit
   Euler, each no longer than the distance field allows (clearance / L), with
   bounce (restitution), support against gravity and Coulomb friction in contact.

Why the energy never grows (mass 1, gravity g, potential -g.p):
* A sub-step v -> u (gravity plus impulses), p -> p + u h changes the energy by
  0.5 |u - h g|^2 - 0.5 |v|^2 - 0.5 h^2 |g|^2.  Bounce with restitution <= 1 shrinks
  the normal part of v; support leaves u_n - h g_n = -h g_n; friction takes a convex
  combination of v_t and -h g_t.  So |u - h g|^2 <= |v|^2 + h^2 |g|^2, and the change
  is <= 0.
* Pair impulses that act at once are each scaled by 1 / (the larger number of
  impulses either ball takes this step); by Cauchy-Schwarz the sum then removes at
  least the scaled sum of what each pair alone would remove, which is >= 0.
* Mass-weighted separation keeps the centre of mass, so the potential energy in
  uniform gravity does not change.
* Projecting a sphere out of the solid pays the potential energy it gains out of
  its kinetic energy.
What is left is float32 rounding, which the tests bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .codegen import generate
from .errors import UsageError
from .kernels import read_kernel
from .meshing import default_memory_budget, format_bytes
from .nodes import Node
from .progress import QUIET, Progress
from .runtime import Runtime, default_runtime
from .scene import Scene

LANES = 16
STANDARD_GRAVITY = (0.0, -9.81, 0.0)
# Position, velocity (3 each), radius and the time each sphere could not move for.
_ROWS = 8


# --------------------------------------------------------------------------
# State and settings
# --------------------------------------------------------------------------

@dataclass
class Balls:
    """N spheres: position (N, 3), velocity (N, 3), radius (N,) and mass (N,), float64."""

    position: np.ndarray
    velocity: np.ndarray
    radius: np.ndarray
    mass: np.ndarray

    def __post_init__(self):
        self.position = _array("position", self.position, (-1, 3))
        n = len(self.position)
        self.velocity = _array("velocity", self.velocity, (n, 3))
        self.radius = _array("radius", self.radius, (n,))
        self.mass = _array("mass", self.mass, (n,))
        if n == 0:
            raise UsageError("position: needs at least one sphere, got 0")
        for name, values in (("radius", self.radius), ("mass", self.mass)):
            bad = np.flatnonzero(values <= 0)
            if len(bad):
                raise UsageError(f"{name}: must be > 0, got {values[bad[0]]:g} for sphere {bad[0]}")

    @property
    def count(self) -> int:
        return len(self.position)

    def copy(self) -> Balls:
        return Balls(self.position.copy(), self.velocity.copy(), self.radius.copy(), self.mass.copy())

    @classmethod
    def at_rest(cls, position, radius, density: float = 1.0) -> Balls:
        """Spheres with zero velocity and mass density * volume."""
        position = _array("position", position, (-1, 3))
        radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(position),)).copy()
        return cls(position, np.zeros_like(position), radius, density * 4 / 3 * np.pi * radius ** 3)


def _array(name: str, value, shape) -> np.ndarray:
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise UsageError(f"{name}: must be an array of numbers") from None
    want = tuple(shape)
    try:
        a = a.reshape(want)
    except ValueError:
        raise UsageError(f"{name}: must have shape {_shape_text(want)}, got {a.shape}") from None
    if not np.isfinite(a).all():
        raise UsageError(f"{name}: must be finite, got {a[~np.isfinite(a)].flat[0]}")
    return a


def _shape_text(shape) -> str:
    return "(" + ", ".join("N" if s == -1 else str(s) for s in shape) + ")"


@dataclass(frozen=True)
class SimulationSettings:
    """How spheres move: gravity (m/s^2 as a vector), restitution in [0, 1] (1 bounces back
    at full speed), friction >= 0 (Coulomb coefficient), time step dt (s), contact tolerance
    (scene units: closer than this to the surface is in contact), ball_collisions on/off and
    the most sub-steps a sphere may take in one step."""

    gravity: tuple[float, float, float] = STANDARD_GRAVITY
    restitution: float = 0.5
    friction: float = 0.3
    dt: float = 1 / 240
    tolerance: float = 1e-3
    ball_collisions: bool = True
    max_substeps: int = 64

    def __post_init__(self):
        g = tuple(float(v) for v in np.asarray(self.gravity, dtype=float).ravel())
        if len(g) != 3 or not all(math.isfinite(v) for v in g):
            raise UsageError(f"gravity: must be three finite numbers, got {self.gravity!r}")
        object.__setattr__(self, "gravity", g)
        _check_number("restitution", self.restitution, 0.0, 1.0)
        _check_number("friction", self.friction, 0.0, math.inf)
        _check_number("dt", self.dt, 0.0, math.inf, low_open=True)
        _check_number("tolerance", self.tolerance, 0.0, math.inf, low_open=True)
        if not isinstance(self.ball_collisions, bool):
            raise UsageError(f"ball_collisions: must be true or false, got {self.ball_collisions!r}")
        if isinstance(self.max_substeps, bool) or not isinstance(self.max_substeps, int) \
                or self.max_substeps < 1:
            raise UsageError(f"max_substeps: must be a whole number >= 1, got {self.max_substeps!r}")


def _check_number(name, value, low, high, low_open=False):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok:
        raise UsageError(f"{name}: must be a finite number, got {value!r}")
    if value < low or (low_open and value == low) or value > high:
        lo = f"> {low:g}" if low_open else f">= {low:g}"
        want = lo if math.isinf(high) else f"in [{low:g}, {high:g}]"
        raise UsageError(f"{name}: must be {want}, got {value:g}")


def energy(balls: Balls, gravity=STANDARD_GRAVITY) -> float:
    """Kinetic plus potential energy, sum of m (|v|^2 / 2 - g . p)."""
    g = np.asarray(gravity, dtype=np.float64)
    kinetic = 0.5 * np.sum(balls.mass * np.sum(balls.velocity ** 2, axis=1))
    potential = -np.sum(balls.mass * (balls.position @ g))
    return float(kinetic + potential)


def momentum(balls: Balls) -> np.ndarray:
    return np.sum(balls.mass[:, None] * balls.velocity, axis=0)


# --------------------------------------------------------------------------
# Ball against ball: a uniform grid in NumPy
# --------------------------------------------------------------------------

_NEIGHBOURS = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)],
                       dtype=np.int64)
# Cells are keyed by x + y K + z K^2 with int64 wrap-around: unique for |cell| < K / 2,
# and a collision further out only adds candidate pairs that the distance test drops.
_KEY_BASE = np.int64(1 << 21)
_CELL_LIMIT = float(1 << 40)


def _cell_key(cells: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        return cells[:, 0] + _KEY_BASE * (cells[:, 1] + _KEY_BASE * cells[:, 2])


def touching_pairs(position: np.ndarray, radius: np.ndarray, reach: float = 0.0):
    """Pairs (i, j), i < j, whose surfaces are closer than `reach`; found on a grid."""
    n = len(position)
    size = 2 * float(radius.max()) + reach
    cells = np.floor(np.clip(position / size, -_CELL_LIMIT, _CELL_LIMIT)).astype(np.int64)
    order = np.argsort(_cell_key(cells), kind="stable")
    sorted_keys = _cell_key(cells)[order]
    found_i, found_j = [], []
    for offset in _NEIGHBOURS:
        keys = _cell_key(cells + offset)
        start = np.searchsorted(sorted_keys, keys, "left")
        count = np.searchsorted(sorted_keys, keys, "right") - start
        total = int(count.sum())
        if total == 0:
            continue
        i = np.repeat(np.arange(n), count)
        first = np.repeat(np.cumsum(count) - count, count)
        j = order[np.repeat(start, count) + np.arange(total) - first]
        keep = i < j
        found_i.append(i[keep])
        found_j.append(j[keep])
    if not found_i:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pair = np.unique(np.concatenate(found_i) * n + np.concatenate(found_j))
    i, j = pair // n, pair % n
    gap = np.linalg.norm(position[j] - position[i], axis=1) - radius[i] - radius[j]
    close = gap < reach
    return i[close], j[close]


def collide_balls(balls: Balls, restitution: float, reach: float = 0.0) -> int:
    """Impulses and separation between touching spheres, in place; returns the pair count."""
    i, j = touching_pairs(balls.position, balls.radius, reach)
    if len(i) == 0:
        return 0
    p, v, r, m = balls.position, balls.velocity, balls.radius, balls.mass
    normal, dist = _unit_centre_lines(p[j] - p[i])
    inv_i, inv_j = 1 / m[i], 1 / m[j]
    closing = np.sum((v[j] - v[i]) * normal, axis=1)
    approaching = closing < 0
    impulse = np.where(approaching, -(1 + restitution) * closing / (inv_i + inv_j), 0.0)
    impulse *= _shared_scale(i, j, approaching, len(p))
    _scatter_add(v, i, -(impulse * inv_i)[:, None] * normal)
    _scatter_add(v, j, (impulse * inv_j)[:, None] * normal)
    overlap = np.maximum(r[i] + r[j] - dist, 0.0)
    overlap *= _shared_scale(i, j, overlap > 0, len(p))
    share_i = inv_i / (inv_i + inv_j)  # the lighter sphere moves further
    _scatter_add(p, i, -(overlap * share_i)[:, None] * normal)
    _scatter_add(p, j, (overlap * (1 - share_i))[:, None] * normal)
    return len(i)


def _unit_centre_lines(d: np.ndarray):
    dist = np.linalg.norm(d, axis=1)
    same = dist == 0  # concentric spheres: separate them along y
    normal = np.where(same[:, None], [0.0, 1.0, 0.0], d / np.where(same, 1.0, dist)[:, None])
    return normal, dist


def _shared_scale(i, j, acting, n):
    """1 / the larger number of acting pairs either sphere is in: keeps simultaneous
    impulses from adding energy (see the module notes)."""
    count = np.bincount(i[acting], minlength=n) + np.bincount(j[acting], minlength=n)
    return 1.0 / np.maximum(np.maximum(count[i], count[j]), 1)


def _scatter_add(target: np.ndarray, index: np.ndarray, values: np.ndarray):
    for axis in range(target.shape[1]):
        target[:, axis] += np.bincount(index, weights=values[:, axis], minlength=len(target))


# --------------------------------------------------------------------------
# Ball against scene: the OpenCL kernel
# --------------------------------------------------------------------------

def _root(scene) -> Node:
    if isinstance(scene, Scene):
        return scene.root
    if isinstance(scene, Node):
        return scene
    raise UsageError(f"scene: must be a Scene or a node tree, got {type(scene).__name__}")


def state_bytes(count: int) -> int:
    """Memory for N spheres while stepping: packed rows, the float64 state, grid scratch."""
    return count * (_ROWS * 4 * 2 + 8 * 8 + 27 * 8 * 6)


def check_fits(need: int, what: str, budget: int | None = None):
    budget = default_memory_budget() if budget is None else budget
    if need > budget:
        raise UsageError(f"{what} needs about {format_bytes(need)}, more than the memory budget "
                         f"of {format_bytes(budget)}")


class Simulator:
    """A scene compiled once for stepping spheres; reuse it for many steps."""

    def __init__(self, scene: Scene | Node, settings: SimulationSettings | None = None,
                 precision: str = "float", runtime: Runtime | None = None):
        self.root = _root(scene)
        self.settings = settings or SimulationSettings()
        self.runtime = runtime or default_runtime()
        self.dtype = np.float64 if precision == "double" else np.float32
        generated = generate(self.root)
        program = self.runtime.build(generated.source + "\n" + read_kernel("simulate.cl"),
                                     double=precision == "double")
        cl = self.runtime.cl
        self._params = cl.Buffer(self.runtime.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
                                 hostbuf=generated.params.astype(self.dtype))
        self._kernel = cl.Kernel(program, "advance_spheres")  # fetched once: see sampling.py
        self.lipschitz = float(self.root.lipschitz())
        self.cut_short = 0  # sphere-steps that ran out of sub-steps, since creation

    def step(self, balls: Balls, dt: float | None = None) -> Balls:
        """A new state one time step dt later (settings.dt by default)."""
        out = balls.copy()
        self.advance(out, 1, dt)
        return out

    def advance(self, balls: Balls, steps: int, dt: float | None = None):
        """Advance `balls` in place by `steps` steps."""
        dt = self.settings.dt if dt is None else dt
        _check_number("dt", dt, 0.0, math.inf, low_open=True)
        packed = _Packed(self, balls)
        for _ in range(steps):
            if self.settings.ball_collisions:
                packed.download(balls)
                collide_balls(balls, self.settings.restitution, self.settings.tolerance)
                packed.upload(balls)
            packed.launch(dt)
        packed.download(balls)
        self.cut_short += packed.cut_short


class _Packed:
    """Spheres as rows of device arrays padded to a multiple of LANES (x, y, z, vx, vy, vz,
    radius, time left).  Padding lanes copy the last sphere, so they finish with it."""

    def __init__(self, sim: Simulator, balls: Balls):
        self.sim = sim
        self.n = balls.count
        self.padded = -(-self.n // LANES) * LANES
        check_fits(state_bytes(self.n), f"stepping {self.n:,} spheres")
        cl, ctx = sim.runtime.cl, sim.runtime.context
        self.rows = np.zeros((_ROWS, self.padded), dtype=sim.dtype)
        self.buffers = [cl.Buffer(ctx, cl.mem_flags.READ_WRITE, self.rows[0].nbytes) for _ in range(_ROWS)]
        self.cut_short = 0
        self.upload(balls, radius=True)

    def upload(self, balls: Balls, radius: bool = False):
        cl, q = self.sim.runtime.cl, self.sim.runtime.queue
        columns = [*balls.position.T, *balls.velocity.T] + ([balls.radius] if radius else [])
        for row, values in enumerate(columns):
            self.rows[row, :self.n] = values
            self.rows[row, self.n:] = values[-1]
            cl.enqueue_copy(q, self.buffers[row], self.rows[row])

    def download(self, balls: Balls):
        cl, q = self.sim.runtime.cl, self.sim.runtime.queue
        for row in range(6):
            cl.enqueue_copy(q, self.rows[row], self.buffers[row])
        cl.enqueue_copy(q, self.rows[7], self.buffers[7])
        balls.position[:] = self.rows[0:3, :self.n].T
        balls.velocity[:] = self.rows[3:6, :self.n].T
        self.cut_short = int(np.count_nonzero(self.rows[7, :self.n] > 0))

    def launch(self, dt: float):
        s, f = self.sim.settings, self.sim.dtype
        gx, gy, gz = s.gravity
        self.sim._kernel.set_args(*self.buffers[:7], self.sim._params, f(gx), f(gy), f(gz), f(dt),
                                  f(s.restitution), f(s.friction), f(s.tolerance),
                                  f(1 / self.sim.lipschitz), f(_normal_eps(s.tolerance)),
                                  np.int32(s.max_substeps), self.buffers[7])
        cl = self.sim.runtime.cl
        cl.enqueue_nd_range_kernel(self.sim.runtime.queue, self.sim._kernel, (self.padded // LANES,), None)


def _normal_eps(tolerance: float) -> float:
    # Central differences closer than float32 can resolve near unit coordinates are noise.
    return max(0.5 * tolerance, 1e-4)


def step(scene: Scene | Node, balls: Balls, dt: float | None = None,
         settings: SimulationSettings | None = None) -> Balls:
    """The spheres one time step dt later.  Builds (from cache) the program each call;
    for many steps use Simulator or simulate()."""
    return Simulator(scene, settings).step(balls, dt)


# --------------------------------------------------------------------------
# Many steps, recorded
# --------------------------------------------------------------------------

@dataclass
class Trajectory:
    """Recorded motion: time (T,), position and velocity (T, N, 3), radius and mass (N,)."""

    time: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    radius: np.ndarray
    mass: np.ndarray
    settings: dict = field(default_factory=dict)

    def frame(self, k: int) -> Balls:
        return Balls(self.position[k], self.velocity[k], self.radius, self.mass)

    def save(self, path) -> object:
        """Write an .npz atomically (a failed write leaves any old file as it was)."""
        from .export import atomic_write

        arrays = dict(time=self.time, position=self.position, velocity=self.velocity,
                      radius=self.radius, mass=self.mass,
                      **{f"settings_{k}": np.asarray(v) for k, v in self.settings.items()})
        return atomic_write(path, lambda f: np.savez(f, **arrays))

    @classmethod
    def load(cls, path) -> Trajectory:
        with np.load(path) as data:
            settings = {k[len("settings_"):]: data[k] for k in data.files if k.startswith("settings_")}
            return cls(data["time"], data["position"], data["velocity"], data["radius"],
                       data["mass"], settings)


def trajectory_bytes(frames: int, count: int) -> int:
    return frames * count * 6 * 4


def frame_steps(seconds: float, dt: float, record_every: int) -> list[int]:
    """The step numbers recorded: 0, record_every, ... and always the last step."""
    steps = max(1, round(seconds / dt))
    marks = list(range(0, steps + 1, record_every))
    return marks if marks[-1] == steps else marks + [steps]


def simulate(scene: Scene | Node, balls: Balls, seconds: float,
             settings: SimulationSettings | None = None, record_every: int = 1,
             progress: Progress = QUIET, simulator: Simulator | None = None) -> Trajectory:
    """Advance `balls` (not changed) for `seconds`; record every `record_every` steps."""
    settings = settings or (simulator.settings if simulator else SimulationSettings())
    _check_number("seconds", seconds, 0.0, math.inf, low_open=True)
    if isinstance(record_every, bool) or not isinstance(record_every, int) or record_every < 1:
        raise UsageError(f"record_every: must be a whole number >= 1, got {record_every!r}")
    marks = frame_steps(seconds, settings.dt, record_every)
    check_fits(trajectory_bytes(len(marks), balls.count) + state_bytes(balls.count),
               f"a trajectory of {len(marks):,} frames of {balls.count:,} spheres")
    sim = simulator or Simulator(scene, settings)
    state = balls.copy()
    position = np.empty((len(marks), state.count, 3), np.float32)
    velocity = np.empty_like(position)
    position[0], velocity[0] = state.position, state.velocity
    progress.stage("simulate")
    for k in range(1, len(marks)):
        sim.advance(state, marks[k] - marks[k - 1], settings.dt)
        position[k], velocity[k] = state.position, state.velocity
        progress.update(marks[k], marks[-1])
    progress.done()
    return Trajectory(np.asarray(marks, dtype=np.float64) * settings.dt, position, velocity,
                      state.radius.copy(), state.mass.copy(), _settings_record(settings))


def _settings_record(s: SimulationSettings) -> dict:
    return dict(gravity=np.array(s.gravity), restitution=s.restitution, friction=s.friction,
                dt=s.dt, tolerance=s.tolerance, ball_collisions=s.ball_collisions)


# --------------------------------------------------------------------------
# Starting positions
# --------------------------------------------------------------------------

def default_radius(scene: Scene | Node) -> float:
    """1.5% of the scene's widest finite horizontal extent (x or z)."""
    lo, hi = _footprint(_root(scene))
    return 0.015 * float(np.max(hi - lo))


def _footprint(root: Node):
    lo, hi = (np.asarray(b, dtype=float) for b in root.bounds())
    lo2 = np.array([lo[0], lo[2]])
    hi2 = np.array([hi[0], hi[2]])
    finite = np.isfinite(lo2) & np.isfinite(hi2)
    return np.where(finite, lo2, -1.0), np.where(finite, hi2, 1.0)


def drop(scene: Scene | Node, count: int, seed: int = 0, radius: float | None = None,
         density: float = 1.0, height: float | None = None) -> Balls:
    """`count` spheres at rest in layers above the scene's bounds (gravity along -y), no two
    overlapping, none inside the solid.  `height` is the gap from the top of the bounds to
    the lowest layer (default: one spacing)."""
    root = _root(scene)
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise UsageError(f"count: must be a whole number >= 1, got {count!r}")
    radius = default_radius(root) if radius is None else radius
    _check_number("radius", radius, 0.0, math.inf, low_open=True)
    _check_number("density", density, 0.0, math.inf, low_open=True)
    check_fits(state_bytes(count), f"{count:,} spheres")
    top = float(root.bounds()[1][1])
    if not math.isfinite(top):
        raise UsageError("drop: the scene has no top (its bounds are unbounded in +y), "
                         "so there is no 'above' to drop spheres from")
    rng = np.random.default_rng(seed)
    spacing = 2.2 * radius
    lo, hi = _footprint(root)
    across = np.maximum(((hi - lo) // spacing).astype(int), 1)
    per_layer = int(across[0] * across[1])
    layers = -(-count // per_layer)
    slot = rng.choice(per_layer * layers, size=count, replace=False)
    layer, cell = slot // per_layer, slot % per_layer
    ix, iz = cell // across[1], cell % across[1]
    # Centre the lattice on the footprint; jitter keeps spheres at least 0.2 r apart.
    start = (lo + hi) / 2 - (across - 1) * spacing / 2
    jitter = rng.uniform(-0.1 * radius, 0.1 * radius, (count, 2))
    gap = spacing if height is None else float(height)
    position = np.column_stack([start[0] + ix * spacing + jitter[:, 0],
                                top + gap + radius + layer * spacing,
                                start[1] + iz * spacing + jitter[:, 1]])
    return Balls.at_rest(position, radius, density)
