/**
 * Colour mapping of per-vertex scalar fields (matching error, skin thickness) on the paper's scale.
 *
 * Bickel et al. show errors from blue (0 mm) to red (4 mm); the designer may move both ends. The
 * colours come from three's `Lut` ("rainbow": blue, cyan, green, yellow, red). `Lut` stores its
 * stops as sRGB-encoded triplets, while three's renderer expects vertex colours in linear sRGB, so
 * every colour written into a vertex buffer is converted here, once per LUT entry, in
 * `fieldToVertexColors`. The colour bar, by contrast, is a texture tagged as sRGB and takes the LUT
 * output unconverted.
 *
 * Errors have a sign (the engine's `error_mm` is positive where the surface lies outside the
 * reference). The paper shows their size, so magnitudes on the rainbow scale are the default; a signed
 * scale is offered beside it: a diverging map, blue at −limit, white at 0, red at +limit, always
 * symmetric about zero so that white means "on the reference" whatever the limit.
 */
import { Color } from 'three';
import { ColorMapKeywords, Lut } from 'three/addons/math/Lut.js';

/** The paper's error scale in mm: blue at 0, red at 4. */
export const DEFAULT_ERROR_RANGE_MM = Object.freeze({ min: 0, max: 4 });

/** The signed scale's default: blue at −4 mm (inside), white at 0, red at +4 mm (outside). */
export const DEFAULT_SIGNED_LIMIT_MM = 4;

/** Name of the diverging colour map registered with three's `Lut`. */
export const SIGNED_COLORMAP = 'signed';

/** Its stops, sRGB: blue, white, red (a "bwr" map; white is the zero line). */
export const SIGNED_STOPS = Object.freeze([
  [0.0, 0x0000ff],
  [0.5, 0xffffff],
  [1.0, 0xff0000],
]);
if (!ColorMapKeywords[SIGNED_COLORMAP]) ColorMapKeywords[SIGNED_COLORMAP] = SIGNED_STOPS.map((stop) => [...stop]);

/** How many colours the LUT holds; 256 makes the steps invisible on the bar and on the mesh. */
export const LUT_COLOURS = 256;

/** Colour of vertices whose value is not a finite number (not matched, outside the region). */
export const MISSING_VALUE_SRGB = Object.freeze([0.55, 0.55, 0.55]);

/**
 * A LUT over [min, max]; values outside clamp to the end colours.
 * @param {number} min
 * @param {number} max
 * @param {string} [colormap]
 * @returns {Lut}
 */
export function makeLut(min, max, colormap = 'rainbow') {
  if (!Number.isFinite(min) || !Number.isFinite(max) || !(max > min)) {
    throw new RangeError(`colour range needs min < max, got ${min}..${max}`);
  }
  const lut = new Lut(colormap, LUT_COLOURS);
  lut.setMin(min);
  lut.setMax(max);
  return lut;
}

/**
 * The signed scale: a diverging LUT over [−limit, +limit].
 * @param {number} limit  mm, > 0
 * @returns {Lut}
 */
export function makeSignedLut(limit) {
  if (!Number.isFinite(limit) || !(limit > 0)) throw new RangeError(`signed scale needs a limit > 0, got ${limit}`);
  return makeLut(-limit, limit, SIGNED_COLORMAP);
}

/**
 * The sRGB colour (components in [0, 1]) the scale gives a value.
 * @param {Lut} lut
 * @param {number} value
 * @returns {[number, number, number]}
 */
export function srgbFor(lut, value) {
  if (!Number.isFinite(value)) return [...MISSING_VALUE_SRGB];
  const c = lut.getColor(value);
  return [c.r, c.g, c.b];
}

/** Each LUT's colours converted to linear once: the instant preview recolours 6,706 vertices on every
 * slider event, and three conversions (powers) per vertex cost more than the lookup. */
const linearTables = new WeakMap();

