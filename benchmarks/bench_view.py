"""Frames per second of the live view (`sdfmesh view`): its HTTP API, and drafts while a
slider is dragged in the page.

    python benchmarks/bench_view.py [--runs 9] [--drags 3] [--window 1280x720 ...]
                                    [--no-browser] [--screenshot docs/images/view.png]

1. The HTTP API.  For each example scene (examples/*.toml) the server renders frames
   as the page asks for them while the camera orbits: the sharp frame at 640 x 480 with
   the scene's own lighting, and a frame at 320 x 240 with the draft lighting (no
   shadows, reflections or AO, and "draft": true).  Each figure is the median of several requests after a
   warm-up; a request's time is the whole round trip (JSON in, tracing, PNG encoding,
   HTTP), and the tracer's own share comes from the X-Render-Ms header.

2. Dragging a slider in the page.  Headless Chromium (Debian's chromium and the
   playwright package) opens the page at each --window (default 1280x720 and
   1920x1080; device pixel ratio 1); a mouse
   drags a slider of the scene from its value to the right end and back to the left
   end over --seconds, --drags times.  The page logs each frame it shows
   (window.sdfmeshFrames: a frame counts once its PNG is decoded); the draft rate is
   1000 / the median interval between draft frames shown during the drags, pooled
   over the drags; the table also gives the 90th percentile interval, the drafts'
   median size, and the sharp frame that follows the release.  Browser and server
   share this machine's cores, as they do for a user.

Prints Markdown tables and writes them to benchmarks/results/view.md.
--screenshot also takes the README's picture of the page.
"""

from __future__ import annotations

import argparse
import http.client
import json
import math
import os
import statistics
import time
from pathlib import Path

from sdfmesh.view import VIEW_HEIGHT, VIEW_WIDTH, ViewState, serve_in_thread

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))
# The slider each scene's drag moves: the first float parameter, and for the rock the
# fBM parameters a person tunes (amplitude, Hurst exponent, domain warp, octaves).
DRAGGED = {"rock": ["sdf.amplitude", "sdf.hurst", "sdf.warp", "sdf.octaves"]}
SIZES = [("sharp", VIEW_WIDTH, VIEW_HEIGHT, {}),
         ("as a draft", VIEW_WIDTH // 2, VIEW_HEIGHT // 2,
          {"shadows": "none", "reflections": 0, "ao": False, "draft": True})]
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def orbiting(camera: dict, degrees: float) -> dict:
    """The camera turned about the vertical axis through its target."""
    (x, y, z), (tx, _, tz) = camera["position"], camera["target"]
    a = math.radians(degrees)
    dx, dz = x - tx, z - tz
    return {**camera, "position": [tx + dx * math.cos(a) + dz * math.sin(a), y,
                                   tz - dx * math.sin(a) + dz * math.cos(a)]}


def timed_frames(conn, camera: dict, width: int, height: int, lighting: dict, runs: int):
    """Median seconds per request and per traced frame, one frame per 3 degrees of orbit."""
    total, traced = [], []
    for k in range(runs + 1):
        body = json.dumps({"camera": orbiting(camera, 3.0 * k), "width": width, "height": height,
                           **lighting})
        start = time.perf_counter()
        conn.request("POST", "/api/render", body=body, headers={"Content-Type": "application/json"})
        res = conn.getresponse()
        res.read()
        if res.status != 200:
            raise SystemExit(f"render failed: {res.status}")
        if k:  # the first is a warm-up (program build, caches)
            total.append(time.perf_counter() - start)
            traced.append(float(res.getheader("X-Render-Ms")) / 1000)
    return statistics.median(total), statistics.median(traced)


def serving(file: Path, warm: bool = False):
    """A server for the scene; warm: as `sdfmesh view` starts, the drafts' work-group
    shapes prepared (ViewState.warm_up) before the page opens."""
    state = ViewState(file, start_worker=False)
    if warm:
        state.warm_up()
    server, _ = serve_in_thread(state, port=0)
    return state, server


