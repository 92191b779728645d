// Mesh decoding keeps vertex order (correspondence) and per-vertex fields; files are built by hand here.
import { describe, expect, it } from 'vitest';
import { BufferAttribute, BufferGeometry } from 'three';
import { decodeMesh, decodeMeshJson, decodeObj, decodePly, toGeometry, vertexNormals } from '../../src/mesh.js';

// A square split into two triangles, vertices deliberately not in any sorted order.
const VERTICES = [
  [10, 0, 5],
  [0, 0, 0],
  [10, 10, 2.5],
  [0, 10, -1],
];
const FACES = [
  [1, 0, 2],
  [1, 2, 3],
];
const ERROR_MM = [0.25, 0, 4, 1.5];

function asciiPly() {
  return [
    'ply',
    'format ascii 1.0',
    'comment made by hand',
    `element vertex ${VERTICES.length}`,
    'property float x',
    'property float y',
    'property float z',
    'property float error_mm',
    `element face ${FACES.length}`,
    'property list uchar int vertex_indices',
    'end_header',
    ...VERTICES.map((v, i) => `${v.join(' ')} ${ERROR_MM[i]}`),
    ...FACES.map((f) => `3 ${f.join(' ')}`),
    '',
  ].join('\n');
}

function binaryPly(littleEndian) {
  const header = [
    'ply',
    `format binary_${littleEndian ? 'little' : 'big'}_endian 1.0`,
    `element vertex ${VERTICES.length}`,
    'property double x',
    'property double y',
    'property double z',
    'property float thickness_mm',
    `element face ${FACES.length}`,
    'property list uchar uint vertex_indices',
    'end_header',
    '',
  ].join('\n');
  const head = new TextEncoder().encode(header);
  const body = new DataView(new ArrayBuffer(VERTICES.length * 28 + FACES.length * 13));
  let o = 0;
  VERTICES.forEach((v, i) => {
    for (const c of v) {
      body.setFloat64(o, c, littleEndian);
      o += 8;
    }
    body.setFloat32(o, 3 + i, littleEndian);
    o += 4;
  });
  for (const f of FACES) {
    body.setUint8(o, 3);
    o += 1;
    for (const k of f) {
      body.setUint32(o, k, littleEndian);
      o += 4;
    }
  }
  const out = new Uint8Array(head.length + body.byteLength);
  out.set(head, 0);
  out.set(new Uint8Array(body.buffer), head.length);
  return out;
}

const flat = (rows) => rows.flat();

describe('PLY', () => {
  it('keeps vertex order and the error field of an ASCII file', () => {
    const mesh = decodePly(new TextEncoder().encode(asciiPly()));
    expect(Array.from(mesh.positions)).toEqual(flat(VERTICES));
    expect(Array.from(mesh.indices)).toEqual(flat(FACES));
    expect(Array.from(mesh.fields.error_mm)).toEqual(ERROR_MM);
  });

  it.each([true, false])('reads binary files (little endian: %s) with double coordinates', (little) => {
    const mesh = decodePly(binaryPly(little));
    expect(Array.from(mesh.positions)).toEqual(flat(VERTICES));
    expect(Array.from(mesh.indices)).toEqual(flat(FACES));
    expect(Array.from(mesh.fields.thickness_mm)).toEqual([3, 4, 5, 6]);
  });

  it('is chosen by decodeMesh from the magic bytes', () => {
    const bytes = binaryPly(true);
    const mesh = decodeMesh(bytes.buffer);
    expect(mesh.positions).toHaveLength(12);
  });

  it('refuses a face that names a vertex the file does not have', () => {
    const broken = asciiPly().replace('3 1 2 3', '3 1 2 9');
    expect(() => decodePly(new TextEncoder().encode(broken))).toThrow(/vertex 9, mesh has 4/);
  });

  it('refuses a file that is not PLY', () => {
    expect(() => decodePly(new TextEncoder().encode('solid x\nendsolid'))).toThrow(/not a PLY/);
  });
});

