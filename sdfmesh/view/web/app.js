// The live view: sliders from /api/scene, the sphere-traced image from /api/render, and the
// mesh from /api/mesh drawn by three.js with the same camera (sdfmesh/camera.py: vertical
// field of view in degrees, the camera looking from `position` at `target`, `up` on top).
import * as THREE from 'three';
import { GLTFLoader } from '/vendor/three/addons/loaders/GLTFLoader.js';

const $ = (id) => document.getElementById(id);
const STILL_AFTER_MS = 150;      // no input for this long: the view is still, send a sharp frame
const DRAFT_TARGET_MS = 60;      // drafts aim at about 15 frames per second (the goal: >= 10)
const MIN_DRAFT_WIDTH = 48;      // drafts are multiples of 16 pixels wide (see view/state.py)
const MIN_DRAFT_PIXELS = 48 * 36;
// A draft is traced without shadows, reflections or ambient occlusion, with rays stopping
// within a pixel of the surface (view/__init__.py: "draft"), at the size that keeps it near
// DRAFT_TARGET_MS; the sharp frame after the input stops has the full lighting.
const DRAFT_LIGHTING = { shadows: 'none', reflections: 0, ao: false };
const FRAME_LOG = 600;           // window.sdfmeshFrames keeps the last frames (benchmarks, tests)

const state = {
  info: null,                    // /api/scene
  params: {},                    // path -> value
  lighting: { shadows: 'hard', reflections: 0, ao: false },
  time: { on: false, value: 0, playing: false },
  orbit: null,
  meshStale: false,
  busy: false,                   // a mesh, export or comparison is running
};

// -- the shared camera ----------------------------------------------------------------------
const vec = {
  add: (a, b) => a.map((x, i) => x + b[i]),
  sub: (a, b) => a.map((x, i) => x - b[i]),
  scale: (a, s) => a.map((x) => x * s),
  dot: (a, b) => a.reduce((s, x, i) => s + x * b[i], 0),
  cross: (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]],
  norm: (a) => Math.hypot(...a),
  unit: (a) => vec.scale(a, 1 / vec.norm(a)),
};

// An orbit about `target` around the `up` axis: yaw turns about up, pitch tilts toward it.
function orbitFrom(camera) {
  const up = vec.unit(camera.up);
  const rel = vec.sub(camera.position, camera.target);
  const distance = vec.norm(rel);
  const along = vec.dot(rel, up);
  let flat = vec.sub(rel, vec.scale(up, along));
  if (vec.norm(flat) < 1e-9 * distance) flat = Math.abs(up[0]) < 0.9 ? vec.cross(up, [1, 0, 0]) : vec.cross(up, [0, 1, 0]);
  const ahead = vec.unit(flat);
  return {
    target: camera.target.slice(), up, ahead, side: vec.cross(up, ahead), fov: camera.fov,
    yaw: 0, pitch: Math.asin(Math.max(-1, Math.min(1, along / distance))), distance, home: distance,
  };
}

function cameraOf(orbit) {
  const c = Math.cos(orbit.pitch);
  const dir = vec.add(vec.add(vec.scale(orbit.ahead, c * Math.cos(orbit.yaw)),
    vec.scale(orbit.side, c * Math.sin(orbit.yaw))), vec.scale(orbit.up, Math.sin(orbit.pitch)));
  return { position: vec.add(orbit.target, vec.scale(dir, orbit.distance)), target: orbit.target,
    up: orbit.up, fov: orbit.fov };
}

function timeColor(t, look) {  // sdfmesh.render.time_color
  return look.color_rates.map((r, i) => 0.5 - 0.5 * Math.cos(r * t + look.color_phases[i]));
}

function baseColor() {
  const look = state.info.look;
  return state.time.on ? timeColor(state.time.value, look) : look.color;
}

// -- requests ---------------------------------------------------------------------------------
async function post(path, body) {
  const res = await fetch(path, { method: 'POST', headers: { 'Content-Type': 'application/json' },
    body: JSON.stringify(body) });
  if (!res.ok) {
    let message = `${res.status} ${res.statusText}`;
    try { message = (await res.json()).error || message; } catch (e) { /* not JSON */ }
    throw new RequestFailed(res.status, message);
  }
  return res;
}

