"""Scene files: parsing, validation messages that name the field, overrides, the DSL."""

from pathlib import Path

import pytest

import sdfmesh
from sdfmesh.errors import SceneError
from sdfmesh.scene import apply_override, load_scene, parse_toml, scene_from_table

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def scene(text: str):
    return scene_from_table(parse_toml(text, "test.toml"))


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_every_example_loads(path):
    s = load_scene(path)
    assert s.root.lipschitz() >= 1


def test_examples_cover_what_was_promised():
    names = {p.stem for p in EXAMPLES.glob("*.toml")}
    assert {"menger", "sierpinski", "rock", "part", "mandelbulb"} <= names


def test_the_message_names_the_path_and_the_value():
    with pytest.raises(SceneError) as e:
        scene("""
[sdf]
type = "union"
[[sdf.children]]
type = "sphere"
radius = 1
[[sdf.children]]
type = "sphere"
radius = -1
""")
    assert str(e.value) == "sdf.children[1].radius: must be > 0, got -1"


@pytest.mark.parametrize("text,message", [
    ('[sdf]\ntype = "blob"', "sdf.type: unknown node type 'blob'; known: box, cylinder"),
    ('[sdf]\nradius = 1', "sdf.type: missing"),
    ('[sdf]\ntype = "sphere"\nradus = 1', "sdf.radus: unknown parameter for sphere (known: radius)"),
    ('[sdf]\ntype = "sphere"\nradius = "big"', "sdf.radius: must be a number, got 'big'"),
    ('[sdf]\ntype = "sphere"\nradius = nan', "sdf.radius: must be finite, got nan"),
    ('[sdf]\ntype = "sphere"\nradius = inf', "sdf.radius: must be finite, got inf"),
    ('[sdf]\ntype = "menger"\nlevel = 2.5', "sdf.level: must be a whole number, got 2.5"),
    ('[sdf]\ntype = "menger"\nlevel = 99', "sdf.level: must be <= 16, got 99"),
    ('[sdf]\ntype = "box"\nsize = [1, 2]', "sdf.size: must be a list of 3 numbers, got [1, 2]"),
    ('[sdf]\ntype = "box"\nsize = [1, 0, 2]', "sdf.size: every edge must be > 0"),
    ('[sdf]\ntype = "translate"', "sdf.offset: missing; translate needs it"),
    ('[sdf]\ntype = "translate"\noffset = [0, 0, 0]', "sdf.children: translate takes exactly 1 children, got 0"),
    ('[sdf]\ntype = "difference"\n[[sdf.children]]\ntype = "sphere"', "sdf.children: difference takes at least 2"),
    ('[sdf]\ntype = "sphere"\n[[sdf.children]]\ntype = "sphere"', "sdf.children: sphere takes no children"),
    ('[sdf]\ntype = "rotate"\naxis = [0, 0, 0]\ndegrees = 3\n[[sdf.children]]\ntype = "box"', "sdf.axis: must not be zero"),
    ('[sdf]\ntype = "sphere"\n[mesh]\nresolution = 4', "mesh.resolution: must be >= 8, got 4"),
    ('[sdf]\ntype = "sphere"\n[mesh]\nresolutoin = 64', "mesh.resolutoin: unknown setting"),
    ('[sdf]\ntype = "sphere"\n[mesh]\nbounds = [[1, 1, 1], [0, 2, 2]]', "mesh.bounds: each minimum must be below"),
    ('[sdf]\ntype = "sphere"\n[meshes]\nx = 1', "meshes: unknown table"),
    ('[mesh]\nresolution = 64', "sdf: missing"),
    ('[sdf\ntype = "sphere"', "not valid TOML"),
])
def test_bad_scenes_are_refused_with_the_field(text, message):
    with pytest.raises(SceneError) as e:
        scene(text)
    assert message in str(e.value)


def test_set_overrides_before_validation(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[sdf]\ntype = "union"\n[[sdf.children]]\ntype = "menger"\nlevel = 3\n'
                    '[[sdf.children]]\ntype = "sphere"\nradius = 0.5\n')
    s = load_scene(path, ["sdf.children[0].level=1", "sdf.children[1].radius=0.25",
                          "mesh.resolution=64"])
    assert s.root.children[0].level == 1
    assert s.root.children[1].radius == 0.25
    assert s.mesh.resolution == 64
    with pytest.raises(SceneError, match=r"sdf.children\[1\].radius: must be > 0, got -1"):
        load_scene(path, ["sdf.children[1].radius=-1"])
    with pytest.raises(SceneError, match="there are only 2 entries"):
        load_scene(path, ["sdf.children[5].radius=1"])
    with pytest.raises(SceneError, match="PATH=VALUE"):
        load_scene(path, ["sdf.level"])


def test_set_parses_toml_values():
    data = {"sdf": {"type": "box"}}
    apply_override(data, "sdf.size=[1, 2, 3]")
    apply_override(data, "sdf.round=0.1")
    assert scene_from_table(data).root.size == (1.0, 2.0, 3.0)


def test_dsl_builds_the_same_tree_as_a_scene_file():
    from_file = scene("""
[sdf]
type = "difference"
[[sdf.children]]
type = "menger"
level = 3
size = 2.0
[[sdf.children]]
type = "translate"
offset = [0.0, 0.5, 0.0]
[[sdf.children.children]]
type = "sphere"
radius = 0.4
""").root
    from_dsl = sdfmesh.menger(level=3) - sdfmesh.sphere(0.4).translate([0, 0.5, 0])
    assert from_dsl.to_dict() == from_file.to_dict()


def test_dsl_validates_like_a_scene_file():
    with pytest.raises(SceneError, match="sphere.radius: must be > 0, got -2"):
        sdfmesh.sphere(-2)
    with pytest.raises(SceneError, match="displace.octaves: must be <= 12"):
        sdfmesh.sphere(1).displace(octaves=40)


def test_scene_is_never_executed(tmp_path):
    marker = tmp_path / "executed"
    path = tmp_path / "evil.toml"
    path.write_text(f'[sdf]\ntype = "__import__(\'os\').system(\'touch {marker}\')"\n')
    with pytest.raises(SceneError, match="unknown node type"):
        load_scene(path)
    assert not marker.exists()


def test_a_file_too_large_to_be_a_scene_is_refused_unread(tmp_path):
    from sdfmesh.scene import MAX_FILE_BYTES

    path = tmp_path / "huge.toml"
    with open(path, "wb") as f:  # sparse: no disk is used
        f.truncate(MAX_FILE_BYTES + 1)
    with pytest.raises(SceneError, match=f"more than the {MAX_FILE_BYTES // 2 ** 20} MiB"):
        load_scene(path)


def test_the_depth_scan_before_parsing_reads_only_table_headers():
    # Lines that start with "[" inside a value are not headers, however many dots they hold.
    numbers = ", ".join(["0.5"] * 200)
    s = scene(f'[sdf]\ntype = "sphere"\n[render]\nvalues = [\n[{numbers}]\n]\n')
    assert s.root.radius == 1.0
