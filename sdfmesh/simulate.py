"""Spheres that fall, bounce, slide and collide in a scene's distance field: stepped, recorded.

    import sdfmesh
    from sdfmesh.simulate import SimulationSettings, drop, simulate
    scene = sdfmesh.load_scene("examples/menger.toml")
    balls = drop(scene, count=200, seed=1)
    track = simulate(scene, balls, seconds=4.0, settings=SimulationSettings(restitution=0.6))
    track.save("drop.npz")       # time (T,), position (T, N, 3), velocity (T, N, 3), radius, mass

The spheres' state and settings are in sdfmesh/balls.py, sphere against sphere in
sdfmesh/collide.py, and the pictures of a drop in sdfmesh/simulate_frames.py; this
module steps them against the scene on the device and records the motion.

How a step works (kernels/simulate.cl has the details):

1. Ball against ball (sdfmesh/collide.py, NumPy, optional): pairs are found on a
   uniform grid whose cell is the largest diameter, sorted by cell.  Each touching pair
   that approaches gets an impulse along the centre line, equal and opposite, and each
   overlapping pair is pushed apart, mass-weighted, so the centre of mass does not move.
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

from . import checks
from .balls import STANDARD_GRAVITY, Balls, SimulationSettings, energy, momentum
from .collide import collide_balls, resting_speed, touching_pairs
from .codegen import generate_far
from .compiled import CompiledScene
from .errors import UsageError
from .interface import ADVANCE_SPHERES, LANES, SCENE_CONTACTS
from .kernels import read_kernel
from .memory import MemoryBudgetExceeded, default_memory_budget, format_bytes
from .nodes import Node
from .progress import QUIET, Progress
from .runtime import Runtime, launch
from .scene import Scene, as_scene

# Re-exported: the simulation's API is used as one module (sdfmesh.simulate).
__all__ = ["Balls", "SimulationSettings", "STANDARD_GRAVITY", "Simulator", "Trajectory",
           "collide_balls", "drop", "energy", "frame_count", "frame_steps", "momentum",
           "simulate", "step", "touching_pairs", "check_trajectory_fits", "RecordingTooLong",
           "default_radius", "state_bytes", "trajectory_bytes"]


# --------------------------------------------------------------------------
# Ball against scene: the OpenCL kernels (kernels/simulate.cl, interface.py)
# --------------------------------------------------------------------------

# The device rows of the packed spheres, named as the kernels name their arguments.
POSITION, VELOCITY, CONTACT = ("px", "py", "pz"), ("vx", "vy", "vz"), ("nx", "ny", "nz")
ROWS = (*POSITION, *VELOCITY, "radius", "time_left", *CONTACT)


def state_bytes(count: int) -> int:
    """Memory for N spheres while stepping: packed rows, the float64 state, grid scratch."""
    return count * (len(ROWS) * 4 * 2 + 8 * 8 * 2 + 27 * 8 * 6)


def check_fits(need: int, what: str, budget: int | None = None):
    budget = default_memory_budget() if budget is None else budget
    if need > budget:
        raise MemoryBudgetExceeded(f"{what} needs about {format_bytes(need)}, more than the "
                                   f"memory budget of {format_bytes(budget)}")


class Simulator:
    """A scene compiled once for stepping spheres; reuse it for many steps."""

    def __init__(self, scene: Scene | Node, settings: SimulationSettings | None = None,
                 precision: str = "float", runtime: Runtime | None = None):
        self.root = as_scene(scene).root
        self.settings = settings or SimulationSettings()
        # A displaced scene's stand-in without its noise, for spheres far from its surface.
        self.far = generate_far(self.root)
        sources = [self.far.source] if self.far is not None else []
        self.compiled = CompiledScene(self.root, [*sources, read_kernel("simulate.cl")], precision,
                                      runtime)
        self.runtime = self.compiled.runtime
        self.dtype = self.compiled.real
        self.lipschitz = self.compiled.lipschitz
        far_params = self.far.params if self.far is not None else np.zeros(1)
        self.far_params = self.compiled.input(far_params.astype(self.dtype))
        self.cut_short = 0  # sphere-steps that ran out of sub-steps, since creation

    def far_stepping(self) -> dict:
        """F, inv_l_far and near for kernels/simulate.cl, as the tracer's
        (GeneratedFar.stepping).  Without scene_far the kernel's far clearance is -inf,
        and inv_l_far = 1 keeps it so."""
        if self.far is None:
            return {"F": self.far_params, "inv_l_far": 1.0, "near": 0.0}
        inv_l_far, near = self.far.stepping(self.lipschitz)
        return {"F": self.far_params, "inv_l_far": inv_l_far, "near": near}

    def step(self, balls: Balls, dt: float | None = None) -> Balls:
        """A new state one time step dt later (settings.dt by default)."""
        out = balls.copy()
        self.advance(out, 1, dt)
        return out

    def advance(self, balls: Balls, steps: int, dt: float | None = None):
        """Advance `balls` in place by `steps` steps."""
        dt = self.settings.dt if dt is None else dt
        checks.number(dt, "dt", low=0, low_open=True)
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


def spatial_order(position: np.ndarray) -> np.ndarray:
    """An order of the spheres along a Z-order (Morton) curve through their bounding box
    (10 bits an axis), so that the 16 spheres of a kernel packet are neighbours: they meet
    the surface, need normals and (with scene_far) skip the noise together.  Measured
    (bench_simulate.py, 10,000 spheres): the sponge 1.2x and the rock 1.45x faster than in
    the spheres' own (random) order."""
    lo, hi = position.min(axis=0), position.max(axis=0)
    cells = ((position - lo) / np.maximum(hi - lo, 1e-30) * 1023).astype(np.uint32)
    code = _spread_bits(cells[:, 0]) | (_spread_bits(cells[:, 1]) << 1) | (
        _spread_bits(cells[:, 2]) << 2)
    return np.argsort(code, kind="stable")


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """10-bit integers with two zero bits after each bit (bit i moves to bit 3 i)."""
    v = (v | (v << 16)) & 0x030000FF
    v = (v | (v << 8)) & 0x0300F00F
    v = (v | (v << 4)) & 0x030C30C3
    return (v | (v << 2)) & 0x09249249


