/**
 * The colour bar of a scalar field, drawn as its own three.js scene in a strip of the viewer's canvas.
 *
 * As in three's lookup-table example, the bar is a plane textured with the LUT's canvas, rendered with
 * an orthographic camera after the main scene, so it is part of the same image (screenshots, pixel
 * checks) and always matches the mesh colours. The LUT canvas holds sRGB bytes, hence the texture's
 * sRGB colour space. Tick labels are HTML beside the bar: crisp at any size and readable by tests.
 */
import {
  CanvasTexture,
  Mesh,
  MeshBasicMaterial,
  OrthographicCamera,
  PlaneGeometry,
  Scene,
  SRGBColorSpace,
} from 'three';
import { tickDecimals, tickLabel, ticks } from '../colors.js';

/** Bar size in CSS pixels and its distance from the canvas' right edge. */
export const BAR_WIDTH_PX = 22;
export const BAR_MARGIN_PX = 96;

export class ColorBar {
  /** @param {HTMLElement} labelLayer  positioned element over the canvas that holds the labels */
  constructor(labelLayer) {
    this.scene = new Scene();
    this.camera = new OrthographicCamera(-0.5, 0.5, 0.5, -0.5, 0.1, 10);
    this.camera.position.z = 1;
    this.material = new MeshBasicMaterial({ toneMapped: false });
    this.plane = new Mesh(new PlaneGeometry(1, 1), this.material);
    this.scene.add(this.plane);
    this.labelLayer = labelLayer;
    this.root = document.createElement('div');
    this.root.className = 'colorbar-labels';
    this.root.dataset.testid = 'colorbar';
    labelLayer.appendChild(this.root);
    this.visible = false;
  }

  /**
   * @param {import('three/addons/math/Lut.js').Lut} lut
   * @param {string} title  e.g. "error (mm)"
   * @param {string} unit
   * @param {{signed?: boolean, note?: string}} [options]  signed: "+" on positive ticks; note: a line
   *   under the bar saying what the ends mean (e.g. which side is outside)
   */
  update(lut, title, unit = 'mm', { signed = false, note = '' } = {}) {
    if (this.material.map) this.material.map.dispose();
    const texture = new CanvasTexture(lut.createCanvas());
    texture.colorSpace = SRGBColorSpace;
    this.material.map = texture;
    this.material.needsUpdate = true;
    this.root.replaceChildren();
    const heading = document.createElement('div');
    heading.className = 'colorbar-title';
    heading.textContent = title;
    this.root.appendChild(heading);
    const values = ticks(lut.minV, lut.maxV);
    const decimals = tickDecimals(values[1] - values[0]);
    for (const value of values.reverse()) {
      const label = document.createElement('div');
      label.className = 'colorbar-tick';
      label.dataset.value = String(value);
      label.style.top = `${(100 * (lut.maxV - value)) / (lut.maxV - lut.minV)}%`;
      label.textContent = tickLabel(value, unit, decimals, { signed });
      this.root.appendChild(label);
    }
    if (note) {
      const line = document.createElement('div');
      line.className = 'colorbar-note';
      line.textContent = note;
      this.root.appendChild(line);
    }
    this.visible = true;
    this.root.hidden = false;
  }

  hide() {
    this.visible = false;
    this.root.hidden = true;
  }

  /** Where the bar is drawn, in CSS pixels from the canvas' bottom-left (WebGL viewport convention). */
  rect(width, height) {
    const barHeight = Math.round(height * 0.6);
    return {
      x: width - BAR_MARGIN_PX,
      y: Math.round((height - barHeight) / 2),
      width: BAR_WIDTH_PX,
      height: barHeight,
    };
  }

  /** Renders the bar over whatever is in the canvas and places the labels beside it. */
  render(renderer, width, height) {
    if (!this.visible) return;
    const r = this.rect(width, height);
    renderer.setScissorTest(true);
    renderer.setViewport(r.x, r.y, r.width, r.height);
    renderer.setScissor(r.x, r.y, r.width, r.height);
    renderer.render(this.scene, this.camera);
    renderer.setScissorTest(false);
    Object.assign(this.root.style, {
      left: `${r.x + r.width + 4}px`,
      top: `${height - r.y - r.height}px`,
      height: `${r.height}px`,
    });
  }

  dispose() {
    if (this.material.map) this.material.map.dispose();
    this.material.dispose();
    this.plane.geometry.dispose();
    this.root.remove();
  }
}
