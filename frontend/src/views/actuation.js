/**
 * Actuation panel: one slider per actuator of the project's head (names, units, ranges and rest from
 * the bundle's head definition), the instant preview (the project's latest `preview` job's reduced
 * model, evaluated here on every slider move: livePreview.js), "Simulate exactly" (a `simulate-pose`
 * job; with a preview, its difference from the preview is shown), and "send to head" through the hardware gateway with its connection state, the actual
 * positions it reports, and an e-stop (button, or the Escape key anywhere on this page).
 */
import { GatewayClient, actualPositions } from '../gateway.js';
import { openProgressStream } from '../stream.js';
import { decodeMesh } from '../mesh.js';
import { correspondenceDistance } from '../bundle.js';
import { Viewer } from '../viewer/Viewer.js';
import { LivePreview, actuationOf } from './livePreview.js';
import { describeError, formatNumber, h, messageBox } from '../ui.js';

export const name = 'actuation';

/** The smallest 1, 2 or 5 x 10^k at or above x > 0. */
function niceCeil(x) {
  const power = 10 ** Math.floor(Math.log10(x));
  return [1, 2, 5, 10].map((m) => m * power).find((v) => v >= x * (1 - 1e-9));
}

const GATEWAY_URL_KEY = 'facecloning.gateway.url';
const GATEWAY_TOKEN_KEY = 'facecloning.gateway.token'; // no longer written; removed where an older build left it
const STATUS_PERIOD_MS = 1000;
const LIVE_SEND_PERIOD_MS = 100;

function noHeadCard() {
  return h(
    'section',
    { class: 'card' },
    h('h1', {}, 'Actuation'),
    h(
      'p',
      { class: 'message info' },
      "This project has no head definition yet: upload a bundle whose project.json lists the head's actuators.",
    ),
  );
}

/**
 * The panel of one project's head: the sliders' pose (`values`), the gateway it talks to, and the
 * preview (`viewer`: slot 0 the commanded pose, slot 1 the actual one).
 */
class ActuationPanel {
  constructor(app, ctx, bundle) {
    this.app = app;
    this.ctx = ctx;
    this.bundle = bundle;
    this.actuators = bundle.actuators;
    this.values = Object.fromEntries(this.actuators.map((a) => [a.name, a.rest]));
    this.actualCells = {};
    this.message = messageBox('actuation-message');
    this.gatewayMessage = messageBox('gateway-message');
    this.rows = this.actuators.map((a) => this.actuatorRow(a));
    this.makeGatewayControls();
    this.makePreviewParts();
    this.onKey = (event) => {
      if (event.key === 'Escape') {
        event.preventDefault();
        this.estop();
      }
    };
    window.addEventListener('keydown', this.onKey);
  }

  /** One actuator's row: its slider and number field kept in step, and its actual position's cell. */
  actuatorRow(a) {
    const id = `act-${a.name}`;
    const step = (a.max - a.min) / 200;
    const slider = h('input', {
      id,
      type: 'range',
      min: a.min,
      max: a.max,
      step,
      value: a.rest,
      dataset: { actuator: a.name },
      'aria-valuetext': `${a.rest} ${a.unit}`,
    });
    const number = h('input', {
      type: 'number',
      min: a.min,
      max: a.max,
      step,
      value: a.rest,
      'aria-label': `${a.name} value in ${a.unit}`,
      size: 6,
    });
    const set = (v, from) => {
      const clamped = Math.min(a.max, Math.max(a.min, Number(v)));
      if (!Number.isFinite(clamped)) return;
      this.values[a.name] = clamped;
      if (from !== slider) slider.value = String(clamped);
      if (from !== number) number.value = String(Math.round(clamped * 1000) / 1000);
      slider.setAttribute('aria-valuetext', `${formatNumber(clamped)} ${a.unit}`);
      this.onPoseChanged();
    };
    slider.addEventListener('input', (event) => {
      set(slider.value, slider);
      this.showInstant(event.timeStamp);
    });
    number.addEventListener('change', (event) => {
      set(number.value, number);
      this.showInstant(event.timeStamp);
    });
    this.actualCells[a.name] = h('td', { class: 'actual', dataset: { actuator: a.name } }, '–');
    return {
      a,
      set,
      row: h(
        'tr',
        {},
        h('th', { scope: 'row' }, h('label', { for: id }, a.name)),
        h('td', { class: 'muted' }, `${a.min} … ${a.max} ${a.unit}`),
        h('td', { class: 'slider' }, slider),
        h('td', {}, number, ` ${a.unit}`),
        this.actualCells[a.name],
      ),
    };
  }