class RequestFailed extends Error {
  constructor(status, message) { super(message); this.status = status; }
}

function setStatus(text, kind = '') {
  const el = $('status');
  el.textContent = text;
  el.className = `status ${kind}`;
}

// A refused parameter names its path ("sdf.level: must be ..."): mark that row.
function showError(error) {
  setStatus(error.message, 'error');
  document.querySelectorAll('.param.invalid').forEach((row) => row.classList.remove('invalid'));
  const path = error.message.split(':')[0];
  const row = document.querySelector(`.param[data-path="${CSS.escape(path)}"]`);
  if (row) row.classList.add('invalid');
}

function clearError() {
  if ($('status').classList.contains('error')) setStatus('ready');
  document.querySelectorAll('.param.invalid').forEach((row) => row.classList.remove('invalid'));
}

// -- the sphere-traced panel: low resolution while moving, sharp when still -------------------
// `dragging`: a pointer holds a picture (orbit) or a slider; the frames stay drafts until it lets go.
const live = { inFlight: false, dirty: false, lastInput: 0, dragging: false, draftPixels: null,
  sharpTimer: null, frames: 0, url: null, shownSharp: null };
window.sdfmeshFrames = [];       // {at, draft, width, height, ms, renderMs}: performance.now() ms

// The sharp frame: the picture's displayed size in device pixels, within the server's budget
// (max_pixels, max_side), keeping the panel's shape.
function sharpSize() {
  const frame = $('render-frame');
  const dpr = window.devicePixelRatio || 1;
  const cssWidth = frame.clientWidth || state.info.view.width;
  const cssHeight = frame.clientHeight || state.info.view.height;
  let width = Math.max(16, Math.round(cssWidth * dpr));
  let height = Math.max(12, Math.round(cssHeight * dpr));
  const { max_pixels: maxPixels, max_side: maxSide } = state.info.limits;
  const shrink = Math.min(1, Math.sqrt(maxPixels / (width * height)), maxSide / Math.max(width, height));
  if (shrink < 1) {
    width = Math.max(16, Math.floor(width * shrink));
    height = Math.max(12, Math.floor(height * shrink));
  }
  return { width, height };
}

// A draft: the sharp frame's shape with about live.draftPixels pixels.
function draftSize(sharp) {
  const all = sharp.width * sharp.height;
  const pixels = Math.min(all, live.draftPixels ?? all / 4);
  const s = Math.sqrt(pixels / all);
  const width = Math.min(sharp.width, Math.max(MIN_DRAFT_WIDTH, 16 * Math.round(sharp.width * s / 16)));
  return { width, height: Math.max(8, Math.round(width * sharp.height / sharp.width)) };
}

// Tracing time grows with the pixels: aim the next draft's size at the target, by at most a
// factor 2 down or 1.6 up a frame, so one odd frame does not swing the size.
function updateDraftSize(size, draft, ms, sharp) {
  const pixels = size.width * size.height;
  const all = sharp.width * sharp.height;
  const fit = pixels * DRAFT_TARGET_MS / Math.max(ms, 1);
  let next;
  if (draft) next = pixels * Math.min(1.6, Math.max(0.5, fit / pixels));
  else next = Math.min(live.draftPixels ?? all, fit);  // a sharp frame costs more: an upper guess
  live.draftPixels = Math.max(MIN_DRAFT_PIXELS, Math.min(all, next));
}

function isMoving() {
  return live.dragging || state.time.playing || performance.now() - live.lastInput < STILL_AFTER_MS;
}

function invalidate(moving) {
  if (moving) live.lastInput = performance.now();
  live.dirty = true;
  pump();
}

