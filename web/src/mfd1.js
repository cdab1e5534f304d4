// MFD1 change sets (docs/formats/diff.md): decoding, node addresses, and a flat leaf store that
// applies them. Runs in the browser and in Node (no DOM, no dependencies). Addresses are
// `morton << 5 | depth` (53 bits): they fit a JS number exactly, so they are kept as numbers and
// taken apart with arithmetic, never with 32-bit bitwise operators.

export const MAX_DEPTH = 16;
const TWO_24 = 2 ** 24;
const TWO_48 = 2 ** 48;
const MAX_ADDRESS = (TWO_48 - 1) * 32 + MAX_DEPTH;

/** A malformed change set; `code` names the rule it broke. */
export class Mfd1Error extends Error {
  constructor(code, message) {
    super(`MFD1 ${code}: ${message}`);
    this.code = code;
  }
}

/**
 * Decodes an uncompressed MFD1 buffer. Returns {count, addresses: Float64Array, flags: Uint8Array,
 * before: Float32Array, after: Float32Array} where before/after hold the log-odds of entries whose
 * flag bit says "leaf" (NaN otherwise). Throws Mfd1Error on everything core::Decode rejects.
 */
export function decodeMfd1(input) {
  const bytes = input instanceof Uint8Array ? input : new Uint8Array(input);
  const size = bytes.length;
  if (size < 12) throw new Mfd1Error('truncated', 'shorter than the 12-byte header');
  if (bytes[0] !== 0x4d || bytes[1] !== 0x46 || bytes[2] !== 0x44 || bytes[3] !== 0x31) {
    throw new Mfd1Error('bad_magic', 'magic is not MFD1');
  }
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const countBig = view.getBigUint64(4, true);
  if (countBig > BigInt(Math.floor((size - 12) / 2))) {
    throw new Mfd1Error('bad_count', `count ${countBig} does not fit in ${size} bytes`);
  }
  const count = Number(countBig);
  const addresses = new Float64Array(count);
  let pos = 12;
  let previous = -1;
  for (let i = 0; i < count; ++i) {
    // LEB128: at most 8 bytes for 53 bits.
    let value = 0;
    let scale = 1;
    for (let n = 0; ; ++n) {
      if (pos >= size) throw new Mfd1Error('truncated', `varint ${i} runs past the end`);
      if (n >= 8) throw new Mfd1Error('bad_varint', `varint ${i} is too long`);
      const b = bytes[pos++];
      value += (b & 0x7f) * scale;
      scale *= 128;
      if ((b & 0x80) === 0) break;
    }
    const address = i === 0 ? value : previous + value;
    if (i > 0 && value === 0) throw new Mfd1Error('not_increasing', `address ${i} is not above the previous one`);
    if (address > MAX_ADDRESS) throw new Mfd1Error('bad_address', `address ${i} over 53 bits`);
    const depth = address % 32;
    if (depth > MAX_DEPTH) throw new Mfd1Error('bad_depth', `address ${i} has depth ${depth}`);
    const morton = (address - depth) / 32;
    if (morton % 8 ** (MAX_DEPTH - depth) !== 0) {
      throw new Mfd1Error('bad_address', `address ${i} has bits set below its depth`);
    }
    addresses[i] = address;
    previous = address;
  }
  if (size - pos < count) throw new Mfd1Error('truncated', 'flags run past the end');
  const flags = bytes.slice(pos, pos + count);
  pos += count;
  let beforeCount = 0;
  let afterCount = 0;
  for (let i = 0; i < count; ++i) {
    if (flags[i] > 3) throw new Mfd1Error('bad_flags', `entry ${i} has flags ${flags[i]}`);
    beforeCount += flags[i] & 1;
    afterCount += flags[i] >> 1;
  }
  if (size - pos < 4 * (beforeCount + afterCount)) throw new Mfd1Error('truncated', 'values run past the end');
  if (size - pos > 4 * (beforeCount + afterCount)) throw new Mfd1Error('trailing_bytes', 'bytes after the values');
  const before = new Float32Array(count).fill(NaN);
  const after = new Float32Array(count).fill(NaN);
  let bpos = pos;
  let apos = pos + 4 * beforeCount;
  for (let i = 0; i < count; ++i) {
    if (flags[i] & 1) {
      const v = view.getFloat32(bpos, true);
      bpos += 4;
      if (!Number.isFinite(v)) throw new Mfd1Error('bad_value', `entry ${i} before is not finite`);
      before[i] = v;
    }
    if (flags[i] & 2) {
      const v = view.getFloat32(apos, true);
      apos += 4;
      if (!Number.isFinite(v)) throw new Mfd1Error('bad_value', `entry ${i} after is not finite`);
      after[i] = v;
    }
    if (flags[i] === 0 || (flags[i] === 3 && before[i] === after[i])) {
      throw new Mfd1Error('no_change', `entry ${i} has before equal to after`);
    }
  }
  return { count, addresses, flags, before, after };
}

