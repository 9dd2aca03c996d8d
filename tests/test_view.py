"""`sdfmesh view`: the server without a browser, then the page in headless Chromium.

The browser tests need Chromium (Debian's `chromium` package) and the Python
`playwright` package; they never download a browser.  In CI (the `CI`
environment variable set) a missing browser fails the run; elsewhere those
tests are skipped with the reason.
"""

from __future__ import annotations

import argparse
import http.client
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sdfmesh.cli import view as view_cli
from sdfmesh.errors import UsageError, ValidationError
from sdfmesh.view import (WEB_ROOT, Limits, OverBudget, ViewState, export_bytes, make_server,
                          serve_in_thread, static_files)

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
MENGER = EXAMPLES / "menger.toml"
SLOW_RESOLUTION = 128  # Menger level 3 at 128: a mesh job of a second or more

pytestmark = pytest.mark.device


# -- the server, in a thread, on a free port ------------------------------------------------------
@pytest.fixture(scope="module")
def server():
    state = ViewState(MENGER, ["sdf.level=2"], Limits(max_resolution=SLOW_RESOLUTION))
    srv, _thread = serve_in_thread(state, port=0)
    yield srv
    srv.shutdown()
    srv.server_close()
    state.close()


def call(srv, method, path, body=None, headers=None, raw: bytes | None = None):
    """(status, headers, body bytes); the path is sent exactly as given."""
    host, port = srv.server_address[:2]
    conn = http.client.HTTPConnection(host, port, timeout=120)
    data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
    hdrs = {"Content-Type": "application/json"} if data is not None else {}
    hdrs.update(headers or {})
    conn.request(method, path, body=data, headers=hdrs)
    res = conn.getresponse()
    out = res.status, dict(res.getheaders()), res.read()
    conn.close()
    return out


def error_of(body: bytes) -> str:
    return json.loads(body)["error"]


def camera_of(srv):
    return json.loads(call(srv, "GET", "/api/scene")[2])["camera"]


# -- files ------------------------------------------------------------------------------------------
def test_serves_the_page_and_the_vendored_three_js(server):
    status, headers, body = call(server, "GET", "/")
    assert status == 200 and headers["Content-Type"].startswith("text/html")
    assert b'"three": "/vendor/three/three.module.js"' in body
    status, headers, body = call(server, "GET", "/vendor/three/three.module.js")
    assert status == 200 and headers["Content-Type"].startswith("text/javascript")
    assert b"three.core.js" in body
    assert call(server, "GET", "/vendor/three/LICENSE")[0] == 404  # not a web file type
    assert (WEB_ROOT / "vendor" / "three" / "LICENSE").is_file()  # but it ships


@pytest.mark.parametrize("path", [
    "/../view.py", "/%2e%2e/view.py", "/..%2fview.py", "/vendor/../../view.py",
    "/vendor/three/../../../view.py", "//etc/passwd", "/../../../../../../etc/passwd",
    "/%2e%2e/%2e%2e/%2e%2e/etc/passwd", "/view.py", "/web/index.html", "/index.html/..",
    "/.%2e/cli.py", "/app.js%00.png",
    "/../server.py", "/%2e%2e/state.py", "/../../cli/__init__.py",  # the modules beside web/
])
def test_path_traversal_and_foreign_files_are_refused(server, path):
    status, _, body = call(server, "GET", path)
    assert status == 404
    assert b"import " not in body and b"root:" not in body


def test_only_files_under_the_web_folder_are_served():
    files = static_files()
    assert {"/", "/index.html", "/app.js", "/style.css"} <= set(files)
    for path in files.values():
        assert path.resolve().is_relative_to(WEB_ROOT)


def test_a_foreign_host_header_is_refused(server):
    # A page on another site that resolves its own name to 127.0.0.1 (DNS rebinding).
    status, _, body = call(server, "GET", "/api/scene", headers={"Host": "evil.example:80"})
    assert status == 403 and "loopback" in error_of(body)


def test_binds_to_loopback_by_default(tmp_path):
    parser = argparse.ArgumentParser()
    view_cli.add_parser(parser.add_subparsers())
    args = parser.parse_args(["view", str(MENGER)])
    assert (args.host, args.port) == ("127.0.0.1", 8000)
    state = ViewState(MENGER, start_worker=False)
    srv = make_server(state, port=0)  # the library's default host, too
    try:
        assert srv.server_address[0] == "127.0.0.1"
    finally:
        srv.server_close()


