// The viewer in headless Chromium against a real mapfused: lists a map, draws it (checked in the
// screenshot's pixels), counts what the API counts, follows a new version through the event stream
// with only a diff fetched, steps back with the slider, shows what the REST queries answer, and
// draws live and ended sessions' trajectories (an ended one moved by a pose correction).
import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { startServer, createMap, insertScan, api, floor, wall, voxels } from './server.mjs';
import { launch } from './browser.mjs';
import { decodePng } from './png.mjs';
import { setTimeout as sleep } from 'node:timers/promises';

let server;
let browser;
let page;
let map;
const requests = []; // every request the page made: {url, bytes}
let firstVersion;

before(async () => {
  server = await startServer();
  map = await createMap(server.base, 'viewer room', 0.1);
  await insertScan(server.base, map.id, floor(0, 0, 4, 4, 0.05), [0, 0, 1.5]);
  firstVersion = (await insertScan(server.base, map.id, wall(2, -2, 2, 2, 0.05), [0, 0, 1])).version;
  browser = await launch();
  page = await browser.context.newPage();
  page.on('pageerror', (e) => console.error('page error:', e));
  // Recorded when the request is sent (in order, before the page can have the answer); the body
  // size once it has arrived (await entry.done).
  page.on('request', (request) => {
    const url = new URL(request.url());
    if (!url.pathname.startsWith('/v1/')) return;
    const entry = { url: url.pathname + url.search, bytes: -1 };
    entry.done = url.pathname.endsWith('/events') ? Promise.resolve() : request.response()
      .then((r) => (r ? r.body() : Buffer.alloc(0)))
      .then((b) => { entry.bytes = b.length; }, () => {});
    requests.push(entry);
  });
  await page.goto(server.base + '/');
});

after(async () => {
  await browser?.close();
  await server?.stop();
});

const viewerState = (expr) => page.evaluate(`(() => { const s = window.mapfuseViewer.state; return ${expr}; })()`);
const waitFor = (expr) => page.waitForFunction(`(() => { const s = window.mapfuseViewer && window.mapfuseViewer.state; return s && (${expr}); })()`, null, { timeout: 120000 });
const text = async (id) => (await page.textContent(`#${id}`)).trim();

test('the page lists the map with its stats', async () => {
  const row = page.locator(`tr[data-map-id="${map.id}"]`);
  await row.waitFor();
  const cells = await row.locator('td').allTextContents();
  const stats = (await api(server.base, 'GET', `/v1/maps/${map.id}`)).body;
  assert.deepEqual(cells, [String(map.id), 'viewer room', '0.1', String(firstVersion), String(stats.stats.leaves),
    `${(stats.stats.memory_bytes / 1048576).toFixed(1)} MiB`, '0']);
});

test('opening the map loads one full version and counts what the API counts', async () => {
  await page.locator(`tr[data-map-id="${map.id}"]`).click();
  await waitFor(`s.held === ${firstVersion} && s.renders > 0 && !s.busy`);
  const occupied = await voxels(server.base, map.id, 'occupied');
  const all = await voxels(server.base, map.id, 'all');
  assert.equal(Number(await text('stat-occupied')), occupied.count);
  assert.equal(Number(await text('stat-occupied')) + Number(await text('stat-free')), all.count);
  assert.equal(await viewerState('s.drawn'), occupied.count, 'a small map is drawn at full depth');
  assert.equal(await viewerState('s.store.mismatches'), 0);
  const diffs = requests.filter((r) => r.url.includes('/diff'));
  assert.deepEqual(diffs.map((r) => r.url), [`/v1/maps/${map.id}/diff?from=0&to=${firstVersion}`]);
});

async function countColours() {
  const frames = await viewerState('s.frames');
  await waitFor(`s.frames > ${frames + 2}`);
  const png = decodePng(await page.locator('#viewport canvas').screenshot());
  let background = 0;
  let blue = 0;
  let red = 0;
  for (let i = 0; i < png.width * png.height; ++i) {
    const [r, g, b] = png.pixels.subarray(i * png.channels, i * png.channels + 3);
    if (Math.abs(r - 0x1d) < 4 && Math.abs(g - 0x1f) < 4 && Math.abs(b - 0x21) < 4) ++background;
    else if (b > r + 80 && b > g) ++blue;
    else if (r > b + 80 && r > g + 40) ++red;
  }
  return { background, blue, red, total: png.width * png.height };
}

test('the screenshot shows voxels coloured by height, blue low and red high', async () => {
  const { background, blue, red, total } = await countColours();
  assert.ok(blue > total / 100, `blue (floor) pixels: ${blue} of ${total}`);
  assert.ok(red > total / 500, `red (wall top) pixels: ${red} of ${total}`);
  assert.ok(background > total / 10 && background < total * 0.95, `background pixels: ${background} of ${total}`);
});

