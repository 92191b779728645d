/**
 * The 3D viewer: one WebGL renderer showing one or two surfaces, coloured by a per-vertex field.
 *
 * Layouts: "single" (slot 0), "side-by-side" (slot 0 left, slot 1 right, drawn with one camera into
 * two scissored viewports, so the cameras are linked by construction) and "overlay" (slot 0 shaded,
 * slot 1 as a wireframe over it). Fields (matching error, thickness) colour a slot through a `Lut`
 * whose range the user moves; the colour bar is its own scene in a strip at the right. Frames are
 * drawn on demand (camera moves, data changes, resizes): SwiftShader, which renders WebGL in headless
 * test browsers, is slow, and a still viewer should cost nothing. After each frame with content the
 * canvas carries `data-rendered="true"` so tests know the picture is complete.
 */
import {
  AmbientLight,
  BufferAttribute,
  Color,
  DirectionalLight,
  Mesh,
  MeshBasicMaterial,
  MeshLambertMaterial,
  PerspectiveCamera,
  Raycaster,
  Scene,
  Sphere,
  Spherical,
  Vector2,
  Vector3,
  WebGLRenderer,
} from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { DEFAULT_ERROR_RANGE_MM, SIGNED_COLORMAP, fieldToVertexColors, makeLut } from '../colors.js';
import { toGeometry, vertexNormals } from '../mesh.js';
import { BAR_MARGIN_PX, ColorBar } from './ColorBar.js';

export const BACKGROUND = 0x20242b;
const PLAIN_SURFACE_SRGB = [0.82, 0.8, 0.76];
const WIREFRAME_SRGB = [0.1, 0.1, 0.1];
const LAYOUTS = ['single', 'side-by-side', 'overlay'];
const COLORBAR_STRIP_PX = BAR_MARGIN_PX + 20;

export class Viewer {
  /**
   * @param {HTMLElement} container  the viewer fills it (it should be position: relative)
   */
  constructor(container) {
    this.container = container;
    this.renderer = new WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.setClearColor(BACKGROUND, 1);
    this.renderer.autoClear = false;
    this.canvas = this.renderer.domElement;
    this.canvas.tabIndex = 0;
    this.canvas.setAttribute('aria-label', '3D view: drag or arrow keys to rotate, +/- to zoom, 0 to reset');
    this.canvas.dataset.rendered = 'false';
    this.canvas.dataset.testid = 'viewer-canvas';
    container.appendChild(this.canvas);

    this.overlayLayer = document.createElement('div');
    this.overlayLayer.className = 'viewer-overlay';
    container.appendChild(this.overlayLayer);
    this.colorBar = new ColorBar(this.overlayLayer);

    this.scene = new Scene();
    this.camera = new PerspectiveCamera(35, 1, 0.5, 5000);
    // A headlight: faces turned to the viewer show their colour nearly unshaded (1/pi Lambert BRDF).
    this.scene.add(new AmbientLight(0xffffff, 1.1));
    const headlight = new DirectionalLight(0xffffff, 2.1);
    headlight.position.set(0, 0, 1);
    this.camera.add(headlight);
    this.scene.add(this.camera);

    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.enableDamping = false;
    this.controls.addEventListener('change', () => this.requestRender());

    /** @type {Array<null | {mesh: Mesh, wire: Mesh, data: any, values: Float32Array|null, label: string}>} */
    this.slots = [null, null];
    this.layout = 'single';
    this.lit = true;
    this.lut = makeLut(DEFAULT_ERROR_RANGE_MM.min, DEFAULT_ERROR_RANGE_MM.max);
    this.fieldTitle = 'error (mm)';
    this.fieldUnit = 'mm';
    this.fieldNote = '';
    this.signed = false;
    this.rendered = false;
    this.frameRequested = false;
    this.raycaster = new Raycaster();
    /** @type {(hit: object | null) => void} */
    this.onPick = () => {};
    /** @type {(hit: object | null) => void} */
    this.onHover = () => {};

    this.canvas.addEventListener('keydown', (event) => this.onKey(event));
    this.canvas.addEventListener('click', (event) => this.onPick(this.pickAtEvent(event)));
    let hoverPending = false;
    this.canvas.addEventListener('pointermove', (event) => {
      if (hoverPending || event.buttons) return;
      hoverPending = true;
      requestAnimationFrame(() => {
        hoverPending = false;
        this.onHover(this.pickAtEvent(event));
      });
    });
    this.resizeObserver = new ResizeObserver(() => this.resize());
    this.resizeObserver.observe(container);
    this.resize();
  }

