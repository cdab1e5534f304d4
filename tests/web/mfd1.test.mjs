// The viewer's MFD1 decoder and leaf store against change sets made by a real mapfused: every
// version rebuilt from diffs must hold exactly the leaves GET voxels reports, forwards and backwards.
import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { decompress } from '../../web/node_modules/fzstd/esm/index.mjs';
import { LeafStore, LeafTable, decodeMfd1, centreOf, depthOf, sizeAt, probability, Mfd1Error, addressOf, keysOf } from '../../web/src/mfd1.js';
import { startServer, createMap, insertScan, api, floor, wall, voxels } from './server.mjs';

const kResolution = 0.1;
let server;
let mapId;
const versions = [];

before(async () => {
  server = await startServer();
  mapId = (await createMap(server.base, 'decoder', kResolution)).id;
  // v1: a floor; v2: a wall; v3: the same floor seen from a point below it clears part of the wall's
  // free space and changes log-odds (entries with before and after); v4: rays through the wall.
  versions.push((await insertScan(server.base, mapId, floor(0, 0, 4, 4, 0.05), [0, 0, 1.5])).version);
  versions.push((await insertScan(server.base, mapId, wall(2, -2, 2, 2, 0.05), [0, 0, 1])).version);
  versions.push((await insertScan(server.base, mapId, floor(0, 0, 4, 4, 0.05), [0.5, 0.5, 1])).version);
  versions.push((await insertScan(server.base, mapId, wall(3, -1, 1, 1.5, 0.05), [0, 0, 0.8])).version);
});

after(async () => { await server?.stop(); });

async function fetchDiff(from, to) {
  const r = await api(server.base, 'GET', `/v1/maps/${mapId}/diff?from=${from}&to=${to}`);
  assert.equal(r.status, 200);
  assert.equal(r.headers.get('content-type'), 'application/zstd');
  const diff = decodeMfd1(decompress(new Uint8Array(r.body)));
  assert.equal(diff.count, Number(r.headers.get('x-mapfuse-changes')));
  return diff;
}

const key = (c) => c.map((v) => Math.round(v / (kResolution / 2))).join(',');

/** Asserts the store holds exactly the leaves GET voxels?state=all gives at `version`. */
async function assertMatchesServer(store, version) {
  const all = await voxels(server.base, mapId, 'all', version);
  const occupied = await voxels(server.base, mapId, 'occupied', version);
  assert.equal(store.size, all.count, `leaves at v${version}`);
  assert.equal(store.occupied, occupied.count, `occupied leaves at v${version}`);
  const byCentre = new Map(all.voxels.map((v) => [key(v.center) + '/' + v.size_m.toFixed(4), v]));
  const c = [0, 0, 0];
  for (const [address, l] of store.leaves) {
    centreOf(address, kResolution, c);
    const v = byCentre.get(key(c) + '/' + sizeAt(depthOf(address), kResolution).toFixed(4));
    assert.ok(v, `leaf at ${c} (depth ${depthOf(address)}) is not in GET voxels at v${version}`);
    assert.ok(Math.abs(v.probability - probability(l)) < 1e-6, `probability at ${c}`);
    assert.equal(v.state, store.isOccupied(l) ? 'occupied' : 'free');
  }
}

test('versions are distinct and non-empty', () => {
  assert.deepEqual(versions, [1, 2, 3, 4]);
});

test('full versions from diff?from=0 match GET voxels', async () => {
  for (const v of versions) {
    const store = new LeafStore();
    store.apply(await fetchDiff(0, v));
    assert.equal(store.mismatches, 0);
    assert.ok(store.occupied > 0);
    await assertMatchesServer(store, v);
  }
});

test('chained diffs give the same leaves as the full version, and the map stats agree', async () => {
  const chained = new LeafStore();
  let held = 0;
  let sawChange = false;
  for (const v of versions) {
    const diff = await fetchDiff(held, v);
    for (let i = 0; i < diff.count; ++i) sawChange ||= diff.flags[i] === 3;
    chained.apply(diff);
    held = v;
  }
  assert.ok(sawChange, 'some entries change a leaf value (before and after both leaves)');
  assert.equal(chained.mismatches, 0, 'every before matched the held leaf');
  const full = new LeafStore();
  full.apply(await fetchDiff(0, held));
  assert.deepEqual([...chained.leaves].sort((a, b) => a[0] - b[0]), [...full.leaves].sort((a, b) => a[0] - b[0]));
  const map = (await api(server.base, 'GET', `/v1/maps/${mapId}`)).body;
  assert.equal(map.version, held);
  assert.equal(chained.size, map.stats.leaves);
});

test('a diff backwards (from > to) restores the older version', async () => {
  const store = new LeafStore();
  store.apply(await fetchDiff(0, 4));
  store.apply(await fetchDiff(4, 1));
  assert.equal(store.mismatches, 0);
  await assertMatchesServer(store, 1);
  store.apply(await fetchDiff(1, 3));
  await assertMatchesServer(store, 3);
});

test('applying a diff reports each entry\'s leaf before and after it', async () => {
  const store = new LeafStore();
  store.apply(await fetchDiff(0, 1));
  const diff = await fetchDiff(1, 4);
  const held = new Map([...store.leaves]);
  const seen = [];
  store.apply(diff, (a, before, after) => seen.push([a, before, after]));
  assert.equal(seen.length, diff.count);
  seen.forEach(([a, before, after], i) => {
    assert.equal(a, diff.addresses[i]);
    assert.equal(before, held.get(a));
    assert.equal(after, store.leaves.get(a));
  });
  assert.equal(store.mismatches, 0);
});

