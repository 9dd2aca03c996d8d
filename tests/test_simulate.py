"""Spheres against the scene and each other: analytic answers and invariants."""

import math

import numpy as np
import pytest

import sdfmesh
from sdfmesh.errors import UsageError
from sdfmesh.simulate import (Balls, SimulationSettings, Simulator, Trajectory, collide_balls, drop,
                              energy, momentum, simulate, step, touching_pairs)

pytestmark = pytest.mark.device

G = 9.81
R = 0.1


def one_ball(position, velocity=(0, 0, 0), radius=R, mass=1.0):
    return Balls([position], [velocity], [radius], [mass])


def first_apex_after_bounce(track: Trajectory, floor: float) -> float:
    """Height of the sphere's bottom above `floor` at its highest after the first bounce."""
    vy = track.velocity[:, 0, 1]
    bounced = np.flatnonzero(vy > 0)[0]
    falling_again = bounced + np.flatnonzero(vy[bounced:] <= 0)[0]
    bottom = track.position[:, 0, 1] - track.radius[0] - floor
    return float(bottom[bounced:falling_again + 1].max())


@pytest.mark.parametrize("restitution", [0.3, 0.6, 0.9])
@pytest.mark.parametrize("dt", [1 / 120, 1 / 480])
def test_a_dropped_ball_bounces_to_restitution_squared_times_its_height(restitution, dt):
    h = 1.0
    settings = SimulationSettings(restitution=restitution, friction=0.0, dt=dt, ball_collisions=False)
    track = simulate(sdfmesh.plane(), one_ball([0, R + h, 0]), 1.2 * math.sqrt(2 * h / G) *
                     (1 + restitution), settings)
    apex = first_apex_after_bounce(track, floor=0.0)
    # Semi-implicit Euler loses 0.5 g dt^2 of height per step: over the fall (scaled by e^2 at
    # the bounce) and the climb this is 0.5 e (1 + e) v dt, v = sqrt(2 g h).  Twice that, plus
    # the contact band (the bounce may start up to `tolerance` high) and the apex falling
    # between two recorded steps (g dt^2 / 8).
    v = math.sqrt(2 * G * h)
    allowed = restitution * (1 + restitution) * v * dt + settings.tolerance + G * dt ** 2 / 8
    assert abs(apex - restitution ** 2 * h) <= allowed


@pytest.mark.parametrize("surface, centre", [
    (sdfmesh.plane(), (0.3, R, -0.2)),
    (sdfmesh.box([2, 0.5, 2]), (0.1, 0.25 + R, 0.4)),
    (sdfmesh.menger(level=2), (-0.89, 1 + R, -0.89)),   # on a solid corner of the sponge's top
])
def test_a_ball_at_rest_on_a_surface_stays_at_rest(surface, centre):
    settings = SimulationSettings(restitution=0.5, friction=0.3, ball_collisions=False)
    start = one_ball(centre)
    track = simulate(surface, start, 2.0, settings)
    drift = np.abs(track.position[:, 0] - np.asarray(centre)).max()
    assert drift < 1e-5
    clearance = surface.reference(track.position[:, 0].astype(float)) - R
    assert clearance.min() > -1e-5


def incline(degrees):
    t = math.radians(degrees)
    return sdfmesh.plane(normal=(-math.sin(t), math.cos(t), 0.0)), t


def test_friction_holds_a_ball_on_a_slope_below_its_friction_angle():
    surface, t = incline(20)
    normal = np.array([-math.sin(t), math.cos(t), 0.0])
    centre = normal * R
    settings = SimulationSettings(friction=1.2 * math.tan(t), ball_collisions=False)
    track = simulate(surface, one_ball(centre), 1.0, settings)
    assert np.abs(track.position[:, 0] - centre).max() < 1e-5


