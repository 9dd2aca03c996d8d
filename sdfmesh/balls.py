"""Spheres to simulate: their state (Balls), how they move (settings), energy and momentum."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import checks
from .errors import UsageError

STANDARD_GRAVITY = (0.0, -9.81, 0.0)


@dataclass
class Balls:
    """N spheres: position (N, 3), velocity (N, 3), radius (N,) and mass (N,), float64."""

    position: np.ndarray
    velocity: np.ndarray
    radius: np.ndarray
    mass: np.ndarray

    def __post_init__(self):
        self.position = checks.array(self.position, "position", (-1, 3))
        n = len(self.position)
        self.velocity = checks.array(self.velocity, "velocity", (n, 3))
        self.radius = checks.array(self.radius, "radius", (n,))
        self.mass = checks.array(self.mass, "mass", (n,))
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
        position = checks.array(position, "position", (-1, 3))
        radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(position),)).copy()
        return cls(position, np.zeros_like(position), radius, density * 4 / 3 * np.pi * radius ** 3)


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
        object.__setattr__(self, "gravity", checks.vec3(self.gravity, "gravity"))
        checks.number(self.restitution, "restitution", low=0, high=1)
        checks.number(self.friction, "friction", low=0)
        checks.number(self.dt, "dt", low=0, low_open=True)
        checks.number(self.tolerance, "tolerance", low=0, low_open=True)
        checks.boolean(self.ball_collisions, "ball_collisions")
        checks.count(self.max_substeps, "max_substeps")


def energy(balls: Balls, gravity=STANDARD_GRAVITY) -> float:
    """Kinetic plus potential energy, sum of m (|v|^2 / 2 - g . p)."""
    g = np.asarray(gravity, dtype=np.float64)
    kinetic = 0.5 * np.sum(balls.mass * np.sum(balls.velocity ** 2, axis=1))
    potential = -np.sum(balls.mass * (balls.position @ g))
    return float(kinetic + potential)


def momentum(balls: Balls) -> np.ndarray:
    return np.sum(balls.mass[:, None] * balls.velocity, axis=0)
