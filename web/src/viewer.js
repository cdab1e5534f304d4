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

// An API token (docs/security-auth.md), given once as ?token=, kept for this tab in sessionStorage:
// sent as a header on fetch, and as ?access_token= on the event feed (EventSource sends no headers).
const token = params.get('token') || sessionStorage.getItem('mapfuse.token') || '';
if (params.has('token')) sessionStorage.setItem('mapfuse.token', token);
function apiFetch(url, options = {}) {
  if (!token) return fetch(url, options);
  return fetch(url, { ...options, headers: { ...(options.headers || {}), Authorization: `Bearer ${token}` } });
}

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
  cutZ: Infinity, // height cut: voxels whose centre is above are hidden (Infinity: off)
  tool: 'point',
  segmentStart: null,
  lastQuery: null,
  lastSegment: null,
  // id -> {robot, live, finished, pose, trajectory: [[x,y,z]...], nodes}. Live sessions: the server's
  // downsampled trail, extended by pose events. Ended ones (live false): their stored trajectory,
  // fetched once (GET .../sessions/{sid}/trajectory), thinned to maxTrajectoryPoints; fetched again
  // after a re-fusion moved its poses.
  sessions: new Map(),
  sessionPage: Math.min(1000, Math.max(1, Number(params.get('sessions_page')) || 100)), // ?limit= of GET .../sessions
  maxTrajectoryPoints: 2000,
  events: null,
  deleted: false,
  renders: 0, // drawings made: rebuilds and in-place updates
  frames: 0,
  frameTimes: [], // recent requestAnimationFrame intervals, ms
  error: null,
};
/** How the drawing was last brought up to date: `lastRebuild` {kind: 'full' | 'partial', cells, boxes, drawn, ms}. */
const stats = { full: 0, partial: 0, lastRebuild: null };
window.mapfuseViewer = {
  state, stats, openMap, goToVersion, queryPoint, querySegment, setCut, thinTrajectory,
  rebuild: () => rebuildScene(),
  /** Puts the camera at `position` looking at `target` (tests). */
  look: (position, target) => {
    controls.target.set(...target);
    camera.position.set(...position);
    controls.update();
  },
  /**
   * What a layer draws, read back from its buffers: {cells: [[address, leaves, x, y, z, edge]...]
   * sorted by address, holesDrawn: free slots not hidden} (tests: a layer updated in place is the
   * one a rebuild makes).
   */
  cells: (name = 'occupied') => {
    const l = layers[name];
    const cells = [];
    let holesDrawn = 0;
    for (let s = 0; l.slots && s < l.used; ++s) {
      const box = l.mode === 'boxes' ? [...l.attributes[0].array.subarray(16 * s + 12, 16 * s + 15), l.attributes[0].array[16 * s]]
        : [...l.attributes[0].array.subarray(3 * s, 3 * s + 3), l.attributes[1].array[s]];
      if (l.address[s] >= 0) cells.push([l.address[s], l.count[s], ...box]);
      else if (box[3] !== 0) ++holesDrawn;
    }
    return { cells: cells.sort((a, b) => a[0] - b[0]), holesDrawn };
  },
  /** Boxes drawn per layer, and the cut each layer's shader applies. */
  scene: () => ({ mode: state.renderMode, occupied: layers.occupied.size, free: layers.free.size, frontier: layers.frontier.size,
    cut: Object.fromEntries(Object.entries(layers).filter(([, l]) => l.mesh).map(([k, l]) => [k, l.uniforms.cutZ.value])),
    trajectoryLines: trajectoryGroup ? trajectoryGroup.children.filter((c) => c.type === 'Line').length : 0,
    endedTrajectoryLines: trajectoryGroup ? trajectoryGroup.children.filter((c) => c.type === 'Line' && c.userData.ended).length : 0,
    poseMarkers: trajectoryGroup ? trajectoryGroup.children.filter((c) => c.type === 'AxesHelper').length : 0 }),
  /**
   * The trajectory lines drawn, read back from their buffers: [{session, ended, dashed, opacity,
   * points: [[x, y, z]...]}] in legend order (tests: what is drawn, not what is held).
   */
  trajectories: () => (trajectoryGroup ? trajectoryGroup.children.filter((c) => c.type === 'Line').map((line) => {
    const a = line.geometry.attributes.position.array;
    const points = [];
    for (let i = 0; i < line.geometry.attributes.position.count; ++i) points.push([a[3 * i], a[3 * i + 1], a[3 * i + 2]]);
    return { session: line.userData.session, ended: line.userData.ended, dashed: line.material.isLineDashedMaterial === true,
      opacity: line.material.opacity, visible: trajectoryGroup.visible, points };
  }) : []),
};