  // --- gateway -------------------------------------------------------------------------------------

  makeGatewayControls() {
    this.urlInput = h('input', {
      id: 'gateway-url',
      value: localStorage.getItem(GATEWAY_URL_KEY) || 'http://127.0.0.1:8100',
      size: 28,
    });
    // Empty: the gateway is called with this user's own API token (the gateway asks the API whose it is).
    // A typed gateway (operator) token lives only in this page, never in localStorage.
    localStorage.removeItem(GATEWAY_TOKEN_KEY);
    this.tokenInput = h('input', {
      id: 'gateway-token',
      type: 'password',
      value: '',
      size: 24,
      placeholder: 'your own token',
    });
    this.connection = h('span', { class: 'connection unknown', dataset: { testid: 'gateway-state' } }, 'not connected');
    this.liveBox = h('input', { id: 'live-send', type: 'checkbox' });
    this.actualBox = h('input', { id: 'show-actual', type: 'checkbox', onchange: () => this.showActual() });
    this.lastActual = {};
    this.gateway = null;
    this.statusTimer = null;
    this.lastLiveSend = 0;
    this.liveTimer = null;
  }

  async pollStatus() {
    if (!this.gateway) return;
    try {
      this.showStatus(await this.gateway.status());
    } catch (error) {
      this.connection.textContent = `unreachable: ${error.message}`;
      this.connection.className = 'connection error';
    }
  }

  showStatus(status) {
    const { connection } = this;
    const estop = Boolean(status && (status.estop_latched || (status.head && status.head.estop_active)));
    const connected = Boolean(status && status.connected);
    const faults = (status && status.faults) || [];
    connection.textContent = estop
      ? 'E-STOP active'
      : connected
        ? `connected${faults.length ? ` (faults: ${faults.join(', ')})` : ''}`
        : 'gateway up, head not connected';
    connection.className = `connection ${estop ? 'estop' : connected ? 'ok' : 'warn'}`;
    const actual = actualPositions(status);
    // Fixed decimals: registers come back as float32, and a resting actuator reads 1e-45, not 0.
    for (const a of this.actuators)
      this.actualCells[a.name].textContent = a.name in actual ? Number(actual[a.name]).toFixed(2) : '–';
    this.lastActual = actual;
    this.showActual();
  }

  connect() {
    localStorage.setItem(GATEWAY_URL_KEY, this.urlInput.value.trim());
    this.gateway = new GatewayClient(this.urlInput.value.trim(), this.tokenInput.value || this.app.api.token);
    clearInterval(this.statusTimer);
    this.statusTimer = setInterval(() => this.pollStatus(), STATUS_PERIOD_MS);
    this.pollStatus();
  }

  async send() {
    if (!this.gateway) this.connect();
    try {
      await this.gateway.sendPose({ ...this.values });
      this.gatewayMessage.show('Pose sent; the gateway moves the head within its slew limits.', 'ok');
    } catch (error) {
      this.gatewayMessage.show(`Not sent: ${error.message}`, 'error');
    }
  }

  async estop() {
    if (!this.gateway) this.connect();
    try {
      await this.gateway.estop();
      this.gatewayMessage.show('E-stop sent.', 'ok');
    } catch (error) {
      this.gatewayMessage.show(`E-stop failed: ${error.message}. Use the hardware button.`, 'error');
    }
    this.pollStatus();
  }

  async reset() {
    if (!this.gateway) this.connect();
    try {
      await this.gateway.reset();
      this.gatewayMessage.show('Faults reset.', 'ok');
    } catch (error) {
      this.gatewayMessage.show(`Reset failed: ${error.message}`, 'error');
    }
    this.pollStatus();
  }

