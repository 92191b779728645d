// End-to-end test of the browser app against the real stack (backend + Celery worker + Redis, and the
// hardware gateway with the simulated head when present), driven by playwright-core in Debian's
// Chromium or Firefox ESR (FACECLONING_E2E_BROWSER=chromium|firefox, see browsers.mjs): sign in, create a
// project, upload the demo bundle by drag and drop, start a job, watch its progress advance, open the
// error map (magnitude and signed) and check its pixels and colour bar, move a slider and send the pose
// to the head; then, on a small head whose skin is a ready tet mesh (pose_bundle.py), preview a pose,
// drag a slider with the instant preview of a `preview` job (the face changes, no job is created, frame
// times reported) and compare it with "Simulate exactly", show the preview of the head's actual positions
// beside the commanded pose (a simulated head and gateway with the small head's actuators), and simulate
// an expression. Every main view is saved under frontend/test-results/<browser>/.
import { after, before, test } from 'node:test';
import assert from 'node:assert/strict';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { strToU8, zipSync } from 'fflate';
import { launchBrowser } from './browsers.mjs';
import { REPO, Stack, zipDirectory } from './stack.mjs';
import { checkErrorMap } from './pixels.mjs';

const BROWSER = process.env.FACECLONING_E2E_BROWSER || 'chromium';
const RESULTS = path.join(REPO, 'frontend', 'test-results', BROWSER);
const SHARED_DATA = process.env.FACECLONING_SHARED_DATA || path.resolve(REPO, '..', 'shared', 'data');
const FACE = path.join(SHARED_DATA, 'ict-face');
const JOB_TIMEOUT_MS = Number(process.env.FACECLONING_E2E_JOB_TIMEOUT_MS || 150000);

let stack;
let browser;
let page;
let bundleZip;
let profile;
let projectJson;

/** Where pose_bundle.py writes the register map of its small head's controller. */
const smallHeadMap = () => path.join(stack.dir, 'small-head-register-map.toml');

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

/**
 * Replaces a number field's value by typing, as a person does (select all, type). Playwright's fill()
 * cannot clear a number input in Firefox (no text selection API on it) and would append instead.
 */
async function typeNumber(selector, value) {
  await page.focus(selector);
  await page.keyboard.press('ControlOrMeta+A');
  await page.keyboard.type(String(value));
}

async function shot(name) {
  await page.screenshot({ path: path.join(RESULTS, `${name}.png`) });
}

/** Drops a file on the upload zone the way a browser does: a drop event carrying a DataTransfer. */
async function dropFile(name, bytes, type) {
  const transfer = await page.evaluateHandle(
    ({ name, base64, type }) => {
      const data = new DataTransfer();
      data.items.add(new File([Uint8Array.from(atob(base64), (ch) => ch.charCodeAt(0))], name, { type }));
      return data;
    },
    { name, base64: Buffer.from(bytes).toString('base64'), type },
  );
  await page.dispatchEvent('[data-testid=dropzone]', 'drop', { dataTransfer: transfer });
}

/** examples/bar (a neo-Hookean bar clamped at one end, twisted at the other) as a problem zip, ramped
 * over `loadSteps` steps so that a job lasts as long as the test needs to watch it. */
function barProblemZip(loadSteps) {
  const bar = path.join(REPO, 'examples', 'bar');
  const problem = JSON.parse(fs.readFileSync(path.join(bar, 'problem.json'), 'utf8'));
  problem.load_steps = loadSteps;
  return zipSync({
    'problem.json': strToU8(JSON.stringify(problem)),
    'bar.vtu': new Uint8Array(fs.readFileSync(path.join(bar, 'bar.vtu'))),
  });
}

before(async () => {
  fs.rmSync(RESULTS, { recursive: true, force: true });
  fs.mkdirSync(RESULTS, { recursive: true });
  stack = new Stack();
  await stack.start();
  profile = fs.mkdtempSync(path.join(os.tmpdir(), `facecloning-${BROWSER}-`));
  browser = await launchBrowser(BROWSER, profile, { width: 1280, height: 800 });
  page = browser.context.pages()[0] || (await browser.context.newPage());
  page.on('pageerror', (error) => console.error(`page error: ${error.message}`));
});

after(async () => {
  if (browser) await browser.close();
  if (profile) fs.rmSync(profile, { recursive: true, force: true });
  if (stack) {
    if (process.exitCode) console.error(stack.logs());
    await stack.stop();
  }
});

