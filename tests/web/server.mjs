// Test helpers: a real mapfused on a free port (temporary database, web root = the viewer), REST
// calls, and synthetic scans. MAPFUSED names the binary (ctest passes it); MAPFUSE_WEB_ROOT the
// viewer folder (default: web/ of this repo).
import { spawn } from 'node:child_process';
import { mkdtempSync, readFileSync, rmSync, existsSync } from 'node:fs';
import { tmpdir } from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { setTimeout as sleep } from 'node:timers/promises';

const here = path.dirname(fileURLToPath(import.meta.url));
export const webRoot = process.env.MAPFUSE_WEB_ROOT || path.resolve(here, '../../web');

/** Starts mapfused; resolves once /healthz answers. Call stop() at the end. */
export async function startServer(extraArgs = []) {
  const binary = process.env.MAPFUSED;
  if (!binary || !existsSync(binary)) throw new Error(`MAPFUSED must name the mapfused binary (got '${binary}')`);
  if (!existsSync(path.join(webRoot, 'node_modules', 'three'))) {
    throw new Error(`${webRoot}/node_modules is missing: run 'npm ci' in web/ (tools/dev.sh test does)`);
  }
  const dir = mkdtempSync(path.join(tmpdir(), 'mapfuse-web-'));
  const portFile = path.join(dir, 'port');
  const child = spawn(binary, ['--host', '127.0.0.1', '--port', '0', '--port-file', portFile,
    '--db', path.join(dir, 'mapfuse.db'), '--web-root', webRoot, ...extraArgs], { stdio: ['ignore', 'ignore', 'pipe'] });
  let stderr = '';
  child.stderr.on('data', (d) => { stderr = (stderr + d).slice(-20000); });
  let exited = false;
  child.on('exit', () => { exited = true; });
  for (let i = 0; ; ++i) {
    if (exited) throw new Error(`mapfused exited at start:\n${stderr}`);
    if (existsSync(portFile)) {
      const port = Number(readFileSync(portFile, 'utf8').trim());
      try {
        const r = await fetch(`http://127.0.0.1:${port}/healthz`);
        if (r.ok) {
          const base = `http://127.0.0.1:${port}`;
          return {
            base, port, dir, stderr: () => stderr,
            async stop() {
              if (!exited) {
                child.kill('SIGTERM');
                await new Promise((resolve) => (exited ? resolve() : child.on('exit', resolve)));
              }
              rmSync(dir, { recursive: true, force: true });
            },
          };
        }
      } catch { /* not up yet */ }
    }
    if (i > 400) throw new Error(`mapfused did not come up:\n${stderr}`);
    await sleep(50);
  }
}

export async function api(base, method, target, body, contentType = 'application/json') {
  const init = { method, headers: {} };
  if (body !== undefined) {
    init.body = contentType === 'application/json' ? JSON.stringify(body) : body;
    init.headers['Content-Type'] = contentType;
  }
  const r = await fetch(base + target, init);
  const text = Buffer.from(await r.arrayBuffer());
  const type = r.headers.get('content-type') || '';
  return { status: r.status, headers: r.headers, body: type.startsWith('application/json') ? JSON.parse(text.toString()) : text };
}

export async function createMap(base, name, resolution) {
  const r = await api(base, 'POST', '/v1/maps', { name, resolution_m: resolution });
  if (r.status !== 201) throw new Error(`create map: ${r.status} ${JSON.stringify(r.body)}`);
  return r.body;
}

/** Inserts points (array of [x,y,z]) seen from `origin` over the binary form; returns the answer. */
export async function insertScan(base, mapId, points, origin) {
  const buf = Buffer.alloc(points.length * 12);
  points.forEach((p, i) => { buf.writeFloatLE(p[0], 12 * i); buf.writeFloatLE(p[1], 12 * i + 4); buf.writeFloatLE(p[2], 12 * i + 8); });
  const r = await api(base, 'POST', `/v1/maps/${mapId}/scans?origin=${origin.join(',')}`, buf, 'application/octet-stream');
  if (r.status !== 200) throw new Error(`scan: ${r.status} ${JSON.stringify(r.body)}`);
  return r.body;
}

/** A floor (z = 0) of w x d metres on a grid of `step`, centred at (cx, cy). */
export function floor(cx, cy, w, d, step, z = 0) {
  const out = [];
  for (let x = -w / 2; x <= w / 2; x += step) for (let y = -d / 2; y <= d / 2; y += step) out.push([cx + x, cy + y, z]);
  return out;
}

/** A wall in the plane x = x0 from y0 to y1, z from 0 to h. */
export function wall(x0, y0, y1, h, step) {
  const out = [];
  for (let y = y0; y <= y1; y += step) for (let z = 0; z <= h; z += step) out.push([x0, y, z]);
  return out;
}

/** All voxels of a map (at `version`, latest if undefined) from GET voxels. */
export async function voxels(base, mapId, state = 'occupied', version) {
  const v = version === undefined ? '' : `&version=${version}`;
  const r = await api(base, 'GET', `/v1/maps/${mapId}/voxels?state=${state}${v}`);
  if (r.status !== 200 || r.body.truncated) throw new Error(`voxels: ${r.status}`);
  return r.body;
}
