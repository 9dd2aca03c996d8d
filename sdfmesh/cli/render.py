"""`sdfmesh render`: a sphere-traced preview image, its depth and normals, or an animation.

    sdfmesh render examples/menger.toml -o menger.png
    sdfmesh render examples/menger.toml -o menger.png --width 512 --height 512 \\
            --camera 3,2.5,3.5 --target 0,0,0 --fov 45 --depth depth.npy --normals normals.npy
    sdfmesh render examples/rock.toml -o spin.gif --frames 48

Each value comes from the flag, else the scene's [render] table, else the
defaults (a camera framing the solid: the scene's bounded parts, as a coarse
probe of the SDF finds them).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import numpy as np

from ..errors import SceneError, UsageError
from . import options

# flag destination -> RenderSettings field
SETTING_FLAGS = {
    "shadows": "shadows", "softness": "softness", "reflections": "reflection_depth",
    "reflectivity": "reflectivity", "ao": "ao", "texture": "texture", "supersample": "supersample",
    "time": "time", "max_steps": "max_steps",
}
VIEW_FLAGS = {"camera": "position", "target": "target", "up": "up", "fov": "fov",
              "width": "width", "height": "height"}


def add_parser(subparsers) -> argparse.ArgumentParser:
    r = subparsers.add_parser("render", help="sphere-trace a preview image (or animation) of a scene")
    r.add_argument("scene", help=options.SCENE_HELP)
    r.add_argument("-o", "--output", required=True,
                   help="image file: .png or .gif; with --frames N a .png becomes NAME-0000.png, ...")
    r.add_argument("--width", type=int, help="image width in pixels (default 800)")
    r.add_argument("--height", type=int, help="image height in pixels (default 600)")
    r.add_argument("--camera", metavar="X,Y,Z",
                   help="camera position (default: one that frames the solid, without "
                        "unbounded planes); "
                        "write --camera=-3,2,1 when the first number is negative")
    r.add_argument("--target", metavar="X,Y,Z", help="point looked at (default: the solid's centre)")
    r.add_argument("--up", metavar="X,Y,Z", help="the direction shown upward (default 0,1,0)")
    r.add_argument("--fov", type=float, help="vertical field of view in degrees (default 45)")
    r.add_argument("--depth", metavar="F.npy",
                   help="write the distance along each ray (float32, NaN where nothing was hit)")
    r.add_argument("--normals", metavar="F.npy", help="write the unit normals (float32, H x W x 3)")
    r.add_argument("--frames", type=int, default=1,
                   help="an animation of N frames: colour over time and a turntable orbit")
    r.add_argument("--fps", type=float, default=12.0, help="animation frames per second (default 12)")
    r.add_argument("--no-orbit", dest="orbit", action="store_false",
                   help="keep the camera still in an animation (only the colour changes)")
    r.add_argument("--shadows", choices=("none", "hard", "soft"), help="shadow mode (default hard)")
    r.add_argument("--softness", type=float, help="soft shadow sharpness k (default 12)")
    r.add_argument("--reflections", type=int, metavar="N", help="reflection depth in bounces (default 0)")
    r.add_argument("--reflectivity", type=float, metavar="K",
                   help="share of light each surface reflects, 0..1 (default 0.3)")
    r.add_argument("--ao", action="store_true", default=None, help="ambient occlusion")
    r.add_argument("--texture", type=float, metavar="S",
                   help="strength 0..1 of an fBM texture on the lighting (default 0: off)")
    r.add_argument("--supersample", type=int, metavar="N", help="N x N samples per pixel (default 1)")
    r.add_argument("--time", type=float, help="time of the colour cycle (default: a fixed colour)")
    r.add_argument("--max-steps", type=int, help="sphere-tracing step limit per ray (default 256)")
    options.add_set(r, example="--set sdf.level=2 or --set render.ao=true")
    options.add_quiet(r)
    return r


def parse_vec3(text: str, flag: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(np.isfinite(values)):
        raise UsageError(f"{flag}: must be three numbers x,y,z, got {text!r}")
    return values


def _flag_check(check, value, flag):
    """Run a settings check, naming the flag instead of the scene field."""
    try:
        return check(value, flag)
    except SceneError as e:
        raise UsageError(str(e)) from None


def _view_from_flags(args) -> dict:
    from ..camera import check_count
    from ..render import MAX_SIDE

    view = {}
    for dest, name in VIEW_FLAGS.items():
        value = getattr(args, dest)
        if value is None:
            continue
        flag = f"--{dest}"
        if name in ("position", "target", "up"):
            view[name] = parse_vec3(value, flag)
        elif name == "fov":
            if not 0 < value < 180:
                raise UsageError(f"--fov: must be between 0 and 180 degrees, got {value:g}")
            view[name] = value
        else:
            view[name] = _flag_check(lambda v, p: check_count(v, p, high=MAX_SIDE), value, flag)
    return view


def _settings_from_flags(args, settings):
    from ..render import _CHECKS

    changes = {}
    for dest, name in SETTING_FLAGS.items():
        value = getattr(args, dest)
        if value is not None:
            changes[name] = _flag_check(_CHECKS[name], value, "--" + dest.replace("_", "-"))
    return replace(settings, **changes)


def _check_outputs(args):
    from ..export import check_output_path
    from ..render import IMAGE_FORMATS

    out = check_output_path(args.output, IMAGE_FORMATS)
    for flag in ("depth", "normals"):
        path = getattr(args, flag)
        if path:
            check_output_path(path, {".npy": "npy"})
    return out


def run(args) -> int:
    from ..render import (Renderer, check_image_memory, make_camera, settings_from_table,
                         view_from_table)
    from ..scene import load_scene

    if args.frames < 1:
        raise UsageError(f"--frames: must be >= 1, got {args.frames}")
    if not args.fps > 0:
        raise UsageError(f"--fps: must be > 0, got {args.fps:g}")
    view = _view_from_flags(args)
    out = _check_outputs(args)  # refuse a bad path before the work, not after
    scene = load_scene(args.scene, args.set)
    settings = _settings_from_flags(args, settings_from_table(scene.render))
    camera = make_camera(scene.root, {**view_from_table(scene.render), **view})
    kept = 3 + (4 if args.depth else 0) + (12 if args.normals else 0)  # bytes kept per pixel per frame
    check_image_memory(camera.width, camera.height, frames=args.frames, per_frame_pixel=kept)
    renderer = Renderer(scene.root)
    if args.frames == 1:
        result = renderer.render(camera, settings)
        summary = _write_single(args, out, result)
        first = result
    else:
        first, summary = _write_animation(args, out, renderer, camera, settings)
    if first.camera_inside:
        print(f"sdfmesh: warning: the camera {_vec(camera.position)} is inside the solid (SDF "
              f"{first.camera_distance:.4g}); the solid around it is cut away", file=sys.stderr)
    if not args.quiet:
        print(summary)
    return 0


def _write_single(args, out, result) -> str:
    from ..render import write_gif, write_png

    if out.suffix.lower() == ".gif":
        write_gif(out, [result.rgb], args.fps)
    else:
        write_png(out, result.rgb)
    extra = _write_arrays(args, result.depth, result.normals)
    return (f"wrote {out}: {result.camera.width}x{result.camera.height}, {_counts(result)}, "
            f"{result.seconds:.2f} s{extra}")


def _write_arrays(args, depth, normals) -> str:
    from ..render import write_npy

    written = []
    if args.depth:
        written.append(str(write_npy(args.depth, depth)))
    if args.normals:
        written.append(str(write_npy(args.normals, normals)))
    return f"; also {', '.join(written)}" if written else ""


def _write_animation(args, out, renderer, camera, settings):
    from ..progress import Progress
    from ..render import turntable, write_gif, write_png_frames

    progress = Progress(enabled=False if args.quiet else None)
    progress.stage("render")
    frames, depths, normals = [], [], []
    first, seconds = None, 0.0
    for k, result in enumerate(turntable(renderer, camera, settings, args.frames, args.fps,
                                         args.orbit)):
        first = first or result
        seconds += result.seconds
        frames.append(result.rgb)
        if args.depth:
            depths.append(result.depth)
        if args.normals:
            normals.append(result.normals)
        progress.update(k + 1, args.frames)
    progress.done()
    if out.suffix.lower() == ".gif":
        where = str(write_gif(out, frames, args.fps))
    else:
        paths = write_png_frames(out, frames)
        where = f"{paths[0]} .. {paths[-1].name}"
    extra = _write_arrays(args, np.stack(depths) if depths else None,
                          np.stack(normals) if normals else None)
    summary = (f"wrote {where}: {args.frames} frames of {camera.width}x{camera.height} at "
               f"{args.fps:g} fps, first frame {_counts(first)}, {seconds:.2f} s{extra}")
    return first, summary


def _counts(result) -> str:
    return (f"{result.hits:,} hits, {result.misses:,} misses, "
            f"{result.out_of_steps:,} out of steps")


def _vec(v) -> str:
    return "(" + ", ".join(f"{x:.4g}" for x in v) + ")"
