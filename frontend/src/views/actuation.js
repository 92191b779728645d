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

export async function render(app, [projectId]) {
  const ctx = await app.projectContext(Number(projectId));
  app.frame(ctx, 'actuation');
  const bundle = await ctx.bundle().catch(() => null);
  if (!bundle || !bundle.actuators.length) {
    app.main.append(
      h(
        'section',
        { class: 'card' },
        h('h1', {}, 'Actuation'),
        h(
          'p',
          { class: 'message info' },
          "This project has no head definition yet: upload a bundle whose project.json lists the head's actuators.",
        ),
      ),
    );
    return undefined;
  }
  const actuators = bundle.actuators;
  const values = Object.fromEntries(actuators.map((a) => [a.name, a.rest]));
  const actualCells = {};
  const message = messageBox('actuation-message');
  const gatewayMessage = messageBox('gateway-message');

  const rows = actuators.map((a) => {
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
      values[a.name] = clamped;
      if (from !== slider) slider.value = String(clamped);
      if (from !== number) number.value = String(Math.round(clamped * 1000) / 1000);
      slider.setAttribute('aria-valuetext', `${formatNumber(clamped)} ${a.unit}`);
      onPoseChanged();
    };
    slider.addEventListener('input', (event) => {
      set(slider.value, slider);
      showInstant(event.timeStamp);
    });
    number.addEventListener('change', (event) => {
      set(number.value, number);
      showInstant(event.timeStamp);
    });
    actualCells[a.name] = h('td', { class: 'actual', dataset: { actuator: a.name } }, '–');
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
        actualCells[a.name],
      ),
    };
  });

  // --- gateway -------------------------------------------------------------------------------------
  const urlInput = h('input', {
    id: 'gateway-url',
    value: localStorage.getItem(GATEWAY_URL_KEY) || 'http://127.0.0.1:8100',
    size: 28,
  });
  // Empty: the gateway is called with this user's own API token (the gateway asks the API whose it is).
  // A typed gateway (operator) token lives only in this page, never in localStorage.
  localStorage.removeItem(GATEWAY_TOKEN_KEY);
  const tokenInput = h('input', {
    id: 'gateway-token',
    type: 'password',
    value: '',
    size: 24,
    placeholder: 'your own token',
  });
  const connection = h('span', { class: 'connection unknown', dataset: { testid: 'gateway-state' } }, 'not connected');
  const liveBox = h('input', { id: 'live-send', type: 'checkbox' });
  const actualBox = h('input', { id: 'show-actual', type: 'checkbox', onchange: () => showActual() });
  let lastActual = {};
  let gateway = null;
  let statusTimer = null;

  async function pollStatus() {
    if (!gateway) return;
    try {
      const status = await gateway.status();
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
      for (const a of actuators)
        actualCells[a.name].textContent = a.name in actual ? Number(actual[a.name]).toFixed(2) : '–';
      lastActual = actual;
      showActual();
    } catch (error) {
      connection.textContent = `unreachable: ${error.message}`;
      connection.className = 'connection error';
    }
  }

  function connect() {
    localStorage.setItem(GATEWAY_URL_KEY, urlInput.value.trim());
    gateway = new GatewayClient(urlInput.value.trim(), tokenInput.value || app.api.token);
    clearInterval(statusTimer);
    statusTimer = setInterval(pollStatus, STATUS_PERIOD_MS);
    pollStatus();
  }

  async function send() {
    if (!gateway) connect();
    try {
      await gateway.sendPose({ ...values });
      gatewayMessage.show('Pose sent; the gateway moves the head within its slew limits.', 'ok');
    } catch (error) {
      gatewayMessage.show(`Not sent: ${error.message}`, 'error');
    }
  }

  async function estop() {
    if (!gateway) connect();
    try {
      await gateway.estop();
      gatewayMessage.show('E-stop sent.', 'ok');
    } catch (error) {
      gatewayMessage.show(`E-stop failed: ${error.message}. Use the hardware button.`, 'error');
    }
    pollStatus();
  }

  async function reset() {
    if (!gateway) connect();
    try {
      await gateway.reset();
      gatewayMessage.show('Faults reset.', 'ok');
    } catch (error) {
      gatewayMessage.show(`Reset failed: ${error.message}`, 'error');
    }
    pollStatus();
  }

  let lastLiveSend = 0;
  let liveTimer = null;
  function onPoseChanged() {
    if (!liveBox.checked || !gateway) return;
    const wait = LIVE_SEND_PERIOD_MS - (Date.now() - lastLiveSend);
    clearTimeout(liveTimer);
    liveTimer = setTimeout(
      () => {
        lastLiveSend = Date.now();
        gateway.sendPose({ ...values }).catch((e) => gatewayMessage.show(e.message, 'error'));
      },
      Math.max(0, wait),
    );
  }

  const onKey = (event) => {
    if (event.key === 'Escape') {
      event.preventDefault();
      estop();
    }
  };
  window.addEventListener('keydown', onKey);

  // --- simulated preview ---------------------------------------------------------------------------
  const placeholder = h(
    'p',
    { class: 'stage-placeholder' },
    'Set the sliders and press "Simulate exactly": the skin of that pose, coloured by how far it moved from the neutral face, appears here. With a succeeded `preview` job in this project, the face follows the sliders at once.',
  );
  const stage = h('div', { class: 'viewer-stage small', dataset: { testid: 'preview' } }, placeholder);
  const previewState = h(
    'span',
    { class: 'muted', role: 'status', 'aria-live': 'polite', dataset: { testid: 'preview-state', state: 'idle' } },
    '',
  );
  const instantState = h('p', { class: 'muted', dataset: { testid: 'instant-state', state: 'none' } }, '');
  let viewer = null;
  let stream = null;
  let live = null;
  let showing = 'none'; // what slot 0 holds: 'none', 'instant' (the reduced model) or 'exact' (a job's)
  const setPreviewState = (state, text) => {
    previewState.dataset.state = state;
    previewState.textContent = text;
  };
  const currentActuation = () => actuators.map((a) => values[a.name]);

  function ensureViewer() {
    if (viewer) return viewer;
    placeholder.remove();
    viewer = new Viewer(stage);
    // The page's viewer, as on the viewer page (tests read its state through it).
    app.viewer = viewer;
    return viewer;
  }

  /** The reduced model's face for the sliders' pose, drawn in the next frame. */
  function showInstant(eventTimeStamp) {
    if (!live) return;
    const actuation = currentActuation();
    if (showing !== 'instant') {
      // The line under "Simulate exactly" described the FEM surface this replaces.
      if (showing === 'exact') setPreviewState('idle', '');
      ensureViewer().setSurface(0, live.mesh(actuation), 'instant preview');
      viewer.setRange(0, Math.max(1, Math.ceil(Math.max(...live.displacement, 4))));
      showing = 'instant';
    } else {
      viewer.updatePositions(0, live.predict(actuation));
    }
    viewer.setField(0, live.displacement, { title: 'displacement (mm)', unit: 'mm', note: 'instant preview' });
    const { text } = live.describe(actuation);
    instantState.textContent = text;
    instantState.dataset.state = 'shown';
    if (eventTimeStamp !== undefined) live.timeFrame(eventTimeStamp);
  }

  /** The reduced model's face at the head's actual positions, beside the commanded one (slot 1). */
  function showActual() {
    const actual = live && actualBox.checked ? actuationOf(live.model.names, lastActual) : null;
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
    if (showing === 'instant') viewer.setField(1, live.actualDisplacement, { title: 'displacement (mm)', unit: 'mm' });
  }

  async function loadInstant() {
    try {
      live = await LivePreview.load(app.api, ctx.id, ctx.bundleFile ? ctx.bundleFile.id : null);
    } catch (error) {
      instantState.textContent = `instant preview unavailable: ${describeError(error)}`;
      instantState.dataset.state = 'failed';
      return;
    }
    if (!live || live.model.names.join() !== actuators.map((a) => a.name).join()) {
      live = null;
      instantState.textContent =
        'No instant preview: run a `preview` job on this bundle (Jobs page) and the face follows the sliders here.';
      return;
    }
    app.livePreview = live;
    showInstant();
    viewer.frame();
  }

  async function preview() {
    if (!ctx.bundleFile) return;
    const actuation = actuators.map((a) => values[a.name]);
    message.show('');
    try {
      const job = await app.api.createJob(ctx.id, 'simulate-pose', {
        bundle: ctx.bundleFile.id,
        poses: [{ name: 'preview', actuation }],
      });
      setPreviewState('running', `simulating (job #${job.id})…`);
      previewState.dataset.job = String(job.id);
      if (stream) stream.close();
      stream = openProgressStream(app.api.eventsUrl(job.id), {
        token: app.api.token,
        onEvent: (e) => {
          if (e.json && e.json.kind === 'progress')
            previewState.textContent = `simulating (job #${job.id}): ${e.json.data.stage} ${e.json.data.iteration ?? ''}`;
        },
      });
      await stream.done;
      const done = await app.api.readJob(job.id);
      if (done.state !== 'succeeded') {
        setPreviewState('failed', `job #${job.id} ${done.state}${done.error ? `: ${done.error}` : ''}`);
        return;
      }
      const artifacts = await app.api.listArtifacts(job.id);
      const surface = artifacts.find((a) => /\.ply$/i.test(a.name)) || artifacts.find((a) => /\.obj$/i.test(a.name));
      if (!surface) {
        setPreviewState('failed', `job #${job.id} left no surface`);
        return;
      }
      const mesh = decodeMesh(await app.api.artifactContent(surface.id));
      ensureViewer().setSurface(0, mesh, 'simulated');
      showing = 'exact';
      if (live && live.model.vertexCount === mesh.positions.length / 3) {
        // How far the instant preview of this pose is from the FEM's surface.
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
        setPreviewState(
          'done',
          `job #${job.id}: the FEM surface, coloured by its distance to the instant preview (mean ${formatNumber(mean)} mm, max ${formatNumber(max)} mm)`,
        );
        return;
      }
      const neutral = bundle.neutralPath && bundle.has(bundle.neutralPath) ? bundle.mesh(bundle.neutralPath) : null;
      if (neutral && neutral.positions.length === mesh.positions.length) {
        // How far the pose moves each point of the skin from the neutral face.
        const displacement = correspondenceDistance(mesh.positions, neutral.positions);
        viewer.setRange(0, Math.max(1, Math.ceil(displacement.reduce((a, b) => Math.max(a, b), 0))));
        viewer.setField(0, displacement, { title: 'displacement (mm)', unit: 'mm' });
      }
      viewer.frame();
      setPreviewState('done', `preview of job #${job.id}`);
    } catch (error) {
      message.show(describeError(error), 'error');
      setPreviewState('failed', '');
    }
  }

  app.main.append(
    h(
      'div',
      { class: 'actuation-page' },
      h(
        'section',
        { class: 'card' },
        h('h1', {}, 'Actuation'),
        h(
          'table',
          { class: 'actuators', dataset: { testid: 'actuators' } },
          h(
            'thead',
            {},
            h(
              'tr',
              {},
              ...['actuator', 'range', 'command', 'value', 'actual'].map((t) => h('th', { scope: 'col' }, t)),
            ),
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
                showInstant();
              },
            },
            'Rest pose',
          ),
          h(
            'button',
            { onclick: preview, disabled: !ctx.bundleFile, dataset: { testid: 'preview-pose' } },
            'Simulate exactly',
          ),
          previewState,
        ),
        message,
      ),
      h(
        'section',
        { class: 'card' },
        h('h2', {}, 'Head (hardware gateway)'),
        h(
          'div',
          { class: 'gateway-form' },
          h('label', { for: 'gateway-url' }, 'Gateway URL'),
          urlInput,
          h('label', { for: 'gateway-token' }, 'Token'),
          tokenInput,
        ),
        h('div', { class: 'row' }, h('button', { onclick: connect }, 'Connect'), connection),
        h(
          'div',
          { class: 'row' },
          h('button', { class: 'primary', onclick: send, dataset: { testid: 'send-to-head' } }, 'Send to head'),
          liveBox,
          h('label', { for: 'live-send' }, ' send while moving'),
          actualBox,
          h('label', { for: 'show-actual' }, ' preview the actual pose beside'),
          h('button', { onclick: reset }, 'Reset faults'),
          h(
            'button',
            { class: 'estop', onclick: estop, dataset: { testid: 'estop' }, 'aria-keyshortcuts': 'Escape' },
            'E-STOP (Esc)',
          ),
        ),
        gatewayMessage,
      ),
      h('section', { class: 'card' }, h('h2', {}, 'Preview'), instantState, stage),
    ),
  );
  if (localStorage.getItem(GATEWAY_URL_KEY)) connect();
  loadInstant();

  return () => {
    window.removeEventListener('keydown', onKey);
    clearInterval(statusTimer);
    clearTimeout(liveTimer);
    if (stream) stream.close();
    if (viewer) viewer.dispose();
    if (app.viewer === viewer) app.viewer = null;
    if (app.livePreview === live) app.livePreview = null;
  };
}
