/**
 * Viewer page: the project's surfaces in 3D — neutral, targets (expressions), uploaded scans and
 * simulated results — coloured by the matching error against a reference on the paper's scale
 * (0–4 mm, adjustable) or by a field the result carries (e.g. the inner-surface thickness), side by
 * side with linked cameras or overlaid, with the values of the vertex under the pointer.
 */
import { correspondenceDistance } from '../bundle.js';
import { decodeMesh } from '../mesh.js';
import { DEFAULT_ERROR_RANGE_MM } from '../colors.js';
import { Viewer } from '../viewer/Viewer.js';
import { describeError, formatNumber, h, messageBox } from '../ui.js';

export const name = 'viewer';

const MESH_EXTENSIONS = /\.(ply|obj)$/i;
const ERROR_FIELD = '__error__';
const THICKNESS_FIELD = '__thickness__';

export async function render(app, [projectId, query]) {
  const ctx = await app.projectContext(Number(projectId));
  app.frame(ctx, 'viewer');
  const params = new URLSearchParams(query || '');
  const message = messageBox('viewer-message');
  const bundle = await ctx.bundle().catch((error) => { message.show(`Bundle not readable: ${error.message}`, 'error'); return null; });

  // Every surface the project can show, by key; meshes are decoded on first use and kept.
  /** @type {Map<string, {label: string, pose: string|null, load: () => Promise<any>}>} */
  const sources = new Map();
  const cache = new Map();
  if (bundle && bundle.neutralPath && bundle.has(bundle.neutralPath)) {
    sources.set('bundle:neutral', { label: `neutral (${bundle.neutralPath})`, pose: null, load: async () => bundle.mesh(bundle.neutralPath) });
  }
  const innerPath = bundle && bundle.project.skin && bundle.project.skin.inner;
  if (innerPath && bundle.has(innerPath)) {
    sources.set('bundle:inner', { label: `inner surface / head (${innerPath})`, pose: null, load: async () => bundle.mesh(innerPath) });
  }
  for (const t of bundle ? bundle.targets : []) {
    if (bundle.has(t.mesh)) sources.set(`target:${t.name}`, { label: `target: ${t.name}`, pose: t.name, load: async () => bundle.mesh(t.mesh) });
  }
  for (const f of ctx.filesOf('scan')) {
    sources.set(`scan:${f.id}`, { label: `scan #${f.id}: ${f.name}`, pose: null, load: async () => decodeMesh(await app.api.fileContent(f.id)) });
  }
  const poseNames = bundle ? bundle.targets.map((t) => t.name) : [];
  const jobs = await app.api.listJobs(ctx.id).catch(() => []);
  for (const job of jobs.filter((j) => j.state === 'succeeded').slice(0, 20)) {
    const artifacts = await app.api.listArtifacts(job.id).catch(() => []);
    for (const a of artifacts.filter((x) => MESH_EXTENSIONS.test(x.name))) {
      const pose = poseOf(a.name, job, poseNames);
      sources.set(`artifact:${a.id}`, {
        label: `job #${job.id} ${job.kind}: ${a.name}`, pose,
        load: async () => decodeMesh(await app.api.artifactContent(a.id)),
      });
    }
  }

  async function mesh(key) {
    if (!key || !sources.has(key)) return null;
    if (!cache.has(key)) cache.set(key, await sources.get(key).load());
    return cache.get(key);
  }

  const options = (withNone) => [
    ...(withNone ? [h('option', { value: '' }, '— none —')] : []),
    ...[...sources].map(([key, s]) => h('option', { value: key }, s.label)),
  ];
  const leftSelect = h('select', { id: 'left-surface' }, ...options(false));
  const rightSelect = h('select', { id: 'right-surface' }, ...options(true));
  const referenceSelect = h('select', { id: 'reference-surface' }, ...options(true));
  const poseSelect = h('select', { id: 'pose' }, h('option', { value: '' }, '—'), ...poseNames.map((p) => h('option', { value: p }, p)));
  const fieldSelect = h('select', { id: 'field' });
  const minInput = h('input', { id: 'range-min', type: 'number', step: 0.1, value: DEFAULT_ERROR_RANGE_MM.min, size: 5 });
  const maxInput = h('input', { id: 'range-max', type: 'number', step: 0.1, value: DEFAULT_ERROR_RANGE_MM.max, size: 5 });
  const rangeMessage = messageBox('range-message');
  const layoutSelect = h('select', { id: 'layout' },
    h('option', { value: 'single' }, 'single'), h('option', { value: 'side-by-side' }, 'side by side (linked cameras)'), h('option', { value: 'overlay' }, 'overlay (right as wireframe)'));
  const litBox = h('input', { id: 'lit', type: 'checkbox', checked: true });
  const stats = h('p', { class: 'muted', dataset: { testid: 'field-stats' } });
  const picked = h('dl', { class: 'facts compact', dataset: { testid: 'picked' } });
  const hover = h('div', { class: 'hover-tip', hidden: true });
  const stage = h('div', { class: 'viewer-stage', dataset: { testid: 'viewer' } });
  stage.append(hover);

  const label = (forId, text, control) => h('div', { class: 'control' }, h('label', { for: forId }, text), control);
  app.main.append(h('div', { class: 'viewer-page' },
    h('aside', { class: 'card viewer-controls', 'aria-label': 'Viewer controls' },
      h('h1', {}, 'Viewer'),
      label('pose', 'Expression (pose)', poseSelect),
      label('left-surface', 'Left / main surface', leftSelect),
      label('right-surface', 'Right surface', rightSelect),
      label('reference-surface', 'Reference (error against)', referenceSelect),
      label('field', 'Colour by', fieldSelect),
      h('fieldset', {}, h('legend', {}, 'Scale'), label('range-min', 'from', minInput), label('range-max', 'to', maxInput), rangeMessage),
      label('layout', 'Layout', layoutSelect),
      h('div', { class: 'control' }, litBox, h('label', { for: 'lit' }, ' shaded')),
      stats, message,
      h('h2', {}, 'Picked vertex'), picked,
      h('p', { class: 'hint' }, 'Click a vertex to pick it. Focus the view (Tab) and use the arrow keys to rotate, + / − to zoom, 0 to reset.')),
    stage));

  const viewer = new Viewer(stage);
  app.viewer = viewer;
  let fields = [null, null];

  viewer.onHover = (hit) => {
    if (!hit) { hover.hidden = true; return; }
    hover.hidden = false;
    hover.textContent = `vertex ${hit.vertex}${hit.value !== null ? `: ${formatNumber(hit.value)} ${viewer.fieldUnit}` : ''}`;
  };
  viewer.onPick = (hit) => showPicked(hit);

  async function showPicked(hit) {
    if (!hit) { picked.replaceChildren(h('dd', {}, 'nothing under the pointer')); return; }
    const rows = [['surface', hit.label], ['vertex', String(hit.vertex)]];
    const left = await mesh(leftSelect.value);
    const reference = await mesh(referenceSelect.value);
    const p = (m) => (m ? [0, 1, 2].map((k) => m.positions[3 * hit.vertex + k].toFixed(2)).join(', ') : null);
    if (left) rows.push(['position (mm)', p(left)]);
    if (reference && reference.positions.length === left.positions.length) rows.push(['reference (mm)', p(reference)]);
    if (hit.vertexValue !== null) rows.push([fieldSelect.selectedOptions[0]?.textContent || 'value', `${formatNumber(hit.vertexValue)} ${viewer.fieldUnit}`]);
    const current = fields[hit.slot];
    if (current) for (const [name, values] of Object.entries(current)) rows.push([name, formatNumber(values[hit.vertex])]);
    picked.replaceChildren(...rows.flatMap(([k, v]) => [h('dt', {}, k), h('dd', { dataset: { key: k } }, v)]));
  }

  /** Field choices: the error against the reference (when in correspondence) and the left surface's own fields. */
  function fillFields(left, reference, inner) {
    const previous = fieldSelect.value;
    const choices = [['', 'nothing (plain surface)']];
    if (reference && left && reference.positions.length === left.positions.length) choices.push([ERROR_FIELD, 'error against the reference (mm)']);
    // Only the rest shape has the bundle's thickness: a deformed surface has moved off its inner side.
    if (inner && left && leftSelect.value === 'bundle:neutral' && inner.positions.length === left.positions.length) choices.push([THICKNESS_FIELD, 'skin thickness to the inner surface (mm)']);
    for (const name of Object.keys(left ? left.fields : {})) {
      choices.push([name, name.includes('thickness') ? `${name} (thickness map)` : isErrorField(name) ? `${name} (magnitude)` : name]);
    }
    fieldSelect.replaceChildren(...choices.map(([v, t]) => h('option', { value: v }, t)));
    const keys = choices.map(([v]) => v);
    fieldSelect.value = keys.includes(previous) && previous ? previous : keys.includes(ERROR_FIELD) ? ERROR_FIELD : keys[keys.length > 1 ? 1 : 0];
  }

  function valuesFor(m, reference, field, inner) {
    if (!m || !field) return null;
    // The bundle's inner surface shares the outer one's vertices (offset along the normals), so the
    // distance vertex by vertex is the skin's thickness there.
    if (field === THICKNESS_FIELD) return inner && inner.positions.length === m.positions.length ? correspondenceDistance(m.positions, inner.positions) : null;
    if (field === ERROR_FIELD) return reference && reference.positions.length === m.positions.length ? correspondenceDistance(m.positions, reference.positions) : null;
    const values = m.fields[field];
    if (!values) return null;
    // Engines write signed errors (along the normal); the paper's scale shows their size.
    return isErrorField(field) ? Float32Array.from(values, Math.abs) : values;
  }

  let firstShow = true;
  let lastField = ERROR_FIELD;
  async function show() {
    message.show('');
    try {
      const [left, right, reference, inner] = await Promise.all([
        mesh(leftSelect.value), mesh(rightSelect.value), mesh(referenceSelect.value), mesh(sources.has('bundle:inner') ? 'bundle:inner' : null)]);
      if (!left) { message.show('This project has no surface to show yet: upload a bundle or a scan.', 'info'); return; }
      fillFields(left, reference, inner);
      const field = fieldSelect.value;
      viewer.setSurface(0, left, sources.get(leftSelect.value).label);
      if (right) viewer.setSurface(1, right, sources.get(rightSelect.value).label); else viewer.clearSlot(1);
      const leftValues = valuesFor(left, reference, field, inner);
      // The reference itself stays plain: its error against itself says nothing.
      const rightValues = right && rightSelect.value !== referenceSelect.value ? valuesFor(right, reference, field, inner) : null;
      fields = [left.fields, right ? right.fields : null];
      const unit = 'mm';
      const title = isErrorField(field) ? 'error (mm)' : field === THICKNESS_FIELD ? 'thickness (mm)' : field ? `${field.replace(/_mm$/, '').replace(/_/g, ' ')} (mm)` : '';
      if (field !== lastField && leftValues) {
        // Errors use the paper's scale; other fields (thickness spans far more than 4 mm) their own range.
        if (isErrorField(field)) {
          minInput.value = String(DEFAULT_ERROR_RANGE_MM.min);
          maxInput.value = String(DEFAULT_ERROR_RANGE_MM.max);
        } else {
          const { min, max } = fieldStats(leftValues) || { min: 0, max: 1 };
          setRangeInputs(min, max);
        }
      }
      lastField = field;
      applyRange();
      viewer.setField(0, leftValues, { title, unit });
      if (right) viewer.setField(1, rightValues, { title, unit });
      viewer.setLayout(right ? layoutSelect.value : 'single');
      layoutSelect.disabled = !right;
      const summary = leftValues ? fieldStats(leftValues) : null;
      stats.textContent = summary ? `mean ${formatNumber(summary.mean)} mm, 95th percentile ${formatNumber(summary.p95)} mm, max ${formatNumber(summary.max)} mm over ${summary.count} vertices` : '';
      Object.assign(stats.dataset, summary
        ? { mean: String(summary.mean), min: String(summary.min), max: String(summary.max), count: String(summary.count) }
        : { mean: '', min: '', max: '', count: '0' });
      if (firstShow) { viewer.frame(); firstShow = false; }
    } catch (error) {
      message.show(describeError(error), 'error');
    }
  }

  /** A range around a field's values, rounded out to 0.1 mm (and never empty). */
  function setRangeInputs(min, max) {
    const low = Math.floor(min * 10) / 10;
    const high = Math.ceil(max * 10) / 10;
    minInput.value = String(low);
    maxInput.value = String(high > low ? high : low + 1);
  }

  function applyRange() {
    const min = Number(minInput.value);
    const max = Number(maxInput.value);
    if (!Number.isFinite(min) || !Number.isFinite(max) || !(max > min)) {
      rangeMessage.show('The scale needs "from" below "to".', 'error');
      return;
    }
    rangeMessage.show('');
    viewer.setRange(min, max);
  }

  function choosePose(pose) {
    if (!pose) return;
    const target = `target:${pose}`;
    const simulated = [...sources].filter(([k, s]) => k.startsWith('artifact:') && s.pose === pose).map(([k]) => k);
    referenceSelect.value = sources.has(target) ? target : '';
    if (simulated.length) {
      leftSelect.value = simulated[0];
      rightSelect.value = simulated[1] || (sources.has(target) ? target : '');
    } else {
      leftSelect.value = sources.has('bundle:neutral') ? 'bundle:neutral' : leftSelect.value;
      rightSelect.value = sources.has(target) ? target : '';
    }
  }

  // The page's starting state from its address: an artifact, a file, or the first expression.
  if (params.get('artifact') && sources.has(`artifact:${params.get('artifact')}`)) {
    const key = `artifact:${params.get('artifact')}`;
    const pose = sources.get(key).pose;
    if (pose) { poseSelect.value = pose; choosePose(pose); }
    leftSelect.value = key;
  } else if (params.get('file') && sources.has(`scan:${params.get('file')}`)) {
    leftSelect.value = `scan:${params.get('file')}`;
    rightSelect.value = '';
    referenceSelect.value = '';
  } else if (poseNames.length) {
    poseSelect.value = poseNames[0];
    choosePose(poseNames[0]);
  }

  poseSelect.addEventListener('change', () => { choosePose(poseSelect.value); show(); });
  for (const select of [leftSelect, rightSelect, referenceSelect, fieldSelect, layoutSelect]) select.addEventListener('change', () => show());
  for (const input of [minInput, maxInput]) input.addEventListener('input', () => applyRange());
  litBox.addEventListener('change', () => viewer.setLit(litBox.checked));
  await show();
  return () => { viewer.dispose(); if (app.viewer === viewer) app.viewer = null; };
}

