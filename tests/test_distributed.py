"""Bricks on a Dask LocalCluster of two worker processes (127.0.0.1 only): the same mesh
as one process, a killed worker that changes nothing, and clear errors."""

import os
import signal
import threading
from pathlib import Path

import numpy as np
import pytest

import sdfmesh
from sdfmesh import meshers
from sdfmesh.distributed import ClusterError, connect
from sdfmesh.progress import Progress

pytestmark = pytest.mark.device
distributed = pytest.importorskip("distributed")  # in the test extras: present in CI
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address="127.0.0.1:0")
    client = distributed.Client(cluster, timeout=30)
    yield client
    client.close()
    cluster.close()


def canonical(result):
    """Triangles as triples of grid-edge keys, rotated to their smallest (orientation kept),
    sorted: the mesh whatever order its bricks arrived in."""
    from sdfmesh.bricks import global_keys

    grid = result.grid
    node, axis, _ = meshers.edge_of_vertex((result.vertices.astype(np.float64) - grid.origin) / grid.h)
    t = global_keys(node, axis, grid.shape)[result.faces]
    r = np.argmin(t, axis=1)
    t = np.stack([t[np.arange(len(t)), (r + k) % 3] for k in range(3)], axis=1)
    return t[np.lexsort(t.T[::-1])]


@pytest.mark.parametrize("name,overrides", [("menger", ["sdf.level=2"]), ("part", []),
                                            ("rock", [])])
def test_a_cluster_gives_the_same_mesh_as_one_process(client, name, overrides):
    scene = sdfmesh.load_scene(EXAMPLES / f"{name}.toml", overrides)
    here = sdfmesh.mesh_scene(scene, resolution=64, brick=16)
    there = sdfmesh.mesh_scene(scene, resolution=64, brick=16, client=client)
    np.testing.assert_array_equal(canonical(here), canonical(there))
    a, b = here.check, there.check
    assert a.manifold and b.manifold
    assert (a.genus, a.components, a.triangles, a.vertices) == (b.genus, b.components, b.triangles,
                                                                 b.vertices)
    assert b.volume == pytest.approx(a.volume, rel=1e-9) and b.area == pytest.approx(a.area, rel=1e-9)
    assert there.report["cluster_workers"] == 2
    assert there.report["max_vertex_error"] == pytest.approx(here.report["max_vertex_error"])


class _KillAfter(Progress):
    """Kills one worker process once `after` bricks are done."""

    def __init__(self, client, after):
        super().__init__(enabled=False)
        self.client, self.after, self.killed = client, after, None

    def update(self, done, total):
        if self.killed is None and done >= self.after:
            pids = self.client.run(os.getpid)
            self.killed = sorted(pids.values())[0]
            os.kill(self.killed, signal.SIGKILL)


def test_a_killed_worker_loses_nothing(client):
    scene = sdfmesh.load_scene(EXAMPLES / "menger.toml", ["sdf.level=2"])
    here = sdfmesh.mesh_scene(scene, resolution=96, brick=16)
    killer = _KillAfter(client, after=20)
    there = sdfmesh.mesh_scene(scene, resolution=96, brick=16, client=client, progress=killer)
    assert killer.killed is not None
    np.testing.assert_array_equal(canonical(here), canonical(there))
    assert there.check.manifold and there.check.genus == here.check.genus == 81
    client.wait_for_workers(2, timeout=60)  # the nanny brings it back for the next test


def test_workers_with_another_version_are_refused(client):
    def pretend(version):
        import sdfmesh as worker_sdfmesh

        worker_sdfmesh.__version__ = version

    client.run(pretend, "0.0.1-other")
    try:
        with pytest.raises(ClusterError, match=f"0.0.1-other, this client {sdfmesh.__version__}"):
            sdfmesh.mesh_scene(sdfmesh.sphere(0.5), resolution=32, client=client)
    finally:
        client.run(pretend, sdfmesh.__version__)


def test_an_unreachable_scheduler_is_a_clear_error(tmp_path, capsys):
    from sdfmesh import cli

    with pytest.raises(ClusterError, match="cannot reach the Dask scheduler"):
        connect("tcp://127.0.0.1:9", timeout=2)
    out = tmp_path / "m.stl"
    out.write_bytes(b"old")
    code = cli.main(["mesh", str(EXAMPLES / "menger.toml"), "-o", str(out), "--resolution", "32",
                     "--dask", "tcp://127.0.0.1:9"])
    assert code == 3
    assert "cannot reach the Dask scheduler" in capsys.readouterr().err
    assert out.read_bytes() == b"old" and list(tmp_path.iterdir()) == [out]


