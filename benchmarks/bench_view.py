"""Frames per second of the live view (`sdfmesh view`) through its HTTP API.

    python benchmarks/bench_view.py [--runs 9] [--screenshot docs/images/view.png]

For each scene the server renders frames as the page asks for them while the
camera orbits: the sharp frame at the view's default size (640 x 480) and the
draft the page sends while moving (half that on each side).  Each figure is the
median of several requests after a warm-up; a request's time is the whole round
trip (JSON in, tracing, PNG encoding, HTTP), and the tracer's own share comes
from the X-Render-Ms header.  Prints a Markdown table and writes it to
benchmarks/results/view.md.

--screenshot also takes the README's picture of the page in headless Chromium
(Debian's chromium and the playwright package).
"""

from __future__ import annotations

import argparse
import http.client
import json
import math
import statistics
import time
from pathlib import Path

from sdfmesh.view import VIEW_HEIGHT, VIEW_WIDTH, ViewState, serve_in_thread

ROOT = Path(__file__).resolve().parent.parent
SCENES = [("Menger sponge, level 3", "menger.toml"), ("Mandelbulb", "mandelbulb.toml"),
          ("CSG part", "part.toml"), ("fBM rock", "rock.toml")]
SIZES = [("sharp", VIEW_WIDTH, VIEW_HEIGHT), ("draft (moving)", VIEW_WIDTH // 2, VIEW_HEIGHT // 2)]
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def orbiting(camera: dict, degrees: float) -> dict:
    """The camera turned about the vertical axis through its target."""
    (x, y, z), (tx, _, tz) = camera["position"], camera["target"]
    a = math.radians(degrees)
    dx, dz = x - tx, z - tz
    return {**camera, "position": [tx + dx * math.cos(a) + dz * math.sin(a), y,
                                   tz - dx * math.sin(a) + dz * math.cos(a)]}


def timed_frames(conn, camera: dict, width: int, height: int, runs: int):
    """Median seconds per request and per traced frame, one frame per 3 degrees of orbit."""
    total, traced = [], []
    for k in range(runs + 1):
        body = json.dumps({"camera": orbiting(camera, 3.0 * k), "width": width, "height": height})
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


def measure(runs: int) -> str:
    rows = []
    for label, file in SCENES:
        state = ViewState(ROOT / "examples" / file, start_worker=False)
        server, _ = serve_in_thread(state, port=0)
        conn = http.client.HTTPConnection(*server.server_address[:2], timeout=600)
        conn.request("GET", "/api/scene")
        camera = json.loads(conn.getresponse().read())["camera"]
        cells = []
        for _, w, h in SIZES:
            request, traced = timed_frames(conn, camera, w, h, runs)
            cells.append(f"{1 / request:.1f} fps ({1000 * request:.0f} ms, tracing {1000 * traced:.0f})")
        conn.close()
        server.shutdown()
        server.server_close()
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    from sdfmesh.runtime import default_runtime

    header = "| scene | " + " | ".join(f"{name} {w}x{h}" for name, w, h in SIZES) + " |"
    lines = [f"The live view through its HTTP API: frames per second (median of {runs} requests "
             f"while orbiting; in brackets the request time and the tracer's share, in ms), "
             f"each scene with its own lighting (hard shadows), on "
             f"{default_runtime().info.label}.", "", header, "|---|---|---|", *rows]
    return "\n".join(lines) + "\n"


def screenshot(path: Path):
    """The page with the Menger sponge, soft shadows and AO, and a mesh at 96."""
    from playwright.sync_api import sync_playwright

    import os

    os.chdir(ROOT)  # the page shows the scene's path as given: keep it short
    state = ViewState("examples/menger.toml")
    server, _ = serve_in_thread(state, port=0)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1680, "height": 700})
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
    p.add_argument("--screenshot", type=Path, help="also write a screenshot of the page here")
    args = p.parse_args(argv)
    table = measure(args.runs)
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