// One request in flight at a time; inputs that arrive meanwhile are folded into the next one.
async function pump() {
  if (live.inFlight || !live.dirty) return;
  live.dirty = false;
  live.inFlight = true;
  const draft = isMoving();
  const sharp = sharpSize();
  const size = draft ? draftSize(sharp) : sharp;
  const lighting = draft ? DRAFT_LIGHTING : state.lighting;
  const request = { params: state.params, camera: cameraOf(state.orbit), ...size, ...lighting,
    time: state.time.on ? state.time.value : null, draft };
  const key = JSON.stringify(request);
  if (!draft) {
    clearTimeout(live.sharpTimer);
    if (key === live.shownSharp) { live.inFlight = false; return; }  // it is on the screen
  }
  const started = performance.now();
  try {
    const res = await post('/api/render', request);
    const blob = await res.blob();
    await showFrame(blob, size, draft, Number(res.headers.get('X-Render-Ms')));
    const ms = performance.now() - started;
    updateDraftSize(size, draft, ms, sharp);
    logFrame(size, draft, ms, Number(res.headers.get('X-Render-Ms')));
    live.shownSharp = draft ? null : key;
    clearError();
  } catch (error) {
    showError(error);
  } finally {
    live.inFlight = false;
    if (live.dirty) pump();
    else if (draft) scheduleSharp();
  }
}

// The frame counts as shown once the picture is decoded (the next request waits for that).
async function showFrame(blob, size, draft, renderMs) {
  const img = $('render-img');
  const old = live.url;
  live.url = URL.createObjectURL(blob);
  img.src = live.url;
  try { await img.decode(); } catch (e) { /* a newer frame replaced it */ }
  if (old) URL.revokeObjectURL(old);
  live.frames += 1;
  document.body.dataset.frames = String(live.frames);
  document.body.dataset.sharp = draft ? '0' : '1';
  document.body.dataset.width = String(size.width);
  document.body.dataset.height = String(size.height);
  if (draft) document.body.dataset.drafts = String(Number(document.body.dataset.drafts || 0) + 1);
  $('render-info').textContent = `${size.width}×${size.height}${draft ? ' draft' : ''} · ${Math.round(renderMs)} ms`;
}

function logFrame(size, draft, ms, renderMs) {
  const log = window.sdfmeshFrames;
  log.push({ at: performance.now(), draft, width: size.width, height: size.height, ms, renderMs });
  if (log.length > FRAME_LOG) log.splice(0, log.length - FRAME_LOG);
}

function scheduleSharp() {
  clearTimeout(live.sharpTimer);
  live.sharpTimer = setTimeout(() => {
    if (isMoving()) scheduleSharp();
    else invalidate(false);
  }, STILL_AFTER_MS + 10);
}

// -- the mesh panel (three.js) ----------------------------------------------------------------
const gl = { renderer: null, scene: null, camera: null, mesh: null, material: null, queued: false };

function linear(rgb) { return new THREE.Color().setRGB(rgb[0], rgb[1], rgb[2], THREE.LinearSRGBColorSpace); }

function setUpMeshPanel() {
  const look = state.info.look;
  const canvas = $('mesh-canvas');
  gl.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  gl.scene = new THREE.Scene();
  gl.scene.background = linear(look.background);
  gl.camera = new THREE.PerspectiveCamera(state.orbit.fov, 4 / 3, 0.01, 1000);
  sizeMeshPanel();
  // three.js divides diffuse light by pi (physical units); the tracer does not, so scale by pi.
  gl.scene.add(new THREE.AmbientLight(0xffffff, Math.PI * look.ambient));
  for (const light of look.lights) {
    const colour = linear(light.color);
    const strength = Math.PI * light.intensity * look.diffuse;
    if (light.direction) {
      const sun = new THREE.DirectionalLight(colour, strength);
      sun.position.set(...vec.add(state.orbit.target, light.direction));
      sun.target.position.set(...state.orbit.target);
      gl.scene.add(sun, sun.target);
    } else {
      gl.scene.add(Object.assign(new THREE.PointLight(colour, strength, 0, 0), {
        position: new THREE.Vector3(...light.position) }));
    }
  }
  gl.material = new THREE.MeshPhongMaterial({ color: linear(baseColor()),
    specular: linear([look.specular, look.specular, look.specular]), shininess: look.shininess });
  drawMesh();
}

// The canvas at its displayed size times devicePixelRatio (within the same pixel budget).
function sizeMeshPanel() {
  if (!gl.renderer) return;
  const frame = $('mesh-frame');
  const cssWidth = frame.clientWidth || state.info.view.width;
  const cssHeight = frame.clientHeight || state.info.view.height;
  const { max_pixels: maxPixels } = state.info.limits;
  const dpr = Math.min(window.devicePixelRatio || 1, Math.sqrt(maxPixels / (cssWidth * cssHeight)));
  gl.renderer.setPixelRatio(dpr);
  gl.renderer.setSize(cssWidth, cssHeight, false);
  gl.camera.aspect = cssWidth / cssHeight;
  gl.camera.updateProjectionMatrix();
  drawMesh();
}