def test_a_ball_slides_down_a_slope_with_the_coulomb_acceleration():
    surface, t = incline(30)
    normal = np.array([-math.sin(t), math.cos(t), 0.0])
    downhill = np.array([-math.cos(t), -math.sin(t), 0.0])
    mu, seconds, dt = 0.2, 1.0, 1 / 240
    settings = SimulationSettings(friction=mu, dt=dt, ball_collisions=False)
    track = simulate(surface, one_ball(normal * R), seconds, settings)
    a = G * (math.sin(t) - mu * math.cos(t))
    travelled = (track.position[-1, 0] - normal * R) @ downhill
    # Semi-implicit Euler runs ahead of 0.5 a t^2 by at most a t dt / 2.
    assert abs(travelled - 0.5 * a * seconds ** 2) <= a * seconds * dt
    assert abs((track.position[-1, 0] - normal * R) @ normal) < 1e-4  # stayed on the slope


@pytest.mark.parametrize("velocity", [(0, -2000, 0), (300, -1500, -200), (50, -400, 0)])
def test_a_very_fast_ball_does_not_pass_through_a_thin_slab(velocity):
    thickness = 0.01
    slab = sdfmesh.box([20, thickness, 20])
    settings = SimulationSettings(restitution=0.8, friction=0.0, dt=1 / 60, ball_collisions=False)
    start = one_ball([0, 1.0, 0], velocity)
    after = step(slab, start, settings.dt, settings)
    assert after.position[0, 1] >= thickness / 2 + R - settings.tolerance
    assert after.velocity[0, 1] > 0
    # It bounced: the normal speed came back times the restitution (plus the step's gravity).
    assert abs(after.velocity[0, 1] - 0.8 * -velocity[1]) <= 2 * G * settings.dt + 1e-3 * -velocity[1]


def test_a_very_fast_ball_does_not_pass_through_a_thin_wall_sideways():
    wall = sdfmesh.box([0.005, 10, 10])
    settings = SimulationSettings(restitution=1.0, friction=0.0, gravity=(0, 0, 0), dt=1 / 30,
                                  ball_collisions=False)
    after = step(wall, one_ball([-1.0, 0, 0], [5000, 0, 0]), settings.dt, settings)
    assert after.position[0, 0] <= -(0.0025 + R) + settings.tolerance
    assert after.velocity[0, 0] == pytest.approx(-5000, rel=1e-4)


def test_a_very_fast_ball_does_not_pass_through_a_thin_displaced_wall():
    """A displaced scene moves far spheres by its stand-in without the noise (scene_far:
    the box, less the noise's amplitude): a step too long there would jump the wall."""
    wall = sdfmesh.box([0.02, 10, 10]).displace(amplitude=0.004, frequency=3.0, octaves=3)
    settings = SimulationSettings(restitution=1.0, friction=0.0, gravity=(0, 0, 0), dt=1 / 30,
                                  ball_collisions=False)
    sim = Simulator(wall, settings)
    assert sim.far is not None
    after = sim.step(one_ball([-1.0, 0, 0], [5000, 0, 0]), settings.dt)
    assert after.position[0, 0] < 0
    assert wall.reference(after.position)[0] >= R - settings.tolerance
    assert after.velocity[0, 0] == pytest.approx(-5000, rel=1e-3)


def menger_with_floor():
    return sdfmesh.menger(level=2) | sdfmesh.plane(offset=-1.0)


def rock_with_floor():
    """The example rock: a displaced sphere, so the kernel moves spheres far from it by
    its stand-in without the noise (scene_far) and evaluates the noise only near it."""
    from pathlib import Path

    rock = sdfmesh.load_scene(Path(__file__).resolve().parent.parent / "examples" / "rock.toml")
    return rock.root | sdfmesh.plane(offset=-1.3)


# name: (the scene, the solid dropped on, how many spheres at least end resting: most roll
# off the round rock onto the floor, where they bounce on).
SCENES = {"menger": (menger_with_floor, lambda: sdfmesh.menger(level=2), 100),
          "rock": (rock_with_floor, lambda: rock_with_floor().children[0], 5)}


def tumbling_balls(count, seed, radius=0.05, above=None):
    balls = drop(above or sdfmesh.menger(level=2), count, seed=seed, radius=radius)
    balls.velocity[:] = np.random.default_rng(seed).normal(0, 2.0, balls.velocity.shape)
    return balls


def float32_energy_noise(balls: Balls, gravity) -> float:
    """What rounding positions and velocities to float32 can move the energy by."""
    scale = np.abs(balls.position).max() + 1
    speed = np.linalg.norm(balls.velocity, axis=1).max() + 1
    return 4 * 2.0 ** -23 * float(balls.mass.sum()) * (np.linalg.norm(gravity) * scale + speed ** 2)


