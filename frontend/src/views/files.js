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
  const uploads = h('ul', { class: 'uploads', dataset: { testid: 'uploads' }, 'aria-live': 'polite' });
  const table = h('tbody');
  const listMessage = messageBox('files-message');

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
  picker.addEventListener('change', () => {
    uploadAll([...picker.files]);
    picker.value = '';
  });

  function uploadAll(list) {
    for (const file of list) uploadOne(file);
  }

  async function uploadOne(file) {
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
    uploads.prepend(row);
    try {
      const stored = await app.api.upload(ctx.id, kind, file, storedName, (f) => {
        bar.value = f;
        if (f >= 1) verdict.textContent = 'validating…';
      });
      row.classList.add('ok');
      verdict.textContent = `stored as #${stored.id}${summary(stored) ? `: ${summary(stored)}` : ''}`;
      await refresh();
    } catch (error) {
      row.classList.add('failed');
      verdict.textContent = describeError(error);
      verdict.setAttribute('role', 'alert');
    }
  }

  async function refresh() {
    const files = await ctx.refreshFiles();
    table.replaceChildren(
      ...(files.length ? files.map(fileRow) : [h('tr', {}, h('td', { colSpan: 6, class: 'empty' }, 'No files yet.'))]),
    );
  }

  function fileRow(file) {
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
                await refresh();
              } catch (error) {
                listMessage.show(describeError(error), 'error');
              }
            },
          },
          'Delete',
        ),
      ),
    );
  }

  app.main.append(
    h(
      'section',
      { class: 'card' },
      h('h1', {}, `Files of ${ctx.name}`),
      h('div', { class: 'row' }, h('label', { for: 'upload-kind' }, 'Kind'), kindSelect),
      dropZone,
      picker,
      uploads,
    ),
    h(
      'section',
      { class: 'card' },
      h('h2', {}, 'Stored files'),
      listMessage,
      h(
        'table',
        { class: 'files', dataset: { testid: 'files-table' } },
        h(
          'thead',
          {},
          h('tr', {}, ...['id', 'name', 'kind', 'size', 'details', ''].map((t) => h('th', { scope: 'col' }, t))),
        ),
        table,
      ),
    ),
  );
  await refresh();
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
