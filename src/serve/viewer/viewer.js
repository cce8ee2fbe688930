// The usip viewer: opens a scan, sends it to this server's API as the file it is, and draws
// the cloud with its keypoints in 3D (three.js), or on a 2D bird's-eye canvas where the
// browser has no WebGL. Everything it loads comes from this server.
import * as THREE from './three.module.min.js';
import { OrbitControls } from './OrbitControls.js';
import { PCDLoader } from './PCDLoader.js';
import { PLYLoader } from './PLYLoader.js';

const $ = (id) => document.getElementById(id);

// What the page shows, readable by people (devtools) and by the browser test.
const state = {
  ready: false,
  renderer: null, // 'webgl' or '2d'
  webgl: false,
  busy: false,
  view: '3d',
  fileName: null,
  points: 0,
  keypointsDrawn: 0,
  comparisonDrawn: 0,
  comparisonDetector: null,
  usip: null,
  comparison: null,
  model: null,
  lastError: null,
  registration: null,
  frames: 0,
  // script errors and Content-Security-Policy refusals since the page loaded
  problems: [],
};
window.usipViewer = state;
window.addEventListener('error', (e) => state.problems.push(`error: ${e.message}`));
window.addEventListener('unhandledrejection', (e) => state.problems.push(`rejection: ${e.reason}`));
document.addEventListener('securitypolicyviolation', (e) => state.problems.push(`csp: ${e.violatedDirective} ${e.blockedURI}`));

const MIME = { bin: 'application/octet-stream', pcd: 'application/x-pcd', ply: 'application/x-ply' };
const STAGES = ['queue', 'preprocess', 'normals', 'sampling', 'grouping', 'network', 'select', 'describe'];
const NAMES = { usip: 'USIP', iss: 'ISS', harris3d: 'Harris-3D', sift3d: 'SIFT-3D' };

// Colour ramps as sRGB hex stops: the cloud in cool tones, keypoints warm so they stand out.
const HEIGHT_RAMP = [0x1d3557, 0x23718f, 0x3fb6a8, 0xa8e6cf, 0xf1faee];
const INTENSITY_RAMP = [0x252b36, 0x4f5d75, 0x8fa3bf, 0xdce6f2];
const SIGMA_RAMP = [0xffe14d, 0xff9a3c, 0xf0445a];
const SECOND_COLOUR = 0xb48cff;
const MATCH_COLOUR = 0x7dff9a;
const BACKGROUND = 0x0e1116;

function ramp(stops, t) {
  const x = Math.min(Math.max(t, 0), 1) * (stops.length - 1);
  const i = Math.min(Math.floor(x), stops.length - 2);
  const f = x - i;
  const a = stops[i];
  const b = stops[i + 1];
  const ch = (c, s) => ((c >> s) & 255) / 255;
  return [16, 8, 0].map((s) => ch(a, s) * (1 - f) + ch(b, s) * f);
}

function percentiles(values, lo, hi) {
  const step = Math.max(1, Math.floor(values.length / 20000));
  const sample = [];
  for (let i = 0; i < values.length; i += step) sample.push(values[i]);
  sample.sort((a, b) => a - b);
  const at = (q) => sample[Math.min(sample.length - 1, Math.floor(q * sample.length))];
  const a = at(lo);
  const b = at(hi);
  return [a, b > a ? b : a + 1e-6];
}

// ---- clouds ---------------------------------------------------------------------------------

function extension(name) {
  return name.toLowerCase().split('.').pop();
}

/// Points with non-finite coordinates dropped; intensity kept only where every value is finite.
function compact(positions, intensity) {
  const n = Math.floor(positions.length / 3);
  if (intensity && (intensity.length !== n || intensity.some((v) => !Number.isFinite(v)))) intensity = null;
  const keep = new Float32Array(n * 3);
  const keepI = intensity ? new Float32Array(n) : null;
  let m = 0;
  for (let i = 0; i < n; i++) {
    const x = positions[3 * i];
    const y = positions[3 * i + 1];
    const z = positions[3 * i + 2];
    if (!Number.isFinite(x) || !Number.isFinite(y) || !Number.isFinite(z)) continue;
    keep[3 * m] = x;
    keep[3 * m + 1] = y;
    keep[3 * m + 2] = z;
    if (keepI) keepI[m] = intensity[i];
    m++;
  }
  return { positions: keep.subarray(0, 3 * m), intensity: keepI ? keepI.subarray(0, m) : null, n: m };
}

