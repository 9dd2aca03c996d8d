"""Hard cases for the mesher, each against a known right answer."""

from pathlib import Path

import numpy as np
import pytest
from truth import menger_occupancy, solid_genus

import sdfmesh
from sdfmesh.grid import GRID_OFFSET, plan_grid
from sdfmesh.parts import component_volumes
from sdfmesh import nodes as n
from sdfmesh.sampling import Evaluator

pytestmark = pytest.mark.device
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.mark.parametrize("offset", [0.0, GRID_OFFSET])
def test_menger_on_grids_aligned_with_its_thirds(offset, mesh):
    """Resolution 58 with 2 padding cells each side: h = 2/54 = 1/27, so every Menger plane of
    level 2 (multiples of 1/9) lies exactly on samples when the offset is 0."""
    node = n.Menger(level=2, size=2.0)
    grid = plan_grid(*node.bounds(), 58, offset=offset)
    planes = (np.array([-1 / 3, 1 / 3]) - grid.origin[0]) / grid.h
    assert np.allclose(planes, np.round(planes)) == (offset == 0.0)
    result = mesh(node, 58, grid_offset=offset)
    c = result.check
    assert c.manifold and c.degenerate_triangles == 0 and c.pinch_vertices == 0
    assert c.genus == solid_genus(menger_occupancy(2))


@pytest.mark.parametrize("offset", [0.0, GRID_OFFSET])
def test_sierpinski_on_dyadic_grids_keeps_pieces_apart(offset, mesh):
    """h = 1/16 puts samples on the pieces' faces and touching points when the offset is 0.
    The pieces come out as separate closed parts, never joined by pinch vertices."""
    level = 3
    result = mesh(n.Sierpinski(level=level), 36, grid_offset=offset)
    c = result.check
    assert c.manifold and c.pinch_vertices == 0 and c.degenerate_triangles == 0
    assert c.components == 4 ** level
    assert c.genus == 0


def test_sierpinski_thickened_is_one_printable_part(mesh):
    result = mesh(n.Sierpinski(level=3), 96, thicken="auto")
    c, r = result.check, result.report
    assert c.manifold and c.pinch_vertices == 0
    assert r["thicken"] == pytest.approx(1.5 * result.grid.h)
    volumes = component_volumes(result.vertices, result.faces)
    # One part holds the solid; anything else is a counted speck.
    assert volumes[0] > 0.999 * volumes.sum()
    assert r["specks"] == int(np.sum(volumes < 2 * result.grid.h ** 3)) == len(volumes) - 1
    # Joining the pieces closes loops between them, so the one part has genus > 0.
    assert c.genus > 0
    assert volumes[0] > 8 / 3 / 2 ** 3


def test_specks_are_counted_and_removed(mesh):
    # The Mandelbulb's distance estimate leaves dust at low resolution.
    kept = mesh(n.Mandelbulb(), 64)
    removed = mesh(n.Mandelbulb(), 64, remove_specks=True)
    assert kept.report["specks"] > 0
    assert removed.report["specks_removed"] == kept.report["specks"]
    assert removed.report["specks"] == 0
    assert removed.check.components == kept.check.components - kept.report["specks"]
    assert removed.check.manifold


def test_features_thinner_than_a_voxel_warn_but_stay_closed(mesh):
    result = mesh(n.Menger(level=5), 64)
    assert result.check.watertight and result.check.manifold
    (warning,) = [w for w in result.report["warnings"] if "smallest features" in w]
    feature = 2 / 3 ** 5
    assert f"{feature:.3g}" in warning
    need = int(warning.split("--resolution ")[1].split()[0])
    # At the suggested resolution the finest holes span 2 voxels.
    grid = plan_grid(*n.Menger(level=5).bounds(), need)
    assert feature >= 2 * grid.h * 0.999


