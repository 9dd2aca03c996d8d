"""`sdfmesh simulate`: drop spheres onto a scene; write the motion and/or a GIF of it.

    sdfmesh simulate examples/menger.toml --balls 200 --seconds 4 -o drop.gif
    sdfmesh simulate examples/menger.toml --balls 200 --seconds 4 --trajectory drop.npz
"""

from __future__ import annotations

import argparse
from pathlib import Path

from .. import checks
from ..errors import UsageError
from ..memory import MemoryBudgetExceeded
from . import options


def add_parser(subparsers) -> argparse.ArgumentParser:
    s = subparsers.add_parser("simulate", help="drop spheres onto a scene: trajectories (.npz) "
                                               "and/or a sphere-traced GIF")
    s.add_argument("scene", help=options.SCENE_HELP)
    s.add_argument("--balls", type=int, default=200, help="number of spheres (default 200)")
    s.add_argument("--seconds", type=float, default=4.0, help="simulated time (default 4)")
    s.add_argument("--trajectory", metavar="F.npz",
                   help="write time (T,), position and velocity (T, N, 3), radius and mass (N,)")
    s.add_argument("-o", "--output", metavar="F.gif", help="write a sphere-traced GIF of the drop")
    s.add_argument("--restitution", type=float, default=0.5,
                   help="share of the normal speed kept in a bounce, 0..1 (default 0.5)")
    s.add_argument("--friction", type=float, default=0.3, help="Coulomb friction, >= 0 (default 0.3)")
    s.add_argument("--dt", type=float, default=1 / 240, help="time step in seconds (default 1/240)")
    s.add_argument("--seed", type=int, default=0, help="seed of the starting positions (default 0)")
    s.add_argument("--radius", type=float,
                   help="sphere radius (default: 2.5%% of the scene's width)")
    s.add_argument("--fps", type=float, default=24.0,
                   help="frames recorded per second, in the trajectory and the GIF (default 24)")
    s.add_argument("--width", type=int, default=480, help="GIF width in pixels (default 480)")
    s.add_argument("--height", type=int, default=360, help="GIF height in pixels (default 360)")
    s.add_argument("--no-ball-collisions", action="store_true",
                   help="spheres pass through one another (faster)")
    options.add_set(s)
    options.add_quiet(s)
    return s


def check_args(args):
    """Refuse bad flags with their names, before any work."""
    checks.number(args.balls, "--balls", low=1)
    checks.number(args.seconds, "--seconds", low=0, low_open=True)
    checks.number(args.dt, "--dt", low=0, low_open=True)
    checks.number(args.friction, "--friction", low=0)
    if args.radius is not None:
        checks.number(args.radius, "--radius", low=0, low_open=True)
    checks.number(args.fps, "--fps", low=0, low_open=True)
    checks.number(args.restitution, "--restitution", low=0, high=1)
    if args.dt > args.seconds:
        raise UsageError(f"--dt: must be <= --seconds ({args.seconds:g}), got {args.dt:g}")
    checks.number(args.width, "--width", low=1)
    checks.number(args.height, "--height", low=1)
    if not args.trajectory and not args.output:
        raise UsageError("nothing to write: give --trajectory F.npz and/or -o F.gif")
    from ..simulate import RecordingTooLong, check_trajectory_fits

    # The recording is held in memory (the GIF is drawn from it too): refuse it before
    # the scene is even read, as the drop refuses too many --balls.
    try:
        check_trajectory_fits(args.seconds, args.dt, record_every(args.fps, args.dt), args.balls)
    except RecordingTooLong as e:
        raise MemoryBudgetExceeded(e.worded(
            f"--seconds {args.seconds:g}", f"--seconds {e.longest:g} or less at this --fps and --dt",
            "fewer --balls")) from None
    from ..export import check_output_path

    if args.trajectory:
        check_output_path(args.trajectory, {".npz": "npz"})
    if args.output:
        check_output_path(args.output, {".gif": "gif"})


def record_every(fps: float, dt: float) -> int:
    return max(1, round(1 / (fps * dt)))


def run(args) -> int:
    from ..progress import Progress
    from ..scene import load_scene
    from ..simulate import SimulationSettings, drop, simulate
    from ..simulate_frames import render_frames

    check_args(args)
    scene = load_scene(args.scene, args.set)
    settings = SimulationSettings(restitution=args.restitution, friction=args.friction, dt=args.dt,
                                  ball_collisions=not args.no_ball_collisions)
    balls = drop(scene, args.balls, seed=args.seed, radius=args.radius)
    progress = Progress(enabled=False if args.quiet else None)
    every = record_every(args.fps, args.dt)
    track = simulate(scene, balls, args.seconds, settings, record_every=every, progress=progress)
    written = []
    if args.trajectory:
        track.save(args.trajectory)
        written.append(f"{args.trajectory} ({len(track.time)} frames)")
    if args.output:
        from ..render import write_gif

        frames = render_frames(scene, track, args.width, args.height, progress)
        write_gif(args.output, frames, fps=1 / (every * args.dt))
        written.append(f"{args.output} ({len(frames)} frames, {args.width}x{args.height})")
    if not args.quiet:
        print(f"wrote {' and '.join(written)}: {args.balls:,} spheres of radius "
              f"{float(track.radius[0]):.4g}, {track.time[-1]:.3g} s in steps of {args.dt:.4g} s"
              f" from {Path(args.scene).name}")
    return 0
