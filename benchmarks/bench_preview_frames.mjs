// The instant preview's frame time at the demo head's real size, in the browser the e2e test uses.
//
//   node benchmarks/bench_preview_frames.mjs PREVIEW_DIR BUNDLE_DIR [--browser chromium]
//        [--sliders jaw_open,mouth_corner_left_pull,brow_inner_left_raise] [--out FILE.json]
//
// PREVIEW_DIR: a `facecloning preview build` output of BUNDLE_DIR (bench_preview.py's --out: 6,706 scan
// vertices at the demo head); BUNDLE_DIR: that meshed demo bundle. Starts the real stack (frontend/e2e/
// stack.mjs, needs frontend/dist: `npx vite build` in frontend/), uploads the bundle, records the build
// as the project's preview job (record_preview_build.py), opens the Actuation page in Debian's Chromium
// (frontend/e2e/browsers.mjs) and drags sliders with the mouse as the e2e test does (60 pointer moves
// per drag, across most of a slider and back, each of `--sliders`). Each slider event's frame time is what the page
// itself records (views/livePreview.js: from the event's timeStamp to the animation frame that drew its
// pose). A second pass with the page's steps wrapped in timers says where the time goes. Prints the
// figures (median, p95 over all frames) and writes them to --out. Reported, not asserted.
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { parseArgs } from 'node:util';
import { launchBrowser } from '../frontend/e2e/browsers.mjs';
import { REPO, Stack, zipDirectory } from '../frontend/e2e/stack.mjs';

const SLIDERS = 'jaw_open,mouth_corner_left_pull,brow_inner_left_raise';
const STEPS_PER_DRAG = 60;

function quantiles(values) {
  const sorted = values.slice().sort((a, b) => a - b);
  const at = (q) => sorted[Math.min(sorted.length - 1, Math.floor(q * sorted.length))];
  return { count: sorted.length, median_ms: at(0.5), p95_ms: at(0.95), max_ms: sorted[sorted.length - 1] };
}

async function api(stack, method, route, body, headers = {}) {
  const response = await fetch(`${stack.url}/api${route}`, {
    method, body, headers: { Authorization: `Bearer ${stack.token}`, ...headers },
  });
  const json = await response.json();
  if (!response.ok) throw new Error(`${method} ${route}: ${response.status} ${JSON.stringify(json)}`);
  return json;
}

/** Drags one slider with the mouse across most of its width and back; returns the frame times it added. */
async function drag(page, name) {
  const before = await page.evaluate(() => window.facecloning.livePreview.frameTimesMs.length);
  const box = await page.locator(`input[type=range][data-actuator=${name}]`).boundingBox();
  const y = box.y + box.height / 2;
  await page.mouse.move(box.x + 4, y);
  await page.mouse.down();
  await page.mouse.move(box.x + box.width * 0.9, y, { steps: STEPS_PER_DRAG });
  await page.mouse.move(box.x + box.width * 0.1, y, { steps: STEPS_PER_DRAG });
  await page.mouse.up();
  await page.waitForSelector('[data-testid=preview] canvas[data-rendered=true]');
  return page.evaluate((from) => window.facecloning.livePreview.frameTimesMs.slice(from), before);
}

/** Wraps the per-event steps of the page in timers (benchmark only: this page, this run). */
function instrument() {
  const app = window.facecloning;
  const spent = { predict_ms: [], normals_and_upload_ms: [], colours_ms: [], render_ms: [] };
  const wrap = (object, method, key) => {
    const original = object[method].bind(object);
    object[method] = (...args) => {
      const start = performance.now();
      const result = original(...args);
      spent[key].push(performance.now() - start);
      return result;
    };
  };
  wrap(app.livePreview, 'predict', 'predict_ms');
  wrap(app.viewer, 'updatePositions', 'normals_and_upload_ms');
  wrap(app.viewer, 'setField', 'colours_ms');
  wrap(app.viewer, 'render', 'render_ms');
  window.benchSpent = spent;
}

async function main() {
  const { values, positionals } = parseArgs({
    allowPositionals: true,
    options: { browser: { type: 'string', default: 'chromium' }, sliders: { type: 'string', default: SLIDERS }, out: { type: 'string' } },
  });
  if (positionals.length !== 2) throw new Error('usage: bench_preview_frames.mjs PREVIEW_DIR BUNDLE_DIR [--browser B] [--sliders A,B] [--out FILE]');
  const [previewDir, bundleDir] = positionals.map((p) => path.resolve(p));
  const sliders = values.sliders.split(',');
  const preview = JSON.parse(fs.readFileSync(path.join(previewDir, 'preview.json'), 'utf8'));
  const stack = new Stack();
  const profile = fs.mkdtempSync(path.join(os.tmpdir(), 'facecloning-bench-'));
  let browser;
  try {
    await stack.start({ gateway: false });
    const project = await api(stack, 'POST', '/projects', JSON.stringify({ name: 'Preview frames' }), { 'Content-Type': 'application/json' });
    const bundle = await api(stack, 'POST', `/projects/${project.id}/files?kind=bundle&name=demo-bundle.zip`, zipDirectory(bundleDir), { 'Content-Type': 'application/zip' });
    const jobId = Number(stack.python([path.join(REPO, 'benchmarks', 'record_preview_build.py'), String(project.id), String(bundle.id), previewDir]).trim());

    browser = await launchBrowser(values.browser, profile, { width: 1280, height: 800 });
    const page = browser.context.pages()[0] || await browser.context.newPage();
    page.on('pageerror', (error) => console.error(`page error: ${error.message}`));
    await page.goto(`${stack.url}/#/signin`);
    await page.fill('#token', stack.token);
    await page.press('#token', 'Enter');
    await page.waitForSelector('[data-testid=project-list]');
    await page.goto(`${stack.url}/#/projects/${project.id}/actuation`);
    await page.waitForSelector('[data-testid=instant-state][data-state=shown]', { timeout: 120000 });
    await page.waitForSelector('[data-testid=preview] canvas[data-rendered=true]');
    const model = await page.evaluate(() => {
      const m = window.facecloning.livePreview.model;
      return { vertices: m.vertexCount, modes: m.modes, centres: m.nCenters, tail_terms: m.nTerms, actuators: m.names.length };
    });

    const frames = [];
    for (const name of sliders) frames.push(...await drag(page, name));
    await page.evaluate(instrument);
    for (const name of sliders) await drag(page, name);
    const spent = await page.evaluate(() => window.benchSpent);
    const figures = {
      browser: values.browser, date: new Date().toISOString(), load_average_1min: os.loadavg()[0], job: jobId,
      model: { ...model, file_bytes: preview.bytes }, sliders, frame_ms: quantiles(frames),
      breakdown: Object.fromEntries(Object.entries(spent).map(([k, v]) => [k, quantiles(v)])), frames_ms: frames,
    };
    const { frames_ms: _all, ...shown } = figures;
    console.log(JSON.stringify(shown, null, 1));
    if (values.out) fs.writeFileSync(values.out, JSON.stringify(figures, null, 1));
  } finally {
    if (browser) await browser.close();
    fs.rmSync(profile, { recursive: true, force: true });
    await stack.stop();
  }
}

main().catch((error) => { console.error(error); process.exitCode = 1; });