def test_a_port_in_use_is_a_one_line_usage_error():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        parser = argparse.ArgumentParser()
        view_cli.add_parser(parser.add_subparsers())
        with pytest.raises(UsageError) as e:
            view_cli.run(parser.parse_args(["view", str(MENGER), "--port", str(port)]))
    assert e.value.exit_code == 2
    assert str(e.value) == (f"--port {port}: 127.0.0.1:{port} is already in use; choose another "
                            "port (--port 0 picks a free one)")


def test_the_command_prints_its_address_serves_and_stops_on_ctrl_c():
    code = ("import argparse, sys; from sdfmesh.cli import view as view_cli; p = argparse.ArgumentParser(); "
            "view_cli.add_parser(p.add_subparsers()); sys.exit(view_cli.run(p.parse_args()))")
    proc = subprocess.Popen([sys.executable, "-c", code, "view", str(MENGER), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith(f"sdfmesh view: serving {MENGER} at http://127.0.0.1:"), line
        port = int(line.split("http://127.0.0.1:")[1].split("/")[0])
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        conn.request("GET", "/api/scene")
        assert json.loads(conn.getresponse().read())["name"] == "menger"
        conn.close()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# -- /api/scene ---------------------------------------------------------------------------------------
def test_scene_lists_every_numeric_parameter_with_a_range(server):
    info = json.loads(call(server, "GET", "/api/scene")[2])
    by_path = {p["path"]: p for p in info["parameters"]}
    assert set(by_path) == {"sdf.level", "sdf.size"}
    level, size = by_path["sdf.level"], by_path["sdf.size"]
    assert (level["type"], level["value"], level["step"], level["min"]) == ("int", 2, 1, 0)
    assert level["max"] > 2
    assert size["type"] == "float" and 0 < size["min"] < size["value"] < size["max"]
    assert info["view"] == {"width": 640, "height": 480}


@pytest.mark.parametrize("example", sorted(p.name for p in EXAMPLES.glob("*.toml")))
def test_every_slider_end_is_a_valid_value(example):
    """Each listed path exists, and its slider's ends pass the scene's own validation."""
    state = ViewState(EXAMPLES / example, start_worker=False)
    assert state.parameters
    for p in state.parameters:
        assert p["min"] <= p["value"] <= p["max"]
        for value in (p["min"], p["value"], p["max"]):
            scene, _ = state.scene_with({p["path"]: value})
            assert slider_value(scene, p) == pytest.approx(value)  # set where the path says


def slider_value(scene, p):
    """The value of slider `p` read back from the node at its path."""
    node = next(node for node in scene.root.walk() if node.path == p["node_path"])
    name, _, component = p["name"].partition("[")
    value = node.values[name]
    return value[int(component[:-1])] if component else value


def test_vec3_components_are_separate_sliders():
    state = ViewState(EXAMPLES / "part.toml", start_worker=False)
    paths = {p["path"] for p in state.parameters}
    assert {"sdf.children[0].children[0].size[0]", "sdf.children[0].children[0].size[2]",
            "sdf.children[2].axis[0]", "sdf.children[2].degrees"} <= paths
    scene, _ = state.scene_with({"sdf.children[0].children[0].size[1]": 0.9})
    assert scene.root.children[0].children[0].size == (2.0, 0.9, 1.4)


# -- validation ------------------------------------------------------------------------------------
@pytest.mark.parametrize("change, message", [
    ({"params": {"sdf.level": 2.5}}, "sdf.level: must be a whole number, got 2.5"),
    ({"params": {"sdf.level": -1}}, "sdf.level: must be >= 0, got -1"),
    ({"params": {"sdf.size": 0}}, "sdf.size: must be > 0, got 0"),
    ({"params": {"sdf.size": "2"}}, 'sdf.size: must be a number, got "2"'),
    ({"params": {"sdf.size": True}}, "sdf.size: must be a number, got true"),
    ({"params": {"sdf.radius": 1}}, "sdf.radius: not a numeric parameter of this scene"),
    ({"params": {"render.supersample": 8}}, "render.supersample: not a numeric parameter"),
    ({"params": {"sdf.level": 10 ** 30}}, "sdf.level: must be a finite number of sensible size"),
    ({"params": [1]}, "params: must be an object"),
    ({"camera": {"position": [0, 0, 3], "target": [0, 0, 0], "fov": 200}},
     "camera.fov: must be between 0 and 180 degrees, got 200"),
    ({"camera": {"position": [0, 0, 3], "target": [0, 0, 3]}}, "camera.target: must differ"),
    ({"camera": {"position": [0, "x", 3], "target": [0, 0, 0]}}, "camera.position: must be a list"),
    ({"shadows": "mushy"}, "render.shadows: must be one of none, hard, soft, got 'mushy'"),
    ({"reflections": 9}, "render.reflection_depth: must be <= 8, got 9"),
    ({"ao": 1}, "render.ao: must be true or false, got 1"),
    ({"width": 0}, "width: must be >= 1, got 0"),
    ({"draft": 1}, "draft: must be true or false, got 1"),
    ({"colour": "red"}, "colour: unknown field"),
])
def test_a_bad_render_parameter_is_400_naming_the_field(server, change, message):
    body = {"camera": camera_of(server), "width": 32, "height": 24, **change}
    status, _, reply = call(server, "POST", "/api/render", body)
    assert status == 400
    assert error_of(reply).startswith(message)
    assert "\n" not in error_of(reply)


def test_nan_and_non_json_are_refused(server):
    status, _, reply = call(server, "POST", "/api/render", raw=b'{"params": {"sdf.size": NaN}}')
    assert status == 400 and "not valid JSON" in error_of(reply)
    status, _, reply = call(server, "POST", "/api/render", raw=b"level=3",
                            headers={"Content-Type": "application/x-www-form-urlencoded"})
    assert status == 415
    deep = b'{"params": ' + b"[" * 5_000 + b"]" * 5_000 + b"}"  # past Python's stack
    status, _, reply = call(server, "POST", "/api/render", raw=deep)
    assert status == 400 and error_of(reply) == "the request body is nested too deeply"


@pytest.mark.parametrize("route, body, message", [
    ("/api/mesh", {"resolution": 7}, "resolution: must be >= 8, got 7"),
    ("/api/mesh", {"resolution": 32.5}, "resolution: must be a whole number"),
    ("/api/export", {"resolution": 16, "format": "exe"}, "format: must be one of stl, glb"),
    ("/api/compare", {"resolution": 16}, "camera: must be an object"),
])
def test_a_bad_mesh_request_is_400_naming_the_field(server, route, body, message):
    status, _, reply = call(server, "POST", route, body)
    assert status == 400 and error_of(reply).startswith(message)


# -- budgets ----------------------------------------------------------------------------------------
def test_an_image_over_the_pixel_budget_is_refused(server):
    body = {"camera": camera_of(server), "width": 4000, "height": 3000}
    status, _, reply = call(server, "POST", "/api/render", body)
    assert status == 413 and error_of(reply).startswith("width x height: 4000x3000")


def test_a_mesh_over_the_time_budget_is_refused(server):
    status, _, reply = call(server, "POST", "/api/mesh", {"resolution": SLOW_RESOLUTION + 1})
    assert status == 413
    assert error_of(reply).startswith(f"resolution: {SLOW_RESOLUTION + 1} is over the live "
                                      f"view's limit of {SLOW_RESOLUTION}")


def test_a_mesh_over_the_memory_budget_is_refused():
    state = ViewState(MENGER, limits=Limits(max_memory=32 * 2 ** 20), start_worker=False)
    with pytest.raises(OverBudget, match=r"^resolution: 96 needs about .* more than the memory "
                                         r"budget of 32.0 MiB"):
        state.mesh_request({"resolution": 96}, "mesh")


def test_a_huge_request_body_is_refused(server):
    status, _, reply = call(server, "POST", "/api/render", raw=b" " * (65 * 1024))
    assert status == 413 and "over the limit" in error_of(reply)


# -- images, meshes, exports -------------------------------------------------------------------------
def render(server, **change) -> np.ndarray:
    body = {"camera": camera_of(server), "width": 96, "height": 72, **change}
    status, headers, png = call(server, "POST", "/api/render", body)
    assert status == 200 and headers["Content-Type"] == "image/png"
    return np.asarray(Image.open(io.BytesIO(png)))


def test_render_returns_a_png_of_the_requested_size(server):
    img = render(server, width=80, height=50)
    assert img.shape == (50, 80, 3)
    assert img.std() > 10  # the sponge is in the picture, not just the background


def test_a_draft_stops_rays_within_a_pixel_instead_of_half():
    from dataclasses import replace

    from sdfmesh.camera import Camera
    from sdfmesh.render import RenderSettings, default_tolerance
    from sdfmesh.view import draft_tolerance

    camera = Camera(position=(0, 0, 4), target=(0, 0, 0), width=64, height=48)
    assert draft_tolerance(camera, RenderSettings()) == pytest.approx(
        2 * default_tolerance(camera))
    assert draft_tolerance(camera, replace(RenderSettings(), hit_tolerance=0.002)) == 0.004
    assert draft_tolerance(camera, replace(RenderSettings(), hit_tolerance=0.08)) == 0.1


def test_a_draft_render_is_a_png_of_the_requested_size(server):
    img = render(server, width=48, height=36, draft=True, shadows="none")
    assert img.shape == (36, 48, 3) and img.std() > 10


def test_warm_up_renders_the_draft_shapes_without_a_page():
    state = ViewState(MENGER, ["sdf.level=1"], start_worker=False)
    assert state._renderer is None
    state.warm_up((16, 32))
    assert state._renderer is not None and state._renderer.root == state.scene.root


def test_render_follows_the_parameters_and_the_lighting(server):
    base = render(server).astype(int)
    assert np.abs(render(server, params={"sdf.level": 0}).astype(int) - base).mean() > 2
    assert np.abs(render(server, shadows="none").astype(int) - base).mean() > 0.5
    assert np.array_equal(render(server), base)  # and nothing else changes it


def load_mesh(data: bytes, file_type: str):
    import trimesh

    return trimesh.load(io.BytesIO(data), file_type=file_type, force="mesh", process=False)


def test_mesh_returns_a_closed_glb_with_its_report(server):
    from sdfmesh import check_mesh

    status, headers, glb = call(server, "POST", "/api/mesh",
                                {"resolution": 24, "params": {"sdf.level": 1}})
    assert status == 200 and headers["Content-Type"] == "model/gltf-binary"
    report = json.loads(headers["X-Sdfmesh-Report"])
    mesh = load_mesh(glb, "glb")
    check = check_mesh(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces))
    assert check.manifold and check.watertight
    assert check.genus == 5 == report["genus"]  # a level-1 sponge
    assert len(mesh.faces) == report["triangles"]


def test_export_downloads_the_validated_file(server):
    from sdfmesh import check_mesh

    status, headers, data = call(server, "POST", "/api/export",
                                 {"resolution": 24, "params": {"sdf.level": 1}, "format": "stl"})
    assert status == 200
    assert headers["Content-Disposition"] == 'attachment; filename="menger.stl"'
    mesh = load_mesh(data, "stl")
    mesh.merge_vertices()  # STL stores each triangle's corners apart
    check = check_mesh(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces))
    assert check.manifold and check.watertight and check.genus == 5