test('a new version appears without a reload and only its diff is fetched', async () => {
  await page.evaluate(() => { window.__notReloaded = true; });
  const before = requests.length;
  const first = requests.find((r) => r.url.includes('diff?from=0'));
  await first.done;
  const firstLoad = first.bytes;
  const next = (await insertScan(server.base, map.id, wall(-2, -1, 1, 1, 0.05), [0, 0, 1])).version;
  await waitFor(`s.held === ${next} && !s.busy`);
  assert.equal(await page.evaluate(() => window.__notReloaded), true);
  const occupied = await voxels(server.base, map.id, 'occupied');
  assert.equal(Number(await text('stat-occupied')), occupied.count);
  const fetched = requests.slice(before);
  const diffs = fetched.filter((r) => r.url.includes('/diff'));
  assert.deepEqual(diffs.map((r) => r.url), [`/v1/maps/${map.id}/diff?from=${firstVersion}&to=${next}`]);
  await diffs[0].done;
  assert.ok(diffs[0].bytes > 0 && diffs[0].bytes < firstLoad, `update ${diffs[0].bytes} B, first load ${firstLoad} B`);
  assert.ok(!fetched.some((r) => r.url.includes('from=0')), 'no full version after the first load');
  assert.ok(!fetched.some((r) => /\/voxels|octomap|cloud\.pcd/.test(r.url)), 'no full map fetched');
});

test('the version slider shows an older state', async () => {
  await page.$eval('#version-slider', (el, v) => {
    el.value = String(v);
    el.dispatchEvent(new Event('change'));
  }, 1);
  await waitFor('s.held === 1 && !s.busy');
  const occupied = await voxels(server.base, map.id, 'occupied', 1);
  assert.equal(Number(await text('stat-occupied')), occupied.count);
  assert.equal(await text('stat-version'), '1');
  assert.ok(requests.some((r) => r.url.endsWith(`diff?from=3&to=1`)), 'stepped back by a diff from the held version');
  // Back to live.
  await page.check('#follow');
  await waitFor('s.held === 3 && !s.busy');
  assert.equal(Number(await text('stat-occupied')), (await voxels(server.base, map.id, 'occupied')).count);
});

/** Screen position of a voxel centre of the wall at x = 2, seen from the page's camera. */
async function screenPointOfWall() {
  const box = await page.locator('#viewport canvas').boundingBox();
  return { x: box.x + box.width / 2, y: box.y + box.height / 2, box };
}

test('clicking a voxel shows the state and probability the REST API gives there', async () => {
  const { box } = await screenPointOfWall();
  // Scan a few pixels from the centre until the click hits a voxel.
  let shown = null;
  for (let dy = 0; dy < box.height / 2 && !shown; dy += 20) {
    await page.mouse.click(box.x + box.width / 2, box.y + box.height / 2 + dy);
    shown = await viewerState('s.lastQuery');
  }
  assert.ok(shown, 'a click hit a voxel');
  await page.waitForFunction(() => document.querySelector('#query-result').textContent.includes('probability'));
  const rest = await api(server.base, 'POST', `/v1/maps/${map.id}/query/points`, { points: [shown.point] });
  assert.equal(shown.state, rest.body.results[0].state);
  assert.equal(shown.state, 'occupied', 'the clicked box is an occupied voxel');
  assert.equal(shown.probability, rest.body.results[0].probability);
  const panel = await text('query-result');
  assert.ok(panel.includes(`state ${rest.body.results[0].state}`), panel);
  assert.ok(panel.includes(`probability ${rest.body.results[0].probability.toFixed(4)}`), panel);
});

test('a segment shows the occupied, free and unknown counts of the REST API', async () => {
  const result = await page.evaluate(() => window.mapfuseViewer.querySegment([0, 0, 1], [3, 0, 1]));
  const rest = await api(server.base, 'POST', `/v1/maps/${map.id}/query/segments`, { segments: [{ from: [0, 0, 1], to: [3, 0, 1] }] });
  const expected = rest.body.results[0];
  assert.deepEqual([result.occupied, result.free, result.unknown], [expected.occupied, expected.free, expected.unknown]);
  assert.ok(expected.occupied > 0 && expected.free > 0 && expected.unknown > 0, JSON.stringify(expected));
  const panel = await text('query-result');
  assert.ok(panel.includes(`occupied ${expected.occupied}`) && panel.includes(`unknown ${expected.unknown}`), panel);
});