function parseCloud(name, bytes) {
  const kind = extension(name);
  let positions;
  let intensity = null;
  if (kind === 'bin') {
    if (bytes.byteLength % 16 !== 0) {
      throw new Error(`${name}: ${bytes.byteLength} bytes is no whole number of KITTI records (x, y, z, intensity as float32)`);
    }
    const f = new Float32Array(bytes);
    const n = f.length / 4;
    positions = new Float32Array(n * 3);
    intensity = new Float32Array(n);
    for (let i = 0; i < n; i++) {
      positions[3 * i] = f[4 * i];
      positions[3 * i + 1] = f[4 * i + 1];
      positions[3 * i + 2] = f[4 * i + 2];
      intensity[i] = f[4 * i + 3];
    }
  } else if (kind === 'pcd') {
    const g = new PCDLoader().parse(bytes).geometry;
    positions = g.getAttribute('position').array;
    const a = g.getAttribute('intensity');
    intensity = a ? a.array : null;
  } else if (kind === 'ply') {
    const loader = new PLYLoader();
    loader.setCustomPropertyNameMapping({ intensity: ['intensity'] });
    const g = loader.parse(bytes);
    positions = g.getAttribute('position').array;
    const a = g.getAttribute('intensity');
    intensity = a ? a.array : null;
  } else {
    throw new Error(`${name}: open a .bin (KITTI), .pcd or .ply file`);
  }
  const c = compact(positions, intensity);
  if (c.n === 0) throw new Error(`${name}: no finite points`);
  return { name, kind, bytes, ...c };
}

/// Colours of a cloud's points as sRGB triples: by height, or by intensity when it has one.
function cloudColours(cloud, by) {
  let values;
  let stops = HEIGHT_RAMP;
  if (by === 'intensity' && cloud.intensity) {
    values = cloud.intensity;
    stops = INTENSITY_RAMP;
  } else {
    values = new Float32Array(cloud.n);
    for (let i = 0; i < cloud.n; i++) values[i] = cloud.positions[3 * i + 2];
  }
  const [lo, hi] = percentiles(values, 0.02, 0.98);
  const out = new Float32Array(cloud.n * 3);
  for (let i = 0; i < cloud.n; i++) {
    const c = ramp(stops, (values[i] - lo) / (hi - lo));
    out[3 * i] = c[0];
    out[3 * i + 1] = c[1];
    out[3 * i + 2] = c[2];
  }
  return out;
}

/// Where to look: the cloud's median, and how far it reaches from there (95th percentile).
function extent(cloud) {
  const xs = new Float32Array(cloud.n);
  const ys = new Float32Array(cloud.n);
  const zs = new Float32Array(cloud.n);
  for (let i = 0; i < cloud.n; i++) {
    xs[i] = cloud.positions[3 * i];
    ys[i] = cloud.positions[3 * i + 1];
    zs[i] = cloud.positions[3 * i + 2];
  }
  const mid = (v) => percentiles(v, 0.5, 0.5)[0];
  const centre = [mid(xs), mid(ys), mid(zs)];
  const r = new Float32Array(cloud.n);
  for (let i = 0; i < cloud.n; i++) r[i] = Math.hypot(xs[i] - centre[0], ys[i] - centre[1]);
  const reach = Math.min(Math.max(percentiles(r, 0.9, 0.9)[0], 2), 200);
  return { centre, reach, ground: percentiles(zs, 0.02, 0.02)[0] };
}

/// The 4x4 row-major source-into-target pose applied to a point, then lifted by `lift` metres.
function transformPoint(t, p, lift) {
  return [0, 1, 2].map((r) => t[r][0] * p[0] + t[r][1] * p[1] + t[r][2] * p[2] + t[r][3] + (r === 2 ? lift : 0));
}

// ---- the API --------------------------------------------------------------------------------

function headers(extra) {
  const h = { ...extra };
  const key = $('api-key').value.trim();
  if (key) h.authorization = `Bearer ${key}`;
  return h;
}

class ApiError extends Error {
  constructor(call, status, body) {
    const type = body && body.error_type ? body.error_type : 'error';
    const text = body && body.error ? body.error : `HTTP ${status}`;
    super(`HTTP ${status} ${type}: ${text}`);
    this.call = call;
    this.status = status;
    this.body = body;
  }
}