describe('OBJ', () => {
  it('keeps v order and fans polygons, with slash and negative indices', () => {
    const text = [
      '# square as one quad',
      'v 10 0 5',
      'v 0 0 0',
      'vt 0 0',
      'v 10 10 2.5',
      'v 0 10 -1',
      'f 2/1 1/1 3/1 -1/1',
    ].join('\n');
    const mesh = decodeObj(text);
    expect(Array.from(mesh.positions)).toEqual(flat(VERTICES));
    expect(Array.from(mesh.indices)).toEqual([1, 0, 2, 1, 2, 3]);
  });
});

describe('typed-array JSON', () => {
  it('accepts nested arrays', () => {
    const mesh = decodeMeshJson({ positions_mm: VERTICES, faces: FACES, fields: { error_mm: ERROR_MM } });
    expect(Array.from(mesh.positions)).toEqual(flat(VERTICES));
    expect(Array.from(mesh.fields.error_mm)).toEqual(ERROR_MM);
  });

  it('accepts base64 float32 / uint32 buffers', () => {
    const b64 = (typed) => Buffer.from(typed.buffer).toString('base64');
    const mesh = decodeMeshJson({
      positions_mm: b64(Float32Array.from(flat(VERTICES))),
      faces: b64(Uint32Array.from(flat(FACES))),
      fields: { error_mm: b64(Float32Array.from(ERROR_MM)) },
    });
    expect(Array.from(mesh.indices)).toEqual(flat(FACES));
    expect(Array.from(mesh.fields.error_mm)).toEqual(ERROR_MM);
  });

  it('refuses a field whose length is not the vertex count', () => {
    expect(() => decodeMeshJson({ positions_mm: VERTICES, faces: FACES, fields: { error_mm: [1, 2] } })).toThrow(
      /error_mm has 2 values for 4 vertices/,
    );
  });
});

describe('geometry', () => {
  it('is indexed over the decoded vertices, with unit normals', () => {
    const geometry = toGeometry(decodeMeshJson({ positions_mm: VERTICES, faces: FACES }));
    expect(geometry.getAttribute('position').count).toBe(4);
    expect(geometry.index.count).toBe(6);
    const normal = geometry.getAttribute('normal');
    for (let i = 0; i < 4; i++) {
      expect(Math.hypot(normal.getX(i), normal.getY(i), normal.getZ(i))).toBeCloseTo(1, 5);
    }
  });
});

describe('vertex normals', () => {
  it('are what three computes for the same indexed surface', () => {
    // A bumpy 12 x 9 grid, with one triangle of zero area (a zero normal at its lone vertex, as in three).
    const nx = 12;
    const ny = 9;
    const positions = [];
    for (let j = 0; j < ny; j++)
      for (let i = 0; i < nx; i++) positions.push(3 * i, 2.5 * j, Math.sin(i) * Math.cos(0.7 * j) * 4);
    const indices = [];
    for (let j = 0; j + 1 < ny; j++) {
      for (let i = 0; i + 1 < nx; i++) {
        const a = j * nx + i;
        indices.push(a, a + 1, a + nx + 1, a, a + nx + 1, a + nx);
      }
    }
    positions.push(1, 1, 1);
    indices.push(0, nx * ny, 0);
    const p = new Float32Array(positions);
    const index = new Uint32Array(indices);
    const geometry = new BufferGeometry();
    geometry.setAttribute('position', new BufferAttribute(p, 3));
    geometry.setIndex(new BufferAttribute(index, 1));
    geometry.computeVertexNormals();
    const expected = geometry.getAttribute('normal').array;
    const got = vertexNormals(p, index);
    expect(got).toHaveLength(expected.length);
    for (let k = 0; k < got.length; k++) expect(got[k]).toBeCloseTo(expected[k], 6);
    expect(Array.from(got.subarray(3 * nx * ny))).toEqual([0, 0, 0]);
  });
});