test('a big budget cut aggregates leaves to a coarser depth', async () => {
  const occupied = Number(await text('stat-occupied'));
  await page.fill('#budget', '1000');
  await page.dispatchEvent('#budget', 'change');
  await waitFor('s.lodDepth < 16');
  const drawn = await viewerState('s.drawn');
  assert.ok(drawn <= 1000 && drawn > 0 && drawn < occupied, `drawn ${drawn} of ${occupied}`);
  await page.fill('#budget', '200000');
  await page.dispatchEvent('#budget', 'change');
  await waitFor('s.lodDepth === 16');
});

test('large maps are drawn with the point/box shader, and clicks still pick voxels', async () => {
  await page.selectOption('#render', 'points');
  await waitFor("s.renderMode === 'points'");
  const { background, blue, red, total } = await countColours();
  assert.ok(blue > total / 100, `blue pixels: ${blue} of ${total}`);
  assert.ok(red > total / 500, `red pixels: ${red} of ${total}`);
  assert.ok(background > total / 10, `background pixels: ${background} of ${total}`);
  await page.evaluate(() => { window.mapfuseViewer.state.lastQuery = null; });
  const box = await page.locator('#viewport canvas').boundingBox();
  let shown = null;
  for (let dy = 0; dy < box.height / 2 && !shown; dy += 20) {
    await page.mouse.click(box.x + box.width / 2, box.y + box.height / 2 + dy);
    shown = await viewerState('s.lastQuery');
  }
  assert.ok(shown, 'a click hit a voxel');
  const rest = await api(server.base, 'POST', `/v1/maps/${map.id}/query/points`, { points: [shown.point] });
  assert.equal(shown.state, 'occupied');
  assert.equal(rest.body.results[0].state, 'occupied');
  assert.equal(shown.probability, rest.body.results[0].probability);
  await page.selectOption('#render', 'auto');
  await waitFor("s.renderMode === 'boxes'");
});

/**
 * Opens a mapfuse.v1 stream to map `mapId` in `robotPage` as window.__robot = {ws, next}: next(op)
 * resolves to the next message with that op and throws on an error message.
 */
const openRobotSocket = (robotPage, mapId) => robotPage.evaluate(async ({ base, mapId }) => {
  const ws = new WebSocket(`${base.replace('http', 'ws')}/v1/maps/${mapId}/stream`, 'mapfuse.v1');
  ws.binaryType = 'arraybuffer';
  const messages = [];
  let wake = null;
  ws.onmessage = (e) => { messages.push(JSON.parse(e.data)); if (wake) wake(); };
  await new Promise((resolve, reject) => { ws.onopen = resolve; ws.onerror = reject; });
  const next = async (op) => {
    for (;;) {
      const i = messages.findIndex((m) => m.op === op || m.op === 'error');
      if (i >= 0) {
        const [m] = messages.splice(i, 1);
        if (m.op === 'error') throw new Error(JSON.stringify(m));
        return m;
      }
      await new Promise((resolve) => { wake = resolve; });
    }
  };
  window.__robot = { ws, next };
}, { base: server.base, mapId });

// A robot streaming over the WebSocket protocol (docs/protocol.md), run in a second page: cloud
// frames with client poses along a line (x from -1 by 0.3 m, at `y`), committed every two frames
// (an even number of them: a last odd frame would wait for its commit).
// The connection stays open (window.__robot in that page) until the page closes or sayBye().
async function streamRobot(robotPage, mapId, frames, { robot = 'browser-bot', y = 0.5 } = {}) {
  await openRobotSocket(robotPage, mapId);
  return robotPage.evaluate(async ({ frames, robot, y }) => {
    const { ws, next } = window.__robot;
    ws.send(JSON.stringify({ op: 'hello', protocol: 1, robot, pose_source: 'client',
      sensors: [{ id: 0, type: 'cloud', T_base_sensor: [0, 0, 0, 0, 0, 0, 1] }], commit: { every_frames: 2, every_s: 3600 } }));
    const { session } = await next('welcome');
    const poses = [];
    for (let i = 0; i < frames; ++i) {
      const pose = [-1 + 0.3 * i, y, 1, 0, 0, 0, 1];
      poses.push(pose);
      const points = [];
      for (let z = 0.1; z < 1.5; z += 0.1) points.push([1.2, 0, z - 1]); // sensor frame: a post at x = 0.2 + 0.3 i
      const payload = new DataView(new ArrayBuffer(8 + 12 * points.length));
      payload.setUint32(0, points.length, true);
      points.forEach((p, k) => p.forEach((v, a) => payload.setFloat32(8 + 12 * k + 4 * a, v, true)));
      const frame = new DataView(new ArrayBuffer(32 + 56 + payload.byteLength));
      [0x4d, 0x46, 0x53, 0x31].forEach((b, k) => frame.setUint8(k, b));
      frame.setUint8(4, 5); // cloud
      frame.setUint8(5, 1); // a pose block follows the header
      frame.setUint16(6, 0, true);
      frame.setBigUint64(8, BigInt(i + 1), true);
      frame.setBigInt64(16, BigInt(1000 * (i + 1)), true);
      frame.setUint32(24, 56 + payload.byteLength, true);
      pose.forEach((v, k) => frame.setFloat64(32 + 8 * k, v, true));
      new Uint8Array(frame.buffer, 88).set(new Uint8Array(payload.buffer));
      ws.send(frame.buffer);
    }
    let version = 0;
    for (let i = 0; i < frames; ++i) version = Math.max(version, (await next('ack')).version);
    return { poses, version, session, ws: true };
  }, { frames, robot, y });
}

