"""sdfmesh: signed-distance fractals to closed, checked meshes, on OpenCL.

    import sdfmesh
    scene = sdfmesh.load_scene("examples/menger.toml")
    result = sdfmesh.mesh_scene(scene, resolution=256)
    result.write("menger.glb")

or with the DSL:  sdfmesh.mesh_scene(sdfmesh.menger(level=3) - sdfmesh.sphere(0.4))
"""

__version__ = "0.1.0"

from .dsl import (box, cylinder, difference, displace, intersection, mandelbulb, menger, plane,
                  sierpinski, smooth_difference, smooth_intersection, smooth_union, sphere, torus,
                  union)
from .errors import (DeviceError, NonFiniteError, NothingToMesh, SceneError, SdfmeshError,
                     UsageError, ValidationError)
from .nodes import NODE_TYPES, Node
from .pipeline import MeshResult, mesh_scene
from .grid import Grid
from .sampling import Evaluator
from .scene import Scene, load_scene, scene_from_table
from .validate import MeshCheck, check_mesh

__all__ = [
    "box", "cylinder", "difference", "displace", "intersection", "mandelbulb", "menger", "plane",
    "sierpinski", "smooth_difference", "smooth_intersection", "smooth_union", "sphere", "torus",
    "union", "DeviceError", "NonFiniteError", "NothingToMesh", "SceneError", "SdfmeshError",
    "UsageError", "ValidationError", "NODE_TYPES", "Node", "MeshResult", "mesh_scene", "Evaluator",
    "Grid", "Scene", "load_scene", "scene_from_table", "MeshCheck", "check_mesh", "__version__",
]