  /** With "send while moving", the pose goes to the head at most every LIVE_SEND_PERIOD_MS. */
  onPoseChanged() {
    if (!this.liveBox.checked || !this.gateway) return;
    const wait = LIVE_SEND_PERIOD_MS - (Date.now() - this.lastLiveSend);
    clearTimeout(this.liveTimer);
    this.liveTimer = setTimeout(
      () => {
        this.lastLiveSend = Date.now();
        this.gateway.sendPose({ ...this.values }).catch((e) => this.gatewayMessage.show(e.message, 'error'));
      },
      Math.max(0, wait),
    );
  }

  // --- preview -------------------------------------------------------------------------------------

  makePreviewParts() {
    this.placeholder = h(
      'p',
      { class: 'stage-placeholder' },
      'Set the sliders and press "Simulate exactly": the skin of that pose, coloured by how far it moved from the neutral face, appears here. With a succeeded `preview` job in this project, the face follows the sliders at once.',
    );
    this.stage = h('div', { class: 'viewer-stage small', dataset: { testid: 'preview' } }, this.placeholder);
    this.previewState = h(
      'span',
      { class: 'muted', role: 'status', 'aria-live': 'polite', dataset: { testid: 'preview-state', state: 'idle' } },
      '',
    );
    this.instantState = h('p', { class: 'muted', dataset: { testid: 'instant-state', state: 'none' } }, '');
    this.viewer = null;
    this.stream = null;
    this.live = null;
    this.showing = 'none'; // what slot 0 holds: 'none', 'instant' (the reduced model) or 'exact' (a job's)
  }

  setPreviewState(state, text) {
    this.previewState.dataset.state = state;
    this.previewState.textContent = text;
  }

  currentActuation() {
    return this.actuators.map((a) => this.values[a.name]);
  }

  ensureViewer() {
    if (this.viewer) return this.viewer;
    this.placeholder.remove();
    this.viewer = new Viewer(this.stage);
    // The page's viewer, as on the viewer page (tests read its state through it).
    this.app.viewer = this.viewer;
    return this.viewer;
  }

  /** The reduced model's face for the sliders' pose, drawn in the next frame. */
  showInstant(eventTimeStamp) {
    const { live } = this;
    if (!live) return;
    const actuation = this.currentActuation();
    if (this.showing !== 'instant') {
      // The line under "Simulate exactly" described the FEM surface this replaces.
      if (this.showing === 'exact') this.setPreviewState('idle', '');
      this.ensureViewer().setSurface(0, live.mesh(actuation), 'instant preview');
      this.viewer.setRange(0, Math.max(1, Math.ceil(Math.max(...live.displacement, 4))));
      this.showing = 'instant';
    } else {
      this.viewer.updatePositions(0, live.predict(actuation));
    }
    this.viewer.setField(0, live.displacement, { title: 'displacement (mm)', unit: 'mm', note: 'instant preview' });
    const { text } = live.describe(actuation);
    this.instantState.textContent = text;
    this.instantState.dataset.state = 'shown';
    if (eventTimeStamp !== undefined) live.timeFrame(eventTimeStamp);
  }

  /** The reduced model's face at the head's actual positions, beside the commanded one (slot 1). */
  showActual() {
    const { live, viewer } = this;
    const actual = live && this.actualBox.checked ? actuationOf(live.model.names, this.lastActual) : null;
    if (!actual) {
      if (viewer && viewer.slots[1]) {
        viewer.clearSlot(1);
        viewer.setLayout('single');
      }
      return;
    }
    if (!viewer || !viewer.slots[0]) return;
    if (!viewer.slots[1]) {
      viewer.setSurface(
        1,
        { positions: live.predictActual(actual), indices: live.model.faces, fields: {} },
        'actual pose',
      );
      viewer.setLayout('side-by-side');
    } else {
      viewer.updatePositions(1, live.predictActual(actual));
    }
    // The colour bar is shared: while it shows a difference map, the actual pose keeps its colours.
    if (this.showing === 'instant')
      viewer.setField(1, live.actualDisplacement, { title: 'displacement (mm)', unit: 'mm' });
  }