/** Ends the session streamRobot started in `robotPage` with bye; resolves to the bye's version. */
const sayBye = (robotPage) => robotPage.evaluate(async () => {
  window.__robot.ws.send(JSON.stringify({ op: 'bye' }));
  return (await window.__robot.next('bye')).version;
});

test('a robot streaming in: versions appear live, its trajectory and pose are drawn', async () => {
  const before = requests.length;
  const robotPage = await browser.context.newPage();
  await robotPage.goto(server.base + '/healthz');
  const kFrames = 8;
  const { poses, version } = await streamRobot(robotPage, map.id, kFrames);
  await waitFor(`s.held === ${version} && !s.busy`);
  await waitFor(`[...s.sessions.values()].some((x) => x.robot === 'browser-bot' && x.trajectory.length === ${kFrames})`);
  const session = await viewerState(`[...s.sessions.values()].find((x) => x.robot === 'browser-bot')`);
  assert.deepEqual(session.trajectory, poses.map((p) => p.slice(0, 3)));
  assert.deepEqual(session.pose.T_map_base, poses.at(-1));
  assert.ok((await text('sessions')).includes(`browser-bot: ${kFrames} points`));
  const drawn = await page.evaluate(() => window.mapfuseViewer.scene());
  assert.equal(drawn.trajectoryLines, 1);
  assert.equal(drawn.poseMarkers, 1);
  assert.equal(Number(await text('stat-occupied')), (await voxels(server.base, map.id, 'occupied')).count);
  const fetched = requests.slice(before);
  assert.ok(!fetched.some((r) => r.url.includes('from=0')), 'no full version while the robot streams');
  assert.ok(fetched.filter((r) => r.url.includes('/diff')).length >= 1);
  await robotPage.close();
});

/** A post of a few points at (x, y), seen from above the floor: a small live update. */
const post = (x, y) => [0.15, 0.25, 0.35, 0.45].map((z) => [x, y, z]);

/** Asserts that a layer updated in place draws what a rebuild from the held leaves draws. */
async function assertSameAsRebuilt(name) {
  const updated = await page.evaluate((n) => window.mapfuseViewer.cells(n), name);
  await page.evaluate(() => window.mapfuseViewer.rebuild());
  const rebuilt = await page.evaluate((n) => window.mapfuseViewer.cells(n), name);
  assert.equal(updated.holesDrawn, 0, `${name}: freed slots are hidden`);
  assert.equal(updated.cells.length, rebuilt.cells.length, `${name}: cells drawn`);
  assert.deepEqual(updated.cells, rebuilt.cells, `${name}: cells, leaf counts and boxes`);
}

test('a small live update redraws only the cells it changed', async () => {
  const before = await page.evaluate(() => ({ ...window.mapfuseViewer.stats }));
  const next = (await insertScan(server.base, map.id, post(1, 1), [0, 0, 1])).version;
  await waitFor(`s.held === ${next} && !s.busy`);
  const stats = await page.evaluate(() => window.mapfuseViewer.stats);
  assert.equal(stats.partial, before.partial + 1, 'updated in place');
  assert.equal(stats.full, before.full, 'not rebuilt');
  const { kind, cells, boxes } = stats.lastRebuild;
  const drawn = await viewerState('s.drawn');
  assert.equal(kind, 'partial');
  assert.ok(cells > 0 && cells <= drawn / 20, `cells touched: ${cells} of ${drawn} drawn`);
  assert.ok(boxes > 0 && boxes <= drawn / 20, `boxes written: ${boxes} of ${drawn} drawn`);
  const occupied = await voxels(server.base, map.id, 'occupied');
  assert.equal(Number(await text('stat-occupied')), occupied.count);
  assert.equal(drawn, occupied.count, 'full depth: one box per occupied leaf');
  assert.equal(await viewerState('s.store.mismatches'), 0);
  await assertSameAsRebuilt('occupied');
  // A level-of-detail change rebuilds everything.
  await page.fill('#budget', '1000');
  await page.dispatchEvent('#budget', 'change');
  await waitFor('s.lodDepth < 16');
  const later = (await insertScan(server.base, map.id, post(1.5, 1), [0, 0, 1])).version;
  await waitFor(`s.held === ${later} && !s.busy`);
  const coarse = await page.evaluate(() => window.mapfuseViewer.stats.lastRebuild);
  assert.equal(coarse.kind, 'partial', 'the same depth still fits: in place at a coarse depth too');
  assert.ok(coarse.boxes < (await viewerState('s.drawn')), JSON.stringify(coarse));
  await assertSameAsRebuilt('occupied');
  await page.fill('#budget', '200000');
  await page.dispatchEvent('#budget', 'change');
  await waitFor('s.lodDepth === 16');
  assert.equal(await page.evaluate(() => window.mapfuseViewer.stats.lastRebuild.kind), 'full');
});