test('point queries at leaf centres agree with the decoded states', async () => {
  const store = new LeafStore();
  store.apply(await fetchDiff(0, 4));
  const picked = [...store.leaves].filter((_, i) => i % 97 === 0).slice(0, 200);
  const c = [0, 0, 0];
  const points = picked.map(([a]) => [...centreOf(a, kResolution, c)]);
  const r = await api(server.base, 'POST', `/v1/maps/${mapId}/query/points`, { points });
  assert.equal(r.status, 200);
  picked.forEach(([, l], i) => {
    assert.equal(r.body.results[i].state, store.isOccupied(l) ? 'occupied' : 'free');
    assert.ok(Math.abs(r.body.results[i].probability - probability(l)) < 1e-6);
  });
});

test('addresses round-trip through keys', () => {
  for (const [kx, ky, kz, d] of [[0, 0, 0, 16], [65535, 65535, 65535, 16], [32768, 12345, 54321, 16], [32768, 32768, 32768, 9]]) {
    const a = addressOf(kx, ky, kz, d);
    assert.equal(depthOf(a), d);
    const k = keysOf(a);
    const mask = 65536 - 2 ** (16 - d);
    assert.deepEqual(k, [kx & mask, ky & mask, kz & mask]);
  }
});

test('the leaf table behaves like a Map under random inserts and deletes', () => {
  let seed = 7;
  const rnd = () => (seed = (seed * 1103515245 + 12345) % 2147483648) / 2147483648;
  const table = new LeafTable(4); // grows many times
  const map = new Map();
  for (let i = 0; i < 100000; ++i) {
    // Few distinct addresses, many collisions: long probe runs for the backward-shift deletion.
    const address = addressOf(Math.floor(rnd() * 64), Math.floor(rnd() * 64), 40000, 16);
    const r = rnd();
    if (r < 0.4) {
      const v = Math.fround(rnd() * 4 - 2);
      table.set(address, v);
      map.set(address, v);
    } else if (r < 0.6) {
      const sum = Math.fround((map.get(address) ?? 0) + 1);
      assert.equal(table.add(address, 1), sum);
      map.set(address, sum);
    } else {
      assert.equal(table.delete(address), map.delete(address));
    }
    assert.equal(table.size, map.size);
  }
  for (const [a, v] of map) assert.equal(table.get(a), v);
  assert.deepEqual([...table].sort((x, y) => x[0] - y[0]), [...map].sort((x, y) => x[0] - y[0]));
});

// ---- malformed input: the decoder rejects what core::Decode rejects

function encode(entries, { magic = 'MFD1', count = entries.length, extra = [] } = {}) {
  const bytes = [...Buffer.from(magic)];
  const c = Buffer.alloc(8);
  c.writeBigUInt64LE(BigInt(count));
  bytes.push(...c);
  let prev = 0;
  entries.forEach(([address], i) => {
    let v = i === 0 ? address : address - prev;
    prev = address;
    do {
      let b = v % 128;
      v = Math.floor(v / 128);
      if (v > 0) b |= 128;
      bytes.push(b);
    } while (v > 0);
  });
  for (const [, flags] of entries) bytes.push(flags);
  const f = Buffer.alloc(4);
  for (const [, flags, b] of entries) if (flags & 1) { f.writeFloatLE(b); bytes.push(...f); }
  for (const [, flags, , a] of entries) if (flags & 2) { f.writeFloatLE(a); bytes.push(...f); }
  bytes.push(...extra);
  return new Uint8Array(bytes);
}

const leaf = addressOf(32768, 32768, 32768, 16);
const leaf2 = addressOf(32769, 32768, 32768, 16);

test('a well-formed hand-made change set decodes', () => {
  const d = decodeMfd1(encode([[leaf, 2, 0, 0.85], [leaf2, 3, -0.4, 0.4]]));
  assert.equal(d.count, 2);
  assert.equal(d.addresses[1], leaf2);
  assert.ok(Math.abs(d.after[0] - 0.85) < 1e-6);
});

test('malformed change sets are rejected with the rule they break', () => {
  const cases = [
    ['bad_magic', encode([[leaf, 2, 0, 1]], { magic: 'MFD2' })],
    ['truncated', encode([[leaf, 2, 0, 1]]).slice(0, 14)],
    ['bad_count', encode([[leaf, 2, 0, 1]], { count: 1000 })],
    ['trailing_bytes', encode([[leaf, 2, 0, 1]], { extra: [0] })],
    ['bad_flags', encode([[leaf, 7, 0, 1]])],
    ['no_change', encode([[leaf, 0, 0, 0]])],
    ['no_change', encode([[leaf, 3, 0.5, 0.5]])],
    ['bad_value', encode([[leaf, 2, 0, NaN]])],
    ['bad_depth', encode([[leaf - 16 + 17, 2, 0, 1]])],
    ['bad_address', encode([[addressOf(32769, 32768, 32768, 16) - 16 + 15, 2, 0, 1]])],
    ['not_increasing', encode([[leaf, 2, 0, 1], [leaf, 2, 0, 1]])],
  ];
  for (const [code, bytes] of cases) {
    assert.throws(() => decodeMfd1(bytes), (e) => e instanceof Mfd1Error && e.code === code, code);
  }
});
