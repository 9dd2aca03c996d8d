"""Sphere-steps per second on examples/menger.toml, with and without ball-ball collisions,
with the spheres packed into the kernel's packets by place (simulate.spatial_order, what
sdfmesh does) and in their own order, runs interleaved from the same settled state.

    python benchmarks/bench_simulate.py            # 1k, 10k, 100k spheres
    python benchmarks/bench_simulate.py --counts 1000 5000 --runs 5
    python benchmarks/bench_simulate.py --scene examples/rock.toml --counts 10000

The spheres start at random points outside the solid in the sponge's bounds (grown by 20%),
sized so that they fill 5% of that box whatever their number, and run for --settle steps
first, so that the timed steps see the same mix of falling, bouncing and resting spheres at
every count (resting ones take the most work: a normal every sub-step).  Prints a Markdown table (median of --runs timings of --steps steps
each) and writes it to benchmarks/results/simulate.md.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import sdfmesh
from sdfmesh.runtime import default_runtime
import numpy as np

from sdfmesh import simulate
from sdfmesh.simulate import Balls, SimulationSettings, Simulator

ROOT = Path(__file__).resolve().parent.parent


def scatter(root, count: int, seed: int = 1, fill: float = 0.05) -> Balls:
    lo, hi = (np.asarray(b, dtype=float) * 1.2 for b in root.bounds())
    radius = (fill * np.prod(hi - lo) / count / (4 / 3 * np.pi)) ** (1 / 3)
    rng = np.random.default_rng(seed)
    points = np.zeros((0, 3))
    while len(points) < count:
        p = rng.uniform(lo, hi, (2 * count, 3))
        points = np.vstack([points, p[root.reference(p) > radius]])
    return Balls.at_rest(points[:count], radius)


# How spheres are packed 16 to a kernel packet (simulate._Packed asks spatial_order).
PACKINGS = {"by place": simulate.spatial_order, "own order": lambda p: np.arange(len(p))}


def measure(scene, count: int, collisions: bool, steps: int, runs: int, settle: int) -> list[dict]:
    settings = SimulationSettings(ball_collisions=collisions)
    sim = Simulator(scene, settings)
    balls = scatter(scene.root, count)
    sim.advance(balls, settle)
    seconds = {name: [] for name in PACKINGS}
    try:
        for _ in range(runs):
            for name, order in PACKINGS.items():  # interleaved, each from the settled state
                simulate.spatial_order = order
                moved = balls.copy()
                start = time.perf_counter()
                sim.advance(moved, steps)
                seconds[name].append(time.perf_counter() - start)
    finally:
        simulate.spatial_order = PACKINGS["by place"]
    rows = []
    for name, times in seconds.items():
        median = statistics.median(times)
        rows.append({"count": count, "radius": float(balls.radius[0]), "collisions": collisions,
                     "packing": name, "rate": count * steps / median,
                     "ms_per_step": 1000 * median / steps})
    return rows


def table(rows, device: str, scene_name: str, steps: int, runs: int) -> str:
    lines = [f"Sphere-steps per second, {scene_name}, on {device}; median of {runs} runs of "
             f"{steps} steps (dt 1/240 s), spheres filling 5% of the bounds, after settling.", "",
             "| spheres | radius | ball-ball collisions | packets | sphere-steps/s | ms per step |",
             "|--------:|-------:|:--------------------:|:--------|---------------:|------------:|"]
    for r in rows:
        lines.append(f"| {r['count']:,} | {r['radius']:.3g} | {'on' if r['collisions'] else 'off'} | "
                     f"{r['packing']} | {r['rate']:,.0f} | {r['ms_per_step']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default=str(ROOT / "examples" / "menger.toml"))
    p.add_argument("--counts", type=int, nargs="+", default=[1000, 10000, 100000])
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--settle", type=int, default=60, help="steps run before timing (default 60)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "simulate.md"))
    args = p.parse_args(argv)
    scene = sdfmesh.load_scene(args.scene)
    rows = [row for n in args.counts for c in (False, True)
            for row in measure(scene, n, c, args.steps, args.runs, args.settle)]
    text = table(rows, default_runtime().info.label, Path(args.scene).name, args.steps, args.runs)
    print(text, end="")
    Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