// De-interleaving table: 12 bits (4 x,y,z triples) -> 4 bits of each axis packed as x | y<<4 | z<<8.
const SPLIT12 = new Uint16Array(4096);
for (let v = 0; v < 4096; ++v) {
  let x = 0;
  let y = 0;
  let z = 0;
  for (let i = 0; i < 4; ++i) {
    x |= ((v >> (3 * i)) & 1) << i;
    y |= ((v >> (3 * i + 1)) & 1) << i;
    z |= ((v >> (3 * i + 2)) & 1) << i;
  }
  SPLIT12[v] = x | (y << 4) | (z << 8);
}

/** The depth of a packed address. */
export function depthOf(address) {
  return address % 32;
}

/** The 16-bit keys [kx, ky, kz] of a packed address (low bits zero below its depth), into `out`. */
export function keysOf(address, out = [0, 0, 0]) {
  const morton = Math.floor(address / 32);
  const lo = morton % TWO_24;
  const hi = (morton - lo) / TWO_24;
  let kx = 0;
  let ky = 0;
  let kz = 0;
  const parts = [lo & 0xfff, lo >>> 12, hi & 0xfff, hi >>> 12];
  for (let p = 0; p < 4; ++p) {
    const s = SPLIT12[parts[p]];
    kx |= (s & 15) << (4 * p);
    ky |= ((s >> 4) & 15) << (4 * p);
    kz |= ((s >> 8) & 15) << (4 * p);
  }
  out[0] = kx;
  out[1] = ky;
  out[2] = kz;
  return out;
}

/** The packed address of the node at `depth` containing the voxel with keys (kx, ky, kz). */
export function addressOf(kx, ky, kz, depth) {
  const shift = MAX_DEPTH - depth;
  kx = (kx >>> shift) << shift;
  ky = (ky >>> shift) << shift;
  kz = (kz >>> shift) << shift;
  let lo = 0;
  let hi = 0;
  for (let i = 0; i < 8; ++i) {
    lo += (((kx >>> i) & 1) | (((ky >>> i) & 1) << 1) | (((kz >>> i) & 1) << 2)) * 8 ** i;
    hi += (((kx >>> (i + 8)) & 1) | (((ky >>> (i + 8)) & 1) << 1) | (((kz >>> (i + 8)) & 1) << 2)) * 8 ** i;
  }
  return (hi * TWO_24 + lo) * 32 + depth;
}

/** The address of the ancestor of `address` at `depth` (<= its own depth). */
export function ancestorOf(address, depth) {
  const morton = Math.floor(address / 32);
  const cell = 8 ** (MAX_DEPTH - depth);
  return (morton - (morton % cell)) * 32 + depth;
}