async function api(call, url, init) {
  const t0 = performance.now();
  const r = await fetch(url, init);
  const ms = performance.now() - t0;
  const body = await r.json().catch(() => null);
  if (!r.ok) throw new ApiError(call, r.status, body);
  return { body, ms };
}

function showError(e) {
  state.lastError = e instanceof ApiError
    ? { call: e.call, status: e.status, error_type: e.body && e.body.error_type, error: e.body && e.body.error }
    : { call: 'page', status: 0, error: String(e.message || e) };
  let text = e.message || String(e);
  if (e instanceof ApiError && e.status === 401) text += '\nType the server\'s API key in the field above.';
  setStatus(text, 'error');
}

function setStatus(text, kind) {
  const s = $('status');
  s.textContent = text;
  s.className = `status ${kind || ''}`;
}

function describeModel(m, count) {
  $('model-line').textContent = `model: ${m.name} · ${m.version}`
    + (count > 1 ? ` (of ${count} served)` : '')
    + (m.descriptors && m.descriptors.length ? ` · descriptors ${m.descriptors.join(', ')}` : '');
  if (m.limits) {
    // a smaller model would refuse the count (keypoint_count): keep it within this one's M
    const k = $('keypoints');
    k.max = m.limits.max_keypoints;
    if (Number(k.value) > m.limits.max_keypoints) k.value = m.limits.max_keypoints;
  }
}

/// The served model(s): `/v1/models` where the server has a catalogue, else `/v1/model`. The
/// selector lists them in the server's (name) order with the default chosen, and shows only
/// where there is a choice.
async function loadModels() {
  const select = $('model');
  let models = [];
  try {
    try {
      const { body } = await api('models', '/v1/models', { headers: headers({}) });
      const list = Array.isArray(body) ? body : (body && body.models) || [];
      models = list.map((m) => ({
        name: m.name, version: m.version, limits: m.limits, descriptors: m.descriptors, default: !!m.default,
      }));
    } catch (e) {
      if (!(e instanceof ApiError) || e.status !== 404) throw e;
    }
    if (models.length === 0) {
      const { body } = await api('model', '/v1/model', { headers: headers({}) });
      models = [{ name: body.name, version: body.version, limits: body.limits, descriptors: body.descriptors, default: true }];
    }
    const chosen = models.find((m) => m.name === select.value) || models.find((m) => m.default) || models[0];
    state.model = chosen;
    select.replaceChildren(...models.map((m) => new Option(`${m.name} ${m.version}${m.default ? ' (default)' : ''}`, m.name)));
    select.value = chosen.name;
    $('model-field').hidden = models.length < 2;
    describeModel(chosen, models.length);
  } catch (e) {
    $('model-line').textContent = e instanceof ApiError && e.status === 401
      ? 'model: the server wants an API key'
      : `model: ${e.message}`;
    if (select.options.length === 0) select.replaceChildren(new Option('(the served model)', ''));
    if (e instanceof ApiError) state.lastError = { call: e.call, status: e.status, error_type: e.body && e.body.error_type };
  }
  state.models = models;
}

function detectParams() {
  const p = new URLSearchParams();
  p.set('keypoints', $('keypoints').value.trim() || '128');
  const sigma = $('sigma').value.trim();
  if (sigma) p.set('sigma_threshold', sigma);
  const nms = $('nms').value.trim();
  if (nms) p.set('nms_radius', nms);
  const model = chosenModel();
  if (model) p.set('model', model);
  return p;
}

/// The model the selector names, or '' (the server's default) where it offers no choice.
function chosenModel() {
  return (state.models || []).length > 1 ? $('model').value : '';
}

async function detectWith(detector, params) {
  const p = new URLSearchParams(params);
  if (detector !== 'usip') p.set('detector', detector);
  const { body, ms } = await api('detect', `/v1/detect?${p}`, {
    method: 'POST',
    headers: headers({ 'content-type': MIME[cloud.kind] }),
    body: cloud.bytes,
  });
  return { detector, body, ms };
}

