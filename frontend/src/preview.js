/**
 * The instant preview in the browser: the reduced model of a designed skin (`preview.npz`, written by
 * the engine's worker/engine/preview) read into typed arrays and evaluated on every slider move.
 *
 *   u = 2 (a - low) / (high - low) - 1
 *   c = sum_s |u - centers_s|^3 rbf_weights_s + sum_f prod_j u_j^exponents_fj poly_weights_f   (k,)
 *   outer = rest_outer_mm + mean_mm + c @ basis                                                 (3q,)
 *
 * The same formula as `PreviewModel.displacements_mm` in Python; one evaluation is k x 3q
 * multiply-adds (1.5 M at the demo head's 74 modes and 6,706 vertices: 1.2-1.5 ms median in Chromium
 * on these machines, with the displacements, docs/benchmarks.md), so it runs on the page's thread and no Web Worker is needed.
 */
import { unzipSync } from 'fflate';

const DTYPES = {
  '<f4': [Float32Array, 4],
  '<f8': [Float64Array, 8],
  '<i4': [Int32Array, 4],
  '<i8': [BigInt64Array, 8],
  '|u1': [Uint8Array, 1],
  '<u1': [Uint8Array, 1],
};

/**
 * One .npy array: {shape, data}; strings (`<U..`) decode to an array of strings.
 * @param {Uint8Array} bytes
 */
export function readNpy(bytes) {
  if (bytes[0] !== 0x93 || String.fromCharCode(...bytes.subarray(1, 6)) !== 'NUMPY')
    throw new Error('not a .npy array');
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const major = bytes[6];
  const headerLength = major === 1 ? view.getUint16(8, true) : view.getUint32(8, true);
  const start = major === 1 ? 10 : 12;
  const header = new TextDecoder().decode(bytes.subarray(start, start + headerLength));
  const descr = /'descr':\s*'([^']+)'/.exec(header)[1];
  if (/'fortran_order':\s*True/.test(header)) throw new Error('Fortran-ordered arrays are not read');
  const shape = /'shape':\s*\(([^)]*)\)/
    .exec(header)[1]
    .split(',')
    .filter((s) => s.trim())
    .map(Number);
  const count = shape.reduce((a, b) => a * b, 1);
  const offset = bytes.byteOffset + start + headerLength;
  const unicode = /^<U(\d+)$/.exec(descr);
  if (unicode) {
    const width = Number(unicode[1]);
    const chars = new Uint32Array(bytes.buffer.slice(offset, offset + 4 * width * count));
    const strings = [];
    for (let i = 0; i < count; i++) {
      const code = Array.from(chars.subarray(i * width, (i + 1) * width)).filter((c) => c !== 0);
      strings.push(String.fromCodePoint(...code));
    }
    return { shape, data: strings };
  }
  const [Type, size] = DTYPES[descr] || [];
  if (!Type) throw new Error(`unsupported dtype ${descr}`);
  // A copy: the zip's byte offsets need not be aligned to the element size.
  return { shape, data: new Type(bytes.buffer.slice(offset, offset + size * count)) };
}

/** All arrays of an .npz (a zip of .npy files) by name, without the ".npy". */
export function readNpz(buffer) {
  const files = unzipSync(new Uint8Array(buffer));
  return Object.fromEntries(Object.entries(files).map(([name, bytes]) => [name.replace(/\.npy$/, ''), readNpy(bytes)]));
}

export class PreviewModel {
  /** @param {Record<string, {shape: number[], data: any}>} arrays  what `readNpz` returns */
  constructor(arrays) {
    const get = (name) => arrays[name].data;
    this.names = get('names');
    this.low = Float64Array.from(get('low'));
    this.high = Float64Array.from(get('high'));
    this.rest = Float64Array.from(get('rest'));
    this.restOuter = get('rest_outer_mm');
    this.faces = Uint32Array.from(get('faces'));
    this.mean = get('mean_mm');
    this.basis = get('basis');
    [this.modes, this.size] = arrays.basis.shape;
    this.centers = get('centers');
    this.nCenters = arrays.centers.shape[0];
    this.rbfWeights = get('rbf_weights');
    this.exponents = get('exponents');
    this.nTerms = arrays.exponents.shape[0];
    this.polyWeights = get('poly_weights');
    this.mapName = get('map_name')[0] ?? String(get('map_name'));
    // rest + mean, summed once: every prediction starts from it.
    this.offset = new Float32Array(this.size);
    for (let i = 0; i < this.size; i++) this.offset[i] = this.restOuter[i] + this.mean[i];
    this.coefficients = new Float64Array(this.modes);
    this.u = new Float64Array(this.low.length);
  }