  /**
   * Shows a surface in a slot (0 or 1), replacing (and disposing) what was there.
   * @param {number} slot
   * @param {import('../mesh.js').DecodedMesh} data
   * @param {string} label
   */
  setSurface(slot, data, label = '') {
    this.clearSlot(slot);
    const geometry = toGeometry(data);
    const n = data.positions.length / 3;
    geometry.setAttribute('color', new BufferAttribute(new Float32Array(3 * n), 3));
    const mesh = new Mesh(geometry, this.makeMaterial());
    const wire = new Mesh(
      geometry,
      new MeshBasicMaterial({
        color: new Color().setRGB(...WIREFRAME_SRGB),
        wireframe: true,
        transparent: true,
        opacity: 0.35,
      }),
    );
    wire.visible = false;
    this.scene.add(mesh, wire);
    this.slots[slot] = { mesh, wire, data, values: null, label };
    this.paint(slot);
    this.requestRender();
  }

  /**
   * Moves a slot's vertices in place (same count and order: a preview following a slider), with no
   * new GPU buffers; normals are recomputed and the field colours stay.
   * @param {number} slot
   * @param {Float32Array} positions  (3n,) mm
   */
  updatePositions(slot, positions) {
    const s = this.slots[slot];
    if (!s) throw new Error(`no surface in slot ${slot}`);
    const attribute = s.mesh.geometry.getAttribute('position');
    if (positions.length !== attribute.array.length)
      throw new Error(`${positions.length / 3} vertices for ${attribute.count}`);
    attribute.array.set(positions);
    attribute.needsUpdate = true;
    const normals = s.mesh.geometry.getAttribute('normal');
    vertexNormals(attribute.array, s.mesh.geometry.index.array, normals.array);
    normals.needsUpdate = true;
    s.mesh.geometry.computeBoundingSphere();
    this.requestRender();
  }

  /** Removes a slot's surface and frees its GPU buffers (views change often; leaks would pile up). */
  clearSlot(slot) {
    const s = this.slots[slot];
    if (!s) return;
    this.scene.remove(s.mesh, s.wire);
    s.mesh.geometry.dispose();
    s.mesh.material.dispose();
    s.wire.material.dispose();
    this.slots[slot] = null;
    this.requestRender();
  }

  /**
   * Colours a slot by a per-vertex field (null: plain surface colour).
   * @param {number} slot
   * @param {Float32Array | null} values  (n,) in `unit`
   */
  setField(slot, values, { title = this.fieldTitle, unit = this.fieldUnit, note = '' } = {}) {
    const s = this.slots[slot];
    if (!s) throw new Error(`no surface in slot ${slot}`);
    if (values && values.length !== s.data.positions.length / 3) {
      throw new Error(`field has ${values.length} values for ${s.data.positions.length / 3} vertices`);
    }
    s.values = values;
    this.fieldTitle = title;
    this.fieldUnit = unit;
    this.fieldNote = note;
    this.paint(slot);
    this.updateColorBar();
    this.requestRender();
  }

