// End-to-end test of the browser app against the real stack (backend + Celery worker + Redis, and the
// hardware gateway with the simulated head when present), driven in Debian's Chromium by
// playwright-core: sign in, create a project, upload the demo bundle by drag and drop, start a job,
// watch its progress advance, open the error map and check its pixels and colour bar, move a slider
// and send the pose to the head. Every main view is saved under frontend/test-results/.
import { after, before, test } from 'node:test';
import assert from 'node:assert/strict';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { strToU8, zipSync } from 'fflate';
import { chromium } from 'playwright-core';
import { REPO, Stack } from './stack.mjs';
import { checkErrorMap } from './pixels.mjs';

const RESULTS = path.join(REPO, 'frontend', 'test-results');
const CHROMIUM_FLAGS = ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking',
  '--disable-component-update', '--disable-sync'];
const SHARED_DATA = process.env.FACECLONING_SHARED_DATA || path.resolve(REPO, '..', 'shared', 'data');
const FACE = path.join(SHARED_DATA, 'ict-face');
const POSE_TIMEOUT_MS = Number(process.env.FACECLONING_E2E_POSE_TIMEOUT_MS || 900000);
const JOB_TIMEOUT_MS = Number(process.env.FACECLONING_E2E_JOB_TIMEOUT_MS || 150000);

let stack;
let context;
let page;
let bundleZip;
let profile;
let projectJson;

async function projectId() {
  return page.evaluate(() => window.facecloning.project.id);
}

async function scanIds() {
  return page.evaluate(async () => {
    const app = window.facecloning;
    const files = await app.api.listFiles(app.project.id);
    return Object.fromEntries(files.filter((f) => f.kind === 'scan').map((f) => [f.name, String(f.id)]));
  });
}

/** What the job monitor shows now: progress updates received and the bar's value. */
async function progressNow() {
  return page.evaluate(() => ({
    updates: Number(document.querySelector('[data-testid=job-updates]').dataset.count),
    live: Number(document.querySelector('[data-testid=job-updates]').dataset.live),
    bar: Number(document.querySelector('[data-testid=job-progress]').value),
    iteration: document.querySelector('[data-testid=job-iteration]').textContent,
    message: document.querySelector('[data-testid=job-progress-message]').textContent,
  }));
}

/** Waits for an upload to end and asserts the service stored it (the failure says the service's reason). */
async function uploaded(name, timeout = 120000) {
  const row = `.upload[data-name="${name}"]`;
  await page.waitForSelector(`${row}.ok, ${row}.failed`, { timeout });
  const verdict = await page.textContent(`${row} .verdict`);
  assert.ok(await page.$(`${row}.ok`), `upload of ${name} refused: ${verdict}`);
  assert.equal(await page.getAttribute(`${row} progress`, 'value'), '1');
}

async function shot(name) {
  await page.screenshot({ path: path.join(RESULTS, `${name}.png`) });
}

/** Drops a file on the upload zone the way a browser does: a drop event carrying a DataTransfer. */
async function dropFile(name, bytes, type) {
  const transfer = await page.evaluateHandle(({ name, base64, type }) => {
    const data = new DataTransfer();
    data.items.add(new File([Uint8Array.from(atob(base64), (ch) => ch.charCodeAt(0))], name, { type }));
    return data;
  }, { name, base64: Buffer.from(bytes).toString('base64'), type });
  await page.dispatchEvent('[data-testid=dropzone]', 'drop', { dataTransfer: transfer });
}

/** Zips a bundle directory (the demo build writes a directory; the service takes the zip). */
function zipDirectory(dir) {
  const files = {};
  const walk = (sub) => {
    for (const entry of fs.readdirSync(path.join(dir, sub), { withFileTypes: true })) {
      const rel = sub ? `${sub}/${entry.name}` : entry.name;
      if (entry.isDirectory()) walk(rel);
      else files[rel] = new Uint8Array(fs.readFileSync(path.join(dir, rel)));
    }
  };
  walk('');
  return Buffer.from(zipSync(files, { level: 6 }));
}