  static fromNpz(buffer) {
    return new PreviewModel(readNpz(buffer));
  }

  get vertexCount() {
    return this.size / 3;
  }

  /**
   * The predicted outer surface for one actuation, written into `out`.
   * @param {ArrayLike<number>} actuation  (n,) one value per actuator, in bundle order
   * @param {Float32Array} [out]  (3q,) positions, mm, scan vertex order
   */
  predict(actuation, out = new Float32Array(this.size)) {
    const { u, coefficients: c, modes } = this;
    const n = u.length;
    for (let j = 0; j < n; j++) u[j] = (2 * (actuation[j] - this.low[j])) / (this.high[j] - this.low[j]) - 1;
    c.fill(0);
    for (let f = 0; f < this.nTerms; f++) {
      let term = 1;
      for (let j = 0; j < n; j++) for (let e = this.exponents[f * n + j]; e > 0; e--) term *= u[j];
      for (let m = 0; m < modes; m++) c[m] += term * this.polyWeights[f * modes + m];
    }
    for (let s = 0; s < this.nCenters; s++) {
      let r2 = 0;
      for (let j = 0; j < n; j++) {
        const d = u[j] - this.centers[s * n + j];
        r2 += d * d;
      }
      const phi = r2 * Math.sqrt(r2);
      for (let m = 0; m < modes; m++) c[m] += phi * this.rbfWeights[s * modes + m];
    }
    const { basis, size } = this;
    out.set(this.offset);
    // Four modes per pass over `out`: a quarter of the reads and writes of it; the same sum, rounded
    // in another order (float64 arithmetic either way, float32 stores).
    let m = 0;
    for (; m + 4 <= modes; m += 4) {
      const [w0, w1, w2, w3] = [c[m], c[m + 1], c[m + 2], c[m + 3]];
      const b0 = basis.subarray(m * size, (m + 1) * size);
      const b1 = basis.subarray((m + 1) * size, (m + 2) * size);
      const b2 = basis.subarray((m + 2) * size, (m + 3) * size);
      const b3 = basis.subarray((m + 3) * size, (m + 4) * size);
      for (let i = 0; i < size; i++) out[i] += w0 * b0[i] + w1 * b1[i] + w2 * b2[i] + w3 * b3[i];
    }
    for (; m < modes; m++) {
      const weight = c[m];
      const row = basis.subarray(m * size, (m + 1) * size);
      for (let i = 0; i < size; i++) out[i] += weight * row[i];
    }
    return out;
  }

  /** How far a pose goes toward its ranges' ends (0 at rest, 1 with an actuator at an end), as the
   * engine's `reach` measures it for the error table. */
  reach(actuation) {
    let largest = 0;
    for (let j = 0; j < this.rest.length; j++) {
      const side = actuation[j] >= this.rest[j] ? this.high[j] - this.rest[j] : this.rest[j] - this.low[j];
      if (side > 0) largest = Math.max(largest, Math.abs(actuation[j] - this.rest[j]) / side);
    }
    return largest;
  }
}

/**
 * The held-out error row of preview.json that applies to a pose of this reach: its region's, else the
 * overall figures. @returns {{mean_mm: number, p95_mm: number, max_mm: number, poses: number}}
 */
export function expectedError(report, reach) {
  const held = report.held_out_error;
  const region = held.by_reach.find(
    (b, i) => reach >= b.reach[0] && (reach <= b.reach[1] || i === held.by_reach.length - 1),
  );
  return region && reach >= held.by_reach[0].reach[0] ? region : held;
}
