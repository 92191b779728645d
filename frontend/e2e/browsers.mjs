// The browsers the end-to-end test runs in, each from Debian's packages (requirements/apt-frontend.txt),
// launched by playwright-core with a persistent context on a fresh profile directory:
// - chromium: /usr/bin/chromium, headless, WebGL through SwiftShader;
// - firefox: /usr/bin/firefox-esr over WebDriver BiDi (through e2e/firefox-bidi-shim.mjs, see there),
//   on a private Xvfb display, because headless Firefox creates no WebGL context without a GPU while a
//   windowed one renders WebGL with Mesa's llvmpipe.
import { spawn } from 'node:child_process';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium, firefox } from 'playwright-core';

const HERE = path.dirname(fileURLToPath(import.meta.url));
const CHROMIUM_FLAGS = [
  '--no-sandbox',
  '--disable-gpu',
  '--disable-quic',
  '--no-first-run',
  '--disable-background-networking',
  '--disable-component-update',
  '--disable-sync',
];
// Firefox phones home at start (remote settings, captive portal, updates): keep it on this machine.
const FIREFOX_PREFS = {
  'app.update.auto': false,
  'app.update.enabled': false,
  'browser.shell.checkDefaultBrowser': false,
  'network.captive-portal-service.enabled': false,
  'network.connectivity-service.enabled': false,
  'services.settings.server': 'http://127.0.0.1:9/',
  'browser.safebrowsing.malware.enabled': false,
  'browser.safebrowsing.phishing.enabled': false,
  'datareporting.policy.dataSubmissionEnabled': false,
  'toolkit.telemetry.enabled': false,
  'extensions.update.enabled': false,
};

export const BROWSERS = {
  chromium: { executable: '/usr/bin/chromium' },
  firefox: { executable: '/usr/bin/firefox-esr', display: 'Xvfb' },
};

/** Starts Xvfb on a free display; resolves to { display: ':N', stop() }. */
function startXvfb() {
  return new Promise((resolve, reject) => {
    const child = spawn('Xvfb', ['-displayfd', '3', '-screen', '0', '1280x1024x24', '-nolisten', 'tcp'], {
      stdio: ['ignore', 'ignore', 'pipe', 'pipe'],
    });
    let stderr = '';
    child.stderr.on('data', (d) => {
      stderr += d;
    });
    child.on('error', reject);
    child.on('exit', (code) => reject(new Error(`Xvfb exited with ${code}: ${stderr.slice(-500)}`)));
    let number = '';
    child.stdio[3].on('data', (d) => {
      number += d;
      if (number.includes('\n')) {
        child.removeAllListeners('exit');
        resolve({
          display: `:${number.trim()}`,
          stop: () =>
            new Promise((done) => {
              child.once('exit', done);
              child.kill('SIGTERM');
            }),
        });
      }
    });
  });
}

/**
 * Launches a browser by name on the profile directory; resolves to { context, close() }.
 * @param {'chromium' | 'firefox'} name
 * @param {string} profile  a fresh directory
 * @param {{width: number, height: number}} viewport
 */
export async function launchBrowser(name, profile, viewport) {
  const spec = BROWSERS[name];
  if (!spec) throw new Error(`unknown browser ${name} (known: ${Object.keys(BROWSERS).join(', ')})`);
  if (!fs.existsSync(spec.executable))
    throw new Error(`${spec.executable} is missing (requirements/apt-frontend.txt; make install)`);
  if (name === 'chromium') {
    const context = await chromium.launchPersistentContext(profile, {
      executablePath: spec.executable,
      headless: true,
      args: CHROMIUM_FLAGS,
      viewport,
      deviceScaleFactor: 1,
    });
    return { context, close: () => context.close() };
  }
  const xvfb = await startXvfb();
  try {
    const context = await firefox.launchPersistentContext(profile, {
      channel: 'moz-firefox',
      executablePath: path.join(HERE, 'firefox-bidi-shim.mjs'),
      headless: false,
      firefoxUserPrefs: FIREFOX_PREFS,
      viewport,
      deviceScaleFactor: 1,
      env: { ...process.env, DISPLAY: xvfb.display, FACECLONING_FIREFOX: spec.executable },
    });
    return {
      context,
      close: async () => {
        await context.close();
        await xvfb.stop();
      },
    };
  } catch (error) {
    await xvfb.stop();
    throw error;
  }
}