test(`a designer goes from sign-in to the error map and the head (${BROWSER})`, { timeout: 900000 }, async (t) => {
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

  await t.test(
    'uploads scans by drag and drop with progress bars; a broken file is refused with its reason',
    async () => {
      await dropFile('broken.obj', 'v 0 0 0\nthis is not a mesh\n', 'text/plain');
      await page.waitForSelector('.upload.failed[data-name="broken.obj"] .verdict');
      assert.ok((await page.textContent('.upload.failed .verdict')).length > 10);
      await dropFile('neutral.obj', fs.readFileSync(path.join(FACE, 'neutral.obj')), 'text/plain');
      await dropFile('expr_01_smile.obj', fs.readFileSync(path.join(FACE, 'expr_01_smile.obj')), 'text/plain');
      for (const name of ['neutral.obj', 'expr_01_smile.obj']) await uploaded(name, 60000);
      await page.waitForSelector('[data-testid=files-table] tr[data-kind=scan] + tr[data-kind=scan]');
      assert.match(await page.textContent('[data-testid=files-table]'), /6706 vertices/);
      await shot('03-files');
    },
  );

  await t.test('compares the smile scan with the neutral one: the field is the published displacement', async () => {
    const ids = await page.$$eval('[data-testid=files-table] tr[data-kind=scan]', (rows) =>
      Object.fromEntries(rows.map((r) => [r.children[1].textContent, r.dataset.fileId])),
    );
    await page.goto(`${stack.url}/#/projects/${await projectId()}/viewer?file=${ids['expr_01_smile.obj']}`);
    await page.waitForSelector('canvas[data-rendered=true]', { timeout: 60000 });
    const neutralKey = `scan:${ids['neutral.obj']}`;
    await page.selectOption('#reference-surface', neutralKey);
    await page.waitForFunction(
      () =>
        document.querySelector('#field').value === '__error__' &&
        document.querySelector('[data-testid=field-stats]').dataset.mean,
    );
    await page.waitForSelector('canvas[data-rendered=true]');
    // ICT-FaceKit's expressions.json gives the smile's mean and max displacement from the neutral.
    const published = JSON.parse(fs.readFileSync(path.join(FACE, 'expressions.json'), 'utf8')).expressions.find(
      (e) => e.name === 'smile',
    );
    const stats = await page.$eval('[data-testid=field-stats]', (e) => ({
      mean: Number(e.dataset.mean),
      max: Number(e.dataset.max),
      count: Number(e.dataset.count),
    }));
    assert.equal(stats.count, 6706);
    assert.ok(
      Math.abs(stats.mean - published.mean_displacement_mm) < 0.002,
      `mean ${stats.mean} vs ${published.mean_displacement_mm}`,
    );
    assert.ok(
      Math.abs(stats.max - published.max_displacement_mm) < 0.002,
      `max ${stats.max} vs ${published.max_displacement_mm}`,
    );
    assert.deepEqual(await page.$$eval('.colorbar-tick', (els) => els.map((e) => e.textContent)), [
      '4 mm',
      '3 mm',
      '2 mm',
      '1 mm',
      '0 mm',
    ]);
    const onMesh = await checkErrorMap(page, 0, 4);
    await shot('04-scan-displacement-map');

    // Adjusting the scale recolours the mesh and relabels the bar.
    await typeNumber('#range-max', 8);
    await page.waitForSelector('canvas[data-rendered=true]');
    assert.deepEqual(await page.$$eval('.colorbar-tick', (els) => els.map((e) => e.textContent)), [
      '8 mm',
      '6 mm',
      '4 mm',
      '2 mm',
      '0 mm',
    ]);
    await checkErrorMap(page, 0, 8);
    await typeNumber('#range-max', 4);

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

  await t.test(
    'runs a simulation job and sees its progress advance live, with the convergence plot and log',
    async () => {
      // examples/bar: a neo-Hookean bar clamped at one end and twisted at the other; 60 load steps
      // instead of 5 make the run last long enough to watch it live (with 10, a warm worker on an idle
      // machine finished before the stream's first update reached the page).
      const problem = barProblemZip(60);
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
      await page.waitForFunction(
        () => Number(document.querySelector('[data-testid=job-updates]').dataset.live) >= 1,
        null,
        { timeout: JOB_TIMEOUT_MS },
      );
      const early = await progressNow();
      await shot('07-job-running');
      await page.waitForFunction(
        () =>
          ['succeeded', 'failed', 'cancelled'].includes(document.querySelector('[data-testid=job-state]').textContent),
        null,
        { timeout: JOB_TIMEOUT_MS },
      );
      assert.equal(
        await page.textContent('[data-testid=job-state]'),
        'succeeded',
        await page.textContent('[data-testid=job-monitor-message]'),
      );
      const late = await progressNow();
      assert.ok(
        late.live > early.live && late.live >= 2,
        `progress did not advance live (${JSON.stringify(early)} -> ${JSON.stringify(late)})`,
      );
      assert.notDeepEqual(
        [late.iteration, late.message],
        [early.iteration, early.message],
        'the shown progress never changed',
      );
      assert.ok(
        await page.evaluate(() => document.querySelector('canvas.plot').dataset.points >= 2),
        'the convergence plot has no curve',
      );
      assert.equal(late.bar, 1);
      assert.ok((await page.$$eval('[data-testid=job-log] li', (items) => items.length)) >= 1, 'the log is empty');
      await page.waitForSelector('[data-testid=artifacts] li button');
      assert.match(await page.textContent('[data-testid=artifacts]'), /result\.vtu/);
      await shot('08-job-finished');
      // The history lists the run.
      await page.click('.tabs a[href$="/jobs"]');
      await page.waitForSelector('[data-testid=job-history] tr[data-state=succeeded]');
    },
  );

  await t.test('cancels a running job', async () => {
    // A run long enough that it cannot finish before the cancel lands, even on an idle machine:
    // the same bar, ramped over thousands of load steps.
    const longProblem = barProblemZip(5000);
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
    await page.waitForFunction(
      () => document.querySelector('[data-testid=job-state]')?.textContent === 'running',
      null,
      { timeout: JOB_TIMEOUT_MS },
    );
    await page.click('[data-testid=cancel-job]');
    await page.waitForFunction(
      () => document.querySelector('[data-testid=job-state]').textContent === 'cancelled',
      null,
      { timeout: 60000 },
    );
    await page.click('.tabs a[href$="/jobs"]');
    await page.waitForSelector('[data-testid=job-history] tr[data-state=cancelled]');
  });

  await t.test('maps the smile against the neutral with an errors job and views the error map (0-4 mm)', async () => {
    await page.selectOption('#job-kind', 'errors');
    const params = JSON.parse(await page.inputValue('#job-params'));
    const names = await scanIds();
    assert.deepEqual([params.a, params.b], [Number(names['neutral.obj']), Number(names['expr_01_smile.obj'])]);
    await page.click('form button[type=submit]');
    await page.waitForFunction(
      () =>
        ['succeeded', 'failed', 'cancelled'].includes(document.querySelector('[data-testid=job-state]')?.textContent),
      null,
      { timeout: JOB_TIMEOUT_MS },
    );
    assert.equal(
      await page.textContent('[data-testid=job-state]'),
      'succeeded',
      await page.textContent('[data-testid=job-monitor-message]'),
    );
    await page.click('[data-testid=open-in-viewer]');
    await page.waitForSelector('canvas[data-rendered=true]', { timeout: 60000 });
    assert.equal(await page.inputValue('#field'), 'error_mm');
    assert.deepEqual(await page.$$eval('.colorbar-tick', (els) => els.map((e) => e.textContent)), [
      '4 mm',
      '3 mm',
      '2 mm',
      '1 mm',
      '0 mm',
    ]);
    assert.equal(await page.textContent('.colorbar-title'), 'error (mm)');
    // The engine's per-vertex errors, read from its PLY (signed; shown as magnitudes), are the published
    // displacement of the smile.
    const published = JSON.parse(fs.readFileSync(path.join(FACE, 'expressions.json'), 'utf8')).expressions.find(
      (e) => e.name === 'smile',
    );
    const stats = await page.$eval('[data-testid=field-stats]', (e) => ({
      mean: Number(e.dataset.mean),
      max: Number(e.dataset.max),
    }));
    assert.ok(
      Math.abs(stats.mean - published.mean_displacement_mm) < 0.002,
      `mean ${stats.mean} vs ${published.mean_displacement_mm}`,
    );
    await checkErrorMap(page, 0, 4);
    await shot('09-error-map');

    // The signed scale: blue inside (-4 mm), white on, red outside (+4 mm) the reference; the bar says so.
    await page.focus('#scale-mode');
    await page.selectOption('#scale-mode', 'signed');
    await page.waitForSelector('canvas[data-rendered=true]');
    assert.deepEqual(await page.$$eval('.colorbar-tick', (els) => els.map((e) => e.textContent)), [
      '+4 mm',
      '+2 mm',
      '0 mm',
      '-2 mm',
      '-4 mm',
    ]);
    assert.equal(await page.textContent('.colorbar-title'), 'signed error (mm)');
    assert.match(await page.textContent('.colorbar-note'), /outside/);
    assert.deepEqual([await page.inputValue('#range-min'), await page.isDisabled('#range-min')], ['-4', true]);
    const signedHits = await checkErrorMap(page, -4, 4, { scale: 'signed' });
    // Both signs occur (the smile pushes the cheeks out and draws the lips in), and the mean size is unchanged.
    const signedStats = await page.$eval('[data-testid=field-stats]', (e) => ({
      mean: Number(e.dataset.mean),
      min: Number(e.dataset.signedMin),
      max: Number(e.dataset.signedMax),
    }));
    assert.ok(signedStats.min < -0.5 && signedStats.max > 0.5, `signed range ${signedStats.min}..${signedStats.max}`);
    assert.ok(Math.abs(signedStats.mean - published.mean_displacement_mm) < 0.002);
    // The hover readout gives the signed value of the engine's field under the pointer, with its side.
    const box = await (await page.$('canvas[data-testid=viewer-canvas]')).boundingBox();
    let checked = 0;
    for (const point of signedHits.filter((_, i) => i % 7 === 0).slice(0, 6)) {
      await page.$eval('.hover-tip', (e) => {
        e.dataset.value = 'stale';
      });
      await page.mouse.move(box.x + point.x, box.y + point.y);
      await page.waitForFunction(() => document.querySelector('.hover-tip').dataset.value !== 'stale', null, {
        timeout: 5000,
      });
      // The field where the pointer is, as the page measures it (the event's client coordinates).
      const expected = await page.evaluate(
        ({ x, y }) => {
          const v = window.facecloning.viewer;
          const rect = v.canvas.getBoundingClientRect();
          const hit = v.surfaceAt(x - rect.left, y - rect.top);
          if (!hit) return null;
          const field = v.slots[hit.slot].data.fields.error_mm;
          return hit.face.reduce((sum, k, c) => sum + hit.barycentric[c] * field[k], 0);
        },
        { x: box.x + point.x, y: box.y + point.y },
      );
      const tip = await page.$eval('.hover-tip', (e) => ({
        hidden: e.hidden,
        text: e.textContent,
        value: Number(e.dataset.value),
      }));
      if (expected === null || tip.hidden) continue;
      // Pointers land on whole or fractional pixels depending on the browser; where the error changes by
      // mm per pixel that moves the reading by a few hundredths.
      assert.ok(Math.abs(tip.value - expected) < 0.1, `hover shows ${tip.value}, the field there is ${expected}`);
      assert.match(
        tip.text,
        expected > 0 ? /: \+[0-9.]+ mm \(outside the reference\)/ : /: -[0-9.]+ mm \(inside the reference\)/,
      );
      checked += 1;
    }
    assert.ok(checked >= 3, `only ${checked} hover readouts could be checked`);
    await shot('09b-error-map-signed');
    // Range changes keep the scale symmetric.
    await typeNumber('#range-max', 2);
    await page.waitForSelector('canvas[data-rendered=true]');
    assert.deepEqual(await page.$$eval('.colorbar-tick', (els) => els.map((e) => e.textContent)), [
      '+2 mm',
      '+1 mm',
      '0 mm',
      '-1 mm',
      '-2 mm',
    ]);
    await checkErrorMap(page, -2, 2, { scale: 'signed' });
    await page.selectOption('#scale-mode', 'magnitude');
    await page.waitForSelector('canvas[data-rendered=true]');
    assert.deepEqual(await page.$$eval('.colorbar-tick', (els) => els.map((e) => e.textContent)), [
      '4 mm',
      '3 mm',
      '2 mm',
      '1 mm',
      '0 mm',
    ]);
  });

  await t.test(
    'uploads the demo bundle (`facecloning demo build`) and sees its surfaces and thickness map at once',
    async () => {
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
      await page.waitForFunction(() =>
        [...document.querySelectorAll('#field option')].some((o) => o.value === '__thickness__'),
      );
      await page.selectOption('#field', '__thickness__');
      await page.waitForSelector('canvas[data-rendered=true]');
      assert.equal(await page.textContent('.colorbar-title'), 'thickness (mm)');
      const checked = await page.evaluate(() => window.facecloning.project.bundleFile.meta.summary.skin);
      const thickness = await page.$eval('[data-testid=field-stats]', (e) => ({
        min: Number(e.dataset.min),
        max: Number(e.dataset.max),
        mean: Number(e.dataset.mean),
      }));
      for (const key of ['min', 'max', 'mean']) {
        assert.ok(
          Math.abs(thickness[key] - checked[`thickness_${key}_mm`]) < 0.01,
          `thickness ${key} ${thickness[key]} vs bundle check ${checked[`thickness_${key}_mm`]} mm`,
        );
      }
      const range = {
        min: Number(await page.inputValue('#range-min')),
        max: Number(await page.inputValue('#range-max')),
      };
      await checkErrorMap(page, range.min, range.max);
      await shot('11-thickness-map');
    },
  );

  await t.test("moves an actuator slider by keyboard (actuators from the bundle's head)", async () => {
    assert.ok(projectJson, 'no demo bundle (see the step above), so no head definition');
    await page.click('.tabs a[href$="/actuation"]');
    await page.waitForSelector('[data-testid=actuators]');
    const names = await page.$$eval('input[type=range][data-actuator]', (els) => els.map((e) => e.dataset.actuator));
    assert.deepEqual(
      names,
      projectJson.head.actuators.map((a) => a.name),
    );
    const slider = 'input[type=range][data-actuator=jaw_open]';
    const before = Number(await page.inputValue(slider));
    await page.focus(slider);
    for (let i = 0; i < 20; i++) await page.keyboard.press('ArrowRight');
    const moved = Number(await page.inputValue(slider));
    assert.ok(moved > before, `slider did not move (${before} -> ${moved})`);
    assert.equal(
      Number(await page.inputValue(`${slider} >> xpath=../../td[3]/input`)),
      Math.round(moved * 1000) / 1000,
    );
    await shot('15-actuation');
  });

  await t.test('sends the pose to the head through the gateway, sees the actual position, e-stops it', async () => {
    assert.ok(projectJson, 'no demo bundle, so no actuation panel');
    assert.ok(stack.gatewayUrl, 'the gateway did not start');
    const preflight = await fetch(`${stack.gatewayUrl}/api/pose`, {
      method: 'OPTIONS',
      headers: {
        Origin: stack.url,
        'Access-Control-Request-Method': 'PUT',
        'Access-Control-Request-Headers': 'authorization,content-type',
      },
    });
    assert.equal(
      preflight.headers.get('access-control-allow-origin'),
      stack.url,
      `the gateway does not allow the app's origin (CORS preflight ${preflight.status}); the browser cannot call it`,
    );
    const moved = Number(await page.inputValue('input[type=range][data-actuator=jaw_open]'));
    await page.fill('#gateway-url', stack.gatewayUrl);
    await page.fill('#gateway-token', stack.gatewayToken);
    await page.click('text=Connect');
    await page.waitForFunction(
      () => document.querySelector('[data-testid=gateway-state]').classList.contains('ok'),
      null,
      { timeout: 15000 },
    );
    await page.click('[data-testid=send-to-head]');
    await page.waitForFunction(
      (target) =>
        Math.abs(Number(document.querySelector('td.actual[data-actuator=jaw_open]').textContent) - target) <
        0.05 * Math.max(1, target),
      moved,
      { timeout: 15000 },
    );
    await shot('16-head');
    await page.keyboard.press('Escape');
    await page.waitForFunction(
      () => document.querySelector('[data-testid=gateway-state]').classList.contains('estop'),
      null,
      { timeout: 10000 },
    );
    await shot('17-estop');
  });

  await t.test(
    'previews a pose of a small ready-meshed head: sliders, simulate-pose job, deformed skin shown',
    async () => {
      // A head whose skin is already a tet mesh (pose_bundle.py, from engine code): simulate-pose solves
      // it in seconds, where the demo face would first need minutes of fTetWild.
      const dir = path.join(stack.dir, 'pose-bundle');
      const made = JSON.parse(
        stack
          .python([path.join(REPO, 'frontend', 'e2e', 'pose_bundle.py'), dir, smallHeadMap()], 120000)
          .trim()
          .split('\n')
          .pop(),
      );
      const poseProject = JSON.parse(fs.readFileSync(path.join(dir, 'project.json'), 'utf8'));
      await page.goto(`${stack.url}/#/projects`);
      // Wait for the list: typing while the page is still loading it races the view's own rendering.
      await page.waitForSelector('.project-list li[data-project-id]');
      await page.fill('#new-project-name', 'Pose preview');
      await page.press('#new-project-name', 'Enter');
      await page.waitForSelector('[data-testid=dropzone]');
      await dropFile('pose-bundle.zip', zipDirectory(dir), 'application/zip');
      await uploaded('pose-bundle.zip', 60000);

      await page.click('.tabs a[href$="/actuation"]');
      await page.waitForSelector('[data-testid=actuators]');
      assert.deepEqual(
        await page.$$eval('input[type=range][data-actuator]', (els) => els.map((e) => e.dataset.actuator)),
        made.actuators,
      );
      assert.ok(await page.isVisible('.stage-placeholder'), 'the empty preview says what it is for');
      // Open the jaw by keyboard: 80 steps of 0.1 deg.
      await page.focus('input[type=range][data-actuator=jaw_open]');
      for (let i = 0; i < 80; i++) await page.keyboard.press('ArrowRight');
      const jaw = Number(await page.inputValue('input[type=range][data-actuator=jaw_open]'));
      assert.ok(Math.abs(jaw - 8) < 1e-6, `jaw_open at ${jaw}`);
      // Start the preview from the keyboard too.
      await page.focus('[data-testid=preview-pose]');
      await page.keyboard.press('Enter');
      await page.waitForFunction(
        () => ['done', 'failed'].includes(document.querySelector('[data-testid=preview-state]').dataset.state),
        null,
        { timeout: JOB_TIMEOUT_MS },
      );
      assert.equal(
        await page.getAttribute('[data-testid=preview-state]', 'data-state'),
        'done',
        `${await page.textContent('[data-testid=preview-state]')} ${await page.textContent('[data-testid=actuation-message]')}`,
      );
      await page.waitForSelector('[data-testid=preview] canvas[data-rendered=true]');
      assert.equal(await page.textContent('.colorbar-title'), 'displacement (mm)');

      // The job simulated the pose the sliders gave.
      const jobId = Number(await page.getAttribute('[data-testid=preview-state]', 'data-job'));
      const job = await page.evaluate((id) => window.facecloning.api.readJob(id), jobId);
      assert.equal(job.kind, 'simulate-pose');
      job.params.poses[0].actuation.forEach((value, i) =>
        assert.ok(Math.abs(value - [8, 0, 0][i]) < 1e-9, `actuation ${job.params.poses[0].actuation}`),
      );
      // The shown surface is the deformed skin, coloured by how far it moved from the neutral face.
      const moved = await page.evaluate(() => {
        const v = window.facecloning.viewer;
        const { positions } = v.slots[0].data;
        const values = Array.from(v.slots[0].values);
        return { n: positions.length / 3, max: Math.max(...values), min: Math.min(...values), range: v.range };
      });
      assert.equal(moved.n, 255);
      // The chin's nodes lie 60-80 mm from the hinge: 8 deg moves them 8-11 mm; the skull link holds the middle.
      assert.ok(moved.max > 5 && moved.max < 14, `max displacement ${moved.max} mm`);
      assert.ok(moved.min < 0.5, `min displacement ${moved.min} mm`);
      assert.equal(poseProject.head.links[2].kind, 'static');
      const onMesh = await checkErrorMap(page, moved.range.min, moved.range.max);
      assert.ok(onMesh.length >= 40);
      await shot('18-pose-preview');
    },
  );

  await t.test(
    'the face follows a dragged slider from the instant preview, no job created; "Simulate exactly" shows the difference',
    async () => {
      // The small head's reduced model: a preview job, submitted as a script would.
      const pid = await projectId();
      const made = await page.evaluate(async (id) => {
        const app = window.facecloning;
        const bundle = (await app.api.listFiles(id)).find((f) => f.kind === 'bundle');
        return app.api.createJob(id, 'preview', { bundle: bundle.id, samples: 16, held_out: 4 });
      }, pid);
      let job = made;
      for (
        const start = Date.now();
        !['succeeded', 'failed', 'cancelled'].includes(job.state) && Date.now() - start < JOB_TIMEOUT_MS;
      ) {
        await new Promise((resolve) => setTimeout(resolve, 1000));
        job = await page.evaluate((id) => window.facecloning.api.readJob(id), made.id);
      }
      assert.equal(job.state, 'succeeded', job.error);
      await page.reload();
      await page.waitForSelector('[data-testid=instant-state][data-state=shown]', { timeout: 60000 });
      await page.waitForSelector('[data-testid=preview] canvas[data-rendered=true]');
      assert.match(await page.textContent('[data-testid=instant-state]'), /expected error mean [0-9.]+ mm, p95/);
      const jobsBefore = (await page.evaluate((id) => window.facecloning.api.listJobs(id), pid)).length;
      const vertex = () =>
        page.evaluate(() => {
          const { positions } = window.facecloning.viewer.slots[0].data;
          return Array.from(positions.subarray(0, 3 * 255));
        });
      const before = await vertex();
      const canvasBefore = await page.locator('[data-testid=preview] canvas').screenshot();
      // Drag the jaw slider most of its way with the mouse: one input event per pointer move.
      const slider = await page.locator('input[type=range][data-actuator=jaw_open]').boundingBox();
      const y = slider.y + slider.height / 2;
      await page.mouse.move(slider.x + 4, y);
      await page.mouse.down();
      await page.mouse.move(slider.x + slider.width * 0.8, y, { steps: 60 });
      await page.mouse.up();
      await page.waitForSelector('[data-testid=preview] canvas[data-rendered=true]');
      const after = await vertex();
      const moved = Math.max(...after.map((v, i) => Math.abs(v - before[i])));
      assert.ok(moved > 2, `the face moved only ${moved} mm`);
      assert.notDeepEqual(
        await page.locator('[data-testid=preview] canvas').screenshot(),
        canvasBefore,
        'the picture changed',
      );
      assert.equal(
        (await page.evaluate((id) => window.facecloning.api.listJobs(id), pid)).length,
        jobsBefore,
        'no job for a slider move',
      );
      const frames = await page.evaluate(() => window.facecloning.livePreview.frameTimesMs.slice());
      assert.ok(frames.length >= 10, `${frames.length} frames timed`);
      const sorted = frames.slice().sort((a, b) => a - b);
      const figures = {
        browser: BROWSER,
        frames: frames.length,
        median_ms: sorted[Math.floor(sorted.length / 2)],
        p95_ms: sorted[Math.min(sorted.length - 1, Math.floor(0.95 * sorted.length))],
        vertices: before.length / 3,
      };
      t.diagnostic(`instant preview frame time (slider event -> drawn frame): ${JSON.stringify(figures)}`);
      fs.mkdirSync(RESULTS, { recursive: true });
      fs.writeFileSync(
        path.join(RESULTS, 'preview-frame-times.json'),
        JSON.stringify({ ...figures, frames_ms: frames }, null, 1),
      );
      await shot('18b-instant-preview');

      await page.click('[data-testid=preview-pose]');
      await page.waitForFunction(
        () => ['done', 'failed'].includes(document.querySelector('[data-testid=preview-state]').dataset.state),
        null,
        { timeout: JOB_TIMEOUT_MS },
      );
      assert.equal(
        await page.getAttribute('[data-testid=preview-state]', 'data-state'),
        'done',
        await page.textContent('[data-testid=preview-state]'),
      );
      await page.waitForSelector('[data-testid=preview] canvas[data-rendered=true]');
      assert.equal(await page.textContent('.colorbar-title'), 'preview − FEM (mm)');
      const difference = Number(await page.getAttribute('[data-testid=preview-state]', 'data-difference-max-mm'));
      assert.ok(difference >= 0 && difference < 2, `preview vs FEM: max ${difference} mm`);
      const range = await page.evaluate(() => window.facecloning.viewer.range);
      await checkErrorMap(page, range.min, range.max);
      await shot('18c-preview-vs-fem');
    },
  );

  await t.test(
    "the gateway view shows the preview of the commanded pose and of the head's actual positions",
    async () => {
      // A simulated head with the small head's actuators (its controller's register map from
      // pose_bundle.py) behind a gateway of its own: the demo head's gateway has none of them.
      const head = await stack.startHead('small-gateway', { registerMap: smallHeadMap() });
      // Back to the instant preview of the sliders' pose (the FEM surface of "Simulate exactly" is shown).
      await page.focus('input[type=range][data-actuator=jaw_open]');
      await page.keyboard.press('ArrowLeft');
      await page.waitForFunction(() => document.querySelector('.colorbar-title').textContent === 'displacement (mm)');
      assert.equal(
        await page.getAttribute('[data-testid=preview-state]', 'data-state'),
        'idle',
        "the FEM surface's caption outlived it",
      );
      await page.fill('#gateway-url', head.url);
      await page.fill('#gateway-token', head.token);
      await page.click('text=Connect');
      await page.waitForFunction(
        () => document.querySelector('[data-testid=gateway-state]').classList.contains('ok'),
        null,
        { timeout: 15000 },
      );
      await page.check('#show-actual');
      // The head is at rest, the sliders are not: beside the commanded face, the model's face at rest.
      await page.waitForFunction(
        () => window.facecloning.viewer.slots[1] && window.facecloning.viewer.layout === 'side-by-side',
        null,
        { timeout: 15000 },
      );
      // How far the shown actual face is from the model's prediction at the positions the gateway
      // reports (computed here, apart from the page's buffers) and from the commanded face.
      const surfaces = async () => {
        const status = await (
          await fetch(`${head.url}/api/status`, { headers: { Authorization: `Bearer ${head.token}` } })
        ).json();
        return page.evaluate((actual) => {
          const { viewer, livePreview } = window.facecloning;
          const expected = livePreview.model.predict(livePreview.model.names.map((name) => actual[name]));
          const [commanded, shown] = [0, 1].map((slot) => viewer.slots[slot].data.positions);
          let fromActual = 0;
          let fromCommanded = 0;
          for (let i = 0; i < shown.length; i++) {
            fromActual = Math.max(fromActual, Math.abs(shown[i] - expected[i]));
            fromCommanded = Math.max(fromCommanded, Math.abs(shown[i] - commanded[i]));
          }
          return { actual, fromActual, fromCommanded };
        }, status.actual);
      };
      // The page polls the status every second: wait until it shows the head at rest.
      await page.waitForFunction(() =>
        [...document.querySelectorAll('td.actual')].every((td) => Number(td.textContent) === 0),
      );
      await page.waitForSelector('[data-testid=preview] canvas[data-rendered=true]');
      const atRest = await surfaces();
      assert.ok(
        atRest.fromActual < 1e-3,
        `the actual pose's face is ${atRest.fromActual} mm from the model at ${JSON.stringify(atRest.actual)}`,
      );
      assert.ok(atRest.fromCommanded > 2, `the face at rest is only ${atRest.fromCommanded} mm from the commanded one`);
      // Both faces are drawn, each in its half, coloured by displacement on the shared scale.
      const halves = await page.evaluate(() => {
        const v = window.facecloning.viewer;
        return v.viewports().map((port) => {
          const hit = v.surfaceAt(port.x + port.width / 2, v.size.height - port.y - port.height / 2);
          return hit && hit.slot;
        });
      });
      assert.deepEqual(halves, [0, 1]);
      const range = await page.evaluate(() => window.facecloning.viewer.range);
      await checkErrorMap(page, range.min, range.max);
      await shot('18d-gateway-actual-at-rest');

      // Sent: the head moves to the commanded pose, and its face to the commanded face.
      const jaw = Number(await page.inputValue('input[type=range][data-actuator=jaw_open]'));
      await page.click('[data-testid=send-to-head]');
      await page.waitForFunction(
        (target) =>
          Math.abs(Number(document.querySelector('td.actual[data-actuator=jaw_open]').textContent) - target) < 0.01,
        jaw,
        { timeout: 15000 },
      );
      await page.waitForFunction(
        () => {
          const v = window.facecloning.viewer;
          const [a, b] = [0, 1].map((slot) => v.slots[slot].data.positions);
          return a.every((x, i) => Math.abs(x - b[i]) < 0.05);
        },
        null,
        { timeout: 15000 },
      );
      await shot('18e-gateway-actual-arrived');
      await page.uncheck('#show-actual');
      await page.waitForFunction(
        () => !window.facecloning.viewer.slots[1] && window.facecloning.viewer.layout === 'single',
      );
    },
  );

  await t.test(
    'simulates the expression of the small head with a simulate-pose job and views its error against the target',
    async () => {
      await page.click('.tabs a[href$="/jobs"]');
      await page.waitForSelector('#job-kind');
      await page.selectOption('#job-kind', 'simulate-pose');
      const params = JSON.parse(await page.inputValue('#job-params'));
      assert.equal(params.poses[0].target, 'open');
      await page.click('form button[type=submit]');
      await page.waitForSelector('[data-testid=job-state]');
      await page.waitForFunction(
        () =>
          ['succeeded', 'failed', 'cancelled'].includes(document.querySelector('[data-testid=job-state]').textContent),
        null,
        { timeout: JOB_TIMEOUT_MS },
      );
      assert.equal(
        await page.textContent('[data-testid=job-state]'),
        'succeeded',
        await page.textContent('[data-testid=job-monitor-message]'),
      );
      await shot('19-pose-job-finished');
      // The engine's own figure for this pose, from its summary.json.
      const summary = await page.evaluate(async () => {
        const app = window.facecloning;
        const id = Number(location.hash.split('/').pop());
        const artifacts = await app.api.listArtifacts(id);
        const file = artifacts.find((a) => a.name.endsWith('summary.json'));
        return JSON.parse(new TextDecoder().decode(await app.api.artifactContent(file.id)));
      });
      await page.click('[data-testid=open-in-viewer]');
      await page.waitForSelector('canvas[data-rendered=true]', { timeout: 60000 });
      assert.equal(await page.inputValue('#field'), '__error__');
      assert.equal(await page.inputValue('#reference-surface'), 'target:open');
      assert.deepEqual(await page.$$eval('.colorbar-tick', (els) => els.map((e) => e.textContent)), [
        '4 mm',
        '3 mm',
        '2 mm',
        '1 mm',
        '0 mm',
      ]);
      const stats = await page.$eval('[data-testid=field-stats]', (e) => ({
        mean: Number(e.dataset.mean),
        max: Number(e.dataset.max),
      }));
      assert.ok(
        Math.abs(stats.mean - summary.target.error_mean_mm) < 0.01,
        `mean ${stats.mean} vs engine ${summary.target.error_mean_mm}`,
      );
      assert.ok(
        Math.abs(stats.max - summary.target.error_max_mm) < 0.01,
        `max ${stats.max} vs engine ${summary.target.error_max_mm}`,
      );
      await checkErrorMap(page, 0, 4);
      await shot('20-pose-error-map');
      await page.selectOption('#right-surface', 'target:open');
      await page.selectOption('#layout', 'side-by-side');
      await page.waitForSelector('canvas[data-rendered=true]');
      await shot('21-pose-side-by-side');
    },
  );
});
