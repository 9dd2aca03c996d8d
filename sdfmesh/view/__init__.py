"""`sdfmesh view`: the live view in the browser.

    sdfmesh view examples/menger.toml [--port 8000]

A small HTTP server (the standard library's ThreadingHTTPServer: the routes
are few and simple, and it adds no dependency) that serves the page in
`sdfmesh/view/web/` and five JSON routes:

    GET  /api/scene    the scene's numeric parameters with slider ranges, the camera,
                       the lighting and the limits
    POST /api/render   parameters + camera + lighting -> PNG (image/png); the tracer's
                       time in the X-Render-Ms header.  "draft": true (the page's frames
                       while a slider or the camera moves) stops rays within a pixel of
                       the surface instead of half a pixel: cheaper for high-L scenes,
                       the silhouette at most about a pixel fuller
    POST /api/mesh     parameters + resolution -> GLB (model/gltf-binary); a summary of
                       the mesh report in the X-Sdfmesh-Report header (JSON)
    POST /api/export   the same validated export as `sdfmesh mesh`, as a download;
                       422 with the reason for a mesh that fails validation
    POST /api/compare  IoU and Hausdorff of the current mesh against the SDF (JSON)

Every error is JSON {"error": "<one line naming the field>"} with status 400 (a bad
parameter), 413 (over the memory or time budget), 409 (a mesh is already being
made), 422 (the mesh failed validation), 504 (the mesh ran past its time limit).

Safety on a shared machine:
* it binds to 127.0.0.1 unless told otherwise, and then answers only requests whose
  Host header names the loopback address (a web page elsewhere cannot reach it by
  a DNS rebinding);
* it serves only the files it found under `sdfmesh/view/web/` at start (a fixed table:
  no request path is ever joined to a folder);
* each parameter is applied with `scene.apply_override` to a copy of the scene table
  and validated by `scene_from_table`, exactly like `--set` on a scene file; only the
  numeric parameters listed by /api/scene may be set;
* images are limited in pixels, meshes in resolution (time) and memory, and a mesh
  job that runs past its time limit is stopped;
* meshing runs in a worker process, so a slow mesh never holds up rendering (which
  stays in this process, one frame at a time on the OpenCL device).

One module a job: sliders.py (the slider model), requests.py (what the page may send
and the status of each refusal), state.py (the scene, images and mesh jobs), worker.py
(the mesh worker process) and server.py (HTTP and the static page in web/).
"""

from .requests import Limits, OverBudget, RequestError, error_status
from .server import WEB_ROOT, ViewServer, make_server, serve_in_thread, static_files
from .sliders import list_parameters, nice_step, slider_range
from .state import (COMPARE_HEIGHT, COMPARE_WIDTH, VIEW_HEIGHT, VIEW_WIDTH, ViewState,
                    draft_tolerance, png_bytes)
from .worker import MeshWorker, export_bytes, worker_main

__all__ = ["Limits", "OverBudget", "RequestError", "error_status", "WEB_ROOT", "ViewServer",
           "make_server", "serve_in_thread", "static_files", "list_parameters", "nice_step",
           "slider_range", "COMPARE_HEIGHT", "COMPARE_WIDTH", "VIEW_HEIGHT", "VIEW_WIDTH",
           "ViewState", "draft_tolerance", "png_bytes", "MeshWorker", "export_bytes",
           "worker_main"]