def test_float32_sign_loss_is_detected_and_double_fixes_it(mesh):
    """Far from the origin, float32 cannot resolve a fine sponge: the check says so, and
    the double-precision mesh is the shape float64 NumPy says it is.  (Turned, so that
    its planes are not parallel to the grid's and samples come close to them.)"""
    far = n.Menger(level=4, size=2.0).rotate((1.0, 2.0, 3.0), 30.0).translate((3000.0, 0.0, 0.0))
    single = mesh(far, 60)
    assert single.report["float32_sign_errors"] > 0
    assert any("--precision double" in w for w in single.report["warnings"])
    double = mesh(far, 60, precision="double")
    assert double.report["float32_sign_errors"] == 0
    assert not any("--precision double" in w for w in double.report["warnings"])
    assert double.check.manifold
    # Its vertices sit on the float64 reference surface to within interpolation error.
    f = far.reference(double.vertices)
    assert np.abs(f).max() < 0.5 * double.grid.h
    # And the same sponge at the origin needs no warning.
    assert mesh(n.Menger(level=4, size=2.0), 60).report["float32_sign_errors"] == 0


def test_mandelbulb_at_the_origin_is_finite(runtime):
    for precision in ("float", "double"):
        d = Evaluator(n.Mandelbulb(), precision=precision, runtime=runtime).points(np.zeros((1, 3)))
        assert np.isfinite(d).all() and d[0] <= 0


def test_lipschitz_above_one_still_closes(mesh):
    rock = n.Displace(n.Sphere(), octaves=5, amplitude=0.15, frequency=2.0, warp=0.5, seed=4)
    assert rock.lipschitz() > 10
    result = mesh(rock, 96)
    assert result.check.manifold and result.check.components == 1 and result.check.genus == 0


def test_grazing_rays_at_a_silhouette_hit_or_miss_as_geometry_says():
    """Rays that skim a sphere: those missing it by more than the hit tolerance are misses,
    those hitting it land at the analytic depth, and none runs out of steps."""
    from sdfmesh.camera import Camera
    from sdfmesh.render import Renderer, RenderSettings

    radius = 0.7
    camera = Camera(position=(0.0, 0.0, 3.0), target=(0.0, 0.0, 0.0), fov=40, width=160, height=120)
    traced = Renderer(n.Sphere(radius=radius)).render(camera, RenderSettings(shadows="none"))
    origins, directions = camera.rays()
    b = np.einsum("...i,...i", origins, directions)
    closest = np.sqrt(np.maximum(np.einsum("...i,...i", origins, origins) - b * b, 0))
    miss_by = closest - radius  # > 0: the ray passes outside the sphere by this much
    grazing = np.abs(miss_by) < 0.05 * radius  # the silhouette's neighbourhood
    assert grazing.sum() > 100
    tolerance = traced.tolerance * np.linalg.norm(camera.position)  # relative to distance
    clearly_out = grazing & (miss_by > 2 * tolerance)
    clearly_in = grazing & (miss_by < -2 * tolerance)
    assert not traced.hit[clearly_out].any()
    assert traced.hit[clearly_in].all()
    depth = -b - np.sqrt(np.maximum(b * b - (np.einsum("...i,...i", origins, origins) - radius ** 2), 0))
    # At grazing incidence a hit within `tolerance` of the surface can sit far along the ray:
    # the allowed error is tolerance / cos(incidence), and cos is the sine of the miss angle.
    cos_incidence = np.sqrt(np.maximum(1 - (closest / radius) ** 2, 1e-12))
    hit = clearly_in & traced.hit
    err = np.abs(traced.depth[hit] - depth[hit])
    assert np.all(err <= 2 * tolerance / cos_incidence[hit] + 1e-5)
    assert traced.out_of_steps == 0


def test_fractals_finer_than_the_grid_say_why_nothing_was_meshed(tmp_path, capsys):
    from sdfmesh import cli

    code = cli.main(["mesh", str(EXAMPLES / "sierpinski.toml"), "-o", str(tmp_path / "s.stl"),
                     "--resolution", "256", "--set", "sdf.level=16"])
    err = capsys.readouterr().err
    assert code == 2 and "nothing to mesh" in err
    assert "far under a voxel" in err and "--thicken auto" in err and "--resolution" in err
    assert "Traceback" not in err


def test_peak_memory_is_measured_per_call(mesh):
    """A small mesh after a large one reports its own peak, not the process's."""
    big = mesh(n.Menger(level=3), 160)
    small = mesh(n.Sphere(radius=0.5), 24)
    assert small.report["peak_memory_bytes"] < big.report["peak_memory_bytes"]
