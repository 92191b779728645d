/**
 * Reading a project bundle (the engine's zip: `project.json` plus meshes and CSV files) in the browser.
 *
 * The viewer shows a bundle's surfaces at once (neutral, targets), and the actuation panel takes the
 * head's actuators (names, ranges, rest) from its `project.json`, so the UI never hard-codes the head.
 */
import { unzipSync } from 'fflate';
import { decodeMesh } from './mesh.js';

/**
 * @typedef {object} Actuator
 * @property {string} name
 * @property {number} min
 * @property {number} max
 * @property {number} rest
 * @property {string} unit
 */

export class Bundle {
  /** @param {ArrayBuffer | Uint8Array} zipBytes */
  constructor(zipBytes) {
    const entries = unzipSync(zipBytes instanceof Uint8Array ? zipBytes : new Uint8Array(zipBytes));
    // Bundles zipped from a directory may hold everything under one top folder.
    const manifest = Object.keys(entries)
      .filter((k) => k.endsWith('project.json'))
      .sort((a, b) => a.length - b.length)[0];
    if (!manifest) throw new Error('bundle has no project.json');
    this.root = manifest.slice(0, -'project.json'.length);
    this.entries = entries;
    this.project = JSON.parse(new TextDecoder().decode(entries[manifest]));
  }

  has(path) {
    return this.root + path in this.entries;
  }

  /** Decoded mesh of a bundle member, named as project.json names it. */
  mesh(path) {
    const bytes = this.entries[this.root + path];
    if (!bytes) throw new Error(`bundle has no file ${path}`);
    return decodeMesh(bytes.slice().buffer);
  }

  /** The neutral (outer) surface's path. */
  get neutralPath() {
    const skin = this.project.skin || {};
    return skin.outer || null;
  }

  /** @returns {Array<{name: string, mesh: string}>} */
  get targets() {
    return (this.project.targets || []).filter((t) => t && t.name && t.mesh);
  }

  /** @returns {Actuator[]} */
  get actuators() {
    const list = (this.project.head && this.project.head.actuators) || [];
    return list.map((a) => ({
      name: String(a.name),
      min: Number(a.min),
      max: Number(a.max),
      rest: a.rest === undefined ? 0 : Number(a.rest),
      unit: a.unit ? String(a.unit) : '',
    }));
  }
}

/**
 * Per-vertex distance between two surfaces in correspondence (vertex i with vertex i), in mm: the
 * matching error of Bickel et al. when one surface is the simulated skin and the other the target.
 * @param {Float32Array} a  (3n,)
 * @param {Float32Array} b  (3n,)
 * @returns {Float32Array} (n,)
 */
export function correspondenceDistance(a, b) {
  if (a.length !== b.length)
    throw new Error(`surfaces are not in correspondence: ${a.length / 3} and ${b.length / 3} vertices`);
  const n = a.length / 3;
  const out = new Float32Array(n);
  for (let i = 0; i < n; i++) {
    out[i] = Math.hypot(a[3 * i] - b[3 * i], a[3 * i + 1] - b[3 * i + 1], a[3 * i + 2] - b[3 * i + 2]);
  }
  return out;
}

/**
 * The same distance signed as the engine signs it (`facecloning errors`, correspondence mode):
 * positive where surface A lies outside B, i.e. where a_i − b_i points along A's outward vertex
 * normal (the area-weighted mean of its triangles' normals; the faces' winding says which side is out).
 * @param {Float32Array} a  (3n,) positions of A
 * @param {Float32Array} b  (3n,) positions of B, in correspondence with A
 * @param {Uint32Array} faces  (3m,) A's triangles
 * @returns {Float32Array} (n,) mm
 */
export function signedCorrespondenceDistance(a, b, faces) {
  const out = correspondenceDistance(a, b);
  const normals = new Float64Array(a.length);
  for (let f = 0; f < faces.length; f += 3) {
    const [i, j, k] = [faces[f], faces[f + 1], faces[f + 2]];
    const e1 = [0, 1, 2].map((c) => a[3 * j + c] - a[3 * i + c]);
    const e2 = [0, 1, 2].map((c) => a[3 * k + c] - a[3 * i + c]);
    // The cross product's length is twice the triangle's area: summing it weights by area.
    const n = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
    for (const v of [i, j, k]) for (let c = 0; c < 3; c++) normals[3 * v + c] += n[c];
  }
  for (let v = 0; v < out.length; v++) {
    let along = 0;
    for (let c = 0; c < 3; c++) along += (a[3 * v + c] - b[3 * v + c]) * normals[3 * v + c];
    // As in the engine, a zero offset (or no normal) counts as outside: the value is 0 anyway.
    if (along < 0) out[v] = -out[v];
  }
  return out;
}
