/**
 * Viewer page: the project's surfaces in 3D — neutral, targets (expressions), uploaded scans and
 * simulated results — coloured by the matching error against a reference on the paper's scale
 * (0–4 mm, adjustable) or by a field the result carries (e.g. the inner-surface thickness), side by
 * side with linked cameras or overlaid, with the values of the vertex under the pointer.
 *
 * Errors are signed (positive where the surface lies outside the reference, as the engine signs
 * `error_mm`). The default scale shows their size, as the paper does; the signed scale shows the side
 * too (blue inside, white on, red outside). The hover readout and the picked vertex always give the
 * signed value, whichever scale colours the surface.
 */
import { correspondenceDistance, signedCorrespondenceDistance } from '../bundle.js';
import { decodeMesh } from '../mesh.js';
import { DEFAULT_ERROR_RANGE_MM, DEFAULT_SIGNED_LIMIT_MM } from '../colors.js';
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
  const bundle = await ctx.bundle().catch((error) => {
    message.show(`Bundle not readable: ${error.message}`, 'error');
    return null;
  });

  // Every surface the project can show, by key; meshes are decoded on first use and kept.
  /** @type {Map<string, {label: string, pose: string|null, load: () => Promise<any>}>} */
  const sources = new Map();
  const cache = new Map();
  if (bundle && bundle.neutralPath && bundle.has(bundle.neutralPath)) {
    sources.set('bundle:neutral', {
      label: `neutral (${bundle.neutralPath})`,
      pose: null,
      load: async () => bundle.mesh(bundle.neutralPath),
    });
  }
  const innerPath = bundle && bundle.project.skin && bundle.project.skin.inner;
  if (innerPath && bundle.has(innerPath)) {
    sources.set('bundle:inner', {
      label: `inner surface / head (${innerPath})`,
      pose: null,
      load: async () => bundle.mesh(innerPath),
    });
  }
  for (const t of bundle ? bundle.targets : []) {
    if (bundle.has(t.mesh))
      sources.set(`target:${t.name}`, {
        label: `target: ${t.name}`,
        pose: t.name,
        load: async () => bundle.mesh(t.mesh),
      });
  }
  for (const f of ctx.filesOf('scan')) {
    sources.set(`scan:${f.id}`, {
      label: `scan #${f.id}: ${f.name}`,
      pose: null,
      load: async () => decodeMesh(await app.api.fileContent(f.id)),
    });
  }
  const poseNames = bundle ? bundle.targets.map((t) => t.name) : [];
  const jobs = await app.api.listJobs(ctx.id).catch(() => []);
  for (const job of jobs.filter((j) => j.state === 'succeeded').slice(0, 20)) {
    const artifacts = await app.api.listArtifacts(job.id).catch(() => []);
    for (const a of artifacts.filter((x) => MESH_EXTENSIONS.test(x.name))) {
      const pose = poseOf(a.name, job, poseNames);
      sources.set(`artifact:${a.id}`, {
        label: `job #${job.id} ${job.kind}: ${a.name}`,
        pose,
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
  const poseSelect = h(
    'select',
    { id: 'pose' },
    h('option', { value: '' }, '—'),
    ...poseNames.map((p) => h('option', { value: p }, p)),
  );
  const fieldSelect = h('select', { id: 'field' });
  const scaleSelect = h(
    'select',
    { id: 'scale-mode', 'aria-describedby': 'scale-hint' },
    h('option', { value: 'magnitude' }, 'size |error| (paper)'),
    h('option', { value: 'signed' }, 'signed: − inside, + outside'),
  );
  const scaleHint = h('p', { id: 'scale-hint', class: 'hint' }, '');
  const minInput = h('input', {
    id: 'range-min',
    type: 'number',
    step: 0.1,
    value: DEFAULT_ERROR_RANGE_MM.min,
    size: 5,
  });
  const maxInput = h('input', {
    id: 'range-max',
    type: 'number',
    step: 0.1,
    value: DEFAULT_ERROR_RANGE_MM.max,
    size: 5,
  });
  const rangeMessage = messageBox('range-message');
  const layoutSelect = h(
    'select',
    { id: 'layout' },
    h('option', { value: 'single' }, 'single'),
    h('option', { value: 'side-by-side' }, 'side by side (linked cameras)'),
    h('option', { value: 'overlay' }, 'overlay (right as wireframe)'),
  );
  const litBox = h('input', { id: 'lit', type: 'checkbox', checked: true });
  const stats = h('p', { class: 'muted', dataset: { testid: 'field-stats' } });
  const picked = h('dl', { class: 'facts compact', dataset: { testid: 'picked' } });
  const hover = h('div', { class: 'hover-tip', hidden: true });
  const stage = h('div', { class: 'viewer-stage', dataset: { testid: 'viewer' } });
  stage.append(hover);

  const label = (forId, text, control) => h('div', { class: 'control' }, h('label', { for: forId }, text), control);
  app.main.append(
    h(
      'div',
      { class: 'viewer-page' },
      h(
        'aside',
        { class: 'card viewer-controls', 'aria-label': 'Viewer controls' },
        h('h1', {}, 'Viewer'),
        label('pose', 'Expression (pose)', poseSelect),
        label('left-surface', 'Left / main surface', leftSelect),
        label('right-surface', 'Right surface', rightSelect),
        label('reference-surface', 'Reference (error against)', referenceSelect),
        label('field', 'Colour by', fieldSelect),
        h(
          'fieldset',
          {},
          h('legend', {}, 'Scale'),
          label('scale-mode', 'Error shown as', scaleSelect),
          h('div', { class: 'range-row' }, label('range-min', 'from', minInput), label('range-max', 'to', maxInput)),
          scaleHint,
          rangeMessage,
        ),
        label('layout', 'Layout', layoutSelect),
        h('div', { class: 'control' }, litBox, h('label', { for: 'lit' }, ' shaded')),
        stats,
        message,
        h('h2', {}, 'Picked vertex'),
        picked,
        h(
          'p',
          { class: 'hint' },
          'Click a vertex to pick it. Focus the view (Tab) and use the arrow keys to rotate, + / − to zoom, 0 to reset.',
        ),
      ),
      stage,
    ),
  );

  const viewer = new Viewer(stage);
  app.viewer = viewer;
  let fields = [null, null];
  // The field's own values per slot (signed for errors), beside the ones that colour it.
  let raw = [null, null];
  let rawSigned = false;

  /** The raw field value under a hit, interpolated as the colours are; null without a field. */
  const rawAt = (hit) => {
    const values = raw[hit.slot];
    return values ? hit.face.reduce((sum, k, c) => sum + hit.barycentric[c] * values[k], 0) : null;
  };
  const side = (value) =>
    value > 0 ? 'outside the reference' : value < 0 ? 'inside the reference' : 'on the reference';

  viewer.onHover = (hit) => {
    if (!hit) {
      hover.hidden = true;
      return;
    }
    hover.hidden = false;
    const value = rawAt(hit);
    hover.dataset.vertex = String(hit.vertex);
    hover.dataset.value = value === null ? '' : String(value);
    if (value === null) hover.textContent = `vertex ${hit.vertex}`;
    else if (rawSigned)
      hover.textContent = `vertex ${hit.vertex}: ${signedNumber(value)} ${viewer.fieldUnit} (${side(value)})`;
    else hover.textContent = `vertex ${hit.vertex}: ${formatNumber(value)} ${viewer.fieldUnit}`;
  };
  viewer.onPick = (hit) => showPicked(hit);

  async function showPicked(hit) {
    if (!hit) {
      picked.replaceChildren(h('dd', {}, 'nothing under the pointer'));
      return;
    }
    const rows = [
      ['surface', hit.label],
      ['vertex', String(hit.vertex)],
    ];
    const left = await mesh(leftSelect.value);
    const reference = await mesh(referenceSelect.value);
    const p = (m) => (m ? [0, 1, 2].map((k) => m.positions[3 * hit.vertex + k].toFixed(2)).join(', ') : null);
    if (left) rows.push(['position (mm)', p(left)]);
    if (reference && reference.positions.length === left.positions.length) rows.push(['reference (mm)', p(reference)]);
    if (hit.vertexValue !== null)
      rows.push([
        fieldSelect.selectedOptions[0]?.textContent || 'value',
        `${formatNumber(hit.vertexValue)} ${viewer.fieldUnit}`,
      ]);
    if (rawSigned && raw[hit.slot])
      rows.push([
        'signed error (mm)',
        `${signedNumber(raw[hit.slot][hit.vertex])} (${side(raw[hit.slot][hit.vertex])})`,
      ]);
    const current = fields[hit.slot];
    if (current)
      for (const [name, values] of Object.entries(current)) rows.push([name, formatNumber(values[hit.vertex])]);
    picked.replaceChildren(...rows.flatMap(([k, v]) => [h('dt', {}, k), h('dd', { dataset: { key: k } }, v)]));
  }

  /** Field choices: the error against the reference (when in correspondence) and the left surface's own fields. */
  function fillFields(left, reference, inner) {
    const previous = fieldSelect.value;
    const choices = [['', 'nothing (plain surface)']];
    if (reference && left && reference.positions.length === left.positions.length)
      choices.push([ERROR_FIELD, 'error against the reference']);
    // Only the rest shape has the bundle's thickness: a deformed surface has moved off its inner side.
    if (inner && left && leftSelect.value === 'bundle:neutral' && inner.positions.length === left.positions.length)
      choices.push([THICKNESS_FIELD, 'skin thickness to the inner surface (mm)']);
    for (const name of Object.keys(left ? left.fields : {})) {
      choices.push([
        name,
        name.includes('thickness') ? `${name} (thickness map)` : isErrorField(name) ? `${name} (signed error)` : name,
      ]);
    }
    fieldSelect.replaceChildren(...choices.map(([v, t]) => h('option', { value: v }, t)));
    const keys = choices.map(([v]) => v);
    fieldSelect.value =
      keys.includes(previous) && previous
        ? previous
        : keys.includes(ERROR_FIELD)
          ? ERROR_FIELD
          : keys[keys.length > 1 ? 1 : 0];
  }

  /** A field's own values on a surface: signed for errors (+ outside the reference), null when absent. */
  function rawFor(m, reference, field, inner) {
    if (!m || !field) return null;
    // The bundle's inner surface shares the outer one's vertices (offset along the normals), so the
    // distance vertex by vertex is the skin's thickness there.
    if (field === THICKNESS_FIELD)
      return inner && inner.positions.length === m.positions.length
        ? correspondenceDistance(m.positions, inner.positions)
        : null;
    if (field === ERROR_FIELD) {
      return reference && reference.positions.length === m.positions.length
        ? signedCorrespondenceDistance(m.positions, reference.positions, m.indices)
        : null;
    }
    return m.fields[field] || null;
  }

  /** What colours the surface: an error's size on the paper's scale, or the signed value. */
  function colourValues(values, field) {
    if (!values || !isErrorField(field) || scaleSelect.value === 'signed') return values;
    return Float32Array.from(values, Math.abs);
  }

  let firstShow = true;
  let lastScale = `${ERROR_FIELD}|false`;
  async function show() {
    message.show('');
    try {
      const [left, right, reference, inner] = await Promise.all([
        mesh(leftSelect.value),
        mesh(rightSelect.value),
        mesh(referenceSelect.value),
        mesh(sources.has('bundle:inner') ? 'bundle:inner' : null),
      ]);
      if (!left) {
        message.show('This project has no surface to show yet: upload a bundle or a scan.', 'info');
        return;
      }
      fillFields(left, reference, inner);
      const field = fieldSelect.value;
      viewer.setSurface(0, left, sources.get(leftSelect.value).label);
      if (right) viewer.setSurface(1, right, sources.get(rightSelect.value).label);
      else viewer.clearSlot(1);
      const leftRaw = rawFor(left, reference, field, inner);
      // The reference itself stays plain: its error against itself says nothing.
      const rightRaw =
        right && rightSelect.value !== referenceSelect.value ? rawFor(right, reference, field, inner) : null;
      fields = [left.fields, right ? right.fields : null];
      raw = [leftRaw, rightRaw];
      const errorField = isErrorField(field);
      rawSigned = errorField && Boolean(leftRaw);
      // Only errors have a side; other fields (thickness) are shown as they are.
      scaleSelect.disabled = !errorField;
      if (!errorField) scaleSelect.value = 'magnitude';
      const signed = errorField && scaleSelect.value === 'signed';
      const leftValues = colourValues(leftRaw, field);
      const rightValues = colourValues(rightRaw, field);
      const unit = 'mm';
      const title = errorField
        ? signed
          ? 'signed error (mm)'
          : 'error (mm)'
        : field === THICKNESS_FIELD
          ? 'thickness (mm)'
          : field
            ? `${field.replace(/_mm$/, '').replace(/_/g, ' ')} (mm)`
            : '';
      const note = signed ? '+ outside the reference\n− inside' : '';
      const scaleKey = `${field}|${signed}`;
      if (scaleKey !== lastScale && leftValues) {
        // Errors use the paper's scale (or its signed twin); other fields (thickness spans far more
        // than 4 mm) their own range.
        if (signed) setSignedInputs(DEFAULT_SIGNED_LIMIT_MM);
        else if (errorField) {
          minInput.value = String(DEFAULT_ERROR_RANGE_MM.min);
          maxInput.value = String(DEFAULT_ERROR_RANGE_MM.max);
        } else {
          const { min, max } = fieldStats(leftValues) || { min: 0, max: 1 };
          setRangeInputs(min, max);
        }
      }
      lastScale = scaleKey;
      minInput.disabled = signed;
      scaleHint.textContent = signed ? 'Symmetric about 0 mm: "to" sets both ends; white is on the reference.' : '';
      applyRange();
      viewer.setField(0, leftValues, { title, unit, note });
      if (right) viewer.setField(1, rightValues, { title, unit, note });
      viewer.setLayout(right ? layoutSelect.value : 'single');
      layoutSelect.disabled = !right;
      // Statistics are of the error's size (the paper's mean/max), whichever scale colours it.
      const summary = leftRaw ? fieldStats(errorField ? Float32Array.from(leftRaw, Math.abs) : leftRaw) : null;
      const signedSummary = rawSigned ? fieldStats(leftRaw) : null;
      stats.textContent = summary
        ? `mean ${formatNumber(summary.mean)} mm, 95th percentile ${formatNumber(summary.p95)} mm, max ${formatNumber(summary.max)} mm over ${summary.count} vertices`
        : '';
      if (signedSummary)
        stats.textContent += `; signed from ${signedNumber(signedSummary.min)} to ${signedNumber(signedSummary.max)} mm`;
      Object.assign(
        stats.dataset,
        summary
          ? {
              mean: String(summary.mean),
              min: String(summary.min),
              max: String(summary.max),
              count: String(summary.count),
            }
          : { mean: '', min: '', max: '', count: '0' },
      );
      Object.assign(
        stats.dataset,
        signedSummary
          ? { signedMin: String(signedSummary.min), signedMax: String(signedSummary.max) }
          : { signedMin: '', signedMax: '' },
      );
      if (firstShow) {
        viewer.frame();
        firstShow = false;
      }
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

  /** The signed scale's inputs: "to" is the limit, "from" follows it (read-only). */
  function setSignedInputs(limit) {
    maxInput.value = String(limit);
    minInput.value = String(-limit);
  }

  function applyRange() {
    const signed = scaleSelect.value === 'signed' && !scaleSelect.disabled;
    if (signed) minInput.value = String(-Number(maxInput.value));
    const min = Number(minInput.value);
    const max = Number(maxInput.value);
    if (!Number.isFinite(min) || !Number.isFinite(max) || !(max > min)) {
      rangeMessage.show(
        signed ? 'The signed scale needs a limit above 0 mm.' : 'The scale needs "from" below "to".',
        'error',
      );
      return;
    }
    rangeMessage.show('');
    viewer.setRange(min, max, { signed });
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
    if (pose) {
      poseSelect.value = pose;
      choosePose(pose);
    }
    leftSelect.value = key;
  } else if (params.get('file') && sources.has(`scan:${params.get('file')}`)) {
    leftSelect.value = `scan:${params.get('file')}`;
    rightSelect.value = '';
    referenceSelect.value = '';
  } else if (poseNames.length) {
    poseSelect.value = poseNames[0];
    choosePose(poseNames[0]);
  }

  poseSelect.addEventListener('change', () => {
    choosePose(poseSelect.value);
    show();
  });
  for (const select of [leftSelect, rightSelect, referenceSelect, fieldSelect, layoutSelect, scaleSelect])
    select.addEventListener('change', () => show());
  for (const input of [minInput, maxInput]) input.addEventListener('input', () => applyRange());
  litBox.addEventListener('change', () => viewer.setLit(litBox.checked));
  await show();
  return () => {
    viewer.dispose();
    if (app.viewer === viewer) app.viewer = null;
  };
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

/** A signed number as the colour bar writes it: "+1.2", "0", "-0.5". */
function signedNumber(value) {
  const text = formatNumber(value);
  return value > 0 && !text.startsWith('+') ? `+${text}` : text;
}

/** Mean, 95th percentile and max of a field's finite values. */
function fieldStats(values) {
  const finite = Array.from(values)
    .filter(Number.isFinite)
    .sort((a, b) => a - b);
  if (!finite.length) return null;
  const mean = finite.reduce((a, b) => a + b, 0) / finite.length;
  const p95 = finite[Math.min(finite.length - 1, Math.floor(0.95 * finite.length))];
  return { mean, p95, min: finite[0], max: finite[finite.length - 1], count: finite.length };
}
