// The mapfuse web viewer (docs/viewer.md). One page, no framework: a map list, then one map drawn
// with three.js from MFD1 change sets. The page holds the leaves of one version (LeafStore); it
// loads a version once with diff?from=0, then moves to any other version, newer (live, on a
// "version" event from GET /v1/maps/{id}/events) or older (the slider), by applying the diff from
// the version it holds. Drawing is rebuilt from the held leaves, never re-fetched.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { decompress } from 'fzstd';
import { LeafStore, LeafTable, decodeMfd1, centreOf, depthOf, sizeAt, ancestorOf, keysOf, addressOf, MAX_DEPTH, probability } from './mfd1.js';

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);

// ---------------------------------------------------------------- state

/** Everything the page knows, also read by the browser tests (window.mapfuseViewer). */
const state = {
  maps: [],
  map: null, // the open map's JSON
  store: null, // LeafStore of the held version
  held: 0, // version the store holds
  latest: 0, // newest version announced
  target: null, // version the slider asks for (null: follow latest)
  follow: true,
  busy: false,
  bytesFetched: 0,
  diffRequests: [], // {from, to, bytes, entries, decodeMs, applyMs}
  lodDepth: MAX_DEPTH,
  drawn: 0,
  budget: Number(params.get('budget')) || 200000,
  render: params.get('render') || 'auto', // auto | boxes | points
  renderMode: 'boxes', // what is drawn now
  boxLimit: 20000, // auto: instanced cubes up to this many, the point/box shader above
  showFree: false,
  showFrontier: false,
  showTrajectories: true,
  tool: 'point',
  segmentStart: null,
  lastQuery: null,
  lastSegment: null,
  sessions: new Map(), // id -> {robot, pose, trajectory: [[x,y,z]...]}
  events: null,
  deleted: false,
  renders: 0, // scene rebuilds
  frames: 0,
  frameTimes: [], // recent requestAnimationFrame intervals, ms
  error: null,
};
window.mapfuseViewer = {
  state, openMap, goToVersion, queryPoint, querySegment,
  rebuild: () => rebuildScene(),
  /** Boxes drawn per layer. */
  scene: () => ({ mode: state.renderMode, occupied: occupiedMesh ? occupiedMesh.count : 0, free: freeMesh ? freeMesh.count : 0, frontier: frontierMesh ? frontierMesh.count : 0,
    trajectoryLines: trajectoryGroup ? trajectoryGroup.children.filter((c) => c.type === 'Line').length : 0,
    poseMarkers: trajectoryGroup ? trajectoryGroup.children.filter((c) => c.type === 'AxesHelper').length : 0 }),
};

function setStatus(text, error = false) {
  const el = $('status');
  el.textContent = text;
  el.classList.toggle('error', error);
  if (error) state.error = text;
}

async function getJson(url, options) {
  const r = await fetch(url, options);
  const body = await r.json().catch(() => null);
  if (!r.ok) {
    const code = body && body.error ? body.error.code : r.status;
    throw new Error(`${url}: ${code} ${body && body.error ? body.error.message : ''}`);
  }
  return body;
}

// ---------------------------------------------------------------- map list

async function showList() {
  closeMap();
  $('list-view').hidden = false;
  $('map-view').hidden = true;
  $('back').hidden = true;
  $('title').textContent = '';
  history.replaceState(null, '', location.pathname);
  const { maps } = await getJson('/v1/maps');
  state.maps = maps;
  const body = $('maps').querySelector('tbody');
  body.replaceChildren();
  for (const m of maps) {
    const tr = document.createElement('tr');
    tr.dataset.mapId = m.id;
    const cells = [m.id, m.name, m.resolution_m, m.version, m.stats ? m.stats.leaves : '-',
      m.stats ? `${(m.stats.memory_bytes / 1048576).toFixed(1)} MiB` : '-', m.live_sessions ?? 0];
    for (const c of cells) {
      const td = document.createElement('td');
      td.textContent = String(c);
      tr.append(td);
    }
    tr.addEventListener('click', () => openMap(m.id));
    body.append(tr);
  }
  $('list-empty').hidden = maps.length > 0;
  setStatus(`${maps.length} map(s)`);
}

// ---------------------------------------------------------------- loading versions