test('free voxels and the unknown boundary can be shown', async () => {
  await page.check('#show-free');
  await page.check('#show-frontier');
  await waitFor('s.showFree && s.showFrontier');
  const counts = await page.evaluate(() => window.mapfuseViewer.scene());
  assert.ok(counts.free > 0 && counts.frontier > 0 && counts.frontier < counts.free, JSON.stringify(counts));
  // Live: free space is updated in place too, the boundary recomputed; both as a rebuild draws them.
  const next = (await insertScan(server.base, map.id, post(-1, 1), [0, 0, 1])).version;
  await waitFor(`s.held === ${next} && !s.busy`);
  assert.equal(await page.evaluate(() => window.mapfuseViewer.stats.lastRebuild.kind), 'partial');
  const free = await voxels(server.base, map.id, 'free');
  assert.equal(Number(await text('stat-free')), free.count);
  await assertSameAsRebuilt('free');
  await assertSameAsRebuilt('frontier');
});

test('the 2D grid view shows the server\'s projection at the version held', async () => {
  await page.fill('#grid-z-min', '0.1');
  await page.click('#view-grid');
  await page.waitForFunction(() => { const img = document.querySelector('#grid-image'); return img.complete && img.naturalWidth > 0; });
  const src = await page.getAttribute('#grid-image', 'src');
  const held = await viewerState('s.held');
  assert.equal(src, `/v1/maps/${map.id}/grid?format=png&version=${held}&z_min=0.1`);
  const png = (await api(server.base, 'GET', src)).body;
  const size = await page.$eval('#grid-image', (img) => [img.naturalWidth, img.naturalHeight]);
  assert.deepEqual(size, [png.readUInt32BE(16), png.readUInt32BE(20)]);
  assert.ok(await page.isHidden('#viewport'));
  await page.click('#view-3d');
  assert.ok(await page.isVisible('#viewport'));
});

