// Bundle reading (a real zip made with fflate) and the correspondence distance that error maps use.
import { describe, expect, it } from 'vitest';
import { strToU8, zipSync } from 'fflate';
import { Bundle, correspondenceDistance, signedCorrespondenceDistance } from '../../src/bundle.js';
import { safeFileName } from '../../src/api.js';
import { actualPositions } from '../../src/gateway.js';

const OBJ = 'v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n';
const PROJECT = {
  format: 1,
  units: 'mm',
  skin: { outer: 'neutral.obj', thickness_mm: 8 },
  head: {
    actuators: [
      { name: 'jaw_open', unit: 'deg', min: 0, max: 25, rest: 0 },
      { name: 'upper_lip_raise', min: -4, max: 6, rest: 1 },
    ],
  },
  targets: [{ name: 'smile', mesh: 'expressions/smile.obj' }, { name: 'broken' }],
};

describe('Bundle', () => {
  it('reads project.json, the head actuators and the meshes, also under a top folder', () => {
    for (const root of ['', 'demo/']) {
      const zip = zipSync({
        [`${root}project.json`]: strToU8(JSON.stringify(PROJECT)),
        [`${root}neutral.obj`]: strToU8(OBJ),
        [`${root}expressions/smile.obj`]: strToU8(OBJ.replace('v 1 0 0', 'v 1 0 3')),
      });
      const bundle = new Bundle(zip);
      expect(bundle.neutralPath).toBe('neutral.obj');
      expect(bundle.targets.map((t) => t.name)).toEqual(['smile']);
      expect(bundle.actuators).toEqual([
        { name: 'jaw_open', min: 0, max: 25, rest: 0, unit: 'deg' },
        { name: 'upper_lip_raise', min: -4, max: 6, rest: 1, unit: '' },
      ]);
      const neutral = bundle.mesh('neutral.obj');
      const smile = bundle.mesh('expressions/smile.obj');
      expect(Array.from(correspondenceDistance(smile.positions, neutral.positions))).toEqual([0, 3, 0]);
    }
  });

  it('refuses a zip without project.json', () => {
    expect(() => new Bundle(zipSync({ 'a.obj': strToU8(OBJ) }))).toThrow(/no project.json/);
  });
});

describe('correspondenceDistance', () => {
  it('is the Euclidean distance vertex by vertex (3-4-5)', () => {
    const d = correspondenceDistance(Float32Array.of(0, 0, 0, 1, 1, 1), Float32Array.of(3, 4, 0, 1, 1, 1));
    expect(Array.from(d)).toEqual([5, 0]);
  });

  it('refuses surfaces with different vertex counts', () => {
    expect(() => correspondenceDistance(new Float32Array(6), new Float32Array(9))).toThrow(/not in correspondence/);
  });
});

describe('helpers', () => {
  it('makes file names the service accepts', () => {
    expect(safeFileName('my scan (1).obj')).toBe('my_scan_1_.obj');
    expect(safeFileName('../../etc/passwd')).toBe('_._etc_passwd');
    expect(safeFileName('.hidden.ply')).toBe('hidden.ply');
  });

  it('reads the actual positions of a gateway status', () => {
    expect(actualPositions({ connected: true, actual: { jaw_open: 2.5 } })).toEqual({ jaw_open: 2.5 });
    expect(actualPositions({ connected: false, actual: null })).toEqual({});
  });
});

describe('signed correspondence distance', () => {
  // A unit square in the z = 0 plane, wound counter-clockwise seen from +z: its outward normal is +z.
  const a = Float32Array.from([0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0]);
  const faces = Uint32Array.from([0, 1, 2, 0, 2, 3]);

  it('is positive where A lies outside B (B below, against the normal) and negative inside', () => {
    const b = Float32Array.from([0, 0, -2, 1, 0, 1.5, 1, 1, 0, 0.3, 1, -0.4]);
    const signed = Array.from(signedCorrespondenceDistance(a, b, faces));
    expect(signed[0]).toBeCloseTo(2, 6);
    expect(signed[1]).toBeCloseTo(-1.5, 6);
    expect(signed[2]).toBe(0);
    expect(signed[3]).toBeCloseTo(0.5, 6); // |(−0.3, 0, 0.4)| = 0.5, A above B
    expect(Array.from(correspondenceDistance(a, b)).map((x) => Number(x.toFixed(6)))).toEqual(
      signed.map((x) => Number(Math.abs(x).toFixed(6))),
    );
  });

  it('flips with the winding of A (the faces say which side is out)', () => {
    const b = Float32Array.from([0, 0, -1, 1, 0, -1, 1, 1, -1, 0, 1, -1]);
    const reversed = Uint32Array.from([0, 2, 1, 0, 3, 2]);
    expect(Array.from(signedCorrespondenceDistance(a, b, faces))).toEqual([1, 1, 1, 1]);
    expect(Array.from(signedCorrespondenceDistance(a, b, reversed))).toEqual([-1, -1, -1, -1]);
  });
});
