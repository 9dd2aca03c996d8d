"""Scene tree -> OpenCL C.

The generated `scene_sdf(x, y, z, P)` has one named line per node (`v0`, `v1`,
...), each commented with the node's path in the scene, and calls only the
library functions of the node types the scene uses.  Every number is read from
the params buffer `P`, so two scenes that differ only in numbers share one
compiled program.

Wide nodes scale: when a union, intersection or difference has GROUP_MIN or
more children of one structure (20,000 translated spheres, say), they become
one loop over a table of their numbers in `P`, instead of 20,000 unrolled
lines that PoCL cannot build.  A union's loop also skips, a box of children at
a time, the children that cannot be nearer than the nearest one found so far
(exact children only, so the value is the same min as the reference's).
"""

from __future__ import annotations

import hashlib
import json
import threading
import weakref
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .errors import SceneError
from .kernels import read_kernel
from .nodes import Node

GROUP_MIN = 8  # children of one structure from which a loop replaces their unrolled lines
FANOUT = 16  # children per culling box, and boxes per box one level up
# Lines of scene_sdf.  PoCL's build time grows faster than the source: about 0.7 s at
# 1,000 lines, 5 s at 4,000 and 60 s at 12,000 (measured on PoCL 3.0, LLVM 14).
MAX_LINES = 2000


class _Shared:
    """What the emitters of one scene share: the files needed and the shape of each node."""

    def __init__(self):
        self.files: list[str] = []
        self.shapes: dict[int, int] = {}  # id(node) -> shape number
        self.interned: dict[tuple, int] = {}

    def shape(self, node: Node) -> int:
        """A number per tree structure (types and child counts, not numbers): children
        with the same number emit the same code, so they can share a loop."""
        key = id(node)
        if key not in self.shapes:
            signature = (type(node), tuple(self.shape(c) for c in node.children))
            self.shapes[key] = self.interned.setdefault(signature, len(self.interned))
        return self.shapes[key]