async function detect() {
  if (!cloud || state.busy) return;
  const compare = $('compare').value;
  const params = detectParams();
  setBusy(true);
  state.lastError = null;
  setStatus(`Detecting on ${cloud.n.toLocaleString()} points with USIP${compare ? ` and ${NAMES[compare]}` : ''}…`);
  try {
    const runs = await Promise.all([detectWith('usip', params), ...(compare ? [detectWith(compare, params)] : [])]);
    results = { usip: runs[0], comparison: runs[1] || null };
    await drawKeypoints();
    const [u, c] = [runs[0], runs[1]];
    setStatus(`${u.body.keypoints.length} USIP keypoints of ${u.body.proposals} proposals`
      + (c ? `, ${c.body.keypoints.length} ${NAMES[c.detector]}` : '') + '.', 'ok');
    showTimings();
  } catch (e) {
    showError(e);
  } finally {
    setBusy(false);
  }
}

async function register() {
  if (!cloud || !second || state.busy) return;
  setBusy(true);
  state.lastError = null;
  setStatus(`Registering ${second.name} onto ${cloud.name}…`);
  const options = {};
  const sigma = parseFloat($('sigma').value);
  if (Number.isFinite(sigma)) options.sigma_threshold = sigma;
  const nms = parseFloat($('nms').value);
  if (Number.isFinite(nms)) options.nms_radius = nms;
  // registration takes 256 keypoints unless told: fewer where the model has a smaller M
  const limits = state.model && state.model.limits;
  if (limits && limits.max_keypoints < 256) options.keypoints = limits.max_keypoints;
  const form = new FormData();
  // both clouds as x, y, z float32 records, whatever file they came from
  form.append('source', new Blob([new Float32Array(second.positions)]), second.name);
  form.append('target', new Blob([new Float32Array(cloud.positions)]), cloud.name);
  form.append('layout', 'xyz');
  form.append('options', JSON.stringify(options));
  const model = chosenModel();
  if (model) form.append('model', model);
  try {
    const { body, ms } = await api('register', '/v1/register', { method: 'POST', headers: headers({}), body: form });
    registration = { body, ms };
    await drawRegistration();
    const r = body;
    $('register-result').innerHTML = '';
    const line = document.createElement('div');
    line.textContent = `${r.converged ? 'converged' : 'not converged'} · ${r.inliers} inliers of ${r.correspondences} matches`
      + (r.fitness != null ? ` · fitness ${r.fitness.toFixed(2)}` : '')
      + (r.rmse != null ? ` · rmse ${r.rmse.toFixed(2)} m` : '')
      + ` · ${(ms / 1000).toFixed(2)} s`;
    line.style.color = r.converged ? 'var(--good)' : 'var(--bad)';
    const why = document.createElement('div');
    why.textContent = r.reason;
    $('register-result').append(line, why);
    setStatus(`${second.name} registered onto ${cloud.name}: ${r.inliers} inlier matches drawn.`, 'ok');
  } catch (e) {
    showError(e);
  } finally {
    setBusy(false);
  }
}

function setBusy(busy) {
  state.busy = busy;
  $('run').disabled = busy || !cloud;
}

function showTimings() {
  const runs = [results.usip, results.comparison].filter(Boolean);
  const table = $('timings');
  const ms = (s) => (s * 1000).toFixed(1);
  const head = `<thead><tr><th>ms</th>${runs.map((r) => `<th>${NAMES[r.detector]}</th>`).join('')}</tr></thead>`;
  const rows = STAGES.filter((s) => runs.some((r) => r.body.timings[s] > 0))
    .map((s) => `<tr><td>${s}</td>${runs.map((r) => `<td>${ms(r.body.timings[s] || 0)}</td>`).join('')}</tr>`);
  const total = (r) => STAGES.reduce((a, s) => a + (r.body.timings[s] || 0), 0);
  rows.push(`<tr class="total"><td>server</td>${runs.map((r) => `<td>${ms(total(r))}</td>`).join('')}</tr>`);
  rows.push(`<tr><td>round trip</td>${runs.map((r) => `<td>${r.ms.toFixed(0)}</td>`).join('')}</tr>`);
  rows.push(`<tr><td>keypoints</td>${runs.map((r) => `<td>${r.body.keypoints.length}</td>`).join('')}</tr>`);
  table.innerHTML = `${head}<tbody>${rows.join('')}</tbody>`;
  const u = results.usip.body;
  $('answered-by').textContent = `answered by model ${state.model ? `${state.model.name} ` : ''}${u.model_version}`;
  const sig = u.keypoints.map((k) => k.sigma);
  $('sigma-lo').textContent = sig.length ? Math.min(...sig).toFixed(3) : '';
  $('sigma-hi').textContent = sig.length ? Math.max(...sig).toFixed(3) : '';
  $('results').hidden = false;
}

