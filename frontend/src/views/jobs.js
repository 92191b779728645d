/**
 * Jobs page: start a job with its parameters, and the history of the project's runs.
 *
 * The kinds come from the service (`GET /api/kinds`); a kind whose engine is not installed in this
 * build is shown but cannot be started. Parameters are JSON, prefilled from the project's files
 * (its bundle, its first target) and runs (an optimization starts from the latest actuation fit;
 * a mold is made from the latest optimized skin) so the common case is one click.
 */
import { describeError, formatDuration, formatTime, h, messageBox } from '../ui.js';

export const name = 'jobs';

const FINAL = new Set(['succeeded', 'failed', 'cancelled']);

/** The newest succeeded job of one of `kinds` among `jobs` (newest first, as the API lists them). */
function latestSucceeded(jobs, ...kinds) {
  return jobs.find((job) => job.state === 'succeeded' && kinds.includes(job.kind)) || null;
}

/**
 * A starting region for `refine`: the top quarter (+y) of the neutral surface's bounding box, padded by
 * 1 mm: the forehead of a face scanned upright. The user edits it to the region they want.
 */
export function upperQuarterBox(positions) {
  const lo = [Infinity, Infinity, Infinity];
  const hi = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < positions.length; i += 3) {
    for (let k = 0; k < 3; k += 1) {
      lo[k] = Math.min(lo[k], positions[i + k]);
      hi[k] = Math.max(hi[k], positions[i + k]);
    }
  }
  const round = (v) => Math.round(v * 10) / 10;
  return [[lo[0] - 1, hi[1] - (hi[1] - lo[1]) / 4, lo[2] - 1].map(round), [hi[0] + 1, hi[1] + 1, hi[2] + 1].map(round)];
}

function refineRegion(bundle) {
  try {
    return { box_mm: upperQuarterBox(bundle.mesh(bundle.neutralPath).positions) };
  } catch {
    return { box_mm: null }; // no readable neutral surface: the user gives the region
  }
}

/** Default parameters of each kind for this project (docs/api.md, Jobs); `jobs`: its runs, newest first. */
export function defaultParams(kind, ctx, bundle, jobs = []) {
  const bundleId = ctx.bundleFile ? ctx.bundleFile.id : null;
  const targets = bundle ? bundle.targets : [];
  const scans = ctx.filesOf('scan');
  const firstTarget = targets[0];
  switch (kind) {
    case 'simulate-pose': {
      const pose = firstTarget
        ? {
            name: firstTarget.name,
            target: firstTarget.name,
            ...(firstTarget.actuation ? { actuation: firstTarget.actuation } : {}),
          }
        : { name: 'rest', actuation: bundle ? bundle.actuators.map((a) => a.rest) : [] };
      if (firstTarget && !firstTarget.actuation && bundle) pose.actuation = bundle.actuators.map((a) => a.rest);
      return { bundle: bundleId, poses: [pose] };
    }
    case 'fit-actuation':
      return { bundle: bundleId, targets: firstTarget ? [firstTarget.name] : [] };
    case 'optimize': {
      // After "Actuation" (fit-actuation) comes "Thickness": at the fitted actuations, from their equilibria.
      const fit = latestSucceeded(jobs, 'fit-actuation');
      return fit
        ? { bundle: bundleId, method: 'adjoint', what: 'thickness', actuation_from: fit.id }
        : { bundle: bundleId, method: 'adjoint', what: 'both' };
    }
    case 'refine': {
      const optimized = latestSucceeded(jobs, 'optimize');
      const edge = bundle && bundle.project.skin && Number(bundle.project.skin.target_edge_mm);
      return {
        bundle: bundleId,
        source_job: optimized ? optimized.id : null,
        region: bundle ? refineRegion(bundle) : { box_mm: null },
        target_edge_mm: edge > 0 ? Math.round(edge * 5) / 10 : 2, // half the whole skin's edge
      };
    }
    case 'mesh':
      return { bundle: bundleId };
    case 'preview': {
      // The instant preview of the newest optimized skin (its thickness), else of the bundle's skin.
      const optimized = latestSucceeded(jobs, 'optimize');
      return { bundle: bundleId, ...(optimized ? { source_job: optimized.id } : {}), samples: 256, held_out: 50 };
    }
    case 'mold': {
      const optimized = latestSucceeded(jobs, 'optimize');
      return optimized ? { source_job: optimized.id, parts: 6 } : { bundle: bundleId, parts: 6 };
    }
    case 'errors':
      return { a: scans[0] ? scans[0].id : null, b: scans[1] ? scans[1].id : null, align: false };
    case 'fit-material':
      return { samples: ctx.filesOf('material').map((f) => f.id), test: 'auto' };
    case 'simulate':
      return { problem: (ctx.filesOf('problem')[0] || {}).id ?? null };
    default:
      return {};
  }
}