before(async () => {
  fs.rmSync(RESULTS, { recursive: true, force: true });
  fs.mkdirSync(RESULTS, { recursive: true });
  stack = new Stack();
  await stack.start();
  profile = fs.mkdtempSync(path.join(os.tmpdir(), 'facecloning-chromium-'));
  context = await chromium.launchPersistentContext(profile, {
    executablePath: '/usr/bin/chromium', headless: true, args: CHROMIUM_FLAGS,
    viewport: { width: 1280, height: 800 }, deviceScaleFactor: 1,
  });
  page = context.pages()[0] || await context.newPage();
  page.on('pageerror', (error) => console.error(`page error: ${error.message}`));
});

after(async () => {
  if (context) await context.close();
  if (profile) fs.rmSync(profile, { recursive: true, force: true });
  if (stack) {
    if (process.exitCode) console.error(stack.logs());
    await stack.stop();
  }
});

test('a designer goes from sign-in to the error map and the head', { timeout: process.env.FACECLONING_E2E_POSE ? 3600000 : 600000 }, async (t) => {
  await t.test('signs in with the token from `facecloning admin create-user`', async () => {
    await page.goto(`${stack.url}/#/signin`);
    await page.fill('#token', 'not-a-token');
    await page.click('button[type=submit]');
    await page.waitForSelector('[data-testid=signin-message].error');
    await page.fill('#token', stack.token);
    await shot('01-signin');
    await page.press('#token', 'Enter');
    await page.waitForSelector('[data-testid=project-list]');
    assert.match(await page.textContent('#whoami'), /e2e-designer/);
  });

  await t.test('creates and renames a project', async () => {
    await page.fill('#new-project-name', 'Demo');
    await page.press('#new-project-name', 'Enter');
    await page.waitForSelector('[data-testid=dropzone]');
    await page.goto(`${stack.url}/#/projects`);
    await page.waitForSelector('.project-list li[data-project-id]');
    await page.click('.project-list button[aria-label="Rename Demo"]');
    await page.fill('.project-list input', 'Demo face');
    await page.press('.project-list input', 'Enter');
    await page.waitForSelector('.project-list a.project-name');
    assert.equal(await page.textContent('.project-list a.project-name'), 'Demo face');
    await shot('02-projects');
    await page.click('.project-list a.project-name');
    await page.waitForSelector('[data-testid=dropzone]');
  });

  await t.test('uploads scans by drag and drop with progress bars; a broken file is refused with its reason', async () => {
    await dropFile('broken.obj', 'v 0 0 0\nthis is not a mesh\n', 'text/plain');
    await page.waitForSelector('.upload.failed[data-name="broken.obj"] .verdict');
    assert.ok((await page.textContent('.upload.failed .verdict')).length > 10);
    await dropFile('neutral.obj', fs.readFileSync(path.join(FACE, 'neutral.obj')), 'text/plain');
    await dropFile('expr_01_smile.obj', fs.readFileSync(path.join(FACE, 'expr_01_smile.obj')), 'text/plain');
    for (const name of ['neutral.obj', 'expr_01_smile.obj']) await uploaded(name, 60000);
    await page.waitForSelector('[data-testid=files-table] tr[data-kind=scan] + tr[data-kind=scan]');
    assert.match(await page.textContent('[data-testid=files-table]'), /6706 vertices/);
    await shot('03-files');
  });

  await t.test('compares the smile scan with the neutral one: the field is the published displacement', async () => {
    const ids = await page.$$eval('[data-testid=files-table] tr[data-kind=scan]', (rows) => Object.fromEntries(rows.map((r) => [r.children[1].textContent, r.dataset.fileId])));
    await page.goto(`${stack.url}/#/projects/${await projectId()}/viewer?file=${ids['expr_01_smile.obj']}`);
    await page.waitForSelector('canvas[data-rendered=true]', { timeout: 60000 });
    const neutralKey = `scan:${ids['neutral.obj']}`;
    await page.selectOption('#reference-surface', neutralKey);
    await page.waitForFunction(() => document.querySelector('#field').value === '__error__' && document.querySelector('[data-testid=field-stats]').dataset.mean);
    await page.waitForSelector('canvas[data-rendered=true]');
    // ICT-FaceKit's expressions.json gives the smile's mean and max displacement from the neutral.
    const published = JSON.parse(fs.readFileSync(path.join(FACE, 'expressions.json'), 'utf8')).expressions.find((e) => e.name === 'smile');
    const stats = await page.$eval('[data-testid=field-stats]', (e) => ({ mean: Number(e.dataset.mean), max: Number(e.dataset.max), count: Number(e.dataset.count) }));
    assert.equal(stats.count, 6706);
    assert.ok(Math.abs(stats.mean - published.mean_displacement_mm) < 0.002, `mean ${stats.mean} vs ${published.mean_displacement_mm}`);
    assert.ok(Math.abs(stats.max - published.max_displacement_mm) < 0.002, `max ${stats.max} vs ${published.max_displacement_mm}`);
    assert.deepEqual(await page.$$eval('.colorbar-tick', (els) => els.map((e) => e.textContent)), ['4 mm', '3 mm', '2 mm', '1 mm', '0 mm']);
    const onMesh = await checkErrorMap(page, 0, 4);
    await shot('04-scan-displacement-map');

    // Adjusting the scale recolours the mesh and relabels the bar.
    await page.fill('#range-max', '8');
    await page.waitForSelector('canvas[data-rendered=true]');
    assert.deepEqual(await page.$$eval('.colorbar-tick', (els) => els.map((e) => e.textContent)), ['8 mm', '6 mm', '4 mm', '2 mm', '0 mm']);
    await checkErrorMap(page, 0, 8);
    await page.fill('#range-max', '4');

    // Picking a vertex shows its values; the keyboard rotates the view.
    const box = await (await page.$('canvas[data-testid=viewer-canvas]')).boundingBox();
    const point = onMesh[Math.floor(onMesh.length / 2)];
    await page.mouse.click(box.x + point.x, box.y + point.y);
    await page.waitForSelector('[data-testid=picked] dd[data-key=vertex]');
    await page.focus('canvas[data-testid=viewer-canvas]');
    await page.keyboard.press('ArrowLeft');
    await page.waitForSelector('canvas[data-rendered=true]');

    // Side by side with the neutral (linked cameras), then overlaid.
    await page.selectOption('#right-surface', neutralKey);
    await page.selectOption('#layout', 'side-by-side');
    await page.waitForSelector('canvas[data-rendered=true]');
    await shot('05-side-by-side');
    await page.selectOption('#layout', 'overlay');
    await page.waitForSelector('canvas[data-rendered=true]');
    await shot('06-overlay');
  });

  await t.test('runs a simulation job and sees its progress advance live, with the convergence plot and log', async () => {
    // examples/bar: a neo-Hookean bar clamped at one end and twisted at the other; 10 load steps
    // instead of 5 make the run last long enough to watch it live.
    const barProblem = JSON.parse(fs.readFileSync(path.join(REPO, 'examples', 'bar', 'problem.json'), 'utf8'));
    barProblem.load_steps = 10;
    const problem = zipSync({
      'problem.json': strToU8(JSON.stringify(barProblem)),
      'bar.vtu': new Uint8Array(fs.readFileSync(path.join(REPO, 'examples', 'bar', 'bar.vtu'))),
    });
    await page.click('.tabs a[href$="/files"]');
    await page.waitForSelector('[data-testid=dropzone]');
    await page.selectOption('#upload-kind', 'problem'); // a .zip would otherwise be taken for a bundle
    await dropFile('bar-problem.zip', problem, 'application/zip');
    await uploaded('bar-problem.zip', 60000);
    await page.selectOption('#upload-kind', 'auto');
    await page.click('.tabs a[href$="/jobs"]');
    await page.waitForSelector('#job-kind');
    await page.selectOption('#job-kind', 'simulate');
    assert.ok(JSON.parse(await page.inputValue('#job-params')).problem > 0);
    await stack.workerReady();
    await page.click('form button[type=submit]');
    await page.waitForSelector('[data-testid=job-state]');
    // Progress advances: updates arrive over the live stream while the job runs.
    await page.waitForFunction(() => Number(document.querySelector('[data-testid=job-updates]').dataset.live) >= 1, null, { timeout: JOB_TIMEOUT_MS });
    const early = await progressNow();
    await shot('07-job-running');
    await page.waitForFunction(() => ['succeeded', 'failed', 'cancelled'].includes(document.querySelector('[data-testid=job-state]').textContent), null, { timeout: JOB_TIMEOUT_MS });
    assert.equal(await page.textContent('[data-testid=job-state]'), 'succeeded', await page.textContent('[data-testid=job-monitor-message]'));
    const late = await progressNow();
    assert.ok(late.live > early.live && late.live >= 2, `progress did not advance live (${JSON.stringify(early)} -> ${JSON.stringify(late)})`);
    assert.notDeepEqual([late.iteration, late.message], [early.iteration, early.message], 'the shown progress never changed');
    assert.ok(await page.evaluate(() => document.querySelector('canvas.plot').dataset.points >= 2), 'the convergence plot has no curve');
    assert.equal(late.bar, 1);
    assert.ok(await page.$$eval('[data-testid=job-log] li', (items) => items.length) >= 1, 'the log is empty');
    await page.waitForSelector('[data-testid=artifacts] li button');
    assert.match(await page.textContent('[data-testid=artifacts]'), /result\.vtu/);
    await shot('08-job-finished');
    // The history lists the run.
    await page.click('.tabs a[href$="/jobs"]');
    await page.waitForSelector('[data-testid=job-history] tr[data-state=succeeded]');
  });

  await t.test('cancels a running job', async () => {
    // A run long enough that it cannot finish before the cancel lands, even on an idle machine:
    // the same bar, ramped over thousands of load steps.
    const barProblem = JSON.parse(fs.readFileSync(path.join(REPO, 'examples', 'bar', 'problem.json'), 'utf8'));
    barProblem.load_steps = 5000;
    const longProblem = zipSync({
      'problem.json': strToU8(JSON.stringify(barProblem)),
      'bar.vtu': new Uint8Array(fs.readFileSync(path.join(REPO, 'examples', 'bar', 'bar.vtu'))),
    });
    await page.click('.tabs a[href$="/files"]');
    await page.waitForSelector('[data-testid=dropzone]');
    await page.selectOption('#upload-kind', 'problem');
    await dropFile('bar-long-problem.zip', longProblem, 'application/zip');
    await uploaded('bar-long-problem.zip', 60000);
    await page.selectOption('#upload-kind', 'auto');
    const longId = await page.evaluate(async () => {
      const app = window.facecloning;
      const files = await app.api.listFiles(app.project.id);
      return files.find((f) => f.name === 'bar-long-problem.zip').id;
    });
    await page.click('.tabs a[href$="/jobs"]');
    await page.waitForSelector('#job-kind');
    await page.selectOption('#job-kind', 'simulate');
    const params = JSON.parse(await page.inputValue('#job-params'));
    params.problem = longId;
    await page.fill('#job-params', JSON.stringify(params));
    await page.click('form button[type=submit]');
    await page.waitForFunction(() => document.querySelector('[data-testid=job-state]')?.textContent === 'running', null, { timeout: JOB_TIMEOUT_MS });
    await page.click('[data-testid=cancel-job]');
    await page.waitForFunction(() => document.querySelector('[data-testid=job-state]').textContent === 'cancelled', null, { timeout: 60000 });
    await page.click('.tabs a[href$="/jobs"]');
    await page.waitForSelector('[data-testid=job-history] tr[data-state=cancelled]');
  });

  await t.test('maps the smile against the neutral with an errors job and views the error map (0-4 mm)', async () => {
    await page.selectOption('#job-kind', 'errors');
    const params = JSON.parse(await page.inputValue('#job-params'));
    const names = await scanIds();
    assert.deepEqual([params.a, params.b], [Number(names['neutral.obj']), Number(names['expr_01_smile.obj'])]);
    await page.click('form button[type=submit]');
    await page.waitForFunction(() => ['succeeded', 'failed', 'cancelled'].includes(document.querySelector('[data-testid=job-state]')?.textContent), null, { timeout: JOB_TIMEOUT_MS });
    assert.equal(await page.textContent('[data-testid=job-state]'), 'succeeded', await page.textContent('[data-testid=job-monitor-message]'));
    await page.click('[data-testid=open-in-viewer]');
    await page.waitForSelector('canvas[data-rendered=true]', { timeout: 60000 });
    assert.equal(await page.inputValue('#field'), 'error_mm');
    assert.deepEqual(await page.$$eval('.colorbar-tick', (els) => els.map((e) => e.textContent)), ['4 mm', '3 mm', '2 mm', '1 mm', '0 mm']);
    assert.equal(await page.textContent('.colorbar-title'), 'error (mm)');
    // The engine's per-vertex errors, read from its PLY (signed; shown as magnitudes), are the published
    // displacement of the smile.
    const published = JSON.parse(fs.readFileSync(path.join(FACE, 'expressions.json'), 'utf8')).expressions.find((e) => e.name === 'smile');
    const stats = await page.$eval('[data-testid=field-stats]', (e) => ({ mean: Number(e.dataset.mean), max: Number(e.dataset.max) }));
    assert.ok(Math.abs(stats.mean - published.mean_displacement_mm) < 0.002, `mean ${stats.mean} vs ${published.mean_displacement_mm}`);
    await checkErrorMap(page, 0, 4);
    await shot('09-error-map');
  });

  await t.test('uploads the demo bundle (`facecloning demo build`) and sees its surfaces and thickness map at once', async () => {
    assert.ok(stack.hasCommand('demo'), '`facecloning demo build` is missing');
    const demoDir = path.join(stack.dir, 'demo-bundle');
    stack.cli(['demo', 'build', '--out', demoDir], 300000);
    projectJson = JSON.parse(fs.readFileSync(path.join(demoDir, 'project.json'), 'utf8'));
    bundleZip = zipDirectory(demoDir);
    await page.goto(`${stack.url}/#/projects/${await projectId()}/files`);
    await page.waitForSelector('[data-testid=dropzone]');
    await dropFile('demo-bundle.zip', bundleZip, 'application/zip');
    await page.waitForSelector('.upload[data-name="demo-bundle.zip"] progress');
    await uploaded('demo-bundle.zip', 120000);
    await shot('10-files-bundle');

    // The bundle's first expression against its neutral, at once.
    await page.click('.tabs a[href$="/viewer"]');
    await page.waitForSelector('canvas[data-rendered=true]', { timeout: 60000 });
    assert.equal(await page.inputValue('#pose'), projectJson.targets[0].name);
    assert.equal(await page.inputValue('#left-surface'), 'bundle:neutral');
    assert.equal(await page.inputValue('#right-surface'), `target:${projectJson.targets[0].name}`);

    // The neutral's thickness map has the skin thickness the engine's bundle check reports (the
    // service keeps that summary as the file's meta).
    await page.selectOption('#right-surface', '');
    await page.waitForFunction(() => [...document.querySelectorAll('#field option')].some((o) => o.value === '__thickness__'));
    await page.selectOption('#field', '__thickness__');
    await page.waitForSelector('canvas[data-rendered=true]');
    assert.equal(await page.textContent('.colorbar-title'), 'thickness (mm)');
    const checked = await page.evaluate(() => window.facecloning.project.bundleFile.meta.summary.skin);
    const thickness = await page.$eval('[data-testid=field-stats]', (e) => ({ min: Number(e.dataset.min), max: Number(e.dataset.max), mean: Number(e.dataset.mean) }));
    for (const key of ['min', 'max', 'mean']) {
      assert.ok(Math.abs(thickness[key] - checked[`thickness_${key}_mm`]) < 0.01, `thickness ${key} ${thickness[key]} vs bundle check ${checked[`thickness_${key}_mm`]} mm`);
    }
    const range = { min: Number(await page.inputValue('#range-min')), max: Number(await page.inputValue('#range-max')) };
    await checkErrorMap(page, range.min, range.max);
    await shot('11-thickness-map');
  });

  // simulate-pose meshes the demo skin with fTetWild at the bundle's 4.5 mm edges: minutes of CPU on two
  // cores, past this suite's budget, and a coarser mesh no longer covers the scan. So this step is an
  // opt-in long run (FACECLONING_E2E_POSE=1), not part of `make test`, and is not registered otherwise.
  if (process.env.FACECLONING_E2E_POSE) await t.test('simulates an expression of the demo head (simulate-pose) and views its error against the target', async () => {
    assert.ok(projectJson, 'the demo bundle step did not run');
    await page.click('.tabs a[href$="/jobs"]');
    await page.waitForSelector('#job-kind');
    await page.selectOption('#job-kind', 'simulate-pose');
    const params = JSON.parse(await page.inputValue('#job-params'));
    assert.equal(params.poses[0].target, projectJson.targets[0].name);
    await page.click('form button[type=submit]');
    await page.waitForFunction(() => Number(document.querySelector('[data-testid=job-updates]')?.dataset.live) >= 1, null, { timeout: JOB_TIMEOUT_MS });
    await shot('12-pose-job-running');
    await page.waitForFunction(() => ['succeeded', 'failed', 'cancelled'].includes(document.querySelector('[data-testid=job-state]').textContent), null, { timeout: POSE_TIMEOUT_MS });
    assert.equal(await page.textContent('[data-testid=job-state]'), 'succeeded', await page.textContent('[data-testid=job-monitor-message]'));
    await page.click('[data-testid=open-in-viewer]');
    await page.waitForSelector('canvas[data-rendered=true]', { timeout: 60000 });
    assert.equal(await page.inputValue('#field'), '__error__');
    assert.ok((await page.inputValue('#reference-surface')).startsWith('target:'), 'the error is measured against the target');
    assert.deepEqual(await page.$$eval('.colorbar-tick', (els) => els.map((e) => e.textContent)), ['4 mm', '3 mm', '2 mm', '1 mm', '0 mm']);
    await checkErrorMap(page, 0, 4, { varied: false });
    await shot('13-pose-error-map');
    await page.selectOption('#right-surface', await page.inputValue('#reference-surface'));
    await page.selectOption('#layout', 'side-by-side');
    await page.waitForSelector('canvas[data-rendered=true]');
    await shot('14-pose-side-by-side');
  });

  await t.test('moves an actuator slider by keyboard (actuators from the bundle\'s head)', async () => {
    assert.ok(projectJson, 'no demo bundle (see the step above), so no head definition');
    await page.click('.tabs a[href$="/actuation"]');
    await page.waitForSelector('[data-testid=actuators]');
    const names = await page.$$eval('input[type=range][data-actuator]', (els) => els.map((e) => e.dataset.actuator));
    assert.deepEqual(names, projectJson.head.actuators.map((a) => a.name));
    const slider = 'input[type=range][data-actuator=jaw_open]';
    const before = Number(await page.inputValue(slider));
    await page.focus(slider);
    for (let i = 0; i < 20; i++) await page.keyboard.press('ArrowRight');
    const moved = Number(await page.inputValue(slider));
    assert.ok(moved > before, `slider did not move (${before} -> ${moved})`);
    assert.equal(Number(await page.inputValue(`${slider} >> xpath=../../td[3]/input`)), Math.round(moved * 1000) / 1000);
    await shot('15-actuation');
  });

  await t.test('sends the pose to the head through the gateway, sees the actual position, e-stops it', async () => {
    assert.ok(projectJson, 'no demo bundle, so no actuation panel');
    assert.ok(stack.gatewayUrl, 'the gateway did not start');
    const preflight = await fetch(`${stack.gatewayUrl}/api/pose`, {
      method: 'OPTIONS',
      headers: { Origin: stack.url, 'Access-Control-Request-Method': 'PUT', 'Access-Control-Request-Headers': 'authorization,content-type' },
    });
    assert.equal(preflight.headers.get('access-control-allow-origin'), stack.url,
      `the gateway does not allow the app's origin (CORS preflight ${preflight.status}); the browser cannot call it`);
    const moved = Number(await page.inputValue('input[type=range][data-actuator=jaw_open]'));
    await page.fill('#gateway-url', stack.gatewayUrl);
    await page.fill('#gateway-token', stack.gatewayToken);
    await page.click('text=Connect');
    await page.waitForFunction(() => document.querySelector('[data-testid=gateway-state]').classList.contains('ok'), null, { timeout: 15000 });
    await page.click('[data-testid=send-to-head]');
    await page.waitForFunction((target) => Math.abs(Number(document.querySelector('td.actual[data-actuator=jaw_open]').textContent) - target) < 0.05 * Math.max(1, target),
      moved, { timeout: 15000 });
    await shot('16-head');
    await page.keyboard.press('Escape');
    await page.waitForFunction(() => document.querySelector('[data-testid=gateway-state]').classList.contains('estop'), null, { timeout: 10000 });
    await shot('17-estop');
  });
});
