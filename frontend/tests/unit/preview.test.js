// The browser's reduced model against the Python one: the same npz, the same predictions (the fixture
// and its expected positions are written by fixtures/make_preview_fixture.py from the engine's model).
import { readFileSync } from 'node:fs';
import { describe, expect, it } from 'vitest';
import { PreviewModel, expectedError, readNpz } from '../../src/preview.js';

const fixture = (name) => readFileSync(new URL(`./fixtures/${name}`, import.meta.url));
const expected = JSON.parse(fixture('preview_small.json').toString());

describe('preview model', () => {
  const arrays = readNpz(fixture('preview_small.npz'));

  it('reads the npz arrays with their shapes and dtypes', () => {
    expect(arrays.basis.shape).toEqual([4, 60]);
    expect(arrays.basis.data).toBeInstanceOf(Float32Array);
    expect(arrays.faces.data).toBeInstanceOf(Int32Array);
    expect(arrays.names.data).toEqual(['a', 'b', 'c']);
    expect(arrays.map_name.data).toEqual([expected.map]);
  });

  it('predicts what the Python model predicts', () => {
    const model = new PreviewModel(arrays);
    expect(model.nCenters).toBe(12);
    expected.poses.forEach((pose, i) => {
      const out = model.predict(pose);
      expect(out.length).toBe(60);
      const worst = Math.max(...Array.from(out, (v, j) => Math.abs(v - expected.predicted_mm[i][j])));
      expect(worst).toBeLessThan(1e-3); // float32 arrays, float64 sums in both
    });
  });

  it("predicts the same with a mode count that is not a multiple of four (the kernel's last modes)", () => {
    // Mode 0 split into two halves, the second one last: the same surface, through five modes.
    const modes = arrays.basis.shape[0];
    const size = arrays.basis.shape[1];
    const basis = new Float32Array((modes + 1) * size);
    basis.set(arrays.basis.data);
    basis.set(arrays.basis.data.subarray(0, size), modes * size);
    const split = (weights) => {
      const rows = weights.data.length / modes;
      const out = new Float32Array(rows * (modes + 1));
      for (let r = 0; r < rows; r++) {
        for (let m = 0; m < modes; m++) out[r * (modes + 1) + m] = weights.data[r * modes + m];
        out[r * (modes + 1)] /= 2;
        out[r * (modes + 1) + modes] = out[r * (modes + 1)];
      }
      return { shape: [rows, modes + 1], data: out };
    };
    const model = new PreviewModel({
      ...arrays,
      basis: { shape: [modes + 1, size], data: basis },
      rbf_weights: split(arrays.rbf_weights),
      poly_weights: split(arrays.poly_weights),
    });
    expected.poses.forEach((pose, i) => {
      const out = model.predict(pose);
      const worst = Math.max(...Array.from(out, (v, j) => Math.abs(v - expected.predicted_mm[i][j])));
      expect(worst).toBeLessThan(1e-3);
    });
  });

  it('measures reach as the engine does and picks the error row of that region', () => {
    const model = new PreviewModel(arrays);
    expect(model.reach([0, 0, 0])).toBe(0);
    expect(model.reach([-3, 12.5, 0])).toBeCloseTo(0.5);
    const report = {
      held_out_error: {
        mean_mm: 9,
        by_reach: [
          { reach: [0.2, 0.5], mean_mm: 1 },
          { reach: [0.5, 0.9], mean_mm: 2 },
        ],
      },
    };
    expect(expectedError(report, 0.3).mean_mm).toBe(1);
    expect(expectedError(report, 0.95).mean_mm).toBe(2);
    expect(expectedError(report, 0.1).mean_mm).toBe(9);
  });
});
