/**
 * Decoding of the meshes the service sends into arrays that keep vertex order.
 *
 * Scans, simulated surfaces and targets are in vertex correspondence: vertex i of the simulated skin
 * is compared with vertex i of the target, and error fields are indexed the same way. So a mesh must
 * arrive as an indexed surface whose vertices are in file order. PLY (ASCII or binary, read by
 * three's `PLYLoader`, extra per-vertex properties such as `error_mm` kept as fields) and the JSON
 * "typed arrays" form ({positions_mm, faces, fields}) both do; OBJ, when a bundle holds one, is read
 * by `decodeObj`, which keeps `v` order instead of building the triangle soup `OBJLoader` makes.
 */
import { BufferAttribute, BufferGeometry } from 'three';
import { PLYLoader } from 'three/addons/loaders/PLYLoader.js';

/**
 * @typedef {object} DecodedMesh
 * @property {Float32Array} positions  (3n,) x, y, z per vertex, mm, in file order
 * @property {Uint32Array} indices     (3m,) triangle corners, 0-based
 * @property {Record<string, Float32Array>} fields  per-vertex scalars by name, each (n,)
 */

const PLY_STANDARD_VERTEX_PROPERTIES = new Set([
  'x',
  'y',
  'z',
  'nx',
  'ny',
  'nz',
  's',
  't',
  'u',
  'v',
  'texture_u',
  'texture_v',
  'red',
  'green',
  'blue',
  'alpha',
  'diffuse_red',
  'diffuse_green',
  'diffuse_blue',
]);

/** Reads the PLY header: format, element counts and the vertex element's property names. */
function readPlyHeader(bytes) {
  const head = new TextDecoder().decode(bytes.subarray(0, Math.min(bytes.length, 65536)));
  if (!head.startsWith('ply')) throw new Error('not a PLY file (no "ply" magic)');
  const end = head.indexOf('end_header');
  if (end < 0) throw new Error('PLY header has no end_header');
  const header = { format: '', vertexCount: 0, faceCount: 0, vertexProperties: [] };
  let element = '';
  for (const line of head.slice(0, end).split(/\r?\n/)) {
    const words = line.trim().split(/\s+/);
    if (words[0] === 'format') header.format = words[1];
    else if (words[0] === 'element') {
      element = words[1];
      if (element === 'vertex') header.vertexCount = Number(words[2]);
      if (element === 'face') header.faceCount = Number(words[2]);
    } else if (words[0] === 'property' && element === 'vertex' && words[1] !== 'list') {
      header.vertexProperties.push(words[2]);
    }
  }
  return header;
}

/**
 * Decodes a PLY surface (triangles; polygons are fanned by PLYLoader) keeping vertex order.
 * @param {ArrayBuffer | Uint8Array} data
 * @returns {DecodedMesh}
 */
export function decodePly(data) {
  const bytes = data instanceof Uint8Array ? data : new Uint8Array(data);
  const header = readPlyHeader(bytes);
  const custom = header.vertexProperties.filter((p) => !PLY_STANDARD_VERTEX_PROPERTIES.has(p));
  const loader = new PLYLoader();
  loader.setCustomPropertyNameMapping(Object.fromEntries(custom.map((p) => [p, [p]])));
  // PLYLoader wants an ArrayBuffer holding exactly the file.
  const buffer =
    bytes.byteOffset === 0 && bytes.byteLength === bytes.buffer.byteLength ? bytes.buffer : bytes.slice().buffer;
  const geometry = loader.parse(buffer);
  const position = geometry.getAttribute('position');
  if (!geometry.index || position.count !== header.vertexCount) {
    // PLYLoader de-indexes when faces carry colours or texture coordinates: order would be lost.
    throw new Error('PLY mesh lost its vertex order (per-face colours or uvs?); send per-vertex data');
  }
  const fields = {};
  for (const name of custom) {
    const attribute = geometry.getAttribute(name);
    if (attribute) fields[name] = Float32Array.from(attribute.array);
  }
  const mesh = {
    positions: Float32Array.from(position.array),
    indices: Uint32Array.from(geometry.index.array),
    fields,
  };
  geometry.dispose();
  return validate(mesh);
}

/**
 * Decodes a Wavefront OBJ surface keeping the order of its `v` lines (faces refer to them by index).
 * @param {string} text
 * @returns {DecodedMesh}
 */
export function decodeObj(text) {
  const positions = [];
  const indices = [];
  const lines = text.split(/\r?\n/);
  for (let lineNo = 0; lineNo < lines.length; lineNo++) {
    const words = lines[lineNo].trim().split(/\s+/);
    if (words[0] === 'v') {
      positions.push(Number(words[1]), Number(words[2]), Number(words[3]));
    } else if (words[0] === 'f') {
      const n = positions.length / 3;
      // "f 1/2/3 ..." : the vertex index is the first slash field; negative counts from the end.
      const corners = words.slice(1).map((w) => {
        const k = parseInt(w.split('/')[0], 10);
        if (!Number.isInteger(k) || k === 0) throw new Error(`OBJ line ${lineNo + 1}: bad face index "${w}"`);
        return k > 0 ? k - 1 : n + k;
      });
      for (let i = 1; i + 1 < corners.length; i++) indices.push(corners[0], corners[i], corners[i + 1]);
    }
  }
  return validate({ positions: Float32Array.from(positions), indices: Uint32Array.from(indices), fields: {} });
}

function base64ToBytes(text) {
  return Uint8Array.from(atob(text), (ch) => ch.charCodeAt(0)); // browsers and Node >= 16 have atob
}

