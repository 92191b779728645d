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

  it('measures reach as the engine does and picks the error row of that region', () => {
    const model = new PreviewModel(arrays);
    expect(model.reach([0, 0, 0])).toBe(0);
    expect(model.reach([-3, 12.5, 0])).toBeCloseTo(0.5);
    const report = { held_out_error: { mean_mm: 9, by_reach: [
      { reach: [0.2, 0.5], mean_mm: 1 }, { reach: [0.5, 0.9], mean_mm: 2 }] } };
    expect(expectedError(report, 0.3).mean_mm).toBe(1);
    expect(expectedError(report, 0.95).mean_mm).toBe(2);
    expect(expectedError(report, 0.1).mean_mm).toBe(9);
  });
});
