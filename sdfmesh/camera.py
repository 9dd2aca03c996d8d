"""The pinhole camera shared by the sphere tracer and the mesh rasterizer.

Conventions (both renderers must follow them to agree to the pixel):

* The camera sits at `position` and looks at `target`; `up` picks the roll (it
  need not be perpendicular to the view direction, only not parallel to it).
* `fov` is the *vertical* field of view in degrees, across the full image height.
* Image row 0 is the top of the picture, column 0 its left edge; world `up`
  points to the top of the image.
* Pixel (row i, col j) covers the square [j, j+1) x [i, i+1) in pixel
  coordinates (x to the right, y down).  Its ray leaves `position` and passes
  through the pixel's centre (j + 0.5, i + 0.5).  In normalised device
  coordinates that is

      ndc_x = 2 (j + 0.5) / width - 1        (-1 left edge, +1 right edge)
      ndc_y = 1 - 2 (i + 0.5) / height       (+1 top edge, -1 bottom edge)
      direction = normalise(forward + ndc_x * tan(fov/2) * aspect * right
                                    + ndc_y * tan(fov/2) * up_ortho)

  with aspect = width / height, `right` = forward x up and `up_ortho` the part
  of `up` perpendicular to `forward`.
* `project` is the exact inverse: a point on pixel (i, j)'s centre ray projects
  to (x, y) = (j + 0.5, i + 0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .checks import is_number
from .checks import show as _show  # one way to quote a user's value in every message
from .errors import SceneError

DEFAULT_WIDTH = 800
DEFAULT_HEIGHT = 600
DEFAULT_FOV = 45.0
# Seen from the front-right and above, like a product shot.
DEFAULT_VIEW_DIRECTION = (0.55, 0.45, 0.7)
# An unbounded side of the scene (a half-space) is framed as if it ended this far out.
UNBOUNDED_HALF_SIZE = 2.0


@dataclass(frozen=True)
class Camera:
    position: tuple[float, float, float]
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov: float = DEFAULT_FOV
    width: int = DEFAULT_WIDTH
    height: int = DEFAULT_HEIGHT

    def __post_init__(self):
        for name in ("position", "target", "up"):
            object.__setattr__(self, name, check_vec3(getattr(self, name), f"camera.{name}"))
        fov = check_number(self.fov, "camera.fov")
        if not 0 < fov < 180:
            raise SceneError("camera.fov", f"must be between 0 and 180 degrees, got {_num(fov)}")
        object.__setattr__(self, "fov", fov)
        for name in ("width", "height"):
            object.__setattr__(self, name, check_count(getattr(self, name), f"camera.{name}"))
        forward = np.subtract(self.target, self.position)
        if np.linalg.norm(forward) == 0:
            raise SceneError("camera.target", f"must differ from the camera position, both are "
                             f"{list(self.position)}")
        if np.linalg.norm(np.cross(forward, self.up)) <= 1e-9 * np.linalg.norm(forward) * \
                np.linalg.norm(self.up):
            raise SceneError("camera.up", f"must not be parallel to the view direction, got "
                             f"{list(self.up)}")

    # -- the model ---------------------------------------------------------------
    @property
    def aspect(self) -> float:
        return self.width / self.height

    @property
    def tan_half_fov(self) -> float:
        return math.tan(math.radians(self.fov) / 2)

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Orthonormal (right, up, forward), right-handed: right = forward x up."""
        forward = np.subtract(self.target, self.position).astype(float)
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, self.up)
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        return right, up, forward

    def image_plane(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(forward, right_step, up_step): direction = forward + ndc_x*right_step + ndc_y*up_step."""
        right, up, forward = self.basis()
        t = self.tan_half_fov
        return forward, right * (t * self.aspect), up * t

    def pixel_ndc(self, supersample: int = 1):
        """NDC (x, y) of every pixel's sample points, shape (H, W, n*n) each.

        With supersample n the samples are the centres of an n x n grid of
        sub-pixels; n = 1 gives the pixel centre.
        """
        n = supersample
        sub = (np.arange(n) + 0.5) / n
        j = np.arange(self.width)[:, None] + sub[None, :]   # (W, n) pixel x
        i = np.arange(self.height)[:, None] + sub[None, :]  # (H, n) pixel y
        x = 2 * j / self.width - 1
        y = 1 - 2 * i / self.height
        ndc_x = np.broadcast_to(x[None, :, None, :], (self.height, self.width, n, n))
        ndc_y = np.broadcast_to(y[:, None, :, None], (self.height, self.width, n, n))
        return (ndc_x.reshape(self.height, self.width, n * n),
                ndc_y.reshape(self.height, self.width, n * n))

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Float64 origins and unit directions of the pixel-centre rays, each (H, W, 3)."""
        forward, right_step, up_step = self.image_plane()
        x, y = self.pixel_ndc(1)
        d = forward + x[..., 0, None] * right_step + y[..., 0, None] * up_step
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        o = np.broadcast_to(np.asarray(self.position, dtype=float), d.shape)
        return o, d

    def project(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) as (x right, y down) and view depth (N,) of points (N, 3).

        View depth is the distance along the view direction (not along the ray);
        points behind the camera have depth <= 0 and their (x, y) mean nothing.
        """
        right, up, forward = self.basis()
        rel = np.asarray(points, dtype=float).reshape(-1, 3) - np.asarray(self.position)
        depth = rel @ forward
        with np.errstate(divide="ignore", invalid="ignore"):
            ndc_x = (rel @ right) / (depth * self.tan_half_fov * self.aspect)
            ndc_y = (rel @ up) / (depth * self.tan_half_fov)
        x = (ndc_x + 1) * self.width / 2
        y = (1 - ndc_y) * self.height / 2
        return np.stack([x, y], axis=1), depth

    # -- changes -----------------------------------------------------------------
    def orbit(self, degrees: float) -> Camera:
        """The camera turned about the axis through `target` along `up` (a turntable)."""
        from .nodes import rotation_matrix

        rel = np.subtract(self.position, self.target)
        turned = rotation_matrix(self.up, degrees) @ rel
        return replace(self, position=tuple(float(v) for v in np.add(self.target, turned)))


def finite_bounds(lo, hi, half: float = UNBOUNDED_HALF_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """The box with infinite sides replaced: a half-space ends `2*half` past its finite side,
    an axis unbounded both ways spans [-half, half]."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    fin_lo, fin_hi = np.isfinite(lo), np.isfinite(hi)
    new_lo = np.where(fin_lo, lo, np.where(fin_hi, hi - 2 * half, -half))
    new_hi = np.where(fin_hi, hi, np.where(fin_lo, lo + 2 * half, half))
    return new_lo, new_hi


def frame_bounds(lo, hi, width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT,
                 fov: float = DEFAULT_FOV, direction=DEFAULT_VIEW_DIRECTION,
                 up=(0.0, 1.0, 0.0), target=None, position=None, margin: float = 0.92) -> Camera:
    """A camera that sees the whole box (lo, hi): every corner projects inside the
    central `margin` of the image, and the nearest distance that does so is taken.

    `direction` points from the target (default: the box centre) toward the
    camera.  An explicit `position` is kept as it is (only aimed at the target).
    Infinite sides are first made finite by `finite_bounds`.
    """
    lo, hi = finite_bounds(lo, hi)
    return frame_points(box_corners(lo, hi), 0.0, width, height, fov, direction, up, target,
                        position, margin)


def frame_points(points, grow: float = 0.0, width: int = DEFAULT_WIDTH,
                 height: int = DEFAULT_HEIGHT, fov: float = DEFAULT_FOV,
                 direction=DEFAULT_VIEW_DIRECTION, up=(0.0, 1.0, 0.0), target=None,
                 position=None, margin: float = 0.92) -> Camera:
    """A camera that sees every ball of radius `grow` around `points` (N, 3) inside the
    central `margin` of the image, from the nearest distance that does so.

    The target defaults to the centre of the box around the balls; `direction`
    and an explicit `position` are as in `frame_bounds`.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    if target is None:
        target = (points.min(axis=0) + points.max(axis=0)) / 2
    target = np.asarray(target, dtype=float)
    if position is None:
        position = target + _framing_distance(points - target, grow, direction, up, fov,
                                              width / height, margin) * _unit(direction)
    return Camera(position=tuple(map(float, position)), target=tuple(map(float, target)),
                  up=tuple(map(float, up)), fov=fov, width=width, height=height)


def box_corners(lo, hi) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                     for z in (lo[2], hi[2])], dtype=float)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _framing_distance(rel, grow, direction, up, fov, aspect, margin) -> float:
    """The least distance D along `direction` from which all balls fit the field of view.

    A ball of radius g at c (relative to the target) has view depth D - c.w and
    lateral offsets c.right, c.up.  It is inside a side plane of the frustum, of
    half-angle a, when D - c.w >= |c.right| / tan a + g / sin a; likewise for up.
    """
    w = _unit(direction)
    probe = Camera(position=tuple(w), target=(0.0, 0.0, 0.0), up=tuple(up), fov=fov)
    right, up_ortho, _ = probe.basis()
    tan_y = math.tan(math.radians(fov) / 2) * margin
    tan_x = tan_y * aspect

    def need(lateral, tan):
        return np.abs(lateral) / tan + grow * math.sqrt(1 + tan * tan) / tan

    along = rel @ w
    distance = along + np.maximum(need(rel @ right, tan_x), need(rel @ up_ortho, tan_y))
    # Never inside what is framed, whatever the field of view.
    return float(max(distance.max(), 1.05 * (along + grow).max(), 1e-6))


def bounded_part(node):
    """The scene without its unbounded pieces, for framing: a union drops its unbounded
    children (a floor plane under a sponge), an intersection or a transform keeps what is
    bounded below it.  None where nothing bounded is left (a lone plane).

    Only leaves are asked for their bounds, so this is linear in the size of the tree.
    """
    from .nodes import Difference, SmoothDifference

    if not node.children:
        lo, hi = node.bounds()
        return node if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) else None
    parts = [bounded_part(c) for c in node.children]
    if all(p is c for p, c in zip(parts, node.children)):
        return node  # every child is bounded, so the node is
    if isinstance(node, (Difference, SmoothDifference)):
        # Only the first child bounds a difference; what is cut away may be anything.
        if parts[0] is None:
            return None
        parts = [parts[0], *node.children[1:]]
    elif node.max_children is None:
        # Unions and intersections: a union's bounded children, or the intersection of
        # the bounded parts (which lies inside the whole).
        parts = [p for p in parts if p is not None]
        if not parts:
            return None
        if len(parts) < node.min_children:
            return parts[0]
    elif any(p is None for p in parts):
        return None  # a transform of something unbounded
    return type(node)(*parts, path=node.path, **node.values)


def framing_box(root) -> tuple[np.ndarray, np.ndarray, bool]:
    """The box of the scene's bounded parts, and whether there are any; without any,
    the scene's bounds made finite by `finite_bounds`."""
    part = bounded_part(root)
    lo, hi = (part or root).bounds()
    return (*finite_bounds(lo, hi), part is not None)


# -- validation shared with the render settings ---------------------------------------
def _num(v) -> str:
    return str(int(v)) if isinstance(v, float) and v.is_integer() else str(v)


def check_number(value, name: str, error=SceneError) -> float:
    if not is_number(value) or not math.isfinite(float(value)):
        raise error(name, f"must be a finite number, got {_show(value)}")
    return float(value)


def check_count(value, name: str, low: int = 1, high: int | None = None, error=SceneError) -> int:
    whole = is_number(value) and float(value).is_integer() if is_number(value) else False
    if not whole:
        raise error(name, f"must be a whole number, got {_show(value)}")
    value = int(value)
    if value < low:
        raise error(name, f"must be >= {low}, got {value}")
    if high is not None and value > high:
        raise error(name, f"must be <= {high}, got {value}")
    return value


def check_vec3(value, name: str, error=SceneError) -> tuple[float, float, float]:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if (not isinstance(value, (list, tuple)) or len(value) != 3
            or not all(is_number(v) and math.isfinite(float(v)) for v in value)):
        raise error(name, f"must be a list of 3 numbers, got {_show(value)}")
    return tuple(float(v) for v in value)