@pytest.mark.parametrize("name", SCENES)
def test_energy_never_grows_against_the_scene(name):
    scene, solid = (make() for make in SCENES[name][:2])
    settings = SimulationSettings(restitution=0.9, friction=0.4, ball_collisions=False)
    balls = tumbling_balls(300, seed=5, above=solid)
    sim = Simulator(scene, settings)
    before = energy(balls, settings.gravity)
    for _ in range(300):
        sim.advance(balls, 1)
        now = energy(balls, settings.gravity)
        assert now <= before + float32_energy_noise(balls, settings.gravity)
        before = now


@pytest.mark.parametrize("name", SCENES)
def test_no_sphere_is_inside_the_solid_after_any_step(name):
    scene, solid = (make() for make in SCENES[name][:2])
    settings = SimulationSettings(restitution=0.6, friction=0.5, ball_collisions=True)
    balls = tumbling_balls(300, seed=11, above=solid)
    sim = Simulator(scene, settings)
    touched_solid = np.zeros(balls.count, bool)
    for _ in range(240):
        sim.advance(balls, 1)
        clearance = scene.reference(balls.position) - balls.radius
        assert clearance.min() > -1e-4, f"{np.count_nonzero(clearance < -1e-4)} spheres inside"
        touched_solid |= solid.reference(balls.position) < 2 * balls.radius  # within a radius
    # The test means something only if spheres did reach the solid (the sponge, or the
    # rock that a sphere reaches through its noise-free stand-in's steps) and the floor.
    assert np.count_nonzero(touched_solid) > 100
    assert np.count_nonzero(clearance < settings.tolerance) > SCENES[name][2]


def test_ball_collisions_separate_two_overlapping_balls_and_keep_the_centre_of_mass():
    balls = Balls([[0, 0, 0], [0.15, 0.02, 0]], [[0, 0, 0], [0, 0, 0]], [0.1, 0.1], [1.0, 3.0])
    centre = balls.mass @ balls.position / balls.mass.sum()
    collide_balls(balls, restitution=0.5)
    gap = np.linalg.norm(balls.position[1] - balls.position[0]) - 0.2
    assert abs(gap) < 1e-9
    assert np.allclose(balls.mass @ balls.position / balls.mass.sum(), centre, atol=1e-12)


@pytest.mark.parametrize("m1, m2, e", [(1.0, 1.0, 1.0), (1.0, 3.0, 1.0), (2.0, 1.0, 0.5)])
def test_a_head_on_collision_gives_the_textbook_velocities(m1, m2, e):
    u1, u2 = 2.0, -1.0
    balls = Balls([[0, 0, 0], [0.199, 0, 0]], [[u1, 0, 0], [u2, 0, 0]], [0.1, 0.1], [m1, m2])
    collide_balls(balls, restitution=e)
    v1 = (m1 * u1 + m2 * u2 + m2 * e * (u2 - u1)) / (m1 + m2)
    v2 = (m1 * u1 + m2 * u2 + m1 * e * (u1 - u2)) / (m1 + m2)
    assert balls.velocity[:, 0] == pytest.approx([v1, v2], abs=1e-12)


def crowd(count, seed):
    rng = np.random.default_rng(seed)
    radius = rng.uniform(0.03, 0.06, count)
    return Balls(rng.uniform(-0.5, 0.5, (count, 3)), rng.normal(0, 1, (count, 3)), radius,
                 rng.uniform(0.5, 2.0, count))


def test_ball_collisions_conserve_momentum_and_lose_energy_in_free_space():
    balls = crowd(400, seed=2)
    settings = SimulationSettings(gravity=(0, 0, 0), restitution=0.8, ball_collisions=True)
    far_away = sdfmesh.plane(offset=-100.0)
    sim = Simulator(far_away, settings)
    p0, e0 = momentum(balls), energy(balls, settings.gravity)
    for _ in range(20):
        sim.advance(balls, 1)
        e1 = energy(balls, settings.gravity)
        assert e1 <= e0 * (1 + 1e-6)
        e0 = e1
    assert np.allclose(momentum(balls), p0, rtol=0, atol=1e-5 * np.abs(balls.mass).sum())


