"""`sdfmesh bench` runs its sweep and writes what it says; bad flags are refused."""

import json

import pytest

from sdfmesh import cli


@pytest.mark.device
def test_a_small_sweep_writes_table_json_and_plot(tmp_path, capsys):
    code = cli.main(["bench", "--scenes", "sphere", "--resolutions", "24", "--repeat", "1",
                     "--methods", "sdfmesh,skimage+strict,numpy+skimage", "--out", str(tmp_path)])
    assert code == 0
    out = capsys.readouterr().out
    assert f"wrote {tmp_path / 'bench.md'}" in out
    records = json.loads((tmp_path / "bench.json").read_text())
    assert [r["method"] for r in records] == ["sdfmesh", "skimage+strict", "numpy+skimage"]
    fast, reference, baseline = records
    assert fast["triangles"] == reference["triangles"] == baseline["triangles"]  # one grid, one mesh
    assert fast["closed"] and reference["closed"] and baseline["closed"] is None
    assert "manifold3d MeshGL.merge()" in fast["checks"]
    assert "manifold3d Manifold()" in reference["checks"]
    assert "export" in fast["timings"]
    assert "| sdfmesh |" in (tmp_path / "bench.md").read_text().split("Stages")[1]
    for r in records:  # a sphere at 24 cells: well under a voxel, volume within a percent
        assert 0 < r["hausdorff_voxels"] < 0.5 and abs(r["volume_error"]) < 0.01
    assert (tmp_path / "bench.png").stat().st_size > 10_000


@pytest.mark.parametrize("args,message", [
    (["--scenes", "teapot"], "--scenes: unknown scene 'teapot'"),
    (["--methods", "magic"], "--methods: unknown method 'magic'"),
    (["--resolutions", "big"], "--resolutions: expected numbers"),
    (["--repeat", "0"], "--repeat: must be >= 1"),
])
def test_bad_bench_flags_exit_2(args, message, capsys, tmp_path):
    assert cli.main(["bench", *args, "--out", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err


def test_fogleman_sdf_is_left_out_when_it_is_not_installed(tmp_path, monkeypatch):
    from sdfmesh import bench

    monkeypatch.setattr(bench, "fogleman_available", lambda: False)
    calls = []
    monkeypatch.setattr(bench, "_child", lambda args: calls.append(args[3]) or {})
    monkeypatch.setattr(bench, "_record", lambda key, res, method, runs, work: {})
    monkeypatch.setattr(bench, "row", lambda r: "")
    bench.sweep(["sphere"], [24], ["dense", "fogleman-sdf"], 1, tmp_path, log=lambda line: None)
    assert calls == ["dense"]


def test_methods_runs_are_interleaved(tmp_path, monkeypatch):
    """Run 1 of every method, then run 2 of every method: a slow spell hits all alike."""
    from sdfmesh import bench

    calls, recorded = [], []
    monkeypatch.setattr(bench, "_child", lambda args: calls.append(args[3]) or {"time": 1.0})
    monkeypatch.setattr(bench, "_record",
                        lambda key, res, method, runs, work: recorded.append((method, len(runs))))
    monkeypatch.setattr(bench, "row", lambda r: "")
    bench.sweep(["sphere"], [24], ["sdfmesh", "dense"], 2, tmp_path, log=lambda line: None)
    assert calls == ["sdfmesh", "dense", "sdfmesh", "dense"]
    assert recorded == [("sdfmesh", 2), ("dense", 2)]