  /**
   * Moves both ends of the colour scale; every coloured slot is recoloured in place. signed: the
   * diverging blue-white-red map (values keep their sign, ticks get "+") instead of the rainbow.
   */
  setRange(min, max, { signed = false } = {}) {
    this.signed = signed;
    this.lut = makeLut(min, max, signed ? SIGNED_COLORMAP : 'rainbow');
    for (let i = 0; i < this.slots.length; i++) if (this.slots[i]) this.paint(i);
    this.updateColorBar();
    this.requestRender();
  }

  get range() {
    return { min: this.lut.minV, max: this.lut.maxV };
  }

  setLayout(layout) {
    if (!LAYOUTS.includes(layout)) throw new Error(`unknown layout ${layout}`);
    const changed = layout !== this.layout;
    this.layout = layout;
    this.resize();
    // Side by side halves the width: frame again so both surfaces fit their viewports.
    if (changed && this.home) this.frame();
  }

  /** Lit (Lambert, shows shape) or unlit (exact scale colours) surfaces. */
  setLit(lit) {
    this.lit = lit;
    for (const s of this.slots) {
      if (!s) continue;
      s.mesh.material.dispose();
      s.mesh.material = this.makeMaterial();
    }
    this.requestRender();
  }

  makeMaterial() {
    return this.lit ? new MeshLambertMaterial({ vertexColors: true }) : new MeshBasicMaterial({ vertexColors: true });
  }

  paint(slot) {
    const s = this.slots[slot];
    const attribute = s.mesh.geometry.getAttribute('color');
    if (s.values) {
      fieldToVertexColors(s.values, this.lut, attribute.array);
    } else {
      const c = new Color().setRGB(...PLAIN_SURFACE_SRGB).convertSRGBToLinear();
      for (let i = 0; i < attribute.count; i++) attribute.setXYZ(i, c.r, c.g, c.b);
    }
    attribute.needsUpdate = true;
  }

  updateColorBar() {
    if (this.slots.some((s) => s && s.values)) {
      const shown = [this.lut, this.fieldTitle, this.fieldUnit, this.signed, this.fieldNote];
      // The same bar again (a preview recoloured on every slider event) would rebuild its texture and
      // tick labels for nothing.
      if (this.colorBarShown && shown.every((x, i) => x === this.colorBarShown[i])) return;
      this.colorBar.update(this.lut, this.fieldTitle, this.fieldUnit, { signed: this.signed, note: this.fieldNote });
      this.colorBarShown = shown;
    } else {
      this.colorBar.hide();
      this.colorBarShown = null;
    }
  }

  /** Points the camera at the shown surfaces, looking along -z (scans face +z). */
  frame() {
    const sphere = new Sphere();
    const boxes = this.slots.filter(Boolean).map((s) => s.mesh.geometry.boundingSphere);
    if (!boxes.length) return;
    sphere.copy(boxes[0]);
    for (const b of boxes.slice(1)) sphere.union(b);
    // Fit the bounding sphere in the narrower of the two fields of view of the (first) viewport.
    const v = this.viewports()[0];
    const halfVertical = (this.camera.fov * Math.PI) / 360;
    const halfHorizontal = Math.atan(Math.tan(halfVertical) * (v.width / v.height));
    const distance = (sphere.radius / Math.sin(Math.min(halfVertical, halfHorizontal))) * 1.05;
    this.controls.target.copy(sphere.center);
    this.camera.position.copy(sphere.center).add(new Vector3(0, 0, distance));
    this.camera.near = Math.max(0.1, distance - 3 * sphere.radius);
    this.camera.far = distance + 3 * sphere.radius;
    this.camera.updateProjectionMatrix();
    this.controls.update();
    this.home = { position: this.camera.position.clone(), target: this.controls.target.clone() };
    this.requestRender();
  }