def test_ball_collisions_untangle_a_crowd():
    balls = crowd(400, seed=3)
    balls.velocity[:] = 0
    settings = SimulationSettings(gravity=(0, 0, 0), ball_collisions=True)
    sim = Simulator(sdfmesh.plane(offset=-100.0), settings)
    sim.advance(balls, 30)
    i, j = touching_pairs(balls.position, balls.radius)
    overlap = balls.radius[i] + balls.radius[j] - np.linalg.norm(balls.position[i] - balls.position[j],
                                                                 axis=1)
    assert overlap.max(initial=0) < 0.01 * balls.radius.min()


def test_the_grid_finds_exactly_the_touching_pairs():
    balls = crowd(300, seed=4)
    i, j = touching_pairs(balls.position, balls.radius, reach=0.01)
    d = np.linalg.norm(balls.position[:, None] - balls.position[None], axis=2)
    gap = d - balls.radius[:, None] - balls.radius[None]
    want = {(a, b) for a, b in zip(*np.nonzero(gap < 0.01)) if a < b}
    assert set(zip(i.tolist(), j.tolist())) == want


def test_drop_places_balls_above_the_scene_apart_and_outside_the_solid():
    scene = sdfmesh.menger(level=3)
    balls = drop(scene, 500, seed=1)
    assert balls.count == 500
    assert (balls.position[:, 1] - balls.radius > scene.bounds()[1][1]).all()
    assert (scene.reference(balls.position) > balls.radius).all()
    assert len(touching_pairs(balls.position, balls.radius)[0]) == 0
    again = drop(scene, 500, seed=1)
    assert np.array_equal(again.position, balls.position)


def test_trajectory_round_trips_through_npz(tmp_path):
    settings = SimulationSettings(ball_collisions=True)
    track = simulate(sdfmesh.plane(offset=-1.0), drop(sdfmesh.box(1.0), 20, seed=2), 0.2, settings,
                     record_every=4)
    assert track.position.shape == (len(track.time), 20, 3)
    assert track.time[0] == 0 and track.time[-1] == pytest.approx(0.2)
    out = track.save(tmp_path / "t.npz")
    back = Trajectory.load(out)
    assert np.array_equal(back.position, track.position) and np.array_equal(back.time, track.time)
    assert float(back.settings["restitution"]) == settings.restitution


@pytest.mark.parametrize("kwargs, message", [
    (dict(restitution=1.5), "restitution: must be in [0, 1], got 1.5"),
    (dict(friction=-0.1), "friction: must be >= 0, got -0.1"),
    (dict(dt=0.0), "dt: must be > 0, got 0"),
    (dict(tolerance=-1.0), "tolerance: must be > 0, got -1"),
    (dict(gravity=(0, 1)), "gravity: must be three finite numbers"),
    (dict(max_substeps=0), "max_substeps: must be a whole number >= 1, got 0"),
])
def test_bad_settings_are_refused_by_name(kwargs, message):
    with pytest.raises(UsageError, match=message.replace("[", r"\[").replace("]", r"\]")):
        SimulationSettings(**kwargs)


def test_bad_balls_are_refused_by_name():
    with pytest.raises(UsageError, match="radius: must be > 0, got 0 for sphere 1"):
        Balls([[0, 0, 0], [1, 0, 0]], np.zeros((2, 3)), [0.1, 0.0], [1, 1])
    with pytest.raises(UsageError, match=r"velocity: must have shape \(2, 3\)"):
        Balls([[0, 0, 0], [1, 0, 0]], np.zeros((3, 3)), [0.1, 0.1], [1, 1])
    with pytest.raises(UsageError, match="count: must be a whole number >= 1, got 0"):
        drop(sdfmesh.box(1.0), 0)
    with pytest.raises(UsageError, match="no top"):
        drop(sdfmesh.plane(normal=(0, -1, 0)), 3)


def run_cli(*argv):
    import argparse

    from sdfmesh.cli import simulate as simulate_cli

    parser = argparse.ArgumentParser(prog="sdfmesh")
    simulate_cli.add_parser(parser.add_subparsers(dest="command"))
    return simulate_cli.run(parser.parse_args(["simulate", *map(str, argv)]))


