/**
 * Job monitor: live progress (stage, iteration, ETA, steps) over the service's event stream, the
 * convergence plot, the log, cancel, and the results (artifacts) once the job ends.
 *
 * Past events come from the log endpoint first, then the stream continues after the last one, so a
 * page opened mid-run (from anywhere) shows the whole history and then goes live.
 */
import { openProgressStream } from '../stream.js';
import { ConvergencePlot } from '../plot.js';
import { describeError, formatBytes, formatDuration, formatNumber, formatTime, h, messageBox } from '../ui.js';

export const name = 'job';

const FINAL = new Set(['succeeded', 'failed', 'cancelled']);
const MESH_EXTENSIONS = /\.(ply|obj)$/i;

export async function render(app, [projectId, jobId]) {
  const ctx = await app.projectContext(Number(projectId));
  app.frame(ctx, 'jobs');
  let job = await app.api.readJob(Number(jobId));

  const field = (label, testid) => {
    const value = h('dd', { dataset: { testid } }, '–');
    return [h('dt', {}, label), value];
  };
  const [stateDt, stateDd] = field('state', 'job-state');
  const [stageDt, stageDd] = field('stage', 'job-stage');
  const [stepDt, stepDd] = field('step', 'job-step');
  const [iterDt, iterDd] = field('iteration', 'job-iteration');
  const [objDt, objDd] = field('objective', 'job-objective');
  const [errDt, errDd] = field('matching error mean / max', 'job-error');
  const [optDt, optDd] = field('optimality (projected gradient)', 'job-optimality');
  const [etaDt, etaDd] = field('ETA', 'job-eta');
  const [msgDt, msgDd] = field('message', 'job-progress-message');
  const bar = h('progress', { max: 1, value: 0, 'aria-label': 'Job progress', dataset: { testid: 'job-progress' } });
  const barText = h('span', { dataset: { testid: 'job-progress-text' } }, '');
  const updates = h('span', { class: 'muted', dataset: { testid: 'job-updates', count: '0', live: '0' } }, '');
  const canvas = h('canvas', {
    class: 'plot',
    'aria-label': 'Convergence plot: objective and matching error per iteration',
    role: 'img',
  });
  const plot = new ConvergencePlot(canvas);
  const log = h('ol', { class: 'log', dataset: { testid: 'job-log' }, 'aria-live': 'polite' });
  const message = messageBox('job-monitor-message');
  const artifacts = h('ul', { class: 'artifacts', dataset: { testid: 'artifacts' } });
  const cancel = h(
    'button',
    {
      class: 'danger',
      dataset: { testid: 'cancel-job' },
      onclick: async () => {
        try {
          job = await app.api.cancelJob(job.id);
          showJob();
          message.show('Cancel requested; running steps stop within seconds.', 'info');
        } catch (error) {
          message.show(describeError(error), 'error');
        }
      },
    },
    'Cancel job',
  );
  const connection = h('span', { class: 'muted', dataset: { testid: 'stream-state' } }, '');
  let updateCount = 0;
  let plotStep = null;

  function showJob() {
    stateDd.textContent = job.state;
    stateDd.className = `state ${job.state}`;
    cancel.disabled = FINAL.has(job.state) || job.state === 'cancelling';
    showProgress(job.progress || {}, job.steps_done, job.steps_total);
    if (job.error) message.show(job.error, 'error');
  }

  function showProgress(p, stepsDone, stepsTotal) {
    if (p.stage) stageDd.textContent = p.stage;
    if (p.step) stepDd.textContent = p.step;
    if (p.iteration !== undefined) iterDd.textContent = p.total ? `${p.iteration} / ${p.total}` : String(p.iteration);
    if (p.objective !== undefined && p.objective !== null) objDd.textContent = formatNumber(p.objective, 4);
    if (p.match_error_mean_mm !== undefined && p.match_error_mean_mm !== null) {
      errDd.textContent = `${formatNumber(p.match_error_mean_mm)} / ${formatNumber(p.match_error_max_mm)} mm`;
    }
    if (p.optimality !== undefined && p.optimality !== null) optDd.textContent = formatNumber(p.optimality, 3);
    if (p.message) msgDd.textContent = p.message;
    if (p.eta_s !== undefined) etaDd.textContent = FINAL.has(job.state) ? '–' : formatDuration(p.eta_s);
    // A fraction only where the job says how far it is: iterations of a known total, or finished steps
    // of several; otherwise the bar runs indeterminate rather than sitting at a made-up 0 %.
    let fraction = null;
    const within = p.total ? Math.min(1, (p.iteration || 0) / p.total) : 0;
    if (stepsTotal > 1 || (stepsTotal && p.total)) fraction = ((stepsDone || 0) + within) / stepsTotal;
    else if (p.total) fraction = within;
    if (job.state === 'succeeded') fraction = 1;
    if (fraction !== null) {
      bar.value = fraction;
      barText.textContent = `${Math.round(100 * fraction)} %`;
    } else {
      bar.removeAttribute('value');
      barText.textContent = FINAL.has(job.state) ? '' : 'working…';
    }
  }

  function addEvent(event) {
    if (event.kind === 'progress') {
      const d = event.data || {};
      updateCount += 1;
      updates.dataset.count = String(updateCount);
      updates.textContent = `${updateCount} progress updates`;
      showProgress(
        { ...d, step: event.step ?? d.step },
        d.steps_done ?? job.steps_done,
        d.steps_total ?? job.steps_total,
      );
      // One curve: the step that reported last (a fan-out job runs several at once).
      const step = event.step ?? '';
      if (plotStep !== step) {
        plotStep = step;
        plot.clear();
      }
      plot.add(d.iteration ?? updateCount, d.objective, d.match_error_mean_mm);
      plot.draw();
    } else if (event.kind === 'log') {
      const d = event.data || {};
      log.append(
        h(
          'li',
          { class: `log-${d.level || 'info'}` },
          h('time', {}, formatTime(event.at)),
          ' ',
          event.step ? `[${event.step}] ` : '',
          d.message || JSON.stringify(d),
        ),
      );
      log.scrollTop = log.scrollHeight;
    } else if (event.kind === 'state') {
      const d = event.data || {};
      if (d.state) {
        job.state = d.state;
        showJob();
      }
      log.append(h('li', { class: 'log-state' }, h('time', {}, formatTime(event.at)), ` state → ${d.state}`));
    }
  }

  async function showArtifacts() {
    const list = await app.api.listArtifacts(job.id);
    artifacts.replaceChildren(
      ...(list.length
        ? list.map((a) =>
            h(
              'li',
              {},
              h('button', { class: 'link', onclick: () => download(a) }, a.name),
              h('span', { class: 'muted' }, ` ${formatBytes(a.size_bytes)}`),
              ' ',
              MESH_EXTENSIONS.test(a.name)
                ? h(
                    'a',
                    {
                      href: `#/projects/${ctx.id}/viewer?artifact=${a.id}&job=${job.id}`,
                      dataset: { testid: 'open-in-viewer' },
                    },
                    'Open in viewer',
                  )
                : null,
            ),
          )
        : [
            h(
              'li',
              { class: 'empty' },
              FINAL.has(job.state) ? 'This job left no results.' : 'Results appear when the job ends.',
            ),
          ]),
    );
  }

  async function download(artifact) {
    const bytes = await app.api.artifactContent(artifact.id);
    const url = URL.createObjectURL(new Blob([bytes], { type: artifact.content_type }));
    const a = h('a', { href: url, download: artifact.name.replace(/\//g, '_') });
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 10000);
  }

  const params = h('pre', { class: 'params' }, JSON.stringify(job.params, null, 2));
  app.main.append(
    h(
      'section',
      { class: 'card' },
      h('h1', {}, `Job #${job.id}: ${job.kind}`),
      h('div', { class: 'row' }, bar, barText, updates, connection, cancel),
      h(
        'dl',
        { class: 'facts' },
        stateDt,
        stateDd,
        stageDt,
        stageDd,
        stepDt,
        stepDd,
        iterDt,
        iterDd,
        objDt,
        objDd,
        errDt,
        errDd,
        optDt,
        optDd,
        etaDt,
        etaDd,
        msgDt,
        msgDd,
      ),
      message,
      h('details', {}, h('summary', {}, 'Parameters'), params),
    ),
    h('section', { class: 'card' }, h('h2', {}, 'Convergence'), canvas),
    h('section', { class: 'card' }, h('h2', {}, 'Log'), log),
    h('section', { class: 'card' }, h('h2', {}, 'Results'), artifacts),
  );
  showJob();
  plot.draw();

  const past = await app.api.jobLog(job.id);
  for (const event of past) addEvent(event);
  const lastId = past.length ? past[past.length - 1].id : 0;
  await showArtifacts();

  let stream = null;
  if (!FINAL.has(job.state)) {
    const url = `${app.api.eventsUrl(job.id)}${lastId ? `?after=${lastId}` : ''}`;
    stream = openProgressStream(url, {
      token: app.api.token,
      onEvent: (e) => {
        if (!e.json || !e.json.kind) return;
        if (e.json.kind === 'progress') updates.dataset.live = String(Number(updates.dataset.live) + 1);
        addEvent(e.json);
      },
      onState: (s) => {
        connection.textContent = s === 'open' ? 'live' : s;
        connection.dataset.state = s;
      },
      onError: (error) => {
        connection.textContent = `reconnecting (${error.message})`;
      },
    });
    stream.done
      .then(async () => {
        job = await app.api.readJob(job.id);
        showJob();
        await showArtifacts();
      })
      .catch(() => {});
  }
  return () => {
    if (stream) stream.close();
  };
}