// ---- drawing: WebGL -------------------------------------------------------------------------

let cloud = null;
let second = null;
let results = null;
let registration = null;
let gl = null;
let flat = null;

const stage = $('stage');

function srgb(c) {
  return new THREE.Color().setRGB(c[0], c[1], c[2], THREE.SRGBColorSpace);
}

function initWebGL() {
  if (new URLSearchParams(location.search).get('renderer') === '2d') return null;
  const canvas = $('gl');
  let renderer;
  try {
    renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  } catch (e) {
    console.warn('no WebGL, drawing in 2D:', e);
    return null;
  }
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  renderer.setClearColor(BACKGROUND);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(BACKGROUND);
  const ambient = new THREE.AmbientLight(0xffffff, 1.4);
  const sun = new THREE.DirectionalLight(0xffffff, 2.2);
  sun.position.set(-0.5, -1, 2);
  for (const l of [ambient, sun]) {
    l.layers.enableAll();
    scene.add(l);
  }
  const persp = new THREE.PerspectiveCamera(50, 1, 0.1, 2000);
  persp.up.set(0, 0, 1);
  persp.position.set(-40, -20, 30);
  persp.layers.enableAll();
  const ortho = new THREE.OrthographicCamera(-50, 50, 50, -50, 0.1, 5000);
  ortho.up.set(0, 1, 0);
  ortho.position.set(0, 0, 1000);
  const orbit = new OrbitControls(persp, canvas);
  orbit.enableDamping = false;
  orbit.screenSpacePanning = false;
  orbit.maxPolarAngle = Math.PI * 0.95;
  const top = new OrbitControls(ortho, canvas);
  top.enableRotate = false;
  top.screenSpacePanning = true;
  top.enabled = false;
  for (const c of [orbit, top]) c.addEventListener('change', requestRender);
  const sphere = new THREE.SphereGeometry(1, 18, 12);
  const material = new THREE.MeshLambertMaterial({ color: 0xffffff });
  return { renderer, scene, persp, ortho, orbit, top, sphere, material, objects: {} };
}

/// Replaces the named object of the scene (disposing the old one's geometry).
function put(name, object) {
  const old = gl.objects[name];
  if (old) {
    gl.scene.remove(old);
    if (old.geometry && old.geometry !== gl.sphere) old.geometry.dispose();
    if (old.dispose && old.isInstancedMesh) old.dispose();
  }
  gl.objects[name] = object;
  if (object) gl.scene.add(object);
}

function cloudObject(c, colours, size) {
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(c.positions, 3));
  const linear = new Float32Array(colours.length);
  const tmp = new THREE.Color();
  for (let i = 0; i < colours.length; i += 3) {
    tmp.setRGB(colours[i], colours[i + 1], colours[i + 2], THREE.SRGBColorSpace);
    linear[i] = tmp.r;
    linear[i + 1] = tmp.g;
    linear[i + 2] = tmp.b;
  }
  g.setAttribute('color', new THREE.BufferAttribute(linear, 3));
  const m = new THREE.PointsMaterial({ size, sizeAttenuation: false, vertexColors: true });
  return new THREE.Points(g, m);
}

function sigmaScale(kps) {
  const sig = kps.map((k) => k.sigma);
  const lo = Math.min(...sig);
  const hi = Math.max(...sig);
  return (s) => (hi > lo ? (s - lo) / (hi - lo) : 0);
}

/// Spheres sized and coloured by sigma: small and yellow is stable, large and red is not.
function keypointMesh(kps, layer) {
  const mesh = new THREE.InstancedMesh(gl.sphere, gl.material, Math.max(kps.length, 1));
  mesh.count = kps.length;
  const t = sigmaScale(kps);
  const m = new THREE.Matrix4();
  kps.forEach((k, i) => {
    const s = t(k.sigma);
    const r = 0.25 + 0.45 * s;
    m.makeScale(r, r, r).setPosition(k.position[0], k.position[1], k.position[2]);
    mesh.setMatrixAt(i, m);
    mesh.setColorAt(i, srgb(ramp(SIGMA_RAMP, s)));
  });
  mesh.layers.set(layer);
  return mesh;
}

