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
  impulses either sphere takes this step); by Cauchy-Schwarz the sum then removes at
  least the scaled sum of what each pair alone would remove, which is >= 0.
* Projecting a sphere out of the solid pays the potential energy it gains out of
  its kinetic energy.
So against the scene, and between spheres without gravity, the energy never grows
beyond float32 rounding (tests/test_simulate.py checks both).  In a pile resting on the
scene it can: the resting solve works on the velocities the step ends with, and pushing
an overlap apart while the lower sphere is held by the floor lifts the upper one without
paying for it.  Measured with 600 spheres piled on a sponge: 44 of 1200 steps grew, by at
most 3e-5 of the total energy, while the energy fell by two thirds over the run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .codegen import generate
from .errors import UsageError
from .kernels import read_kernel
from .meshing import default_memory_budget, format_bytes
from .nodes import Node
from .progress import QUIET, Progress
from .runtime import Runtime, default_runtime, launch
from .scene import Scene

LANES = 16
STANDARD_GRAVITY = (0.0, -9.81, 0.0)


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

# Half of the 27 neighbouring cells: each pair of cells is visited from one side only.
_HALF_NEIGHBOURS = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
                             if (a, b, c) > (0, 0, 0)], dtype=np.int64)
# Cells are keyed by x + y K + z K^2: unique while |cell| < K / 2.  Further out the int64
# arithmetic wraps and two cells may share a key; that only adds candidate pairs, which the
# distance test drops, and duplicates, which are then removed.
_KEY_BASE = np.int64(1 << 21)
_CELL_LIMIT = float(1 << 40)


def _cell_key(cells: np.ndarray) -> np.ndarray:
    with np.errstate(over="ignore"):
        return cells[:, 0] + _KEY_BASE * (cells[:, 1] + _KEY_BASE * cells[:, 2])


def touching_pairs(position: np.ndarray, radius: np.ndarray, reach: float = 0.0):
    """Pairs (i, j), i < j, whose surfaces are closer than `reach`; found on a uniform grid
    whose cell is the largest diameter plus `reach`, with the spheres sorted by cell."""
    n = len(position)
    size = 2 * float(radius.max()) + reach
    cells = np.floor(np.clip(position / size, -_CELL_LIMIT, _CELL_LIMIT)).astype(np.int64)
    keys = _cell_key(cells)
    order = np.argsort(keys, kind="stable")
    cells, sorted_keys = cells[order], keys[order]   # work in cell order: lookups stay local
    same_a, same_b = _same_cell_pairs(sorted_keys)
    found_i, found_j = [same_a], [same_b]
    for offset in _HALF_NEIGHBOURS:
        a, b = _pairs_towards(cells + offset, sorted_keys)
        found_i.append(a)
        found_j.append(b)
    i, j = np.concatenate(found_i), np.concatenate(found_j)
    i, j = order[i], order[j]
    i, j = np.minimum(i, j), np.maximum(i, j)
    if np.abs(cells).max(initial=0) >= _KEY_BASE // 2:
        pair = np.unique(i * n + j)
        i, j = pair // n, pair % n
    gap = np.linalg.norm(position[j] - position[i], axis=1) - radius[i] - radius[j]
    close = (gap < reach) & (i != j)
    return i[close], j[close]


def _same_cell_pairs(sorted_keys: np.ndarray):
    """(a, b), a < b, indices into the sorted order, of spheres that share a cell key."""
    starts = np.flatnonzero(np.r_[True, sorted_keys[1:] != sorted_keys[:-1]])
    counts = np.diff(np.r_[starts, len(sorted_keys)])
    a_list, b_list = [], []
    for gap in range(1, int(counts.max(initial=1))):
        # Every sphere paired with the one `gap` places later in the same cell.
        a = np.arange(len(sorted_keys) - gap)
        same = sorted_keys[a] == sorted_keys[a + gap]
        a_list.append(a[same])
        b_list.append(a[same] + gap)
    if not a_list:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(a_list), np.concatenate(b_list)


def _pairs_towards(neighbour_cells: np.ndarray, sorted_keys: np.ndarray):
    """(a, b): sphere a (sorted index) with every sphere b in the cell neighbour_cells[a]."""
    wanted = _cell_key(neighbour_cells)
    start = np.searchsorted(sorted_keys, wanted, "left")
    count = np.searchsorted(sorted_keys, wanted, "right") - start
    total = int(count.sum())
    if total == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    a = np.repeat(np.arange(len(sorted_keys)), count)
    first = np.repeat(np.cumsum(count) - count, count)
    return a, np.repeat(start, count) + np.arange(total) - first


def resting_speed(gravity, dt: float) -> float:
    """Impacts slower than this (what gravity adds in two steps) do not bounce: resting
    spheres pressed together or onto the floor would otherwise jitter for ever."""
    return 2 * float(np.linalg.norm(gravity)) * dt