EXAMPLES = __import__("pathlib").Path(__file__).resolve().parent.parent / "examples"


def test_cli_writes_a_trajectory_and_a_gif(tmp_path, capsys):
    npz, gif = tmp_path / "drop.npz", tmp_path / "drop.gif"
    code = run_cli(EXAMPLES / "menger.toml", "--balls", 12, "--seconds", 0.25, "--trajectory", npz,
                   "-o", gif, "--fps", 12, "--width", 64, "--height", 48, "--set", "sdf.level=1")
    assert code == 0
    assert f"wrote {npz}" in capsys.readouterr().out
    track = Trajectory.load(npz)
    assert track.position.shape[1:] == (12, 3) and track.time[-1] == pytest.approx(0.25)
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == len(track.time) and im.size == (64, 48)


@pytest.mark.parametrize("flags, message", [
    (["--balls", 0], "--balls: must be >= 1, got 0"),
    (["--seconds", -1], "--seconds: must be > 0, got -1"),
    (["--restitution", 2], r"--restitution: must be in \[0, 1\], got 2"),
    (["--friction", -1], "--friction: must be >= 0, got -1"),
    (["--dt", 0], "--dt: must be > 0, got 0"),
    (["--radius", 0], "--radius: must be > 0, got 0"),
])
def test_cli_refuses_bad_flags_by_name(flags, message, tmp_path):
    out = tmp_path / "t.npz"
    with pytest.raises(UsageError, match=message):
        run_cli(EXAMPLES / "menger.toml", *flags, "--trajectory", out)
    assert not out.exists()


def test_cli_refuses_to_run_with_nothing_to_write_or_a_bad_suffix(tmp_path):
    with pytest.raises(UsageError, match="nothing to write"):
        run_cli(EXAMPLES / "menger.toml")
    with pytest.raises(UsageError, match="unknown file type '.txt'"):
        run_cli(EXAMPLES / "menger.toml", "--trajectory", tmp_path / "out.txt")


def test_a_request_too_large_for_memory_is_refused_before_allocating():
    with pytest.raises(UsageError, match="more than the memory budget"):
        drop(sdfmesh.box(1.0), 10 ** 12)


@pytest.mark.parametrize("seconds, dt, every", [(0.25, 1 / 240, 10), (1.0, 0.1, 3), (0.001, 0.01, 1),
                                                (7.3, 0.01, 7), (2.0, 0.5, 4)])
def test_the_frames_are_counted_before_they_are_listed(seconds, dt, every):
    from sdfmesh.simulate import frame_count, frame_steps

    marks = frame_steps(seconds, dt, every)
    assert frame_count(seconds, dt, every) == len(marks)
    assert marks[0] == 0 and marks[-1] == max(1, round(seconds / dt))
    assert np.all(np.diff(marks) <= every) and np.all(np.diff(marks) > 0)


@pytest.mark.parametrize("name", SCENES)
def test_packing_spheres_by_place_changes_no_sphere(name, monkeypatch):
    """The kernel's packets of 16 hold neighbouring spheres (simulate.spatial_order), for
    speed only: each sphere's steps must not depend on which others share its packet, so
    the spheres' own order gives the same bits."""
    from sdfmesh import simulate as simulation

    scene, solid = (make() for make in SCENES[name][:2])
    settings = SimulationSettings(restitution=0.6, friction=0.5, ball_collisions=True)
    start = tumbling_balls(200, seed=3, above=solid)
    packed = simulation.spatial_order
    assert not np.array_equal(packed(start.position), np.arange(start.count))
    runs = []
    for order in (packed, lambda p: np.arange(len(p))):
        monkeypatch.setattr(simulation, "spatial_order", order)
        balls = start.copy()
        Simulator(scene, settings).advance(balls, 90)
        runs.append(balls)
    np.testing.assert_array_equal(runs[0].position, runs[1].position)
    np.testing.assert_array_equal(runs[0].velocity, runs[1].velocity)
    assert np.abs(runs[0].position - start.position).max() > 0.1  # they did move