class Emitter:
    """Collects the lines, the params and the library files of one scene.

    depth 0 is scene_sdf itself, reading numbers as P[k].  An emitter of depth d
    writes the body of a loop at nesting d: its numbers are Q<d>[k], relative to
    the current row of the loop's table, and its names end in _<d>.
    """

    def __init__(self, depth: int = 0, shared: _Shared | None = None):
        self.depth = depth
        self.shared = shared or _Shared()
        self.pointer = "P" if depth == 0 else f"Q{depth}"
        self._suffix = "" if depth == 0 else f"_{depth}"
        self.lines: list[tuple[str, str]] = []  # (code, comment)
        self.params: list[float] = []
        self._count = 0

    @property
    def files(self) -> list[str]:
        return self.shared.files

    def param(self, value: float) -> str:
        self.params.append(float(value))
        return f"{self.pointer}[{len(self.params) - 1}]"

    @staticmethod
    def xyz(pt: tuple[str, str, str]) -> str:
        return ", ".join(pt)

    def _name(self, prefix: str) -> str:
        self._count += 1
        return f"{prefix}{self._count}{self._suffix}"

    def _need(self, node: Node | None, extra: tuple[str, ...] = ()):
        for f in (node.cl_files if node is not None else ()) + extra:
            if f not in self.files:
                self.files.append(f)

    def add(self, code: str, comment: str = ""):
        self.lines.append((code, comment))

    def let(self, expr: str, node: Node) -> str:
        """A distance value: `vreal vN = expr;`."""
        self._need(node)
        name = self._name("v")
        self.add(f"vreal {name} = {expr};", node.path)
        return name

    def point(self, ex: str, ey: str, ez: str, node: Node) -> tuple[str, str, str]:
        """A transformed point: three `vreal` lines."""
        self._need(node)
        n = self._name("p")
        names = (f"{n}x", f"{n}y", f"{n}z")
        for name, e in zip(names, (ex, ey, ez)):
            self.add(f"vreal {name} = {e};", node.path)
        return names

    def code(self) -> tuple[str, ...]:
        return tuple(code for code, _ in self.lines)

    # -- wide nodes --------------------------------------------------------------
    def reduce(self, node: Node, pt, children, fold: str, init: str | None = None) -> str:
        """Fold the children's values with `fold` ("fmin({a}, {b})"), starting from `init`.

        Children of one structure, GROUP_MIN or more, go into a loop.  An associative
        fold (node.ordered False) takes the other children first and then each
        structure's loop; an ordered one (smooth blends) keeps the children's order
        and loops over runs of consecutive children of one structure.
        """
        acc = init
        for kind, members in self._partition(node, children):
            if kind == "one":
                value = members.emit(self, pt)
                acc = value if acc is None else self.let(fold.format(a=acc, b=value), node)
            else:
                if acc is None:  # the loop updates a running value: start from the first child
                    acc, members = members[0].emit(self, pt), members[1:]
                acc = self._loop(node, pt, members, fold, acc)
        return acc

    def _partition(self, node: Node, children):
        """[("one", child) | ("loop", [children])] in the order they are emitted."""
        if len(children) < GROUP_MIN:
            return [("one", c) for c in children]
        shapes = [self.shared.shape(c) for c in children]
        if node.ordered:
            out, start = [], 0
            for i in range(1, len(children) + 1):
                if i == len(children) or shapes[i] != shapes[start]:
                    run = list(children[start:i])
                    out += [("loop", run)] if len(run) >= GROUP_MIN else [("one", c) for c in run]
                    start = i
            return out
        by_shape: dict[int, list[Node]] = {}
        for c, s in zip(children, shapes):
            by_shape.setdefault(s, []).append(c)
        ones = [("one", c) for c, s in zip(children, shapes) if len(by_shape[s]) < GROUP_MIN]
        return ones + [("loop", m) for m in by_shape.values() if len(m) >= GROUP_MIN]

    def _loop(self, node: Node, pt, members: list[Node], fold: str, acc: str) -> str:
        """One loop over `members`, all of one structure; returns the running value."""
        template, result, base, boxes = self._tables(node, pt, members)
        stride = len(template.params)
        running = self._name("v")
        self.add(f"vreal {running} = {acc};",
                 f"{node.path}: {len(members):,} children like {members[0].path} follow, "
                 f"in a loop over rows of {stride} numbers at {self.pointer}[{base}]")
        indent, outer = self._box_loops(pt, boxes, running)
        index = f"i{template.depth}"
        first, stop = _range(outer, len(members))
        self.add(f"{indent}for (int {index} = {first}; {index} < {stop}; {index}++) {{")
        self.add(f"{indent}    __global const real *{template.pointer} = {self.pointer} + {base} + "
                 f"{index} * {stride};")
        for line, comment in template.lines:
            self.add(f"{indent}    {line}", comment)
        self.add(f"{indent}    {running} = {fold.format(a=running, b=result)};", node.path)
        for _ in range(len(boxes) + 1):
            self.add(f"{indent}}}")
            indent = indent[:-4]
        return running

    def _tables(self, node: Node, pt, members: list[Node]):
        """Emit every member as a loop body; lay their numbers out in rows (in culling
        order for a union) and the culling boxes after them.  Returns the first body, its
        result variable, where the rows start and [(start, count)] of each box level."""
        bodies = [Emitter(self.depth + 1, self.shared) for _ in members]
        results = [m.emit(body, pt) for m, body in zip(members, bodies)]
        code = bodies[0].code()
        for m, body, r in zip(members, bodies, results):
            if body.code() != code or r != results[0]:  # code that depends on numbers: a bug
                raise AssertionError(f"codegen: {m.path} emits other code than {members[0].path}")
        order, levels = _culling_boxes(members) if node.cull else (range(len(members)), [])
        base = len(self.params)
        for i in order:
            self.params.extend(bodies[i].params)
        boxes = []
        for level in levels:
            boxes.append((len(self.params), len(level)))
            self.params.extend(level.ravel().tolist())
        if boxes:
            self._need(None, ("group.cl",))
        self._need(node)
        return bodies[0], results[0], base, boxes

    def _box_loops(self, pt, boxes, running) -> tuple[str, str | None]:
        """Open one loop per box level, coarsest first, each skipping the boxes that cannot
        lower `running`; returns the indent inside and the innermost box variable."""
        indent, outer = "", None
        for level in range(len(boxes) - 1, -1, -1):
            start, count = boxes[level]
            var = f"b{self.depth + 1}_{level}"
            first, stop = _range(outer, count)
            self.add(f"{indent}for (int {var} = {first}; {var} < {stop}; {var}++) {{",
                     f"boxes of up to {FANOUT} children" if level == 0 else "boxes of boxes")
            self.add(f"{indent}    if (!box_needed({self.xyz(pt)}, {self.pointer} + {start} + "
                     f"{var} * 6, {running})) continue;", "none inside can be nearer")
            indent, outer = indent + "    ", var
        return indent, outer