def test_export_refuses_a_mesh_that_fails_validation():
    import sdfmesh
    from sdfmesh.pipeline import MeshResult

    good = sdfmesh.mesh_scene(sdfmesh.sphere(0.8), resolution=16)
    assert export_bytes(good, "stl")  # the same mesh, whole, is exported
    holed = good.faces[1:]
    broken = MeshResult(good.vertices, holed, sdfmesh.check_mesh(good.vertices, holed), good.grid,
                        good.report)
    with pytest.raises(ValidationError, match="boundary edges .*not exported"):
        export_bytes(broken, "stl")


def test_compare_reports_iou_and_hausdorff(server):
    status, _, reply = call(server, "POST", "/api/compare",
                            {"resolution": 24, "params": {"sdf.level": 1},
                             "camera": camera_of(server)})
    assert status == 200
    c = json.loads(reply)
    assert 0.8 < c["silhouette_iou"] <= 1
    assert 0 < c["hausdorff_voxels"] < 3  # a mesh within a few voxels of its SDF
    assert c["image_size"] == [160, 120]


def test_a_slow_mesh_does_not_block_rendering(server):
    """A render request sent while a large mesh job runs is answered before the mesh."""
    done = []
    mesh_reply = {}

    def slow_mesh():
        mesh_reply["status"] = call(server, "POST", "/api/mesh",
                                    {"resolution": SLOW_RESOLUTION, "params": {"sdf.level": 3}})[0]
        done.append("mesh")

    worker = server.state.worker
    thread = threading.Thread(target=slow_mesh)
    thread.start()
    while not worker._busy.locked() and thread.is_alive():  # the job has reached the worker
        threading.Event().wait(0.01)
    assert thread.is_alive()
    second = call(server, "POST", "/api/mesh", {"resolution": 16})
    render(server)
    done.append("render")
    thread.join(120)
    assert done == ["render", "mesh"] and mesh_reply["status"] == 200
    assert second[0] == 409 and "busy" in error_of(second[2])  # refused, not queued