function frame() {
  if (!cloud) return;
  const { centre, reach } = extent(cloud);
  view = { centre, reach, zoom: 1 };
  if (gl) {
    const [cx, cy, cz] = centre;
    gl.orbit.target.set(cx, cy, cz);
    gl.persp.position.set(cx - reach * 1.45, cy - reach * 0.75, cz + reach * 1.1);
    gl.orbit.update();
    gl.top.target.set(cx, cy, 0);
    gl.ortho.position.set(cx, cy, 1000);
    gl.ortho.zoom = 1;
    gl.ortho.userData.half = reach * 1.2;
    gl.ortho.updateProjectionMatrix();
    gl.top.update();
  } else {
    flat.centre = [centre[0], centre[1]];
    flat.scale = null;
  }
  requestRender();
}

let view = null;

function showCloud() {
  const colours = cloudColours(cloud, $('colour').value);
  state.points = cloud.n;
  if (gl) {
    put('cloud', cloudObject(cloud, colours, 1.6));
    const { ground } = extent(cloud);
    const rings = new THREE.PolarGridHelper(80, 8, 8, 64, 0x2b3442, 0x1f2631);
    rings.rotation.x = Math.PI / 2;
    rings.position.z = ground;
    put('rings', rings);
  } else {
    flat.colours = colours;
  }
}

function resize() {
  const w = stage.clientWidth;
  const h = stage.clientHeight;
  if (gl) gl.renderer.setSize(w, h, false);
  if (flat) {
    const dpr = window.devicePixelRatio || 1;
    flat.canvas.width = Math.round(w * dpr);
    flat.canvas.height = Math.round(h * dpr);
  }
  requestRender();
}

let pending = false;
function requestRender() {
  if (pending) return;
  pending = true;
  requestAnimationFrame(() => {
    pending = false;
    render();
  });
}

function nextFrames() {
  return new Promise((resolve) => requestAnimationFrame(() => requestAnimationFrame(resolve)));
}

function render() {
  if (gl) renderWebGL();
  else renderFlat();
  state.frames += 1;
}

function renderWebGL() {
  const { renderer, scene } = gl;
  const w = Math.max(stage.clientWidth, 1);
  const h = Math.max(stage.clientHeight, 1);
  const split = !!(results && results.comparison);
  const cam = state.view === 'bird' ? gl.ortho : gl.persp;
  const halves = split ? [[0, w / 2, 1], [w / 2, w / 2, 2]] : [[0, w, 1]];
  renderer.setScissorTest(split);
  for (const [x, width, layer] of halves) {
    const aspect = width / h;
    if (cam.isPerspectiveCamera) {
      cam.aspect = aspect;
    } else {
      const half = cam.userData.half || 50;
      cam.left = -half * aspect;
      cam.right = half * aspect;
      cam.top = half;
      cam.bottom = -half;
    }
    cam.updateProjectionMatrix();
    cam.layers.set(0);
    cam.layers.enable(layer);
    renderer.setViewport(x, 0, width, h);
    renderer.setScissor(x, 0, width, h);
    renderer.render(scene, cam);
  }
}

async function drawKeypoints() {
  const u = results.usip.body.keypoints;
  const c = results.comparison ? results.comparison.body.keypoints : [];
  let drawn = [u.length, c.length];
  if (gl) {
    const a = keypointMesh(u, 1);
    const b = results.comparison ? keypointMesh(c, 2) : null;
    put('usip', a);
    put('comparison', b);
    drawn = [a.count, b ? b.count : 0];
  }
  render();
  await nextFrames();
  state.usip = summary(results.usip);
  state.comparison = results.comparison ? summary(results.comparison) : null;
  state.comparisonDetector = results.comparison ? results.comparison.detector : null;
  [state.keypointsDrawn, state.comparisonDrawn] = drawn;
  tags();
}

function summary(run) {
  const k = run.body.keypoints;
  return {
    detector: run.body.detector || 'usip',
    count: k.length,
    first: k.length ? k[0].position : null,
    sigmaMin: k.length ? k[0].sigma : null,
    modelVersion: run.body.model_version,
  };
}

function tags() {
  const tag = (el, run) => {
    el.hidden = !run;
    if (run) {
      const seconds = STAGES.reduce((a, s) => a + (run.body.timings[s] || 0), 0);
      el.textContent = `${NAMES[run.detector]} · ${run.body.keypoints.length} keypoints · ${(seconds * 1000).toFixed(0)} ms`;
    }
  };
  tag($('tag-left'), results && results.usip);
  tag($('tag-right'), results && results.comparison);
}