def measure_api(runs: int) -> str:
    rows = []
    for file in EXAMPLES:
        state, server = serving(file)
        conn = http.client.HTTPConnection(*server.server_address[:2], timeout=600)
        conn.request("GET", "/api/scene")
        camera = json.loads(conn.getresponse().read())["camera"]
        cells = []
        for _, w, h, lighting in SIZES:
            request, traced = timed_frames(conn, camera, w, h, lighting, runs)
            cells.append(f"{1 / request:.1f} fps ({1000 * request:.0f} ms, tracing "
                         f"{1000 * traced:.0f})")
        conn.close()
        server.shutdown()
        server.server_close()
        rows.append(f"| {file.name} | {state.settings.shadows} | " + " | ".join(cells) + " |")
    header = ("| scene | its shadows | " + " | ".join(f"{name} {w}x{h}" for name, w, h, _ in SIZES)
              + " |")
    return "\n".join([
        f"The HTTP API: frames per second (median of {runs} requests while orbiting; in "
        "brackets the request time and the tracer's share, in ms). Sharp: the scene's own "
        "lighting; as a draft: no shadows, reflections or AO, and `draft: true` (rays stop "
        "within a pixel of the surface), as the page sends while a slider moves.", "",
        header, "|---|---|---|---|", *rows]) + "\n"


# -- dragging a slider in the page -------------------------------------------------------------
def drag_slider(page, path: str, seconds: float):
    """Press the slider's thumb, sweep to the right end, to the left end, release."""
    slider = page.locator(f'input[type=range][aria-label="{path}"]')
    box = slider.bounding_box()
    lo, hi, value = slider.evaluate("s => [s.min, s.max, s.value].map(Number)")
    inset = 6  # the thumb's half width: the ends of its travel
    left, right = box["x"] + inset, box["x"] + box["width"] - inset
    x0 = left + (right - left) * (value - lo) / (hi - lo) if hi > lo else left
    y = box["y"] + box["height"] / 2
    page.mouse.move(x0, y)
    page.mouse.down()
    moves = max(8, int(seconds * 60))  # about one move per display frame
    legs = [(x0, right, abs(right - x0)), (right, left, right - left)]
    total = sum(length for *_, length in legs) or 1
    start = time.perf_counter()
    done = 0.0
    for a, b, length in legs:
        n = max(1, round(moves * length / total))
        for i in range(1, n + 1):
            page.mouse.move(a + (b - a) * i / n, y)
            done += length / n
            # keep to the sweep's clock, whatever each move costs
            wait = start + seconds * done / total - time.perf_counter()
            if wait > 0:
                page.wait_for_timeout(1000 * wait)
    page.mouse.up()


def frames_since(page, since: float) -> list[dict]:
    return page.evaluate(f"window.sdfmeshFrames.filter(f => f.at > {since})")


def measure_drag(page, path: str, seconds: float, drags: int) -> dict:
    """Medians over `drags` timed drags (after one untimed): the draft round trip (request
    sent to picture decoded), the interval between drafts shown, the drafts' pixels, and the
    round trip of the sharp frame after the release."""
    trips, intervals, pixels, sharp_ms, counts = [], [], [], [], []
    for k in range(drags + 1):  # the first drag is a warm-up
        page.wait_for_function("document.body.dataset.sharp === '1'", timeout=300_000)
        frames_before = int(page.evaluate("document.body.dataset.frames"))
        t0 = page.evaluate("performance.now()")
        drag_slider(page, path, seconds)
        t1 = page.evaluate("performance.now()")
        page.wait_for_function(f"Number(document.body.dataset.frames) > {frames_before} && "
                               "document.body.dataset.sharp === '1'", timeout=300_000)
        frames = frames_since(page, t0)
        drafts = [f for f in frames if f["draft"] and f["at"] <= t1]
        sharp = [f for f in frames if not f["draft"] and f["at"] > t1]
        if k == 0:
            continue
        counts.append(len(drafts))
        trips += [f["ms"] for f in drafts]
        intervals += [b["at"] - a["at"] for a, b in zip(drafts, drafts[1:])]
        pixels += [f["width"] * f["height"] for f in drafts]
        if sharp:
            sharp_ms.append(sharp[-1]["ms"])
        page.wait_for_timeout(300)
    return {"trip": statistics.median(trips), "p90": percentile(trips, 0.9),
            "shown": 1000 / statistics.median(intervals), "drafts": statistics.median(counts),
            "pixels": statistics.median(pixels),
            "sharp_ms": statistics.median(sharp_ms) if sharp_ms else float("nan")}