test('the 2D view shows a live RBPF session\'s own grid', async () => {
  // A laser robot in a 6 x 4 m box with odometry, pose_source rbpf (docs/rbpf.md), from another page.
  const robotPage = await browser.context.newPage();
  await robotPage.goto(server.base + '/healthz');
  await openRobotSocket(robotPage, map.id);
  const session = await robotPage.evaluate(async () => {
    const { ws, next } = window.__robot;
    ws.send(JSON.stringify({ op: 'hello', protocol: 1, robot: 'rbpf-bot', pose_source: { kind: 'rbpf', particles: 5, seed: 1 },
      initial_pose: [-1, 0, 0, 0, 0, 0, 1], sensors: [{ id: 1, type: 'laser', T_base_sensor: [0, 0, 0.3, 0, 0, 0, 1] }],
      commit: { every_frames: 4 } }));
    const { session } = await next('welcome');
    const frame = (type, seq, stamp, sensor, payload) => {
      const f = new DataView(new ArrayBuffer(32 + payload.byteLength));
      [0x4d, 0x46, 0x53, 0x31].forEach((b, k) => f.setUint8(k, b));
      f.setUint8(4, type);
      f.setUint16(6, sensor, true);
      f.setBigUint64(8, BigInt(seq), true);
      f.setBigInt64(16, BigInt(stamp), true);
      f.setUint32(24, payload.byteLength, true);
      new Uint8Array(f.buffer, 32).set(new Uint8Array(payload.buffer));
      return f.buffer;
    };
    let seq = 0;
    const kScans = 12;
    for (let i = 0; i < kScans; ++i) {
      const x = -1 + 0.1 * i;
      const stamp = i * 1e8;
      const odom = new DataView(new ArrayBuffer(32));
      odom.setFloat64(8, x - -1, true); // odometry starts at 0: the initial pose is its origin in the map
      ws.send(frame(4, ++seq, stamp, 0, odom));
      const beams = 181;
      const laser = new DataView(new ArrayBuffer(20 + 4 * beams));
      laser.setFloat32(0, -Math.PI / 2, true);
      laser.setFloat32(4, Math.PI / 180, true);
      laser.setFloat32(8, 0.05, true);
      laser.setFloat32(12, 20, true);
      laser.setUint32(16, beams, true);
      for (let b = 0; b < beams; ++b) {
        const a = -Math.PI / 2 + b * Math.PI / 180;
        const c = Math.cos(a), s = Math.sin(a);
        let t = 1e9;
        if (c > 1e-9) t = Math.min(t, (3 - x) / c);
        if (c < -1e-9) t = Math.min(t, (-3 - x) / c);
        if (s > 1e-9) t = Math.min(t, 2 / s);
        if (s < -1e-9) t = Math.min(t, -2 / s);
        laser.setFloat32(20 + 4 * b, t, true);
      }
      ws.send(frame(3, ++seq, stamp, 1, laser));
    }
    for (let i = 0; i < 2 * kScans; ++i) await next('ack');
    return session;
  });
  await waitFor(`[...s.sessions.values()].some((x) => x.robot === 'rbpf-bot')`);
  await page.waitForSelector(`#grid-source option[value="${session}"]`, { state: 'attached' });
  await page.click('#view-grid');
  await page.selectOption('#grid-source', session);
  await page.waitForFunction((sid) => {
    const img = document.querySelector('#grid-image');
    return img.src.includes(`/sessions/${sid}/grid`) && img.complete && img.naturalWidth > 1;
  }, session);
  const grid = (await api(server.base, 'GET', `/v1/maps/${map.id}/sessions/${session}/grid?format=json`)).body;
  assert.ok(grid.data.filter((c) => c >= 65).length > 100, 'the box walls are in the session grid');
  const size = await page.$eval('#grid-image', (img) => [img.naturalWidth, img.naturalHeight]);
  assert.deepEqual(size, [grid.width, grid.height]);
  await page.selectOption('#grid-source', '');
  await page.waitForFunction(() => document.querySelector('#grid-image').src.includes('/grid?format=png&version='));
  await page.click('#view-3d');
  await robotPage.evaluate(() => window.__robot.ws.close());
  await robotPage.close();
});

test('deleting the open map tells the page through the event stream', async () => {
  assert.equal((await api(server.base, 'DELETE', `/v1/maps/${map.id}`)).status, 204);
  await waitFor('s.deleted');
  assert.equal(await text('status'), 'map deleted');
});

// A room seen from above: the ceiling hides the floor until the height cut takes it away.
test('the height cut hides the ceiling, shows the floor and clicks pick the floor', async () => {
  const room = await createMap(server.base, 'room with a ceiling', 0.1);
  await insertScan(server.base, room.id, floor(0, 0, 4, 4, 0.05, 0), [0, 0, 1]);
  const { version } = await insertScan(server.base, room.id, floor(0, 0, 4, 4, 0.05, 2), [0, 0, 1]);
  await page.goto(`${server.base}/?map=${room.id}`);
  await waitFor(`s.held === ${version} && s.renders > 0 && !s.busy`);
  assert.equal(Number(await text('stat-occupied')), (await voxels(server.base, room.id, 'occupied')).count);
  await page.evaluate(() => window.mapfuseViewer.look([0, -0.5, 8], [0, 0, 1]));
  const clickMiddle = async () => {
    await page.evaluate(() => { window.mapfuseViewer.state.lastQuery = null; });
    const box = await page.locator('#viewport canvas').boundingBox(); // where it is now: focusing an input may scroll
    await page.mouse.click(box.x + box.width / 2, box.y + box.height / 2);
    await waitFor('s.lastQuery');
    const shown = await viewerState('s.lastQuery');
    const rest = await api(server.base, 'POST', `/v1/maps/${room.id}/query/points`, { points: [shown.point] });
    assert.equal(shown.state, rest.body.results[0].state);
    assert.equal(shown.probability, rest.body.results[0].probability);
    assert.equal(shown.state, 'occupied');
    return shown.point;
  };
  for (const mode of ['boxes', 'points']) {
    await page.selectOption('#render', mode);
    await waitFor(`s.renderMode === '${mode}'`);
    await page.fill('#cut-z-value', '');
    await page.dispatchEvent('#cut-z-value', 'change');
    await waitFor('s.cutZ === Infinity');
    const whole = await countColours();
    assert.ok(whole.red > whole.total / 10 && whole.blue < whole.total / 1000, `${mode}, no cut: ${JSON.stringify(whole)}`);
    assert.ok((await clickMiddle())[2] > 1.9, `${mode}, no cut: the click picks the ceiling`);

    await page.fill('#cut-z-value', '1');
    await page.dispatchEvent('#cut-z-value', 'change');
    await waitFor('s.cutZ === 1');
    const cut = await countColours();
    assert.ok(cut.blue > cut.total / 10 && cut.red < cut.total / 1000, `${mode}, cut at 1 m: ${JSON.stringify(cut)}`);
    const point = await clickMiddle();
    assert.ok(point[2] >= 0 && point[2] < 0.1, `${mode}, cut at 1 m: the click picks the floor voxel, got ${point}`);
  }
  // The slider sets the same cut; at its top it is off. The free and boundary layers get it too.
  const top = Number(await page.getAttribute('#cut-z', 'max'));
  assert.ok(top > 2.1, `slider top ${top}`);
  await page.check('#show-free');
  await page.check('#show-frontier');
  await page.$eval('#cut-z', (el) => { el.value = '0.5'; el.dispatchEvent(new Event('input')); });
  await waitFor('Math.abs(s.cutZ - 0.5) < 1e-9');
  assert.equal(await page.inputValue('#cut-z-value'), '0.5');
  const layers = await page.evaluate(() => window.mapfuseViewer.scene());
  assert.ok(layers.free > 0 && layers.frontier > 0, JSON.stringify(layers));
  assert.deepEqual(Object.keys(layers.cut).sort(), ['free', 'frontier', 'occupied']);
  for (const v of Object.values(layers.cut)) assert.ok(Math.abs(v - 0.5) < 1e-9, JSON.stringify(layers.cut));
  await page.$eval('#cut-z', (el) => { el.value = el.max; el.dispatchEvent(new Event('input')); });
  await waitFor('s.cutZ === Infinity');
  assert.equal(await page.inputValue('#cut-z-value'), '');
});