async function drawRegistration() {
  const r = registration.body;
  const lift = parseFloat($('lift').value) || 0;
  const pairs = r.inlier_points || [];
  let lines = pairs.length;
  if (gl) {
    const moved = cloudObject(second, new Float32Array(second.n * 3).fill(1), 1.4);
    const rgb = ramp([SECOND_COLOUR, SECOND_COLOUR], 0);
    moved.material.vertexColors = false;
    moved.material.color = srgb(rgb);
    moved.matrixAutoUpdate = false;
    const t = r.transform;
    moved.matrix.set(
      t[0][0], t[0][1], t[0][2], t[0][3],
      t[1][0], t[1][1], t[1][2], t[1][3],
      t[2][0], t[2][1], t[2][2], t[2][3] + lift,
      0, 0, 0, 1,
    );
    put('second', moved);
    const seg = new Float32Array(pairs.length * 6);
    pairs.forEach(([s, tg], i) => {
      seg.set(tg, 6 * i);
      seg.set(transformPoint(t, s, lift), 6 * i + 3);
    });
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(seg, 3));
    const matches = new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color: srgb(ramp([MATCH_COLOUR, MATCH_COLOUR], 0)) }));
    put('matches', matches);
    const ends = new THREE.Points(g, new THREE.PointsMaterial({ size: 5, sizeAttenuation: false, color: srgb(ramp([MATCH_COLOUR, MATCH_COLOUR], 0)) }));
    put('match-ends', ends);
    lines = g.getAttribute('position').count / 2;
  }
  render();
  await nextFrames();
  state.registration = {
    converged: r.converged,
    inliers: r.inliers,
    pairs: pairs.length,
    linesDrawn: lines,
    secondPoints: second.n,
    modelVersion: r.model_version,
  };
}

// ---- drawing: the 2D fallback ---------------------------------------------------------------