def collide_balls(balls: Balls, restitution: float, reach: float = 0.0,
                  gravity=(0.0, 0.0, 0.0), dt: float = 0.0, walls: np.ndarray | None = None,
                  iterations: int = 8) -> int:
    """Impulses and separation between touching spheres, in place; returns the pair count.

    1. Pairs closing faster than resting_speed bounce (one pass, with restitution).
    2. The contacts are then solved `iterations` times (Jacobi) on the velocities the step
       will end with (v + g dt), against each other and against `walls` (N, 3): the unit
       normal of the scene surface each sphere touches, or 0.  A stack needs this: its
       spheres must end the step still, not sink into one another or into the floor.
    3. Overlaps are pushed apart, mass-weighted, but never into a wall.
    """
    i, j = touching_pairs(balls.position, balls.radius, reach)
    if len(i) == 0:
        return 0
    walls = np.zeros_like(balls.position) if walls is None else walls
    n = len(balls.position)
    _pair_impulses(balls.velocity, balls, i, j, restitution, resting_speed(gravity, dt))
    gravity_dt = np.asarray(gravity, dtype=np.float64) * dt
    ending = balls.velocity + gravity_dt
    for _ in range(iterations):
        resolved = _pair_impulses(ending, balls, i, j, 0.0, 0.0)
        _stop_at_walls(ending, walls)
        if not resolved:
            break
    balls.velocity[:] = ending - gravity_dt
    for _ in range(iterations):
        if not _separate(balls, i, j, walls, n):
            break
    return len(i)


def _pair_impulses(v, balls: Balls, i, j, restitution: float, faster_than: float) -> bool:
    """One Jacobi pass of impulses on velocities v for pairs closing faster than
    `faster_than`; False when no pair was closing."""
    m = balls.mass
    normal, _ = _unit_centre_lines(balls.position[j] - balls.position[i])
    inv_i, inv_j = 1 / m[i], 1 / m[j]
    closing = np.sum((v[j] - v[i]) * normal, axis=1)
    acting = closing < -faster_than
    if not acting.any():
        return False
    impulse = np.where(acting, -(1 + restitution) * closing / (inv_i + inv_j), 0.0)
    impulse *= _shared_scale(i, j, acting, len(m))
    _scatter_add(v, i, -(impulse * inv_i)[:, None] * normal)
    _scatter_add(v, j, (impulse * inv_j)[:, None] * normal)
    return True


def _stop_at_walls(v, walls):
    """Remove velocity into the wall each sphere touches (the floor holds it up)."""
    into = np.minimum(np.sum(v * walls, axis=1), 0.0)
    v -= into[:, None] * walls


def _separate(balls: Balls, i, j, walls, n) -> bool:
    """One pass pushing overlapping pairs apart; a sphere pressed against a wall stays and
    the other one moves.  False when nothing overlaps."""
    p, r, m = balls.position, balls.radius, balls.mass
    normal, dist = _unit_centre_lines(p[j] - p[i])
    overlap = np.maximum(r[i] + r[j] - dist, 0.0)
    overlapping = overlap > 1e-9 * r[i]
    if not overlapping.any():
        return False
    overlap *= _shared_scale(i, j, overlapping, n)
    inv_i, inv_j = 1 / m[i], 1 / m[j]
    held_i = np.sum(walls[i] * normal, axis=1) > 0  # moving i by -normal would go into its wall
    held_j = np.sum(walls[j] * normal, axis=1) < 0
    inv_i = np.where(held_i & ~held_j, 0.0, inv_i)
    inv_j = np.where(held_j & ~held_i, 0.0, inv_j)
    share_i = inv_i / (inv_i + inv_j)  # the lighter sphere moves further
    _scatter_add(p, i, -(overlap * share_i)[:, None] * normal)
    _scatter_add(p, j, (overlap * (1 - share_i))[:, None] * normal)
    return True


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
    return count * (11 * 4 * 2 + 8 * 8 * 2 + 27 * 8 * 6)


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
        # Fetched once: pyopencl builds a new kernel object per attribute access.
        self._kernel = cl.Kernel(program, "advance_spheres")
        self._contacts_kernel = cl.Kernel(program, "scene_contacts")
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
        s = self.settings
        for _ in range(steps):
            if s.ball_collisions:
                packed.download(balls)
                collide_balls(balls, s.restitution, s.tolerance, s.gravity, dt, packed.walls())
                packed.upload(balls)
            packed.advance(dt)
        packed.download(balls)
        self.cut_short += packed.cut_short


