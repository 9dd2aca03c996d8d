"""Frames per second of the sphere tracer, old stepping against new, side by side.

    python benchmarks/bench_render.py [--runs 5] [--baseline GIT_REF]

Each scene at its size, under each lighting setup, is rendered by the variants in
turn, frame after frame (the camera turning 3 degrees a frame), so that a busy
machine slows them alike; each figure is the median of --runs frames after one
warm-up frame (which also builds the program).  The frame time is the whole
render() call: packing the settings, the kernel, and reading back image, depth,
normals and status.  Variants:

* `d / L`: stepping="lipschitz", the plain sphere tracer (every step f / L);
* `bounds`: stepping="bounds", the default (steps by the scene's stand-in far from a
  displaced surface, over-relaxed and checked steps);
* with --baseline REF, also the kernels (kernels/*.cl) of that git commit, read with
  `git show`, driven by this checkout's Python: the tracer and node code as they were.

Prints a Markdown table and writes it to benchmarks/results/render.md.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from sdfmesh import codegen, render
from sdfmesh.kernels import read_kernel
from sdfmesh.render import Renderer, make_camera, settings_from_table, view_from_table
from sdfmesh.runtime import launch
from sdfmesh.scene import load_scene

ROOT = Path(__file__).resolve().parent.parent
SCENES = [("Menger sponge, level 4", "menger.toml", ["sdf.level=4"], 512, 512),
          ("Menger sponge, level 3", "menger.toml", [], 640, 480),
          ("fBM rock", "rock.toml", [], 512, 512),
          ("Mandelbulb", "mandelbulb.toml", [], 640, 480)]
SETUPS = [("primary rays", dict(shadows="none", ao=False, reflection_depth=0)),
          ("+ hard shadows", dict(shadows="hard", ao=False, reflection_depth=0)),
          ("+ soft shadows, AO, 1 reflection", dict(shadows="soft", ao=True, reflection_depth=1))]


class BaselineRenderer(Renderer):
    """This checkout's Renderer over another commit's kernels (render.cl and the node
    files), for a before/after in one process.  A file the commit did not have is
    empty: its kernels call nothing in it.  Kernels of before the stand-in and the
    cones (441b3c0) take neither argument and read only the settings they knew
    (those come first, in the same order): they are driven as the plain d / L tracer."""

    def __init__(self, root, ref: str):
        sources = {}

        def old_kernel(name: str) -> str:
            if name not in sources:
                shown = subprocess.run(["git", "-C", str(ROOT), "show", f"{ref}:kernels/{name}"],
                                       capture_output=True, text=True)
                sources[name] = shown.stdout if shown.returncode == 0 else ""
            return sources[name]

        self.cones_era = "t_free" in old_kernel("render.cl")  # the current kernel arguments
        saved = codegen.read_kernel, render.read_kernel
        codegen.read_kernel = render.read_kernel = old_kernel
        try:
            super().__init__(root, stepping="bounds" if self.cones_era else "lipschitz")
        finally:
            codegen.read_kernel, render.read_kernel = saved

    def _run(self, out, s, i, lights, global_size):
        if self.cones_era:
            return super()._run(out, s, i, lights, global_size)
        cl, ctx, queue = self.runtime.cl, self.runtime.context, self.runtime.queue
        names = ("rgb", "depth", "normals", "status")
        bufs = [cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, out[n].nbytes) for n in names]
        inputs = [self._input(s), self._input(i), self._input(lights)]  # held until finish()
        self._kernel.set_args(*bufs, self._params, *inputs)
        launch(queue, self._kernel, global_size)
        for n, b in zip(names, bufs):
            cl.enqueue_copy(queue, out[n], b)
        queue.finish()


def time_variants(renderers: dict, camera, settings, runs: int) -> tuple[dict, dict]:
    """Median wall seconds and CPU seconds (all of the process's threads, PoCL's
    included) per frame of each renderer, frames interleaved.  On a shared machine
    the CPU time is the steadier of the two: other work lengthens a frame's wall time
    but not the CPU time it needs (not quite: it still costs caches and turbo)."""
    for r in renderers.values():
        r.render(camera, settings)  # warm-up
    wall, cpu = {k: [] for k in renderers}, {k: [] for k in renderers}
    for k in range(runs):
        cam = camera.orbit(3.0 * k)
        for name, r in renderers.items():
            start = time.process_time()
            wall[name].append(r.render(cam, settings).seconds)
            cpu[name].append(time.process_time() - start)
    return ({k: statistics.median(v) for k, v in wall.items()},
            {k: statistics.median(v) for k, v in cpu.items()})


def main(argv=None) -> str:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=5, help="timed frames per figure (median)")
    p.add_argument("--baseline", metavar="GIT_REF", help="also time the kernels of this commit")
    p.add_argument("--scenes", help="comma-separated scene labels' first words (default: all)")
    args = p.parse_args(argv)
    rows, device = [], None
    load_before = os.getloadavg()[0]
    variants = ([f"kernels of {args.baseline}"] if args.baseline else []) + ["d / L", "bounds"]
    for label, file, overrides, width, height in SCENES:
        if args.scenes and label.split()[0].lower() not in args.scenes.lower().split(","):
            continue
        scene = load_scene(ROOT / "examples" / file, overrides)
        renderers = {}
        if args.baseline:
            renderers[variants[0]] = BaselineRenderer(scene.root, args.baseline)
        renderers["d / L"] = Renderer(scene.root, stepping="lipschitz")
        renderers["bounds"] = Renderer(scene.root)
        device = renderers["bounds"].runtime.info.label
        camera = make_camera(scene.root, {**view_from_table(scene.render), "width": width,
                                          "height": height})
        base = settings_from_table(scene.render)
        for setup, values in SETUPS:
            wall, cpu = time_variants(renderers, camera, replace(base, **values), args.runs)
            first = variants[0]
            rows.append((f"{label} (L = {renderers['bounds'].lipschitz:.3g})", f"{width}x{height}",
                         setup, [1 / wall[v] for v in variants], [1000 * cpu[v] for v in variants],
                         wall[first] / wall["bounds"], cpu[first] / cpu["bounds"]))
            print(rows[-1], flush=True)
    header = ("| scene | size | lighting | " + " | ".join(f"{v} fps" for v in variants)
              + " | " + " | ".join(f"{v} CPU ms" for v in variants)
              + f" | speed-up over {variants[0]}: wall, CPU |")
    lines = [f"Sphere tracing, frames per second (wall) and CPU milliseconds per frame (both "
             f"cores together), median of {args.runs} interleaved frames, on {device}; "
             f"1-minute load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after "
             f"(on {os.cpu_count()} cores: other work slows the wall times).", "",
             header, "|" + "---|" * (2 * len(variants) + 4)]
    lines += [f"| {label} | {size} | {setup} | " + " | ".join(f"{v:.1f}" for v in fps) + " | "
              + " | ".join(f"{v:.0f}" for v in ms) + f" | {rw:.2f}x, {rc:.2f}x |"
              for label, size, setup, fps, ms, rw, rc in rows]
    table = "\n".join(lines) + "\n"
    out = ROOT / "benchmarks" / "results" / "render.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(table)
    print(table, end="")
    return table


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
