#!/usr/bin/env node
// Viewer performance (docs/performance.md, "Web viewer"): builds a synthetic terrain map of about a
// million occupied leaves over REST in a fresh mapfused, opens it in the viewer in headless Chromium
// (software GL: SwiftShader) and prints first-load bytes, decode and apply time, the level of detail
// drawn, frame times, and the bytes and time of live updates. Prints figures; asserts nothing.
//
//   MAPFUSED=build/server/mapfused node bench/viewer_bench.mjs [--side-m 50] [--resolution 0.05]
//       [--updates 5] [--budget 200000] [--seconds 5] [--lift-m 0.5] [--screenshot FILE.png]
import { startServer, createMap, insertScan, api } from '../tests/web/server.mjs';
import { launch } from '../tests/web/browser.mjs';

const args = {};
for (let i = 2; i < process.argv.length; i += 2) {
  if (!process.argv[i].startsWith('--') || i + 1 >= process.argv.length) throw new Error(`bad argument ${process.argv[i]}`);
  args[process.argv[i].slice(2)] = process.argv[i + 1];
}
const side = Number(args['side-m'] ?? 50); // terrain edge, metres
const resolution = Number(args.resolution ?? 0.05);
const updates = Number(args.updates ?? 5);
const budget = Number(args.budget ?? 200000);
const seconds = Number(args.seconds ?? 5);
const lift = Number(args['lift-m'] ?? 0.5); // sensor height above the terrain
const patch = 2.5; // metres per scan
const step = resolution; // one end point per voxel column

const height = (x, y) => 0.6 * Math.sin(x / 3.1) * Math.cos(y / 4.3) + 0.25 * Math.sin((x + 2 * y) / 1.7);

function patchScan(px, py, extra = 0) {
  const points = [];
  const n = Math.round(patch / step);
  for (let i = 0; i < n; ++i) {
    for (let j = 0; j < n; ++j) {
      const x = px + (i + 0.5) * step; // voxel centres: no point on a voxel boundary
      const y = py + (j + 0.5) * step;
      points.push([x, y, height(x, y) + extra]);
    }
  }
  return { points, origin: [px + patch / 2, py + patch / 2, height(px + patch / 2, py + patch / 2) + lift + extra] };
}

const t0 = performance.now();
const server = await startServer(['--log-level', 'warn']);
const map = await createMap(server.base, 'terrain', resolution);
let version = 0;
for (let px = -side / 2; px < side / 2 - 1e-9; px += patch) {
  for (let py = -side / 2; py < side / 2 - 1e-9; py += patch) {
    const { points, origin } = patchScan(px, py);
    version = (await insertScan(server.base, map.id, points, origin)).version;
  }
}
const info = (await api(server.base, 'GET', `/v1/maps/${map.id}`)).body;
const insertS = (performance.now() - t0) / 1000;
console.error(`map: ${info.stats.leaves} leaves at version ${version}, built in ${insertS.toFixed(1)} s`);

const browser = await launch();
const page = await browser.context.newPage();
const fetched = [];
page.on('response', async (r) => {
  const url = new URL(r.url());
  if (url.pathname.includes('/diff')) fetched.push({ url: url.pathname + url.search, bytes: (await r.body()).length });
});
const tOpen = performance.now();
await page.goto(`${server.base}/?map=${map.id}&budget=${budget}`);
await page.waitForFunction((v) => { const s = window.mapfuseViewer?.state; return s && s.held === v && !s.busy && s.renders > 0; }, version, { timeout: 600000 });
const openS = (performance.now() - tOpen) / 1000;

async function frameStats() {
  await page.evaluate(() => { window.mapfuseViewer.state.frameTimes.length = 0; });
  await page.waitForTimeout(seconds * 1000);
  const t = await page.evaluate(() => window.mapfuseViewer.state.frameTimes.slice(1));
  t.sort((a, b) => a - b);
  return { frames: t.length, median_ms: t[Math.floor(t.length / 2)], p90_ms: t[Math.floor(t.length * 0.9)] };
}
const first = await page.evaluate(() => {
  const s = window.mapfuseViewer.state;
  return { occupied: s.store.occupied, leaves: s.store.size, drawn: s.drawn, lod: s.lodDepth, diff: s.diffRequests[0], parts: s.rebuildMs };
});
const rebuildMs = await page.evaluate(() => { const t = performance.now(); window.mapfuseViewer.rebuild(); return performance.now() - t; });
const framesFirst = await frameStats();
if (args.screenshot) await page.screenshot({ path: args.screenshot });

// Live updates: a patch of the terrain raised by 0.3 m each time, the page pulls the diff.
const live = [];
for (let i = 0; i < updates; ++i) {
  const { points, origin } = patchScan(-side / 2 + patch * i, -side / 2, 0.3);
  const answer = await insertScan(server.base, map.id, points, origin);
  const tEvent = performance.now();
  await page.waitForFunction((v) => { const s = window.mapfuseViewer.state; return s.held === v && !s.busy; }, answer.version, { timeout: 600000 });
  const seen = (performance.now() - tEvent) / 1000;
  // drawing: how the drawing caught up, {kind: partial (in place) | full, cells and boxes touched, drawn, ms}
  // (a viewer from before in-place updates has only rebuildMs: always a full rebuild).
  const d = await page.evaluate(() => {
    const v = window.mapfuseViewer;
    const parts = v.state.rebuildMs;
    return { ...v.state.diffRequests.at(-1), drawing: v.stats ? v.stats.lastRebuild : { kind: 'full', ms: parts.collect + parts.lod + parts.draw, parts } };
  });
  live.push({ version: answer.version, changed_leaves: answer.changed_leaves, bytes: d.bytes, decode_ms: d.decodeMs, apply_ms: d.applyMs,
    drawing: d.drawing, shown_after_s: seen });
}
const memory = await page.evaluate(() => performance.memory ? performance.memory.usedJSHeapSize : null);
const result = {
  map: { leaves: info.stats.leaves, resolution_m: resolution, side_m: side, version, build_s: insertS },
  first_load: { bytes: first.diff.bytes, entries: first.diff.entries, decode_ms: first.diff.decodeMs, apply_ms: first.diff.applyMs,
    rebuild_ms: rebuildMs, rebuild_parts_ms: first.parts, open_to_drawn_s: openS, page_occupied: first.occupied, page_leaves: first.leaves,
    drawn_boxes: first.drawn, lod_depth: first.lod, js_heap_bytes: memory },
  frames: framesFirst,
  updates: live,
  full_loads: fetched.filter((f) => f.url.includes('from=0')).length,
};
console.log(JSON.stringify(result, null, 2));
await browser.close();
await server.stop();