function setStatus(text, error = false) {
  const el = $('status');
  el.textContent = text;
  el.classList.toggle('error', error);
  if (error) state.error = text;
}

async function getJson(url, options) {
  const r = await apiFetch(url, options);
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
  const r = await apiFetch(url);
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
      // A small diff updates the drawing in place (what it changed); a large one (the first load,
      // a jump far back) rebuilds it whole, which is then cheaper.
      const inPlace = layers.occupied.slots !== null && (!state.showFree || layers.free.slots !== null) && diff.count <= store.size / 4;
      const changes = [];
      const t = performance.now();
      store.apply(diff, inPlace ? (a, held, after) => changes.push(a, held, after) : null);
      state.held = want;
      state.bytesFetched += bytes;
      state.diffRequests.push({ from, to: want, bytes, entries: diff.count, decodeMs, applyMs: performance.now() - t });
      if (inPlace) updateScene(changes);
      else rebuildScene();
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
  trajectoryCache = new Map(); // fetches still under way for the old map find their entry gone
  state.diffRequests = [];
  state.bytesFetched = 0;
  state.lastQuery = state.lastSegment = state.segmentStart = null;
  for (const layer of Object.values(layers)) layer.clear();
}

// ---------------------------------------------------------------- live: events and sessions

function connectEvents() {
  const id = state.map.id;
  const es = new EventSource(`/v1/maps/${id}/events${token ? `?access_token=${encodeURIComponent(token)}` : ''}`);
  state.events = es;
  es.addEventListener('version', (e) => {
    const data = JSON.parse(e.data);
    state.latest = Math.max(state.latest, data.version);
    updatePanel();
    sync();
    // A re-fusion moved stored poses: fetch the moved ended sessions' trajectories again (all of
    // them when the source was too large to come whole). A state event (a new watcher, or a
    // reconnect whose replay was lost) may hide one: refetch what was fetched before its version.
    if (data.source && data.source.kind === 'refusion') {
      const moved = data.source.sessions && typeof data.source.sessions === 'object' ? Object.keys(data.source.sessions) : null;
      refetchTrajectories((id) => moved === null || moved.includes(id));
    } else if (data.current) {
      refetchTrajectories((id, entry) => entry.asOf < data.version);
    }
  });
  es.addEventListener('sessions', () => loadSessions().catch((err) => { if (!state.deleted && state.events === es) setStatus(String(err.message || err), true); }));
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

let sessionLoads = 0; // the latest loadSessions wins: an older answer that arrives later is dropped

/** Every stored session of the open map, live and ended, page by page (`next_after`). */
async function loadSessions() {
  if (!state.map) return;
  const mapId = state.map.id;
  const load = ++sessionLoads;
  const sessions = [];
  let after = null;
  for (;;) {
    const page = await getJson(`/v1/maps/${mapId}/sessions?limit=${state.sessionPage}` +
      (after === null ? '' : `&after=${encodeURIComponent(after)}`));
    sessions.push(...page.sessions);
    if (page.next_after === null || page.next_after === undefined || page.next_after === after || page.sessions.length === 0) break;
    after = page.next_after;
  }
  if (load !== sessionLoads || !state.map || state.map.id !== mapId) return; // a newer load, or another map
  const held = state.sessions;
  state.sessions = new Map();
  for (const s of sessions) {
    if (s.live === false) {
      // Ended: its whole stored trajectory, fetched once. Until it arrives: the last one fetched,
      // or the trail of a session that was live until now.
      const cached = trajectoryCache.get(s.id);
      const before = held.get(s.id);
      const trajectory = cached && cached.points ? cached.points : before ? before.trajectory : [];
      state.sessions.set(s.id, { robot: s.robot, live: false, finished: true, pose: null, trajectory,
        nodes: cached && cached.points ? cached.nodes : s.nodes, endedMs: s.ended_ms });
      if (s.nodes !== 0) fetchTrajectory(mapId, s.id);
      continue;
    }
    // Pose events that arrived while this was fetched may already have taken a session further.
    const newer = held.get(s.id);
    const trajectory = newer && newer.trajectory.length > (s.trajectory || []).length ? newer.trajectory : s.trajectory || [];
    state.sessions.set(s.id, { robot: s.robot, live: true, finished: s.finished, pose: newer && newer.pose ? newer.pose : s.pose, trajectory,
      poseSource: s.pose_source });
  }
  drawTrajectories();
  updateGridSources();
}

/** The grid selector offers the map and every live RBPF session (each has a grid of its own). */
function updateGridSources() {
  const select = $('grid-source');
  const chosen = select.value;
  const rbpf = [...state.sessions].filter(([, s]) => s.live && s.poseSource === 'rbpf');
  select.replaceChildren(new Option('the map (z band)', ''),
    ...rbpf.map(([id, s]) => new Option(`RBPF grid of ${s.robot || id}`, id)));
  select.value = rbpf.some(([id]) => id === chosen) ? chosen : '';
  if (select.value !== chosen) refreshGrid();
}

/**
 * Ended sessions' trajectories, by session id: {asOf (latest version known when fetched), points
 * (null until it arrives), nodes}. An entry is fetched once; refetchTrajectories drops entries and
 * fetches them again. A fetch whose entry was dropped meanwhile is ignored (a newer one follows).
 */
let trajectoryCache = new Map();

function fetchTrajectory(mapId, id) {
  if (trajectoryCache.has(id)) return;
  const entry = { asOf: state.latest, points: null, nodes: 0 };
  trajectoryCache.set(id, entry);
  getJson(`/v1/maps/${mapId}/sessions/${encodeURIComponent(id)}/trajectory`).then((body) => {
    if (trajectoryCache.get(id) !== entry) return;
    entry.points = thinTrajectory(body.trajectory.map((n) => n.T_map_base.slice(0, 3)), state.maxTrajectoryPoints);
    entry.nodes = body.trajectory.length;
    const s = state.sessions.get(id);
    if (s && !s.live) {
      s.trajectory = entry.points;
      s.nodes = entry.nodes;
      drawTrajectories();
    }
  }, (err) => {
    if (trajectoryCache.get(id) !== entry) return;
    trajectoryCache.delete(id); // tried again on the next sessions event
    if (!state.deleted) setStatus(String(err.message || err), true);
  });
}

/** Fetches again the ended sessions' trajectories that `stale(id, entry)` picks (their poses moved). */
function refetchTrajectories(stale) {
  if (!state.map) return;
  for (const [id, entry] of [...trajectoryCache]) {
    if (!stale(id, entry)) continue;
    trajectoryCache.delete(id); // the old points stay drawn until the new ones arrive
    const s = state.sessions.get(id);
    if (s && !s.live) fetchTrajectory(state.map.id, id);
  }
}

/**
 * At most `max` of `points` (≥ 2), evenly spaced by index, the first and the last kept: a long
 * stored trajectory (a node per frame, thousands) is drawn as a line of at most `max` vertices.
 */
function thinTrajectory(points, max) {
  if (points.length <= max) return points;
  const out = new Array(max);
  for (let i = 0; i < max; ++i) out[i] = points[Math.round((i * (points.length - 1)) / (max - 1))];
  return out;
}

function onPose(event) {
  let s = state.sessions.get(event.session);
  if (s && !s.live) return; // ended (a replayed event): its stored trajectory is drawn
  if (!s) {
    s = { robot: event.robot, live: true, finished: false, pose: null, trajectory: [] };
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

// ---------------------------------------------------------------- drawing: box layers

/** The cell at `depth` a leaf is drawn in: its ancestor there, or the leaf itself if it is coarser. */
const cellAt = (a, depth) => (depthOf(a) > depth ? ancestorOf(a, depth) : a);

/**
 * Level of detail, independent of the resolution: the deepest depth at which the leaves, merged
 * into their ancestors, give at most `budget` boxes. Returns {depth, counts, finer}: `counts` maps
 * each cell at that depth to the number of leaves in it, `finer` the same one level down; either is
 * null where its level is 16, the leaves themselves (one each). Leaves already coarser than a level
 * are kept as they are.
 */
function aggregate(leaves, budget) {
  let depth = MAX_DEPTH;
  let counts = null;
  let finer = null;
  let n = leaves.length;
  while (n > budget && depth > 1) {
    --depth;
    const next = new LeafTable(n / 4); // a level up has ~1/4 the cells of a surface
    if (counts === null) for (let i = 0; i < leaves.length; ++i) next.add(cellAt(leaves[i], depth), 1);
    else counts.forEach((a, c) => next.add(cellAt(a, depth), c));
    finer = counts;
    counts = next;
    n = next.size;
  }
  return { depth, counts, finer };
}

/** Cubes or the point/box shader for a layer of `n` boxes (the *draw as* choice). */
function modeFor(n) {
  return state.render === 'auto' ? (n > state.boxLimit ? 'points' : 'boxes') : state.render;
}

// The height cut (state.cutZ): every layer's shader hides the voxels whose centre is above it, and
// picking skips them (BoxLayer.pick). "Off" is a height no map reaches.
const CUT_OFF = 1e30;
const cutUniform = { value: CUT_OFF };

// RViz's height colouring, in the shaders: hue from blue (zRange.x) to red (zRange.x + zRange.y),
// full saturation, as THREE.Color.setHSL(hue, 1, 0.5). A live update that moves the lowest or the
// highest voxel changes two uniforms, not every box's colour.
const heightGlsl = `
  uniform vec2 zRange;
  vec3 heightColor(float z) {
    float t = clamp((z - zRange.x) / zRange.y, 0.0, 1.0);
    float h = (1.0 - t) * 4.0; // hue * 6: 4 blue, 0 red
    return clamp(abs(mod(h + vec3(0.0, 4.0, 2.0), 6.0) - 3.0) - 1.0, 0.0, 1.0);
  }`;

/**
 * three's Lambert (occupied: lit, coloured by height) or basic (free, boundary: one translucent
 * colour) material for instanced cubes, with the height cut: a cube whose centre (its instance's
 * translation) is above it goes behind the far plane, whole.
 */
function cubeMaterial(hex, opacity, uniforms) {
  const byHeight = hex === null;
  const material = byHeight ? new THREE.MeshLambertMaterial({ color: 0xffffff })
    : new THREE.MeshBasicMaterial({ color: hex, transparent: true, opacity, depthWrite: false });
  material.onBeforeCompile = (shader) => {
    Object.assign(shader.uniforms, uniforms);
    shader.vertexShader = `uniform float cutZ;\n${byHeight ? `${heightGlsl}\nvarying vec3 vHeight;\n` : ''}${shader.vertexShader}`
      .replace('#include <project_vertex>', `#include <project_vertex>
        if (instanceMatrix[3].z > cutZ) gl_Position = vec4(0.0, 0.0, 2.0, 1.0);
        ${byHeight ? 'vHeight = heightColor(instanceMatrix[3].z);' : ''}`);
    if (byHeight) {
      shader.fragmentShader = `varying vec3 vHeight;\n${shader.fragmentShader}`
        .replace('#include <color_fragment>', '#include <color_fragment>\n  diffuseColor.rgb *= vHeight;');
    }
  };
  material.customProgramCacheKey = () => (byHeight ? 'mapfuse-cubes-height' : 'mapfuse-cubes-flat');
  return material;
}

// Square points sized to the voxel's projected edge: one vertex per voxel instead of a cube's 24,
// which is what a software rasteriser can afford for hundreds of thousands of voxels. A free slot
// (edge 0) and a voxel above the cut go behind the far plane.
const pointVertex = `
  attribute float edge;
  uniform float projScale;
  uniform float cutZ;
  uniform vec3 flatColor;
  ${heightGlsl}
  varying vec3 vColor;
  void main() {
    vec4 mv = modelViewMatrix * vec4(position, 1.0);
    gl_Position = projectionMatrix * mv;
    // A cube seen at an angle covers more than its edge: 1.25 closes the gaps between neighbours.
    gl_PointSize = clamp(1.25 * edge * projScale / -mv.z, 1.0, 128.0);
    if (edge == 0.0 || position.z > cutZ) gl_Position = vec4(0.0, 0.0, 2.0, 1.0);
  #ifdef BY_HEIGHT
    vColor = heightColor(position.z);
  #else
    vColor = flatColor;
  #endif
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

/**
 * One layer of boxes (occupied, free or unknown boundary) in one buffer, one slot per drawn cell:
 * instanced cubes or the point/box shader. `build` draws a list of leaves whole (level of detail
 * first). After that `add` and `remove` take single leaves: the cell a leaf falls in keeps a count
 * of its leaves, and only a cell that appears or disappears writes its slot (freed slots are hidden
 * and reused), so a live update costs what it changes. `finish` uploads the slots written, or
 * answers null when the layer must be built whole again: the level of detail or the drawing mode
 * would change, the buffer is full, or a quarter of it is holes.
 */
class BoxLayer {
  /** `hex` null: coloured by height; else one colour at `opacity`. */
  constructor(hex = null, opacity = 1) {
    this.hex = hex;
    this.opacity = opacity;
    this.uniforms = { cutZ: cutUniform, zRange: { value: new THREE.Vector2(0, 1) }, flatColor: { value: new THREE.Color(hex ?? 0xffffff) } };
    this.mesh = null;
    this.slots = null; // cell address -> slot
    this.depth = MAX_DEPTH;
    this.mode = 'boxes';
    this.zMin = 0;
    this.zMax = 0;
  }

  get size() {
    return this.slots ? this.slots.size : 0;
  }

  build(leaves, budget) {
    this.clear();
    const t0 = performance.now();
    const { depth, counts, finer } = aggregate(leaves, budget);
    const t1 = performance.now();
    this.depth = depth;
    this.finer = finer; // leaf counts one level down: tells when the level of detail must change
    this.leafCount = leaves.length;
    const n = counts ? counts.size : leaves.length;
    this.mode = modeFor(n);
    this.capacity = Math.max(1024, Math.ceil(1.25 * n)); // room to grow in place
    this.slots = new LeafTable(this.capacity);
    this.address = new Float64Array(this.capacity).fill(-1); // slot -> cell, -1 when free
    this.count = new Uint32Array(this.capacity); // slot -> leaves in the cell
    this.freeSlots = [];
    this.used = 0; // slots handed out so far (free ones included): what is drawn
    this.zLevels = new Map(); // cell centre z -> cells there, for the colour range
    this.createMesh();
    this.begin();
    if (counts) counts.forEach((a, c) => { this.count[this.insert(a)] = c; });
    else for (let i = 0; i < n; ++i) this.count[this.insert(leaves[i])] = 1;
    this.upload(true);
    this.buildMs = { lod: t1 - t0, draw: performance.now() - t1 };
    return { cells: n, boxes: n };
  }

  clear() {
    if (this.mesh) {
      scene.remove(this.mesh);
      if (this.mesh.isInstancedMesh) this.mesh.dispose();
      else this.mesh.geometry.dispose();
      this.mesh.material.dispose();
    }
    this.mesh = null;
    this.slots = null;
    this.finer = null;
  }

  createMesh() {
    const cap = this.capacity;
    if (this.mode === 'boxes') {
      this.mesh = new THREE.InstancedMesh(boxGeometry, cubeMaterial(this.hex, this.opacity, this.uniforms), cap);
      this.attributes = [this.mesh.instanceMatrix];
    } else {
      const g = new THREE.BufferGeometry();
      g.setAttribute('position', new THREE.BufferAttribute(new Float32Array(3 * cap), 3));
      g.setAttribute('edge', new THREE.BufferAttribute(new Float32Array(cap), 1));
      const material = new THREE.ShaderMaterial({
        vertexShader: pointVertex, fragmentShader: pointFragment,
        uniforms: { ...this.uniforms, projScale: { value: 1 }, opacity: { value: this.opacity } },
        defines: this.hex === null ? { BY_HEIGHT: '' } : {},
        transparent: this.opacity < 1, depthWrite: this.opacity >= 1,
      });
      this.mesh = new THREE.Points(g, material);
      this.mesh.onBeforeRender = (r, sc, cam) => {
        const h = r.getSize(new THREE.Vector2()).y;
        material.uniforms.projScale.value = h / (2 * Math.tan(THREE.MathUtils.degToRad(cam.fov) / 2));
      };
      this.attributes = [g.attributes.position, g.attributes.edge];
    }
    this.mesh.frustumCulled = false; // its bounds change in place; raycasts recompute them
    scene.add(this.mesh);
  }

  /** Starts counting what an update touches. */
  begin() {
    this.touched = new Set(); // cells whose leaf count changed
    this.written = 0; // slots written
    this.lo = Infinity; // range of slots written
    this.hi = -1;
    this.stale = false; // set when the layer must be built whole
    this.zChanged = false;
  }

  /** A leaf of this layer appeared. */
  add(leaf) {
    if (this.stale) return;
    ++this.leafCount;
    if (this.finer) this.finer.add(cellAt(leaf, this.depth + 1), 1);
    const cell = cellAt(leaf, this.depth);
    this.touched.add(cell);
    const s = this.slots.get(cell);
    if (s !== undefined) {
      ++this.count[s];
      return;
    }
    const t = this.insert(cell);
    if (t < 0) this.stale = true;
    else this.count[t] = 1;
  }

  /** A leaf of this layer went (removed, or moved to another layer). */
  remove(leaf) {
    if (this.stale) return;
    --this.leafCount;
    if (this.finer) {
      const f = cellAt(leaf, this.depth + 1);
      if (this.finer.add(f, -1) === 0) this.finer.delete(f);
    }
    const cell = cellAt(leaf, this.depth);
    this.touched.add(cell);
    const s = this.slots.get(cell);
    if (s === undefined) {
      this.stale = true; // not drawn: the layer is out of step with the store
      return;
    }
    if (--this.count[s] > 0) return;
    this.slots.delete(cell);
    this.address[s] = -1;
    this.freeSlots.push(s);
    const z = centreOf(cell, state.map.resolution_m)[2];
    const k = this.zLevels.get(z) - 1;
    if (k > 0) this.zLevels.set(z, k);
    else {
      this.zLevels.delete(z);
      this.zChanged = true;
    }
    this.write(s, null, 0);
  }

  /** Puts a new cell in a free slot; returns the slot, or -1 when the buffer is full. */
  insert(cell) {
    const s = this.freeSlots.length ? this.freeSlots.pop() : this.used < this.capacity ? this.used++ : -1;
    if (s < 0) return -1;
    this.slots.set(cell, s);
    this.address[s] = cell;
    const centre = centreOf(cell, state.map.resolution_m);
    const k = this.zLevels.get(centre[2]);
    this.zLevels.set(centre[2], (k ?? 0) + 1);
    if (k === undefined) this.zChanged = true;
    this.write(s, centre, sizeAt(depthOf(cell), state.map.resolution_m));
    return s;
  }

  /** Writes slot `s`: a box of `edge` at `centre`, or hidden (edge 0). */
  write(s, centre, edge) {
    if (this.mode === 'boxes') {
      const m = this.attributes[0].array;
      m.fill(0, 16 * s, 16 * s + 16);
      m[16 * s] = m[16 * s + 5] = m[16 * s + 10] = edge; // scale 0 at the origin: no area, not drawn
      if (centre) m.set(centre, 16 * s + 12);
      m[16 * s + 15] = 1;
    } else {
      if (centre) this.attributes[0].array.set(centre, 3 * s);
      this.attributes[1].array[s] = edge;
    }
    ++this.written;
    this.lo = Math.min(this.lo, s);
    this.hi = Math.max(this.hi, s);
  }

  /** Ends an update: {cells, boxes} it touched, or null if the layer must be built whole. */
  finish(budget) {
    if (this.stale) return null;
    const n = this.slots.size;
    // aggregate() would choose this depth again: it fits the budget and one level finer does not.
    const finerCount = this.depth === MAX_DEPTH ? Infinity : this.finer ? this.finer.size : this.leafCount;
    const lodHolds = (n <= budget || this.depth === 1) && finerCount > budget;
    const holes = this.freeSlots.length;
    if (!lodHolds || modeFor(n) !== this.mode || (holes > 1024 && 4 * holes > this.used)) return null;
    this.upload(false);
    return { cells: this.touched.size, boxes: this.written };
  }

  /** Sends the slots written to the GPU (all of them after a build), and the colour range. */
  upload(whole) {
    for (const attribute of this.attributes) {
      attribute.clearUpdateRanges();
      if (!whole && this.hi >= this.lo) attribute.addUpdateRange(this.lo * attribute.itemSize, (this.hi - this.lo + 1) * attribute.itemSize);
      if (whole || this.hi >= this.lo) attribute.needsUpdate = true;
    }
    if (this.mesh.isInstancedMesh) {
      this.mesh.count = this.used;
      this.mesh.boundingSphere = this.mesh.boundingBox = null;
    } else {
      this.mesh.geometry.setDrawRange(0, this.used);
      this.mesh.geometry.boundingSphere = this.mesh.geometry.boundingBox = null;
    }
    if (whole || this.zChanged) {
      let zMin = Infinity;
      let zMax = -Infinity;
      for (const z of this.zLevels.keys()) {
        zMin = Math.min(zMin, z);
        zMax = Math.max(zMax, z);
      }
      this.zMin = zMin === Infinity ? 0 : zMin;
      this.zMax = zMax === -Infinity ? 0 : zMax;
      this.uniforms.zRange.value.set(this.zMin, this.zMax > this.zMin ? this.zMax - this.zMin : 1);
    }
  }

  /** Bounds of the boxes drawn (for framing the camera); three's would count the unused slots. */
  boundingBox() {
    const box = new THREE.Box3();
    const res = state.map.resolution_m;
    const centre = [0, 0, 0];
    const corner = new THREE.Vector3();
    for (let s = 0; s < this.used; ++s) {
      const a = this.address[s];
      if (a < 0) continue;
      centreOf(a, res, centre);
      const half = sizeAt(depthOf(a), res) / 2;
      box.expandByPoint(corner.set(centre[0] - half, centre[1] - half, centre[2] - half));
      box.expandByPoint(corner.set(centre[0] + half, centre[1] + half, centre[2] + half));
    }
    return box;
  }

  /**
   * The first box along the ray that is drawn (not a free slot, not above the height cut):
   * {address, point} where `point` is where the ray meets a cube, or the centre of a point box.
   */
  pick(ray) {
    if (!this.mesh || this.size === 0) return null;
    const res = state.map.resolution_m;
    // A point box is drawn as a square around its centre: a ray through its corner is √3/2 of an
    // edge from the centre (half an edge missed clicks between four voxels).
    if (this.mode === 'points') ray.params.Points.threshold = (Math.sqrt(3) / 2) * sizeAt(this.depth, res);
    const cut = Math.fround(state.cutZ); // the shader compares in float32
    const centre = [0, 0, 0];
    for (const hit of ray.intersectObject(this.mesh, false)) {
      const a = this.address[this.mode === 'points' ? hit.index : hit.instanceId];
      if (a < 0) continue;
      centreOf(a, res, centre);
      if (Math.fround(centre[2]) > cut) continue;
      return { address: a, point: this.mode === 'points' ? [...centre] : hit.point };
    }
    return null;
  }
}

const layers = { occupied: new BoxLayer(), free: new BoxLayer(0x44cc66, 0.15), frontier: new BoxLayer(0xffdd33, 0.3) };

/** Rebuilds every layer whole from the held leaves (first load, a toggle, a budget change, LOD). */
function rebuildScene() {
  if (!renderer || !state.store) return;
  const t0 = performance.now();
  const { occupied, free } = state.store.split();
  const t1 = performance.now();
  const done = [layers.occupied.build(occupied, state.budget)];
  if (state.showFree) done.push(layers.free.build(free, state.budget));
  else layers.free.clear();
  if (state.showFrontier) done.push(layers.frontier.build(frontier(free), state.budget));
  else layers.frontier.clear();
  state.rebuildMs = { collect: t1 - t0, lod: layers.occupied.buildMs.lod, draw: performance.now() - t1 - layers.occupied.buildMs.lod };
  drawn('full', done, t0);
}

/**
 * Updates the drawing in place after a small diff: `changes` are the store's (address, held,
 * after) triples. Only the cells they fall in are touched; if a layer cannot stay as it is (see
 * BoxLayer.finish), everything is rebuilt. The unknown boundary depends on neighbours, so when it
 * is shown it is recomputed whole.
 */
function updateScene(changes) {
  const t0 = performance.now();
  const store = state.store;
  const free = state.showFree ? layers.free : null;
  const layerOf = (l) => (l === undefined ? null : store.isOccupied(l) ? layers.occupied : free);
  layers.occupied.begin();
  free?.begin();
  for (let i = 0; i < changes.length; i += 3) {
    const from = layerOf(changes[i + 1]);
    const to = layerOf(changes[i + 2]);
    if (from === to) continue; // a new value in the same layer: the same cell, the same box
    from?.remove(changes[i]);
    to?.add(changes[i]);
  }
  const done = [layers.occupied.finish(state.budget)];
  if (free) done.push(free.finish(state.budget));
  if (done.includes(null)) {
    rebuildScene();
    return;
  }
  if (state.showFrontier) done.push(layers.frontier.build(frontier(store.split().free), state.budget));
  drawn('partial', done, t0);
}

/** After a rebuild or an update: the counters, the panel, and the camera on the first drawing. */
function drawn(kind, done, t0) {
  const occupied = layers.occupied;
  state.lodDepth = occupied.depth;
  state.renderMode = occupied.mode;
  state.drawn = occupied.size;
  if (firstFrame && occupied.size > 0) {
    frameCamera(occupied.boundingBox());
    firstFrame = false;
  }
  ++state.renders;
  ++stats[kind];
  stats.lastRebuild = { kind, cells: done.reduce((s, d) => s + d.cells, 0), boxes: done.reduce((s, d) => s + d.boxes, 0),
    drawn: occupied.size + layers.free.size + layers.frontier.size, ms: performance.now() - t0 };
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

/**
 * Every session's trajectory and the legend (#sessions). Live sessions: a solid line and their
 * current pose (axes). Ended ones: a dimmer dashed line, "(ended)" in the legend.
 */
function drawTrajectories() {
  if (!trajectoryGroup) return;
  for (const child of [...trajectoryGroup.children]) {
    trajectoryGroup.remove(child);
    child.geometry?.dispose();
    child.material?.dispose();
  }
  trajectoryGroup.visible = state.showTrajectories;
  const palette = [0xffffff, 0x00e5ff, 0xff4dd2, 0xc6ff00, 0xffab40];
  const res = state.map ? state.map.resolution_m : 0.05;
  let i = 0;
  const list = $('sessions');
  list.replaceChildren();
  for (const [id, s] of state.sessions) {
    const color = palette[i++ % palette.length];
    const ended = s.live === false;
    if (s.trajectory.length >= 2) {
      const g = new THREE.BufferGeometry().setFromPoints(s.trajectory.map((p) => new THREE.Vector3(p[0], p[1], p[2])));
      const material = ended
        ? new THREE.LineDashedMaterial({ color, dashSize: 3 * res, gapSize: 2 * res, transparent: true, opacity: 0.5 })
        : new THREE.LineBasicMaterial({ color });
      const line = new THREE.Line(g, material);
      if (ended) line.computeLineDistances();
      line.userData = { session: id, ended };
      trajectoryGroup.add(line);
    }
    if (s.pose) {
      const [x, y, z, qx, qy, qz, qw] = s.pose.T_map_base;
      const axes = new THREE.AxesHelper(Math.max(0.3, 10 * res));
      axes.position.set(x, y, z);
      axes.quaternion.set(qx, qy, qz, qw);
      trajectoryGroup.add(axes);
    }
    const li = document.createElement('li');
    li.dataset.session = id;
    li.classList.toggle('ended', ended);
    const swatch = document.createElement('span');
    swatch.className = 'swatch';
    swatch.style.borderColor = `#${color.toString(16).padStart(6, '0')}`;
    const label = document.createElement('span');
    label.textContent = `${s.robot || id}${s.finished || ended ? ' (ended)' : ''}: ${s.trajectory.length} points` +
      (ended && s.nodes > s.trajectory.length ? ` of ${s.nodes} nodes` : '') +
      (s.pose ? ` at (${s.pose.T_map_base.slice(0, 3).map((v) => v.toFixed(2)).join(', ')})` : '');
    li.append(swatch, label);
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

/** The point just inside the first drawn box under the pixel (not one hidden by the cut), or null. */
function pick(clientX, clientY) {
  const rect = renderer.domElement.getBoundingClientRect();
  const ndc = new THREE.Vector2(((clientX - rect.left) / rect.width) * 2 - 1, -((clientY - rect.top) / rect.height) * 2 + 1);
  raycaster.setFromCamera(ndc, camera);
  const hit = layers.occupied.pick(raycaster);
  if (!hit) return null;
  if (layers.occupied.mode === 'points') return hit.point; // the voxel's centre
  // A hair inside the box, so the point falls in the voxel that was hit, not its neighbour.
  const p = hit.point.clone().addScaledVector(raycaster.ray.direction, state.map.resolution_m * 1e-3);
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

// The grid shown: the map's projection over the z band, or the best particle's grid of a live
// pose_source rbpf session (GET .../sessions/{sid}/grid, docs/rbpf.md), refreshed every second.
let sessionGridTimer = null;

function refreshGrid() {
  if (sessionGridTimer !== null) {
    clearTimeout(sessionGridTimer);
    sessionGridTimer = null;
  }
  if ($('grid-view').hidden || !state.map) return;
  const source = $('grid-source').value;
  if (source) {
    $('grid-image').src = `/v1/maps/${state.map.id}/sessions/${encodeURIComponent(source)}/grid?format=png&t=${Date.now()}`;
    sessionGridTimer = setTimeout(refreshGrid, 1000);
    return;
  }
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
  // The cut slider spans the occupied voxels drawn, one step more at the top: "off".
  const res = state.map ? state.map.resolution_m : 0.05;
  const half = sizeAt(layers.occupied.depth, res) / 2;
  const cut = $('cut-z');
  const low = Math.floor((layers.occupied.zMin - half) / res) * res;
  cut.step = res;
  cut.min = low.toFixed(6);
  cut.max = (low + Math.ceil((layers.occupied.zMax + half - low) / res + 1) * res).toFixed(6);
  cut.value = Number.isFinite(state.cutZ) ? state.cutZ : cut.max;
  if (document.activeElement !== $('cut-z-value')) $('cut-z-value').value = Number.isFinite(state.cutZ) ? String(state.cutZ) : '';
}

/** Hides the voxels whose centre is above `z` metres, in every layer; null (or Infinity) shows all. */
function setCut(z) {
  state.cutZ = z === null || !Number.isFinite(z) ? Infinity : z;
  cutUniform.value = Number.isFinite(state.cutZ) ? state.cutZ : CUT_OFF;
  updatePanel();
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
  $('cut-z').addEventListener('input', (e) => {
    const v = Number(e.target.value);
    setCut(v >= Number(e.target.max) - Number(e.target.step) / 2 ? null : v);
  });
  $('cut-z-value').addEventListener('change', (e) => setCut(e.target.value.trim() === '' ? null : Number(e.target.value)));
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
  $('grid-source').addEventListener('change', refreshGrid);
}

setupControls();
(params.has('map') ? openMap(Number(params.get('map'))) : showList()).catch((e) => setStatus(String(e.message || e), true));