function drawMesh() {  // at most once per animation frame
  if (gl.queued || !gl.renderer) return;
  gl.queued = true;
  requestAnimationFrame(() => {
    gl.queued = false;
    const cam = cameraOf(state.orbit);
    const radius = sceneRadius();
    gl.camera.position.set(...cam.position);
    gl.camera.up.set(...cam.up);
    gl.camera.fov = cam.fov;
    gl.camera.near = Math.max(1e-4, (state.orbit.distance - 2 * radius) * 0.5, state.orbit.distance * 1e-3);
    gl.camera.far = state.orbit.distance + 4 * radius;
    gl.camera.lookAt(...cam.target);
    gl.camera.updateProjectionMatrix();
    gl.material.color = linear(baseColor());
    gl.renderer.render(gl.scene, gl.camera);
  });
}

function sceneRadius() {
  const [lo, hi] = state.info.bounds;
  const span = lo.map((v, i) => (v === null || hi[i] === null ? 4 : hi[i] - v));
  return vec.norm(span) / 2;
}

function showMesh(buffer, summary) {
  return new Promise((resolve, reject) => {
    new GLTFLoader().parse(buffer, '', (gltf) => {
      if (gl.mesh) { gl.scene.remove(gl.mesh); gl.mesh.geometry.dispose(); }
      let found = null;
      gltf.scene.traverse((o) => { if (o.isMesh && !found) found = o; });
      const geometry = found.geometry;
      if (!geometry.attributes.normal) geometry.computeVertexNormals();
      found.updateWorldMatrix(true, false);
      geometry.applyMatrix4(found.matrixWorld);  // glTF nodes may carry a transform
      gl.mesh = new THREE.Mesh(geometry, gl.material);
      gl.scene.add(gl.mesh);
      $('mesh-placeholder').hidden = true;
      drawMesh();
      requestAnimationFrame(() => resolve());
    }, reject);
  }).then(() => {
    const closed = summary.manifold ? 'closed manifold' : `NOT closed: ${summary.problems.join('; ')}`;
    $('mesh-info').textContent = `${summary.triangles.toLocaleString()} triangles · ${closed} · genus ${summary.genus} · ${summary.seconds.toFixed(1)} s`;
    $('mesh-note').textContent = summary.warnings.join(' ');
  });
}

// -- mesh, compare, export --------------------------------------------------------------------
function meshRequest() {
  return { params: { ...state.params }, resolution: Number($('resolution').value) };
}

async function runJob(label, job) {
  if (state.busy) return;
  state.busy = true;
  for (const id of ['mesh-button', 'export-button', 'compare-button']) $(id).disabled = true;
  setStatus(label, 'working');
  try {
    await job();
    setStatus('ready');
  } catch (error) {
    showError(error);
  } finally {
    state.busy = false;
    for (const id of ['mesh-button', 'export-button', 'compare-button']) $(id).disabled = false;
  }
}

async function makeMesh() {
  const request = meshRequest();
  document.body.dataset.mesh = 'working';
  const res = await post('/api/mesh', request);
  const summary = JSON.parse(res.headers.get('X-Sdfmesh-Report') || '{}');
  await showMesh(await res.arrayBuffer(), summary);
  state.meshStale = false;
  state.meshRequest = request;
  markStale();
  document.body.dataset.mesh = 'ready';
  await compare();
}

async function compare() {
  if (!state.meshRequest) throw new Error('press Mesh first: there is no mesh to compare');
  setStatus('comparing mesh and SDF…', 'working');
  document.body.dataset.compare = 'working';
  const res = await post('/api/compare', { ...state.meshRequest, camera: cameraOf(state.orbit) });
  const c = await res.json();
  $('iou').textContent = c.silhouette_iou.toFixed(4);
  $('hausdorff').textContent = c.hausdorff_voxels.toFixed(2);
  $('figures').title = `at ${c.image_size[0]}×${c.image_size[1]} pixels; Hausdorff ${c.hausdorff.toPrecision(3)} in scene units (voxel ${c.voxel_size.toPrecision(3)}), RMS ${c.rms_voxels.toFixed(3)} voxels`;
  document.body.dataset.compare = 'ready';
}

