"""How many march steps the sphere tracer's primary rays take, and how well its lanes are used.

    python benchmarks/bench_steps.py [--scenes rock,mandelbulb]

A ray's steps are the least `max_steps` with which it finishes (it hits or misses instead
of running out of steps); the tracer marches a 4x4 tile of rays as one 16-lane vector, so a
tile costs as many steps as its slowest ray, and lane use is the rays' steps over 16 times
their tiles' slowest.  Each scene is rendered once per `max_steps` value tried (primary rays
only, no shadows), so this counts and does not time; the CPU milliseconds of a full-steps
frame are given beside it, to turn steps into a cost per step.  Prints a Markdown table and
writes it to benchmarks/results/steps.md.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from sdfmesh.render import (STATUS_HIT, STATUS_OUT_OF_STEPS, Renderer, make_camera,
                            settings_from_table, view_from_table)
from sdfmesh.scene import load_scene

ROOT = Path(__file__).resolve().parent.parent
SCENES = [("fBM rock", "rock.toml", 512, 512),
          ("Mandelbulb", "mandelbulb.toml", 640, 480),
          ("Menger sponge, level 3", "menger.toml", 640, 480)]
TILE = 4
# max_steps values tried: every one up to 64, then coarser (a ray's count is rounded up).
LIMITS = list(range(1, 65)) + list(range(68, 200, 4)) + list(range(220, 2001, 20))


def steps_per_ray(renderer, camera, settings) -> np.ndarray:
    """(H, W) the least max_steps with which each ray finishes."""
    need = np.full((camera.height, camera.width), -1)
    for limit in LIMITS:
        status = renderer.render(camera, replace(settings, max_steps=limit)).status
        finished = ((status & 3) != STATUS_OUT_OF_STEPS) & (need < 0)
        need[finished] = limit
        if (need >= 0).all():
            break
    need[need < 0] = LIMITS[-1]
    return need


def lane_use(need: np.ndarray) -> float:
    h, w = (need.shape[0] // TILE) * TILE, (need.shape[1] // TILE) * TILE
    tiles = need[:h, :w].reshape(h // TILE, TILE, w // TILE, TILE).swapaxes(1, 2)
    tiles = tiles.reshape(-1, TILE * TILE)
    return float(tiles.sum() / (TILE * TILE * tiles.max(axis=1).sum()))


def frame_cpu_ms(renderer, camera, settings, runs=3) -> float:
    times = []
    for _ in range(runs):
        start = time.process_time()
        renderer.render(camera, settings)
        times.append(time.process_time() - start)
    return 1000 * float(np.median(times))


def main(argv=None) -> str:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", help="comma-separated scene labels' first words (default: all)")
    args = p.parse_args(argv)
    lines = ["Primary rays only (no shadows): steps per ray, the least max_steps with which it "
             "finishes; lane use, the rays' steps over 16 times their 4x4 tiles' slowest; "
             "CPU ms, a full frame (median of 3).", "",
             "| scene | size | rays that hit | steps a hit: mean, median, 99th pct | "
             "steps a miss: mean | lane use | CPU ms a frame | frame CPU ns over its steps |",
             "|---|---|---|---|---|---|---|---|"]
    for label, file, width, height in SCENES:
        if args.scenes and label.split()[0].lower() not in args.scenes.lower().split(","):
            continue
        scene = load_scene(ROOT / "examples" / file)
        renderer = Renderer(scene.root)
        camera = make_camera(scene.root, {**view_from_table(scene.render), "width": width,
                                          "height": height})
        settings = replace(settings_from_table(scene.render), shadows="none", ao=False,
                           reflection_depth=0)
        full = renderer.render(camera, settings)  # (also builds the program)
        hit = (full.status & 3) == STATUS_HIT
        need = steps_per_ray(renderer, camera, settings)
        cpu = frame_cpu_ms(renderer, camera, settings)
        per_step = 1e6 * cpu / need.sum()
        lines.append(f"| {label} (L = {renderer.lipschitz:.3g}) | {width}x{height} | "
                     f"{hit.mean():.0%} | {need[hit].mean():.1f}, {np.median(need[hit]):.0f}, "
                     f"{np.percentile(need[hit], 99):.0f} | {need[~hit].mean():.1f} | "
                     f"{lane_use(need):.0%} | {cpu:.0f} | {per_step:.0f} |")
        print(lines[-1], flush=True)
    table = "\n".join(lines) + "\n"
    out = ROOT / "benchmarks" / "results" / "steps.md"
    out.write_text(table)
    print(table, end="")
    return table


if __name__ == "__main__":
    main()
