/**
 * Files page: upload scans, bundles, head calibration, material curves and simulation problems by drag
 * and drop (or a file picker), each with its progress bar and the service's verdict beside it; list
 * and delete the stored files.
 */
import { guessKind, safeFileName } from '../api.js';
import { describeError, formatBytes, formatTime, h, messageBox } from '../ui.js';

export const name = 'files';

const KINDS = [
  ['auto', 'from the file name'],
  ['scan', 'scan (neutral or expression: OBJ, PLY, STL)'],
  ['bundle', 'project bundle (ZIP)'],
  ['calibration', 'head calibration samples (CSV)'],
  ['material', 'material force–displacement curve (CSV)'],
  ['problem', 'simulation problem (ZIP of PROBLEM.json files and their meshes)'],
];

/** The drop zone: click, Enter or Space opens `picker`; dropped files go to `uploadAll`. */
function dropZoneFor(picker, uploadAll) {
  const dropZone = h(
    'div',
    {
      class: 'dropzone',
      tabIndex: 0,
      role: 'button',
      dataset: { testid: 'dropzone' },
      'aria-label': 'Drop files here, or press Enter to choose files',
      onclick: () => picker.click(),
      onkeydown: (event) => {
        if (event.key === 'Enter' || event.key === ' ') {
          event.preventDefault();
          picker.click();
        }
      },
      ondragover: (event) => {
        event.preventDefault();
        dropZone.classList.add('over');
      },
      ondragleave: () => dropZone.classList.remove('over'),
      ondrop: (event) => {
        event.preventDefault();
        dropZone.classList.remove('over');
        uploadAll([...event.dataTransfer.files]);
      },
    },
    h('strong', {}, 'Drop files here'),
    h('span', {}, ' or click / press Enter to choose'),
  );
  return dropZone;
}

/** Uploads one file with its progress bar and verdict in `page.uploads`, then refreshes the table. */
async function uploadOne(page, file) {
  const { app, ctx, kindSelect } = page;
  const kind = kindSelect.value === 'auto' ? guessKind(file.name) : kindSelect.value;
  const storedName = safeFileName(file.name);
  const bar = h('progress', { max: 1, value: 0, 'aria-label': `Upload of ${file.name}` });
  const verdict = h('span', { class: 'verdict' }, 'uploading…');
  const row = h(
    'li',
    { class: 'upload', dataset: { name: storedName } },
    h('span', { class: 'file-name' }, file.name),
    h('span', { class: 'muted' }, ` ${kind}, ${formatBytes(file.size)}`),
    bar,
    verdict,
  );
  page.uploads.prepend(row);
  try {
    const stored = await app.api.upload(ctx.id, kind, file, storedName, (f) => {
      bar.value = f;
      if (f >= 1) verdict.textContent = 'validating…';
    });
    row.classList.add('ok');
    verdict.textContent = `stored as #${stored.id}${summary(stored) ? `: ${summary(stored)}` : ''}`;
    await refreshFiles(page);
  } catch (error) {
    row.classList.add('failed');
    verdict.textContent = describeError(error);
    verdict.setAttribute('role', 'alert');
  }
}

async function refreshFiles(page) {
  const files = await page.ctx.refreshFiles();
  page.table.replaceChildren(
    ...(files.length
      ? files.map((file) => fileRow(page, file))
      : [h('tr', {}, h('td', { colSpan: 6, class: 'empty' }, 'No files yet.'))]),
  );
}

/** One row of the stored files: its details, a link to the viewer (scans, bundles) and Delete. */
function fileRow(page, file) {
  const { app, ctx } = page;
  const viewable = file.kind === 'scan' || file.kind === 'bundle';
  return h(
    'tr',
    { dataset: { fileId: String(file.id), kind: file.kind } },
    h('td', {}, `#${file.id}`),
    h('td', {}, file.name),
    h('td', {}, file.kind),
    h('td', {}, formatBytes(file.size_bytes)),
    h('td', { class: 'muted' }, summary(file), ' ', formatTime(file.created_at)),
    h(
      'td',
      { class: 'actions' },
      viewable ? h('a', { href: `#/projects/${ctx.id}/viewer?file=${file.id}` }, 'View') : null,
      ' ',
      h(
        'button',
        {
          class: 'danger',
          'aria-label': `Delete ${file.name}`,
          onclick: async () => {
            if (!confirm(`Delete ${file.name}?`)) return;
            try {
              await app.api.deleteFile(file.id);
              await refreshFiles(page);
            } catch (error) {
              page.listMessage.show(describeError(error), 'error');
            }
          },
        },
        'Delete',
      ),
    ),
  );
}

function uploadSection(page, dropZone, picker) {
  return h(
    'section',
    { class: 'card' },
    h('h1', {}, `Files of ${page.ctx.name}`),
    h('div', { class: 'row' }, h('label', { for: 'upload-kind' }, 'Kind'), page.kindSelect),
    dropZone,
    picker,
    page.uploads,
  );
}

function storedFilesSection(page) {
  return h(
    'section',
    { class: 'card' },
    h('h2', {}, 'Stored files'),
    page.listMessage,
    h(
      'table',
      { class: 'files', dataset: { testid: 'files-table' } },
      h(
        'thead',
        {},
        h('tr', {}, ...['id', 'name', 'kind', 'size', 'details', ''].map((t) => h('th', { scope: 'col' }, t))),
      ),
      page.table,
    ),
  );
}

export async function render(app, [projectId]) {
  const ctx = await app.projectContext(Number(projectId));
  app.frame(ctx, 'files');
  const kindSelect = h(
    'select',
    { id: 'upload-kind', name: 'kind' },
    ...KINDS.map(([v, label]) => h('option', { value: v }, label)),
  );
  const picker = h('input', {
    id: 'upload-input',
    type: 'file',
    multiple: true,
    class: 'visually-hidden',
    dataset: { testid: 'upload-input' },
  });
  const page = {
    app,
    ctx,
    kindSelect,
    uploads: h('ul', { class: 'uploads', dataset: { testid: 'uploads' }, 'aria-live': 'polite' }),
    table: h('tbody'),
    listMessage: messageBox('files-message'),
  };
  const uploadAll = (list) => {
    for (const file of list) uploadOne(page, file);
  };
  const dropZone = dropZoneFor(picker, uploadAll);
  picker.addEventListener('change', () => {
    uploadAll([...picker.files]);
    picker.value = '';
  });

  app.main.append(uploadSection(page, dropZone, picker), storedFilesSection(page));
  await refreshFiles(page);
}

/** One line from a file's validation summary (`meta`). */
function summary(file) {
  const m = file.meta || {};
  if (m.vertices !== undefined) return `${m.vertices} vertices, ${m.faces} faces`;
  if (m.rows !== undefined) return `${m.rows} rows`;
  if (m.summary) {
    // A bundle: the engine's check summary (docs/api.md, Files).
    const b = m.summary;
    const parts = [];
    if (b.outer) parts.push(`${b.outer.vertices} vertices`);
    if (Array.isArray(b.targets)) parts.push(`${b.targets.length} targets`);
    if (Array.isArray(b.actuators)) parts.push(`${b.actuators.length} actuators`);
    if (b.skin && b.skin.thickness_min_mm !== undefined)
      parts.push(`skin ${b.skin.thickness_min_mm.toFixed(1)}–${b.skin.thickness_max_mm.toFixed(1)} mm thick`);
    return `bundle: ${parts.join(', ')}`;
  }
  if (m.files !== undefined) return `bundle: ${m.files} files`;
  if (Array.isArray(m.problems)) return `${m.problems.length} problems`;
  return '';
}
