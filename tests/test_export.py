"""Every export format round-trips; writes are atomic."""

import os

import numpy as np
import pytest
import trimesh

from sdfmesh.errors import UsageError
from sdfmesh.export import FORMATS, atomic_write, check_output_path, write_mesh


@pytest.fixture
def sphere():
    s = trimesh.creation.icosphere(subdivisions=2)
    return np.asarray(s.vertices), np.asarray(s.faces), s.volume


@pytest.mark.parametrize("suffix", list(FORMATS))
def test_round_trip(suffix, sphere, tmp_path):
    v, f, volume = sphere
    path = write_mesh(tmp_path / f"m{suffix}", v, f)
    back = trimesh.load(path, force="mesh")
    assert len(back.faces) == len(f)
    assert back.is_watertight
    assert back.volume == pytest.approx(volume, rel=1e-5)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary file left


def test_failed_write_keeps_the_old_file(tmp_path):
    target = tmp_path / "keep.stl"
    target.write_bytes(b"old contents")

    def half_then_fail(f):
        f.write(b"partial")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, half_then_fail)
    assert target.read_bytes() == b"old contents"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.stl"]


def test_bad_paths_are_refused_before_work(tmp_path):
    with pytest.raises(UsageError, match="unknown file type"):
        check_output_path(tmp_path / "mesh.xyz")
    with pytest.raises(UsageError, match="does not exist"):
        check_output_path(tmp_path / "missing" / "mesh.stl")
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(UsageError, match="does not exist"):
        check_output_path(a_file / "mesh.stl")  # its "folder" is a file
    with pytest.raises(UsageError, match="is a folder"):
        (tmp_path / "dir.stl").mkdir()
        check_output_path(tmp_path / "dir.stl")


def test_a_full_disk_leaves_the_old_file_and_says_so(tmp_path, monkeypatch):
    import errno

    from sdfmesh.errors import OutputError

    target = tmp_path / "keep.stl"
    target.write_bytes(b"old contents")

    def full_disk(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(OutputError, match="No space left on device"):
        atomic_write(target, lambda f: f.write(b"new"))
    assert target.read_bytes() == b"old contents"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.stl"]
    assert OutputError.exit_code == 4