  onKey(event) {
    const step = event.shiftKey ? 0.3 : 0.1;
    const rotate = (azimuth, polar) => {
      const offset = this.camera.position.clone().sub(this.controls.target);
      const spherical = new Spherical().setFromVector3(offset);
      spherical.theta += azimuth;
      spherical.phi += polar;
      spherical.makeSafe();
      this.camera.position.copy(this.controls.target).add(offset.setFromSpherical(spherical));
      this.controls.update();
    };
    const zoom = (factor) => {
      const offset = this.camera.position.clone().sub(this.controls.target).multiplyScalar(factor);
      this.camera.position.copy(this.controls.target).add(offset);
      this.controls.update();
    };
    const keys = {
      ArrowLeft: () => rotate(-step, 0),
      ArrowRight: () => rotate(step, 0),
      ArrowUp: () => rotate(0, -step),
      ArrowDown: () => rotate(0, step),
      '+': () => zoom(0.9),
      '=': () => zoom(0.9),
      '-': () => zoom(1.1),
      0: () => {
        if (!this.home) return;
        this.camera.position.copy(this.home.position);
        this.controls.target.copy(this.home.target);
        this.controls.update();
      },
    };
    if (keys[event.key]) {
      event.preventDefault();
      keys[event.key]();
    }
  }

  /** The viewports of the current layout, in CSS pixels from the canvas' bottom-left. */
  viewports() {
    const { height } = this.size;
    // The colour bar and its labels get a strip of their own so they never cover a surface.
    const width = Math.max(1, this.size.width - (this.colorBar.visible ? COLORBAR_STRIP_PX : 0));
    if (this.layout === 'side-by-side') {
      const half = Math.floor(width / 2);
      return [
        { slot: 0, x: 0, y: 0, width: half, height },
        { slot: 1, x: half, y: 0, width: width - half, height },
      ];
    }
    return [{ slot: 0, x: 0, y: 0, width, height }];
  }

  resize() {
    const width = Math.max(1, this.container.clientWidth);
    const height = Math.max(1, this.container.clientHeight);
    this.size = { width, height };
    this.renderer.setSize(width, height, false);
    this.canvas.style.width = `${width}px`;
    this.canvas.style.height = `${height}px`;
    this.requestRender();
  }

  requestRender() {
    this.rendered = false;
    this.canvas.dataset.rendered = 'false';
    if (this.frameRequested) return;
    this.frameRequested = true;
    requestAnimationFrame(() => {
      this.frameRequested = false;
      this.render();
    });
  }

  /** Which slots a viewport shows, and how. */
  visibility(viewportSlot) {
    for (let i = 0; i < this.slots.length; i++) {
      const s = this.slots[i];
      if (!s) continue;
      if (this.layout === 'overlay') {
        s.mesh.visible = i === 0;
        s.wire.visible = i === 1;
      } else {
        s.mesh.visible = i === viewportSlot;
        s.wire.visible = false;
      }
    }
  }

  render() {
    const { width, height } = this.size;
    this.renderer.setScissorTest(false);
    this.renderer.setViewport(0, 0, width, height);
    this.renderer.clear();
    const first = this.viewports()[0];
    if (Math.abs(this.camera.aspect - first.width / first.height) > 1e-9) {
      this.camera.aspect = first.width / first.height;
      this.camera.updateProjectionMatrix();
    }
    this.renderer.setScissorTest(true);
    for (const v of this.viewports()) {
      this.visibility(v.slot);
      this.renderer.setViewport(v.x, v.y, v.width, v.height);
      this.renderer.setScissor(v.x, v.y, v.width, v.height);
      this.renderer.render(this.scene, this.camera);
    }
    this.renderer.setScissorTest(false);
    this.colorBar.render(this.renderer, width, height);
    const hasContent = this.slots.some(Boolean);
    this.rendered = hasContent;
    this.canvas.dataset.rendered = String(hasContent);
  }

  /** The viewport (and its slot) under a CSS pixel measured from the canvas' top-left. */
  viewportAt(x, y) {
    const fromBottom = this.size.height - y;
    return this.viewports().find(
      (v) => x >= v.x && x < v.x + v.width && fromBottom >= v.y && fromBottom < v.y + v.height,
    );
  }