export async function render(app, [projectId]) {
  const ctx = await app.projectContext(Number(projectId));
  app.frame(ctx, 'jobs');
  const [kinds, bundle, initialJobs] = await Promise.all([
    app.api.listKinds(),
    ctx.bundle().catch(() => null),
    app.api.listJobs(ctx.id),
  ]);
  const kindSelect = h(
    'select',
    { id: 'job-kind', name: 'kind' },
    ...kinds.map((k) =>
      h(
        'option',
        {
          value: k.kind,
          disabled: !k.available,
          title: k.detail || k.engine,
        },
        k.available ? k.kind : `${k.kind} (not installed)`,
      ),
    ),
  );
  const params = h('textarea', {
    id: 'job-params',
    name: 'params',
    rows: 8,
    cols: 60,
    spellcheck: false,
    'aria-describedby': 'job-message',
  });
  const message = messageBox('job-message');
  message.id = 'job-message';
  const history = h('tbody', { dataset: { testid: 'job-history' } });

  const preferred = ['simulate-pose', 'fit-actuation', 'optimize', 'mesh'].find((k) =>
    kinds.some((x) => x.kind === k && x.available),
  );
  if (preferred) kindSelect.value = preferred;
  let latestJobs = initialJobs;
  const fill = () => {
    params.value = JSON.stringify(defaultParams(kindSelect.value, ctx, bundle, latestJobs), null, 2);
  };
  kindSelect.addEventListener('change', fill);
  fill();

  const form = h(
    'form',
    {
      class: 'card',
      onsubmit: async (event) => {
        event.preventDefault();
        let parsed;
        try {
          parsed = JSON.parse(params.value);
        } catch (error) {
          message.show(`Parameters are not valid JSON: ${error.message}`, 'error');
          params.focus();
          return;
        }
        try {
          const job = await app.api.createJob(ctx.id, kindSelect.value, parsed);
          location.hash = `#/projects/${ctx.id}/jobs/${job.id}`;
        } catch (error) {
          message.show(describeError(error), 'error');
        }
      },
    },
    h('h1', {}, 'Start a job'),
    h('div', { class: 'row' }, h('label', { for: 'job-kind' }, 'Kind'), kindSelect),
    h('label', { for: 'job-params' }, 'Parameters (JSON)'),
    params,
    message,
    h('button', { type: 'submit', class: 'primary' }, 'Start job'),
  );

  async function refresh() {
    const jobs = await app.api.listJobs(ctx.id);
    latestJobs = jobs;
    history.replaceChildren(
      ...(jobs.length
        ? jobs.map((job) =>
            h(
              'tr',
              { dataset: { jobId: String(job.id), state: job.state } },
              h('td', {}, h('a', { href: `#/projects/${ctx.id}/jobs/${job.id}` }, `#${job.id}`)),
              h('td', {}, job.kind),
              h('td', {}, h('span', { class: `state ${job.state}` }, job.state)),
              h('td', {}, `${job.steps_done}/${job.steps_total}`),
              h('td', {}, formatTime(job.created_at)),
              h(
                'td',
                {},
                job.started_at && job.finished_at
                  ? formatDuration((new Date(job.finished_at) - new Date(job.started_at)) / 1000)
                  : '–',
              ),
              h('td', { class: 'muted' }, job.error || ''),
            ),
          )
        : [h('tr', {}, h('td', { colSpan: 7, class: 'empty' }, 'No runs yet.'))]),
    );
    return jobs;
  }

  app.main.append(
    form,
    h(
      'section',
      { class: 'card' },
      h('h2', {}, 'History'),
      h(
        'table',
        {},
        h(
          'thead',
          {},
          h(
            'tr',
            {},
            ...['job', 'kind', 'state', 'steps', 'created', 'took', 'error'].map((t) => h('th', { scope: 'col' }, t)),
          ),
        ),
        history,
      ),
    ),
  );
  const jobs = await refresh();
  // Keep the history live while something runs.
  let timer = null;
  if (jobs.some((j) => !FINAL.has(j.state))) timer = setInterval(() => refresh().catch(() => {}), 2000);
  return () => clearInterval(timer);
}