class _Packed:
    """Spheres as device rows (ROWS) padded to a multiple of LANES: position, velocity,
    radius, time left and contact normal, in spatial_order (each sphere's result does not
    depend on the others in its packet, only the speed does).  Padding lanes copy the last
    sphere, so they finish with it."""

    def __init__(self, sim: Simulator, balls: Balls):
        self.sim = sim
        self.n = balls.count
        self.order = spatial_order(balls.position)  # Balls holds at least one sphere
        self.padded = -(-self.n // LANES) * LANES
        check_fits(state_bytes(self.n), f"stepping {self.n:,} spheres")
        self.rows = {name: np.zeros(self.padded, dtype=sim.dtype) for name in ROWS}
        self.buffers = {name: sim.compiled.buffer(row.nbytes) for name, row in self.rows.items()}
        self.cut_short = 0
        self.upload(balls, radius=True)

    def upload(self, balls: Balls, radius: bool = False):
        cl, q = self.sim.runtime.cl, self.sim.runtime.queue
        columns = dict(zip(POSITION + VELOCITY, [*balls.position.T, *balls.velocity.T]))
        if radius:
            columns["radius"] = balls.radius
        for name, values in columns.items():
            row = self.rows[name]
            row[:self.n] = values[self.order]
            row[self.n:] = row[self.n - 1]
            cl.enqueue_copy(q, self.buffers[name], row)

    def _fetch(self, names) -> np.ndarray:
        """The rows `names` from the device, (len(names), N), in the spheres' own order."""
        cl, q = self.sim.runtime.cl, self.sim.runtime.queue
        for name in names:
            cl.enqueue_copy(q, self.rows[name], self.buffers[name])
        out = np.empty((len(names), self.n), self.sim.dtype)
        out[:, self.order] = np.stack([self.rows[name][:self.n] for name in names])
        return out

    def download(self, balls: Balls):
        balls.position[:] = self._fetch(POSITION).T
        balls.velocity[:] = self._fetch(VELOCITY).T
        self.cut_short = int(np.count_nonzero(self._fetch(("time_left",))[0] > 0))

    def _rows(self, interface) -> dict:
        """The device rows among `interface`'s arguments, by name."""
        return {name: self.buffers[name] for name in interface.names if name in self.buffers}

    def walls(self) -> np.ndarray:
        """(N, 3) unit normals of the surfaces the spheres touch now, 0 where none."""
        s = self.sim.settings
        self._enqueue(self.sim.compiled.bind(SCENE_CONTACTS, **self._rows(SCENE_CONTACTS),
                                             F=self.sim.far_params, tolerance=s.tolerance,
                                             normal_eps=_normal_eps(s.tolerance)))
        return self._fetch(CONTACT).T.astype(np.float64)

    def advance(self, dt: float):
        s, sim = self.sim.settings, self.sim
        gx, gy, gz = s.gravity
        self._enqueue(sim.compiled.bind(
            ADVANCE_SPHERES, **self._rows(ADVANCE_SPHERES), **sim.far_stepping(),
            gx=gx, gy=gy, gz=gz, dt=dt,
            restitution=s.restitution, resting_speed=resting_speed(s.gravity, dt),
            friction=s.friction, tolerance=s.tolerance, inv_lipschitz=1 / sim.lipschitz,
            normal_eps=_normal_eps(s.tolerance), max_substeps=s.max_substeps))

    def _enqueue(self, kernel):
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


class RecordingTooLong(MemoryBudgetExceeded):
    """A recording whose frames do not fit the memory budget.  Its numbers are kept so
    that a caller (the command line) can word the refusal in its own terms (worded)."""

    def __init__(self, seconds, frames, count, need, budget, fit, longest, interval):
        self.seconds, self.frames, self.count, self.need = seconds, frames, count, need
        self.budget, self.fit, self.longest, self.interval = budget, fit, longest, interval
        super().__init__(self.worded("seconds", f"seconds <= {longest:g} at one frame every "
                                                f"{interval:.6g} s", "fewer spheres"))

    def worded(self, name: str, shorter: str, fewer: str) -> str:
        """The refusal with `name` for the recording's length, `shorter` for what would
        fit and `fewer` for the other way out."""
        what = "more frames than can be counted" if self.frames is None else f"{self.frames:,} frames"
        need = ("more memory than can be counted" if self.need is None
                else f"about {format_bytes(self.need)}")
        return (f"{name}: recording {what} of {self.count:,} spheres needs {need}, more than "
                f"the memory budget of {format_bytes(self.budget)}; {self.fit:,} frames fit: "
                + (f"{shorter}, or " if self.fit >= 2 else "") + fewer)


def check_trajectory_fits(seconds: float, dt: float, record_every: int, count: int,
                          budget: int | None = None) -> int:
    """The number of frames a recording will have; refused (RecordingTooLong), before
    anything is allocated, when they do not fit the memory budget, saying what would fit."""
    budget = default_memory_budget() if budget is None else budget
    frames = frame_count(seconds, dt, record_every)
    per_frame, fixed = trajectory_bytes(1, count), state_bytes(count)
    if frames is not None and frames * per_frame + fixed <= budget:
        return frames
    fit = max(0, (budget - fixed) // per_frame)
    longest = _six_digits_down(max(0, fit - 1) * record_every * dt)  # rounded up, it would not fit
    need = None if frames is None else frames * per_frame + fixed
    raise RecordingTooLong(seconds, frames, count, need, budget, fit, longest, record_every * dt)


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
    checks.number(seconds, "seconds", low=0, low_open=True)
    record_every = checks.count(record_every, "record_every")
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
    lo, hi = _footprint(as_scene(scene).root)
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
    root = as_scene(scene).root
    count = checks.count(count, "count")
    radius = default_radius(root) if radius is None else radius
    checks.number(radius, "radius", low=0, low_open=True)
    checks.number(density, "density", low=0, low_open=True)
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