  pickAtEvent(event) {
    const rect = this.canvas.getBoundingClientRect();
    return this.surfaceAt(event.clientX - rect.left, event.clientY - rect.top);
  }

  /**
   * What surface lies under a CSS pixel (from the canvas' top-left): slot, face, barycentric
   * coordinates, the nearest vertex, and the field value interpolated there.
   * @returns {null | {slot: number, vertex: number, face: number[], barycentric: number[], point: number[],
   *   value: number | null, vertexValue: number | null, label: string}}
   */
  surfaceAt(x, y) {
    const v = this.viewportAt(x, y);
    if (!v) return null;
    const slot = v.slot;
    const s = this.slots[slot];
    if (!s) return null;
    const ndc = new Vector2(
      ((x - v.x) / v.width) * 2 - 1,
      -(((y - (this.size.height - v.y - v.height)) / v.height) * 2 - 1),
    );
    this.raycaster.setFromCamera(ndc, this.camera);
    const [hit] = this.raycaster.intersectObject(s.mesh, false);
    if (!hit) return null;
    const { a, b, c } = hit.face;
    const corners = [a, b, c];
    const p = s.data.positions;
    const vertexAt = (k) => new Vector3(p[3 * k], p[3 * k + 1], p[3 * k + 2]);
    const bary = new Vector3();
    // Barycentric weights of the hit point in its triangle: what the GPU interpolated colours with.
    hitTriangleBarycentric(vertexAt(a), vertexAt(b), vertexAt(c), hit.point, bary);
    const weights = [bary.x, bary.y, bary.z];
    const nearest = corners[weights.indexOf(Math.max(...weights))];
    const value = s.values ? weights.reduce((sum, w, k) => sum + w * s.values[corners[k]], 0) : null;
    return {
      slot,
      vertex: nearest,
      face: corners,
      barycentric: weights,
      point: hit.point.toArray(),
      value,
      vertexValue: s.values ? s.values[nearest] : null,
      label: s.label,
    };
  }

  /** CSS pixel (from the canvas' top-left) where a vertex of a slot is drawn, or null off screen. */
  projectVertex(slot, index) {
    const s = this.slots[slot];
    if (!s) return null;
    const v = this.viewports().find((w) => w.slot === slot) ?? this.viewports()[0];
    const p = s.data.positions;
    const ndc = new Vector3(p[3 * index], p[3 * index + 1], p[3 * index + 2]).project(this.camera);
    if (Math.abs(ndc.x) > 1 || Math.abs(ndc.y) > 1 || Math.abs(ndc.z) > 1) return null;
    return {
      x: v.x + ((ndc.x + 1) / 2) * v.width,
      y: this.size.height - v.y - ((ndc.y + 1) / 2) * v.height,
    };
  }

  dispose() {
    this.resizeObserver.disconnect();
    for (let i = 0; i < this.slots.length; i++) this.clearSlot(i);
    this.colorBar.dispose();
    this.controls.dispose();
    this.renderer.dispose();
    this.canvas.remove();
    this.overlayLayer.remove();
  }
}

/** Barycentric coordinates of point p in triangle (a, b, c), written into target (x, y, z). */
function hitTriangleBarycentric(a, b, c, p, target) {
  const v0 = b.clone().sub(a);
  const v1 = c.clone().sub(a);
  const v2 = p.clone().sub(a);
  const d00 = v0.dot(v0);
  const d01 = v0.dot(v1);
  const d11 = v1.dot(v1);
  const d20 = v2.dot(v0);
  const d21 = v2.dot(v1);
  const denom = d00 * d11 - d01 * d01;
  const wb = (d11 * d20 - d01 * d21) / denom;
  const wc = (d00 * d21 - d01 * d20) / denom;
  return target.set(1 - wb - wc, wb, wc);
}