def _range(outer: str | None, count: int) -> tuple[str, str]:
    """The index range a loop covers: all `count`, or the FANOUT under box `outer`."""
    if outer is None:
        return "0", str(count)
    return f"{outer} * {FANOUT}", f"min({count}, ({outer} + 1) * {FANOUT})"


def _culling_boxes(members: list[Node]) -> tuple[np.ndarray, list[np.ndarray]]:
    """The members in an order that keeps neighbours together (Morton order of their box
    centres), and boxes over FANOUT of them, FANOUT of those, ... up to a single box:
    a list of (count, 6) arrays (lo xyz, hi xyz), finest first.

    A box is only trusted where every member in it is an exact distance: then a member
    outside its box is at least as far as the box.  Members that are not exact, or not
    bounded, get an infinite box, which is never skipped.
    """
    lo, hi = (np.array(b, dtype=float) for b in zip(*(m.bounds() for m in members)))
    exact = np.array([m.is_exact() for m in members])
    trusted = exact & np.isfinite(lo).all(axis=1) & np.isfinite(hi).all(axis=1)
    lo[~trusted], hi[~trusted] = -np.inf, np.inf
    order = np.argsort(_morton(lo, hi, trusted), kind="stable")
    lo, hi = lo[order], hi[order]
    # float32 rounding must not shrink a box: pad outward by a few float32 steps.
    lo -= 1e-6 * np.maximum(1.0, np.abs(lo))
    hi += 1e-6 * np.maximum(1.0, np.abs(hi))
    levels = []
    while len(lo) > 1 or not levels:
        starts = np.arange(0, len(lo), FANOUT)
        lo, hi = np.minimum.reduceat(lo, starts), np.maximum.reduceat(hi, starts)
        levels.append(np.hstack([lo, hi]))
    return order, levels


def _morton(lo, hi, trusted) -> np.ndarray:
    """Z-order keys of the box centres, 10 bits per axis; untrusted boxes last."""
    keys = np.full(len(lo), 1 << 31, dtype=np.int64)
    if not trusted.any():
        return keys
    centre = (lo[trusted] + hi[trusted]) / 2
    span = np.ptp(centre, axis=0)
    cells = ((centre - centre.min(0)) / np.where(span > 0, span, 1) * 1023).astype(np.int64)
    key = np.zeros(len(centre), dtype=np.int64)
    for bit in range(10):
        for axis in range(3):
            key |= ((cells[:, axis] >> bit) & 1) << (3 * bit + axis)
    keys[trusted] = key
    return keys


@dataclass(frozen=True)
class GeneratedSdf:
    """What codegen produces: OpenCL source (without the sampling kernels) and params."""

    source: str
    params: np.ndarray  # float64; cast to the device precision when uploaded
    files: tuple[str, ...]


def _emit_function(root: Node, name: str) -> tuple[str, list[float], list[str]]:
    """`vreal <name>(x, y, z, P)` for the tree, its params and the node files it calls."""
    em = Emitter()
    result = root.emit(em, ("x", "y", "z"))
    if len(em.lines) > MAX_LINES:
        raise SceneError(root.path, f"the kernel would have {len(em.lines):,} lines; sdfmesh "
                                    f"builds at most {MAX_LINES:,} (PoCL needs minutes beyond). "
                                    "Children of a union of one structure share a loop, so use "
                                    "fewer distinct structures")
    files = list(em.files)  # each node's cl_files name what its files call first
    body = "\n".join(f"    {code}" + (f"  // {comment}" if comment else "")
                     for code, comment in em.lines)
    source = (f"vreal {name}(vreal x, vreal y, vreal z, __global const real *P) {{\n"
              f"{body}\n    return {result};\n}}\n")
    return source, em.params, files


