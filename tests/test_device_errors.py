"""OpenCL missing or broken: messages that say what to install or where the log is."""

import re
from pathlib import Path

import pytest

from sdfmesh import cli
from sdfmesh import runtime as rt
from sdfmesh.errors import DeviceError


def test_no_platform_says_what_to_install(monkeypatch, capsys, tmp_path):
    cl = rt._import_cl()

    def no_platforms():
        raise cl.LogicError("clGetPlatformIDs failed: PLATFORM_NOT_FOUND_KHR")

    monkeypatch.setattr(cl, "get_platforms", no_platforms)
    with pytest.raises(DeviceError, match="pip install pocl-binary-distribution"):
        rt.list_devices()
    assert cli.main(["devices"]) == 3
    err = capsys.readouterr().err
    assert "apt-get install pocl-opencl-icd" in err and "Traceback" not in err


@pytest.fixture
def failed_builds(tmp_path, monkeypatch):
    """Failed builds are saved here, not in the shared temp folder, and go with the test."""
    folder = tmp_path / "failed-builds"
    monkeypatch.setenv("SDFMESH_FAILED_BUILDS", str(folder))
    return folder


@pytest.mark.device
def test_a_build_failure_names_the_saved_source_and_log(runtime, failed_builds):
    with pytest.raises(DeviceError) as e:
        runtime.build("__kernel void broken(__global float *x) { x[0] = undefined_thing; }")
    message = str(e.value)
    assert "failed to build" in message
    path = Path(message.split("saved to ")[1].strip())
    assert path.parent == failed_builds
    saved = path.read_text()
    assert "undefined_thing" in saved and "build log" in saved
    assert "scene: no scene" in saved  # not a scene's program


@pytest.mark.device
def test_a_scene_whose_program_fails_is_saved_under_its_name(tmp_path, failed_builds,
                                                             monkeypatch, capsys):
    from sdfmesh import codegen, nodes
    from sdfmesh.scene import load_scene

    # A node whose OpenCL is wrong, as a new node type's first draft might be.
    monkeypatch.setattr(nodes.Sphere, "emit", lambda self, em, pt: em.let(
        f"sd_no_such_sphere({em.xyz(pt)}, {em.param(self.radius)})", self))
    scene = tmp_path / "broken.toml"
    scene.write_text('[sdf]\ntype = "sphere"\nradius = 0.7\n')
    assert cli.main(["mesh", str(scene), "-o", str(tmp_path / "o.stl")]) == 3
    err = capsys.readouterr().err
    assert "Traceback" not in err
    saved = Path(err.split("saved to ")[1].strip())
    tree = codegen.tree_hash(load_scene(scene).root)
    assert saved.parent == failed_builds and saved.name.startswith(f"sdfmesh-build-{tree}-")
    text = saved.read_text()
    header = text[:text.index("#line 1")]
    assert f"scene: {scene}" in header and f"tree: {tree}" in header
    # The log's line numbers are the source's: the error's line holds the broken call.
    log = text[text.index("/* build log:"):]
    line = int(re.search(r"\.cl:(\d+):\d+: ", log)[1])
    body = text[text.index("#line 1\n") + len("#line 1\n"):].splitlines()
    assert "sd_no_such_sphere" in body[line - 1]