function initFlat() {
  const canvas = $('flat');
  canvas.hidden = false;
  $('gl').hidden = true;
  const f = { canvas, ctx: canvas.getContext('2d'), centre: [0, 0], scale: null, colours: null };
  let drag = null;
  canvas.addEventListener('pointerdown', (e) => {
    drag = [e.clientX, e.clientY];
    canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener('pointermove', (e) => {
    if (!drag || !f.scale) return;
    f.centre[0] -= (e.clientX - drag[0]) / f.scale;
    f.centre[1] += (e.clientY - drag[1]) / f.scale;
    drag = [e.clientX, e.clientY];
    requestRender();
  });
  canvas.addEventListener('pointerup', () => { drag = null; });
  canvas.addEventListener('wheel', (e) => {
    e.preventDefault();
    if (f.scale) f.scale *= Math.exp(-e.deltaY * 0.001);
    requestRender();
  }, { passive: false });
  return f;
}

function renderFlat() {
  const { canvas, ctx } = flat;
  const dpr = window.devicePixelRatio || 1;
  const W = canvas.width;
  const H = canvas.height;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.fillStyle = '#0e1116';
  ctx.fillRect(0, 0, W, H);
  if (!cloud || !flat.colours) return;
  const split = !!(results && results.comparison);
  const halves = split ? [[0, W / 2, results.usip], [W / 2, W / 2, results.comparison]] : [[0, W, results && results.usip]];
  if (!flat.scale && view) flat.scale = (Math.min(W / (split ? 2 : 1), H) / (2 * view.reach * 1.2)) / dpr;
  const scale = flat.scale * dpr;
  const image = ctx.getImageData(0, 0, W, H);
  const px = image.data;
  for (const [x0, width] of halves) {
    const ox = x0 + width / 2;
    const oy = H / 2;
    for (let i = 0; i < cloud.n; i++) {
      const sx = Math.round(ox + (cloud.positions[3 * i] - flat.centre[0]) * scale);
      const sy = Math.round(oy - (cloud.positions[3 * i + 1] - flat.centre[1]) * scale);
      if (sx < x0 || sx >= x0 + width || sy < 0 || sy >= H) continue;
      const o = 4 * (sy * W + sx);
      px[o] = flat.colours[3 * i] * 255;
      px[o + 1] = flat.colours[3 * i + 1] * 255;
      px[o + 2] = flat.colours[3 * i + 2] * 255;
      px[o + 3] = 255;
    }
  }
  ctx.putImageData(image, 0, 0);
  for (const [x0, width, run] of halves) {
    if (!run) continue;
    ctx.save();
    ctx.beginPath();
    ctx.rect(x0, 0, width, H);
    ctx.clip();
    const ox = x0 + width / 2;
    const kps = run.body.keypoints;
    const t = sigmaScale(kps);
    for (const k of kps) {
      const s = t(k.sigma);
      const c = ramp(SIGMA_RAMP, s).map((v) => Math.round(v * 255));
      ctx.fillStyle = `rgb(${c.join(',')})`;
      ctx.beginPath();
      ctx.arc(ox + (k.position[0] - flat.centre[0]) * scale, H / 2 - (k.position[1] - flat.centre[1]) * scale,
        Math.max(2 * dpr, (0.25 + 0.45 * s) * scale), 0, 2 * Math.PI);
      ctx.fill();
    }
    ctx.restore();
  }
}

// ---- wiring ---------------------------------------------------------------------------------

async function openFile(file, which) {
  try {
    const bytes = await file.arrayBuffer();
    const parsed = parseCloud(file.name, bytes);
    if (which === 'second') {
      if (!cloud) throw new Error('open the first scan before a second one to register onto it');
      second = parsed;
      await register();
      return;
    }
    cloud = parsed;
    second = null;
    results = null;
    registration = null;
    state.fileName = file.name;
    state.keypointsDrawn = 0;
    state.comparisonDrawn = 0;
    state.registration = null;
    $('register-result').textContent = '';
    $('file-name').textContent = `${file.name} · ${parsed.n.toLocaleString()} points${parsed.intensity ? ' with intensity' : ''}`;
    if (gl) for (const name of ['usip', 'comparison', 'second', 'matches', 'match-ends']) put(name, null);
    tags();
    showCloud();
    frame();
    setBusy(false);
    await detect();
  } catch (e) {
    showError(e);
  }
}

function setView(v) {
  state.view = v;
  if (gl) {
    gl.orbit.enabled = v === '3d';
    gl.top.enabled = v === 'bird';
  }
  $('view-toggle').textContent = v === '3d' ? "Bird's-eye" : '3D';
  requestRender();
}

function wire() {
  const key = $('api-key');
  key.value = sessionStorage.getItem('usip-api-key') || '';
  key.addEventListener('change', () => {
    sessionStorage.setItem('usip-api-key', key.value.trim());
    loadModels();
  });
  $('file').addEventListener('change', (e) => e.target.files[0] && openFile(e.target.files[0], 'first'));
  $('file2').addEventListener('change', (e) => e.target.files[0] && openFile(e.target.files[0], 'second'));
  $('run').addEventListener('click', () => {
    sessionStorage.setItem('usip-api-key', key.value.trim());
    if (!state.model) loadModels();
    detect();
  });
  $('model').addEventListener('change', () => {
    const m = (state.models || []).find((x) => x.name === $('model').value);
    if (m) {
      state.model = m;
      describeModel(m, state.models.length);
    }
  });
  $('view-toggle').addEventListener('click', () => setView(state.view === '3d' ? 'bird' : '3d'));
  $('reset-view').addEventListener('click', frame);
  $('colour').addEventListener('change', () => {
    if (cloud) showCloud();
    requestRender();
  });
  $('lift').addEventListener('change', () => registration && drawRegistration());
  for (const target of [$('drop'), stage]) {
    target.addEventListener('dragover', (e) => {
      e.preventDefault();
      target.classList.add('over');
    });
    target.addEventListener('dragleave', () => target.classList.remove('over'));
    target.addEventListener('drop', async (e) => {
      e.preventDefault();
      target.classList.remove('over');
      const files = [...e.dataTransfer.files];
      if (files[0]) await openFile(files[0], 'first');
      if (files[1]) await openFile(files[1], 'second');
    });
  }
  new ResizeObserver(resize).observe(stage);
}

gl = initWebGL();
state.webgl = !!(gl && gl.renderer.getContext());
state.renderer = gl ? 'webgl' : '2d';
if (!gl) {
  flat = initFlat();
  $('view-toggle').disabled = true;
  const note = $('renderer-note');
  note.hidden = false;
  note.textContent = 'No WebGL here: a 2D bird\'s-eye view (drag to pan, wheel to zoom).';
}
wire();
setBusy(false);
resize();
loadModels().finally(() => {
  state.ready = true;
});