/** Fetches diff(from, to) of a map and decodes it. */
async function fetchDiff(mapId, from, to) {
  const url = `/v1/maps/${mapId}/diff?from=${from}&to=${to}`;
  const r = await fetch(url);
  if (!r.ok) {
    const body = await r.json().catch(() => ({}));
    throw new Error(`${url}: ${body.error ? body.error.code : r.status}`);
  }
  const compressed = new Uint8Array(await r.arrayBuffer());
  const t0 = performance.now();
  const diff = decodeMfd1(decompress(compressed));
  return { diff, bytes: compressed.length, decodeMs: performance.now() - t0 };
}

/**
 * Moves the held state to the wanted version (the slider's, or the latest when following), one
 * diff at a time; if the wanted version moved meanwhile, the next diff starts from the new held one.
 */
async function sync() {
  if (state.busy) return;
  state.busy = true;
  try {
    while (state.map) {
      const want = state.follow ? state.latest : state.target;
      if (want === null || want === state.held) break;
      setStatus(`loading version ${want}…`);
      const store = state.store;
      const from = state.held;
      const { diff, bytes, decodeMs } = await fetchDiff(state.map.id, from, want);
      if (state.store !== store) continue; // another map was opened meanwhile: start over for it
      const t = performance.now();
      store.apply(diff);
      state.held = want;
      state.bytesFetched += bytes;
      state.diffRequests.push({ from, to: want, bytes, entries: diff.count, decodeMs, applyMs: performance.now() - t });
      rebuildScene();
      refreshGrid();
    }
    if (state.map) setStatus(state.deleted ? 'map deleted' : `version ${state.held}`);
  } catch (e) {
    setStatus(String(e.message || e), true);
  } finally {
    state.busy = false;
  }
  updatePanel();
}

/** Shows `version` (slider); `null` follows the latest again. */
async function goToVersion(version) {
  state.follow = version === null || version >= state.latest;
  state.target = state.follow ? null : version;
  $('follow').checked = state.follow;
  await sync();
}

async function openMap(id) {
  closeMap();
  const map = await getJson(`/v1/maps/${id}`);
  state.map = map;
  state.store = new LeafStore(map.sensor_model ? map.sensor_model.occupancy_threshold : 0.5);
  state.held = 0;
  state.latest = map.version;
  state.follow = true;
  state.target = null;
  state.deleted = false;
  $('list-view').hidden = true;
  $('map-view').hidden = false;
  $('back').hidden = false;
  $('title').textContent = `${map.name} (#${map.id}, ${map.resolution_m} m)`;
  history.replaceState(null, '', `?map=${id}${params.has('budget') ? `&budget=${state.budget}` : ''}`);
  ensureRenderer();
  firstFrame = true;
  await loadSessions();
  connectEvents();
  await sync();
  if (state.held === 0) rebuildScene();
}

function closeMap() {
  if (state.events) state.events.close();
  state.events = null;
  state.map = null;
  state.store = null;
  state.sessions.clear();
  state.diffRequests = [];
  state.bytesFetched = 0;
  state.lastQuery = state.lastSegment = state.segmentStart = null;
}

// ---------------------------------------------------------------- live: events and sessions

function connectEvents() {
  const id = state.map.id;
  const es = new EventSource(`/v1/maps/${id}/events`);
  state.events = es;
  es.addEventListener('version', (e) => {
    const data = JSON.parse(e.data);
    state.latest = Math.max(state.latest, data.version);
    updatePanel();
    sync();
  });
  es.addEventListener('sessions', () => loadSessions());
  es.addEventListener('pose', (e) => onPose(JSON.parse(e.data)));
  es.addEventListener('open', () => { if (state.map) setStatus(`version ${state.held}, live`); });
  // EventSource reconnects by itself (with Last-Event-ID); say so meanwhile.
  es.addEventListener('error', () => { if (!state.deleted && state.events === es) setStatus('reconnecting to the event stream…'); });
  es.addEventListener('deleted', () => {
    state.deleted = true;
    es.close();
    setStatus('map deleted', true);
  });
}