/** Centre [x, y, z] in metres and edge length of the node at `address` in a map of `resolution`. */
export function centreOf(address, resolution, out = [0, 0, 0]) {
  const depth = address % 32;
  keysOf(address, out);
  const half = 2 ** (MAX_DEPTH - depth) / 2;
  out[0] = (out[0] - 32768 + half) * resolution;
  out[1] = (out[1] - 32768 + half) * resolution;
  out[2] = (out[2] - 32768 + half) * resolution;
  return out;
}

/** Edge length in metres of a node at `depth`. */
export function sizeAt(depth, resolution) {
  return 2 ** (MAX_DEPTH - depth) * resolution;
}

/** log(p / (1 - p)) as the float32 the server compares with. */
export function logOdds(p) {
  return Math.fround(Math.log(p / (1 - p)));
}

/** Occupancy probability of a log-odds value (1 - 1 / (1 + e^l), as OctoMap). */
export function probability(l) {
  return 1 - 1 / (1 + Math.exp(l));
}

/**
 * A hash table from packed address to float32 log-odds in two typed arrays (open addressing,
 * linear probing, deletion by backward shift): a third of the memory of a Map with number keys and
 * several times faster to fill, which matters for the first load of a large map. Iteration order is
 * the slot order (arbitrary).
 */
export class LeafTable {
  constructor(capacity = 1024) {
    this.allocate(Math.max(16, 2 ** Math.ceil(Math.log2(capacity * 2))));
    this.size = 0;
  }

  allocate(slots) {
    this.keys_ = new Float64Array(slots).fill(-1); // -1: empty (addresses are >= 0)
    this.values_ = new Float32Array(slots);
    this.mask = slots - 1;
  }

  slot(address) {
    const lo = address % 4294967296;
    const hi = (address - lo) / 4294967296;
    let h = Math.imul((lo | 0) ^ Math.imul(hi | 0, 0x9e3779b1), 0x85ebca6b);
    h ^= h >>> 15;
    h = Math.imul(h, 0xc2b2ae35);
    return (h ^ (h >>> 13)) & this.mask;
  }

  find(address) {
    const keys = this.keys_;
    for (let i = this.slot(address); ; i = (i + 1) & this.mask) {
      const k = keys[i];
      if (k === address) return i;
      if (k === -1) return -1;
    }
  }

  has(address) {
    return this.find(address) >= 0;
  }

  /** The log-odds at `address`, or undefined. */
  get(address) {
    const i = this.find(address);
    return i < 0 ? undefined : this.values_[i];
  }

  set(address, value) {
    if (2 * (this.size + 1) > this.keys_.length) this.grow();
    const keys = this.keys_;
    let i = this.slot(address);
    for (; keys[i] !== -1; i = (i + 1) & this.mask) {
      if (keys[i] === address) {
        this.values_[i] = value;
        return this;
      }
    }
    keys[i] = address;
    this.values_[i] = value;
    ++this.size;
    return this;
  }

  /** Adds `delta` to the value at `address` (0 when absent, then inserted) and returns the sum. */
  add(address, delta) {
    if (2 * (this.size + 1) > this.keys_.length) this.grow();
    const keys = this.keys_;
    let i = this.slot(address);
    for (; keys[i] !== -1; i = (i + 1) & this.mask) {
      if (keys[i] === address) {
        this.values_[i] += delta;
        return this.values_[i]; // the float32 stored, not the assignment's double
      }
    }
    keys[i] = address;
    this.values_[i] = delta;
    ++this.size;
    return this.values_[i];
  }

  delete(address) {
    let i = this.find(address);
    if (i < 0) return false;
    const keys = this.keys_;
    const values = this.values_;
    // Backward shift: move later entries of the probe run into the hole, so lookups stay exact.
    for (let j = (i + 1) & this.mask; keys[j] !== -1; j = (j + 1) & this.mask) {
      const home = this.slot(keys[j]);
      if (((j - home) & this.mask) >= ((j - i) & this.mask)) {
        keys[i] = keys[j];
        values[i] = values[j];
        i = j;
      }
    }
    keys[i] = -1;
    --this.size;
    return true;
  }

