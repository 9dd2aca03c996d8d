"""The scene tree: one class per node type, each declaring in one place

* its parameters (validated the same way from a scene file or the Python DSL),
* a float64 NumPy reference of its distance function (the truth kernels are tested against),
* a Lipschitz bound L, and whether it is an exact distance or only a bound,
* its bounding box,
* its OpenCL emission: one line per node, calling functions from kernels/nodes/*.cl.

Numbers go into the params buffer, never into the source, so a changed radius or
fractal level does not rebuild the program.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from . import reference_noise
from .checks import fmt as _fmt, show as _show  # scene.py takes _show from here too
from .errors import SceneError

REQUIRED = object()
INF = math.inf

# The limits of a scene.  Everything that walks the tree (validation, bounds,
# Lipschitz, codegen, the float64 reference, reports) recurses once per level,
# and each level costs up to four Python frames (copy.deepcopy of the tree in
# the live view is the deepest); 100 levels stay well inside Python's default
# recursion limit of 1,000 wherever the call starts (the deepest walk, repr,
# takes about 525 frames at 100 levels).  Wide trees are fine: children of one
# structure are evaluated in a loop (codegen.py); 100,000 nodes (50,000
# translated spheres) are about 14 MB of TOML, and 49,999 spheres meshed in 27 s
# at resolution 128 on 2 cores.
MAX_DEPTH = 100
MAX_NODES = 100_000


@dataclass(frozen=True)
class Param:
    """One parameter of a node: its kind, default and allowed range."""

    name: str
    kind: str  # "float", "int" or "vec3"
    default: Any = REQUIRED
    low: float | None = None  # inclusive lower limit
    low_open: bool = False  # True: the lower limit itself is not allowed
    high: float | None = None  # inclusive upper limit
    doc: str = ""

    def coerce(self, value: Any, path: str) -> Any:
        where = f"{path}.{self.name}"
        if self.kind == "vec3":
            if (not isinstance(value, (list, tuple)) or len(value) != 3
                    or not all(_is_number(v) for v in value)):
                raise SceneError(where, f"must be a list of 3 numbers, got {_show(value)}")
            vec = tuple(float(v) for v in value)
            if not all(math.isfinite(v) for v in vec):
                raise SceneError(where, f"must be finite, got {_show(value)}")
            return vec
        if self.kind == "int":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or (
                    isinstance(value, float) and not value.is_integer()):
                raise SceneError(where, f"must be a whole number, got {_show(value)}")
            number = int(value)
        else:
            if not _is_number(value):
                raise SceneError(where, f"must be a number, got {_show(value)}")
            number = float(value)
            if not math.isfinite(number):
                raise SceneError(where, f"must be finite, got {_show(value)}")
        self._check_range(number, where, value)
        return number

    def _check_range(self, number, where, raw):
        if self.low is not None:
            if self.low_open and number <= self.low:
                raise SceneError(where, f"must be > {_fmt(self.low)}, got {_show(raw)}")
            if not self.low_open and number < self.low:
                raise SceneError(where, f"must be >= {_fmt(self.low)}, got {_show(raw)}")
        if self.high is not None and number > self.high:
            raise SceneError(where, f"must be <= {_fmt(self.high)}, got {_show(raw)}")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


NODE_TYPES: dict[str, type[Node]] = {}


def register(cls):
    NODE_TYPES[cls.type_name] = cls
    return cls


class Node:
    """Base of every node.  Subclasses set the class attributes and the five methods."""

    type_name: ClassVar[str] = ""
    params: ClassVar[tuple[Param, ...]] = ()
    min_children: ClassVar[int] = 0
    max_children: ClassVar[int | None] = 0
    # kernels/nodes/ files the node's code calls, each after the files it calls into
    # (Menger: primitives.cl, then menger.cl); codegen pastes them in this order.
    cl_files: ClassVar[tuple[str, ...]] = ()
    doc: ClassVar[str] = ""
    origin: str | None = None  # the scene file a root node was read from (scene.py)

    def __init__(self, *children: Node, path: str | None = None, **values: Any):
        self.path = path or self.type_name
        spec = {p.name: p for p in self.params}
        for name in values:
            if name not in spec:
                known = ", ".join(spec) or "none"
                raise SceneError(f"{self.path}.{name}",
                                 f"unknown parameter for {self.type_name} (known: {known})")
        self.values: dict[str, Any] = {}
        for p in self.params:
            if p.name in values:
                self.values[p.name] = p.coerce(values[p.name], self.path)
            elif p.default is REQUIRED:
                raise SceneError(f"{self.path}.{p.name}", f"missing; {self.type_name} needs it")
            else:
                self.values[p.name] = p.default
        self.children = tuple(children)
        self._check_children()
        self._check_size()
        self.check()

    def __getattr__(self, name):
        values = self.__dict__.get("values")
        if values is not None and name in values:
            return values[name]
        raise AttributeError(name)

    def _check_children(self):
        n = len(self.children)
        lo, hi = self.min_children, self.max_children
        if n < lo or (hi is not None and n > hi):
            want = f"exactly {lo}" if lo == hi else f"at least {lo}" if hi is None else f"{lo} to {hi}"
            raise SceneError(f"{self.path}.children",
                             f"{self.type_name} takes {want} children, got {n}")
        for c in self.children:
            if not isinstance(c, Node):
                raise SceneError(f"{self.path}.children", f"must be nodes, got {_show(c)}")

    def _check_size(self):
        """Depth and node count, kept per node so that any tree, however built, is refused
        at the node that crosses a limit, before anything walks it."""
        self.depth = 1 + max((c.depth for c in self.children), default=0)
        self.node_count = 1 + sum(c.node_count for c in self.children)  # not `size`: a parameter
        if self.depth > MAX_DEPTH:
            raise SceneError(self.path, f"nesting deeper than {MAX_DEPTH} levels ({self.depth} "
                                        "here); merge chains of transforms into one")
        if self.node_count > MAX_NODES:
            raise SceneError(self.path, f"{self.node_count:,} nodes, more than the limit of "
                                        f"{MAX_NODES:,}")

    def check(self) -> None:
        """Checks that involve more than one parameter."""

    # -- the node contract -------------------------------------------------
    def reference(self, p: np.ndarray) -> np.ndarray:
        """Float64 distance at points p of shape (N, 3)."""
        raise NotImplementedError

    def lipschitz(self) -> float:
        return 1.0

    def is_exact(self) -> bool:
        return True

    def lipschitz_is_bound(self) -> bool:
        """False where L is only an estimate (the Mandelbulb's DE is not Lipschitz near the set)."""
        return all(c.lipschitz_is_bound() for c in self.children)

    def distance_kind(self) -> str:
        """'exact', 'bound' (never overestimates |d| * L) or 'estimate'."""
        if not self.lipschitz_is_bound():
            return "estimate"
        return "exact" if self.is_exact() else "bound"

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def analytic_volume(self) -> float | None:
        """The exact enclosed volume where it is known in closed form, else None."""
        return None

    def analytic_area(self) -> float | None:
        """The exact surface area where it is known in closed form, else None."""
        return None

    def smallest_feature(self) -> float | None:
        """The size of the finest detail (a fractal's smallest hole, noise's shortest
        wavelength), or None for shapes with no fixed detail size."""
        sizes = [s for s in (c.smallest_feature() for c in self.children) if s is not None]
        return min(sizes) if sizes else None

    def emit(self, em, pt: tuple[str, str, str]) -> str:
        """Append this node's lines to the emitter; return the variable holding the distance."""
        raise NotImplementedError

    # -- a cheap stand-in, for stepping (kernels/render.cl) ----------------------------
    def far_tree(self) -> tuple[Node, float]:
        """(c, e): a tree c with |f - c| <= e everywhere, and cheaper than f where the scene
        has displacements (c leaves them out: a displaced shape is within the noise's
        amplitude of its base).  Where c - e > 0 the solid is at least (c - e) / L_c away,
        L_c being c's own Lipschitz bound (1 for a displaced sphere, against 10 for the
        rock), so the tracer steps by that without evaluating f.  A node is its own
        stand-in (e = 0) unless its class says how to combine its children's."""
        return self, 0.0

    def _far_rebuilt(self, scale: float = 1.0) -> tuple[Node, float]:
        """The same node over its children's stand-ins, e = scale * the largest child e.
        For nodes whose value moves by at most max |child change| (min, max, smooth
        blends, negation, rigid motions, offsets), times `scale` (uniform scale)."""
        parts = [c.far_tree() for c in self.children]
        if all(t is c for (t, _), c in zip(parts, self.children)):
            return self, 0.0
        rebuilt = type(self)(*(t for t, _ in parts), path=self.path, **self.values)
        return rebuilt, scale * max(e for _, e in parts)

    # -- the tree ------------------------------------------------------------
    def to_dict(self) -> dict:
        d: dict[str, Any] = {"type": self.type_name}
        for k, v in self.values.items():
            d[k] = list(v) if isinstance(v, tuple) else v
        if self.children:
            d["children"] = [c.to_dict() for c in self.children]
        return d

    def walk(self):
        yield self
        for c in self.children:
            yield from c.walk()

    def __repr__(self):
        args = ", ".join(f"{k}={v!r}" for k, v in self.values.items())
        kids = ", ".join(map(repr, self.children))  # two frames a level, not five
        return f"{self.type_name}({', '.join(s for s in (kids, args) if s)})"

    # -- the DSL: operators build the same tree as a scene file ----------------
    # A chain of operators is one wide node, not a deep one: `shape = shape | s` in a
    # loop gives a union of all the shapes (min is associative, so the SDF is the same).
    def __or__(self, other):
        return Union(*_operands(self, Union), *_operands(other, Union))

    def __and__(self, other):
        return Intersection(*_operands(self, Intersection), *_operands(other, Intersection))

    def __sub__(self, other):
        # (a - b) - c = max(a, -b, -c): the left side only, a - (b - c) is something else.
        return Difference(*_operands(self, Difference), other)

    def translate(self, offset):
        return Translate(self, offset=offset)

    def rotate(self, axis, degrees):
        return Rotate(self, axis=axis, degrees=degrees)

    def scale(self, factor):
        return Scale(self, factor=factor)

    def displace(self, **fbm):
        return Displace(self, **fbm)

    def smooth_union(self, other, k):
        return SmoothUnion(self, other, k=k)

    def smooth_intersection(self, other, k):
        return SmoothIntersection(self, other, k=k)

    def smooth_difference(self, other, k):
        return SmoothDifference(self, other, k=k)


def _operands(node, cls) -> tuple[Node, ...]:
    return node.children if type(node) is cls else (node,)


def _box(half) -> tuple[np.ndarray, np.ndarray]:
    h = np.asarray(half, dtype=float) * np.ones(3)
    return -h, h


def _norm(p):
    return np.sqrt(np.sum(p * p, axis=-1))


# --------------------------------------------------------------------------
# Primitives: exact distances, L = 1.
# --------------------------------------------------------------------------

@register
class Sphere(Node):
    type_name = "sphere"
    doc = "sphere of `radius` at the origin"
    params = (Param("radius", "float", 1.0, low=0, low_open=True),)
    cl_files = ("primitives.cl",)

    def reference(self, p):
        return _norm(p) - self.radius

    def bounds(self):
        return _box(self.radius)

    def analytic_volume(self):
        return 4 / 3 * math.pi * self.radius ** 3

    def analytic_area(self):
        return 4 * math.pi * self.radius ** 2

    def emit(self, em, pt):
        return em.let(f"sd_sphere({em.xyz(pt)}, {em.param(self.radius)})", self)


@register
class Box(Node):
    type_name = "box"
    doc = "box with full edge lengths `size`, edges rounded by `round`"
    params = (Param("size", "vec3", (1.0, 1.0, 1.0)),
              Param("round", "float", 0.0, low=0))
    cl_files = ("primitives.cl",)

    def check(self):
        if min(self.size) <= 0:
            raise SceneError(f"{self.path}.size", f"every edge must be > 0, got {list(self.size)}")
        if self.round > min(self.size) / 2:
            raise SceneError(f"{self.path}.round",
                             f"must be <= half the shortest edge ({min(self.size) / 2}), got {self.round}")

    def reference(self, p):
        q = np.abs(p) - np.asarray(self.size) / 2 + self.round
        outside = _norm(np.maximum(q, 0))
        inside = np.minimum(q.max(axis=1), 0)
        return outside + inside - self.round

    def bounds(self):
        return _box(np.asarray(self.size) / 2)

    def analytic_volume(self):
        if self.round:
            return None
        return float(np.prod(self.size))

    def analytic_area(self):
        if self.round:
            return None
        x, y, z = self.size
        return 2 * (x * y + y * z + x * z)

    def emit(self, em, pt):
        hx, hy, hz = (em.param(s / 2) for s in self.size)
        return em.let(f"sd_box({em.xyz(pt)}, {hx}, {hy}, {hz}, {em.param(self.round)})", self)


@register
class Torus(Node):
    type_name = "torus"
    doc = "torus in the xz plane around the y axis"
    params = (Param("major_radius", "float", 1.0, low=0, low_open=True),
              Param("minor_radius", "float", 0.25, low=0, low_open=True))
    cl_files = ("primitives.cl",)

    def reference(self, p):
        q = np.hypot(p[:, 0], p[:, 2]) - self.major_radius
        return np.hypot(q, p[:, 1]) - self.minor_radius

    def bounds(self):
        r = self.major_radius + self.minor_radius
        return np.array([-r, -self.minor_radius, -r]), np.array([r, self.minor_radius, r])

    def analytic_volume(self):
        return 2 * math.pi ** 2 * self.major_radius * self.minor_radius ** 2

    def analytic_area(self):
        return 4 * math.pi ** 2 * self.major_radius * self.minor_radius

    def emit(self, em, pt):
        return em.let(f"sd_torus({em.xyz(pt)}, {em.param(self.major_radius)}, "
                      f"{em.param(self.minor_radius)})", self)


@register
class Cylinder(Node):
    type_name = "cylinder"
    doc = "capped cylinder along the y axis, centred at the origin"
    params = (Param("radius", "float", 0.5, low=0, low_open=True),
              Param("height", "float", 1.0, low=0, low_open=True))
    cl_files = ("primitives.cl",)

    def reference(self, p):
        dx = np.hypot(p[:, 0], p[:, 2]) - self.radius
        dy = np.abs(p[:, 1]) - self.height / 2
        return np.minimum(np.maximum(dx, dy), 0) + np.hypot(np.maximum(dx, 0), np.maximum(dy, 0))

    def bounds(self):
        r, h = self.radius, self.height / 2
        return np.array([-r, -h, -r]), np.array([r, h, r])

    def analytic_volume(self):
        return math.pi * self.radius ** 2 * self.height

    def analytic_area(self):
        return 2 * math.pi * self.radius * (self.radius + self.height)

    def emit(self, em, pt):
        return em.let(f"sd_cylinder({em.xyz(pt)}, {em.param(self.radius)}, "
                      f"{em.param(self.height / 2)})", self)


@register
class Plane(Node):
    type_name = "plane"
    doc = "half-space n.p <= offset (solid below the plane); unbounded"
    params = (Param("normal", "vec3", (0.0, 1.0, 0.0)),
              Param("offset", "float", 0.0))
    cl_files = ("primitives.cl",)

    def check(self):
        if np.linalg.norm(self.normal) == 0:
            raise SceneError(f"{self.path}.normal", "must not be zero, got [0, 0, 0]")

    def unit_normal(self):
        n = np.asarray(self.normal)
        return n / np.linalg.norm(n)

    def reference(self, p):
        return p @ self.unit_normal() - self.offset

    def bounds(self):
        lo, hi = np.full(3, -INF), np.full(3, INF)
        n = self.unit_normal()
        axis = np.flatnonzero(np.abs(n) == 1.0)
        if len(axis):  # an axis-aligned half-space is bounded on one side
            a = axis[0]
            if n[a] > 0:
                hi[a] = self.offset
            else:
                lo[a] = -self.offset
        return lo, hi

    def emit(self, em, pt):
        nx, ny, nz = (em.param(c) for c in self.unit_normal())
        return em.let(f"sd_plane({em.xyz(pt)}, {nx}, {ny}, {nz}, {em.param(self.offset)})", self)


# --------------------------------------------------------------------------
# CSG.  min / max keep the largest child L; the result is a bound, not exact.
# --------------------------------------------------------------------------

class _Combine(Node):
    """Children folded into one value: `fold` in NumPy, `cl_fold` ({a}, {b}) in OpenCL.

    The reference folds child by child, so memory stays one array of points
    however many children there are; the kernel folds in the same way, with
    the children of one structure in a loop over a table of their numbers
    (Emitter.reduce in codegen.py).
    """

    min_children = 1
    max_children = None
    cl_fold: ClassVar[str] = ""
    ordered: ClassVar[bool] = False  # True where the fold is not associative (smooth blends)
    cull: ClassVar[bool] = False  # True where children far from a point may be skipped (min)

    def lipschitz(self):
        return max(c.lipschitz() for c in self.children)

    def is_exact(self):
        return len(self.children) == 1 and self.children[0].is_exact()

    def fold(self, acc, value):
        raise NotImplementedError

    def _folded(self, p, children, acc=None):
        for c in children:
            value = c.reference(p)
            acc = value if acc is None else self.fold(acc, value)
        return acc

    def reference(self, p):
        return self._folded(p, self.children)

    def far_tree(self):
        # min, max and the smooth blends move by at most the largest change of a child
        # (their partial derivatives are >= 0 and sum to 1), and a difference negates.
        return self._far_rebuilt()

    def fold_format(self, em) -> str:
        return self.cl_fold

    def emit(self, em, pt):
        return em.reduce(self, pt, self.children, self.fold_format(em))


def _union_bounds(children, grow=0.0):
    los, his = zip(*(c.bounds() for c in children))
    return np.min(los, axis=0) - grow, np.max(his, axis=0) + grow


def _intersection_bounds(children):
    los, his = zip(*(c.bounds() for c in children))
    return np.max(los, axis=0), np.min(his, axis=0)


@register
class Union(_Combine):
    type_name = "union"
    doc = "union of the children (min)"
    cl_fold = "fmin({a}, {b})"
    cull = True

    def fold(self, acc, value):
        return np.minimum(acc, value)

    def bounds(self):
        return _union_bounds(self.children)


@register
class Intersection(_Combine):
    type_name = "intersection"
    doc = "intersection of the children (max)"
    cl_fold = "fmax({a}, {b})"

    def fold(self, acc, value):
        return np.maximum(acc, value)

    def bounds(self):
        return _intersection_bounds(self.children)


@register
class Difference(_Combine):
    type_name = "difference"
    doc = "the first child minus the others: max(a, -b, -c, ...)"
    min_children = 2
    cl_fold = "fmax({a}, -{b})"

    def fold(self, acc, value):
        return np.maximum(acc, -value)

    def reference(self, p):
        return self._folded(p, self.children[1:], self.children[0].reference(p))

    def bounds(self):
        return self.children[0].bounds()

    def emit(self, em, pt):
        first = self.children[0].emit(em, pt)
        return em.reduce(self, pt, self.children[1:], self.cl_fold, init=first)


def _smin(a, b, k):
    h = np.maximum(k - np.abs(a - b), 0) / k
    return np.minimum(a, b) - h * h * k * 0.25


def smooth_union_reach(children: int) -> float:
    """How far, in units of k, a fold of smooth_min over `children` values can fall below
    their minimum.  One blend subtracts h^2 k / 4 with h = 1 - |a - b| / k; when the fold
    is already D below the minimum, |a - b| >= D, so D grows at most as
    D -> D + (1 - D)^2 / 4, which never passes 1: k/4 for two children, 0.39 k for three,
    below k for any number."""
    if children > 1000:
        return 1.0  # 0.996 by then, approaching 1 ever more slowly
    reach = 0.0
    for _ in range(children - 1):
        reach += (1.0 - reach) ** 2 / 4.0
    return reach


class _Smooth(_Combine):
    """Children folded pairwise, in order, with a smooth blend (not associative)."""

    min_children = 2
    params = (Param("k", "float", 0.1, low=0, low_open=True, doc="blend radius"),)
    cl_files = ("smooth.cl",)
    ordered = True

    @staticmethod
    def blend(a, b, k):
        raise NotImplementedError

    def fold(self, acc, value):
        return self.blend(acc, value, self.k)

    def fold_format(self, em):
        # k is read once, before the fold; the braces stay for {a} and {b}.
        return self.cl_fold.replace("{k}", em.param(self.k))


@register
class SmoothUnion(_Smooth):
    type_name = "smooth_union"
    doc = "union blended over a radius k (polynomial smooth min)"
    cl_fold = "smooth_min({a}, {b}, {k})"

    @staticmethod
    def blend(a, b, k):
        return _smin(a, b, k)

    def bounds(self):
        return _union_bounds(self.children, grow=self.k * smooth_union_reach(len(self.children)))


@register
class SmoothIntersection(_Smooth):
    type_name = "smooth_intersection"
    doc = "intersection blended over a radius k"
    cl_fold = "smooth_max({a}, {b}, {k})"

    @staticmethod
    def blend(a, b, k):
        return -_smin(-a, -b, k)

    def bounds(self):
        return _intersection_bounds(self.children)


@register
class SmoothDifference(_Smooth):
    type_name = "smooth_difference"
    doc = "the first child minus the others, blended over a radius k"
    cl_fold = "smooth_max({a}, -{b}, {k})"

    @staticmethod
    def blend(a, b, k):
        return -_smin(-a, b, k)

    def bounds(self):
        return self.children[0].bounds()


# --------------------------------------------------------------------------
# Transforms: rigid motions and uniform scale keep L and exactness.
# --------------------------------------------------------------------------

class _Transform(Node):
    min_children = 1
    max_children = 1

    @property
    def child(self) -> Node:
        return self.children[0]

    def lipschitz(self):
        return self.child.lipschitz()

    def is_exact(self):
        return self.child.is_exact()

    def far_tree(self):
        return self._far_rebuilt()  # moving the point, or adding a constant, keeps |f - c|


@register
class Translate(_Transform):
    type_name = "translate"
    doc = "moves the child by `offset`"
    params = (Param("offset", "vec3", REQUIRED),)

    def reference(self, p):
        return self.child.reference(p - np.asarray(self.offset))

    def analytic_volume(self):
        return self.child.analytic_volume()

    def analytic_area(self):
        return self.child.analytic_area()

    def bounds(self):
        lo, hi = self.child.bounds()
        return lo + self.offset, hi + self.offset

    def emit(self, em, pt):
        ox, oy, oz = (em.param(c) for c in self.offset)
        q = em.point(f"{pt[0]} - {ox}", f"{pt[1]} - {oy}", f"{pt[2]} - {oz}", self)
        return self.child.emit(em, q)


def rotation_matrix(axis, degrees) -> np.ndarray:
    """Rodrigues' rotation matrix: turns by `degrees` about `axis`, right-handed."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    t = math.radians(degrees)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * (k @ k)


@register
class Rotate(_Transform):
    type_name = "rotate"
    doc = "turns the child by `degrees` about `axis` (right-handed)"
    params = (Param("axis", "vec3", (0.0, 0.0, 1.0)),
              Param("degrees", "float", REQUIRED))

    def check(self):
        if np.linalg.norm(self.axis) == 0:
            raise SceneError(f"{self.path}.axis", "must not be zero, got [0, 0, 0]")

    def matrix(self):
        return rotation_matrix(self.axis, self.degrees)

    def reference(self, p):
        # Evaluate the child at R^T p; for row vectors that is p @ R.
        return self.child.reference(p @ self.matrix())

    def analytic_volume(self):
        return self.child.analytic_volume()

    def analytic_area(self):
        return self.child.analytic_area()

    def bounds(self):
        lo, hi = self.child.bounds()
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            return np.full(3, -INF), np.full(3, INF)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        turned = corners @ self.matrix().T
        return turned.min(axis=0), turned.max(axis=0)

    def emit(self, em, pt):
        m = self.matrix().T  # R^T: rows give the child's coordinates
        rows = []
        for r in range(3):
            c0, c1, c2 = (em.param(m[r, c]) for c in range(3))
            rows.append(f"{c0} * {pt[0]} + {c1} * {pt[1]} + {c2} * {pt[2]}")
        return self.child.emit(em, em.point(*rows, node=self))


@register
class Scale(_Transform):
    type_name = "scale"
    doc = "scales the child uniformly by `factor`"
    params = (Param("factor", "float", REQUIRED, low=0, low_open=True),)

    def reference(self, p):
        return self.child.reference(p / self.factor) * self.factor

    def far_tree(self):
        return self._far_rebuilt(self.factor)  # values are scaled by the factor

    def smallest_feature(self):
        f = self.child.smallest_feature()
        return None if f is None else f * self.factor

    def analytic_volume(self):
        v = self.child.analytic_volume()
        return None if v is None else v * self.factor ** 3

    def analytic_area(self):
        a = self.child.analytic_area()
        return None if a is None else a * self.factor ** 2

    def bounds(self):
        lo, hi = self.child.bounds()
        return lo * self.factor, hi * self.factor

    def emit(self, em, pt):
        s = em.param(self.factor)
        q = em.point(f"{pt[0]} / {s}", f"{pt[1]} / {s}", f"{pt[2]} / {s}", self)
        return em.let(f"{self.child.emit(em, q)} * {s}", self)


@register
class Offset(_Transform):
    type_name = "offset"
    doc = "grows the child by `distance` (shrinks it when negative): child - distance"
    params = (Param("distance", "float", REQUIRED),)

    def is_exact(self):
        # Growing an exact distance keeps it exact; shrinking loses it at edges.
        return self.child.is_exact() and self.distance >= 0

    def reference(self, p):
        return self.child.reference(p) - self.distance

    def bounds(self):
        lo, hi = self.child.bounds()
        grow = max(self.distance, 0.0)
        return lo - grow, hi + grow

    def emit(self, em, pt):
        return em.let(f"{self.child.emit(em, pt)} - {em.param(self.distance)}", self)


# --------------------------------------------------------------------------
# Fractals: loop nodes with a level, not unrolled trees.
# --------------------------------------------------------------------------

def menger_reference(p: np.ndarray, level: int) -> np.ndarray:
    """Quilez's iterative Menger sponge for [-1, 1]^3, float64."""
    q = np.abs(p) - 1.0
    d = _norm(np.maximum(q, 0)) + np.minimum(q.max(axis=1), 0)
    s = 1.0
    for _ in range(level):
        a = np.mod(p * s, 2.0) - 1.0  # numpy's mod floors, like GLSL's
        s *= 3.0
        r = np.abs(1.0 - 3.0 * np.abs(a))
        da = np.maximum(r[:, 0], r[:, 1])
        db = np.maximum(r[:, 1], r[:, 2])
        dc = np.maximum(r[:, 2], r[:, 0])
        d = np.maximum(d, (np.minimum(da, np.minimum(db, dc)) - 1.0) / s)
    return d


@register
class Menger(Node):
    type_name = "menger"
    doc = "Menger sponge; `size` is the cube's edge length, centred at the origin"
    params = (Param("level", "int", 3, low=0, high=16),
              Param("size", "float", 2.0, low=0, low_open=True))
    cl_files = ("primitives.cl", "menger.cl")

    def is_exact(self):
        return self.level == 0

    def reference(self, p):
        h = self.size / 2
        return menger_reference(p / h, self.level) * h

    def smallest_feature(self):
        return self.size / 3 ** self.level  # the finest holes and the walls between them

    def bounds(self):
        return _box(self.size / 2)

    def analytic_volume(self):
        return self.size ** 3 * (20 / 27) ** self.level

    def analytic_area(self):
        # 2 s^2 ((20/9)^n + 2 (8/9)^n); tests/test_nodes.py checks it against the
        # exposed faces of the exact voxel model.
        n = self.level
        return 2 * self.size ** 2 * ((20 / 9) ** n + 2 * (8 / 9) ** n)

    def emit(self, em, pt):
        h = em.param(self.size / 2)
        q = em.point(f"{pt[0]} / {h}", f"{pt[1]} / {h}", f"{pt[2]} / {h}", self)
        return em.let(f"sd_menger_unit({em.xyz(q)}, (int){em.param(self.level)}) * {h}", self)


SIERPINSKI_VERTICES = np.array([[1, 1, 1], [-1, -1, 1], [1, -1, -1], [-1, 1, -1]], dtype=float)


def sierpinski_reference(p: np.ndarray, level: int) -> np.ndarray:
    """Folding Sierpinski tetrahedron for the unit vertices, float64 (same method as the kernel)."""
    p = p.copy()
    for _ in range(level):
        dots = p @ SIERPINSKI_VERTICES.T
        nearest = np.argmax(dots, axis=1)  # ties go to the lowest index, as in the kernel
        x, y, z = p[:, 0].copy(), p[:, 1].copy(), p[:, 2].copy()
        fx = np.select([nearest == 1, nearest == 3], [-y, -z], x)
        fy = np.select([nearest == 1, nearest == 2], [-x, -z], y)
        fz = np.select([nearest == 2, nearest == 3], [-y, -x], z)
        p = 2.0 * np.stack([fx, fy, fz], axis=1) - 1.0
    planes = np.stack([-p.sum(1), p[:, 0] + p[:, 1] - p[:, 2], p[:, 0] - p[:, 1] + p[:, 2],
                       -p[:, 0] + p[:, 1] + p[:, 2]], axis=1)
    return (planes.max(axis=1) - 1.0) / np.sqrt(3.0) * 0.5 ** level


@register
class Sierpinski(Node):
    type_name = "sierpinski"
    doc = "Sierpinski tetrahedron by folding; vertices (±size, ±size, ±size), even minus signs"
    params = (Param("level", "int", 4, low=0, high=20),
              Param("size", "float", 1.0, low=0, low_open=True))
    cl_files = ("sierpinski.cl",)

    def is_exact(self):
        return False  # the face-plane distance underestimates near edges and tips

    def reference(self, p):
        return sierpinski_reference(p / self.size, self.level) * self.size

    def smallest_feature(self):
        return 2 * math.sqrt(2) * self.size / 2 ** self.level  # the edge of the smallest pieces

    def bounds(self):
        return _box(self.size)

    def analytic_volume(self):
        return 8 / 3 * self.size ** 3 / 2 ** self.level  # 4^n pieces of 1/8^n the volume

    def analytic_area(self):
        return 8 * math.sqrt(3) * self.size ** 2  # 4^n pieces of 1/4^n the area: constant

    def emit(self, em, pt):
        s = em.param(self.size)
        q = em.point(f"{pt[0]} / {s}", f"{pt[1]} / {s}", f"{pt[2]} / {s}", self)
        return em.let(f"sd_sierpinski_unit({em.xyz(q)}, (int){em.param(self.level)}) * {s}", self)


def mandelbulb_reference(p: np.ndarray, power: float, iterations: int) -> np.ndarray:
    z = p.copy()
    dr = np.ones(len(p))
    r = _norm(z)
    for _ in range(iterations):
        active = r <= 2.0
        if not active.any():
            break
        rs = np.maximum(r, 1e-20)
        theta = np.arccos(np.clip(z[:, 2] / rs, -1, 1)) * power
        phi = np.arctan2(z[:, 1], z[:, 0]) * power
        rp = rs ** (power - 1)
        new_dr = rp * power * dr + 1
        zr = rp * rs
        new = np.stack([zr * np.sin(theta) * np.cos(phi), zr * np.sin(theta) * np.sin(phi),
                        zr * np.cos(theta)], axis=1) + p
        z = np.where(active[:, None], new, z)
        dr = np.where(active, new_dr, dr)
        r = _norm(z)
    rs = np.maximum(r, 1e-20)
    return 0.5 * np.log(rs) * rs / dr


def mandelbulb_escape_radius(power: float) -> float:
    """R0 with R0^n - R0 = 2 (from above, to rounding): a point c with |c| > R0 escapes
    in one iteration, |z1| = |c^n + c| >= |c|^n - |c| > 2 (r^n - r grows for r >= 1)."""
    lo, hi = 1.0, 2.0  # r^n - r - 2 is < 0 at 1 and >= 0 at 2 for n >= 2
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if mid ** power - mid <= 2 else (lo, mid)
    return hi


def mandelbulb_escape_floor(power: float, r) -> np.ndarray:
    """g(r): the distance estimate at a point with |c| = r in [R0, 2] is at least this.
    It escapes in one iteration with r1 >= r^n - r > 2 and dr = n r^(n-1) + 1, and
    0.5 r1 ln r1 grows with r1."""
    r = np.asarray(r, dtype=float)
    u = r ** power - r
    return 0.5 * u * np.log(u) / (power * r ** (power - 1) + 1)


@register
class Mandelbulb(Node):
    type_name = "mandelbulb"
    doc = "Mandelbulb distance estimate, bailout radius 2"
    params = (Param("power", "float", 8.0, low=2, high=16),
              Param("iterations", "int", 8, low=1, high=64))
    cl_files = ("mandelbulb.cl",)

    def lipschitz(self):
        # Not a bound: with a fixed iteration count the estimate jumps inside the
        # chaotic boundary region (difference quotients over 1000 were measured on
        # random pairs, whatever the bailout radius).  1 is the customary step
        # factor for this estimate; distance_kind() says "estimate" so nothing
        # calls it a bound.
        return 1.0

    def lipschitz_is_bound(self):
        return False

    def is_exact(self):
        return False

    def reference(self, p):
        return mandelbulb_reference(p, self.power, self.iterations)

    def bounds(self):
        return _box(1.25 if self.power >= 6 else 1.6 if self.power >= 3 else 2.0)

    def surface_ball(self, tolerance: float):
        """(centre, radius) of a ball outside which the estimate is above `tolerance`, so
        that a ray drawn at that tolerance meets no surface there (the tracer ends its
        rays where they leave the ball), or None.  Past R0 the estimate is at least
        g(|c|) (mandelbulb_escape_floor), which grows on [R0, 2]
        (tests/test_render_bounds.py); past 2 no iteration runs and it is
        0.5 |c| ln |c| > ln 2 > g(2)."""
        r0 = mandelbulb_escape_radius(self.power)
        for radius, floor in ((r0, float(mandelbulb_escape_floor(self.power, r0))),
                              (2.0, math.log(2.0))):
            if tolerance <= floor:
                return np.zeros(3), radius
        return None

    def emit(self, em, pt):
        return em.let(f"sd_mandelbulb({em.xyz(pt)}, {em.param(self.power)}, "
                      f"(int){em.param(self.iterations)})", self)


# --------------------------------------------------------------------------
# Noise: fBM of value noise added to the child's distance.
# --------------------------------------------------------------------------

@register
class Displace(Node):
    type_name = "displace"
    doc = "adds amplitude * fBM(frequency * p) to the child's distance, optional domain warp"
    min_children = 1
    max_children = 1
    params = (Param("octaves", "int", 4, low=1, high=12),
              Param("amplitude", "float", 0.1, low=0),
              Param("frequency", "float", 2.0, low=0, low_open=True),
              Param("hurst", "float", 1.0, low=0, low_open=True, high=2),
              Param("seed", "int", 0, low=0, high=2 ** 24 - 1),
              Param("warp", "float", 0.0, low=0))
    cl_files = ("noise.cl",)

    @property
    def gain(self) -> float:
        return 2.0 ** -self.hurst

    def displacement_lipschitz(self) -> float:
        lf = reference_noise.fbm_lipschitz(self.octaves, self.gain)
        warp = 1.0 + self.warp * math.sqrt(3.0) * lf  # |d q / d p| / frequency
        return self.amplitude * self.frequency * lf * warp

    def lipschitz(self):
        return self.children[0].lipschitz() + self.displacement_lipschitz()

    def is_exact(self):
        return self.amplitude == 0 and self.children[0].is_exact()

    def far_tree(self):
        # The fBM is normalised to [-1, 1]: the displacement is at most the amplitude.
        base, e = self.children[0].far_tree()
        return base, e + self.amplitude

    def reference(self, p):
        disp = reference_noise.fbm_displacement(p, self.amplitude, self.frequency, self.octaves,
                                                self.gain, self.seed, self.warp)
        return self.children[0].reference(p) + disp

    def bounds(self):
        lo, hi = self.children[0].bounds()
        return lo - self.amplitude, hi + self.amplitude

    def smallest_feature(self):
        wavelength = 1.0 / (self.frequency * 2 ** (self.octaves - 1))  # the last octave's lattice
        child = self.children[0].smallest_feature()
        return wavelength if child is None else min(child, wavelength)

    def emit(self, em, pt):
        child = self.children[0].emit(em, pt)
        args = ", ".join([em.xyz(pt), em.param(self.amplitude), em.param(self.frequency),
                          f"(int){em.param(self.octaves)}", em.param(self.gain),
                          f"(uint){em.param(self.seed)}", em.param(self.warp)])
        return em.let(f"{child} + fbm_displacement({args})", self)