/** The trajectory lines the page draws, read back from their buffers. */
const drawnTrajectories = () => page.evaluate(() => window.mapfuseViewer.trajectories());

/** Drawn points (float32) equal to the poses' translations. */
function assertPoints(got, poses, what) {
  assert.equal(got.length, poses.length, `${what}: points drawn`);
  got.forEach((p, i) => p.forEach((v, k) => assert.ok(Math.abs(v - poses[i][k]) < 1e-5, `${what}: point ${i} is ${p}, want ${poses[i].slice(0, 3)}`)));
}

// Ended sessions (live false in GET .../sessions) are drawn too, dashed and dimmer, "(ended)" in the
// legend, from their stored trajectory (GET .../sessions/{sid}/trajectory, fetched once); a
// re-fusion (a version of kind refusion) makes the page fetch the moved sessions' trajectories again.
test('ended sessions\' trajectories are drawn, and move when a correction re-fuses their poses', async () => {
  const m = await createMap(server.base, 'ended sessions', 0.1);
  const trajectoryUrl = (sid) => `/v1/maps/${m.id}/sessions/${sid}/trajectory`;
  // One robot streams and says bye; the server reaps the session within a second: ended.
  const robotA = await browser.context.newPage();
  await robotA.goto(server.base + '/healthz');
  const a = await streamRobot(robotA, m.id, 4, { robot: 'ended-bot', y: 0.5 });
  await sayBye(robotA);
  for (let i = 0; ; ++i) {
    const { sessions } = (await api(server.base, 'GET', `/v1/maps/${m.id}/sessions`)).body;
    if (sessions.some((x) => x.id === a.session && x.live === false && x.ended_ms !== null)) break;
    assert.ok(i < 200, 'the session ends after its bye');
    await sleep(50);
  }
  // A second robot streams and stays connected.
  const robotB = await browser.context.newPage();
  await robotB.goto(server.base + '/healthz');
  const b = await streamRobot(robotB, m.id, 6, { robot: 'live-bot', y: -0.5 });

  // One session per page of GET .../sessions: the page has to follow next_after to find the second.
  const before = requests.length;
  await page.goto(`${server.base}/?map=${m.id}&sessions_page=1`);
  await waitFor(`s.held === ${b.version} && !s.busy`);
  await waitFor(`window.mapfuseViewer.trajectories().length === 2 && window.mapfuseViewer.trajectories().some((t) => t.ended && t.points.length === 4)`);
  let lines = await drawnTrajectories();
  const ended = lines.find((l) => l.session === a.session);
  assert.ok(ended.ended && ended.dashed && ended.opacity < 1 && ended.visible, JSON.stringify({ ...ended, points: undefined }));
  assertPoints(ended.points, a.poses, 'ended session');
  const live = lines.find((l) => l.session === b.session);
  assert.ok(!live.ended && !live.dashed && live.opacity === 1, JSON.stringify({ ...live, points: undefined }));
  assertPoints(live.points, b.poses, 'live session');
  assert.deepEqual(await page.evaluate(() => { const d = window.mapfuseViewer.scene(); return [d.trajectoryLines, d.endedTrajectoryLines, d.poseMarkers]; }),
    [2, 1, 1], 'two lines, one ended; a pose marker for the live session only');
  const legend = (sid) => page.locator(`#sessions li[data-session="${sid}"]`);
  assert.equal((await legend(a.session).textContent()).trim(), 'ended-bot (ended): 4 points');
  assert.equal(await legend(a.session).evaluate((el) => el.classList.contains('ended')), true);
  assert.match((await legend(b.session).textContent()).trim(), /^live-bot: 6 points at \(/);
  assert.equal(await legend(b.session).evaluate((el) => el.classList.contains('ended')), false);
  const urls = () => requests.slice(before).map((r) => r.url);
  assert.ok(urls().includes(`/v1/maps/${m.id}/sessions?limit=1`), urls().join('\n'));
  assert.ok(urls().includes(`/v1/maps/${m.id}/sessions?limit=1&after=${a.session}`), 'followed next_after');
  const fetches = (sid) => urls().filter((u) => u === trajectoryUrl(sid)).length;
  assert.equal(fetches(a.session), 1, 'the ended trajectory is fetched once');
  assert.equal(fetches(b.session), 0, 'a live session\'s trail comes with the session list');

  // The live robot says bye: the page draws its stored trajectory as ended.
  await sayBye(robotB);
  await waitFor(`window.mapfuseViewer.trajectories().filter((t) => t.ended).length === 2`);
  for (let i = 0; fetches(b.session) === 0; ++i) {
    assert.ok(i < 200, 'the stored trajectory of the session that ended is fetched');
    await sleep(50);
  }
  lines = await drawnTrajectories();
  assertPoints(lines.find((l) => l.session === b.session).points, b.poses, 'session ended while shown');
  assert.equal((await legend(b.session).textContent()).trim(), 'live-bot (ended): 6 points');
  assert.equal(await page.evaluate(() => window.mapfuseViewer.scene().poseMarkers), 0);
  assert.equal(fetches(b.session), 1);

  // A loop closure moves node 1 of the first session: the re-fused version arrives, and with it the
  // page fetches that session's trajectory again (only that one: the version's source names it).
  const corrected = [-1, 1.5, 1, 0, 0, 0, 1];
  const put = await api(server.base, 'PUT', trajectoryUrl(a.session), { nodes: [{ node: 1, T_map_base: corrected }] });
  assert.equal(put.status, 200, JSON.stringify(put.body));
  assert.equal(put.body.nodes_moved, 1);
  await waitFor(`s.held === ${put.body.version} && !s.busy`);
  await waitFor(`window.mapfuseViewer.trajectories().some((t) => t.session === '${a.session}' && Math.abs(t.points[0][1] - 1.5) < 1e-5)`);
  lines = await drawnTrajectories();
  const moved = lines.find((l) => l.session === a.session);
  assertPoints(moved.points, [corrected, ...a.poses.slice(1)], 'corrected ended session');
  assert.ok(moved.dashed && moved.ended);
  const stored = (await api(server.base, 'GET', trajectoryUrl(a.session))).body.trajectory.map((n) => n.T_map_base);
  assertPoints(moved.points, stored, 'as the API stores it');
  assertPoints(lines.find((l) => l.session === b.session).points, b.poses, 'the other session did not move');
  assert.equal(fetches(a.session), 2, 'fetched again after the re-fusion');
  assert.equal(fetches(b.session), 1, 'a session the re-fusion did not move is not fetched again');
  assert.equal(Number(await text('stat-occupied')), (await voxels(server.base, m.id, 'occupied')).count);
  await robotA.close();
  await robotB.close();
});

test('a long stored trajectory is drawn as at most 2000 points, the first and last kept', async () => {
  const thinned = await page.evaluate(() => {
    const v = window.mapfuseViewer;
    const points = Array.from({ length: 5001 }, (_, i) => [i, 0, 0]);
    const t = v.thinTrajectory(points, v.state.maxTrajectoryPoints);
    return { max: v.state.maxTrajectoryPoints, n: t.length, first: t[0][0], last: t.at(-1)[0],
      increasing: t.every((p, i) => i === 0 || p[0] > t[i - 1][0]), short: v.thinTrajectory(points.slice(0, 10), 2000).length };
  });
  assert.deepEqual(thinned, { max: 2000, n: 2000, first: 0, last: 5000, increasing: true, short: 10 });
});