# -- the page in headless Chromium ------------------------------------------------------------------
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def chromium_path() -> str | None:
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return None


@pytest.fixture(scope="module")
def browser():
    missing = None
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        missing = "the Python package playwright is not installed (pip install playwright)"
    executable = chromium_path()
    if missing is None and executable is None:
        missing = "Chromium is not installed (apt-get install chromium)"
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"browser tests must run in CI: {missing}")
        pytest.skip(f"no browser: {missing}")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def open_page(browser):
    """open_page(server, width, height, scale=1): the page in a window of that size and
    device pixel ratio, once its first sharp frame is shown; no page errors allowed."""
    opened = []

    def open_(srv, width=1660, height=900, scale=1):
        context = browser.new_context(viewport={"width": width, "height": height},
                                      device_scale_factor=scale, accept_downloads=True)
        page = context.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        opened.append((context, errors))
        page.goto(srv.url)
        page.wait_for_function("document.body.dataset.sharp === '1'", timeout=60_000)
        return page

    yield open_
    for context, errors in opened:
        context.close()
        assert not errors, errors


@pytest.fixture
def page(open_page, server):
    return open_page(server)


@pytest.fixture(scope="module")
def rock_server():
    state = ViewState(EXAMPLES / "rock.toml", start_worker=False)
    srv, _thread = serve_in_thread(state, port=0)
    yield srv
    srv.shutdown()
    srv.server_close()


