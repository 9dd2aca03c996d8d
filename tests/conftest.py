import numpy as np
import pytest

import sdfmesh
from sdfmesh import nodes as n


def catalogue():
    """One or more instances of every node type, with non-trivial parameters."""
    sph, bx = n.Sphere(radius=0.8), n.Box(size=(1.2, 0.8, 1.0), round=0.1)
    return {
        "sphere": sph,
        "box": bx,
        "torus": n.Torus(major_radius=0.8, minor_radius=0.25),
        "cylinder": n.Cylinder(radius=0.5, height=1.4),
        "plane": n.Plane(normal=(1.0, 2.0, -0.5), offset=0.1),
        "union": n.Union(sph, bx.translate((0.6, 0, 0))),
        "intersection": n.Intersection(sph, bx),
        "difference": n.Difference(bx, sph.scale(0.8), n.Cylinder(radius=0.2, height=3)),
        "smooth_union": n.SmoothUnion(sph, bx.translate((0.7, 0.2, 0)), k=0.3),
        "smooth_intersection": n.SmoothIntersection(sph, bx, k=0.2),
        "smooth_difference": n.SmoothDifference(bx, sph.translate((0.5, 0.4, 0)), k=0.2),
        "translate": n.Translate(n.Torus(), offset=(0.3, -0.2, 0.1)),
        "rotate": n.Rotate(bx, axis=(1.0, 1.0, 0.3), degrees=37.0),
        "scale": n.Scale(n.Menger(level=2), factor=0.7),
        "menger": n.Menger(level=3, size=2.0),
        "sierpinski": n.Sierpinski(level=4, size=1.0),
        "mandelbulb": n.Mandelbulb(power=8.0, iterations=6),
        "displace": n.Displace(sph, octaves=4, amplitude=0.15, frequency=2.0, hurst=0.8, seed=3),
        "offset": n.Offset(n.Box(size=(1.0, 0.6, 0.8)), distance=0.15),
        "displace_warp": n.Displace(sph, octaves=3, amplitude=0.1, frequency=1.5, seed=9, warp=0.6),
    }


@pytest.fixture(scope="session")
def nodes_by_name():
    return catalogue()


def sample_box(node, count, rng, grow=0.3):
    lo, hi = node.bounds()
    lo = np.where(np.isfinite(lo), lo, -1.5) - grow
    hi = np.where(np.isfinite(hi), hi, 1.5) + grow
    return rng.uniform(lo, hi, (count, 3))


@pytest.fixture
def rng():
    return np.random.default_rng(20261214)


@pytest.fixture(scope="session")
def runtime():
    """The OpenCL runtime; a device test fails, never skips, when OpenCL is missing."""
    from sdfmesh.runtime import default_runtime

    return default_runtime()


@pytest.fixture
def mesh():
    """mesh(node, resolution) -> MeshResult, with manifold3d on."""
    def run(node, resolution, **kw):
        return sdfmesh.mesh_scene(node, resolution=resolution, **kw)
    return run