/** The pose a result belongs to: its folder (`smile/surface.ply`), a pose name in it, or the job's only pose. */
function poseOf(artifactName, job, poseNames) {
  const folder = artifactName.includes('/') ? artifactName.split('/')[0] : null;
  if (folder && poseNames.includes(folder)) return folder;
  const named = poseNames.find((p) => artifactName.includes(p));
  if (named) return named;
  const poses = (job.params && (job.params.poses || job.params.targets)) || [];
  if (poses.length === 1) return typeof poses[0] === 'string' ? poses[0] : poses[0].target || poses[0].name || null;
  return folder;
}

/** Whether a field is a matching error (shown on the paper's 0-4 mm scale by default). */
function isErrorField(field) {
  return field === ERROR_FIELD || /error|distance/i.test(field || '');
}

/** Mean, 95th percentile and max of a field's finite values. */
function fieldStats(values) {
  const finite = Array.from(values).filter(Number.isFinite).sort((a, b) => a - b);
  if (!finite.length) return null;
  const mean = finite.reduce((a, b) => a + b, 0) / finite.length;
  const p95 = finite[Math.min(finite.length - 1, Math.floor(0.95 * finite.length))];
  return { mean, p95, min: finite[0], max: finite[finite.length - 1], count: finite.length };
}