async function loadSessions() {
  if (!state.map) return;
  const { sessions } = await getJson(`/v1/maps/${state.map.id}/sessions`);
  const held = state.sessions;
  state.sessions = new Map();
  for (const s of sessions) {
    // Pose events that arrived while this was fetched may already have taken a session further.
    const newer = held.get(s.id);
    const trajectory = newer && newer.trajectory.length > (s.trajectory || []).length ? newer.trajectory : s.trajectory || [];
    state.sessions.set(s.id, { robot: s.robot, finished: s.finished, pose: newer && newer.pose ? newer.pose : s.pose, trajectory });
  }
  drawTrajectories();
}

function onPose(event) {
  let s = state.sessions.get(event.session);
  if (!s) {
    s = { robot: event.robot, finished: false, pose: null, trajectory: [] };
    state.sessions.set(event.session, s);
  }
  s.pose = event.pose;
  if (event.trajectory_from > s.trajectory.length) {
    // Missed part of the trail (e.g. while reconnecting): take the whole of it again.
    loadSessions();
    return;
  }
  s.trajectory = s.trajectory.slice(0, event.trajectory_from).concat(event.trajectory);
  drawTrajectories();
}

// ---------------------------------------------------------------- three.js scene

let renderer = null;
let scene;
let camera;
let controls;
let occupiedMesh = null;
let freeMesh = null;
let frontierMesh = null;
let trajectoryGroup;
let segmentLine = null;
let firstFrame = true;
const boxGeometry = new THREE.BoxGeometry(1, 1, 1);

