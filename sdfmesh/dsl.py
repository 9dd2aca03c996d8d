"""A small Python DSL that builds the same trees as scene files.

    from sdfmesh import menger, sphere
    shape = menger(level=3) - sphere(0.4)        # difference
    shape = (sphere(1) & box([1.5] * 3)).translate([0, 0.5, 0])

`|` is union, `&` intersection, `-` difference; transforms and smooth blends are
methods on every node.  Every argument is validated as in a scene file.
"""

from __future__ import annotations

from . import nodes as n


def sphere(radius=1.0):
    return n.Sphere(radius=radius)


def box(size=(1.0, 1.0, 1.0), round=0.0):
    if isinstance(size, (int, float)):
        size = (size, size, size)
    return n.Box(size=size, round=round)


def torus(major_radius=1.0, minor_radius=0.25):
    return n.Torus(major_radius=major_radius, minor_radius=minor_radius)


def cylinder(radius=0.5, height=1.0):
    return n.Cylinder(radius=radius, height=height)


def plane(normal=(0.0, 1.0, 0.0), offset=0.0):
    return n.Plane(normal=normal, offset=offset)


def union(*children):
    return n.Union(*children)


def intersection(*children):
    return n.Intersection(*children)


def difference(*children):
    return n.Difference(*children)


def smooth_union(*children, k=0.1):
    return n.SmoothUnion(*children, k=k)


def smooth_intersection(*children, k=0.1):
    return n.SmoothIntersection(*children, k=k)


def smooth_difference(*children, k=0.1):
    return n.SmoothDifference(*children, k=k)


def menger(level=3, size=2.0):
    return n.Menger(level=level, size=size)


def sierpinski(level=4, size=1.0):
    return n.Sierpinski(level=level, size=size)


def mandelbulb(power=8.0, iterations=8):
    return n.Mandelbulb(power=power, iterations=iterations)


def displace(child, **fbm):
    return n.Displace(child, **fbm)
