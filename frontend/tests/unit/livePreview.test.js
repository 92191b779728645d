// The Actuation page's preview helpers: the head's actual pose in the model's actuator order, and its
// prediction kept apart from the commanded pose's.
import { readFileSync } from 'node:fs';
import { describe, expect, it } from 'vitest';
import { PreviewModel } from '../../src/preview.js';
import { LivePreview, actuationOf } from '../../src/views/livePreview.js';

const npz = readFileSync(new URL('./fixtures/preview_small.npz', import.meta.url));

describe('live preview', () => {
  it('orders the actual positions as the model does, or gives null when one is missing', () => {
    expect(actuationOf(['a', 'b'], { b: 2, a: 1, c: 9 })).toEqual([1, 2]);
    expect(actuationOf(['a', 'b'], { a: 1 })).toBeNull();
    expect(actuationOf(['a', 'b'], { a: 1, b: NaN })).toBeNull();
  });

  it('predicts the actual pose into its own buffers', () => {
    const live = new LivePreview(PreviewModel.fromNpz(npz), {}, 1);
    const commanded = Float32Array.from(live.predict([11, 3, -2.5]));
    const actual = live.predictActual([-5, 24, 5.9]);
    expect(Array.from(live.positions)).toEqual(Array.from(commanded));
    expect(Array.from(actual)).toEqual(Array.from(live.model.predict([-5, 24, 5.9])));
    expect(live.actualDisplacement.some((d) => d > 0)).toBe(true);
  });
});