def rect(page, selector: str) -> dict:
    return page.eval_on_selector(selector, "e => e.getBoundingClientRect().toJSON()")


def shown_size(page, selector: str) -> list[int]:
    """The element's inner size on the screen, in device pixels."""
    return page.eval_on_selector(selector, "e => [e.clientWidth, e.clientHeight].map("
                                           "v => Math.round(v * window.devicePixelRatio))")


def natural_size(page) -> list[int]:
    return page.eval_on_selector("#render-img", "img => [img.naturalWidth, img.naturalHeight]")


def overflowing(page) -> list[str]:
    """Elements that reach past the window's right edge, or scroll sideways inside."""
    return page.evaluate("""() => {
      const out = [];
      const right = document.documentElement.clientWidth;
      for (const e of document.querySelectorAll('body *')) {
        const r = e.getBoundingClientRect();
        if (r.width === 0 && r.height === 0) continue;       // not laid out (display: none)
        const style = getComputedStyle(e);
        const name = e.id ? `#${e.id}` : `${e.tagName.toLowerCase()}.${e.className}`;
        if (r.left < -0.5 || r.right > right + 0.5) out.push(`${name} spans ${r.left}..${r.right}`);
        if (style.overflowX !== 'visible' && style.textOverflow !== 'ellipsis'
            && e.scrollWidth > e.clientWidth + 1) out.push(`${name} scrolls sideways`);
      }
      const doc = document.documentElement;
      if (doc.scrollWidth > doc.clientWidth) out.push(`the page is ${doc.scrollWidth} px wide`);
      return out;
    }""")


def pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def wait_for_new_sharp_frame(page, before: int):
    page.wait_for_function(f"Number(document.body.dataset.frames) > {before} && "
                           "document.body.dataset.sharp === '1'", timeout=30_000)


def test_the_page_loads_with_a_slider_per_parameter(page):
    assert page.locator(".param").count() == 2
    assert natural_size(page) == shown_size(page, "#render-frame")
    assert page.inner_text("#status") == "ready"


