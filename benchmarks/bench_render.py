"""Frames per second of the sphere tracer at 512 x 512.

    python benchmarks/bench_render.py [--runs 7] [--size 512]

Three lighting setups for the Menger sponge (level 4) and the fBM rock; each
figure is the median of several timed frames after one warm-up frame (which
also builds the program).  The frame time is the whole render() call: packing
the settings, the kernel, and reading back image, depth, normals and status.
Prints a Markdown table and writes it to benchmarks/results/render.md.
"""

from __future__ import annotations

import argparse
import statistics
from dataclasses import replace
from pathlib import Path

from sdfmesh.render import Renderer, make_camera, settings_from_table, view_from_table
from sdfmesh.scene import load_scene

ROOT = Path(__file__).resolve().parent.parent
SCENES = [("Menger sponge, level 4", "menger.toml", ["sdf.level=4"]),
          ("fBM rock", "rock.toml", [])]
SETUPS = [("primary rays (normals, Phong)", dict(shadows="none", ao=False, reflection_depth=0)),
          ("+ hard shadows", dict(shadows="hard", ao=False, reflection_depth=0)),
          ("+ soft shadows, AO, 1 reflection", dict(shadows="soft", ao=True, reflection_depth=1))]


def frames_per_second(renderer, camera, settings, runs: int) -> float:
    renderer.render(camera, settings)  # warm-up
    times = [renderer.render(camera, settings).seconds for _ in range(runs)]
    return 1.0 / statistics.median(times)


def main(argv=None) -> str:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=7, help="timed frames per figure (median)")
    p.add_argument("--size", type=int, default=512, help="image width and height")
    args = p.parse_args(argv)
    rows = []
    device = None
    for label, file, overrides in SCENES:
        scene = load_scene(ROOT / "examples" / file, overrides)
        renderer = Renderer(scene.root)
        device = renderer.runtime.info.label
        camera = make_camera(scene.root, {**view_from_table(scene.render), "width": args.size,
                                          "height": args.size})
        base = settings_from_table(scene.render)
        fps = [frames_per_second(renderer, camera, replace(base, **setup), args.runs)
               for _, setup in SETUPS]
        rows.append((f"{label} (L = {renderer.lipschitz:.3g})", fps))
    header = "| scene | " + " | ".join(name for name, _ in SETUPS) + " |"
    lines = [f"Sphere tracing at {args.size}x{args.size}, frames per second (median of {args.runs}), "
             f"on {device}.", "", header, "|" + "---|" * (len(SETUPS) + 1)]
    lines += [f"| {label} | " + " | ".join(f"{v:.1f}" for v in fps) + " |" for label, fps in rows]
    table = "\n".join(lines) + "\n"
    out = ROOT / "benchmarks" / "results" / "render.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(table)
    print(table, end="")
    return table


if __name__ == "__main__":
    main()
