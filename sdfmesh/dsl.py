"""A small Python DSL that builds the same trees as scene files.

    from sdfmesh import menger, sphere
    shape = menger(level=3) - sphere(0.4)        # difference
    shape = (sphere(1) & box([1.5] * 3)).translate([0, 0.5, 0])

`|` is union, `&` intersection, `-` difference; transforms and smooth blends are
methods on every node.  Every argument is validated as in a scene file.  Each
function takes its node's parameters, positionally in the order the node declares
them or by name; their defaults and checks are the node's own (nodes.py).
"""

from __future__ import annotations

import inspect

from . import nodes as n


def _maker(cls, name: str, prepare=None):
    """The DSL function `name` for node class `cls`: arguments by the node's Params."""
    names = [p.name for p in cls.params]

    def make(*args, **values):
        if len(args) > len(names):
            raise TypeError(f"{name}() takes {len(names)} positional arguments but {len(args)} "
                            "were given")
        for key in values:
            if key not in names:
                raise TypeError(f"{name}() got an unexpected keyword argument {key!r}")
        for key, value in zip(names, args):
            if key in values:
                raise TypeError(f"{name}() got multiple values for argument {key!r}")
            values[key] = value
        return cls(**(prepare(values) if prepare else values))

    make.__name__ = make.__qualname__ = name
    make.__doc__ = cls.doc or f"A {cls.type_name} node."
    make.__signature__ = inspect.Signature(
        [inspect.Parameter(p.name, inspect.Parameter.POSITIONAL_OR_KEYWORD, default=p.default)
         for p in cls.params])
    return make


def _cube(values: dict) -> dict:
    """box(1.5): a number for size means a cube."""
    if isinstance(values.get("size"), (int, float)):
        values["size"] = (values["size"],) * 3
    return values


sphere = _maker(n.Sphere, "sphere")
box = _maker(n.Box, "box", prepare=_cube)
torus = _maker(n.Torus, "torus")
cylinder = _maker(n.Cylinder, "cylinder")
plane = _maker(n.Plane, "plane")
menger = _maker(n.Menger, "menger")
sierpinski = _maker(n.Sierpinski, "sierpinski")
mandelbulb = _maker(n.Mandelbulb, "mandelbulb")


def union(*children):
    return n.Union(*children)


def intersection(*children):
    return n.Intersection(*children)


def difference(*children):
    return n.Difference(*children)


def smooth_union(*children, **k):
    """Smooth union of `children`, blended over k (the node's default unless given)."""
    return n.SmoothUnion(*children, **k)


def smooth_intersection(*children, **k):
    return n.SmoothIntersection(*children, **k)


def smooth_difference(*children, **k):
    return n.SmoothDifference(*children, **k)


def displace(child, **fbm):
    return n.Displace(child, **fbm)