  grow() {
    const keys = this.keys_;
    const values = this.values_;
    this.allocate(keys.length * 2);
    this.size = 0;
    for (let i = 0; i < keys.length; ++i) if (keys[i] !== -1) this.set(keys[i], values[i]);
  }

  /** Calls fn(address, logOdds) for every leaf. */
  forEach(fn) {
    const keys = this.keys_;
    const values = this.values_;
    for (let i = 0; i < keys.length; ++i) if (keys[i] !== -1) fn(keys[i], values[i]);
  }

  /** The addresses, as a Float64Array. */
  keyArray() {
    const out = new Float64Array(this.size);
    let n = 0;
    const keys = this.keys_;
    for (let i = 0; i < keys.length; ++i) if (keys[i] !== -1) out[n++] = keys[i];
    return out;
  }

  *keys() {
    for (let i = 0; i < this.keys_.length; ++i) if (this.keys_[i] !== -1) yield this.keys_[i];
  }

  *[Symbol.iterator]() {
    for (let i = 0; i < this.keys_.length; ++i) if (this.keys_[i] !== -1) yield [this.keys_[i], this.values_[i]];
  }
}

/**
 * The leaves of one version of a map: address -> log-odds. Applying diff(a, b) to the leaves of
 * version a gives those of version b; inner nodes carry nothing in MFD1, so none are kept.
 */
export class LeafStore {
  constructor(occupancyThreshold = 0.5) {
    this.leaves = new LeafTable();
    this.threshold = logOdds(occupancyThreshold);
    this.occupied = 0;
    /** Entries whose `before` did not match what was held (0 unless a diff was applied to the wrong version). */
    this.mismatches = 0;
  }

  get size() {
    return this.leaves.size;
  }

  isOccupied(l) {
    return l >= this.threshold;
  }

  /** The addresses of the occupied and of the free leaves, as Float64Arrays. */
  split() {
    const occupied = new Float64Array(this.occupied);
    const free = new Float64Array(this.leaves.size - this.occupied);
    const keys = this.leaves.keys_;
    const values = this.leaves.values_;
    const threshold = this.threshold;
    let o = 0;
    let f = 0;
    for (let i = 0; i < keys.length; ++i) {
      if (keys[i] === -1) continue;
      if (values[i] >= threshold) occupied[o++] = keys[i];
      else free[f++] = keys[i];
    }
    return { occupied, free };
  }

  /**
   * Applies a decoded change set; returns {added, removed, changed} leaf counts. `onChange(address,
   * held, after)`, if given, is called for every entry with the log-odds held before and after it
   * (undefined: no leaf there), e.g. to update a drawing in place.
   */
  apply(diff, onChange = null) {
    const { count, addresses, flags, before, after } = diff;
    if (this.leaves.size === 0 && count > this.leaves.keys_.length / 2) {
      this.leaves = new LeafTable(count); // sized once: no rehashing while a full version loads
    }
    let added = 0;
    let removed = 0;
    let changed = 0;
    for (let i = 0; i < count; ++i) {
      const a = addresses[i];
      const held = this.leaves.get(a);
      if (flags[i] & 1 ? held !== before[i] : held !== undefined) ++this.mismatches;
      if (held !== undefined && this.isOccupied(held)) --this.occupied;
      if (flags[i] & 2) {
        const v = after[i];
        this.leaves.set(a, v);
        if (this.isOccupied(v)) ++this.occupied;
        if (held === undefined) ++added;
        else ++changed;
      } else if (held !== undefined) {
        this.leaves.delete(a);
        ++removed;
      }
      if (onChange) onChange(a, held, flags[i] & 2 ? after[i] : undefined);
    }
    return { added, removed, changed };
  }
}