function ensureRenderer() {
  if (renderer) return;
  const container = $('viewport');
  renderer = new THREE.WebGLRenderer({ antialias: false, preserveDrawingBuffer: true });
  renderer.setPixelRatio(1);
  renderer.setClearColor(0x1d1f21);
  container.append(renderer.domElement);
  scene = new THREE.Scene();
  camera = new THREE.PerspectiveCamera(50, 1, 0.01, 10000);
  camera.up.set(0, 0, 1); // the map frame is z-up
  camera.position.set(-8, -8, 8);
  controls = new OrbitControls(camera, renderer.domElement);
  controls.enableDamping = false;
  scene.add(new THREE.AmbientLight(0xffffff, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.4);
  sun.position.set(0.4, 0.6, 1);
  scene.add(sun);
  trajectoryGroup = new THREE.Group();
  scene.add(trajectoryGroup);
  new ResizeObserver(resize).observe(container);
  resize();
  renderer.domElement.addEventListener('pointerdown', onPointerDown);
  renderer.domElement.addEventListener('pointerup', onPointerUp);
  let last = performance.now();
  renderer.setAnimationLoop(() => {
    const now = performance.now();
    state.frameTimes.push(now - last);
    if (state.frameTimes.length > 240) state.frameTimes.shift();
    last = now;
    ++state.frames;
    controls.update();
    renderer.render(scene, camera);
  });
}

function resize() {
  const el = $('viewport');
  const w = Math.max(1, el.clientWidth);
  const h = Math.max(1, el.clientHeight);
  renderer.setSize(w, h);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
}

/** RViz's height colouring: hue from blue (lowest z) to red (highest z), full saturation. */
export function heightColor(t, out) {
  const clamped = Math.min(1, Math.max(0, t));
  return out.setHSL(((1 - clamped) * 2) / 3, 1, 0.5);
}

/**
 * Level of detail, independent of the resolution: the deepest depth at which the occupied leaves,
 * merged into their ancestors, give at most `budget` boxes. Returns {depth, cells: Map(address ->
 * count)}. Leaves already coarser than that depth are kept as they are.
 */
function aggregate(addresses, budget) {
  let depth = MAX_DEPTH;
  let cells = addresses;
  while (cells.length > budget && depth > 1) {
    --depth;
    const next = new LeafTable(cells.length / 4); // used as a set; a level up has ~1/4 the cells of a surface
    for (let i = 0; i < cells.length; ++i) {
      const a = cells[i];
      next.set(depthOf(a) > depth ? ancestorOf(a, depth) : a, 0);
    }
    cells = next.keyArray();
  }
  return { depth, cells };
}

function instancedBoxes(addresses, resolution, colorFn, material) {
  const mesh = new THREE.InstancedMesh(boxGeometry, material, Math.max(1, addresses.length));
  mesh.count = addresses.length;
  const m = new THREE.Matrix4();
  const c = new THREE.Color();
  const centre = [0, 0, 0];
  for (let i = 0; i < addresses.length; ++i) {
    const a = addresses[i];
    centreOf(a, resolution, centre);
    const s = sizeAt(depthOf(a), resolution);
    m.makeScale(s, s, s);
    m.setPosition(centre[0], centre[1], centre[2]);
    mesh.setMatrixAt(i, m);
    if (colorFn) mesh.setColorAt(i, colorFn(centre[2], c));
  }
  mesh.instanceMatrix.needsUpdate = true;
  if (mesh.instanceColor) mesh.instanceColor.needsUpdate = true;
  mesh.computeBoundingSphere();
  mesh.computeBoundingBox();
  mesh.userData.addresses = addresses;
  return mesh;
}

// Square points sized to the voxel's projected edge: one vertex per voxel instead of a cube's 24,
// which is what a software rasteriser can afford for hundreds of thousands of voxels.
const pointVertex = `
  attribute float edge;
  attribute vec3 color;
  uniform float projScale;
  varying vec3 vColor;
  void main() {
    vec4 mv = modelViewMatrix * vec4(position, 1.0);
    gl_Position = projectionMatrix * mv;
    // A cube seen at an angle covers more than its edge: 1.25 closes the gaps between neighbours.
    gl_PointSize = clamp(1.25 * edge * projScale / -mv.z, 1.0, 128.0);
    vColor = color;
  }`;
const pointFragment = `
  uniform float opacity;
  varying vec3 vColor;
  void main() {
    // Darker rim: neighbouring voxels stay apart, the surface reads as boxes.
    vec2 d = abs(gl_PointCoord - 0.5);
    float rim = max(d.x, d.y) > 0.45 ? 0.75 : 1.0;
    gl_FragColor = vec4(vColor * rim, opacity);
  }`;

/** Voxels as sized points; `colorFn(z, color)` colours each, `opacity` < 1 makes the layer translucent. */
function pointBoxes(addresses, resolution, colorFn, opacity = 1) {
  const n = addresses.length;
  const position = new Float32Array(3 * n);
  const color = new Float32Array(3 * n);
  const edge = new Float32Array(n);
  const centre = [0, 0, 0];
  const c = new THREE.Color();
  for (let i = 0; i < n; ++i) {
    const a = addresses[i];
    centreOf(a, resolution, centre);
    position.set(centre, 3 * i);
    edge[i] = sizeAt(depthOf(a), resolution);
    colorFn(centre[2], c);
    color[3 * i] = c.r;
    color[3 * i + 1] = c.g;
    color[3 * i + 2] = c.b;
  }
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(position, 3));
  g.setAttribute('color', new THREE.BufferAttribute(color, 3));
  g.setAttribute('edge', new THREE.BufferAttribute(edge, 1));
  g.computeBoundingBox();
  g.computeBoundingSphere();
  const material = new THREE.ShaderMaterial({
    vertexShader: pointVertex, fragmentShader: pointFragment,
    uniforms: { projScale: { value: 1 }, opacity: { value: opacity } },
    transparent: opacity < 1, depthWrite: opacity >= 1,
  });
  const points = new THREE.Points(g, material);
  points.count = n;
  points.boundingBox = g.boundingBox;
  points.userData.addresses = addresses;
  points.onBeforeRender = (r, sc, cam) => {
    const h = r.getSize(new THREE.Vector2()).y;
    material.uniforms.projScale.value = h / (2 * Math.tan(THREE.MathUtils.degToRad(cam.fov) / 2));
  };
  return points;
}

function dispose(mesh) {
  if (!mesh) return null;
  scene.remove(mesh);
  if (mesh.isInstancedMesh) mesh.dispose();
  else mesh.geometry.dispose();
  mesh.material.dispose();
  return null;
}

/** Cubes or the point/box shader for a layer of `n` boxes (the *draw as* choice). */
function modeFor(n) {
  return state.render === 'auto' ? (n > state.boxLimit ? 'points' : 'boxes') : state.render;
}

