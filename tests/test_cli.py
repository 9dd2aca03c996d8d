"""The command line as a user meets it: exit codes, messages, no tracebacks, files."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sdfmesh import cli
from sdfmesh.scene import parse_toml

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def run(*args):
    return cli.main([str(a) for a in args])


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.device
def test_mesh_writes_a_checked_mesh_and_report(tmp_path, capsys):
    out, report = tmp_path / "m.glb", tmp_path / "m.json"
    code = run("mesh", EXAMPLES / "menger.toml", "-o", out, "--resolution", 40,
               "--set", "sdf.level=1", "--report", report)
    assert code == 0
    summary = capsys.readouterr().out
    assert f"wrote {out}" in summary and "closed manifold" in summary and "genus 5" in summary
    r = json.loads(report.read_text())
    assert r["written"] is True and r["genus"] == 5 and r["manifold"] and r["watertight"]
    assert r["resolution"] == 40 and r["tree"]["level"] == 1
    import trimesh
    back = trimesh.load(out, force="mesh")
    assert len(back.faces) == r["triangles"]


@pytest.mark.device
def test_a_mesh_that_fails_validation_is_not_written(tmp_path, monkeypatch, capsys):
    from sdfmesh import bricks, meshers

    real = meshers.mesh_block

    def broken(values, mesher="flying-edges"):  # drop one triangle: a hole the checks must find
        verts, faces = real(values, mesher)
        return verts, faces[:-1]

    monkeypatch.setattr(bricks.meshers, "mesh_block", broken)
    out, report = tmp_path / "m.stl", tmp_path / "r.json"
    code = run("mesh", EXAMPLES / "menger.toml", "-o", out, "--resolution", 24,
               "--set", "sdf.level=1", "--report", report)
    assert code == 1
    assert not out.exists()
    assert "boundary edges" in capsys.readouterr().err
    r = json.loads(report.read_text())
    assert r["written"] is False and r["boundary_edges"] == 3
    assert r["manifold3d_status"] == "OpenEdges"  # manifold3d's own check finds the hole too
    assert run("mesh", EXAMPLES / "menger.toml", "-o", out, "--resolution", 24,
               "--set", "sdf.level=1", "--force") == 0
    assert out.exists()


@pytest.mark.parametrize("args,message", [
    (["--set", "sdf.level=-1"], "sdf.level: must be >= 0, got -1"),
    (["--set", "sdf.size=0"], "sdf.size: must be > 0, got 0"),
    (["--set", "sdf.kind=3"], "sdf.kind: unknown parameter for menger"),
    (["--resolution", "2"], "--resolution must be >= 8, got 2"),
    (["--resolution", "100000"], "memory budget"),
    (["--max-memory", "lots"], "--max-memory: expected a size"),
    (["--refine"], "--refine: needs --sharp"),
    (["--sharp", "--refine", "--tolerance", "0.25vox"], "--refine and --tolerance: choose one"),
])
def test_bad_flags_exit_2_with_the_field(args, message, tmp_path, capsys):
    code = run("mesh", EXAMPLES / "menger.toml", "-o", tmp_path / "m.glb", *args)
    err = capsys.readouterr().err
    assert code == 2
    assert message in err
    assert "Traceback" not in err
    assert not (tmp_path / "m.glb").exists()


def test_bad_output_is_refused_before_meshing(tmp_path, capsys):
    assert run("mesh", EXAMPLES / "menger.toml", "-o", tmp_path / "m.xyz") == 2
    assert "unknown file type '.xyz'" in capsys.readouterr().err
    assert run("mesh", EXAMPLES / "menger.toml", "-o", tmp_path / "no" / "m.stl") == 2


def test_missing_scene_file(tmp_path, capsys):
    assert run("mesh", tmp_path / "nope.toml", "-o", tmp_path / "m.stl") == 2
    assert "no such scene file" in capsys.readouterr().err


def test_user_mistakes_show_no_traceback_in_a_real_process(tmp_path):
    bad = write(tmp_path, '[sdf]\ntype = "sphere"\nradius = -1\n')
    proc = subprocess.run([sys.executable, "-m", "sdfmesh.cli", "mesh", str(bad), "-o",
                           str(tmp_path / "m.stl")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "sdfmesh: error: sdf.radius: must be > 0, got -1"


@pytest.mark.device
def test_info_and_devices(capsys):
    assert run("info", EXAMPLES / "rock.toml") == 0
    out = capsys.readouterr().out
    assert "displace(" in out and "sphere(" in out and "lipschitz" in out and "device" in out
    assert run("info", EXAMPLES / "menger.toml", "--source") == 0
    assert "sd_menger_unit" in capsys.readouterr().out
    assert run("devices") == 0
    out = capsys.readouterr().out
    assert out.count("*") >= 1 and ("CPU" in out or "GPU" in out)


def _mutations():
    junk = st.one_of(st.integers(-10 ** 6, 10 ** 6), st.floats(allow_nan=True, allow_infinity=True),
                     st.text(max_size=5), st.booleans(), st.lists(st.integers(-3, 3), max_size=4),
                     st.just({"type": "sphere"}))
    return junk


def _leaves(table, prefix=""):
    for k, v in table.items():
        path = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            yield from _leaves(v, path)
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for i, x in enumerate(v):
                yield from _leaves(x, f"{path}[{i}]")
        else:
            yield path


EXAMPLE_TEXTS = {p.name: p.read_text() for p in sorted(EXAMPLES.glob("*.toml"))}


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(example=st.sampled_from(sorted(EXAMPLE_TEXTS)), data=st.data())
def test_mutated_scenes_load_or_exit_2_with_one_line(example, data, tmp_path, capsys):
    """Any mutated scene either loads or ends in exit 2 with one line that names a field,
    through the real command line (`info` validates without meshing)."""
    text = EXAMPLE_TEXTS[example]
    leaves = list(_leaves(parse_toml(text, example)))
    path = data.draw(st.sampled_from(leaves + ["sdf.bogus", "mesh.resolution"]))
    value = data.draw(_mutations())
    scene_path = tmp_path / example
    scene_path.write_text(text)
    capsys.readouterr()
    code = cli.main(["info", str(scene_path), "--set", f"{path}={json_value(value)}"])
    err = capsys.readouterr().err
    assert code in (0, 2)
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("sdfmesh: error: ")
        named = lines[0].removeprefix("sdfmesh: error: ").split(":")[0]
        assert named.split(".")[0] in ("sdf", "mesh", "render") or named == path


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(example=st.sampled_from(sorted(EXAMPLE_TEXTS)), data=st.data())
def test_damaged_scene_text_exits_2_without_traceback(example, data, tmp_path, capsys):
    text = EXAMPLE_TEXTS[example]
    cut = data.draw(st.integers(0, len(text)))
    junk = data.draw(st.text(alphabet='[]={}"#.,\n abc0123', max_size=8))
    scene_path = tmp_path / example
    scene_path.write_text(text[:cut] + junk + text[cut:])
    capsys.readouterr()
    code = cli.main(["info", str(scene_path)])
    err = capsys.readouterr().err
    assert code in (0, 2)
    assert "Traceback" not in err
    if code == 2:
        assert len(err.strip().splitlines()) == 1


def json_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return {float("inf"): "inf", float("-inf"): "-inf"}.get(v, "nan" if v != v else repr(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{ type = \"sphere\" }"
    return json.dumps(v)


@pytest.mark.device
def test_ctrl_c_in_a_real_run_leaves_the_old_file(tmp_path):
    import signal
    import time

    target = tmp_path / "m.stl"
    target.write_bytes(b"the user's earlier mesh")
    proc = subprocess.Popen([sys.executable, "-m", "sdfmesh.cli", "mesh", str(EXAMPLES / "menger.toml"),
                             "-o", str(target), "--resolution", "400", "-q"],
                            stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)  # well inside sampling or meshing, long before the write
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert target.read_bytes() == b"the user's earlier mesh"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.stl"]


def test_interrupt_exits_130_and_says_so(monkeypatch, tmp_path, capsys):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setitem(cli.COMMANDS, "mesh", interrupted)
    assert cli.main(["mesh", str(EXAMPLES / "menger.toml"), "-o", str(tmp_path / "m.stl")]) == 130
    assert "interrupted" in capsys.readouterr().err


def test_info_summarises_a_wide_union(tmp_path, capsys):
    spheres = "".join(f'[[sdf.children]]\ntype = "sphere"\nradius = {0.1 + 0.001 * i}\n'
                      for i in range(50))
    path = tmp_path / "wide.toml"
    path.write_text('[sdf]\ntype = "union"\n' + spheres)
    assert run("info", path) == 0
    out = capsys.readouterr().out
    assert out.count("sphere(") == 8 and "... and 42 more children" in out