def test_a_cluster_that_vanishes_mid_run_ends_in_a_clear_error(tmp_path):
    cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address="127.0.0.1:0")
    client = distributed.Client(cluster, timeout=30)

    class _CloseAfter(Progress):
        def update(self, done, total):
            if done == 3:
                threading.Thread(target=cluster.close).start()

    try:
        with pytest.raises(ClusterError, match="failed during the run|did not answer"):
            sdfmesh.mesh_scene(sdfmesh.menger(level=2), resolution=96, brick=16, client=client,
                               progress=_CloseAfter(enabled=False))
    finally:
        client.close()
        cluster.close()


def test_bad_dask_specs_are_refused():
    with pytest.raises(sdfmesh.UsageError, match="local:N needs N >= 1"):
        connect("local:0")
    with pytest.raises(sdfmesh.UsageError, match="expected local:N or a scheduler address"):
        connect("my-cluster")


def test_the_cli_streams_a_cluster_mesh_into_the_file(client, tmp_path, capsys):
    """Through a running scheduler's address, as `dask scheduler` users would: the file holds
    the same mesh as one process writes, and no temporary file is left."""
    import trimesh

    from sdfmesh import cli

    out = tmp_path / "m.ply"
    code = cli.main(["mesh", str(EXAMPLES / "menger.toml"), "-o", str(out), "--resolution", "64",
                     "--set", "sdf.level=2", "--dask", client.scheduler.address, "-q"])
    assert code == 0
    assert [p.name for p in tmp_path.iterdir()] == ["m.ply"]
    here = sdfmesh.mesh_scene(sdfmesh.load_scene(EXAMPLES / "menger.toml", ["sdf.level=2"]),
                              resolution=64)
    mesh = trimesh.load(out, force="mesh", process=False)
    assert len(mesh.faces) == here.check.triangles and len(mesh.vertices) == here.check.vertices
    assert mesh.is_watertight and mesh.volume == pytest.approx(here.check.volume, rel=1e-6)


def test_a_simplified_cluster_mesh_gets_the_whole_mesh_pass(client, tmp_path):
    """With --tolerance the client holds the small simplified bricks instead of streaming
    them, so the last pass over their seams runs as in one process: as few triangles,
    the same genus and parts, manifold3d's check, and the bound measured afterwards."""
    import json

    from sdfmesh import cli

    out, report = tmp_path / "m.3mf", tmp_path / "r.json"  # 3MF: not a streamable format
    # 160 cells: 8 bricks of 128, with seams between them for the last pass.
    code = cli.main(["mesh", str(EXAMPLES / "menger.toml"), "-o", str(out), "--resolution", "160",
                     "--set", "sdf.level=2", "--sharp", "--tolerance", "0.25vox",
                     "--dask", client.scheduler.address, "--report", str(report), "-q"])
    assert code == 0 and out.exists()
    there = json.loads(report.read_text())
    here = sdfmesh.mesh_scene(sdfmesh.load_scene(EXAMPLES / "menger.toml", ["sdf.level=2"]),
                              resolution=160, sharp=True, tolerance="0.25vox").report
    assert there["streamed_to"] is None and "manifold3d" in json.dumps(there["checks"])
    assert there["simplified"]["triangles_after"] < there["simplified"]["triangles_bricks"]
    for key in ("triangles", "genus", "components"):
        assert there[key] == here[key], key
    assert there["volume"] == pytest.approx(here["volume"], rel=1e-9)
    assert there["simplified"]["hausdorff_to_sdf_voxels"] <= 0.25


def test_a_refined_cluster_mesh_is_refined_whole_as_in_one_process(client, tmp_path):
    """With --refine the client holds the cluster's bricks whole instead of streaming
    them, and refines them as one process does: the same faces, bit for bit."""
    import json

    import trimesh

    from sdfmesh import cli

    out, report = tmp_path / "m.stl", tmp_path / "r.json"
    code = cli.main(["mesh", str(EXAMPLES / "part.toml"), "-o", str(out), "--resolution", "64",
                     "--sharp", "--refine", "--dask", client.scheduler.address,
                     "--report", str(report), "-q"])
    assert code == 0 and out.exists()
    there = json.loads(report.read_text())
    here = sdfmesh.mesh_scene(sdfmesh.load_scene(EXAMPLES / "part.toml"), resolution=64,
                              sharp=True, refine=True)
    assert there["streamed_to"] is None and there["refined"]["edges_split"] > 0
    assert there["refined"] == here.report["refined"]
    mesh = trimesh.load(out, force="mesh", process=False)
    assert len(mesh.faces) == len(here.faces)
    assert there["genus"] == here.check.genus and there["volume"] == pytest.approx(
        here.check.volume, rel=1e-9)