/** Rebuilds the drawn boxes from the held leaves (after a diff, a toggle or a budget change). */
function rebuildScene() {
  if (!renderer || !state.store) return;
  const t0 = performance.now();
  const res = state.map.resolution_m;
  const { occupied, free } = state.store.split();
  const t1 = performance.now();
  const lod = aggregate(occupied, state.budget);
  const t2 = performance.now();
  state.lodDepth = lod.depth;
  let zmin = Infinity;
  let zmax = -Infinity;
  const centre = [0, 0, 0];
  for (const a of lod.cells) {
    centreOf(a, res, centre);
    zmin = Math.min(zmin, centre[2]);
    zmax = Math.max(zmax, centre[2]);
  }
  const span = zmax > zmin ? zmax - zmin : 1;
  occupiedMesh = dispose(occupiedMesh);
  const colour = (z, c) => heightColor((z - zmin) / span, c);
  state.renderMode = modeFor(lod.cells.length);
  occupiedMesh = state.renderMode === 'points' ? pointBoxes(lod.cells, res, colour)
    : instancedBoxes(lod.cells, res, colour, new THREE.MeshLambertMaterial({ color: 0xffffff }));
  scene.add(occupiedMesh);
  state.drawn = lod.cells.length;

  // Free space and the unknown boundary: translucent, one colour, the same LOD and mode rule.
  const layer = (cells, hex, opacity) => {
    const mesh = modeFor(cells.length) === 'points'
      ? pointBoxes(cells, res, (z, c) => c.setHex(hex), opacity)
      : instancedBoxes(cells, res, null, new THREE.MeshBasicMaterial({ color: hex, transparent: true, opacity, depthWrite: false }));
    mesh.raycast = () => {}; // clicks go through to the occupied voxels
    scene.add(mesh);
    return mesh;
  };
  freeMesh = dispose(freeMesh);
  if (state.showFree) freeMesh = layer(aggregate(free, state.budget).cells, 0x44cc66, 0.15);
  frontierMesh = dispose(frontierMesh);
  if (state.showFrontier) frontierMesh = layer(aggregate(frontier(free), state.budget).cells, 0xffdd33, 0.3);
  if (firstFrame && lod.cells.length > 0) {
    frameCamera(occupiedMesh.boundingBox);
    firstFrame = false;
  }
  ++state.renders;
  state.rebuildMs = { collect: t1 - t0, lod: t2 - t1, draw: performance.now() - t2 };
  updatePanel();
}

/** Free leaves with a face-neighbour of their own size in unknown space (no leaf, no inner node). */
function frontier(free) {
  const leaves = state.store.leaves;
  const inner = new LeafTable(leaves.size); // the inner nodes, as a set
  leaves.forEach((a) => {
    for (let d = depthOf(a) - 1; d >= 0; --d) {
      const p = ancestorOf(a, d);
      if (inner.has(p)) break;
      inner.set(p, 0);
    }
  });
  const known = (kx, ky, kz, depth) => {
    if (kx < 0 || ky < 0 || kz < 0 || kx > 65535 || ky > 65535 || kz > 65535) return true; // edge of the world
    const a = addressOf(kx, ky, kz, depth);
    if (inner.has(a)) return true;
    for (let d = depth; d >= 0; --d) if (leaves.has(ancestorOf(a, d))) return true;
    return false;
  };
  const out = [];
  const k = [0, 0, 0];
  for (const a of free) {
    const depth = depthOf(a);
    const step = 2 ** (MAX_DEPTH - depth);
    keysOf(a, k);
    if (!known(k[0] + step, k[1], k[2], depth) || !known(k[0] - step, k[1], k[2], depth) ||
        !known(k[0], k[1] + step, k[2], depth) || !known(k[0], k[1] - step, k[2], depth) ||
        !known(k[0], k[1], k[2] + step, depth) || !known(k[0], k[1], k[2] - step, depth)) {
      out.push(a);
    }
  }
  return out;
}

function frameCamera(box) {
  const centre = box.getCenter(new THREE.Vector3());
  const size = box.getSize(new THREE.Vector3()).length() || 1;
  controls.target.copy(centre);
  camera.position.set(centre.x - 0.6 * size, centre.y - 0.8 * size, centre.z + 0.7 * size);
  camera.near = size / 1000;
  camera.far = size * 20;
  camera.updateProjectionMatrix();
  controls.update();
}

