// The job form's defaults follow the user's journey: a thickness optimization starts from the latest
// actuation fit, a mold is made from the latest optimized skin, and without those runs each starts
// from the project's bundle.
import { describe, expect, it } from 'vitest';
import { defaultParams, upperQuarterBox } from '../../src/views/jobs.js';

const ctx = { bundleFile: { id: 7 }, filesOf: () => [] };
const bundle = { targets: [{ name: 'smile' }], actuators: [{ name: 'jaw', rest: 0 }] };
// newest first, as GET /api/projects/{id}/jobs lists them
const jobs = [
  { id: 12, kind: 'fit-actuation', state: 'failed' },
  { id: 11, kind: 'optimize', state: 'succeeded' },
  { id: 10, kind: 'fit-actuation', state: 'succeeded' },
  { id: 9, kind: 'fit-actuation', state: 'succeeded' },
];

describe('defaultParams', () => {
  it('optimizes the thickness from the newest succeeded actuation fit', () => {
    expect(defaultParams('optimize', ctx, bundle, jobs)).toEqual({
      bundle: 7,
      method: 'adjoint',
      what: 'thickness',
      actuation_from: 10,
    });
  });

  it('makes the mold of the newest optimized skin', () => {
    expect(defaultParams('mold', ctx, bundle, jobs)).toEqual({ source_job: 11, parts: 6 });
  });

  it("previews the newest optimized skin, else the bundle's own", () => {
    expect(defaultParams('preview', ctx, bundle, jobs)).toEqual({
      bundle: 7,
      source_job: 11,
      samples: 256,
      held_out: 50,
    });
    expect(defaultParams('preview', ctx, bundle)).toEqual({ bundle: 7, samples: 256, held_out: 50 });
  });

  it('starts from the bundle when the project has no such run', () => {
    expect(defaultParams('optimize', ctx, bundle, [])).toEqual({ bundle: 7, method: 'adjoint', what: 'both' });
    expect(defaultParams('mold', ctx, bundle)).toEqual({ bundle: 7, parts: 6 });
  });
});

describe('refine defaults', () => {
  it('take the top quarter of the neutral surface, padded by 1 mm', () => {
    const positions = new Float32Array([-10, 0, 0, 10, 40, 5, 0, 20, -5]);
    expect(upperQuarterBox(positions)).toEqual([
      [-11, 30, -6],
      [11, 41, 6],
    ]);
  });

  it('refine the newest optimize job at half the skin edge', () => {
    const surface = { positions: new Float32Array([0, 0, 0, 4, 8, 4]) };
    const withMesh = {
      ...bundle,
      neutralPath: 'outer.obj',
      project: { skin: { target_edge_mm: 4.5 } },
      mesh: () => surface,
    };
    expect(defaultParams('refine', ctx, withMesh, jobs)).toEqual({
      bundle: 7,
      source_job: 11,
      region: {
        box_mm: [
          [-1, 6, -1],
          [5, 9, 5],
        ],
      },
      target_edge_mm: 2.3,
    });
  });
});
