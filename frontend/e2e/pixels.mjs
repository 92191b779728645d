import assert from 'node:assert/strict';

// Pixel helpers for the end-to-end tests: decode a screenshot in the browser, and the paper's error
// scale written out independently of the app (three's "rainbow" stops, sampled as Lut samples them),
// and the signed scale (blue, white, red), so a wrong colour mapping in the app cannot also be wrong here.

const SCALES = {
  magnitude: [
    [0.0, [0, 0, 1]],
    [0.2, [0, 1, 1]],
    [0.5, [0, 1, 0]],
    [0.8, [1, 1, 0]],
    [1.0, [1, 0, 0]],
  ],
  signed: [
    [0.0, [0, 0, 1]],
    [0.5, [1, 1, 1]],
    [1.0, [1, 0, 0]],
  ],
};
const LUT_COLOURS = 256;

/** sRGB colour of a value on the scale [min, max] (nearest of the LUT's samples, as Lut does). */
export function scaleSrgb(value, min, max, scale = 'magnitude') {
  const stops = SCALES[scale];
  const t = Math.round(((Math.min(max, Math.max(min, value)) - min) / (max - min)) * LUT_COLOURS) / LUT_COLOURS;
  for (let j = 0; j < stops.length - 1; j++) {
    const [t0, c0] = stops[j];
    const [t1, c1] = stops[j + 1];
    if (t <= t1) {
      const f = (t - t0) / (t1 - t0);
      return c0.map((c, k) => c + f * (c1[k] - c));
    }
  }
  return stops[stops.length - 1][1];
}

export const srgbToLinear = (c) => (c <= 0.04045 ? c / 12.92 : ((c + 0.055) / 1.055) ** 2.4);

/** Direction of a colour (divided by its largest component): what shading leaves unchanged. */
export function direction(rgb) {
  const m = Math.max(...rgb);
  return m > 0 ? rgb.map((c) => c / m) : rgb;
}

/** Decodes a PNG in the page and returns a reader of its 8-bit RGBA pixels. */
export async function decodePng(page, png) {
  const { width, height, data } = await page.evaluate(async (b64) => {
    const bytes = Uint8Array.from(atob(b64), (ch) => ch.charCodeAt(0));
    const bitmap = await createImageBitmap(new Blob([bytes], { type: 'image/png' }));
    const canvas = new OffscreenCanvas(bitmap.width, bitmap.height);
    const ctx = canvas.getContext('2d');
    ctx.drawImage(bitmap, 0, 0);
    const image = ctx.getImageData(0, 0, bitmap.width, bitmap.height);
    let binary = '';
    const chunk = 0x8000;
    for (let i = 0; i < image.data.length; i += chunk)
      binary += String.fromCharCode(...image.data.subarray(i, i + chunk));
    return { width: bitmap.width, height: bitmap.height, data: btoa(binary) };
  }, png.toString('base64'));
  const pixels = Buffer.from(data, 'base64');
  return {
    width,
    height,
    at(x, y) {
      const i = 4 * (Math.round(y) * width + Math.round(x));
      return [pixels[i], pixels[i + 1], pixels[i + 2]];
    },
  };
}

/**
 * Checks the viewer's picture of an error map on the scale [min, max]: the colour bar's ends and middle,
 * the background, and at a grid of points on the mesh that the pixel has the colour the scale gives
 * the field there (vertex colours interpolated in linear space, then shaded: colour directions are
 * compared). Returns the sample points that fell on the mesh.
 */
export async function checkErrorMap(page, min, max, { varied = true, scale = 'magnitude' } = {}) {
  const canvas = await page.$('canvas[data-testid=viewer-canvas]');
  const image = await decodePng(page, await canvas.screenshot());
  const { width, height, bar } = await page.evaluate(() => {
    const v = window.facecloning.viewer;
    return { ...v.size, bar: v.colorBar.rect(v.size.width, v.size.height) };
  });
  assert.equal(image.width, width);

  // Colour bar: red at the top (max), green (signed: white) in the middle, blue at the bottom (min).
  const barX = bar.x + bar.width / 2;
  const barTop = height - bar.y - bar.height;
  const near = (got, want, what) =>
    got.forEach((c, k) => assert.ok(Math.abs(c - want[k]) <= 40, `${what}: pixel ${got} is not ${want}`));
  near(image.at(barX, barTop + 3), [255, 0, 0], 'colour bar top');
  near(
    image.at(barX, barTop + bar.height / 2),
    scale === 'signed' ? [255, 255, 255] : [0, 255, 0],
    'colour bar middle',
  );
  near(image.at(barX, barTop + bar.height - 3), [0, 0, 255], 'colour bar bottom');

  // Mesh: at sample points on the surface, the pixel has the colour the scale gives the error
  // there (vertex colours interpolated in linear space, then shaded: compare colour directions).
  const samples = [];
  for (let i = 1; i < 20; i++) for (let j = 1; j < 20; j++) samples.push([(i * (bar.x - 20)) / 20, (j * height) / 20]);
  const hits = await page.evaluate(
    (points) =>
      points.map(([x, y]) => {
        const v = window.facecloning.viewer;
        const hit = v.surfaceAt(x + 0.5, y + 0.5);
        if (!hit) return null;
        const values = v.slots[hit.slot].values;
        return { x, y, corners: hit.face.map((k) => values[k]), weights: hit.barycentric };
      }),
    samples,
  );
  const onMesh = hits.filter(Boolean);
  assert.ok(onMesh.length >= 40, `only ${onMesh.length} sample points fall on the mesh`);
  let matching = 0;
  const hues = new Set();
  for (const hit of onMesh) {
    const expected = [0, 1, 2].map((k) =>
      hit.corners.reduce((s, value, c) => s + hit.weights[c] * srgbToLinear(scaleSrgb(value, min, max, scale)[k]), 0),
    );
    const got = image.at(hit.x, hit.y).map((c) => srgbToLinear(c / 255));
    if (Math.max(...got) < 0.02) continue; // a pixel in deep shadow has no colour to compare
    const e = direction(expected);
    const g = direction(got);
    if (e.every((c, k) => Math.abs(c - g[k]) < 0.2)) matching += 1;
    hues.add(e.map((c) => Math.round(c)).join(''));
  }
  assert.ok(matching >= 0.9 * onMesh.length, `${matching} of ${onMesh.length} mesh pixels have the expected colour`);
  // Background where there is no mesh.
  near(image.at(3, 3), [0x20, 0x24, 0x2b], 'background');
  // The map is not one flat colour: the error varies over the face.
  if (varied) assert.ok(hues.size >= 2, `the error map shows only ${[...hues].join(', ')}`);
  return onMesh;
}