# -- the layout: fitted to the window -------------------------------------------------------------
@pytest.mark.parametrize("width, height, scale", [(1280, 720, 1), (1920, 1080, 1), (1280, 720, 2)])
def test_the_page_fits_the_window_with_both_panels_in_view(open_page, server, width, height,
                                                           scale):
    page = open_page(server, width, height, scale)
    assert overflowing(page) == []
    assert page.evaluate("[window.scrollX, window.scrollY]") == [0, 0]
    for panel in (".panel:has(#render-frame)", ".panel:has(#mesh-frame)"):
        box = rect(page, panel)  # the picture and its caption
        assert box["left"] >= 0 and box["top"] >= 0, (panel, box)
        assert box["right"] <= width and box["bottom"] <= height, (panel, box)
        assert box["width"] >= 0.3 * width  # side by side, each a good part of the window
    render_box, mesh_box = rect(page, "#render-frame"), rect(page, "#mesh-frame")
    assert render_box["top"] == mesh_box["top"] and render_box["right"] < mesh_box["left"]
    assert rect(page, "#controls")["right"] <= render_box["left"]
    assert rect(page, "#mesh-bar")["right"] <= width
    # Traced at the size it is shown, in device pixels, and the mesh canvas too.
    shown = shown_size(page, "#render-frame")
    assert natural_size(page) == shown
    assert page.eval_on_selector("#mesh-canvas", "c => [c.width, c.height]") == shown
    assert abs(shown[0] / shown[1] - 4 / 3) < 0.01


def test_a_scene_with_many_parameters_fits_too(open_page):
    """The CSG part: 21 sliders and long node paths, in a column that scrolls by itself."""
    state = ViewState(EXAMPLES / "part.toml", start_worker=False)
    srv, _thread = serve_in_thread(state, port=0)
    try:
        page = open_page(srv, 1280, 720)
        assert page.locator(".param").count() == len(state.parameters) > 20
        assert overflowing(page) == []
        controls = rect(page, "#controls")
        assert controls["bottom"] <= 720
        assert page.eval_on_selector("#controls", "e => e.scrollHeight > e.clientHeight")
        for panel in (".panel:has(#render-frame)", ".panel:has(#mesh-frame)"):
            box = rect(page, panel)
            assert box["right"] <= 1280 and box["bottom"] <= 720
    finally:
        srv.shutdown()
        srv.server_close()


def test_a_narrow_window_stacks_the_panels(open_page, server):
    page = open_page(server, 700, 900)
    assert overflowing(page) == []
    render_box, mesh_box = rect(page, "#render-frame"), rect(page, "#mesh-frame")
    assert mesh_box["top"] >= render_box["bottom"]  # one above the other
    assert abs(mesh_box["left"] - render_box["left"]) < 1
    assert render_box["right"] <= 700 and render_box["width"] > 300
    assert natural_size(page) == shown_size(page, "#render-frame")


def test_a_sharp_frame_is_capped_by_the_pixel_budget(open_page, server):
    page = open_page(server, 1920, 1080, 3)  # 770 x 577 css pixels, times 3: over the budget
    budget = json.loads(call(server, "GET", "/api/scene")[2])["limits"]["max_pixels"]
    shown = shown_size(page, "#render-frame")
    assert shown[0] * shown[1] > budget
    width, height = natural_size(page)
    assert width * height <= budget
    assert width * height > 0.98 * budget  # as large as the budget allows
    assert abs(width / height - shown[0] / shown[1]) < 0.01


def test_resizing_the_window_renders_at_the_new_size(open_page, server):
    page = open_page(server, 1280, 720)
    first = natural_size(page)
    frames = int(page.evaluate("document.body.dataset.frames"))
    page.set_viewport_size({"width": 1920, "height": 1080})
    wait_for_new_sharp_frame(page, frames)
    page.wait_for_function("document.getElementById('render-img').naturalWidth > "
                           f"{first[0]}", timeout=30_000)
    assert natural_size(page) == shown_size(page, "#render-frame") != first
    assert overflowing(page) == []


def test_a_slider_change_produces_a_new_image(page):
    before = pixels(page.locator("#render-img").screenshot())
    frames = int(page.evaluate("document.body.dataset.frames"))
    page.eval_on_selector('input[aria-label="sdf.level"]',
                          "s => { s.value = '0'; s.dispatchEvent(new Event('input')); }")
    wait_for_new_sharp_frame(page, frames)
    after = pixels(page.locator("#render-img").screenshot())
    changed = np.abs(after - before).sum(axis=2) > 30
    assert changed.mean() > 0.02  # level 2 -> 0: the holes close
    assert page.input_value('input[aria-label="sdf.level value"]') == "0"