function linearTable(lut) {
  let table = linearTables.get(lut);
  if (!table || table.length !== 3 * lut.lut.length) {
    table = new Float32Array(3 * lut.lut.length);
    const c = new Color();
    lut.lut.forEach((colour, k) => {
      c.setRGB(colour.r, colour.g, colour.b).convertSRGBToLinear();
      table.set([c.r, c.g, c.b], 3 * k);
    });
    linearTables.set(lut, table);
  }
  return table;
}

const MISSING_VALUE_LINEAR = new Color().setRGB(...MISSING_VALUE_SRGB).convertSRGBToLinear();

/**
 * Linear-sRGB vertex colours for a per-vertex field, ready for a `color` BufferAttribute: the colour
 * `srgbFor` gives each value (the LUT entry `Lut.getColor` picks), converted to linear.
 * @param {ArrayLike<number>} values  (n,) one value per vertex, in the field's unit (mm)
 * @param {Lut} lut
 * @param {Float32Array} [out]  (3n,) reused when given (a range change recolours in place)
 * @returns {Float32Array} (3n,) r, g, b per vertex, linear
 */
export function fieldToVertexColors(values, lut, out) {
  const n = values.length;
  const colors = out && out.length === 3 * n ? out : new Float32Array(3 * n);
  const table = linearTable(lut);
  const { minV, maxV, n: steps } = lut;
  for (let i = 0; i < n; i++) {
    const value = values[i];
    if (!Number.isFinite(value)) {
      colors[3 * i] = MISSING_VALUE_LINEAR.r;
      colors[3 * i + 1] = MISSING_VALUE_LINEAR.g;
      colors[3 * i + 2] = MISSING_VALUE_LINEAR.b;
      continue;
    }
    // Lut.getColor's index: clamp to the range, nearest of its samples.
    const k = 3 * Math.round(((Math.max(minV, Math.min(maxV, value)) - minV) / (maxV - minV)) * steps);
    colors[3 * i] = table[k];
    colors[3 * i + 1] = table[k + 1];
    colors[3 * i + 2] = table[k + 2];
  }
  return colors;
}

/**
 * Hue of an sRGB colour in degrees [0, 360); `NaN` for greys. Shading scales a lit colour but keeps
 * its hue, which is why pixel checks of a shaded mesh compare hues.
 * @param {number} r  0..1 or 0..255 (only ratios matter)
 * @param {number} g
 * @param {number} b
 * @returns {number}
 */
export function hueDegrees(r, g, b) {
  const max = Math.max(r, g, b);
  const min = Math.min(r, g, b);
  const d = max - min;
  if (d <= 1e-9 * Math.max(1, max)) return NaN;
  let h;
  if (max === r) h = ((g - b) / d) % 6;
  else if (max === g) h = (b - r) / d + 2;
  else h = (r - g) / d + 4;
  h *= 60;
  return h < 0 ? h + 360 : h;
}

/**
 * Tick values for a colour bar: `count` evenly spaced values from min to max inclusive.
 * @param {number} min
 * @param {number} max
 * @param {number} [count]
 * @returns {number[]}
 */
export function ticks(min, max, count = 5) {
  const out = [];
  for (let i = 0; i < count; i++) out.push(min + ((max - min) * i) / (count - 1));
  return out;
}

/**
 * A tick label without trailing zeros (0, 0.5, 1, ... 4 mm), to at most `decimals` places; on a
 * signed scale positive values carry a "+" (+2 mm, 0 mm, -2 mm).
 * @param {number} value
 * @param {string} [unit]
 * @param {number} [decimals]
 * @param {{signed?: boolean}} [options]
 * @returns {string}
 */
export function tickLabel(value, unit = 'mm', decimals = 2, { signed = false } = {}) {
  const f = 10 ** decimals;
  const rounded = Math.round(value * f) / f || 0; // no "-0"
  return `${signed && rounded > 0 ? '+' : ''}${rounded} ${unit}`;
}

/** Decimals a colour bar needs for ticks `step` apart: whole mm need none, 0.25 mm steps two. */
export function tickDecimals(step) {
  return Math.min(2, Math.max(0, Math.ceil(-Math.log10(step) - 1e-9) + 1));
}