/** A JSON array of numbers, or base64 of little-endian values of the given typed-array class. */
function toTyped(value, Kind, name) {
  if (Array.isArray(value)) return Kind.from(value.flat());
  if (typeof value === 'string') {
    const bytes = base64ToBytes(value);
    if (bytes.byteLength % Kind.BYTES_PER_ELEMENT)
      throw new Error(`${name}: base64 length is not a whole number of values`);
    return new Kind(bytes.buffer, bytes.byteOffset, bytes.byteLength / Kind.BYTES_PER_ELEMENT).slice();
  }
  throw new Error(`${name}: expected an array of numbers or a base64 string`);
}

/**
 * Decodes the JSON typed-array form: `{positions_mm: [[x,y,z],...] | base64 float32,
 * faces: [[a,b,c],...] | base64 uint32, fields?: {name: [..] | base64 float32}}`.
 * @param {object} json
 * @returns {DecodedMesh}
 */
export function decodeMeshJson(json) {
  if (!json || typeof json !== 'object') throw new Error('mesh JSON must be an object');
  const positions = toTyped(json.positions_mm ?? json.vertices, Float32Array, 'positions_mm');
  const indices = toTyped(json.faces ?? json.triangles, Uint32Array, 'faces');
  const fields = {};
  for (const [name, values] of Object.entries(json.fields ?? {})) fields[name] = toTyped(values, Float32Array, name);
  return validate({ positions, indices, fields });
}

/**
 * Picks the decoder from the content: PLY magic, OBJ text, or JSON.
 * @param {ArrayBuffer} buffer
 * @returns {DecodedMesh}
 */
export function decodeMesh(buffer) {
  const bytes = new Uint8Array(buffer);
  const start = new TextDecoder().decode(bytes.subarray(0, 4));
  if (start.startsWith('ply')) return decodePly(bytes);
  const text = new TextDecoder().decode(bytes);
  const first = text.trimStart()[0];
  if (first === '{') return decodeMeshJson(JSON.parse(text));
  return decodeObj(text);
}

/** Checks shapes and index bounds so a broken file fails here, with a reason, not in the GPU. */
function validate(mesh) {
  const n = mesh.positions.length / 3;
  if (!Number.isInteger(n) || n === 0)
    throw new Error(`mesh has ${mesh.positions.length} coordinates, not a positive multiple of 3`);
  if (mesh.indices.length % 3) throw new Error(`mesh has ${mesh.indices.length} face corners, not a multiple of 3`);
  for (let i = 0; i < mesh.indices.length; i++) {
    if (mesh.indices[i] >= n) throw new Error(`face corner ${i} refers to vertex ${mesh.indices[i]}, mesh has ${n}`);
  }
  for (const [name, values] of Object.entries(mesh.fields)) {
    if (values.length !== n) throw new Error(`field ${name} has ${values.length} values for ${n} vertices`);
  }
  return mesh;
}

/**
 * Area-weighted vertex normals of an indexed surface, written into `out`: what three's
 * `BufferGeometry.computeVertexNormals` computes (the sum of (C - B) x (A - B) over a vertex's
 * triangles, normalized), in plain typed-array loops. three's reads and writes every corner through
 * attribute accessors, which took half of an instant-preview frame at 6,706 vertices.
 * @param {Float32Array} positions  (3n,) mm
 * @param {Uint32Array} indices  (3m,)
 * @param {Float32Array} [out]  (3n,)
 * @returns {Float32Array} out: unit normals (zero-area vertices keep a zero normal, as in three)
 */
export function vertexNormals(positions, indices, out = new Float32Array(positions.length)) {
  out.fill(0);
  for (let f = 0; f < indices.length; f += 3) {
    const a = 3 * indices[f];
    const b = 3 * indices[f + 1];
    const c = 3 * indices[f + 2];
    const bx = positions[b];
    const by = positions[b + 1];
    const bz = positions[b + 2];
    const cbx = positions[c] - bx;
    const cby = positions[c + 1] - by;
    const cbz = positions[c + 2] - bz;
    const abx = positions[a] - bx;
    const aby = positions[a + 1] - by;
    const abz = positions[a + 2] - bz;
    const nx = cby * abz - cbz * aby;
    const ny = cbz * abx - cbx * abz;
    const nz = cbx * aby - cby * abx;
    out[a] += nx;
    out[a + 1] += ny;
    out[a + 2] += nz;
    out[b] += nx;
    out[b + 1] += ny;
    out[b + 2] += nz;
    out[c] += nx;
    out[c + 1] += ny;
    out[c + 2] += nz;
  }
  for (let i = 0; i < out.length; i += 3) {
    const scale = 1 / (Math.sqrt(out[i] * out[i] + out[i + 1] * out[i + 1] + out[i + 2] * out[i + 2]) || 1);
    out[i] *= scale;
    out[i + 1] *= scale;
    out[i + 2] *= scale;
  }
  return out;
}

/**
 * A BufferGeometry sharing the decoded arrays, with normals for shading.
 * @param {DecodedMesh} mesh
 * @returns {BufferGeometry}
 */
export function toGeometry(mesh) {
  const geometry = new BufferGeometry();
  geometry.setAttribute('position', new BufferAttribute(mesh.positions, 3));
  geometry.setIndex(new BufferAttribute(mesh.indices, 1));
  geometry.computeVertexNormals();
  geometry.computeBoundingSphere();
  return geometry;
}