function drawTrajectories() {
  if (!trajectoryGroup) return;
  for (const child of [...trajectoryGroup.children]) {
    trajectoryGroup.remove(child);
    child.geometry?.dispose();
  }
  trajectoryGroup.visible = state.showTrajectories;
  const palette = [0xffffff, 0x00e5ff, 0xff4dd2, 0xc6ff00, 0xffab40];
  let i = 0;
  const list = $('sessions');
  list.replaceChildren();
  for (const [id, s] of state.sessions) {
    const color = palette[i++ % palette.length];
    if (s.trajectory.length >= 2) {
      const g = new THREE.BufferGeometry().setFromPoints(s.trajectory.map((p) => new THREE.Vector3(p[0], p[1], p[2])));
      trajectoryGroup.add(new THREE.Line(g, new THREE.LineBasicMaterial({ color })));
    }
    if (s.pose) {
      const [x, y, z, qx, qy, qz, qw] = s.pose.T_map_base;
      const axes = new THREE.AxesHelper(Math.max(0.3, 10 * (state.map ? state.map.resolution_m : 0.05)));
      axes.position.set(x, y, z);
      axes.quaternion.set(qx, qy, qz, qw);
      trajectoryGroup.add(axes);
    }
    const li = document.createElement('li');
    li.textContent = `${s.robot || id}${s.finished ? ' (ended)' : ''}: ${s.trajectory.length} points` +
      (s.pose ? ` at (${s.pose.T_map_base.slice(0, 3).map((v) => v.toFixed(2)).join(', ')})` : '');
    list.append(li);
  }
}

// ---------------------------------------------------------------- queries

const raycaster = new THREE.Raycaster();
let downAt = null;

function onPointerDown(e) {
  downAt = { x: e.clientX, y: e.clientY };
}

/** A click (not a drag) picks the voxel under the pointer. */
function onPointerUp(e) {
  if (!downAt || Math.hypot(e.clientX - downAt.x, e.clientY - downAt.y) > 4) return;
  const hit = pick(e.clientX, e.clientY);
  if (!hit) return;
  if (state.tool === 'point') {
    queryPoint(hit);
  } else if (!state.segmentStart) {
    state.segmentStart = hit;
    $('query-result').textContent = `segment from ${fmt(hit)}; click its end`;
  } else {
    const from = state.segmentStart;
    state.segmentStart = null;
    querySegment(from, hit);
  }
}

/** The point just inside the first drawn box under the pixel, or null. */
function pick(clientX, clientY) {
  if (!occupiedMesh) return null;
  const rect = renderer.domElement.getBoundingClientRect();
  const ndc = new THREE.Vector2(((clientX - rect.left) / rect.width) * 2 - 1, -((clientY - rect.top) / rect.height) * 2 + 1);
  raycaster.setFromCamera(ndc, camera);
  if (occupiedMesh.isPoints) {
    // The voxel whose centre passes nearest the ray (within half a voxel): its centre is the point.
    raycaster.params.Points.threshold = sizeAt(state.lodDepth, state.map.resolution_m) / 2;
    const hits = raycaster.intersectObject(occupiedMesh, false);
    if (!hits.length) return null;
    return [...centreOf(occupiedMesh.userData.addresses[hits[0].index], state.map.resolution_m)];
  }
  const hits = raycaster.intersectObject(occupiedMesh, false);
  if (!hits.length) return null;
  // A hair inside the box, so the point falls in the voxel that was hit, not its neighbour.
  const p = hits[0].point.clone().addScaledVector(raycaster.ray.direction, state.map.resolution_m * 1e-3);
  return [p.x, p.y, p.z];
}

const fmt = (p) => `(${p.map((v) => v.toFixed(3)).join(', ')})`;

/** REST point query at the version shown; shows and returns {point, state, probability, version}. */
async function queryPoint(point) {
  const body = { points: [point], version: state.held };
  const r = await getJson(`/v1/maps/${state.map.id}/query/points`, {
    method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(body),
  });
  const res = r.results[0];
  state.lastQuery = { point, state: res.state, probability: res.probability, version: r.version };
  $('query-result').textContent = `point ${fmt(point)}\nstate ${res.state}\nprobability ${res.probability.toFixed(4)}\nversion ${r.version}`;
  drawSegment(null);
  return state.lastQuery;
}

