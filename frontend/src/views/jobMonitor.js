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

/** The facts list's rows: key, label, data-testid. */
const FACTS = [
  ['state', 'state', 'job-state'],
  ['stage', 'stage', 'job-stage'],
  ['step', 'step', 'job-step'],
  ['iteration', 'iteration', 'job-iteration'],
  ['objective', 'objective', 'job-objective'],
  ['error', 'matching error mean / max', 'job-error'],
  ['optimality', 'optimality (projected gradient)', 'job-optimality'],
  ['eta', 'ETA', 'job-eta'],
  ['message', 'message', 'job-progress-message'],
];

/** Downloads an artifact through a temporary object URL. */
async function download(app, artifact) {
  const bytes = await app.api.artifactContent(artifact.id);
  const url = URL.createObjectURL(new Blob([bytes], { type: artifact.content_type }));
  const a = h('a', { href: url, download: artifact.name.replace(/\//g, '_') });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

/** The page of one job: its parts, and the job as last read or streamed (`this.job`). */
class JobMonitor {
  constructor(app, ctx, job) {
    this.app = app;
    this.ctx = ctx;
    this.job = job;
    this.updateCount = 0;
    this.plotStep = null;
    this.stream = null;
    this.dt = {};
    this.dd = {};
    for (const [key, label, testid] of FACTS) {
      this.dt[key] = h('dt', {}, label);
      this.dd[key] = h('dd', { dataset: { testid } }, '–');
    }
    this.bar = h('progress', { max: 1, value: 0, 'aria-label': 'Job progress', dataset: { testid: 'job-progress' } });
    this.barText = h('span', { dataset: { testid: 'job-progress-text' } }, '');
    this.updates = h('span', { class: 'muted', dataset: { testid: 'job-updates', count: '0', live: '0' } }, '');
    this.canvas = h('canvas', {
      class: 'plot',
      'aria-label': 'Convergence plot: objective and matching error per iteration',
      role: 'img',
    });
    this.plot = new ConvergencePlot(this.canvas);
    this.log = h('ol', { class: 'log', dataset: { testid: 'job-log' }, 'aria-live': 'polite' });
    this.message = messageBox('job-monitor-message');
    this.artifacts = h('ul', { class: 'artifacts', dataset: { testid: 'artifacts' } });
    this.cancel = h(
      'button',
      { class: 'danger', dataset: { testid: 'cancel-job' }, onclick: () => this.cancelJob() },
      'Cancel job',
    );
    this.connection = h('span', { class: 'muted', dataset: { testid: 'stream-state' } }, '');
  }

  async cancelJob() {
    try {
      this.job = await this.app.api.cancelJob(this.job.id);
      this.showJob();
      this.message.show('Cancel requested; running steps stop within seconds.', 'info');
    } catch (error) {
      this.message.show(describeError(error), 'error');
    }
  }

  showJob() {
    const { job, dd } = this;
    dd.state.textContent = job.state;
    dd.state.className = `state ${job.state}`;
    this.cancel.disabled = FINAL.has(job.state) || job.state === 'cancelling';
    this.showProgress(job.progress || {}, job.steps_done, job.steps_total);
    if (job.error) this.message.show(job.error, 'error');
  }

  showProgress(p, stepsDone, stepsTotal) {
    const { dd } = this;
    if (p.stage) dd.stage.textContent = p.stage;
    if (p.step) dd.step.textContent = p.step;
    if (p.iteration !== undefined)
      dd.iteration.textContent = p.total ? `${p.iteration} / ${p.total}` : String(p.iteration);
    if (p.objective !== undefined && p.objective !== null) dd.objective.textContent = formatNumber(p.objective, 4);
    if (p.match_error_mean_mm !== undefined && p.match_error_mean_mm !== null) {
      dd.error.textContent = `${formatNumber(p.match_error_mean_mm)} / ${formatNumber(p.match_error_max_mm)} mm`;
    }
    if (p.optimality !== undefined && p.optimality !== null) dd.optimality.textContent = formatNumber(p.optimality, 3);
    if (p.message) dd.message.textContent = p.message;
    if (p.eta_s !== undefined) dd.eta.textContent = FINAL.has(this.job.state) ? '–' : formatDuration(p.eta_s);
    this.showFraction(p, stepsDone, stepsTotal);
  }

  /**
   * A fraction only where the job says how far it is: iterations of a known total, or finished steps
   * of several; otherwise the bar runs indeterminate rather than sitting at a made-up 0 %.
   */
  showFraction(p, stepsDone, stepsTotal) {
    let fraction = null;
    const within = p.total ? Math.min(1, (p.iteration || 0) / p.total) : 0;
    if (stepsTotal > 1 || (stepsTotal && p.total)) fraction = ((stepsDone || 0) + within) / stepsTotal;
    else if (p.total) fraction = within;
    if (this.job.state === 'succeeded') fraction = 1;
    if (fraction !== null) {
      this.bar.value = fraction;
      this.barText.textContent = `${Math.round(100 * fraction)} %`;
    } else {
      this.bar.removeAttribute('value');
      this.barText.textContent = FINAL.has(this.job.state) ? '' : 'working…';
    }
  }

  addEvent(event) {
    if (event.kind === 'progress') this.addProgress(event);
    else if (event.kind === 'log') this.addLog(event);
    else if (event.kind === 'state') this.addState(event);
  }

  addProgress(event) {
    const d = event.data || {};
    this.updateCount += 1;
    this.updates.dataset.count = String(this.updateCount);
    this.updates.textContent = `${this.updateCount} progress updates`;
    this.showProgress(
      { ...d, step: event.step ?? d.step },
      d.steps_done ?? this.job.steps_done,
      d.steps_total ?? this.job.steps_total,
    );
    // One curve: the step that reported last (a fan-out job runs several at once).
    const step = event.step ?? '';
    if (this.plotStep !== step) {
      this.plotStep = step;
      this.plot.clear();
    }
    this.plot.add(d.iteration ?? this.updateCount, d.objective, d.match_error_mean_mm);
    this.plot.draw();
  }

  addLog(event) {
    const d = event.data || {};
    this.log.append(
      h(
        'li',
        { class: `log-${d.level || 'info'}` },
        h('time', {}, formatTime(event.at)),
        ' ',
        event.step ? `[${event.step}] ` : '',
        d.message || JSON.stringify(d),
      ),
    );
    this.log.scrollTop = this.log.scrollHeight;
  }

  addState(event) {
    const d = event.data || {};
    if (d.state) {
      this.job.state = d.state;
      this.showJob();
    }
    this.log.append(h('li', { class: 'log-state' }, h('time', {}, formatTime(event.at)), ` state → ${d.state}`));
  }

  async showArtifacts() {
    const list = await this.app.api.listArtifacts(this.job.id);
    this.artifacts.replaceChildren(
      ...(list.length
        ? list.map((a) => this.artifactItem(a))
        : [
            h(
              'li',
              { class: 'empty' },
              FINAL.has(this.job.state) ? 'This job left no results.' : 'Results appear when the job ends.',
            ),
          ]),
    );
  }

  artifactItem(a) {
    return h(
      'li',
      {},
      h('button', { class: 'link', onclick: () => download(this.app, a) }, a.name),
      h('span', { class: 'muted' }, ` ${formatBytes(a.size_bytes)}`),
      ' ',
      MESH_EXTENSIONS.test(a.name)
        ? h(
            'a',
            {
              href: `#/projects/${this.ctx.id}/viewer?artifact=${a.id}&job=${this.job.id}`,
              dataset: { testid: 'open-in-viewer' },
            },
            'Open in viewer',
          )
        : null,
    );
  }

  /** The page's sections: summary and facts, convergence, log, results. */
  sections() {
    const { job } = this;
    const params = h('pre', { class: 'params' }, JSON.stringify(job.params, null, 2));
    return [
      h(
        'section',
        { class: 'card' },
        h('h1', {}, `Job #${job.id}: ${job.kind}`),
        h('div', { class: 'row' }, this.bar, this.barText, this.updates, this.connection, this.cancel),
        h('dl', { class: 'facts' }, ...FACTS.flatMap(([key]) => [this.dt[key], this.dd[key]])),
        this.message,
        h('details', {}, h('summary', {}, 'Parameters'), params),
      ),
      h('section', { class: 'card' }, h('h2', {}, 'Convergence'), this.canvas),
      h('section', { class: 'card' }, h('h2', {}, 'Log'), this.log),
      h('section', { class: 'card' }, h('h2', {}, 'Results'), this.artifacts),
    ];
  }

  /** Follows the event stream after event `lastId` until the job ends, then reads it and its results. */
  follow(lastId) {
    const { app, updates, connection } = this;
    const url = `${app.api.eventsUrl(this.job.id)}${lastId ? `?after=${lastId}` : ''}`;
    this.stream = openProgressStream(url, {
      token: app.api.token,
      onEvent: (e) => {
        if (!e.json || !e.json.kind) return;
        if (e.json.kind === 'progress') updates.dataset.live = String(Number(updates.dataset.live) + 1);
        this.addEvent(e.json);
      },
      onState: (s) => {
        connection.textContent = s === 'open' ? 'live' : s;
        connection.dataset.state = s;
      },
      onError: (error) => {
        connection.textContent = `reconnecting (${error.message})`;
      },
    });
    this.stream.done
      .then(async () => {
        this.job = await app.api.readJob(this.job.id);
        this.showJob();
        await this.showArtifacts();
      })
      .catch(() => {});
  }
}

export async function render(app, [projectId, jobId]) {
  const ctx = await app.projectContext(Number(projectId));
  app.frame(ctx, 'jobs');
  const monitor = new JobMonitor(app, ctx, await app.api.readJob(Number(jobId)));
  app.main.append(...monitor.sections());
  monitor.showJob();
  monitor.plot.draw();

  const past = await app.api.jobLog(monitor.job.id);
  for (const event of past) monitor.addEvent(event);
  const lastId = past.length ? past[past.length - 1].id : 0;
  await monitor.showArtifacts();

  if (!FINAL.has(monitor.job.state)) monitor.follow(lastId);
  return () => {
    if (monitor.stream) monitor.stream.close();
  };
}