def percentile(values, q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def dragged_sliders(state: ViewState) -> list[str]:
    name = Path(state.scene.source).stem
    if name in DRAGGED:
        return DRAGGED[name]
    return [next(p["path"] for p in state.parameters if p["type"] == "float")]


def measure_drags(window: tuple[int, int], seconds: float, drags: int) -> str:
    from playwright.sync_api import sync_playwright

    rows = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium(), args=CHROMIUM_ARGS)
        for file in EXAMPLES:
            state, server = serving(file, warm=True)
            context = browser.new_context(viewport={"width": window[0], "height": window[1]})
            page = context.new_page()
            page.goto(server.url)
            page.wait_for_function("document.body.dataset.sharp === '1'", timeout=300_000)
            sharp = page.evaluate("[document.body.dataset.width, document.body.dataset.height]")
            for path in dragged_sliders(state):
                r = measure_drag(page, path, seconds, drags)
                width, height = int(sharp[0]), int(sharp[1])
                side = math.sqrt(r["pixels"] * height / width)
                rows.append(f"| {file.name} | `{path}` | **{1000 / r['trip']:.1f}** | "
                            f"{r['trip']:.0f} ({r['p90']:.0f}) | {r['shown']:.1f} | "
                            f"{r['drafts']:.0f} | {side * width / height:.0f}x{side:.0f} | "
                            f"{width}x{height}, {r['sharp_ms']:.0f} ms |")
                print(rows[-1], flush=True)
            context.close()
            server.shutdown()
            server.server_close()
        browser.close()
    return "\n".join([
        f"Dragging a slider in the page (headless Chromium, window {window[0]}x{window[1]}, "
        f"device pixel ratio 1; {drags} timed drags of {seconds:g} s each, value -> right end "
        "-> left end, after one untimed). Draft rate: 1000 / the median draft round trip "
        "(request sent to picture decoded: the rate the view keeps up while input keeps "
        "coming); in brackets the median and 90th percentile round trip. Shown/s: drafts "
        "shown per second during the drags (1000 / the median interval; an integer slider "
        "has few values, so fewer inputs than frames it could draw). Then drafts per drag, "
        "their median size, and the sharp frame after the release (its size, round trip).", "",
        "| scene | slider | draft rate, fps | round trip ms, median (p90) | shown/s | "
        "drafts per drag | draft size | sharp frame |", "|---|---|---|---|---|---|---|---|",
        *rows]) + "\n"


def chromium() -> str:
    import shutil

    for name in ("chromium", "chromium-browser"):
        if shutil.which(name):
            return shutil.which(name)
    raise SystemExit("Chromium is not installed (apt-get install chromium)")


def screenshot(path: Path):
    """The page with the Menger sponge, soft shadows and AO, and a mesh at 96."""
    from playwright.sync_api import sync_playwright

    os.chdir(ROOT)  # the page shows the scene's path as given: keep it short
    state = ViewState("examples/menger.toml")
    server, _ = serve_in_thread(state, port=0)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium(), args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 720})
            page.goto(server.url)
            page.wait_for_function("document.body.dataset.sharp === '1'", timeout=60_000)
            page.click('#shadows label:has(input[value="soft"])')
            page.check("#ao")
            page.fill("#resolution", "96")
            page.click("#mesh-button")
            page.wait_for_function("document.body.dataset.compare === 'ready'", timeout=300_000)
            page.wait_for_function("document.body.dataset.sharp === '1'", timeout=60_000)
            time.sleep(0.5)
            path.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(path))
            browser.close()
    finally:
        server.shutdown()
        server.server_close()
        state.close()


def main(argv=None) -> str:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=9, help="timed requests per figure (median)")
    p.add_argument("--drags", type=int, default=3, help="timed drags per slider")
    p.add_argument("--seconds", type=float, default=3.0, help="length of one drag")
    p.add_argument("--window", action="append", metavar="WIDTHxHEIGHT",
                   help="browser window (repeatable; default 1280x720 and 1920x1080)")
    p.add_argument("--no-browser", action="store_true", help="only the HTTP API table")
    p.add_argument("--screenshot", type=Path, help="also write a screenshot of the page here")
    args = p.parse_args(argv)
    from sdfmesh.runtime import default_runtime

    windows = [tuple(int(v) for v in w.lower().split("x"))
               for w in args.window or ["1280x720", "1920x1080"]]
    load_before = os.getloadavg()[0]
    parts = []
    if not args.no_browser:
        for window in windows:
            parts += [measure_drags(window, args.seconds, args.drags), ""]
    parts.append(measure_api(args.runs))
    head = (f"The live view on {default_runtime().info.label}, {os.cpu_count()} cores; load "
            f"average {load_before:.1f} at the start and {os.getloadavg()[0]:.1f} at the end "
            "(other work on the machine slows every figure).")
    table = "\n".join([head, "", *parts])
    out = ROOT / "benchmarks" / "results" / "view.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(table)
    print(table, end="")
    if args.screenshot:
        screenshot(args.screenshot)
        print(f"wrote {args.screenshot}")
    return table


if __name__ == "__main__":
    main()
