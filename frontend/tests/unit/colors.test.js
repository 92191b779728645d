// Colour mapping on the paper's error scale, pinned to the rainbow stops and the sRGB transfer function.
import { describe, expect, it } from 'vitest';
import {
  DEFAULT_ERROR_RANGE_MM,
  DEFAULT_SIGNED_LIMIT_MM,
  fieldToVertexColors,
  hueDegrees,
  makeLut,
  makeSignedLut,
  srgbFor,
  tickDecimals,
  tickLabel,
  ticks,
} from '../../src/colors.js';

// IEC 61966-2-1 sRGB decoding, written out here so the test does not trust three's conversion.
const srgbToLinear = (c) => (c <= 0.04045 ? c / 12.92 : ((c + 0.055) / 1.055) ** 2.4);

describe('error scale', () => {
  const lut = makeLut(DEFAULT_ERROR_RANGE_MM.min, DEFAULT_ERROR_RANGE_MM.max);

  it('puts blue at 0 mm, green at 2 mm and red at 4 mm', () => {
    expect(srgbFor(lut, 0)).toEqual([0, 0, 1]);
    expect(srgbFor(lut, 2)).toEqual([0, 1, 0]);
    expect(srgbFor(lut, 4)).toEqual([1, 0, 0]);
  });

  it('passes cyan at 0.8 mm and yellow at 3.2 mm (the rainbow stops at 0.2 and 0.8)', () => {
    const cyan = srgbFor(lut, 0.8);
    const yellow = srgbFor(lut, 3.2);
    [0, 1, 1].forEach((v, i) => expect(cyan[i]).toBeCloseTo(v, 2));
    [1, 1, 0].forEach((v, i) => expect(yellow[i]).toBeCloseTo(v, 2));
  });

  it('clamps values outside the range to the end colours', () => {
    expect(srgbFor(lut, -3)).toEqual([0, 0, 1]);
    expect(srgbFor(lut, 40)).toEqual([1, 0, 0]);
  });

  it('moves with an adjusted range: 2 mm is red on a 0-2 mm scale', () => {
    expect(srgbFor(makeLut(0, 2), 2)).toEqual([1, 0, 0]);
    expect(srgbFor(makeLut(1, 3), 1)).toEqual([0, 0, 1]);
  });

  it('refuses an empty or reversed range', () => {
    expect(() => makeLut(4, 4)).toThrow(RangeError);
    expect(() => makeLut(4, 0)).toThrow(RangeError);
    expect(() => makeLut(0, Number.NaN)).toThrow(RangeError);
  });
});

describe('vertex colours', () => {
  const lut = makeLut(0, 4);

  it('are the linear-sRGB values of the LUT colours', () => {
    const values = [0, 0.4, 1.3, 2, 4];
    const colors = fieldToVertexColors(values, lut);
    expect(colors).toHaveLength(15);
    values.forEach((v, i) => {
      const srgb = srgbFor(lut, v);
      for (let k = 0; k < 3; k++) expect(colors[3 * i + k]).toBeCloseTo(srgbToLinear(srgb[k]), 5);
    });
    // 0.4 mm lies halfway from blue to cyan: green is ~0.5 in sRGB, ~0.21 once linear.
    expect(srgbFor(lut, 0.4)[1]).toBeCloseTo(0.5, 1);
    expect(colors[4]).toBeGreaterThan(0.19);
    expect(colors[4]).toBeLessThan(0.24);
  });

  it('are, for every value across and beyond the scale, the linear form of the colour srgbFor gives', () => {
    for (const scale of [makeLut(-0.5, 2.5), makeSignedLut(3)]) {
      const values = Array.from({ length: 2001 }, (_, i) => -5 + i * 0.005);
      const colors = fieldToVertexColors(values, scale);
      values.forEach((v, i) => {
        const srgb = srgbFor(scale, v);
        for (let k = 0; k < 3; k++) expect(colors[3 * i + k]).toBeCloseTo(srgbToLinear(srgb[k]), 6);
      });
    }
  });

  it('gives missing values a neutral grey instead of a scale colour', () => {
    const colors = fieldToVertexColors([Number.NaN], lut);
    expect(colors[0]).toBeCloseTo(colors[1], 6);
    expect(colors[1]).toBeCloseTo(colors[2], 6);
  });

  it('reuses the output buffer when its size fits', () => {
    const out = new Float32Array(6);
    expect(fieldToVertexColors([0, 4], lut, out)).toBe(out);
    expect(Array.from(out)).toEqual([0, 0, 1, 1, 0, 0]);
  });
});