  async loadInstant() {
    const { app, ctx, instantState } = this;
    try {
      this.live = await LivePreview.load(app.api, ctx.id, ctx.bundleFile ? ctx.bundleFile.id : null);
    } catch (error) {
      instantState.textContent = `instant preview unavailable: ${describeError(error)}`;
      instantState.dataset.state = 'failed';
      return;
    }
    if (!this.live || this.live.model.names.join() !== this.actuators.map((a) => a.name).join()) {
      this.live = null;
      instantState.textContent =
        'No instant preview: run a `preview` job on this bundle (Jobs page) and the face follows the sliders here.';
      return;
    }
    app.livePreview = this.live;
    this.showInstant();
    this.viewer.frame();
  }

  /** "Simulate exactly": a `simulate-pose` job of the sliders' pose, its surface shown when it ends. */
  async preview() {
    const { ctx } = this;
    if (!ctx.bundleFile) return;
    const actuation = this.actuators.map((a) => this.values[a.name]);
    this.message.show('');
    try {
      const job = await this.runPoseJob(actuation);
      const mesh = await this.jobSurface(job);
      if (!mesh) return;
      this.ensureViewer().setSurface(0, mesh, 'simulated');
      this.showing = 'exact';
      if (this.live && this.live.model.vertexCount === mesh.positions.length / 3) {
        this.showDifference(job, actuation, mesh);
        return;
      }
      this.showDisplacement(job, mesh);
    } catch (error) {
      this.message.show(describeError(error), 'error');
      this.setPreviewState('failed', '');
    }
  }

  /** Starts the pose's job and follows its progress until it ends. */
  async runPoseJob(actuation) {
    const { app, ctx, previewState } = this;
    const job = await app.api.createJob(ctx.id, 'simulate-pose', {
      bundle: ctx.bundleFile.id,
      poses: [{ name: 'preview', actuation }],
    });
    this.setPreviewState('running', `simulating (job #${job.id})…`);
    previewState.dataset.job = String(job.id);
    if (this.stream) this.stream.close();
    this.stream = openProgressStream(app.api.eventsUrl(job.id), {
      token: app.api.token,
      onEvent: (e) => {
        if (e.json && e.json.kind === 'progress')
          previewState.textContent = `simulating (job #${job.id}): ${e.json.data.stage} ${e.json.data.iteration ?? ''}`;
      },
    });
    await this.stream.done;
    return job;
  }

  /** The ended job's surface (its PLY, else its OBJ); null, with the reason shown, if there is none. */
  async jobSurface(job) {
    const { app } = this;
    const done = await app.api.readJob(job.id);
    if (done.state !== 'succeeded') {
      this.setPreviewState('failed', `job #${job.id} ${done.state}${done.error ? `: ${done.error}` : ''}`);
      return null;
    }
    const artifacts = await app.api.listArtifacts(job.id);
    const surface = artifacts.find((a) => /\.ply$/i.test(a.name)) || artifacts.find((a) => /\.obj$/i.test(a.name));
    if (!surface) {
      this.setPreviewState('failed', `job #${job.id} left no surface`);
      return null;
    }
    return decodeMesh(await app.api.artifactContent(surface.id));
  }

  /** How far the instant preview of this pose is from the FEM's surface. */
  showDifference(job, actuation, mesh) {
    const { live, viewer, previewState } = this;
    live.predict(actuation);
    const difference = live.difference(mesh.positions);
    const max = difference.reduce((a, b) => Math.max(a, b), 0);
    const mean = difference.reduce((a, b) => a + b, 0) / difference.length;
    // The scale ends at the largest difference, rounded up to 1, 2 or 5 x 10^k: differences are
    // often hundredths of a millimetre, which a fixed 0-0.5 mm scale would paint in one colour.
    viewer.setRange(0, niceCeil(Math.max(max, 1e-3)));
    viewer.setField(0, difference, { title: 'preview − FEM (mm)', unit: 'mm' });
    viewer.frame();
    previewState.dataset.differenceMeanMm = String(mean);
    previewState.dataset.differenceMaxMm = String(max);
    this.setPreviewState(
      'done',
      `job #${job.id}: the FEM surface, coloured by its distance to the instant preview (mean ${formatNumber(mean)} mm, max ${formatNumber(max)} mm)`,
    );
  }

