"""The installed package carries its OpenCL sources (an editable install would hide this)."""

import sysconfig
from pathlib import Path

import sdfmesh
from sdfmesh.kernels import kernel_dir


def test_kernels_are_found():
    for name in ("prelude.cl", "sample.cl", "nodes/menger.cl", "nodes/noise.cl"):
        assert (kernel_dir() / name).is_file()


def test_the_bench_finds_the_example_scenes():
    from sdfmesh.bench import SCENES, examples_dir

    for _, file, _ in SCENES.values():
        if file:
            assert (examples_dir() / file).is_file()


def test_an_installed_package_reads_its_own_copy():
    package = Path(sdfmesh.__file__).resolve().parent
    site = Path(sysconfig.get_paths()["purelib"]).resolve()
    if site in package.parents:  # installed (CI installs non-editable)
        assert kernel_dir() == package / "kernels"
        from sdfmesh.bench import examples_dir
        assert examples_dir() == package / "examples"
    else:  # a source checkout: the top-level kernels/ folder
        assert kernel_dir() == package.parent / "kernels"


def test_the_live_view_finds_its_page():
    """sdfmesh/view/web/ goes into the wheel with the package (hatch's `packages`)."""
    from sdfmesh.view import WEB_ROOT, static_files

    assert WEB_ROOT == Path(sdfmesh.__file__).resolve().parent / "view" / "web"
    files = static_files()
    for url in ("/", "/index.html", "/app.js", "/style.css", "/vendor/three/three.module.js"):
        assert files[url].is_file(), url