def generate(root: Node) -> GeneratedSdf:
    function, params, files = _emit_function(root, "scene_sdf")
    # The prelude's types, then the inline stand-ins for builtins that every node may use.
    parts = [read_kernel("prelude.cl"), read_kernel("nodes/inline_math.cl")]
    parts += [read_kernel(f"nodes/{f}") for f in files]
    parts.append("// Generated by sdfmesh from the scene tree.\n" + function)
    generated = GeneratedSdf(source="\n".join(parts), params=np.asarray(params or [0.0]),
                             files=tuple(files))
    _remember(generated.source, root)
    return generated


@dataclass(frozen=True)
class GeneratedFar:
    """`scene_far(x, y, z, P)`: a lower bound of the scene's distance, cheaper than
    scene_sdf, with its own Lipschitz bound (Node.far_tree: c - e).  Pasted after
    generate()'s source, whose node files it uses (a subset of the scene's)."""

    source: str
    params: np.ndarray
    lipschitz: float
    slack: float  # e: |scene_sdf - (scene_far + e)| <= e
    tree: Node    # c, for the float64 reference

    def stepping(self, lipschitz: float) -> tuple[float, float]:
        """(1 / L_far, near) for a stepper whose scene has Lipschitz bound `lipschitz`:
        scene_far's free move g / L_far is taken alone where it is at least near = 2 e / L,
        what f / L could give at most where scene_far is 0 (there f <= 2 e)."""
        return 1.0 / self.lipschitz, 2 * self.slack / lipschitz


def generate_far(root: Node) -> GeneratedFar | None:
    """The stand-in for stepping far from a displaced surface; None where the scene has
    no displacement to leave out (then it would cost as much as scene_sdf)."""
    tree, slack = root.far_tree()
    if tree is root or not slack > 0:
        return None
    function, params, _ = _emit_function(tree, "scene_far_base")
    em_slack = len(params)
    params = list(params) + [float(slack)]
    source = ("// Generated by sdfmesh: the scene without its displacements, minus their "
              "amplitude.\n#define SCENE_HAS_FAR 1\n" + function +
              "inline vreal scene_far(vreal x, vreal y, vreal z, __global const real *P) {\n"
              f"    return scene_far_base(x, y, z, P) - P[{em_slack}];\n}}\n")
    return GeneratedFar(source=source, params=np.asarray(params), lipschitz=float(tree.lipschitz()),
                        slack=float(slack), tree=tree)


# -- which scene a program came from ---------------------------------------------
# A failed build is saved with the name of the scene that produced it (runtime.py).
# The name is kept beside the source, not in it: a comment in the source would give
# every scene file its own compiled program.  Weak references: a program is built
# while its tree is alive, and a cache must not keep 32 trees of 20,000 spheres.
_RECENT: OrderedDict[str, weakref.ref] = OrderedDict()
_RECENT_MAX = 32
_RECENT_LOCK = threading.Lock()  # the live view generates in worker threads


def _remember(source: str, root: Node):
    with _RECENT_LOCK:
        _RECENT[source] = weakref.ref(root)
        _RECENT.move_to_end(source)
        while len(_RECENT) > _RECENT_MAX:
            _RECENT.popitem(last=False)


def tree_hash(root: Node) -> str:
    """12 hex digits of SHA-256 over the tree with its numbers (to_dict as sorted JSON)."""
    text = json.dumps(root.to_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def describe_program(program_source: str) -> tuple[str, str] | None:
    """(scene, tree hash) of the most recent generated scene this program starts with."""
    with _RECENT_LOCK:
        recent = list(_RECENT.items())
    for source, ref in reversed(recent):
        root = ref()
        if root is not None and program_source.startswith(source):
            return scene_origin(root) or "a scene built in Python", tree_hash(root)
    return None


def scene_origin(root: Node) -> str | None:
    """The scene file a tree was read from; sdfmesh's own wrappers (thicken's offset, the
    simulation's spheres) keep the scene as their first child."""
    node = root
    for _ in range(4):
        origin = getattr(node, "origin", None)
        if origin:
            return origin
        if not node.children:
            return None
        node = node.children[0]
    return None