  /** How far the pose moves each point of the skin from the neutral face (where the bundle has one). */
  showDisplacement(job, mesh) {
    const { bundle, viewer } = this;
    const neutral = bundle.neutralPath && bundle.has(bundle.neutralPath) ? bundle.mesh(bundle.neutralPath) : null;
    if (neutral && neutral.positions.length === mesh.positions.length) {
      const displacement = correspondenceDistance(mesh.positions, neutral.positions);
      viewer.setRange(0, Math.max(1, Math.ceil(displacement.reduce((a, b) => Math.max(a, b), 0))));
      viewer.setField(0, displacement, { title: 'displacement (mm)', unit: 'mm' });
    }
    viewer.frame();
    this.setPreviewState('done', `preview of job #${job.id}`);
  }

  // --- layout --------------------------------------------------------------------------------------

  poseSection() {
    const { rows } = this;
    return h(
      'section',
      { class: 'card' },
      h('h1', {}, 'Actuation'),
      h(
        'table',
        { class: 'actuators', dataset: { testid: 'actuators' } },
        h(
          'thead',
          {},
          h('tr', {}, ...['actuator', 'range', 'command', 'value', 'actual'].map((t) => h('th', { scope: 'col' }, t))),
        ),
        h('tbody', {}, ...rows.map((r) => r.row)),
      ),
      h(
        'div',
        { class: 'row' },
        h(
          'button',
          {
            onclick: () => {
              rows.forEach((r) => r.set(r.a.rest));
              this.showInstant();
            },
          },
          'Rest pose',
        ),
        h(
          'button',
          { onclick: () => this.preview(), disabled: !this.ctx.bundleFile, dataset: { testid: 'preview-pose' } },
          'Simulate exactly',
        ),
        this.previewState,
      ),
      this.message,
    );
  }

  gatewaySection() {
    return h(
      'section',
      { class: 'card' },
      h('h2', {}, 'Head (hardware gateway)'),
      h(
        'div',
        { class: 'gateway-form' },
        h('label', { for: 'gateway-url' }, 'Gateway URL'),
        this.urlInput,
        h('label', { for: 'gateway-token' }, 'Token'),
        this.tokenInput,
      ),
      h('div', { class: 'row' }, h('button', { onclick: () => this.connect() }, 'Connect'), this.connection),
      h(
        'div',
        { class: 'row' },
        h(
          'button',
          { class: 'primary', onclick: () => this.send(), dataset: { testid: 'send-to-head' } },
          'Send to head',
        ),
        this.liveBox,
        h('label', { for: 'live-send' }, ' send while moving'),
        this.actualBox,
        h('label', { for: 'show-actual' }, ' preview the actual pose beside'),
        h('button', { onclick: () => this.reset() }, 'Reset faults'),
        h(
          'button',
          { class: 'estop', onclick: () => this.estop(), dataset: { testid: 'estop' }, 'aria-keyshortcuts': 'Escape' },
          'E-STOP (Esc)',
        ),
      ),
      this.gatewayMessage,
    );
  }

  element() {
    return h(
      'div',
      { class: 'actuation-page' },
      this.poseSection(),
      this.gatewaySection(),
      h('section', { class: 'card' }, h('h2', {}, 'Preview'), this.instantState, this.stage),
    );
  }

  dispose() {
    const { app, viewer, live } = this;
    window.removeEventListener('keydown', this.onKey);
    clearInterval(this.statusTimer);
    clearTimeout(this.liveTimer);
    if (this.stream) this.stream.close();
    if (viewer) viewer.dispose();
    if (app.viewer === viewer) app.viewer = null;
    if (app.livePreview === live) app.livePreview = null;
  }
}

export async function render(app, [projectId]) {
  const ctx = await app.projectContext(Number(projectId));
  app.frame(ctx, 'actuation');
  const bundle = await ctx.bundle().catch(() => null);
  if (!bundle || !bundle.actuators.length) {
    app.main.append(noHeadCard());
    return undefined;
  }
  const panel = new ActuationPanel(app, ctx, bundle);
  app.main.append(panel.element());
  if (localStorage.getItem(GATEWAY_URL_KEY)) panel.connect();
  panel.loadInstant();
  return () => panel.dispose();
}