describe('hue and ticks', () => {
  it('measures hue so that shading (scaling) does not change it', () => {
    expect(hueDegrees(255, 0, 0)).toBe(0);
    expect(hueDegrees(0, 128, 0)).toBe(120);
    expect(hueDegrees(0, 0, 90)).toBe(240);
    expect(hueDegrees(200, 200, 0)).toBe(60);
    expect(hueDegrees(100, 100, 100)).toBeNaN();
  });

  it('labels the paper scale 0, 1, 2, 3, 4 mm', () => {
    expect(ticks(0, 4).map((t) => tickLabel(t))).toEqual(['0 mm', '1 mm', '2 mm', '3 mm', '4 mm']);
    expect(ticks(0, 2.5, 3).map((t) => tickLabel(t))).toEqual(['0 mm', '1.25 mm', '2.5 mm']);
    // Steps of 1 mm or more get one decimal at most, 0.25 mm steps two.
    expect([tickDecimals(1), tickDecimals(3.375), tickDecimals(0.25), tickDecimals(0.001)]).toEqual([1, 1, 2, 2]);
    expect(ticks(4, 17.5).map((t) => tickLabel(t, 'mm', tickDecimals(3.375)))).toEqual([
      '4 mm',
      '7.4 mm',
      '10.8 mm',
      '14.1 mm',
      '17.5 mm',
    ]);
  });
});

describe('signed error scale', () => {
  const lut = makeSignedLut(DEFAULT_SIGNED_LIMIT_MM);
  // The diverging map written out here: blue at -limit, white at 0, red at +limit, linear in sRGB between,
  // sampled at the nearest of the LUT's 256 colours.
  const expected = (value, limit) => {
    const t = Math.round(Math.min(1, Math.max(0, (value + limit) / (2 * limit))) * 256) / 256;
    return t <= 0.5 ? [2 * t, 2 * t, 1] : [1, 2 - 2 * t, 2 - 2 * t];
  };

  it('spans -4 mm (blue) through 0 mm (white) to +4 mm (red) by default', () => {
    expect([lut.minV, lut.maxV]).toEqual([-4, 4]);
    expect(srgbFor(lut, -4)).toEqual([0, 0, 1]);
    expect(srgbFor(lut, 0)).toEqual([1, 1, 1]);
    expect(srgbFor(lut, 4)).toEqual([1, 0, 0]);
  });

  it('keeps the sign: -2 mm is light blue, +2 mm light red, mirror images of each other', () => {
    for (const v of [-3.1, -2, -0.5, 0.5, 2, 3.1]) {
      const got = srgbFor(lut, v);
      expected(v, 4).forEach((c, k) => expect(got[k]).toBeCloseTo(c, 6));
    }
    const [r, g, b] = srgbFor(lut, 2);
    expect(srgbFor(lut, -2)).toEqual([b, g, r]);
  });

  it('clamps beyond the limit and moves with it: 1 mm is full red on a ±1 mm scale', () => {
    expect(srgbFor(lut, -40)).toEqual([0, 0, 1]);
    expect(srgbFor(lut, 40)).toEqual([1, 0, 0]);
    expect(srgbFor(makeSignedLut(1), 1)).toEqual([1, 0, 0]);
    expect(srgbFor(makeSignedLut(1), -0.5)).toEqual(srgbFor(lut, -2));
  });

  it('gives vertex colours that are the linear-sRGB values of its LUT colours', () => {
    const values = [-4, -1.3, 0, 0.7, 2, 4, Number.NaN];
    const colors = fieldToVertexColors(values, lut);
    values.forEach((v, i) => {
      const srgb = Number.isFinite(v) ? expected(v, 4) : srgbFor(lut, v);
      for (let k = 0; k < 3; k++) expect(colors[3 * i + k]).toBeCloseTo(srgbToLinear(srgb[k]), 5);
    });
    // +2 mm: sRGB green 0.5, linear ~0.21 (a vertex buffer holding 0.5 would show a paler red).
    expect(colors[3 * 4 + 1]).toBeGreaterThan(0.19);
    expect(colors[3 * 4 + 1]).toBeLessThan(0.24);
  });

  it('refuses a limit that is not above zero', () => {
    expect(() => makeSignedLut(0)).toThrow(RangeError);
    expect(() => makeSignedLut(-4)).toThrow(RangeError);
    expect(() => makeSignedLut(Number.NaN)).toThrow(RangeError);
  });

  it('labels its ticks +4, +2, 0, -2, -4 mm', () => {
    expect(
      ticks(-4, 4)
        .reverse()
        .map((t) => tickLabel(t, 'mm', tickDecimals(2), { signed: true })),
    ).toEqual(['+4 mm', '+2 mm', '0 mm', '-2 mm', '-4 mm']);
    expect(tickLabel(-0.0001, 'mm', 2, { signed: true })).toBe('0 mm');
  });

  it('leaves the rainbow scale alone', () => {
    expect(srgbFor(makeLut(0, 4), 2)).toEqual([0, 1, 0]);
  });
});