/** REST segment query; shows and returns the crossing counts. */
async function querySegment(from, to) {
  const r = await getJson(`/v1/maps/${state.map.id}/query/segments`, {
    method: 'POST', headers: { 'Content-Type': 'application/json' },
    body: JSON.stringify({ segments: [{ from, to }], version: state.held }),
  });
  const s = r.results[0];
  state.lastSegment = { from, to, ...s, version: r.version };
  $('query-result').textContent = `segment ${fmt(from)} → ${fmt(to)}\noccupied ${s.occupied}\nfree ${s.free}\nunknown ${s.unknown}\nlength ${s.length_m.toFixed(3)} m`;
  drawSegment(from, to);
  return state.lastSegment;
}

function drawSegment(from, to) {
  if (segmentLine) {
    scene.remove(segmentLine);
    segmentLine.geometry.dispose();
    segmentLine = null;
  }
  if (!from) return;
  const g = new THREE.BufferGeometry().setFromPoints([new THREE.Vector3(...from), new THREE.Vector3(...to)]);
  segmentLine = new THREE.Line(g, new THREE.LineBasicMaterial({ color: 0xffff00, depthTest: false }));
  segmentLine.renderOrder = 10;
  scene.add(segmentLine);
}

// ---------------------------------------------------------------- 2D grid

function refreshGrid() {
  if ($('grid-view').hidden || !state.map) return;
  let url = `/v1/maps/${state.map.id}/grid?format=png&version=${state.held}`;
  // The projection marks a cell occupied if any voxel in the z band is: leave out floor and ceiling.
  for (const key of ['z_min', 'z_max']) {
    const v = $(`grid-${key.replace('_', '-')}`).value;
    if (v !== '') url += `&${key}=${Number(v)}`;
  }
  $('grid-image').src = url;
}

// ---------------------------------------------------------------- panel and controls

function updatePanel() {
  if (!state.store) return;
  $('stat-version').textContent = state.held;
  $('stat-latest').textContent = state.latest;
  $('stat-occupied').textContent = state.store.occupied;
  $('stat-free').textContent = state.store.size - state.store.occupied;
  $('stat-drawn').textContent = state.drawn;
  $('stat-lod').textContent = state.lodDepth;
  $('stat-mode').textContent = state.renderMode;
  $('stat-bytes').textContent = state.bytesFetched;
  const slider = $('version-slider');
  slider.max = state.latest;
  if (!sliderDragging) slider.value = state.follow ? state.latest : state.target ?? state.held;
}

let sliderDragging = false;

function setupControls() {
  $('back').addEventListener('click', () => showList());
  const slider = $('version-slider');
  slider.addEventListener('input', () => { sliderDragging = true; });
  slider.addEventListener('change', () => {
    sliderDragging = false;
    goToVersion(Number(slider.value));
  });
  $('follow').addEventListener('change', (e) => goToVersion(e.target.checked ? null : state.held));
  const toggle = (id, key) => $(id).addEventListener('change', (e) => { state[key] = e.target.checked; rebuildScene(); });
  toggle('show-free', 'showFree');
  toggle('show-frontier', 'showFrontier');
  $('show-trajectories').addEventListener('change', (e) => { state.showTrajectories = e.target.checked; drawTrajectories(); });
  $('render').value = state.render;
  $('render').addEventListener('change', (e) => { state.render = e.target.value; rebuildScene(); });
  $('budget').value = state.budget;
  $('budget').addEventListener('change', (e) => {
    state.budget = Math.max(1000, Number(e.target.value) || 200000);
    rebuildScene();
  });
  const tool = (name) => {
    state.tool = name;
    state.segmentStart = null;
    $('tool-point').classList.toggle('on', name === 'point');
    $('tool-segment').classList.toggle('on', name === 'segment');
  };
  $('tool-point').addEventListener('click', () => tool('point'));
  $('tool-segment').addEventListener('click', () => tool('segment'));
  const view = (grid) => {
    $('viewport').hidden = grid;
    $('grid-view').hidden = !grid;
    $('view-3d').classList.toggle('on', !grid);
    $('view-grid').classList.toggle('on', grid);
    if (grid) refreshGrid();
  };
  $('view-3d').addEventListener('click', () => view(false));
  $('view-grid').addEventListener('click', () => view(true));
  $('grid-z-min').addEventListener('change', refreshGrid);
  $('grid-z-max').addEventListener('change', refreshGrid);
}

setupControls();
(params.has('map') ? openMap(Number(params.get('map'))) : showList()).catch((e) => setStatus(String(e.message || e), true));