def test_dragging_orbits_with_drafts_then_sharpens(page):
    before = pixels(page.locator("#render-img").screenshot())
    frames = int(page.evaluate("document.body.dataset.frames"))
    box = page.locator("#render-frame").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    for step in range(1, 13):
        page.mouse.move(x + 12 * step, y + 2 * step)
        page.wait_for_timeout(25)
    page.wait_for_function("Number(document.body.dataset.drafts || 0) > 0", timeout=30_000)
    page.mouse.up()
    wait_for_new_sharp_frame(page, frames)
    assert natural_size(page) == shown_size(page, "#render-frame")
    after = pixels(page.locator("#render-img").screenshot())
    assert (np.abs(after - before).sum(axis=2) > 30).mean() > 0.02  # the sponge turned


def test_the_mesh_panel_draws_with_the_same_camera(page):
    page.fill("#resolution", "32")
    page.click("#mesh-button")
    page.wait_for_function("document.body.dataset.compare === 'ready'", timeout=60_000)
    mesh = pixels(page.locator("#mesh-canvas").screenshot())
    traced = pixels(page.locator("#render-img").screenshot())
    assert mesh.std() > 10  # not a blank canvas
    # Both panels clear to the same background; the silhouettes must agree.
    background = traced[2, 2]
    assert np.abs(mesh[2, 2] - background).sum() <= 6
    mesh_fg = np.abs(mesh - background).sum(axis=2) > 24
    traced_fg = np.abs(traced - background).sum(axis=2) > 24
    assert mesh_fg.mean() > 0.1
    assert (mesh_fg & traced_fg).sum() / (mesh_fg | traced_fg).sum() > 0.9
    assert 0.8 < float(page.inner_text("#iou")) <= 1
    assert "closed manifold" in page.inner_text("#mesh-info")


def test_export_downloads_a_file_that_validates(page, tmp_path):
    import trimesh

    from sdfmesh import check_mesh

    page.fill("#resolution", "24")
    with page.expect_download(timeout=60_000) as download:
        page.click("#export-button")
    assert download.value.suggested_filename == "menger.stl"
    path = tmp_path / "menger.stl"
    download.value.save_as(path)
    mesh = trimesh.load(path, force="mesh")  # merges the STL's corners
    check = check_mesh(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces))
    assert check.manifold and check.watertight


def drag_slider_to_the_right(page, path: str, moves: int = 20):
    """Press the slider's thumb with the mouse, move it to the right end in steps, and
    return while the button is still down."""
    slider = page.locator(f'input[type=range][aria-label="{path}"]')
    box = slider.bounding_box()
    low, high, value = slider.evaluate("s => [s.min, s.max, s.value].map(Number)")
    left, right = box["x"] + 6, box["x"] + box["width"] - 6
    x = left + (right - left) * (value - low) / (high - low)
    y = box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    for i in range(1, moves + 1):
        page.mouse.move(x + (right + 10 - x) * i / moves, y)
        page.wait_for_timeout(30)


def test_dragging_a_noise_slider_shows_drafts_then_the_sharp_image(open_page, rock_server):
    page = open_page(rock_server, 1280, 720)
    sharp_size = natural_size(page)
    start = page.input_value('input[aria-label="sdf.amplitude value"]')
    before = pixels(page.locator("#render-img").screenshot())
    frames = int(page.evaluate("document.body.dataset.frames"))
    drag_slider_to_the_right(page, "sdf.amplitude")
    # While the button is held, what arrives are drafts: no sharp frame is asked for.
    page.wait_for_function(f"Number(document.body.dataset.frames) > {frames} && "
                           "document.body.dataset.sharp === '0'", timeout=60_000)
    page.wait_for_timeout(400)  # longer than the page's pause before a sharp frame
    assert page.evaluate("document.body.dataset.sharp") == "0"
    slider = page.eval_on_selector('input[aria-label="sdf.amplitude"]',
                                   "s => [s.value, s.max].map(Number)")
    assert slider[0] > 0.9 * slider[1]  # at the right end (as near as its step allows)
    field = page.input_value('input[aria-label="sdf.amplitude value"]')
    assert float(field) == slider[0] and field != start
    during = int(page.evaluate("document.body.dataset.frames"))
    page.mouse.up()
    wait_for_new_sharp_frame(page, during)
    log = page.evaluate("window.sdfmeshFrames")
    drafts = [f for f in log if f["draft"]]
    assert drafts and not log[-1]["draft"]
    assert all(f["width"] <= sharp_size[0] for f in drafts)
    assert natural_size(page) == sharp_size  # sharp again, at the panel's size
    after = pixels(page.locator("#render-img").screenshot())
    assert (np.abs(after - before).sum(axis=2) > 30).mean() > 0.02  # the rock got rougher
