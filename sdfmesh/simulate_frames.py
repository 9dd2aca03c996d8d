"""Pictures of a simulation: the scene with its spheres, sphere-traced frame by frame."""

from __future__ import annotations

import numpy as np

from .nodes import Node, Sphere, Translate, Union
from .progress import QUIET, Progress
from .scene import Scene, as_scene
from .simulate import Trajectory


def with_balls(root: Node, position: np.ndarray, radius: np.ndarray) -> Node:
    """The scene with a sphere at each position: the shape each frame is traced with.  Only
    the structure is in the OpenCL source, so every frame reuses one compiled program."""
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

    scene = as_scene(scene)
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