class _Packed:
    """Spheres as device rows padded to a multiple of LANES: x, y, z, vx, vy, vz, radius,
    time left, contact normal x, y, z.  Padding lanes copy the last sphere, so they
    finish with it."""

    ROWS = 11

    def __init__(self, sim: Simulator, balls: Balls):
        self.sim = sim
        self.n = balls.count
        self.padded = -(-self.n // LANES) * LANES
        check_fits(state_bytes(self.n), f"stepping {self.n:,} spheres")
        cl, ctx = sim.runtime.cl, sim.runtime.context
        self.rows = np.zeros((self.ROWS, self.padded), dtype=sim.dtype)
        self.buffers = [cl.Buffer(ctx, cl.mem_flags.READ_WRITE, self.rows[0].nbytes)
                        for _ in range(self.ROWS)]
        self.cut_short = 0
        self.upload(balls, radius=True)

    def upload(self, balls: Balls, radius: bool = False):
        cl, q = self.sim.runtime.cl, self.sim.runtime.queue
        columns = [*balls.position.T, *balls.velocity.T] + ([balls.radius] if radius else [])
        for row, values in enumerate(columns):
            self.rows[row, :self.n] = values
            self.rows[row, self.n:] = values[-1]
            cl.enqueue_copy(q, self.buffers[row], self.rows[row])

    def _fetch(self, rows):
        cl, q = self.sim.runtime.cl, self.sim.runtime.queue
        for row in rows:
            cl.enqueue_copy(q, self.rows[row], self.buffers[row])

    def download(self, balls: Balls):
        self._fetch((0, 1, 2, 3, 4, 5, 7))
        balls.position[:] = self.rows[0:3, :self.n].T
        balls.velocity[:] = self.rows[3:6, :self.n].T
        self.cut_short = int(np.count_nonzero(self.rows[7, :self.n] > 0))

    def walls(self) -> np.ndarray:
        """(N, 3) unit normals of the surfaces the spheres touch now, 0 where none."""
        s, f, sim = self.sim.settings, self.sim.dtype, self.sim
        sim._contacts_kernel.set_args(*self.buffers[0:3], self.buffers[6], sim._params,
                                      f(s.tolerance), f(_normal_eps(s.tolerance)), *self.buffers[8:11])
        self._enqueue(sim._contacts_kernel)
        self._fetch((8, 9, 10))
        return self.rows[8:11, :self.n].T.astype(np.float64)

    def advance(self, dt: float):
        s, f, sim = self.sim.settings, self.sim.dtype, self.sim
        gx, gy, gz = s.gravity
        sim._kernel.set_args(*self.buffers[:7], sim._params, f(gx), f(gy), f(gz), f(dt),
                             f(s.restitution), f(resting_speed(s.gravity, dt)), f(s.friction),
                             f(s.tolerance), f(1 / sim.lipschitz), f(_normal_eps(s.tolerance)),
                             np.int32(s.max_substeps), self.buffers[7])
        self._enqueue(sim._kernel)

    def _enqueue(self, kernel):
        cl = self.sim.runtime.cl
        launch(self.sim.runtime.queue, kernel, (self.padded // LANES,))  # see runtime.local_size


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
    """The recording: position and velocity (T, N, 3) float32, step numbers and times (T,)."""
    return frames * (count * 6 * 4 + 16)


def _steps(seconds: float, dt: float) -> int | None:
    """Steps in `seconds`; None where the count overflows a float (1e300 s in steps of 1e-10)."""
    ratio = seconds / dt
    return max(1, round(ratio)) if math.isfinite(ratio) else None


def frame_count(seconds: float, dt: float, record_every: int) -> int | None:
    """len(frame_steps(...)), counted without making the list."""
    steps = _steps(seconds, dt)
    if steps is None:
        return None
    return steps // record_every + 1 + (1 if steps % record_every else 0)


def frame_steps(seconds: float, dt: float, record_every: int) -> np.ndarray:
    """The step numbers recorded: 0, record_every, ... and always the last step."""
    steps = _steps(seconds, dt)
    marks = np.arange(0, steps + 1, record_every, dtype=np.int64)
    return marks if marks[-1] == steps else np.append(marks, steps)


def check_trajectory_fits(seconds: float, dt: float, record_every: int, count: int,
                          budget: int | None = None, flags: bool = False) -> int:
    """The number of frames a recording will have; refused, before anything is allocated,
    when they do not fit the memory budget, saying what would fit.  flags: word the
    message with the command line's flags (--seconds, --fps, --balls)."""
    budget = default_memory_budget() if budget is None else budget
    frames = frame_count(seconds, dt, record_every)
    per_frame, fixed = trajectory_bytes(1, count), state_bytes(count)
    if frames is not None and frames * per_frame + fixed <= budget:
        return frames
    fit = max(0, (budget - fixed) // per_frame)
    longest = _six_digits_down(max(0, fit - 1) * record_every * dt)  # rounded up, it would not fit
    if flags:
        name, fewer = f"--seconds {seconds:g}", "fewer --balls"
        shorter = f"--seconds {longest:g} or less at this --fps and --dt, or "
    else:
        name, fewer = "seconds", "fewer spheres"
        shorter = f"seconds <= {longest:g} at one frame every {record_every * dt:.6g} s, or "
    what = "more frames than can be counted" if frames is None else f"{frames:,} frames"
    need = ("more memory than can be counted" if frames is None
            else f"about {format_bytes(frames * per_frame + fixed)}")
    raise UsageError(f"{name}: recording {what} of {count:,} spheres needs {need}, more "
                     f"than the memory budget of {format_bytes(budget)}; {fit:,} frames fit: "
                     + (shorter if fit >= 2 else "") + fewer)


def _six_digits_down(x: float) -> float:
    if x <= 0:
        return 0.0
    step = 10.0 ** (math.floor(math.log10(x)) - 5)
    return math.floor(x / step) * step


def simulate(scene: Scene | Node, balls: Balls, seconds: float,
             settings: SimulationSettings | None = None, record_every: int = 1,
             progress: Progress = QUIET, simulator: Simulator | None = None) -> Trajectory:
    """Advance `balls` (not changed) for `seconds`; record every `record_every` steps."""
    settings = settings or (simulator.settings if simulator else SimulationSettings())
    _check_number("seconds", seconds, 0.0, math.inf, low_open=True)
    if isinstance(record_every, bool) or not isinstance(record_every, int) or record_every < 1:
        raise UsageError(f"record_every: must be a whole number >= 1, got {record_every!r}")
    check_trajectory_fits(seconds, settings.dt, record_every, balls.count)  # before the list
    marks = frame_steps(seconds, settings.dt, record_every)
    sim = simulator or Simulator(scene, settings)
    state = balls.copy()
    position = np.empty((len(marks), state.count, 3), np.float32)
    velocity = np.empty_like(position)
    position[0], velocity[0] = state.position, state.velocity
    progress.stage("simulate")
    for k in range(1, len(marks)):
        sim.advance(state, int(marks[k] - marks[k - 1]), settings.dt)
        position[k], velocity[k] = state.position, state.velocity
        progress.update(marks[k], marks[-1])
    progress.done()
    return Trajectory(marks.astype(np.float64) * settings.dt, position, velocity,
                      state.radius.copy(), state.mass.copy(), _settings_record(settings))


def _settings_record(s: SimulationSettings) -> dict:
    return dict(gravity=np.array(s.gravity), restitution=s.restitution, friction=s.friction,
                dt=s.dt, tolerance=s.tolerance, ball_collisions=s.ball_collisions)


# --------------------------------------------------------------------------
# Starting positions
# --------------------------------------------------------------------------

def default_radius(scene: Scene | Node) -> float:
    """2.5% of the scene's widest finite horizontal extent (x or z): for the Menger sponge of
    edge 2, spheres that roll over its smallest holes at level 3 and fall into the larger ones."""
    lo, hi = _footprint(_root(scene))
    return 0.025 * float(np.max(hi - lo))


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


# --------------------------------------------------------------------------
# Pictures of the drop
# --------------------------------------------------------------------------

def with_balls(root: Node, position: np.ndarray, radius: np.ndarray) -> Node:
    """The scene with a sphere at each position: the shape each frame is traced with.  Only
    the structure is in the OpenCL source, so every frame reuses one compiled program."""
    from .nodes import Sphere, Translate, Union

    balls = [Translate(Sphere(radius=float(r)), offset=tuple(float(c) for c in p))
             for p, r in zip(position, radius)]
    # Into the scene's own union where it has one, so the scene keeps its depth.
    scene = list(root.children) if type(root) is Union else [root]
    combined = Union(*scene, *balls)
    combined.origin = root.origin  # a failed build still names the scene file
    return combined


def render_frames(scene: Scene | Node, track: Trajectory, width: int = 480, height: int = 360,
                  progress: Progress = QUIET) -> list[np.ndarray]:
    """One sphere-traced RGB image (H, W, 3) uint8 per recorded frame, with shadows; the camera
    is the scene's [render] camera, else one framing the scene and the spheres at the start."""
    from .render import Renderer, check_image_memory, make_camera, settings_from_table, view_from_table

    scene = scene if isinstance(scene, Scene) else Scene(root=_root(scene))
    frames = len(track.time)
    check_image_memory(width, height, frames, per_frame_pixel=3)
    view = {"width": width, "height": height, **view_from_table(scene.render)}
    view["width"], view["height"] = width, height
    camera = make_camera(with_balls(scene.root, track.position[0], track.radius), view)
    settings = settings_from_table(scene.render)
    images = []
    progress.stage("render")
    for k in range(frames):
        root = with_balls(scene.root, track.position[k], track.radius)
        images.append(Renderer(root).render(camera, settings).rgb)
        progress.update(k + 1, frames)
    progress.done()
    return images