async function exportMesh() {
  const format = $('format').value;
  const res = await post('/api/export', { ...meshRequest(), format });
  const disposition = res.headers.get('Content-Disposition') || '';
  const name = (disposition.match(/filename="([^"]+)"/) || [])[1] || `mesh.${format}`;
  const url = URL.createObjectURL(await res.blob());
  const a = Object.assign(document.createElement('a'), { href: url, download: name });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

function markStale() {  // the mesh no longer shows the parameters on the sliders
  const same = state.meshRequest && JSON.stringify(state.meshRequest.params) === JSON.stringify(state.params);
  state.meshStale = Boolean(state.meshRequest) && !same;
  $('mesh-frame').classList.toggle('stale', state.meshStale);
  if (state.meshStale) $('mesh-note').textContent = 'The parameters changed since this mesh was made: press Mesh to update it.';
}

// -- controls -----------------------------------------------------------------------------------
function buildParameterControls(parameters) {
  const box = $('params');
  let group = null;
  let groupPath = null;
  for (const p of parameters) {
    if (p.node_path !== groupPath) {
      groupPath = p.node_path;
      group = document.createElement('div');
      group.className = 'node';
      group.innerHTML = `<div class="node-name">${p.node} <span class="path">${p.node_path}</span></div>`;
      box.append(group);
    }
    group.append(parameterRow(p));
    state.params[p.path] = p.value;
  }
}

function parameterRow(p) {
  const row = document.createElement('div');
  row.className = 'param slider-row';
  row.dataset.path = p.path;
  const label = Object.assign(document.createElement('label'), { textContent: p.name, title: p.doc || p.path });
  const slider = Object.assign(document.createElement('input'), { type: 'range', min: p.min, max: p.max,
    step: p.step, value: p.value });
  const field = Object.assign(document.createElement('input'), { type: 'number', step: p.step, value: p.value });
  slider.setAttribute('aria-label', p.path);
  field.setAttribute('aria-label', `${p.path} value`);
  label.htmlFor = slider.id = `param-${p.path}`;
  const set = (text, moving) => {
    const value = p.type === 'int' ? parseInt(text, 10) : parseFloat(text);
    if (!Number.isFinite(value)) { showError(new Error(`${p.path}: must be a number`)); return; }
    state.params[p.path] = value;
    markStale();
    invalidate(moving);
  };
  slider.addEventListener('input', () => { field.value = slider.value; set(slider.value, true); });
  holdWhileDragged(slider);
  field.addEventListener('change', () => { slider.value = field.value; set(field.value, false); });
  row.append(label, slider, field);
  return row;
}

function buildLightingControls() {
  const l = state.info.lighting;
  state.lighting = { shadows: l.shadows, reflections: l.reflections, ao: l.ao };
  for (const radio of document.querySelectorAll('input[name="shadows"]')) {
    radio.checked = radio.value === l.shadows;
    radio.addEventListener('change', () => { state.lighting.shadows = radio.value; invalidate(false); });
  }
  $('reflections').value = String(Math.min(3, l.reflections));
  $('reflections').addEventListener('change', () => {
    state.lighting.reflections = Number($('reflections').value); invalidate(false);
  });
  $('ao').checked = l.ao;
  $('ao').addEventListener('change', () => { state.lighting.ao = $('ao').checked; invalidate(false); });
}

function buildTimeControls() {
  const t = state.info.lighting.time;
  state.time.on = t !== null;
  state.time.value = t ?? 0;
  $('time-on').checked = state.time.on;
  $('time').value = String(state.time.value);
  const show = () => { $('time-value').textContent = state.time.value.toFixed(2); drawMesh(); };
  show();
  $('time-on').addEventListener('change', () => { state.time.on = $('time-on').checked; show(); invalidate(false); });
  holdWhileDragged($('time'));
  $('time').addEventListener('input', () => {
    state.time.value = Number($('time').value);
    state.time.on = $('time-on').checked = true;
    show();
    invalidate(true);
  });
  $('play').addEventListener('click', () => {
    state.time.playing = !state.time.playing;
    state.time.on = $('time-on').checked = true;
    $('play').textContent = state.time.playing ? '❚❚' : '▶';
    $('play').setAttribute('aria-label', state.time.playing ? 'pause' : 'play');
    if (state.time.playing) requestAnimationFrame(tick);
    else invalidate(false);
  });
  let last = null;
  function tick(now) {
    if (!state.time.playing) { last = null; return; }
    if (last !== null) {
      state.time.value = (state.time.value + (now - last) / 1000) % Number($('time').max);
      $('time').value = String(state.time.value);
      show();
      invalidate(true);
    }
    last = now;
    requestAnimationFrame(tick);
  }
}

// While a pointer holds a slider its frames are drafts; letting go asks for the sharp frame.
function holdWhileDragged(slider) {
  slider.addEventListener('pointerdown', () => {
    live.dragging = true;
    const release = () => {
      window.removeEventListener('pointerup', release, true);
      window.removeEventListener('pointercancel', release, true);
      live.dragging = false;
      live.lastInput = 0;
      invalidate(false);
    };
    window.addEventListener('pointerup', release, true);
    window.addEventListener('pointercancel', release, true);
  });
}

function attachOrbit(element) {
  let from = null;
  element.addEventListener('pointerdown', (e) => {
    from = [e.clientX, e.clientY];
    live.dragging = true;
    element.setPointerCapture(e.pointerId);
  });
  element.addEventListener('pointermove', (e) => {
    if (!from) return;
    const [dx, dy] = [e.clientX - from[0], e.clientY - from[1]];
    from = [e.clientX, e.clientY];
    const o = state.orbit;
    o.yaw -= dx * 0.008;
    o.pitch = Math.max(-1.5, Math.min(1.5, o.pitch + dy * 0.008));
    cameraMoved(true);
  });
  const end = () => {
    if (!from) return;
    from = null;
    live.dragging = false;
    live.lastInput = 0;
    cameraMoved(false);
  };
  element.addEventListener('pointerup', end);
  element.addEventListener('pointercancel', end);
  element.addEventListener('wheel', (e) => {
    e.preventDefault();
    const o = state.orbit;
    o.distance = Math.max(0.05 * o.home, Math.min(20 * o.home, o.distance * Math.exp(e.deltaY * 0.0012)));
    cameraMoved(true);
  }, { passive: false });
}

function cameraMoved(moving) {
  invalidate(moving);
  drawMesh();
}

// -- start ----------------------------------------------------------------------------------------
async function start() {
  const res = await fetch('/api/scene');
  if (!res.ok) throw new Error(`the scene could not be loaded (${res.status})`);
  const info = await res.json();
  state.info = info;
  state.orbit = orbitFrom(info.camera);
  $('scene-name').textContent = info.source;
  document.title = `sdfmesh view · ${info.name}`;
  buildParameterControls(info.parameters);
  buildLightingControls();
  buildTimeControls();
  $('resolution').value = String(info.mesh.resolution);
  $('resolution').max = String(info.limits.max_resolution);
  for (const f of info.mesh.formats) $('format').append(new Option(f, f, f === 'stl', f === 'stl'));
  $('mesh-button').addEventListener('click', () => runJob('meshing…', makeMesh));
  $('export-button').addEventListener('click', () => runJob('exporting…', exportMesh));
  $('compare-button').addEventListener('click', () => runJob('comparing…', compare));
  $('reset-camera').addEventListener('click', () => { state.orbit = orbitFrom(info.camera); cameraMoved(false); });
  attachOrbit($('render-frame'));
  attachOrbit($('mesh-frame'));
  setUpMeshPanel();
  watchSize();
  setStatus('ready');
  document.body.dataset.ready = '1';
  invalidate(false);
}

// A new window size (or zoom, which changes devicePixelRatio): drafts while it changes, then
// a sharp frame at the new size.
function watchSize() {
  let known = null;
  const check = () => {
    const sharp = sharpSize();
    const key = `${sharp.width}x${sharp.height}`;
    if (known !== null && key !== known) invalidate(true);
    known = key;
    sizeMeshPanel();
  };
  new ResizeObserver(check).observe($('render-frame'));
  window.addEventListener('resize', check);
  check();
}

start().catch((error) => setStatus(error.message, 'error'));
